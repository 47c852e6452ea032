// Experiments in the page: the Seeds field (bad counts refused with a message), K runs of one
// configuration on seeds s, s+1, … with no more training at once than the machine has cores, the
// chart's median line with its interquartile band, the card's aggregate, the comparison view (table,
// sentence, CSV and JSON downloads) and experiments surviving a reload.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { sharedPage, screenshot, clearMessages, reloadPage, cpuMeter, sleep } from './harness.js';

const shared = sharedPage();

// A tiny DQN: an evaluation (5 greedy episodes) every twentieth of 3,000 steps.
async function tinyDqn(page, hidden) {
  await page.selectOption('#agent-kind', 'dqn');
  await page.evaluate(() => { document.getElementById('hparams-box').open = true; });
  for (const [name, value] of [['total_steps', '3000'], ['learning_starts', '500'], ['hidden', hidden], ['buffer_size', '3000']]) {
    await page.fill(`#hparams .field[data-name="${name}"] input`, value);
  }
  await page.evaluate(() => { document.getElementById('hparams-box').open = false; });
}

const experimentState = (page, id) => page.getAttribute(`.experiment[data-experiment="${id}"]`, 'data-state');

async function startExperiment(page, seeds) {
  const id = await page.evaluate(() => window.lunarLab.trainer.nextExperimentId);
  await page.fill('#seeds', String(seeds));
  await page.click('#start');
  await page.waitForSelector(`.experiment[data-experiment="${id}"]`);
  return id;
}

async function waitFinished(page, id) {
  await page.waitForFunction((i) => document.querySelector(`.experiment[data-experiment="${i}"]`)?.dataset.state === 'finished'
    && document.querySelector(`.experiment[data-experiment="${i}"] .aggregate`).dataset.iqm !== undefined
    && /final/.test(document.querySelector(`.experiment[data-experiment="${i}"] .aggregate`).textContent), id, { timeout: 400000, polling: 500 });
}

// Each run's final greedy mean and its seed, read from the runs themselves.
const finals = (page, id) => page.evaluate((i) => window.lunarLab.trainer.experiments.get(i).members
  .map((r) => ({ seed: r.seed, final: r.evaluations[r.evaluations.length - 1].mean, evals: r.evaluations.length, state: r.state })), id);

test('a seed count of 0, a word or more than the page allows is refused with a message, and nothing starts', async () => {
  const { page } = shared.session;
  await page.waitForFunction(() => document.body.dataset.warm !== 'warming', null, { timeout: 120000 });
  await tinyDqn(page, '64, 64');
  const max = await page.evaluate(() => window.lunarLab.trainer.maxSeeds);
  assert.equal(max, 4 * await page.evaluate(() => navigator.hardwareConcurrency), 'four rounds of the cores');
  for (const [value, pattern] of [['0', /at least 1 seed/], [String(max + 1), new RegExp(`more than this page runs \\(at most ${max}`)], ['2.5', /not a number of seeds/]]) {
    await clearMessages(page);
    await page.fill('#seeds', value);
    await page.click('#start');
    const text = await page.textContent('.message.error');
    assert.match(text, pattern, `seeds "${value}"`);
    assert.match(await page.textContent('#seeds-error'), pattern);
    assert.equal(await page.evaluate(() => window.lunarLab.trainer.runs.size), 0, 'no run started');
    assert.equal(await page.evaluate(() => window.lunarLab.trainer.experiments.size), 0, 'no experiment started');
  }
  await screenshot(page, 'experiment-bad-seeds');
  await page.fill('#seeds', '1');
  assert.equal(await page.isHidden('#seeds-error'), true, 'a valid count clears the message');
  await clearMessages(page);
});

