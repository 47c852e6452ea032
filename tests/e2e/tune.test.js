// The Tune panel: bad ranges and bad study files are refused with a message naming the fault and
// leave the study as it was; a 12-trial PPO study on 2 workers runs its trials in training
// workers, prunes exactly where Optuna's median rule says to (every verdict checked against the
// study as it stood when the trial reported), shows its table, scatter plot, curves and
// importance, survives a reload in the middle (the trials that were running run again with the
// same parameters), and "Train with the best" starts a run with exactly the best trial's
// hyperparameters.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { join } from 'node:path';
import { sharedPage, ARTIFACTS, clearMessages, reloadPage } from './harness.js';

const shared = sharedPage();

const TRIALS = 12;
const view = (page) => page.evaluate(() => window.lunarLab.tune.study && window.lunarLab.tune.study.view());
const state = (page) => page.evaluate(() => window.lunarLab.tune.state);

// A small PPO study: 6,000 steps per trial evaluated every 2,000, four landers, rollouts of at
// most 4 x 256 steps, 64 x 64 networks, random search (trial n's parameters follow from the seed
// and n alone), and the median pruner from the second complete trial on.
async function smallStudy(page) {
  await page.selectOption('#tune-agent', 'ppo');
  await page.fill('#tune-trials', String(TRIALS));
  await page.fill('#tune-steps', '6000');
  await page.fill('#tune-eval-every', '2000');
  await page.dispatchEvent('#tune-eval-every', 'change');
  await page.fill('#tune-workers', '2');
  await page.fill('#tune-seed', '1');
  await page.selectOption('#tune-sampler', 'random');
  await page.selectOption('#tune-pruner', 'median');
  await page.fill('[data-knob="pruner.n_startup_trials"]', '2');
  const dim = (name) => `#tune-space .tune-dim[data-name="${name}"]`;
  for (const value of ['512', '1024']) await page.uncheck(`${dim('n_steps')} input[data-value="${value}"]`);
  await page.fill(`${dim('n_epochs')} .high`, '4');
  await page.selectOption(`${dim('hidden')} .mode`, 'fix');
  await page.fill(`${dim('hidden')} .fixed`, '[64, 64]');
  await page.fill('#tune-space-extra', '{"n_envs": 4}');
}

// Each bad input: what to change, the words the message must hold, how to undo the change.
const dim = (name) => `#tune-space .tune-dim[data-name="${name}"]`;
const BAD_INPUTS = [
  ['an inverted range', async (p) => { await p.fill(`${dim('learning_rate')} .low`, '0.01'); await p.fill(`${dim('learning_rate')} .high`, '0.001'); }, /learning_rate.*inverted range/,
    async (p) => { await p.fill(`${dim('learning_rate')} .low`, '1e-5'); await p.fill(`${dim('learning_rate')} .high`, '0.01'); }],
  ['an empty range', async (p) => { await p.fill(`${dim('vf_coef')} .low`, '0.5'); await p.fill(`${dim('vf_coef')} .high`, '0.5'); }, /vf_coef.*empty range/,
    async (p) => { await p.fill(`${dim('vf_coef')} .low`, '0'); await p.fill(`${dim('vf_coef')} .high`, '1'); }],
  ['a log range touching 0', async (p) => { await p.fill(`${dim('ent_coef')} .low`, '0'); }, /ent_coef.*log range must lie above 0/,
    async (p) => { await p.fill(`${dim('ent_coef')} .low`, '1e-8'); }],
  ['a range bound that is no number', async (p) => { await p.fill(`${dim('max_grad_norm')} .high`, 'lots'); }, /max_grad_norm.*not a number/,
    async (p) => { await p.fill(`${dim('max_grad_norm')} .high`, '5'); }],
  ['a categorical with no values', async (p) => { for (const b of await p.$$(`${dim('clip_range')} .search input`)) await b.uncheck(); }, /clip_range.*at least one value/,
    async (p) => { for (const b of await p.$$(`${dim('clip_range')} .search input`)) await b.check(); }],
  ['an unknown parameter', async (p) => { await p.fill('#tune-space-extra', '{"n_envs": 4, "warp_factor": 9}'); }, /warp_factor.*unknown parameter/,
    async (p) => { await p.fill('#tune-space-extra', '{"n_envs": 4}'); }],
];

