// The Tune panel: a hyperparameter study of one agent run in the page. The study itself (its
// space, the sampler's next trial, the pruner's verdicts, the objective, the best trial, the
// parameters' importance, the study file) is the module's `TuneStudy` (src/study.rs over
// src/tune); each trial trains in a training worker of its own (www/worker.js, TRIAL) as the
// module's `TuneTrial`, the same code `lunar tune` runs. This file lays out the form, hands trials
// to workers, forwards their evaluations to the study and draws what the study says. The study
// file is kept in IndexedDB after every event, so a reload loses nothing: the trials that were
// running then run again from scratch when the study resumes.

import { $, download, readFile, errorText, plural } from './dom.js';
import { FromWorker, toWorker } from './protocol.js';
import { startWorker } from './workers.js';
import { storage } from './storage.js';

const STORE_KEY = 'tune:study';
const RENDER_MS = 250;
const MAX_WORKERS = 16;
const MAX_TRIALS = 10000;
const CORES = Math.max(1, navigator.hardwareConcurrency || 2);

const el = (tag, props = {}, ...children) => {
  const node = Object.assign(document.createElement(tag), props);
  node.append(...children);
  return node;
};
const label = (text, input, title) => { const l = el('label', { title: title || '' }, `${text} `, input); return l; };
const fmt = (v, digits = 1) => (Number.isFinite(v) ? v.toFixed(digits) : '–');
const show = (v) => (typeof v === 'string' ? v : JSON.stringify(v));
const numberText = (v) => (typeof v === 'number' && !Number.isInteger(v) ? Number(v.toPrecision(4)).toString() : show(v));

export class TunePanel {
  // `trainer`: the training panel (www/train.js), for the agents' registry entries and "Train
  // with the best"; `module`: the compiled wasm module every worker shares.
  constructor({ wasm, module, trainer, notify, root }) {
    Object.assign(this, { wasm, module, trainer, notify, root });
    this.study = null;          // the TuneStudy
    this.meta = null;           // { nTrials, workers } of the study
    this.state = 'none';        // none | running | stopped | finished
    this.active = new Map();    // trial number -> { ask, worker, progress }
    this.sort = { key: 'number', dir: 1 };
    this.defaults = wasm.tune_defaults(20000);
    this.build();
    // A trial's worker posts after every chunk and every evaluation; one silent for as long as a
    // run's worker may be (www/train.js) was killed or is stuck: its trial fails, saying so.
    setInterval(() => {
      const now = performance.now();
      for (const t of [...this.active.values()]) {
        if (now - t.heardAt > this.trainer.silentWorkerMs) this.ended(t, 'failed', `its worker said nothing for ${Math.round((now - t.heardAt) / 1000)} s`);
      }
    }, 1000);
  }

  // ---- the form ---------------------------------------------------------------------------------

