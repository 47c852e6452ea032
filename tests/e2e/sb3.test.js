// Bring your own SB3 model: dropping the trained Stable-Baselines3 fixture (tests/fixtures/sb3,
// made by tools/sb3/make_fixtures.py) on the panel flies it and lands, shows its evaluation in
// this env, and a bad file is refused with a message while the loaded model keeps flying. The
// model's flights are then recorded as an expert's demonstrations, and it is the expert of a new
// DAgger run that starts from them.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { join } from 'node:path';
import { sharedPage, screenshot, ROOT } from './harness.js';

const shared = sharedPage();


async function drop(page, name, bytes) {
  const dataTransfer = await page.evaluateHandle(({ name, data }) => {
    const dt = new DataTransfer();
    dt.items.add(new File([new Uint8Array(data)], name, { type: 'application/zip' }));
    return dt;
  }, { name, data: Array.from(bytes) });
  await page.dispatchEvent('[data-sb3="drop"]', 'drop', { dataTransfer });
}

test('a dropped SB3 PPO zip flies, lands and shows its evaluation', async () => {
  const { page, errors } = shared.session;
  const zip = readFileSync(join(ROOT, 'tests/fixtures/sb3/ppo_trained.zip'));
  // Seed 1: the model lands there (264.3 with `lunar eval --first-seed 1 --episodes 1`); on seed 0
  // it crashes (36.4, here and in the CLI alike).
  await page.evaluate(() => window.lunarLab.flight.reset(1));
  await drop(page, 'ppo_trained.zip', zip);
  await page.waitForFunction(() => window.lunarLab.flight.pilot.kind === 'policy');
  assert.equal(await page.inputValue('#pilot'), 'sb3');
  assert.match(await page.textContent('[data-sb3="status"]'), /SB3 PPO Discrete\(4\), \[64,64\] tanh/);
  // The first flight on screen ends, and it lands.
  await page.waitForFunction(() => Number(document.querySelector('[data-sb3="flights"]').dataset.flights) >= 1, null, { timeout: 90000 });
  const outcome = await page.getAttribute('[data-sb3="flights"]', 'data-outcome');
  const ret = Number(await page.getAttribute('[data-sb3="flights"]', 'data-last-return'));
  console.log(`# SB3 PPO fixture on screen, seed 1: ${outcome}, return ${ret.toFixed(1)}`);
  assert.equal(outcome, 'Landed');
  assert.ok(ret > 200, `return ${ret}`);
  // Its evaluation over the panel's episodes (20 by default) shows.
  await page.waitForFunction(() => Number(document.getElementById('sb3-eval').dataset.episodes) >= 20, null, { timeout: 120000 });
  const evalText = await page.textContent('#sb3-eval');
  console.log(`# ${evalText}`);
  assert.match(evalText, /mean return -?\d+\.\d over 20 greedy episodes/);
  await screenshot(page, 'sb3-ppo');
  assert.ok(!(await page.isDisabled('[data-sb3="finetune"]')));
  assert.deepEqual(errors, []);
});

test('a file that is not an SB3 model is refused and the model keeps flying', async () => {
  const { page, errors } = shared.session;
  await drop(page, 'notes.zip', Buffer.from('not a zip at all'));
  await page.waitForFunction(() => /notes\.zip could not be loaded/.test(document.getElementById('messages').textContent));
  assert.match(await page.textContent('#messages'), /not a zip archive/);
  assert.equal(await page.inputValue('#pilot'), 'sb3');
  assert.deepEqual(errors, []);
});

test('keep training it starts a PPO run from the imported weights', async () => {
  const { page, errors } = shared.session;
  await page.click('[data-sb3="finetune"]');
  const id = await page.evaluate(() => Math.max(...window.lunarLab.trainer.runs.keys()));
  await page.waitForFunction((i) => ['training', 'finished'].includes(window.lunarLab.trainer.runs.get(i).state), id, { timeout: 60000 });
  assert.match(await page.textContent(`.run[data-run="${id}"] .name`), /SB3 PPO fine-tuned/);
  await page.click(`.run[data-run="${id}"] [data-act="stop"]`);
  assert.deepEqual(errors, []);
});

