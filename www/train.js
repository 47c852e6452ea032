// Training runs: the agent menu and hyperparameter form (from the module's agent registry), one Web
// Worker per run, progress bars, the shared chart, flying a run's current policy, weights download
// and upload, pretrained weights, and restarting a dead worker from its last checkpoint.

import { RUN_COLOURS } from './chart.js';
import { $, download, readFile, errorText, plural } from './dom.js';
import { yourFlights, flySeeds, renderCloneTable } from './clone.js';
import { buildForm, readForm } from './hparams-form.js';
import { goalRows } from './goal.js';

const INSIGHT_LABELS = ['nothing', 'left engine', 'main engine', 'right engine'];
// A run card's figures are rewritten at most this often, however many progress messages arrive:
// each rewrite costs a style and layout pass on the main thread, which the animation needs.
const STATS_MS = 250;
// A training worker posts after every chunk (~0.1 s) and checkpoints every 2 s. One that has said
// nothing for this long was killed (out of memory, the browser reclaiming it) or is stuck: it is
// reported like a crash and can be restarted from its last checkpoint.
const SILENT_WORKER_MS = 60000;

export class Trainer {
  constructor({ wasm, module, chart, flight, notify, demos, envConfig, persist }) {
    Object.assign(this, { wasm, module, chart, flight, notify, demos, envConfig, persist });
    this.runs = new Map();
    this.silentWorkerMs = SILENT_WORKER_MS;
    setInterval(() => {
      const now = performance.now();
      for (const run of this.runs.values()) run.checkAlive(now);
    }, 1000);
    this.nextId = 1;
    this.flying = null;            // { key, agent } of the policy on the canvas
    // Everything about the agents (menu, copy, form, pretrained files) is the module's registry.
    const registry = wasm.Agent.registry();
    this.kinds = registry.agents.map((a) => ({ ...a, id: a.name }));
    this.pretrained = registry.pretrained;
    this.solvedReturn = registry.solved_return;
    const select = $('agent-kind');
    select.replaceChildren(...this.kinds.map((k) => new Option(k.label, k.id)));
    select.onchange = () => this.buildForm();
    $('hparams-reset').onclick = () => this.buildForm();
    $('start').onclick = () => this.start();
    this.buildForm();
    this.warmUp();
  }

  // The browser first runs wasm with a quick baseline compiler and re-compiles the code that turns
  // out hot with its optimising compiler, on background threads. For the training code that is
  // about a second of CPU, which would fall into the first seconds of the first run, competing
  // with the animation for the CPUs exactly when the student starts watching. So once the page is
  // up, a throwaway worker runs each agent's update a few hundred times (tiny rollouts, so updates
  // come at once) and is dropped; a run started meanwhile stops it, since a run warms its own code.
  // Only agents that train without demonstrations: BC and GAIL share the same network code.
  warmUp() {
    const agents = [
      { kind: 'ppo', config: { n_steps: 32, total_steps: 1e9 } },
      { kind: 'dqn', config: { learning_starts: 64, total_steps: 1e9 } },
      { kind: 'gcsl', config: { random_episodes: 1, total_steps: 1e9 } },
    ].filter((a) => this.kind(a.kind));
    document.body.dataset.warm = 'warming';
    const worker = new Worker(new URL('./worker.js', import.meta.url), { type: 'module' });
    this.warmWorker = worker;
    // A warm-up that fails costs nothing but the speed-up: the runs report their own errors.
    const end = (state) => { if (this.warmWorker === worker) this.endWarmUp(state); };
    worker.onmessage = (e) => end(e.data.type === 'warmed' ? 'done' : 'failed');
    worker.onerror = () => end('failed');
    worker.postMessage({ type: 'warm', module: this.module, agents, envConfig: this.envConfig(), msPerAgent: 1500 });
  }

  // A run started during the warm-up warms its own code; the two would only compete.
  stopWarmUp() { this.endWarmUp('skipped'); }

  endWarmUp(state) {
    if (!this.warmWorker) return;
    this.warmWorker.terminate();
    this.warmWorker = null;
    document.body.dataset.warm = state;
  }

  kind(id) { return this.kinds.find((k) => k.id === id); }

  // ---- hyperparameter form --------------------------------------------------------------------

  buildForm() {
    const kind = this.kind($('agent-kind').value);
    $('agent-about').textContent = kind.about;
    buildForm($('hparams'), kind, () => this.validateForm());
    this.validateForm();
  }