  build() {
    const r = this.root;
    r.replaceChildren();
    const agent = el('select', { id: 'tune-agent' });
    agent.replaceChildren(...this.defaults.agents.map((n) => new Option(this.trainer.kind(n)?.label || n, n)));
    agent.value = this.defaults.agents.includes('ppo') ? 'ppo' : this.defaults.agents[0];
    agent.onchange = () => this.buildSpace();
    const num = (id, value, title) => el('input', { id, type: 'number', value: String(value), step: '1', min: '1', title });
    const trials = num('tune-trials', 20, 'Trials in the study');
    const steps = num('tune-steps', 100000, 'Env steps each trial trains for (its total_steps)');
    const every = num('tune-eval-every', 20000, 'A greedy evaluation every this many env steps: the intermediate values the pruner judges');
    every.onchange = () => this.buildKnobs();
    const workers = num('tune-workers', CORES, `Trials trained at once, one worker (one core) each; this machine has ${plural(CORES, 'core')}`);
    workers.max = String(MAX_WORKERS);
    const seed = el('input', { id: 'tune-seed', type: 'number', value: '0', min: '0', step: '1', title: 'The study\'s seed: the sampler\'s draws for trial n, and trial n trains with seeds from seed + n × (seeds per trial) on' });
    const lastK = num('tune-last-k', this.defaults.last_k, 'The objective: the mean of a trial\'s last this many greedy evaluations (1: its final evaluation)');
    const enqueueDefaults = el('input', { id: 'tune-enqueue-defaults', type: 'checkbox', title: 'Trial 0 trains with the agent\'s defaults (on the searched parameters), so the study measures them under its own objective and the sampler learns from them' });
    const seedsPerTrial = num('tune-seeds-per-trial', 1, 'Training seeds per trial: a trial\'s value at each evaluation is the mean of its seeds\' runs (trained one after the other in its worker), so the study judges configurations rather than one seed\'s luck');
    const sampler = el('select', { id: 'tune-sampler' });
    sampler.replaceChildren(...Object.keys(this.defaults.samplers).map((n) => new Option(n, n)));
    sampler.value = this.defaults.samplers.tpe ? 'tpe' : sampler.options[0].value;
    const pruner = el('select', { id: 'tune-pruner' });
    pruner.replaceChildren(...Object.keys(this.defaults.pruners).map((n) => new Option(n, n)));
    pruner.value = this.defaults.pruners.median ? 'median' : pruner.options[0].value;
    sampler.onchange = pruner.onchange = () => this.buildKnobs();
    const extra = el('textarea', { id: 'tune-space-extra', rows: 2, placeholder: '{"n_envs": 8}', spellcheck: false });
    const start = el('button', { id: 'tune-start', type: 'button', className: 'primary', textContent: 'Start study' });
    start.onclick = () => this.startStudy();
    const upload = el('input', { type: 'file', accept: '.json,application/json', hidden: true, id: 'tune-upload' });
    upload.onchange = () => this.uploadStudy(upload);
    r.append(
      el('p', { className: 'hint', textContent: 'Trials train on Gymnasium\'s default environment, each in a worker of its own. The objective is the mean of a trial\'s last greedy evaluations (as many as "Objective: last" says); see docs/tuning.md.' }),
      el('div', { className: 'row' }, label('Agent', agent), label('Trials', trials), label('Steps per trial', steps), label('Evaluate every', every)),
      el('div', { className: 'row' }, label('Workers', workers), label('Seed', seed), label('Seeds per trial', seedsPerTrial), label('Sampler', sampler), label('Pruner', pruner)),
      el('div', { className: 'row' }, label('Objective: last', lastK), label('Trial 0: the defaults', enqueueDefaults)),
      el('div', { className: 'row knobs', id: 'tune-knobs' }),
      el('details', { className: 'tune-space-box', open: true }, el('summary', { textContent: 'Search space' }),
        el('p', { className: 'hint', textContent: 'Each parameter\'s default range is the agent registry\'s: narrow or widen it, or fix the parameter. Untick values to leave them out.' }),
        el('div', { id: 'tune-space', className: 'tune-space' }),
        label('More entries (JSON, as a lunar tune --space file; they win over the rows)', extra)),
      el('div', { className: 'row' }, start, el('label', { className: 'button small' }, 'Upload a study file', upload)),
      el('p', { id: 'tune-error', className: 'error', role: 'alert', hidden: true }),
      el('div', { id: 'tune-study', className: 'tune-study', hidden: true }),
    );
    this.buildKnobs();
    this.buildSpace();
  }

  // The sampler's and pruner's own settings, one field per number in the module's default object.
  buildKnobs() {
    this.defaults = this.wasm.tune_defaults(Number($('tune-eval-every').value) || 1);
    const box = $('tune-knobs');
    const fields = [];
    for (const [what, name] of [['sampler', $('tune-sampler').value], ['pruner', $('tune-pruner').value]]) {
      for (const [key, value] of Object.entries(this.defaults[`${what}s`][name] || {})) {
        if (key === 'kind' || typeof value !== 'number') continue;
        const input = el('input', { type: 'number', value: String(value), step: 'any' });
        input.dataset.knob = `${what}.${key}`;
        fields.push(label(`${name} ${key.replace(/_/g, ' ')}`, input));
      }
    }
    box.replaceChildren(...fields);
  }

  // One row per parameter of the registry's default space, its doc from the registry entry.
  buildSpace() {
    const agent = $('tune-agent').value;
    const kind = this.trainer.kind(agent);
    const space = this.wasm.tune_space(agent);
    const docOf = (name) => kind.params.find((p) => p.name === name)?.doc || '';
    const defaultOf = (name) => name.split('.').reduce((n, k) => (n == null ? undefined : n[k]), kind.defaults);
    const rows = space.map((d) => {
      const row = el('div', { className: 'tune-dim' });
      row.dataset.name = d.name;
      row.dataset.kind = d.kind;
      const mode = el('select', { className: 'mode' });
      mode.replaceChildren(new Option('search', 'search'), new Option('fix at', 'fix'));
      const search = el('span', { className: 'search' });
      if (d.kind === 'categorical') {
        search.append(...d.values.map((v) => {
          const box = el('input', { type: 'checkbox', checked: true });
          box.dataset.value = JSON.stringify(v);
          return el('label', { className: 'check small' }, box, ` ${show(v)}`);
        }));
      } else {
        const low = el('input', { className: 'low', type: 'text', value: String(d.low), inputMode: 'decimal' });
        const high = el('input', { className: 'high', type: 'text', value: String(d.high), inputMode: 'decimal' });
        const log = el('input', { className: 'log', type: 'checkbox', checked: d.log });
        search.append(low, ' to ', high, ' ', el('label', { className: 'check small' }, log, ' log'));
      }
      const fixed = el('input', { className: 'fixed', type: 'text', value: show(defaultOf(d.name)), hidden: true });
      mode.onchange = () => { search.hidden = mode.value !== 'search'; fixed.hidden = mode.value !== 'fix'; };
      const name = el('span', { className: 'name', textContent: d.name, title: docOf(d.name) });
      row.append(name, mode, search, fixed, el('span', { className: 'doc', textContent: docOf(d.name) }));
      return row;
    });
    $('tune-space').replaceChildren(...rows);
  }