async function refusedWithMessage(page, pattern, what) {
  await clearMessages(page);
  const before = await view(page);
  const stateBefore = await state(page);
  await page.click('#tune-start');
  await page.waitForSelector('.message.error');
  const text = await page.textContent('.message.error');
  assert.match(text, pattern, `${what}: the message`);
  assert.match(await page.textContent('#tune-error'), pattern, `${what}: the panel says it too`);
  const after = await view(page);
  if (before) assertKept(before, after, what);
  else assert.equal(after, null, `${what}: no study started`);
  if (stateBefore !== 'running') assert.equal(await state(page), stateBefore, `${what}: the study's state is unchanged`);
}

// The study after a refused input is the one before it: same settings and space, every trial
// that had ended as it was, none lost (a running study may have gone on meanwhile).
function assertKept(before, after, what) {
  assert.ok(after, `${what}: the study is still there`);
  assert.deepEqual([after.settings, after.space, after.fixed], [before.settings, before.space, before.fixed], `${what}: the same study`);
  assert.ok(after.trials.length >= before.trials.length, `${what}: no trial lost`);
  for (const t of before.trials) if (t.state !== 'running') assert.deepEqual(after.trials[t.number], t, `${what}: trial ${t.number} as it was`);
}

// Uploads `text` as a study file through the panel's file input.
async function uploadStudy(page, name, text) {
  await page.setInputFiles('#tune-upload', { name, mimeType: 'application/json', buffer: Buffer.from(text) });
}

// Every verdict the pruner gives, with the study as it stood when it gave it: the page's study
// is wrapped so that each report leaves (trial, step, verdict, the study's trials right after the
// report was recorded) in sessionStorage, which outlives a reload of the page.
const REPORTS_KEY = 'tune-test-reports';
async function recordVerdicts(page) {
  await page.evaluate((key) => {
    const proto = window.lunarLab.wasm.TuneStudy.prototype;
    if (proto.reportUnrecorded) return;
    proto.reportUnrecorded = proto.report;
    proto.report = function (number, step, value) {
      const verdict = this.reportUnrecorded(number, step, value);
      const log = JSON.parse(sessionStorage.getItem(key) || '[]');
      log.push({ number, step, verdict, trials: this.view().trials });
      sessionStorage.setItem(key, JSON.stringify(log));
      return verdict;
    };
  }, REPORTS_KEY);
}
async function stopRecordingVerdicts(page) {
  return page.evaluate((key) => {
    const proto = window.lunarLab.wasm.TuneStudy.prototype;
    if (proto.reportUnrecorded) { proto.report = proto.reportUnrecorded; delete proto.reportUnrecorded; }
    const log = JSON.parse(sessionStorage.getItem(key) || '[]');
    sessionStorage.removeItem(key);
    return log;
  }, REPORTS_KEY);
}

// Optuna's MedianPruner rule, written from its documentation (docs/tuning.md): with at least
// `n_startup_trials` other trials complete and from step `n_warmup_steps` on, a trial stops when
// the best of its intermediate values so far is below the median of the complete trials' values
// at the step it just reported; a NaN evaluation stops it at once.
function medianSaysPrune({ n_startup_trials, n_warmup_steps }, trial, others) {
  const last = trial.intermediate[trial.intermediate.length - 1];
  if (last.value === null || Number.isNaN(last.value)) return true;
  const complete = others.filter((t) => t.state === 'complete');
  if (complete.length === 0 || complete.length < n_startup_trials || last.step < n_warmup_steps) return false;
  const at = complete.map((t) => t.intermediate.find((i) => i.step === last.step)).filter((i) => i && i.value !== null && !Number.isNaN(i.value)).map((i) => i.value).sort((a, b) => a - b);
  if (at.length === 0) return false;
  const n = at.length;
  const median = n % 2 ? at[(n - 1) / 2] : (at[n / 2 - 1] + at[n / 2]) / 2;
  return Math.max(...trial.intermediate.map((i) => i.value)) < median;
}