  validateForm() {
    const kind = $('agent-kind').value;
    const { config, problems } = readForm($('hparams'));
    for (const row of $('hparams').querySelectorAll('.field')) {
      row.classList.remove('invalid');
      row.querySelector('.error').hidden = true;
    }
    let error = null;
    if (problems.length) {
      error = problems;
    } else {
      const verdict = this.wasm.Agent.validate(kind, config);
      if (verdict) error = [[verdict.field, verdict.message]];
    }
    for (const [name, text] of error || []) {
      const row = $('hparams').querySelector(`.field[data-name="${CSS.escape(name || '')}"]`);
      if (row) {
        row.classList.add('invalid');
        const box = row.querySelector('.error');
        box.textContent = text;
        box.hidden = false;
      } else {
        this.notify(`Hyperparameters: ${text}`, 'error');
      }
    }
    if (error) $('hparams-box').open = true;
    $('start').disabled = !!error;
    return error ? null : config;
  }

  // ---- runs -------------------------------------------------------------------------------------

  start() {
    const config = this.validateForm();
    if (!config) return;
    const kind = this.kind($('agent-kind').value);
    let demos = null;
    let trainingSet = null;
    if (kind.needs_demos) {
      // Exactly the flights the demonstrations panel shows as selected (included, and passing
      // its filter).
      const set = this.demos().selection(true);
      if (!set.flights) {
        this.notify(`${kind.label} learns from demonstrations: fly a few flights or record the heuristic first (or widen the filter: none of your flights is selected).`, 'error');
        return;
      }
      demos = set.bytes;
      trainingSet = { flights: set.flights, steps: set.steps };
    }
    const run = this.newRun(kind.id, kind.label, config, this.envConfig(), demos, trainingSet);
    run.spawn();
    return run;
  }

  newRun(kindId, label, config, envConfig, demos, trainingSet = null) {
    const id = this.nextId++;
    const run = new Run(this, {
      id, kindId, label: `${label} #${id}`, config, envConfig, demos, trainingSet,
      seed: id, colour: RUN_COLOURS[(id - 1) % RUN_COLOURS.length],
    });
    this.runs.set(id, run);
    return run;
  }

  // A run whose initial weights are `weights` (an imported model, www/sb3.js): the worker builds
  // the agent from `config` and loads them, so the optimiser starts fresh.
  startFromWeights({ kindId, label, config, envConfig, weights }) {
    const run = this.newRun(kindId, label, config, envConfig, null);
    run.checkpoint = weights;
    run.checkpointAt = 0;
    run.spawn(true);
    return run;
  }

  restoreRun(record) {
    const kind = this.kind(record.kindId);
    if (!kind) return;
    this.nextId = Math.max(this.nextId, record.id + 1);
    const run = new Run(this, record);
    run.restored(record);
    this.runs.set(record.id, run);
  }

  envChanged() {
    // Runs keep the settings they were started with; a policy on the canvas keeps flying.
  }

  removeAll() {
    for (const run of [...this.runs.values()]) run.remove();
  }

  removeRun(run) {
    this.runs.delete(run.id);
    this.chart.removeSeries(run.id);
    this.persist.removeRun(run.id);
    this.unregisterPilot(`run:${run.id}`);
  }

  // ---- flying policies --------------------------------------------------------------------------

  registerPilot(key, label) {
    const select = $('pilot');
    let option = [...select.options].find((o) => o.value === key);
    if (!option) { option = new Option(label, key); select.append(option); }
    if (option.textContent !== label) option.textContent = label;
  }

  unregisterPilot(key) {
    const option = [...$('pilot').options].find((o) => o.value === key);
    if (option) option.remove();
    if (this.flying && this.flying.key === key) {
      this.flying.agent.free();
      this.flying = null;
      $('pilot').value = 'human';
      this.flight.setPilot({ kind: 'human', source: 'human' });
    }
  }

  // Builds a main-thread agent from weights bytes and puts it at the controls. `pilot`: more
  // of the pilot (onEpisode, learnsFromCorrections).
  flyWeights(key, label, weights, demos, pilot = {}) {
    // The env on screen may differ from the one the agent trained on; the agent only needs
    // observations, so it is built from its own checkpoint header.
    const agent = this.wasm.Agent.from_checkpoint(weights, demos || this.demosForLoading(weights));
    if (this.flying) this.flying.agent.free();
    const flying = { key, agent, label };
    this.flying = flying;
    this.registerPilot(key, label);
    $('pilot').value = key;
    this.flight.setPilot({
      kind: 'policy', name: label, source: `agent:${agent.name()}`, ...pilot,
      policy: { act: (obs) => flying.agent.act(obs, true) },
    });
  }

