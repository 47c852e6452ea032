// The training panel: the agent menu and hyperparameter form (from the module's agent registry),
// starting runs (each one a Run, www/run.js: its worker, state and card) and experiments (one
// configuration over several seeds, www/experiment.js: a Run per seed, as many training at once
// as the machine has cores, the rest queued), the shared chart,
// flying a policy on the canvas (a run's current one, pretrained weights) and its insight view.

import { RUN_COLOURS } from './chart.js';
import { $, errorText, plural } from './dom.js';
import { buildForm, readForm, valueAt } from './hparams-form.js';
import { goalRows } from './goal.js';
import { FromWorker, toWorker } from './protocol.js';
import { startWorker } from './workers.js';
import { Run } from './run.js';
import { Experiment } from './experiment.js';
import { Compare } from './compare.js';

// A training worker posts after every chunk (~0.1 s) and checkpoints every 2 s. One that has said
// nothing for this long was killed (out of memory, the browser reclaiming it) or is stuck: it is
// reported like a crash and can be restarted from its last checkpoint.
const SILENT_WORKER_MS = 60000;

// The page's policy for experiments: their runs train one per core, so more seeds than four rounds
// of the machine's cores would keep a tab busy for hours and hold every run's curve and weights in
// memory; larger experiments are for `lunar experiment`.
const SEED_ROUNDS_PER_CORE = 4;
const CORES = Math.max(1, navigator.hardwareConcurrency || 2);

export class Trainer {
  constructor({ wasm, module, chart, flight, notify, demos, envConfig, persist }) {
    Object.assign(this, { wasm, module, chart, flight, notify, demos, envConfig, persist });
    this.runs = new Map();
    this.experiments = new Map();
    this.nextExperimentId = 1;
    this.cores = CORES;
    this.maxSeeds = SEED_ROUNDS_PER_CORE * CORES;
    // The statistics over an experiment's runs are the module's.
    this.stats = { curve: (runs) => wasm.experiment_curve(runs), summary: (runs) => wasm.experiment_summary(runs) };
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
    // The insight bars' labels: the discrete actions, or the continuous action's axes.
    this.envInfo = wasm.env_info();
    const select = $('agent-kind');
    select.replaceChildren(...this.kinds.map((k) => new Option(k.label, k.id)));
    select.onchange = () => this.buildForm({ presetOfAgent: true });
    $('agent-preset').onchange = () => this.buildForm();
    $('hparams-reset').onclick = () => this.buildForm();
    $('start').onclick = () => this.start();
    $('seeds').max = String(this.maxSeeds);
    $('seeds').title = `Training seeds: 1 trains one run; more train the same configuration once per seed (s, s+1, …), ${plural(CORES, 'run')} at a time on this machine, the others queued, and show the runs' median with their interquartile band. At most ${this.maxSeeds} here.`;
    $('seeds').oninput = () => this.checkSeeds(false);
    this.compare = new Compare(this);
    // One rollout worker per core the page does not need for itself.
    $('rollout-workers').max = String(registry.max_rollout_workers);
    $('rollout-workers').value = String(Math.max(1, Math.min(registry.max_rollout_workers, (navigator.hardwareConcurrency || 2) - 1)));
    this.buildForm({ presetOfAgent: true });
    this.warmUp();
  }

