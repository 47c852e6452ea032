// Bring your own Stable-Baselines3 model: a `model.save()` zip dropped on the panel (or picked) is
// converted by the module, flown at the controls, evaluated in this env, and offered as the start
// of a new PPO or DQN run (its weights initial, the optimiser fresh), as the expert of a new
// DAgger run, and as an expert whose flights are recorded as demonstrations. Conversion, acting,
// evaluation and recording are the module's (src/sb3, src/demos); this file only moves bytes and
// writes the panel.

import { errorText } from './dom.js';

// The agent that learns from an expert labelling the states it visits.
const DAGGER = 'dagger';

export class Sb3Panel {
  // root: the panel element, holding [data-sb3="file"|"drop"|"episodes"|"status"|"flights"|"eval"|
  // "finetune"|"dagger"|"record"|"record-episodes"]. `recordExpert(label, record)`: records an
  // automatic expert's flights into the demonstrations (app.js).
  constructor({ wasm, trainer, notify, recordExpert, root }) {
    Object.assign(this, { wasm, trainer, notify, recordExpert, root });
    this.model = null;
    this.evalToken = 0;
    const el = (name) => root.querySelector(`[data-sb3="${name}"]`);
    this.el = el;
    el('file').onchange = async (e) => {
      const file = e.target.files && e.target.files[0];
      e.target.value = '';
      if (file) this.load(file.name, new Uint8Array(await file.arrayBuffer()));
    };
    const drop = el('drop');
    drop.addEventListener('dragover', (e) => { e.preventDefault(); drop.classList.add('over'); });
    drop.addEventListener('dragleave', () => drop.classList.remove('over'));
    drop.addEventListener('drop', async (e) => {
      e.preventDefault();
      drop.classList.remove('over');
      const file = e.dataTransfer && e.dataTransfer.files[0];
      if (file) this.load(file.name, new Uint8Array(await file.arrayBuffer()));
    });
    el('finetune').onclick = () => this.fineTune();
    el('dagger').onclick = () => this.teachDagger();
    el('record').onclick = () => this.recordFlights();
  }

  // A bad file changes nothing: the previous model (if any) stays loaded and flying.
  load(name, bytes) {
    let summary;
    let checkpoint;
    try {
      summary = this.wasm.sb3_summary(bytes);
      checkpoint = this.wasm.sb3_import(bytes);
    } catch (err) {
      this.notify(`${name} could not be loaded: ${errorText(err)}. Nothing was loaded.`, 'error');
      return;
    }
    const info = this.wasm.Agent.checkpoint_info(checkpoint);
    this.model = { name, summary, checkpoint, info };
    const s = summary;
    const layers = s.critic_hidden.length && s.critic_hidden.join() !== s.actor_hidden.join()
      ? `pi [${s.actor_hidden}] vf [${s.critic_hidden}]` : `[${s.actor_hidden}]`;
    const trained = s.num_timesteps ? `, ${s.num_timesteps.toLocaleString()} steps` : '';
    this.el('status').textContent = `${name}: SB3 ${s.algorithm} ${s.action_space}, ${layers} ${s.activation}${trained} · flying as ${s.agent.toUpperCase()}`;
    const label = `SB3 ${s.algorithm} (${name})`;
    const flights = this.el('flights');
    let flown = 0;
    flights.textContent = '';
    this.trainer.flyWeights('sb3', label, checkpoint, null, { onEpisode: (ep) => {
      flown += 1;
      flights.textContent = `On screen: ${ep.outcome.toLowerCase()}, return ${ep.ret.toFixed(1)} (flight ${flown})`;
      Object.assign(flights.dataset, { outcome: ep.outcome, lastReturn: String(ep.ret), flights: String(flown) });
    } });
    this.el('finetune').disabled = false;
    this.el('finetune').textContent = `Keep training it (${s.agent.toUpperCase()})`;
    this.el('dagger').disabled = !this.trainer.kind(DAGGER);
    this.el('record').disabled = false;
    this.evaluate();
  }

  // Greedy episodes one per task, so the page keeps drawing while they run.
  evaluate() {
    const token = ++this.evalToken;
    const episodes = Math.max(1, Math.min(100, Number(this.el('episodes').value) || 20));
    const agent = this.wasm.Agent.from_checkpoint(this.model.checkpoint);
    const box = this.el('eval');
    const returns = [];
    let landed = 0;
    box.dataset.episodes = '0';
    delete box.dataset.mean;
    const step = () => {
      if (token !== this.evalToken) { agent.free(); return; }
      try {
        // The library's default evaluation seeds, far from the ones training derives (as in the CLI).
        const stats = agent.evaluate(this.wasm.eval_first_seed() + returns.length, 1, true);
        returns.push(stats.mean);
        landed += stats.landed_share;
      } catch (err) {
        agent.free();
        box.textContent = `Evaluation failed: ${errorText(err)}`;
        return;
      }
      const mean = returns.reduce((a, b) => a + b, 0) / returns.length;
      const done = returns.length === episodes;
      box.textContent = `In this env: mean return ${mean.toFixed(1)} over ${returns.length}${done ? '' : ` of ${episodes}`} greedy episodes, ${landed} landed${done ? '' : ' …'}`;
      box.dataset.episodes = String(returns.length);
      box.dataset.mean = String(mean);
      if (done) agent.free();
      else setTimeout(step, 0);
    };
    setTimeout(step, 0);
  }

  fineTune() {
    if (!this.model) return;
    const { info, checkpoint, summary } = this.model;
    const run = this.trainer.startFromWeights({
      kindId: info.agent, label: `SB3 ${summary.algorithm} fine-tuned`, config: info.config, envConfig: info.env, weights: checkpoint,
    });
    this.notify(`${run.label}: a new ${info.agent.toUpperCase()} run starts from ${this.model.name}'s weights.`, 'ok');
  }

  // A new DAgger run (the form's settings when it shows DAgger, else the defaults) with this model
  // as its expert: BC on the selected demonstrations, then rounds this model labels.
  teachDagger() {
    if (!this.model) return;
    const kind = this.trainer.kind(DAGGER);
    const config = this.trainer.configFor(DAGGER);
    if (!kind || !config) return;
    const { summary, checkpoint, name } = this.model;
    const run = this.trainer.launch(kind, { ...config, expert: 'policy' }, { label: `DAgger, SB3 ${summary.algorithm} expert`, expert: checkpoint });
    if (run) this.notify(`${run.label}: ${name} labels the states the learner flies.`, 'ok');
  }

  // Flights of this model recorded as an expert's (imitation learns from them), in the env on screen.
  recordFlights() {
    if (!this.model) return;
    const episodes = Math.max(1, Math.min(100, Math.round(Number(this.el('record-episodes').value)) || 10));
    let agent;
    try {
      agent = this.wasm.Agent.from_checkpoint(this.model.checkpoint);
    } catch (err) {
      this.notify(`${this.model.name} could not fly: ${errorText(err)}`, 'error');
      return;
    }
    try {
      this.recordExpert(`SB3 ${this.model.summary.algorithm} expert`, (demos, env, seed) => demos.record_expert(agent, env, episodes, seed));
    } finally {
      agent.free();
    }
  }
}