  // New weights for the policy on the canvas, without cutting its flight short (a DAgger round
  // that finished while the person watches).
  swapWeights(key, weights, demos) {
    if (!this.flying || this.flying.key !== key) return false;
    const agent = this.wasm.Agent.from_checkpoint(weights, demos || this.demosForLoading(weights));
    this.flying.agent.free();
    this.flying.agent = agent;
    return true;
  }

  // BC and GAIL are built from a demonstrations set even to act (their weights do not depend on
  // it): the page's own set serves; without one, the module records its stand-in.
  demosForLoading(weights) {
    let name;
    try { name = this.wasm.Agent.checkpoint_info(weights).agent; } catch (_) { return undefined; }
    if (!this.kind(name)?.needs_demos) return undefined;
    const panel = this.demos();
    return panel.demos.len() ? panel.bytes() : undefined;
  }

  fly(key) {
    if (key.startsWith('run:')) this.runs.get(Number(key.slice(4)))?.fly();
    else if (key.startsWith('pretrained:')) this.flyPretrained(key.slice(11));
  }

  // Bars for the policy's view of the state on screen. Built with DOM calls, not markup, since
  // the page's CSP forbids inline style attributes.
  renderInsight(box, obs) {
    if (!this.flying) { box.hidden = true; return; }
    let view;
    try { view = this.flying.agent.policy_view(Float32Array.from(obs)); } catch (err) { box.textContent = errorText(err); return; }
    view = { q_values: view.q_values, probs: view.action_probs, mean: view.action_mean, value: view.value };
    const values = view.q_values || view.probs || view.mean || [];
    const isProb = !!view.probs;
    const title = view.q_values ? 'Q-values' : view.probs ? 'action probabilities' : 'action (mean)';
    const best = values.indexOf(Math.max(...values));
    const lo = isProb ? 0 : Math.min(...values, view.mean ? -1 : Infinity);
    const hi = isProb ? 1 : Math.max(...values, view.mean ? 1 : -Infinity);
    const bar = (label, v, frac, cls) => {
      const row = document.createElement('div');
      row.className = `bar${cls ? ` ${cls}` : ''}`;
      const name = document.createElement('span'); name.textContent = label;
      const track = document.createElement('span'); track.className = 'track';
      const fill = document.createElement('span'); fill.className = 'fill';
      fill.style.width = `${(Math.max(0, Math.min(1, frac)) * 100).toFixed(1)}%`;
      track.append(fill);
      const num = document.createElement('span'); num.className = 'num'; num.textContent = v;
      row.append(name, track, num);
      return row;
    };
    const h = document.createElement('h3');
    h.textContent = `${this.flying.label}: ${title}`;
    const rows = values.map((v, i) => bar(view.mean ? ['main', 'lateral'][i] : INSIGHT_LABELS[i],
      v.toFixed(isProb ? 2 : 1), (v - lo) / ((hi - lo) || 1), i === best && !view.mean ? 'best' : ''));
    if (Number.isFinite(view.value)) {
      const row = bar('value', view.value.toFixed(1), 0, 'value');
      row.querySelector('.track').remove();
      row.insertBefore(document.createElement('span'), row.lastChild);
      rows.push(row);
    }
    rows.push(...goalRows(this.flying.agent, obs));
    box.replaceChildren(h, ...rows);
  }

  // ---- pretrained -------------------------------------------------------------------------------

  setupPretrained(container, scoreBox) {
    this.scoreBox = scoreBox;
    container.replaceChildren(...this.pretrained.map(({ file, label }) => {
      const b = document.createElement('button');
      b.type = 'button';
      b.textContent = label;
      b.title = `pretrained/${file}.safetensors`;
      b.dataset.agent = file;
      b.onclick = () => this.flyPretrained(file);
      return b;
    }));
  }

  async flyPretrained(name) {
    let bytes;
    try {
      const res = await fetch(`pretrained/${name}.safetensors`);
      if (!res.ok) throw new Error(`the server answered ${res.status}`);
      bytes = new Uint8Array(await res.arrayBuffer());
    } catch (err) {
      this.notify(`Pretrained ${name.toUpperCase()} is not available: ${errorText(err)}`, 'error');
      return;
    }
    try {
      const info = this.wasm.Agent.checkpoint_info(bytes);
      const returns = [];
      const score = recordedScore(info.metadata);
      const recorded = score ? `recorded ${score}` : 'no recorded score';
      this.scoreBox.textContent = `${name.toUpperCase()}: ${recorded} · flying…`;
      this.flyWeights(`pretrained:${name}`, `Pretrained ${name.toUpperCase()}`, bytes, null, { onEpisode: (ep) => {
        returns.push(ep.ret);
        const mean = returns.reduce((a, b) => a + b, 0) / returns.length;
        this.scoreBox.textContent = `${name.toUpperCase()}: ${recorded} · here: last ${ep.ret.toFixed(1)}, mean ${mean.toFixed(1)} over ${returns.length} episode${returns.length === 1 ? '' : 's'}`;
        this.scoreBox.dataset.lastReturn = String(ep.ret);
        this.scoreBox.dataset.episodes = String(returns.length);
      } });
    } catch (err) {
      this.notify(`Pretrained ${name.toUpperCase()} could not be loaded: ${errorText(err)}`, 'error');
    }
  }
}

