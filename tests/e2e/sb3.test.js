// Bring your own SB3 model: dropping the trained Stable-Baselines3 fixture (tests/fixtures/sb3,
// made by tools/sb3/make_fixtures.py) on the panel flies it and lands, shows its evaluation in
// this env, and a bad file is refused with a message while the loaded model keeps flying.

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