  // The space file the form stands for (the format `lunar tune --space` reads), as text.
  spaceFile() {
    const entries = {};
    for (const row of $('tune-space').querySelectorAll('.tune-dim')) {
      const name = row.dataset.name;
      if (row.querySelector('.mode').value === 'fix') {
        const text = row.querySelector('.fixed').value.trim();
        try { entries[name] = JSON.parse(text); } catch (_) { entries[name] = text; }
      } else if (row.dataset.kind === 'categorical') {
        entries[name] = { values: [...row.querySelectorAll('.search input:checked')].map((b) => JSON.parse(b.dataset.value)) };
      } else {
        // A bound that is no number goes on as text, for the module to name it.
        const bound = (cls) => { const t = row.querySelector(cls).value.trim(); return t !== '' && Number.isFinite(Number(t)) ? Number(t) : t; };
        entries[name] = { low: bound('.low'), high: bound('.high'), log: row.querySelector('.log').checked };
      }
    }
    const extraText = $('tune-space-extra').value.trim();
    if (extraText) {
      let extra;
      try { extra = JSON.parse(extraText); } catch (err) { throw new Error(`the extra space entries are not JSON: ${errorText(err)}`); }
      if (!extra || typeof extra !== 'object' || Array.isArray(extra)) throw new Error('the extra space entries must be a JSON object of parameters, as in a space file');
      Object.assign(entries, extra);
    }
    return JSON.stringify(entries);
  }

  settingsFromForm() {
    const int = (id, what, lo, hi) => {
      const text = $(id).value.trim();
      const n = Number(text);
      if (!/^\d+$/.test(text) || !Number.isSafeInteger(n) || n < lo || n > hi) throw new Error(`${what}: "${text}" is not a whole number from ${lo} to ${hi}`);
      return n;
    };
    const nTrials = int('tune-trials', 'trials', 1, MAX_TRIALS);
    const workers = int('tune-workers', 'workers', 1, MAX_WORKERS);
    const knobs = { sampler: {}, pruner: {} };
    for (const input of $('tune-knobs').querySelectorAll('input')) {
      const [what, key] = input.dataset.knob.split('.');
      const text = input.value.trim();
      knobs[what][key] = text === '' || !Number.isFinite(Number(text)) ? text : Number(text);
    }
    const number = (id) => { const t = $(id).value.trim(); return t !== '' && Number.isFinite(Number(t)) ? Number(t) : t; };
    const settings = {
      agent: $('tune-agent').value,
      steps: number('tune-steps'),
      eval_every: number('tune-eval-every'),
      eval_episodes: this.defaults.eval_episodes,
      last_k: number('tune-last-k'),
      seed: number('tune-seed'),
      seeds_per_trial: number('tune-seeds-per-trial'),
      sampler: { ...this.defaults.samplers[$('tune-sampler').value], ...knobs.sampler },
      pruner: { ...this.defaults.pruners[$('tune-pruner').value], ...knobs.pruner },
    };
    return { settings, nTrials, workers };
  }

  // A bad setting or range is said in the panel and as a message; the study there stays as it is.
  refuse(text) {
    const box = $('tune-error');
    box.textContent = text;
    box.hidden = false;
    this.notify(text, 'error');
  }

  clearError() { $('tune-error').hidden = true; $('tune-error').textContent = ''; }

  startStudy() {
    let candidate;
    let form;
    try {
      form = this.settingsFromForm();
      candidate = new this.wasm.TuneStudy(form.settings, this.spaceFile());
      if ($('tune-enqueue-defaults').checked) {
        try { candidate.enqueue({}); } catch (err) { candidate.free(); throw new Error(`trial 0 cannot be the defaults: ${errorText(err)}`); }
      }
    } catch (err) {
      this.refuse(`The study cannot start: ${errorText(err)}`);
      return null;
    }
    if (this.study) {
      candidate.free();
      this.refuse(this.state === 'running' ? 'A study is running: stop it first.' : 'There is a study here already: download it to keep it, and remove it first.');
      return null;
    }
    this.clearError();
    this.adopt(candidate, { nTrials: form.nTrials, workers: form.workers });
    this.resume();
    return this.study;
  }

