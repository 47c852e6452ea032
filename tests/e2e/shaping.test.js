// The reward shaping lab in the page: a weight per reward term in the environment settings (built
// from the module's term list, Gymnasium's values marked), bad weights refused with the module's
// message and the env in force kept, and a run trained with the fuel terms at 0 whose card reports
// both its reshaped return and Gymnasium's, with the weights that differ; that run's evaluation
// line on the chart, its CSV's eval_mean and the figures a comparison ranks it by are Gymnasium's
// return, the reshaped figures kept in columns of their own and its training dots marked reshaped.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { sharedPage, screenshot, clearMessages, reloadPage } from './harness.js';

const shared = sharedPage();
let reshapedRun = null;   // the id of the run trained with the fuel weights at 0

const weightField = (term) => `#reward-weights label[data-term="${term}"] input`;

async function openSettings(page) {
  await page.evaluate(() => { document.querySelector('.env-settings').open = true; });
}

test('a field per reward term, from the module, at Gymnasium\'s weights and marked so; the reset button restores them', async () => {
  const { page, errors } = shared.session;
  await openSettings(page);
  const { terms, fields } = await page.evaluate(() => {
    const info = window.lunarLab.wasm.env_info();
    return {
      terms: info.reward_terms.map((t) => ({ ...t, standard: info.standard_reward_weights[t.name], max: info.max_reward_weight })),
      fields: [...document.querySelectorAll('#reward-weights label')].map((l) => ({
        name: l.dataset.term, title: l.title, value: Number(l.querySelector('input').value),
        min: Number(l.querySelector('input').min), max: Number(l.querySelector('input').max),
        marked: !l.querySelector('.standard-mark').hidden,
      })),
    };
  });
  assert.ok(terms.length >= 2, 'the module names its reward terms');
  assert.deepEqual(fields, terms.map((t) => ({ name: t.name, title: t.about, value: t.standard, min: -t.max, max: t.max, marked: true })));

  await page.fill(weightField('main_engine'), '0');
  assert.equal(await page.isHidden('#reward-weights label[data-term="main_engine"] .standard-mark'), true, 'a changed weight is not marked as Gymnasium\'s');
  assert.equal(await page.isHidden('#reward-weights label[data-term="side_engine"] .standard-mark'), false);
  await page.click('#reward-standard');
  assert.equal(Number(await page.inputValue(weightField('main_engine'))), terms.find((t) => t.name === 'main_engine').standard);
  assert.equal(await page.isHidden('#reward-weights label[data-term="main_engine"] .standard-mark'), false);
  assert.deepEqual(errors, []);
});

test('an absurd weight is refused with the module\'s message, an empty one as no number; the env in force stays', async () => {
  const { page } = shared.session;
  await openSettings(page);
  const before = await page.evaluate(() => JSON.stringify(window.lunarLab.flight.envConfig));
  for (const [value, shown] of [['1000', /reward_weights\.main_engine = 1000, expected/], ['', /reward_weights\.main_engine: "" is not a number/]]) {
    await clearMessages(page);
    await page.fill(weightField('main_engine'), value);
    await page.click('#apply-env');
    await page.waitForSelector('.message.error');
    const text = await page.textContent('.message.error');
    assert.match(text, /not valid/);
    assert.match(text, shown, `the message names the term (${value || 'empty'}): ${text}`);
    assert.equal(await page.evaluate(() => JSON.stringify(window.lunarLab.flight.envConfig)), before, 'the env config in force is unchanged');
  }
  await screenshot(page, 'shaping-bad-weight');
  await page.click('#reward-standard');
  await clearMessages(page);
});