// One training run and its card in the panel.
class Run {
  constructor(trainer, { id, kindId, label, config, envConfig, demos, trainingSet, seed, colour }) {
    Object.assign(this, { trainer, id, kindId, label, config, envConfig, demos, trainingSet, seed, colour });
    this.state = 'starting';
    this.progress = null;
    this.checkpoint = null;        // last weights bytes the worker posted
    // Work done before the current worker's agent started counting: a restart from weights alone
    // (agents that cannot save their training state yet) continues the curve where the weights
    // were taken; a training-state checkpoint restores the counters themselves.
    this.base = 0;
    this.checkpointAt = 0;
    this.curve = { returns: [], losses: [], evals: [] };
    this.metricRows = [];          // [at, {name: value}] per chunk that reported metrics (CSV)
    this.worker = null;
    this.rounds = 0;               // HG-DAgger rounds: flights with take-overs learnt from
    this.pendingCorrections = [];  // flights waiting for a worker
    trainer.chart.addSeries(id, label, colour);
    this.buildCard();
  }

  get total() { return this.progress ? this.progress.total : 0; }

  // Position of a Progress on the run's axis (env steps; BC: updates).
  at(p) { return this.base + (p ? p.done : 0); }

  // HG-DAgger with the person as the expert: the worker stays alive after each round, and every
  // flight of this policy the person took over is the next round.
  get learnsFromCorrections() { return this.kindId === 'dagger' && !!this.config && this.config.expert === 'human'; }

  spawn(fromCheckpoint = false) {
    this.trainer.stopWarmUp();
    const worker = new Worker(new URL('./worker.js', import.meta.url), { type: 'module' });
    this.worker = worker;
    this.restarting = fromCheckpoint;
    this.base = 0;
    this.heardAt = performance.now();
    worker.onmessage = (e) => { this.heardAt = performance.now(); this.onMessage(e.data); };
    // An uncaught exception in the worker, or a script that fails to load.
    worker.onerror = (e) => { e.preventDefault(); this.died(e.message || 'the worker failed'); };
    worker.onmessageerror = () => this.died('the worker sent a message that could not be read');
    worker.postMessage({
      type: 'init', module: this.trainer.module, kind: this.kindId, config: this.config, envConfig: this.envConfig, seed: this.seed,
      demos: this.demos, weights: fromCheckpoint ? this.checkpoint : null,
    });
    this.setState('starting');
  }

  onMessage(msg) {
    switch (msg.type) {
      case 'ready':
        // A training-state checkpoint resumes its counters; weights alone start them at zero.
        if (this.restarting && msg.progress.done === 0) this.base = this.checkpointAt;
        // What was drawn after the checkpoint is trained again: it goes from the curve.
        if (this.restarting) this.trimCurve(this.checkpointAt);
        this.restarting = false;
        this.progress = msg.progress;
        this.worker.postMessage({ type: 'run' });
        this.setState('training');
        for (const bytes of this.pendingCorrections.splice(0)) this.worker.postMessage({ type: 'aggregate', demos: bytes });
        break;
      case 'aggregated':
        if (msg.added > 0) this.rounds++;
        this.save();
        this.renderStats();
        break;
      case 'progress': this.onProgress(msg.progress); break;
      case 'checkpoint':
      case 'snapshot':
      case 'done':
        this.checkpoint = msg.weights;
        this.checkpointAt = this.at(msg.progress);
        this.checkpointProgress = msg.progress;
        this.onProgress(msg.progress, false);
        this.save();
        if (msg.type === 'done') {
          this.setState('finished');
          // The aggregate lives in the worker's agent: a run that learns from the person's
          // corrections keeps it for the next round.
          if (!this.learnsFromCorrections) this.stopWorker();
          if (this.trainer.swapWeights(`run:${this.id}`, this.checkpoint, this.demos)) this.trainer.notify(`${this.label}: now flying the policy of round ${this.rounds}.`, 'ok', 2500);
          this.compareWithYou();
        }
        if (msg.type === 'snapshot' && this.pendingFly) { this.pendingFly = false; this.flyCheckpoint(); }
        break;
      case 'loaded': this.trainer.notify(`${this.label}: uploaded weights loaded.`, 'ok'); break;
      case 'error':
        if (msg.fatal) this.died(msg.message);
        else { this.error = msg.message; this.setState('stopped'); this.trainer.notify(`${this.label} stopped: ${msg.message}. Its last good weights are kept.`, 'error'); }
        break;
    }
  }