  async uploadStudy(input) {
    const file = await readFile(input);
    if (!file) return;
    const agent = $('tune-agent').value;
    let study;
    try {
      study = this.wasm.TuneStudy.from_json(new TextDecoder().decode(file.bytes), agent);
    } catch (err) {
      this.refuse(`${file.name} was not loaded: ${errorText(err)}. ${this.study ? 'The study here is unchanged.' : ''}`.trim());
      return;
    }
    if (this.study) {
      study.free();
      this.refuse(`${file.name} was not loaded: there is a study here already (download it to keep it, and remove it first).`);
      return;
    }
    this.clearError();
    const trials = study.view().trials.length;
    let nTrials = trials;
    let workers = CORES;
    try { ({ nTrials, workers } = this.settingsFromForm()); } catch (_) { /* the file's own count serves */ }
    this.adopt(study, { nTrials: Math.max(nTrials, trials), workers });
    this.state = this.isFinished() ? 'finished' : 'stopped';
    this.save();
    this.render();
    this.notify(`${file.name}: a study of ${plural(trials, 'trial')} loaded.`, 'ok');
  }

  adopt(study, meta) {
    this.study = study;
    this.meta = meta;
    this.settings = study.view().settings;
    this.showSettings();
    this.buildStudyBox();
  }

  // The form shows the study's own settings (a restored or uploaded one too); its knobs, the
  // study's sampler and pruner values.
  showSettings() {
    const s = this.settings;
    const v = this.study.view();
    if (this.defaults.agents.includes(s.agent) && $('tune-agent').value !== s.agent) { $('tune-agent').value = s.agent; this.buildSpace(); }
    for (const [id, value] of [['tune-trials', this.meta.nTrials], ['tune-steps', s.steps], ['tune-eval-every', s.eval_every], ['tune-workers', this.meta.workers], ['tune-seed', s.seed], ['tune-seeds-per-trial', s.seeds_per_trial], ['tune-last-k', s.last_k]]) $(id).value = String(value);
    $('tune-enqueue-defaults').checked = v.enqueued.length > 0;
    $('tune-sampler').value = s.sampler.kind;
    $('tune-pruner').value = s.pruner.kind;
    this.buildKnobs();
    for (const input of $('tune-knobs').querySelectorAll('input')) {
      const [what, key] = input.dataset.knob.split('.');
      if (s[what][key] !== undefined) input.value = String(s[what][key]);
    }
    this.showSpace(v);
  }

  // The rows show the study's space; what they cannot (a value or parameter the registry's
  // default space lacks) goes to the extra entries.
  showSpace(v) {
    const extra = {};
    const rows = new Map([...$('tune-space').querySelectorAll('.tune-dim')].map((row) => [row.dataset.name, row]));
    const setMode = (row, mode) => { row.querySelector('.mode').value = mode; row.querySelector('.mode').onchange(); };
    for (const d of v.space) {
      const row = rows.get(d.name);
      const boxes = row ? [...row.querySelectorAll('.search input[type="checkbox"][data-value]')] : [];
      const shown = boxes.map((b) => b.dataset.value);
      const fits = row && (d.kind === 'categorical' ? row.dataset.kind === 'categorical' && d.values.every((x) => shown.includes(JSON.stringify(x))) : row.dataset.kind === d.kind);
      if (!fits) { extra[d.name] = d.kind === 'categorical' ? { values: d.values } : { low: d.low, high: d.high, log: d.log }; continue; }
      setMode(row, 'search');
      if (d.kind === 'categorical') {
        const wanted = d.values.map((x) => JSON.stringify(x));
        for (const b of boxes) b.checked = wanted.includes(b.dataset.value);
      } else {
        row.querySelector('.low').value = String(d.low);
        row.querySelector('.high').value = String(d.high);
        row.querySelector('.log').checked = d.log;
      }
    }
    for (const [name, value] of Object.entries(v.fixed)) {
      const row = rows.get(name);
      if (!row) { extra[name] = value; continue; }
      setMode(row, 'fix');
      row.querySelector('.fixed').value = show(value);
    }
    $('tune-space-extra').value = Object.keys(extra).length ? JSON.stringify(extra) : '';
  }

  // ---- running ----------------------------------------------------------------------------------

  resume() {
    if (!this.study || this.state === 'running') return;
    this.clearError();
    this.state = 'running';
    this.pump();
  }

  stop() {
    if (this.state !== 'running') return;
    for (const t of this.active.values()) t.worker.terminate();
    this.active.clear();
    this.study.interrupt();
    this.state = 'stopped';
    this.changed();
  }

