// Page wiring: loads the wasm module, connects the canvas, the flight loop, the demonstrations
// panel, training runs and saved state. Learning and physics happen in wasm; this file moves
// values between the module, the DOM and the workers.

import init, * as wasm from './pkg/lunar_lab.js';
import { Renderer } from './render.js';
import { Flight, SPEEDS, HUMAN_MAX_SPEED } from './play.js';
import { Chart } from './chart.js';
import { Trainer } from './train.js';
import { Sb3Panel } from './sb3.js';
import { GoalControl } from './goal.js';
import { storage } from './storage.js';
import { $, notify, errorText, plural } from './dom.js';
import { DemoPanel } from './demos.js';
import { Timeline } from './timeline.js';
import { TunePanel } from './tune.js';

// ---- page -------------------------------------------------------------------------------------

function envConfigFromForm() {
  return {
    continuous: $('continuous').checked,
    enable_wind: $('wind').checked,
    ...Object.fromEntries(Object.entries(ENV_FIELDS).map(([field, id]) => [field, Number($(id).value)])),
    reward_weights: rewardWeightsFromForm(),
  };
}

// The settings form's numbers, by their Config field: Gymnasium's defaults and the ranges the
// module accepts are the module's (env_info); an excluded end is refused by the module with its
// own message.
const ENV_FIELDS = { gravity: 'gravity', wind_power: 'wind-power', turbulence_power: 'turbulence' };

function fillEnvForm(info) {
  const defaults = info.default_config;
  $('continuous').checked = defaults.continuous;
  $('wind').checked = defaults.enable_wind;
  for (const [field, id] of Object.entries(ENV_FIELDS)) {
    const input = $(id);
    const bounds = info.config_bounds[field];
    Object.assign(input, { value: String(defaults[field]), min: String(bounds.min), max: String(bounds.max), title: bounds.expected });
  }
}

// One number field per reward term the module names, each starting at Gymnasium's weight.
function buildRewardWeights(info) {
  const box = $('reward-weights');
  const standard = info.standard_reward_weights;
  const max = info.max_reward_weight;
  const mark = (input, tag) => { tag.hidden = Number(input.value) !== standard[input.name] || input.value.trim() === ''; };
  box.replaceChildren(...info.reward_terms.map(({ name, about }) => {
    const label = document.createElement('label');
    label.title = about;
    label.dataset.term = name;
    const input = document.createElement('input');
    Object.assign(input, { type: 'number', name, step: '0.1', min: String(-max), max: String(max), value: String(standard[name]) });
    const tag = document.createElement('span');
    tag.className = 'standard-mark';
    tag.textContent = '(Gymnasium)';
    input.oninput = () => mark(input, tag);
    label.append(`${name.replace(/_/g, ' ')} `, input, ' ', tag);
    return label;
  }));
  $('reward-standard').onclick = () => {
    for (const input of box.querySelectorAll('input')) {
      input.value = String(standard[input.name]);
      input.dispatchEvent(new Event('input'));
    }
  };
}

// The module judges the range; a field that holds no number (empty, or text the browser could
// not read as one) is refused here, since JSON would carry it to the module as null, not as NaN,
// and an empty field must not silently become 0, which would leave the term out.
function rewardWeightsFromForm() {
  const weights = {};
  for (const input of $('reward-weights').querySelectorAll('input')) {
    const value = input.value.trim() === '' ? NaN : Number(input.value);
    if (!Number.isFinite(value)) throw new Error(`reward_weights.${input.name}: "${input.value}" is not a number`);
    weights[input.name] = value;
  }
  return weights;
}