  onProgress(p, addPoints = true) {
    if (!p) return;
    this.progress = p;
    if (p.steps_per_second) this.rate = p.steps_per_second;
    // A run restarted from weights alone counts its budget again from zero: it ends where the
    // first worker would have.
    if (this.base > 0 && this.at(p) >= p.total && this.worker && !p.finished) this.worker.postMessage({ type: 'stop' });
    if (p.evaluation) this.evaluation = { ...p.evaluation, at: this.base + p.evaluation.at };
    if (addPoints) {
      const at = this.at(p);
      const byUpdates = p.unit === 'updates';
      const returns = (p.episodes || []).map((e) => [byUpdates ? at : this.base + e.at_env_step, e.ret]);
      const loss = p.metrics && p.metrics.loss;
      const losses = Number.isFinite(loss) ? [[at, loss]] : [];
      const evals = p.evaluation ? [[this.evaluation.at, p.evaluation.stats.mean, p.evaluation.stats.std]] : [];
      this.curve.returns.push(...returns);
      this.curve.losses.push(...losses);
      this.curve.evals.push(...evals);
      this.trainer.chart.add(this.id, returns, losses);
      this.trainer.chart.addEvals(this.id, evals);
      if (p.metrics && Object.keys(p.metrics).length) this.metricRows.push([at, p]);
    }
    this.scheduleStats();
  }

  trimCurve(at) {
    const keep = (rows) => rows.filter((r) => r[0] <= at);
    this.curve = { returns: keep(this.curve.returns), losses: keep(this.curve.losses), evals: keep(this.curve.evals) };
    this.metricRows = this.metricRows.filter((r) => r[0] <= at);
    if (this.evaluation && this.evaluation.at > at) this.evaluation = null;
    const { chart } = this.trainer;
    chart.removeSeries(this.id);
    chart.addSeries(this.id, this.label, this.colour);
    chart.add(this.id, this.curve.returns, this.curve.losses);
    chart.addEvals(this.id, this.curve.evals);
  }

  scheduleStats() {
    if (this.statsTimer) return;
    const wait = Math.max(0, (this.statsAt || -Infinity) + STATS_MS - performance.now());
    this.statsTimer = setTimeout(() => requestAnimationFrame(() => { this.statsTimer = null; this.renderStats(); }), wait);
  }

  // Paused runs are silent by design; starting and training ones must keep talking.
  checkAlive(now) {
    if (!this.worker || !(this.state === 'training' || this.state === 'starting')) return;
    if (now - this.heardAt > this.trainer.silentWorkerMs) {
      this.died(`no word from it for ${Math.round((now - this.heardAt) / 1000)} s`);
    }
  }

  died(message) {
    this.stopWorker();
    this.error = message;
    this.setState('crashed');
    this.trainer.notify(`${this.label}: the training worker died (${message}). Restart continues from its last checkpoint.`, 'error');
  }

  stopWorker() {
    if (this.worker) { this.worker.terminate(); this.worker = null; }
  }

  save() {
    if (this.removed) return;
    this.trainer.persist.saveRun(this.id, {
      id: this.id, kindId: this.kindId, label: this.label, config: this.config, envConfig: this.envConfig,
      seed: this.seed, colour: this.colour, weights: this.checkpoint, checkpointAt: this.checkpointAt, base: this.base,
      progress: this.progress, evaluation: this.evaluation, curve: packCurve(this.curve),
      demos: this.demos, trainingSet: this.trainingSet, rounds: this.rounds,
    });
  }

  restored(record) {
    this.checkpoint = record.weights;
    // Records saved before the worker forwarded Progress unchanged held the page's own view of it.
    const old = record.progress && record.progress.done === undefined;
    this.progress = old ? { ...record.progress, done: record.progress.steps, unit: record.progress.unit === 'updates' ? 'updates' : 'env_steps' } : record.progress;
    this.checkpointAt = record.checkpointAt ?? record.checkpointSteps ?? 0;
    this.base = record.base || 0;
    this.evaluation = record.evaluation || null;
    this.rounds = record.rounds || 0;
    this.curve = unpackCurve(record.curve);
    this.trainer.chart.add(this.id, this.curve.returns, this.curve.losses);
    this.trainer.chart.addEvals(this.id, this.curve.evals);
    this.setState(this.progress && this.progress.finished ? 'finished' : 'stopped');
    this.renderStats();
  }