  remove() {
    this.stop();
    if (this.study) this.study.free();
    this.study = null;
    this.state = 'none';
    $('tune-study').hidden = true;
    $('tune-study').replaceChildren();
    storage.remove(STORE_KEY).catch((err) => this.notify(`Could not remove the saved study: ${errorText(err)}`, 'error'));
  }

  isFinished() {
    const v = this.study.view();
    return v.running === 0 && v.trials.length >= this.meta.nTrials;
  }

  // Trials go to workers while fewer than the study's workers train.
  pump() {
    if (this.state !== 'running') return;
    while (this.active.size < this.meta.workers) {
      let ask;
      try {
        ask = this.study.ask(this.meta.nTrials);
      } catch (err) {
        this.refuse(`The study cannot go on: ${errorText(err)}`);
        break;
      }
      if (!ask) break;
      if (!this.spawn(ask)) {
        // Nothing to train it on: the trial waits, as if stopped, until there is.
        for (const t of this.active.values()) t.worker.terminate();
        this.active.clear();
        this.study.interrupt();
        this.state = 'stopped';
        break;
      }
    }
    if (!this.active.size) this.state = this.isFinished() ? 'finished' : 'stopped';
    this.changed();
  }

  // Starts `ask` in a worker of its own; false when the agent learns from demonstrations and none
  // are selected (the panel of demonstrations said so).
  spawn(ask) {
    let demos = null;
    const kind = this.trainer.kind(this.settings.agent);
    if (kind.needs_demos) {
      const set = this.trainer.demoSet(kind);
      if (!set) return false;
      demos = set.demos;
    }
    // As a run does: its worker warms the training code itself, and the warm-up would compete.
    this.trainer.stopWarmUp();
    const trial = { ask, worker: null, progress: null, heardAt: performance.now() };
    trial.worker = startWorker({
      onMessage: (data) => { trial.heardAt = performance.now(); this.onTrialMessage(trial, data); },
      onFailure: (text) => this.ended(trial, 'failed', text),
    });
    this.active.set(ask.number, trial);
    trial.worker.postMessage(toWorker.trial({ module: this.module, settings: this.settings, config: ask.config, seed: ask.seed, demos }));
    return true;
  }

  onTrialMessage(trial, msg) {
    if (this.active.get(trial.ask.number) !== trial) return;
    if (msg.type === FromWorker.ERROR) { this.ended(trial, 'failed', msg.message); return; }
    if (msg.type !== FromWorker.TRIAL) return;
    const a = msg.advanced;
    trial.progress = a;
    if (a.evaluation && this.study.report(trial.ask.number, a.evaluation.step, a.evaluation.value)) { this.ended(trial, 'pruned'); return; }
    if (a.finished) { this.ended(trial, 'complete'); return; }
    if (a.evaluation) {
      trial.worker.postMessage(toWorker.run());
      this.changed();
    } else {
      this.scheduleRender();
    }
  }

  ended(trial, outcome, error) {
    trial.worker.terminate();
    this.active.delete(trial.ask.number);
    this.study.finish(trial.ask.number, error ? 'failed' : outcome, error || undefined);
    this.pump();
  }

  // ---- persistence ------------------------------------------------------------------------------

  // Writes are queued one at a time, the newest state winning.
  save() {
    if (!this.study) return;
    this.pendingSave = { json: this.study.to_json(), agent: this.settings.agent, ...this.meta };
    if (this.saving) return;
    this.saving = (async () => {
      while (this.pendingSave) {
        const record = this.pendingSave;
        this.pendingSave = null;
        try { await storage.put(STORE_KEY, record); } catch (err) { this.notify(`Could not save the study in this browser: ${errorText(err)}`, 'error'); }
      }
      this.saving = null;
    })();
  }

  // The saved study, if any; one that does not read back is left in storage and said so.
  async restore() {
    let record;
    try { record = await storage.get(STORE_KEY); } catch (err) { this.notify(`The saved study could not be read: ${errorText(err)}`, 'error'); return; }
    if (!record) return;
    let study;
    try {
      study = this.wasm.TuneStudy.from_json(record.json, record.agent);
    } catch (err) {
      this.refuse(`The saved study could not be read back (${errorText(err)}); it is left in this browser's storage untouched.`);
      return;
    }
    this.adopt(study, { nTrials: record.nTrials, workers: record.workers });
    const interrupted = study.view().running;
    this.state = this.isFinished() ? 'finished' : 'stopped';
    this.render();
    this.notify(`Restored the study of ${plural(study.view().trials.length, 'trial')}${interrupted ? `; ${plural(interrupted, 'trial')} that were running run again from scratch when you resume it` : ''}.`, 'ok');
  }