test('bad ranges are refused with a message naming the parameter, and no study starts', async () => {
  const { page } = shared.session;
  await page.waitForFunction(() => document.body.dataset.warm !== 'warming', null, { timeout: 120000 });
  await smallStudy(page);
  for (const [what, change, pattern, undo] of BAD_INPUTS) {
    await change(page);
    await refusedWithMessage(page, pattern, what);
    await undo(page);
  }
  assert.equal(await page.isHidden('#tune-study'), true, 'no study box');
});

test('a 12-trial PPO study on 2 workers prunes, draws, survives a reload mid-study and trains its best', async (t) => {
  const { page, errors } = shared.session;
  await clearMessages(page);
  await recordVerdicts(page);
  await page.click('#tune-start');
  await page.waitForFunction(() => window.lunarLab.tune.state === 'running' && window.lunarLab.tune.active.size === 2, null, { timeout: 60000 });
  await page.waitForFunction(() => window.lunarLab.tune.study.view().trials.some((t) => t.intermediate.length > 0), null, { timeout: 120000, polling: 250 });

  // Bad input while the study runs (one range, one file here; every kind below, on the study
  // restored after the reload): each is said, and the study goes on untouched.
  await BAD_INPUTS[0][1](page);
  await refusedWithMessage(page, BAD_INPUTS[0][2], `${BAD_INPUTS[0][0]}, while the study runs`);
  await BAD_INPUTS[0][3](page);
  const badFiles = await page.evaluate(() => {
    const { wasm, tune } = window.lunarLab;
    const s = new wasm.TuneStudy({ ...tune.settings, agent: 'dqn' }, undefined);
    const dqn = s.to_json();
    s.free();
    const v = JSON.parse(tune.study.to_json());
    v.trials[0].params.learning_rate = 5;
    return [
      ['dqn-study.json', dqn, 'a study of `dqn`, not `ppo`'],
      ['edited.json', JSON.stringify(v), 'trial 0: `learning_rate` = 5 lies outside the space'],
      ['broken.json', '{"format": "lunar-lab-study", "version": 1, "settings": ', 'not JSON'],
    ];
  });
  const refusedFile = async ([name, text, words], what) => {
    await clearMessages(page);
    const before = await view(page);
    const stateBefore = await state(page);
    await uploadStudy(page, name, text);
    await page.waitForSelector('.message.error');
    const message = await page.textContent('.message.error');
    assert.ok(message.includes(words), `${name}: "${message}" says "${words}"`);
    assert.match(message, /unchanged/, `${name}: says the study is kept`);
    assertKept(before, await view(page), `${name} ${what}`);
    if (stateBefore !== 'running') assert.equal(await state(page), stateBefore);
  };
  await refusedFile(badFiles[0], 'while the study runs');
  await clearMessages(page);

  // Mid-study: some trials finished, two running. The page goes away and comes back.
  await page.waitForFunction(() => {
    const v = window.lunarLab.tune.study.view();
    return v.complete + v.pruned >= 3 && v.running === 2;
  }, null, { timeout: 600000, polling: 250 });
  // The study file is written after every event; wait for the last write to land.
  await page.waitForFunction(() => !window.lunarLab.tune.saving, null, { timeout: 10000 });
  const beforeReload = await view(page);
  await reloadPage(page, () => window.lunarLab && window.lunarLab.tune && window.lunarLab.tune.study !== null);
  const restored = await view(page);
  assert.equal(await page.inputValue('#tune-trials'), String(TRIALS), 'the form shows the restored study\'s settings');
  assert.equal(await page.inputValue('#tune-steps'), '6000');
  assert.equal(await page.isChecked(`${dim('n_steps')} input[data-value="512"]`), false, 'the rows show the study\'s space');
  assert.equal(await page.inputValue(`${dim('hidden')} .mode`), 'fix');
  assert.deepEqual(JSON.parse(await page.inputValue('#tune-space-extra')), { n_envs: 4 });
  assert.equal(await state(page), 'stopped', 'a restored study waits for Resume');
  assert.ok(restored.trials.length >= beforeReload.trials.length, 'every handed-out trial is back');
  const interrupted = restored.trials.filter((t) => t.state === 'running');
  assert.ok(interrupted.length >= 1, 'trials were running when the page went away');
  const finishedBefore = restored.trials.filter((t) => t.state !== 'running');
  assert.match(await page.textContent('#messages'), /Restored the study of \d+ trials; \d+ trials? that were running run again/);
  // Every kind of bad input on the restored study: said, and the study stays as it is, stopped.
  for (const [what, change, pattern, undo] of BAD_INPUTS) {
    await change(page);
    await refusedWithMessage(page, pattern, `${what}, on the restored study`);
    await undo(page);
  }
  for (const file of badFiles) await refusedFile(file, 'on the restored study');
  assert.deepEqual(await view(page), restored, 'the restored study is exactly as it was read back');
  await clearMessages(page);
  await recordVerdicts(page);
  await page.click('#tune-study [data-act="resume"]');
  await page.waitForFunction(() => window.lunarLab.tune.state === 'running', null, { timeout: 10000 });
  assert.equal(await page.isHidden('#tune-error'), true, 'resuming clears the last refusal');
  // Stop ends the workers; their trials wait, as after a reload, and Resume runs them again.
  const finishedAtResume = restored.trials.length - interrupted.length;
  await page.waitForFunction((n) => {
    const v = window.lunarLab.tune.study.view();
    return v.complete + v.pruned > n && v.running > 0;
  }, finishedAtResume, { timeout: 600000, polling: 100 });
  await page.click('#tune-study [data-act="stop"]');
  assert.equal(await state(page), 'stopped');
  assert.equal(await page.evaluate(() => window.lunarLab.tune.active.size), 0, 'no worker left training');
  const stopped = await view(page);
  assert.ok(stopped.running > 0, 'its running trials wait to run again');
  await page.click('#tune-study [data-act="resume"]');
  await page.waitForFunction(() => window.lunarLab.tune.state === 'finished', null, { timeout: 900000, polling: 500 });
  for (const t of stopped.trials.filter((x) => x.state === 'running')) interrupted.push(t);

  const done = await view(page);
  assert.equal(done.trials.length, TRIALS, 'twelve trials');
  assert.equal(done.failed, 0, `no trial failed: ${JSON.stringify(done.trials.filter((t) => t.state === 'failed').map((t) => t.error))}`);
  assert.equal(done.complete + done.pruned, TRIALS, 'every trial complete or pruned');
  assert.ok(done.pruned >= 1, `at least one trial pruned (${done.pruned})`);
  // That some trial is pruned follows from this seed's curves and the workers' order, not from
  // the settings alone: no pruner setting makes it certain (a study whose every trial beats the
  // ones before it at every evaluation never prunes), and a study cannot hand chosen trials a
  // chosen parameter. What holds for any curves and any order is checked next.
  // The pruner's verdicts against the median rule, each with the study as it stood when the
  // trial reported (which trials had completed by then depends on the two workers' timing, so
  // the rule is applied to what the study held at that moment, not to its end state).
  const reports = await stopRecordingVerdicts(page);
  const pruner = done.settings.pruner;
  assert.equal(pruner.kind, 'median');
  for (const r of reports) {
    const trial = r.trials[r.number];
    const others = r.trials.filter((x) => x.number !== r.number);
    const last = trial.intermediate[trial.intermediate.length - 1];
    assert.equal(last && last.step, r.step, `trial ${r.number}'s report at ${r.step} is recorded`);
    const complete = others.filter((x) => x.state === 'complete').map((x) => `${x.number}: ${x.intermediate.find((i) => i.step === r.step)?.value}`);
    assert.equal(r.verdict, medianSaysPrune(pruner, trial, others),
      `trial ${r.number} at ${r.step} (best so far ${Math.max(...trial.intermediate.map((i) => i.value))}; complete then: ${complete.join(', ')}): pruned iff the median rule says so`);
  }
  // Every evaluation of the finished study was judged, and its verdicts are the trials' ends: a
  // pruned trial stopped at its first "prune", a complete one never heard one (a trial that ran
  // again after an interruption is judged by its last run, whose reports come last).
  for (const t of done.trials) {
    const verdicts = t.intermediate.map((i) => {
      const r = reports.findLast((x) => x.number === t.number && x.step === i.step);
      assert.ok(r, `trial ${t.number}'s evaluation at ${i.step} was judged`);
      assert.equal(r.trials[t.number].intermediate.find((j) => j.step === i.step).value, i.value, `trial ${t.number} at ${i.step}: the value judged is the one kept`);
      return r.verdict;
    });
    if (t.state === 'pruned') assert.deepEqual(verdicts, [...verdicts.slice(0, -1).map(() => false), true], `trial ${t.number}: pruned at its first "prune"`);
    else assert.ok(verdicts.every((v) => !v), `trial ${t.number}: complete, never told to stop`);
  }
  t.diagnostic(`${done.complete} complete, ${done.pruned} pruned (${done.trials.filter((x) => x.state === 'pruned').map((x) => `${x.number} at ${x.intermediate[x.intermediate.length - 1].step}`).join(', ')}); ${reports.length} verdicts checked`);
  // The interrupted trials ran again with their parameters; the finished ones kept theirs.
  for (const t of interrupted) assert.deepEqual(done.trials[t.number].params, t.params, `trial ${t.number} keeps its parameters`);
  for (const t of finishedBefore) assert.deepEqual(done.trials[t.number], t, `trial ${t.number} is as it was`);
  for (const t of done.trials.filter((x) => x.state === 'pruned')) assert.ok(t.intermediate.length >= 1, `trial ${t.number} was pruned at an evaluation`);
  for (const t of done.trials.filter((x) => x.state === 'complete')) {
    assert.equal(t.intermediate.length, 3, `trial ${t.number}: evaluations at 2,000, 4,000 and 6,000`);
    const mean = t.intermediate.reduce((a, b) => a + b.value, 0) / 3;
    assert.ok(Math.abs(mean - t.value) < 1e-6 * Math.max(1, Math.abs(mean)), `trial ${t.number}: the objective is the mean of its last 3 evaluations`);
  }
  const best = done.trials.filter((t) => t.state === 'complete').reduce((a, b) => (b.value > a.value ? b : a));
  assert.equal(done.best, best.number, 'the best trial is the complete one with the highest objective');
  // Deterministic for its seed: a fresh study of the same settings and space draws the same
  // parameters (random search), and the best trial trained again here, in one piece per
  // evaluation instead of the worker's clock-sized chunks, evaluates to the same values.
  const again = await page.evaluate((n) => {
    const { wasm, tune } = window.lunarLab;
    const v = tune.study.view();
    // The study's space as a space file (its dimensions, and the values it fixed).
    const file = { ...v.fixed };
    for (const d of v.space) file[d.name] = d.kind === 'categorical' ? { values: d.values } : { low: d.low, high: d.high, log: d.log };
    const fresh = new wasm.TuneStudy(tune.settings, JSON.stringify(file));
    const params = [];
    for (let k = 0; k < n; k++) params.push(fresh.ask(n).params);
    fresh.free();
    const trial = new wasm.TuneTrial(tune.settings, tune.study.best_config(), tune.settings.seed + v.best, undefined);
    const curve = [];
    for (;;) {
      const a = trial.advance(tune.settings.eval_every);
      if (a.evaluation) curve.push(a.evaluation);
      if (a.finished) break;
    }
    trial.free();
    return { params, curve };
  }, TRIALS);
  assert.deepEqual(again.params, done.trials.map((t) => t.params), 'the same seed draws the same trials');
  assert.deepEqual(again.curve.slice(0, 3).map((i) => i.step), best.intermediate.map((i) => i.step));
  for (const [k, i] of best.intermediate.entries()) assert.ok(Math.abs(again.curve[k].value - i.value) <= 1e-6 * Math.max(1, Math.abs(i.value)), `evaluation ${k}: ${again.curve[k].value} vs ${i.value}`);

  // The table: one row per trial, pruned ones marked, best one marked; sortable by objective.
  await page.waitForFunction((n) => document.querySelectorAll('#tune-table tbody tr').length === n, TRIALS, { timeout: 5000 });
  const prunedRows = await page.$$eval('#tune-table tbody tr.pruned', (rows) => rows.map((r) => r.querySelector('.state').textContent));
  assert.equal(prunedRows.length, done.pruned, 'pruned rows marked');
  for (const text of prunedRows) assert.match(text, /^pruned at [\d,]+$/);
  assert.equal(await page.getAttribute('#tune-table tbody tr.best', 'data-trial'), String(best.number));
  await page.click('#tune-table th[data-key="value"]');
  const order = await page.$$eval('#tune-table tbody tr', (rows) => rows.map((r) => Number(r.dataset.trial)));
  assert.equal(order[0], best.number, 'sorted by objective, best first');
  // The scatter plot: a point per complete or pruned trial; the curves: the best trial's.
  await page.selectOption('#tune-plot-param', 'learning_rate');
  assert.equal(await page.getAttribute('#tune-scatter', 'data-points'), String(TRIALS));
  assert.equal(await page.getAttribute('#tune-scatter', 'data-param'), 'learning_rate');
  assert.equal(await page.getAttribute('#tune-curve', 'data-best'), String(best.number));
  assert.equal(await page.getAttribute('#tune-curve', 'data-best-points'), '3');
  // Importance: a bar per searched parameter, over the complete trials, within its range.
  const bars = await page.$$eval('#tune-importance .bar', (rows) => rows.map((r) => [r.dataset.param, r.dataset.value === undefined ? null : Number(r.dataset.value)]));
  assert.deepEqual(bars.map((b) => b[0]), done.space.map((d) => d.name));
  assert.equal(await page.getAttribute('#tune-importance', 'data-trials'), String(done.complete));
  for (const [name, value] of bars) if (value !== null) assert.ok(value >= -1 && value <= 1, `${name}: ${value}`);
  assert.ok(bars.some((b) => b[1] !== null), 'some importance figure');
  await page.locator('#tune-panel').screenshot({ path: join(ARTIFACTS, 'tune-study.png') });

  // Train with the best: a normal run whose hyperparameters are exactly the best trial's.
  const bestConfig = await page.evaluate(() => window.lunarLab.tune.study.best_config());
  const runsBefore = await page.evaluate(() => window.lunarLab.trainer.runs.size);
  await page.click('#tune-study [data-act="best"]');
  await page.waitForFunction((n) => window.lunarLab.trainer.runs.size === n + 1, runsBefore, { timeout: 10000 });
  const run = await page.evaluate(() => {
    const r = [...window.lunarLab.trainer.runs.values()].pop();
    return { kindId: r.kindId, config: r.config, experiment: !!r.experiment };
  });
  assert.equal(run.kindId, 'ppo');
  assert.equal(run.experiment, false, 'one run, not an experiment');
  for (const [key, value] of Object.entries(bestConfig)) assert.deepEqual(run.config[key], value, `the run's ${key}`);
  for (const [key, value] of Object.entries(best.params)) assert.deepEqual(run.config[key], value, `the run's ${key} is the best trial's`);
  assert.equal(run.config.total_steps, 6000);
  assert.equal(await page.inputValue('#hparams .field[data-name="learning_rate"] input'), String(best.params.learning_rate), 'the form shows it');
  await page.waitForFunction(() => [...window.lunarLab.trainer.runs.values()].pop().state === 'training', null, { timeout: 60000 });
  assert.deepEqual(errors, [], 'no console errors');
});