  // ---- card -------------------------------------------------------------------------------------

  buildCard() {
    const card = document.createElement('div');
    card.className = 'run';
    card.dataset.run = String(this.id);
    card.style.setProperty('--c', this.colour);
    card.innerHTML = `
      <div class="title"><span class="name"></span><span class="state"></span></div>
      <progress max="1" value="0"></progress>
      <div class="stats"></div>
      <div class="stats eval"></div>
      <div class="stats metrics"></div>
      <div class="err" hidden></div>
      <div class="clone" hidden></div>
      <div class="buttons">
        <button type="button" class="small" data-act="pause">Pause</button>
        <button type="button" class="small" data-act="stop">Stop</button>
        <button type="button" class="small" data-act="restart" hidden>Restart from checkpoint</button>
        <button type="button" class="small" data-act="fly">Fly it</button>
        <button type="button" class="small" data-act="clone" hidden>Clone vs you</button>
        <button type="button" class="small" data-act="download">Download weights</button>
        <button type="button" class="small" data-act="csv">Download metrics (CSV)</button>
        <label class="button small">Upload weights<input type="file" accept=".safetensors" data-act="upload" hidden></label>
        <button type="button" class="small danger" data-act="remove">Remove</button>
      </div>`;
    card.querySelector('.name').textContent = this.label;
    if (this.trainingSet) {
      card.dataset.flights = String(this.trainingSet.flights);
      card.dataset.steps = String(this.trainingSet.steps);
    }
    const act = (name) => card.querySelector(`[data-act="${name}"]`);
    act('pause').onclick = () => this.togglePause();
    act('stop').onclick = () => { if (this.worker) this.worker.postMessage({ type: 'stop' }); };
    act('restart').onclick = () => this.restart();
    act('fly').onclick = () => this.fly();
    act('download').onclick = () => {
      if (!this.checkpoint) { this.trainer.notify(`${this.label} has no weights yet.`); return; }
      download(this.checkpoint, `lunar-${this.kindId}-run${this.id}.safetensors`);
    };
    act('csv').onclick = () => download(new TextEncoder().encode(this.metricsCsv()), `lunar-${this.kindId}-run${this.id}-metrics.csv`);
    act('upload').onchange = (e) => this.upload(e.target);
    act('clone').onclick = () => this.compareWithYou();
    act('clone').hidden = !this.yourFlights().length;
    act('remove').onclick = () => this.remove();
    this.card = card;
    $('runs').prepend(card);
  }

  remove() {
    this.stopWorker();
    clearTimeout(this.statsTimer);
    this.removed = true;
    this.card.remove();
    this.trainer.removeRun(this);
  }

  setState(state) {
    this.state = state;
    const el = this.card.querySelector('.state');
    el.textContent = state;
    el.classList.toggle('error', state === 'crashed');
    const alive = !!this.worker && (state === 'training' || state === 'paused' || state === 'starting');
    const btn = (n) => this.card.querySelector(`[data-act="${n}"]`);
    btn('pause').disabled = !alive;
    btn('pause').textContent = state === 'paused' ? 'Resume' : 'Pause';
    btn('stop').disabled = !alive;
    btn('restart').hidden = !(state === 'crashed' || state === 'stopped') || !this.checkpoint;
    const err = this.card.querySelector('.err');
    err.hidden = !(state === 'crashed' || (state === 'stopped' && this.error));
    err.textContent = this.error ? `Error: ${this.error}` : '';
    this.card.dataset.state = state;
    this.renderStats();
  }

  togglePause() {
    if (!this.worker) return;
    if (this.state === 'paused') { this.worker.postMessage({ type: 'run' }); this.setState('training'); }
    else { this.worker.postMessage({ type: 'pause' }); this.setState('paused'); }
  }

  restart() {
    if (!this.checkpoint) return;
    this.error = null;
    this.spawn(true);
  }