async function main() {
  // Offline copies of the page's files (www/sw.js). Without it the page still works while online.
  if ('serviceWorker' in navigator) navigator.serviceWorker.register('sw.js').catch((err) => console.warn(`no offline copy: ${err}`));
  // Compiled once here and handed to every training worker: a 5 MB module compiled again per
  // worker would take CPU from the animation exactly when a run starts.
  const module = await WebAssembly.compileStreaming(fetch(new URL('./pkg/lunar_lab_bg.wasm', import.meta.url)));
  await init({ module_or_path: module });
  $('loading').remove();

  const envInfo = wasm.env_info();
  const renderer = new Renderer($('view'), envInfo);
  fillEnvForm(envInfo);
  buildRewardWeights(envInfo);
  let demoPanel;
  const flight = new Flight({
    wasm,
    renderer,
    hud: $('hud'),
    who: $('who'),
    outcomeBox: $('outcome'),
    onEpisode: (episode, pilot) => {
      // A policy's own flight is no demonstration; one the person took over is (the module
      // knows which steps were theirs). A pilot that learns from the person's corrections (an
      // HG-DAgger run) gets the flight itself, recorded or not. The pilot hears of the flight
      // after it is recorded.
      // A retry is kept too, as the branch of the flight it was flown on from.
      const demonstration = pilot.kind !== 'policy' || episode.takeovers > 0 || !!episode.branch;
      const wanted = demonstration && pilot.kind === 'policy' && !!pilot.learnsFromCorrections;
      if (demonstration && (flight.record || wanted)) {
        const taken = demoPanel.pushFlight(flight, pilot.source, episode.speed, { keep: flight.record, bytes: wanted });
        episode.recorded = !!(taken && taken.kept);
        episode.flightBytes = taken && taken.bytes;
      }
      if (pilot.onEpisode) pilot.onEpisode(episode);
    },
    onError: (err) => notify(`The simulation stopped: ${errorText(err)}`, 'error'),
  });
  flight.onSeed = (seed) => { $('seed').value = String(seed); };
  flight.configure(envConfigFromForm());

  const persist = new Persistence();
  demoPanel = new DemoPanel(wasm, (panel) => persist.saveDemos(panel), flight.continuous);
  demoPanel.continuousEnv = () => flight.continuous;
  // The timeline under the canvas; a retry branches from the flight on screen, kept first.
  flight.keepForBranch = (f) => demoPanel.keepForBranch(f, f.pilot.source, Number.isFinite(f.flightSpeed) ? f.flightSpeed : f.speed);
  const timeline = new Timeline({
    canvas: $('timeline'),
    flight,
    leaveOut: () => demoPanel.leaveOutOf(flight.demoId),
    markLeaveOut: (start, end) => demoPanel.leaveOut(flight.demoId, start, end),
    putBack: (start, end) => demoPanel.putBack(flight.demoId, start, end),
  });
  demoPanel.onView = (index, id) => {
    try {
      flight.viewDemo(demoPanel.demos, index, id);
    } catch (err) {
      notify(`That flight cannot be shown: ${errorText(err)}`, 'error');
    }
  };
  const redrawTimeline = demoPanel.onChange;
  demoPanel.onChange = (panel) => { redrawTimeline(panel); timeline.changed(); };
  $('hold-end').onchange = () => { flight.holdEnd = $('hold-end').checked; };

  const chart = new Chart($('chart'), $('chart-legend'), wasm.Agent.registry().solved_return);
  const trainer = new Trainer({ wasm, module, chart, flight, notify, demos: () => demoPanel, envConfig: () => flight.envConfig, persist });
  const goals = new GoalControl({ canvas: $('view'), renderer, flight, trainer, notify });
  demoPanel.agentLabels = trainer.kinds.filter((k) => k.needs_demos && k.defaults).map((k) => k.label);
  demoPanel.renderSelection();

  // Speed: wall-clock pace only. Faster than HUMAN_MAX_SPEED is for watching a policy.
  const speed = $('speed');
  speed.replaceChildren(...SPEEDS.map((v) => new Option(`${v}×`, String(v))));
  speed.value = '1';
  speed.title = `Wall-clock pace only: every step is still 1/${envInfo.fps} s of flight`;
  speed.onchange = () => flight.setSpeed(Number(speed.value));
  const syncSpeed = () => {
    const human = flight.pilot.kind === 'human';
    for (const option of speed.options) option.disabled = human && Number(option.value) > HUMAN_MAX_SPEED;
    if (human && flight.speed > HUMAN_MAX_SPEED) { speed.value = String(HUMAN_MAX_SPEED); flight.setSpeed(HUMAN_MAX_SPEED); }
  };
  flight.onPilot = syncSpeed;
  syncSpeed();

  // Pilot choice: you, the heuristic, or any trained / pretrained policy the trainer registers.
  $('pilot').onchange = () => {
    const value = $('pilot').value;
    if (value === 'human' || value === 'heuristic') flight.setPilot({ kind: value, source: value });
    else trainer.fly(value);
    updateInsight();
  };
  $('pause').onclick = () => {
    flight.paused = !flight.paused;
    $('pause').textContent = flight.paused ? 'Resume' : 'Pause';
    flight.renderHud(true);
  };
  $('restart').onclick = () => flight.reset(Number($('seed').value) >>> 0);
  $('seed').onchange = () => flight.reset(Number($('seed').value) >>> 0);
  $('next-seed').onchange = () => { flight.autoNextSeed = $('next-seed').checked; };
  $('record').onchange = () => { flight.record = $('record').checked; };
  $('apply-env').onclick = () => {
    try {
      flight.configure(envConfigFromForm());
      trainer.envChanged();
      notify('Environment settings applied.', 'ok');
    } catch (err) {
      notify(`Those environment settings are not valid: ${errorText(err)}`, 'error');
    }
  };
  // An automatic expert's flights are flown in the module, in the env on screen, on seeds apart
  // from the one on screen. `record(demos, envConfig, firstSeed)` records them.
  const recordExpert = (label, record) => demoPanel.recordFlights(label, flight.continuous,
    (demos) => record(demos, flight.envConfig, (Number($('seed').value) >>> 0) + 1000));
  $('record-heuristic').onclick = () => recordExpert('heuristic', (demos, env, seed) => demos.record_heuristic(env, 10, seed));

  const updateInsight = () => {
    const on = $('show-insight').checked && flight.pilot.kind === 'policy';
    $('insight').hidden = !on;
  };
  $('show-insight').onchange = updateInsight;
  flight.onStep = () => {
    if (!$('insight').hidden) trainer.renderInsight($('insight'), flight.obs);
  };
  flight.onShow = () => {
    if (!$('insight').hidden) trainer.renderInsight($('insight'), flight.obs);
  };

  flight.start();
  await persist.restore({ demoPanel, trainer });
  trainer.setupPretrained($('pretrained'), $('pretrained-score'));
  const tune = new TunePanel({ wasm, module, trainer, notify, root: $('tune') });
  await tune.restore();

  // Clearing is a fresh start: what is saved goes, and so does what it would be saved from (the
  // demonstrations and the run cards), else the next flight or checkpoint would write it back.
  $('storage-clear').onclick = async () => {
    if (!confirm('Remove the demonstrations, training runs and study from this page and from this browser\'s storage?')) return;
    trainer.removeAll();
    tune.remove();
    demoPanel.replace(new wasm.Demos(flight.continuous));
    try {
      await persist.clear();
      notify('Saved demonstrations and runs removed from this browser.', 'ok');
    } catch (err) {
      notify(`Could not clear saved data: ${errorText(err)}`, 'error');
    }
  };
  // Flights recorded in the last moments before the tab closes are written at once.
  window.addEventListener('pagehide', () => persist.flushPendingDemos());

  // For the browser tests and the curious: read-only handles on the live objects.
  const sb3 = new Sb3Panel({ wasm, trainer, notify, recordExpert, root: $('sb3-panel') });
  window.lunarLab = { wasm, flight, demoPanel, timeline, trainer, chart, goals, sb3, tune, ready: true };
  document.body.dataset.ready = 'true';
}