test('3 seeds train on consecutive seeds, at most one per core at once; the chart draws the band and the card the aggregate', async (t) => {
  const { page, errors } = shared.session;
  await tinyDqn(page, '64, 64');
  const cores = await page.evaluate(() => navigator.hardwareConcurrency);
  const id = await startExperiment(page, 3);
  await page.waitForFunction((i) => window.lunarLab.trainer.experiments.get(i).members.some((r) => r.state === 'training'), id, { timeout: 60000 });
  // While the runs train: how many hold a worker, and how busy the page's own thread is.
  const meter = cpuMeter(shared.session, shared.server);
  let most = 0;
  let queuedSeen = false;
  for (let k = 0; k < 10; k++) {
    const states = await page.evaluate((i) => window.lunarLab.trainer.experiments.get(i).members.map((r) => r.state), id);
    most = Math.max(most, states.filter((s) => s === 'training' || s === 'starting' || s === 'paused').length);
    queuedSeen ||= states.includes('queued');
    await sleep(300);
  }
  const cpu = meter.stop();
  assert.ok(most <= cores, `${most} runs trained at once on ${cores} cores`);
  if (cores < 3) assert.ok(queuedSeen, 'the third seed waited for a core');
  if (cpu && cpu.mainRan !== null) {
    t.diagnostic(`page main thread while ${most} runs trained: ${(100 * cpu.mainRan).toFixed(1)} % of a core (waited ${(100 * cpu.mainWaited).toFixed(1)} %), other processes ${cpu.foreignCores.toFixed(2)} cores`);
    assert.ok(cpu.mainRan < 0.5, `the page's thread stays mostly idle while runs train (${(100 * cpu.mainRan).toFixed(1)} % of a core)`);
  }
  await waitFinished(page, id);

  const runs = await finals(page, id);
  assert.deepEqual(runs.map((r) => r.seed), [runs[0].seed, runs[0].seed + 1, runs[0].seed + 2], 'seeds s, s+1, s+2');
  assert.ok(runs.every((r) => r.state === 'finished' && r.evals >= 2), JSON.stringify(runs));
  const agg = await page.evaluate((i) => ({ ...document.querySelector(`.experiment[data-experiment="${i}"] .aggregate`).dataset,
    text: document.querySelector(`.experiment[data-experiment="${i}"] .aggregate`).textContent }), id);
  const values = runs.map((r) => r.final);
  const [iqm, lo, hi] = [Number(agg.iqm), Number(agg.lo), Number(agg.hi)];
  // With 3 runs the IQM drops no run (floor(3/4) = 0 at each end): it is their mean.
  const mean = values.reduce((a, b) => a + b, 0) / values.length;
  assert.ok(Math.abs(iqm - mean) < 1e-3, `IQM ${iqm} of 3 runs is their mean ${mean}`);
  assert.ok(lo <= iqm && iqm <= hi && lo >= Math.min(...values) - 1e-3 && hi <= Math.max(...values) + 1e-3, `CI [${lo}, ${hi}] around ${iqm} within the runs' range`);
  assert.equal(Number(agg.solvedShare), values.filter((v) => v >= 200).length / 3);
  assert.match(agg.text, /IQM of the final evaluations: -?\d+\.\d \[-?\d+\.\d, -?\d+\.\d\] \(95 % CI\)/);
  assert.match(agg.text, /\d of 3 ≥ 200/);
  assert.match(agg.text, /median steps to 200: (not reached \(0 of 3 reached it\)|[\d,]+ \(\d of 3 reached it\))/);

  // The band: one row per evaluation point, between the runs' lowest and highest means there.
  const band = await page.evaluate((i) => window.lunarLab.chart.groups.get(`experiment:${i}`).band, id);
  assert.ok(band.length >= 2, `${band.length} band rows`);
  // The k-th point is every run's k-th evaluation; a run whose last scheduled evaluation fell on
  // its final one has one evaluation fewer, so the last point may have fewer runs.
  const counts = runs.map((r) => r.evals);
  assert.equal(band.length, Math.max(...counts));
  for (const [k, row] of band.entries()) {
    assert.ok(row.q25 <= row.median && row.median <= row.q75, JSON.stringify(row));
    assert.equal(row.runs, counts.filter((n) => n > k).length, `runs at point ${k}`);
  }
  const hiddenRuns = await page.evaluate((i) => window.lunarLab.trainer.experiments.get(i).members.every((r) => window.lunarLab.chart.series.get(r.id).hidden), id);
  assert.ok(hiddenRuns, 'the runs themselves are hidden behind the band');
  await page.evaluate(() => document.getElementById('chart').scrollIntoView());
  await sleep(400);
  await screenshot(page, 'experiment-band', { fullPage: false });
  await page.check(`.experiment[data-experiment="${id}"] [data-act="show-runs"]`);
  const shown = await page.evaluate((i) => window.lunarLab.trainer.experiments.get(i).members.every((r) => !window.lunarLab.chart.series.get(r.id).hidden), id);
  assert.ok(shown, 'the toggle shows the runs');
  await sleep(400);
  await screenshot(page, 'experiment-band-runs', { fullPage: false });
  await page.uncheck(`.experiment[data-experiment="${id}"] [data-act="show-runs"]`);
  assert.deepEqual(errors, []);
});