  renderStats() {
    const p = this.progress;
    if (!p) return;
    this.statsAt = performance.now();
    const at = this.at(p);
    const total = p.total || 1;
    const bar = this.card.querySelector('progress');
    bar.max = total;
    bar.value = Math.min(at, total);
    // The session's rate counts time spent training only (not pauses, not evaluations).
    const rate = this.rate || 0;
    const left = rate > 0 ? (p.total - at) / rate : NaN;
    const mean = this.trainer.chart.latestMean(this.id);
    const unit = p.unit === 'updates' ? 'updates' : 'env steps';
    const parts = [`${at.toLocaleString()} / ${(p.total || 0).toLocaleString()} ${unit}`];
    if (this.trainingSet) parts.push(`learns from ${plural(this.trainingSet.flights, 'flight')}, ${plural(this.trainingSet.steps, 'step')}`);
    if (this.learnsFromCorrections) parts.push(`round ${this.rounds} (fly it and take over where it goes wrong: each flight with take-overs is a round)`);
    if (this.state === 'training' && rate > 0) parts.push(`${Math.round(rate).toLocaleString()}/s`, `${formatTime(left)} left`);
    if (mean !== null) parts.push(`training mean ${mean.toFixed(1)}`);
    setText(this.card.querySelector('.stats'), parts.join(' · '));

    const e = this.evaluation;
    const evalBox = this.card.querySelector('.eval');
    const solved = !!e && e.stats.mean >= this.trainer.solvedReturn;
    setText(evalBox, e ? `greedy evaluation at ${e.at.toLocaleString()}: ${e.stats.mean.toFixed(1)} ± ${e.stats.std.toFixed(1)} over ${e.stats.episodes} episodes`
      + (e.stats.goal_success !== undefined && e.stats.goal_success !== null ? `, goal reached ${Math.round(100 * e.stats.goal_success)}%` : '')
      + (solved ? ' · solved' : '') : 'greedy evaluation: not yet');
    evalBox.classList.toggle('solved', solved);
    this.card.dataset.solved = String(solved);
    if (e) evalBox.dataset.mean = String(e.stats.mean);

    const metrics = metricsOf(p, this.lastMetrics);
    // Checkpoint messages carry the agent's own Progress, without the session's clock figures.
    if (metrics.steps_per_s === undefined && rate > 0) metrics.steps_per_s = rate;
    if (Object.keys(p.metrics || {}).length) this.lastMetrics = p.metrics;
    setText(this.card.querySelector('.metrics'), Object.entries(metrics).map(([k, v]) => `${k} ${formatNumber(v)}`).join(' · '));
    if (this.checkpoint && !this.pilotRegistered) {
      this.trainer.registerPilot(`run:${this.id}`, `${this.label} (current policy)`);
      this.pilotRegistered = true;
    }
  }

  // Every figure the run reported, one row per chunk that updated, as CSV: episodes and
  // evaluations too, each kind of row filling its own columns.
  metricsCsv() {
    const names = [...new Set(this.metricRows.flatMap(([, p]) => Object.keys(metricsOf(p))))].sort();
    const header = ['kind', 'step', 'episode_return', 'eval_mean', 'eval_std', ...names];
    const rows = [
      ...this.curve.returns.map(([step, ret]) => ['episode', step, ret]),
      ...this.curve.evals.map(([step, m, sd]) => ['evaluation', step, '', m, sd]),
      ...this.metricRows.map(([step, p]) => { const m = metricsOf(p); return ['update', step, '', '', '', ...names.map((n) => m[n] ?? '')]; }),
    ].sort((a, b) => a[1] - b[1]);
    return [header, ...rows].map((r) => r.join(',')).join('\n') + '\n';
  }

  // The person's own flights in this run's training set (none for agents without demonstrations).
  yourFlights() {
    try { return yourFlights(this.trainer.wasm, this.demos); } catch (_) { return []; }
  }

  // "Your clone vs you": the latest weights fly the seeds of the person's flights it learnt from.
  async compareWithYou() {
    const flights = this.yourFlights();
    if (!flights.length || !this.checkpoint) return;
    const box = this.card.querySelector('.clone');
    box.hidden = false;
    box.dataset.state = 'flying';
    box.textContent = `Flying your ${flights.length} seeds with ${this.label}…`;
    try {
      const episodes = await flySeeds(this.trainer.module, this.checkpoint, this.demos, flights.map((f) => f.seed));
      renderCloneTable(box, flights, episodes);
      box.dataset.state = 'done';
    } catch (err) {
      box.textContent = `Your clone could not fly: ${errorText(err)}`;
      box.dataset.state = 'failed';
    }
  }

  // Flies the newest weights: asks a live worker for a snapshot, else uses the last checkpoint.
  fly() {
    if (this.worker && this.state !== 'crashed') {
      this.pendingFly = true;
      this.worker.postMessage({ type: 'snapshot' });
    } else if (this.checkpoint) {
      this.flyCheckpoint();
    } else {
      this.trainer.notify(`${this.label} has no weights yet.`);
    }
  }