// ---- persistence ------------------------------------------------------------------------------

class Persistence {
  constructor() {
    this.failures = new Map();     // what -> message, while saving that kind keeps failing
    this.demosPanel = null;
    this.statusTimer = null;
    this.demosTimer = null;
  }

  // Each kind of failure is announced once while it lasts (a failing save is retried at every
  // flight or checkpoint, which would otherwise stack one message per try), stays on the storage
  // status line, and is announced again if it comes back after a save that worked.
  fail(what, err) {
    const text = errorText(err);
    if (!this.failures.has(what)) notify(`Could not save ${what} in this browser: ${text}`, 'error');
    this.failures.set(what, text);
    this.status();
  }

  ok(what) {
    this.failures.delete(what);
    this.status();
  }

  // Flights can end in quick succession (and ten heuristic ones arrive at once): the set is
  // written once per burst, outside the animation frame that recorded it.
  saveDemos(panel) {
    this.demosPanel = panel;
    if (this.demosTimer) return;
    this.demosTimer = setTimeout(() => this.flushDemos(), 50);
  }

  // A burst still waiting for its timer is written now (the page is going away).
  flushPendingDemos() {
    if (this.demosTimer) this.flushDemos();
  }

  async flushDemos() {
    clearTimeout(this.demosTimer);
    this.demosTimer = null;
    const panel = this.demosPanel;
    if (!panel) return;
    try {
      if (panel.demos.len()) await storage.put('demos', panel.bytes());
      else await storage.remove('demos');
      this.ok('the demonstrations');
    } catch (err) { this.fail('the demonstrations', err); }
  }