test('two experiments compare in one chart and a table; the sentence, CSV and JSON carry the same figures', async () => {
  const { page, errors } = shared.session;
  await tinyDqn(page, '32');
  const second = await startExperiment(page, 2);
  await waitFinished(page, second);
  const first = second - 1;
  await page.evaluate(() => { document.getElementById('compare-box').open = true; });
  await page.waitForSelector(`#compare-choices input[value="experiment:${second}"]`);
  await page.check(`#compare-choices input[value="experiment:${first}"]`);
  // One ticked: not a comparison.
  await clearMessages(page);
  await page.click('#compare-go');
  assert.match(await page.textContent('.message.error'), /at least two/);
  await page.check(`#compare-choices input[value="experiment:${second}"]`);
  await page.click('#compare-go');
  await page.waitForSelector('#compare-out:not([hidden])');
  const rows = await page.$$eval('#compare-table tr', (trs) => trs.map((tr) => [...tr.children].map((c) => c.textContent)));
  assert.equal(rows.length, 3, 'a header and a row per experiment');
  const cardIqm = async (i) => Number(await page.getAttribute(`.experiment[data-experiment="${i}"] .aggregate`, 'data-iqm'));
  const iqms = [await cardIqm(first), await cardIqm(second)];
  for (const [k, row] of rows.slice(1).entries()) {
    assert.ok(row[2].startsWith(iqms[k].toFixed(1)), `table IQM ${row[2]} is the card's ${iqms[k]}`);
    assert.equal(row[1], String(k === 0 ? 3 : 2));
    assert.ok(/^\d+\.\d s$/.test(row[6]) && parseFloat(row[6]) > 0, `training time ${row[6]}`);
    assert.match(row[7], /\d+\.\d s/, 'wall time');
  }
  const words = await page.textContent('#compare-words');
  const top = iqms[0] >= iqms[1] ? 0 : 1;
  assert.match(words, new RegExp(`^DQN × ${top === 0 ? 3 : 2} seeds's IQM -?\\d+ \\[-?\\d+, -?\\d+\\] (is above|equals) DQN × ${top === 0 ? 2 : 3} seeds's`));
  assert.match(words, /the intervals (overlap, so 2 seeds cannot tell them apart|do not overlap)/);
  assert.equal(await page.evaluate(() => window.lunarLab.trainer.compare.chart.groups.size), 2, 'both bands on the comparison chart');
  await page.evaluate(() => document.getElementById('compare-box').scrollIntoView());
  await sleep(400);
  await screenshot(page, 'experiment-compare', { fullPage: false });

  const [csvFile] = await Promise.all([page.waitForEvent('download'), page.click('#compare-csv')]);
  assert.equal(csvFile.suggestedFilename(), 'lunar-comparison.csv');
  const lines = readFileSync(await csvFile.path(), 'utf8').trim().split('\n');
  const header = lines[0].split(',');
  assert.equal(lines.length, 3);
  for (const col of ['label', 'runs', 'iqm', 'iqm_lo', 'iqm_hi', 'solved_share', 'median_env_steps_to_200', 'train_seconds', 'wall_seconds']) assert.ok(header.includes(col), col);
  for (const [k, line] of lines.slice(1).entries()) assert.equal(Number(line.split(',')[header.indexOf('iqm')]), iqms[k]);

  const [jsonFile] = await Promise.all([page.waitForEvent('download'), page.click('#compare-json')]);
  const json = JSON.parse(readFileSync(await jsonFile.path(), 'utf8'));
  assert.equal(json.format, 'lunar-lab-comparison');
  assert.equal(json.items.length, 2);
  assert.deepEqual(json.items.map((i) => i.runs.length), [3, 2]);
  assert.deepEqual(json.items.map((i) => i.summary.iqm.estimate), iqms);
  assert.equal(json.summary_line, words);
  for (const item of json.items) {
    const finalsOf = item.runs.map((r) => r.evaluations[r.evaluations.length - 1].mean);
    assert.deepEqual(item.summary.final_means, finalsOf, 'the summary is over the runs the file carries');
  }
  assert.deepEqual(errors, []);
});

test('experiments survive a reload with their runs, band and aggregate', async () => {
  const { page, errors } = shared.session;
  const before = await page.evaluate(() => [...window.lunarLab.trainer.experiments.values()].map((e) => ({
    id: e.id, seeds: e.members.map((r) => r.seed), iqm: e.summary.iqm.estimate, band: e.band.length })));
  await sleep(1500);   // the last checkpoints are written
  await reloadPage(page, () => window.lunarLab.trainer.experiments.size === 2
    && [...window.lunarLab.trainer.experiments.values()].every((e) => e.summary));
  const after = await page.evaluate(() => [...window.lunarLab.trainer.experiments.values()].map((e) => ({
    id: e.id, seeds: e.members.map((r) => r.seed), iqm: e.summary.iqm.estimate, band: e.band.length })));
  const byId = (list) => [...list].sort((a, b) => a.id - b.id);
  assert.deepEqual(byId(after), byId(before));
  for (const e of after) assert.equal(await experimentState(page, e.id), 'finished');
  await screenshot(page, 'experiment-restored');
  assert.deepEqual(errors, []);
});