test('the SB3 model records flights as the expert, listed as expert flights', async () => {
  const { page, errors } = shared.session;
  const before = await page.evaluate(() => window.lunarLab.demoPanel.demos.len());
  await page.fill('[data-sb3="record-episodes"]', '2');
  await page.click('[data-sb3="record"]');
  await page.waitForFunction((n) => window.lunarLab.demoPanel.demos.len() === n + 2, before);
  assert.match(await page.textContent('#messages'), /Recorded 2 SB3 PPO expert flights/);
  const rows = await page.evaluate(() => window.lunarLab.demoPanel.demos.summaries().slice(-2));
  for (const r of rows) {
    // Every step the model's, as the expert (imitation learns from them), none as a policy's.
    assert.equal(r.source, 'agent:ppo');
    assert.equal(r.expert_steps, r.len);
    assert.equal(r.policy_steps, 0);
    assert.ok(r.len > 0);
  }
  console.log(`# SB3 PPO expert flights: ${rows.map((r) => `seed ${r.seed} return ${r.ret.toFixed(1)} (${r.outcome})`).join(', ')}`);
  // The list (newest first) shows them as expert flights, and the selection learns from all of their steps.
  const listed = await page.$$eval('#demo-list li', (lis) => lis.slice(0, 2).map((li) => ({ text: li.querySelector('.what').textContent, expert: li.dataset.expertSteps })));
  for (const [i, row] of listed.entries()) {
    const r = rows[rows.length - 1 - i];
    assert.match(row.text, /^agent:ppo · as expert · seed \d+ · \d+ steps/);
    assert.equal(Number(row.expert), r.len);
  }
  const steps = Number(await page.getAttribute('#demo-selection', 'data-steps'));
  assert.ok(steps >= rows[0].len + rows[1].len, `selection ${steps} steps`);
  assert.deepEqual(errors, []);
});

test('teach DAgger with it: a DAgger run with the SB3 model as expert trains rounds and is evaluated', async () => {
  const { page, errors } = shared.session;
  const known = await page.evaluate(() => [...window.lunarLab.trainer.runs.keys()]);
  await page.click('[data-sb3="dagger"]');
  const id = await page.evaluate((ids) => [...window.lunarLab.trainer.runs.keys()].find((k) => !ids.includes(k)), known);
  assert.ok(id, 'a new run');
  const run = `.run[data-run="${id}"]`;
  assert.match(await page.textContent(`${run} .name`), /DAgger, SB3 PPO expert/);
  assert.equal(await page.evaluate((i) => window.lunarLab.trainer.runs.get(i).config.expert, id), 'policy');
  // Past the BC start: a round the model labelled (its flights are the run's episodes), and a
  // greedy evaluation on the card.
  await page.waitForFunction((i) => {
    const r = window.lunarLab.trainer.runs.get(i);
    return r.lastMetrics && r.lastMetrics.round >= 1 && r.curve.returns.length >= 1 && r.evaluation;
  }, id, { timeout: 180000 });
  const state = await page.evaluate((i) => {
    const r = window.lunarLab.trainer.runs.get(i);
    return { round: r.lastMetrics.round, agreement: r.lastMetrics.expert_agreement, labelled: r.lastMetrics.expert_labelled_steps, error: r.error, state: r.state };
  }, id);
  console.log(`# DAgger with the SB3 expert: ${JSON.stringify(state)}`);
  assert.ok(!state.error, state.error);
  const evalText = await page.textContent(`${run} .eval`);
  console.log(`# ${evalText}`);
  assert.match(evalText, /greedy evaluation at [\d,]+: -?\d+\.\d ± \d+\.\d over \d+ episodes/);
  assert.match(await page.textContent(`${run} .metrics`), /round [1-9]/);
  await page.locator(run).scrollIntoViewIfNeeded();
  await screenshot(page, 'sb3-dagger-expert');

  // A restart after the worker died gives the new worker the expert again (a DAgger checkpoint
  // holds the learner's weights only): it flies and labels rounds once more, without an error.
  await page.waitForFunction((i) => !!window.lunarLab.trainer.runs.get(i).checkpoint, id, { timeout: 30000 });
  await page.evaluate((i) => window.lunarLab.trainer.runs.get(i).worker.postMessage({ type: 'crash' }), id);
  await page.waitForFunction((i) => window.lunarLab.trainer.runs.get(i).state === 'crashed', id, { timeout: 15000 });
  const episodesBefore = await page.evaluate((i) => window.lunarLab.trainer.runs.get(i).curve.returns.length, id);
  await page.click(`${run} [data-act="restart"]`);
  await page.waitForFunction(({ i, n }) => {
    const r = window.lunarLab.trainer.runs.get(i);
    return r.error || (r.state === 'training' && r.curve.returns.length > n);
  }, { i: id, n: episodesBefore }, { timeout: 180000 });
  assert.equal(await page.evaluate((i) => window.lunarLab.trainer.runs.get(i).error || null, id), null);
  await page.click(`${run} [data-act="stop"]`);
  errors.splice(0, errors.length, ...errors.filter((e) => !/crashed on request/.test(e)));
  assert.deepEqual(errors, []);
});