  // ---- the study's view -------------------------------------------------------------------------

  buildStudyBox() {
    const box = $('tune-study');
    box.hidden = false;
    const button = (act, text, cls = 'small') => { const b = el('button', { type: 'button', className: cls, textContent: text }); b.dataset.act = act; return b; };
    const param = el('select', { id: 'tune-plot-param' });
    param.replaceChildren(...this.study.view().space.map((d) => new Option(d.name, d.name)));
    param.onchange = () => this.render();
    box.replaceChildren(
      el('div', { className: 'title' }, el('strong', { textContent: 'Study' }), el('span', { className: 'state' })),
      el('div', { className: 'stats tune-status' }),
      el('div', { className: 'buttons' }, button('stop', 'Stop'), button('resume', 'Resume'), button('best', 'Train with the best', 'small primary'),
        button('download', 'Download study file'), button('remove', 'Remove', 'small danger')),
      el('div', { className: 'tune-figures' },
        el('figure', {}, el('figcaption', {}, 'Objective against ', param, ' (filled: complete; hollow: pruned, at its last evaluation; ringed: the best)'), el('canvas', { id: 'tune-scatter' })),
        el('figure', {}, el('figcaption', { textContent: 'Greedy evaluations of every trial (a square: where it was pruned), the best one bold in green' }), el('canvas', { id: 'tune-curve' })),
        el('figure', {}, el('figcaption', { textContent: 'Importance: rank correlation with the objective (ρ; η for unordered choices) over the complete trials' }), el('div', { id: 'tune-importance', className: 'tune-importance' }))),
      el('div', { className: 'tune-table-box' }, el('table', { id: 'tune-table', className: 'tune-table' })),
    );
    const act = (name) => box.querySelector(`[data-act="${name}"]`);
    act('stop').onclick = () => this.stop();
    act('resume').onclick = () => this.resume();
    act('best').onclick = () => this.trainBest();
    act('download').onclick = () => download(new TextEncoder().encode(this.study.to_json()), `lunar-study-${this.settings.agent}.json`);
    act('remove').onclick = () => this.remove();
    this.render();
  }

  trainBest() {
    const config = this.study.best_config();
    if (!config) { this.notify('No trial has completed yet.', 'error'); return null; }
    const run = this.trainer.startWith(this.settings.agent, config);
    if (run) this.notify(`${run.label}: training with the best trial's hyperparameters.`, 'ok');
    return run;
  }

  changed() {
    this.save();
    this.scheduleRender();
  }

  scheduleRender() {
    if (this.renderTimer) return;
    this.renderTimer = setTimeout(() => { this.renderTimer = null; this.render(); }, RENDER_MS);
  }

  render() {
    if (!this.study) return;
    const v = this.study.view();
    this.view = v;
    const box = $('tune-study');
    box.dataset.state = this.state;
    box.querySelector('.state').textContent = this.state;
    const best = v.best === null || v.best === undefined ? null : v.trials[v.best];
    const training = [...this.active.values()].map((t) => `trial ${t.ask.number} at ${(t.progress ? t.progress.env_steps : 0).toLocaleString()}`);
    const status = box.querySelector('.tune-status');
    status.textContent = [
      `${v.settings.agent} · ${v.settings.sampler.kind} sampler · ${v.settings.pruner.kind} pruner · ${v.settings.steps.toLocaleString()} steps per trial, evaluated every ${v.settings.eval_every.toLocaleString()}`,
      `${v.complete} complete, ${v.pruned} pruned, ${v.failed} failed, ${v.running} running of ${this.meta.nTrials} trials on ${plural(this.meta.workers, 'worker')}`,
      best ? `best: trial ${best.number}, ${fmt(best.value)}` : 'best: none yet',
      ...(training.length ? [`training ${training.join(', ')}`] : []),
    ].join(' · ');
    Object.assign(status.dataset, { complete: String(v.complete), pruned: String(v.pruned), failed: String(v.failed), running: String(v.running), trials: String(v.trials.length), best: best ? String(best.number) : '' });
    const act = (name) => box.querySelector(`[data-act="${name}"]`);
    act('stop').disabled = this.state !== 'running';
    act('resume').disabled = this.state === 'running' || this.state === 'finished';
    act('best').disabled = !best;
    this.renderTable(v);
    this.renderScatter(v);
    this.renderCurves(v);
    this.renderImportance(v);
  }