test('a DQN run with the fuel weights at 0 trains on them, saves them, and its card shows both returns and the weights', async () => {
  const { page, errors } = shared.session;
  await openSettings(page);
  await page.fill(weightField('main_engine'), '0');
  await page.fill(weightField('side_engine'), '0');
  await page.click('#apply-env');
  await page.waitForSelector('.message.ok');
  const weights = await page.evaluate(() => window.lunarLab.flight.envConfig.reward_weights);
  assert.equal(weights.main_engine, 0);
  assert.equal(weights.side_engine, 0);

  // A tiny DQN: an evaluation (5 greedy episodes) every twentieth of 3,000 steps.
  await page.selectOption('#agent-kind', 'dqn');
  await page.evaluate(() => { document.getElementById('hparams-box').open = true; });
  for (const [name, value] of [['total_steps', '3000'], ['learning_starts', '500'], ['hidden', '64, 64'], ['buffer_size', '3000']]) {
    await page.fill(`#hparams .field[data-name="${name}"] input`, value);
  }
  const id = await page.evaluate(() => window.lunarLab.trainer.nextId);
  reshapedRun = id;
  await page.click('#start');
  // Its 3,000 steps end by themselves: with the page's fast DQN preset within about a second, so
  // the run may be over before a Stop could be pressed.
  await page.waitForFunction((i) => window.lunarLab.trainer.runs.get(i)?.state === 'finished', id, { timeout: 180000, polling: 500 });
  assert.ok(await page.evaluate((i) => window.lunarLab.trainer.runs.get(i).curve.evals.length >= 2, id), 'the run was evaluated on the way');
  await page.waitForFunction((i) => {
    const run = window.lunarLab.trainer.runs.get(i);
    const box = document.querySelector(`.run[data-run="${i}"] .eval`);
    return run.evaluation && box.textContent.includes(run.evaluation.stats.mean.toFixed(1));
  }, id, { timeout: 30000 });

  const card = await page.evaluate(async (i) => {
    const run = window.lunarLab.trainer.runs.get(i);
    const el = document.querySelector(`.run[data-run="${i}"]`);
    const { storage } = await import('./storage.js');
    const saved = await storage.get(`run:${i}`);
    return {
      eval: el.querySelector('.eval').textContent, weights: el.querySelector('.weights').textContent,
      weightsHidden: el.querySelector('.weights').hidden, solved: el.dataset.solved,
      stats: run.evaluation.stats, trained: run.envConfig.reward_weights, saved: saved.envConfig.reward_weights,
    };
  }, id);
  console.log(`# card: ${card.eval} | ${card.weights}`);
  assert.equal(card.trained.main_engine, 0, 'the run trains on the reshaped reward');
  assert.equal(card.trained.side_engine, 0);
  assert.deepEqual(card.saved, card.trained, 'the weights are in the run\'s saved settings');

  // The evaluation carries Gymnasium's returns of the same episodes; with the fuel left out the
  // reshaped return of every episode is at least its standard one (fuel only costs).
  const { standard } = card.stats;
  assert.ok(standard, 'a reshaped run\'s evaluation has the standard returns');
  assert.equal(standard.returns.length, card.stats.returns.length);
  for (let k = 0; k < standard.returns.length; k++) assert.ok(card.stats.returns[k] >= standard.returns[k] - 1e-3, `episode ${k}: reshaped ${card.stats.returns[k]} < standard ${standard.returns[k]}`);
  assert.match(card.eval, new RegExp(`Gymnasium's return ${standard.mean.toFixed(1)} ± ${standard.std.toFixed(1)}`));
  assert.match(card.eval, new RegExp(`reshaped reward ${card.stats.mean.toFixed(1)} ± ${card.stats.std.toFixed(1)}`));
  assert.equal(card.solved, String(standard.mean >= 200), 'solved is judged on Gymnasium\'s return');
  assert.equal(card.weightsHidden, false);
  assert.match(card.weights, /main engine ×0/);
  assert.match(card.weights, /side engine ×0/);
  assert.doesNotMatch(card.weights, /distance|crash|rest/, 'only the weights that differ are listed');
  await clearMessages(page);
  await page.evaluate(() => { document.getElementById('hparams-box').open = false; });
  await screenshot(page, 'shaping-run-card');
  assert.deepEqual(errors, []);
});