  async saveRun(id, record) {
    try { await storage.put(`run:${id}`, record); this.ok('the training runs'); } catch (err) { this.fail('the training runs', err); }
  }

  async removeRun(id) {
    try { await storage.remove(`run:${id}`); this.ok('the training runs'); } catch (err) { this.fail('the training runs', err); }
  }

  async clear() {
    clearTimeout(this.demosTimer);
    this.demosTimer = null;
    await storage.clear();
    this.failures.clear();
    this.status();
  }

  async restore({ demoPanel, trainer }) {
    try {
      const bytes = await storage.get('demos');
      if (bytes) {
        try {
          demoPanel.replace(wasm.Demos.from_bytes(bytes));
        } catch (err) {
          notify(`The saved demonstrations could not be read (${errorText(err)}); they were left in storage untouched.`, 'error');
        }
      }
      const keys = (await storage.keys()).filter((k) => String(k).startsWith('run:'));
      for (const key of keys) {
        const record = await storage.get(key);
        if (record) trainer.restoreRun(record);
      }
      if (bytes || keys.length) notify(`Restored ${plural(demoPanel.demos.len(), 'demonstration')} and ${plural(keys.length, 'training run')} saved in this browser.`, 'ok');
    } catch (err) {
      notify(`Saved data could not be read: ${errorText(err)}`, 'error');
    }
    this.status();
  }

  // The status line is refreshed once per burst of saves, not once per checkpoint of every run.
  status() {
    if (this.statusTimer) return;
    this.statusTimer = setTimeout(() => { this.statusTimer = null; this.renderStatus(); }, 200);
  }

  async renderStatus() {
    const box = $('storage-status');
    try {
      const keys = await storage.keys();
      const runs = keys.filter((k) => String(k).startsWith('run:')).length;
      const demos = keys.includes('demos');
      const est = await storage.estimate();
      // The origin's whole usage: the service worker's offline copy of the page (www/sw.js) included.
      const size = est ? ` · ${(est.usage / 1024).toFixed(0)} KiB used, the page's offline copy included` : '';
      const failing = [...this.failures].map(([what, text]) => `${what} could not be saved: ${text}`);
      box.textContent = [`${demos ? 'demonstrations' : 'no demonstrations'}, ${plural(runs, 'run')} saved${size}`, ...failing].join(' · ');
      box.classList.toggle('error', failing.length > 0);
    } catch (err) {
      box.textContent = `storage unavailable: ${errorText(err)}`;
      box.classList.add('error');
    }
  }
}

main().catch((err) => {
  const loading = $('loading');
  if (loading) loading.textContent = `The simulator failed to load: ${errorText(err)}`;
  notify(`The simulator failed to load: ${errorText(err)}`, 'error');
  throw err;
});