  renderTable(v) {
    const names = v.space.map((d) => d.name);
    const columns = [['number', '#'], ['state', 'state'], ['value', 'objective'], ['last', 'last evaluation'], ...names.map((n) => [`p:${n}`, n])];
    const last = (t) => t.intermediate[t.intermediate.length - 1];
    const key = (t, k) => {
      if (k === 'number') return t.number;
      if (k === 'state') return t.state;
      if (k === 'value') return t.value ?? -Infinity;
      if (k === 'last') return last(t)?.value ?? -Infinity;
      const p = t.params[k.slice(2)];
      return typeof p === 'number' ? p : show(p);
    };
    const { key: sk, dir } = this.sort;
    const rows = [...v.trials].sort((a, b) => {
      const x = key(a, sk); const y = key(b, sk);
      return (x < y ? -1 : x > y ? 1 : 0) * dir || a.number - b.number;
    });
    const table = $('tune-table');
    const head = el('tr', {}, ...columns.map(([k, text]) => {
      const th = el('th', { textContent: text + (k === sk ? (dir > 0 ? ' ▲' : ' ▼') : ''), title: 'Sort by this column' });
      th.dataset.key = k;
      th.onclick = () => { this.sort = { key: k, dir: sk === k ? -dir : (k === 'value' || k === 'last' ? -1 : 1) }; this.renderTable(this.view); };
      return th;
    }));
    const body = rows.map((t) => {
      const l = last(t);
      const stateText = t.state === 'pruned' && l ? `pruned at ${l.step.toLocaleString()}` : t.state === 'failed' ? `failed: ${t.error || ''}` : t.state;
      const given = t.number < v.enqueued.length;
      const tr = el('tr', {},
        el('td', { textContent: given ? `${t.number} (given)` : String(t.number), title: given ? 'An enqueued trial: its parameters were given, not drawn by the sampler' : '' }),
        el('td', { textContent: stateText, className: 'state' }),
        el('td', { textContent: t.value === null || t.value === undefined ? '' : fmt(t.value) }),
        el('td', { textContent: l ? `${fmt(l.value)} at ${l.step.toLocaleString()}` : '' }),
        ...names.map((n) => el('td', { textContent: numberText(t.params[n]) })));
      tr.dataset.trial = String(t.number);
      tr.dataset.state = t.state;
      tr.dataset.given = String(given);
      tr.classList.toggle('pruned', t.state === 'pruned');
      tr.classList.toggle('best', t.number === v.best);
      return tr;
    });
    table.replaceChildren(el('thead', {}, head), el('tbody', {}, ...body));
  }

  // The chosen parameter against the objective: complete trials filled, pruned ones hollow at
  // their last evaluation, the best one ringed.
  renderScatter(v) {
    const canvas = $('tune-scatter');
    const name = $('tune-plot-param').value;
    const dim = v.space.find((d) => d.name === name);
    const { ctx, w, h } = prepare(canvas);
    if (!dim) return;
    const categorical = dim.kind === 'categorical';
    const xOf = (value) => {
      if (categorical) return dim.values.findIndex((c) => JSON.stringify(c) === JSON.stringify(value));
      return dim.log ? Math.log(value) : value;
    };
    const points = v.trials.map((t) => {
      const l = t.intermediate[t.intermediate.length - 1];
      const y = t.state === 'complete' ? t.value : t.state === 'pruned' && l ? l.value : null;
      return y === null ? null : { x: xOf(t.params[name]), y, t };
    }).filter(Boolean);
    const xr = categorical ? [-0.5, dim.values.length - 0.5] : [xOf(dim.low), xOf(dim.high)];
    const ys = points.map((p) => p.y);
    const yr = ys.length ? padded(Math.min(...ys), Math.max(...ys)) : [-1, 1];
    const frame = axes(ctx, w, h, xr, yr);
    const xTicks = categorical ? dim.values.map((c, i) => [i, show(c)]) : [[xr[0], numberText(dim.low)], [xr[1], numberText(dim.high)]];
    frame.xLabels(xTicks, dim.log ? `${name} (log scale)` : name);
    for (const p of points) {
      const [px, py] = frame.at(p.x, p.y);
      ctx.beginPath();
      ctx.arc(px, py, 4, 0, 2 * Math.PI);
      if (p.t.state === 'complete') { ctx.fillStyle = '#8a74f0'; ctx.fill(); } else { ctx.strokeStyle = '#9aa0bd'; ctx.lineWidth = 1.5; ctx.stroke(); }
      if (p.t.number === v.best) { ctx.beginPath(); ctx.arc(px, py, 8, 0, 2 * Math.PI); ctx.strokeStyle = '#3ccf8e'; ctx.lineWidth = 2; ctx.stroke(); }
    }
    canvas.dataset.points = String(points.length);
    canvas.dataset.param = name;
  }