test('the reshaped run\'s evaluation line, CSV and comparison figures are Gymnasium\'s return, the reshaped ones beside', async () => {
  const { page, errors } = shared.session;
  assert.ok(reshapedRun !== null, 'the previous test trained the reshaped run');
  const id = reshapedRun;
  const seen = await page.evaluate((i) => {
    const { trainer } = window.lunarLab;
    const run = trainer.runs.get(i);
    const box = document.querySelector(`.run[data-run="${i}"] .eval`);
    const single = trainer.compare.candidates().find((c) => c.key === `run:${i}`);
    return {
      cardStandard: Number(box.dataset.standardMean), cardReshaped: Number(box.dataset.mean), at: run.evaluation.at,
      lastEval: trainer.chart.lastEval(i), evals: run.curve.evals.length,
      iqm: trainer.stats.summary(single.runs()).iqm.estimate, reshapedFlag: single.reshaped,
      legend: document.getElementById('chart-legend').textContent,
    };
  }, id);
  console.log(`# chart's last evaluation ${JSON.stringify(seen.lastEval)}, card: Gymnasium's ${seen.cardStandard}, reshaped ${seen.cardReshaped}; comparison IQM ${seen.iqm}`);
  // With the fuel at 0 the reshaped return exceeds Gymnasium's by the fuel the flights burnt: the
  // checks below can only tell the two apart if they differ.
  assert.ok(seen.cardReshaped > seen.cardStandard, `reshaped ${seen.cardReshaped} > Gymnasium's ${seen.cardStandard}`);
  assert.equal(seen.lastEval[0], seen.at, 'the chart ends on the evaluation the card shows');
  assert.equal(seen.lastEval[1], seen.cardStandard, 'the chart\'s evaluation line is Gymnasium\'s return');
  // One seed: the IQM of its final evaluations is that evaluation's mean (f32 through f64).
  assert.ok(Math.abs(seen.iqm - seen.cardStandard) < 1e-3, `comparison IQM ${seen.iqm} is Gymnasium's ${seen.cardStandard}`);
  assert.equal(seen.reshapedFlag, true);
  assert.match(seen.legend, /reshaped reward: dots and line reshaped, dashed Gymnasium's return/);

  const [file] = await Promise.all([page.waitForEvent('download'), page.click(`.run[data-run="${id}"] [data-act="csv"]`)]);
  const lines = readFileSync(await file.path(), 'utf8').trim().split('\n').map((l) => l.split(','));
  const [header, ...rows] = lines;
  const col = (name) => { const k = header.indexOf(name); assert.ok(k >= 0, `CSV column ${name} in ${header}`); return k; };
  assert.ok(!header.includes('episode_return'), 'a reshaped run\'s training returns are not named plain returns');
  col('episode_reshaped_return');
  const evalRows = rows.filter((r) => r[0] === 'evaluation');
  assert.equal(evalRows.length, seen.evals);
  const last = evalRows[evalRows.length - 1];
  assert.equal(Number(last[col('step')]), seen.at);
  assert.equal(Number(last[col('eval_mean')]), seen.cardStandard, 'eval_mean is Gymnasium\'s return');
  assert.equal(Number(last[col('eval_reshaped_mean')]), seen.cardReshaped, 'eval_reshaped_mean is the reshaped one');
  for (const r of evalRows) assert.ok(Number(r[col('eval_reshaped_mean')]) >= Number(r[col('eval_mean')]) - 1e-3, `evaluation at ${r[1]}: reshaped below Gymnasium's`);
  await page.evaluate(() => document.getElementById('chart').scrollIntoView());
  await screenshot(page, 'shaping-chart', { fullPage: false });

  // Saved and restored, the run draws, exports and is compared by the same figures.
  const before = await page.evaluate((i) => window.lunarLab.trainer.runs.get(i).metricsCsv(), id);
  await reloadPage(page, `window.lunarLab.trainer.runs.has(${id})`);
  const after = await page.evaluate((i) => {
    const { trainer } = window.lunarLab;
    const single = trainer.compare.candidates().find((c) => c.key === `run:${i}`);
    return { lastEval: trainer.chart.lastEval(i), csv: trainer.runs.get(i).metricsCsv(), iqm: trainer.stats.summary(single.runs()).iqm.estimate };
  }, id);
  assert.deepEqual(after.lastEval, seen.lastEval);
  // Update rows (the agent's metrics) are not saved with a run; episodes and evaluations are.
  const kept = (csv) => csv.split('\n').filter((l) => /^(episode|evaluation),/.test(l));
  assert.deepEqual(kept(after.csv), kept(before));
  assert.deepEqual(after.csv.split('\n')[0].split(',').slice(0, 7), before.split('\n')[0].split(',').slice(0, 7));
  assert.equal(after.iqm, seen.iqm);

  // A reshaped run saved before its evaluations were scored on Gymnasium's return (no
  // `reshapedEvals`): its evaluations are the reshaped reward's, so they load as that column only.
  await page.evaluate(async (i) => {
    const { storage } = await import('./storage.js');
    const record = await storage.get(`run:${i}`);
    record.curve.evals = record.curve.reshapedEvals;
    delete record.curve.reshapedEvals;
    await storage.put(`run:${i}`, record);
  }, id);
  await reloadPage(page, `window.lunarLab.trainer.runs.has(${id})`);
  const legacy = await page.evaluate((i) => {
    const { trainer } = window.lunarLab;
    const run = trainer.runs.get(i);
    return { lastEval: trainer.chart.lastEval(i), evaluations: run.evaluations.length, csv: run.metricsCsv(), candidate: trainer.compare.candidates().some((c) => c.key === `run:${i}`) };
  }, id);
  assert.equal(legacy.lastEval, null, 'no reshaped mean is drawn as an evaluation');
  assert.equal(legacy.evaluations, 0, 'nor aggregated');
  assert.equal(legacy.candidate, false, 'nor offered for comparison');
  const [legacyHeader, ...legacyLines] = legacy.csv.trim().split('\n').map((l) => l.split(','));
  const legacyRows = legacyLines.filter((r) => r[0] === 'evaluation');
  assert.equal(legacyRows.length, seen.evals, 'the CSV keeps every evaluation');
  for (const r of legacyRows) {
    assert.equal(r[legacyHeader.indexOf('eval_mean')], '', 'with no Gymnasium figure');
    assert.ok(Number.isFinite(Number(r[legacyHeader.indexOf('eval_reshaped_mean')])) && r[legacyHeader.indexOf('eval_reshaped_mean')] !== '', 'and its reshaped one');
  }
  assert.deepEqual(errors, []);
});