test('a trial whose worker goes silent fails saying so, the study goes on; Remove drops the study from the page and the browser; the defaults run as trial 0 when asked', async () => {
  const { page } = shared.session;
  await clearMessages(page);
  const finalStudy = await page.evaluate(() => window.lunarLab.tune.study.to_json());
  await page.click('#tune-study [data-act="remove"]');
  assert.equal(await page.isHidden('#tune-study'), true);
  await page.waitForFunction(() => new Promise((resolve) => {
    const req = indexedDB.open('lunar-lab');
    req.onsuccess = () => { const get = req.result.transaction('kv').objectStore('kv').get('tune:study'); get.onsuccess = () => resolve(get.result === undefined); };
  }), null, { timeout: 10000 });
  // A study file (the one just removed) loads back through the panel's upload.
  await uploadStudy(page, 'study.json', finalStudy);
  await page.waitForFunction(() => window.lunarLab.tune.state === 'finished', null, { timeout: 10000 });
  assert.equal((await view(page)).trials.length, TRIALS, 'the uploaded study holds its trials');
  assert.match(await page.textContent('.message.ok:last-child'), /study\.json: a study of 12 trials loaded/);
  await page.click('#tune-study [data-act="remove"]');
  await page.fill('#tune-trials', '3');
  // This one runs the defaults as trial 0 (as `lunar tune --enqueue-defaults`) and judges the
  // final evaluation alone. The space above left out PPO's default n_steps: refused, saying so.
  await page.check('#tune-enqueue-defaults');
  await page.fill('#tune-last-k', '1');
  await clearMessages(page);
  await refusedWithMessage(page, /trial 0 cannot be the defaults.*n_steps.*its default 1024 lies outside the space/, 'the defaults outside the space');
  await page.check(`${dim('n_steps')} input[data-value="1024"]`);
  await page.evaluate(() => { window.lunarLab.trainer.silentWorkerMs = 1500; });
  await page.click('#tune-start');
  await page.waitForFunction(() => window.lunarLab.tune.active.size === 2, null, { timeout: 30000 });
  // The worker of trial 0 dies without a word (as when the browser reclaims it).
  await page.evaluate(() => window.lunarLab.tune.active.get(0).worker.terminate());
  await page.waitForFunction(() => window.lunarLab.tune.state === 'finished', null, { timeout: 300000, polling: 250 });
  const v = await view(page);
  assert.equal(v.trials[0].state, 'failed');
  assert.match(v.trials[0].error, /its worker said nothing for \d+ s/);
  assert.equal(v.trials.length, 3, 'the other trials ran');
  assert.equal(v.settings.last_k, 1);
  assert.equal(v.enqueued.length, 1);
  const defaults = await page.evaluate(() => window.lunarLab.trainer.kind('ppo').defaults);
  for (const d of v.space) assert.deepEqual(v.trials[0].params[d.name], defaults[d.name], `trial 0 trains with the default ${d.name}`);
  assert.notDeepEqual(v.trials[1].params, v.trials[0].params, 'trial 1 is the sampler\'s');
  assert.equal(await page.getAttribute('#tune-table tr[data-trial="0"]', 'data-given'), 'true');
  assert.ok(v.trials.slice(1).every((t) => t.state === 'complete' || t.state === 'pruned'));
  await page.waitForFunction(() => /^failed: its worker said nothing/.test(document.querySelector('#tune-table tr[data-trial="0"] .state')?.textContent), null, { timeout: 5000 });
  await page.evaluate(() => { window.lunarLab.trainer.silentWorkerMs = 60000; });
  await page.locator('#tune-panel').screenshot({ path: join(ARTIFACTS, 'tune-failed-trial.png') });
});