  renderCurves(v) {
    const canvas = $('tune-curve');
    const { ctx, w, h } = prepare(canvas);
    const all = v.trials.flatMap((t) => t.intermediate.map((i) => i.value));
    const yr = all.length ? padded(Math.min(...all), Math.max(...all)) : [-1, 1];
    const frame = axes(ctx, w, h, [0, v.settings.steps], yr);
    frame.xLabels([[0, '0'], [v.settings.steps, v.settings.steps.toLocaleString()]], 'env steps');
    const line = (t, colour, width) => {
      if (!t.intermediate.length) return;
      ctx.beginPath();
      t.intermediate.forEach((i, k) => { const [x, y] = frame.at(i.step, i.value); if (k) ctx.lineTo(x, y); else ctx.moveTo(x, y); });
      ctx.strokeStyle = colour;
      ctx.lineWidth = width;
      ctx.stroke();
      const end = t.intermediate[t.intermediate.length - 1];
      if (t.state === 'pruned') { const [x, y] = frame.at(end.step, end.value); ctx.fillStyle = colour; ctx.fillRect(x - 2.5, y - 2.5, 5, 5); }
    };
    for (const t of v.trials) if (t.number !== v.best) line(t, 'rgba(154,160,189,.45)', 1);
    const best = v.best === null || v.best === undefined ? null : v.trials[v.best];
    if (best) line(best, '#3ccf8e', 2.5);
    canvas.dataset.best = best ? String(best.number) : '';
    canvas.dataset.bestPoints = best ? String(best.intermediate.length) : '0';
  }

  renderImportance(v) {
    const box = $('tune-importance');
    box.replaceChildren(...v.importance.map((imp) => {
      const row = el('div', { className: 'bar' });
      row.dataset.param = imp.name;
      const track = el('span', { className: 'track' });
      const fill = el('span', { className: 'fill' });
      const magnitude = imp.value === null || imp.value === undefined ? 0 : Math.abs(imp.value);
      fill.style.width = `${(magnitude * 100).toFixed(1)}%`;
      fill.classList.toggle('negative', imp.value < 0);
      track.append(fill);
      const symbol = imp.measure === 'spearman' ? 'ρ' : 'η';
      const text = imp.value === null || imp.value === undefined ? `${symbol} –` : `${symbol} ${imp.value >= 0 && symbol === 'ρ' ? '+' : ''}${imp.value.toFixed(2)}`;
      row.append(el('span', { className: 'name', textContent: imp.name }), track, el('span', { className: 'num', textContent: text }));
      if (imp.value !== null && imp.value !== undefined) row.dataset.value = String(imp.value);
      return row;
    }));
    const n = v.importance.length ? v.importance[0].trials : 0;
    box.dataset.trials = String(n);
  }
}

// ---- small canvas plots -------------------------------------------------------------------------

function prepare(canvas) {
  const ratio = window.devicePixelRatio || 1;
  const w = canvas.clientWidth || 300;
  const h = canvas.clientHeight || 180;
  canvas.width = Math.round(w * ratio);
  canvas.height = Math.round(h * ratio);
  const ctx = canvas.getContext('2d');
  ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
  ctx.clearRect(0, 0, w, h);
  return { ctx, w, h };
}

function padded(lo, hi) {
  const pad = hi > lo ? (hi - lo) * 0.08 : Math.max(1, Math.abs(lo) * 0.1);
  return [lo - pad, hi + pad];
}

// Axes in a w x h box with the objective's range on the left; `at(x, y)` maps data to pixels.
function axes(ctx, w, h, [x0, x1], [y0, y1]) {
  const left = 46, right = 10, top = 8, bottom = 30;
  const at = (x, y) => [left + ((x - x0) / ((x1 - x0) || 1)) * (w - left - right), top + (1 - (y - y0) / ((y1 - y0) || 1)) * (h - top - bottom)];
  ctx.strokeStyle = '#2b3157';
  ctx.lineWidth = 1;
  ctx.strokeRect(left, top, w - left - right, h - top - bottom);
  ctx.fillStyle = '#9aa0bd';
  ctx.font = '11px system-ui, sans-serif';
  ctx.textAlign = 'right';
  ctx.textBaseline = 'middle';
  for (const y of [y0, (y0 + y1) / 2, y1]) ctx.fillText(y.toFixed(0), left - 4, at(x0, y)[1]);
  return {
    at,
    xLabels(ticks, title) {
      ctx.textAlign = 'center';
      ctx.textBaseline = 'top';
      ticks.forEach(([x, text], k) => {
        // The end ticks stay inside the frame.
        ctx.textAlign = ticks.length > 1 && k === ticks.length - 1 && x === x1 ? 'right' : k === 0 && x === x0 ? 'left' : 'center';
        ctx.fillText(text, at(x, y0)[0], h - bottom + 3);
      });
      ctx.textAlign = 'center';
      ctx.fillText(title, left + (w - left - right) / 2, h - 13);
    },
  };
}