  // The browser first runs wasm with a quick baseline compiler and re-compiles the code that turns
  // out hot with its optimising compiler, on background threads. For the training code that is
  // about a second of CPU, which would fall into the first seconds of the first run, competing
  // with the animation for the CPUs exactly when the student starts watching. So once the page is
  // up, a throwaway worker runs each agent's update a few hundred times (tiny rollouts, so updates
  // come at once) and is dropped; a run started meanwhile stops it, since a run warms its own code.
  // The registry names the agents to warm and their tiny-rollout settings (`warm_up`).
  warmUp() {
    const agents = this.kinds.filter((k) => k.warm_up).map((k) => ({ kind: k.id, config: k.warm_up }));
    document.body.dataset.warm = 'warming';
    // A warm-up that fails costs nothing but the speed-up: the runs report their own errors.
    const end = (state) => { if (this.warmWorker === worker) this.endWarmUp(state); };
    const worker = startWorker({ onMessage: (data) => end(data.type === FromWorker.WARMED ? 'done' : 'failed'), onFailure: () => end('failed') });
    this.warmWorker = worker;
    worker.postMessage(toWorker.warm({ module: this.module, agents, envConfig: this.envConfig(), msPerAgent: 1500 }));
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

  // The form of the chosen agent, filled from its chosen preset (`presetOfAgent`: the agent changed,
  // so the preset menu starts at the one the registry makes the page's default).
  buildForm({ presetOfAgent = false } = {}) {
    const kind = this.kind($('agent-kind').value);
    $('agent-about').textContent = kind.about;
    const presets = kind.presets || [];
    const menu = $('agent-preset');
    if (presetOfAgent) {
      menu.replaceChildren(...presets.map((p) => new Option(p.name, p.name)));
      const start = presets.find((p) => p.page_default) || presets[0];
      if (start) menu.value = start.name;
    }
    $('preset-label').hidden = presets.length === 0;
    const preset = presets.find((p) => p.name === menu.value);
    buildForm($('hparams'), preset ? { ...kind, defaults: preset.config } : kind, () => this.validateForm());
    // What the preset changes, marked in the form and said in words.
    const changed = preset ? kind.params.map((p) => p.name).filter((name) => JSON.stringify(valueAt(preset.config, name)) !== JSON.stringify(valueAt(kind.defaults, name))) : [];
    for (const name of changed) $('hparams').querySelector(`.field[data-name="${CSS.escape(name)}"]`)?.classList.add('from-preset');
    $('preset-about').hidden = !preset;
    $('preset-about').textContent = preset ? `Preset “${preset.name}”: ${preset.about}.${changed.length ? ` It sets ${changed.join(', ')} (marked in the form).` : ' It is the defaults.'}` : '';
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
    const seeds = this.checkSeeds(true);
    if (seeds === null) return;
    const kind = this.kind($('agent-kind').value);
    return seeds === 1 ? this.launch(kind, config) : this.launchExperiment(kind, config, seeds);
  }

  // Fills the form with `config` (hyperparameters over agent `kindId`'s defaults: a study's best
  // trial, www/tune.js) and starts one run of exactly it: one seed, in one worker (a rollout split
  // over workers would change what it learns).
  startWith(kindId, config) {
    const kind = this.kind(kindId);
    $('agent-kind').value = kindId;
    $('agent-about').textContent = kind.about;
    buildForm($('hparams'), { ...kind, defaults: { ...kind.defaults, ...config } }, () => this.validateForm());
    $('rollout-workers').value = '1';
    $('seeds').value = '1';
    this.checkSeeds(false);
    return this.start();
  }

  // The Seeds field as a count, or null after saying what is wrong with it (`tell`: as a message
  // too, not only next to the field).
  checkSeeds(tell) {
    const field = $('seeds');
    const text = field.value.trim();
    const n = Number(text);
    let problem = null;
    if (!/^\d+$/.test(text) || !Number.isSafeInteger(n)) problem = `"${text}" is not a number of seeds: give a whole number from 1 to ${this.maxSeeds}`;
    else if (n < 1) problem = `an experiment needs at least 1 seed (${n} given)`;
    else if (n > this.maxSeeds) problem = `${n} seeds is more than this page runs (at most ${this.maxSeeds}: ${SEED_ROUNDS_PER_CORE} rounds of this machine's ${plural(CORES, 'core')}); the command line's \`lunar experiment\` runs more`;
    const label = field.closest('label');
    label.classList.toggle('invalid', !!problem);
    $('seeds-error').hidden = !problem;
    $('seeds-error').textContent = problem || '';
    if (problem && tell) this.notify(`Seeds: ${problem}.`, 'error');
    return problem ? null : n;
  }

  // The form's hyperparameters when it shows agent `id` (null: they are not valid), else its
  // defaults.
  configFor(id) {
    return $('agent-kind').value === id ? this.validateForm() : { ...this.kind(id).defaults };
  }

  // Starts a run of `kind` with hyperparameters `form`, on the flights the demonstrations panel selects when it
  // learns from demonstrations (null: there are none); `expert`: a policy checkpoint that labels
  // for it (DAgger).
  launch(kind, form, { label = kind.label, expert = null } = {}) {
    // The module puts the rollout worker count where the agent has a PPO rollout (PPO, GAIL's
    // generator); other agents' hyperparameters come back unchanged.
    const workers = Math.max(1, Math.round(Number($('rollout-workers').value)) || 1);
    const config = workers > 1 ? this.wasm.Agent.with_rollout_shards(kind.id, form, workers) : form;
    const verdict = this.wasm.Agent.validate(kind.id, config);
    if (verdict) {
      this.notify(`Rollout workers: ${verdict.message}`, 'error');
      return;
    }
    let demos = null;
    let trainingSet = null;
    if (kind.needs_demos) {
      // Exactly the flights the demonstrations panel shows as selected (included, and passing
      // its filter).
      const set = this.demoSet(kind);
      if (!set) return;
      ({ demos, trainingSet } = set);
    }
    const run = this.newRun(kind.id, label, config, this.envConfig(), demos, trainingSet, expert);
    run.spawn();
    return run;
  }

  // The flights an agent that learns from demonstrations trains on, or null after saying there are none.
  demoSet(kind) {
    const set = this.demos().selection(true);
    if (set.flights) return { demos: set.bytes, trainingSet: { flights: set.flights, steps: set.steps } };
    this.notify(`${kind.label} learns from demonstrations: fly a few flights or record the heuristic first (or widen the filter: none of your flights is selected).`, 'error');
    return null;
  }

  // `seeds` runs of `kind` with hyperparameters `form`, training seeds s, s+1, … (s: the first
  // run's number, as a single run's seed is its number). Each trains in one worker, without rollout
  // workers: the machine's cores go to the seeds.
  launchExperiment(kind, form, seeds) {
    const verdict = this.wasm.Agent.validate(kind.id, form);
    if (verdict) { this.notify(`Hyperparameters: ${verdict.message}`, 'error'); return null; }
    let set = { demos: null, trainingSet: null };
    if (kind.needs_demos) {
      set = this.demoSet(kind);
      if (!set) return null;
    }
    const firstSeed = this.nextId;
    const experiment = new Experiment(this, {
      id: this.nextExperimentId++, label: kind.label, kindId: kind.id, seeds, firstSeed,
      colour: RUN_COLOURS[(firstSeed - 1) % RUN_COLOURS.length],
    });
    this.experiments.set(experiment.id, experiment);
    for (let k = 0; k < seeds; k++) {
      const run = this.newRun(kind.id, kind.label, form, this.envConfig(), set.demos, set.trainingSet, null, experiment);
      experiment.add(run);
      run.setState('queued');
      run.save();
    }
    this.pump();
    return experiment;
  }

  newRun(kindId, label, config, envConfig, demos, trainingSet = null, expert = null, experiment = null) {
    const id = this.nextId++;
    const run = new Run(this, {
      id, kindId, label: `${label} #${id}`, config, envConfig, demos, trainingSet, expert, experiment,
      seed: id, colour: experiment ? experiment.colour : RUN_COLOURS[(id - 1) % RUN_COLOURS.length],
    });
    this.runs.set(id, run);
    return run;
  }

  experimentsBox() { return $('runs'); }

  // A run changed state: a queued run may start on the core it left, and its experiment's card
  // follows.
  runChanged(run) {
    if (run.experiment) run.experiment.changed();
    this.pump();
  }

  // Queued runs start, oldest first, while fewer runs hold a worker than the machine has cores.
  pump() {
    if (this.pumping) return;
    this.pumping = true;
    try {
      const holding = () => [...this.runs.values()].filter((r) => r.worker && ['starting', 'training', 'paused'].includes(r.state)).length;
      for (const run of this.runs.values()) {
        if (holding() >= this.cores) break;
        if (run.state !== 'queued' || run.removed) continue;
        if (run.checkpoint) run.restart(); else run.spawn();
      }
    } finally {
      this.pumping = false;
    }
  }

  // The runs of an experiment that did not finish train again: from their last checkpoint where
  // they have one.
  continueExperiment(experiment) {
    for (const run of experiment.members) {
      if (run.state === 'finished' || run.worker) continue;
      run.error = null;
      run.setState('queued');
    }
    this.pump();
  }

  stopExperiment(experiment) {
    for (const run of experiment.members) {
      if (run.state === 'queued') run.setState('stopped');
      else if (run.worker && run.state !== 'finished') run.worker.postMessage(toWorker.stop());
    }
  }

  experimentRemoved(experiment) {
    this.experiments.delete(experiment.id);
    this.compare.refreshChoices();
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
    const experiment = record.experiment ? this.restoreExperiment(record.experiment) : null;
    const run = new Run(this, { ...record, experiment });
    this.runs.set(record.id, run);
    if (experiment) experiment.add(run);
    run.restored(record);
  }

  // The experiment a restored run belongs to, rebuilt from the first of its runs read back.
  restoreExperiment(meta) {
    let experiment = this.experiments.get(meta.id);
    if (!experiment) {
      experiment = new Experiment(this, meta);
      this.experiments.set(meta.id, experiment);
      this.nextExperimentId = Math.max(this.nextExperimentId, meta.id + 1);
    }
    return experiment;
  }

  envChanged() {
    // Runs keep the settings they were started with; a policy on the canvas keeps flying.
  }

  removeAll() {
    for (const run of [...this.runs.values()]) run.remove();
  }

  removeRun(run) {
    this.runs.delete(run.id);
    if (run.experiment) run.experiment.detach(run);
    this.compare.refreshChoices();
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
    const labels = view.mean ? this.envInfo.continuous_action_labels : this.envInfo.discrete_action_labels;
    const rows = values.map((v, i) => bar(labels[i],
      v.toFixed(isProb ? 2 : 1), (v - lo) / ((hi - lo) || 1), i === best && !view.mean ? 'best' : ''));
    if (Number.isFinite(view.value)) {
      const row = bar('value', view.value.toFixed(1), 0, 'value');
      row.querySelector('.track').remove();
      row.insertBefore(document.createElement('span'), row.lastChild);
      rows.push(row);
    }
    rows.push(...goalRows(this.flying.agent, obs, this.envInfo.obs_index));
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