  flyCheckpoint() {
    try {
      this.trainer.flyWeights(`run:${this.id}`, `${this.label} (current policy)`, this.checkpoint, this.demos, {
        learnsFromCorrections: this.learnsFromCorrections,
        onEpisode: (episode) => this.flown(episode),
      });
    } catch (err) {
      this.trainer.notify(`${this.label}: could not fly these weights: ${errorText(err)}`, 'error');
    }
  }

  // A flight of this policy ended. One the person took over is an HG-DAgger round.
  flown(episode) {
    if (!this.learnsFromCorrections || !episode.takeovers || !episode.flightBytes) return;
    if (this.worker && this.state !== 'crashed') {
      this.worker.postMessage({ type: 'aggregate', demos: episode.flightBytes });
      this.setState('training');
    } else if (this.checkpoint) {
      // The worker is gone (finished before a reload, crashed): a new one starts from the last
      // weights and the flight follows. Corrections of earlier rounds live in those weights only.
      this.pendingCorrections.push(episode.flightBytes);
      if (!this.worker) this.spawn(true);
    }
  }

  // Uploaded weights are checked on a scratch agent first; a bad file changes nothing.
  async upload(input) {
    const file = await readFile(input);
    if (!file) return;
    const { wasm } = this.trainer;
    let probe;
    try {
      probe = new wasm.Agent(this.kindId, this.config, this.envConfig, 0, this.demos || undefined);
      probe.load(file.bytes);
    } catch (err) {
      this.trainer.notify(`${file.name} does not fit ${this.label}: ${errorText(err)}. The run's weights are unchanged.`, 'error');
      return;
    } finally {
      if (probe) probe.free();
    }
    this.checkpoint = file.bytes;
    if (this.worker) this.worker.postMessage({ type: 'load', weights: file.bytes });
    this.save();
    this.renderStats();
    if (this.trainer.flying && this.trainer.flying.key === `run:${this.id}`) this.flyCheckpoint();
    else this.trainer.notify(`${this.label}: weights from ${file.name} loaded.`, 'ok');
  }
}

// The stored curve is two flat Float64Arrays (step, value, step, value, ...): IndexedDB copies one
// block of numbers much faster than thousands of two-element arrays, and the copy happens on the
// main thread at every checkpoint.
function packCurve(curve) {
  const pack = (rows) => Float64Array.from(rows.flat());
  return { returns: pack(curve.returns), losses: pack(curve.losses), evals: pack(curve.evals) };
}

function unpackCurve(stored) {
  const unpack = (v, width) => {
    if (!v) return [];
    if (Array.isArray(v)) return v;          // records saved before the curve was packed
    const rows = [];
    for (let i = 0; i + width - 1 < v.length; i += width) rows.push(Array.from(v.subarray(i, i + width)));
    return rows;
  };
  return { returns: unpack(stored && stored.returns, 2), losses: unpack(stored && stored.losses, 2), evals: unpack(stored && stored.evals, 3) };
}

function setText(el, text) {
  if (el.textContent !== text) el.textContent = text;
}

// The scalars of one Progress for the card and the CSV: the agent's metrics (the last ones
// reported when this chunk ran no update), then ε, entropy and the learning rate where it has them.
function metricsOf(p, previous = {}) {
  const out = { ...(Object.keys(p.metrics || {}).length ? p.metrics : previous) };
  if (p.epsilon !== null && p.epsilon !== undefined) out['ε'] = p.epsilon;
  if (p.entropy !== null && p.entropy !== undefined && out.entropy === undefined) out.entropy = p.entropy;
  if (Number.isFinite(p.learning_rate)) out.learning_rate = p.learning_rate;
  if (Number.isFinite(p.steps_per_second)) out.steps_per_s = p.steps_per_second;
  return out;
}

const formatNumber = (v) => (Number.isInteger(v) && Math.abs(v) < 1e6 ? String(v) : Number(v).toPrecision(3));

function formatTime(s) {
  if (!Number.isFinite(s) || s < 0) return '–';
  if (s < 90) return `${Math.round(s)} s`;
  return `${Math.floor(s / 60)} min ${Math.round(s % 60)} s`;
}

// The evaluation figures a pretrained file carries in its header, whatever the key they sit under.
function recordedScore(metadata) {
  for (const [key, value] of Object.entries(metadata || {})) {
    if (value && typeof value === 'object' && Number.isFinite(value.mean)) {
      const std = Number.isFinite(value.std) ? ` ± ${value.std.toFixed(0)}` : '';
      const n = value.episodes ? ` over ${value.episodes} episodes` : '';
      return `${key}: mean ${value.mean.toFixed(1)}${std}${n}`;
    }
  }
  return null;
}
