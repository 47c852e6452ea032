// State that survives: a reload keeps the recorded flights and the trained weights (IndexedDB);
// a worker that throws is reported and restarts from its last checkpoint.

import { test, before, after } from 'node:test';
import assert from 'node:assert/strict';
import { startServer, openPage, screenshot, sleep } from './harness.js';

let server;
let session;

before(async () => {
  server = await startServer();
  session = await openPage(server);
});

after(async () => {
  if (session) await session.close();
  if (server) server.stop();
});

const progressOf = (page, id) => page.evaluate((i) => window.lunarLab.trainer.runs.get(i)?.progress?.steps ?? null, id);

test('a flight and a run\'s weights are still there after a reload', async () => {
  const { page, errors } = session;
  await page.evaluate(() => window.lunarLab.flight.reset(11));
  await page.keyboard.press('ArrowRight');
  await page.waitForFunction(() => window.lunarLab.demoPanel.demos.len() === 1, null, { timeout: 30000 });
  const row = await page.textContent('#demo-list li[data-index="0"]');

  await page.selectOption('#agent-kind', 'dqn');
  await page.click('#start');
  // A checkpoint is posted every couple of seconds; wait for one to be stored.
  await page.waitForFunction(() => !!window.lunarLab.trainer.runs.get(1)?.checkpoint, null, { timeout: 60000 });
  await page.click('.run[data-run="1"] [data-act="pause"]');
  await page.waitForFunction(() => window.lunarLab.trainer.runs.get(1).state === 'paused');
  await sleep(500);
  const steps = await progressOf(page, 1);
  const weights = await page.evaluate(() => window.lunarLab.trainer.runs.get(1).checkpoint.length);
  await page.waitForFunction(() => /1 run saved/.test(document.getElementById('storage-status').textContent), null, { timeout: 10000 });

  await page.reload();
  await page.waitForFunction(() => document.body.dataset.ready === 'true' && window.lunarLab.trainer.runs.size === 1, null, { timeout: 30000 });
  assert.equal(await page.textContent('#demo-list li[data-index="0"]'), row);
  const restored = await page.evaluate(() => {
    const run = window.lunarLab.trainer.runs.get(1);
    return { weights: run.checkpoint && run.checkpoint.length, steps: run.progress && run.progress.steps, state: run.state };
  });
  assert.equal(restored.weights, weights);
  assert.ok(restored.steps >= steps * 0.5 && restored.steps > 0, `restored ${restored.steps} steps, had ${steps}`);
  // The restored weights fly.
  await page.click('.run[data-run="1"] [data-act="fly"]');
  await page.waitForFunction(() => window.lunarLab.flight.pilot.kind === 'policy');
  await screenshot(page, 'persist-after-reload');
  assert.deepEqual(errors.filter((e) => !/worker/.test(e)), []);
});

test('a worker that throws is reported and restarts from its last checkpoint', async () => {
  const { page } = session;
  await page.click('.run[data-run="1"] [data-act="restart"]');
  await page.waitForFunction(() => window.lunarLab.trainer.runs.get(1).state === 'training', null, { timeout: 30000 });
  await page.waitForFunction(() => !!window.lunarLab.trainer.runs.get(1).checkpoint, null, { timeout: 60000 });
  await sleep(2500);  // let a fresh checkpoint arrive
  const checkpointSteps = await page.evaluate(() => window.lunarLab.trainer.runs.get(1).checkpointSteps);
  assert.ok(checkpointSteps > 0, 'a checkpoint with steps was posted');

  await page.evaluate(() => window.lunarLab.trainer.runs.get(1).worker.postMessage({ type: 'crash' }));
  await page.waitForFunction(() => window.lunarLab.trainer.runs.get(1).state === 'crashed', null, { timeout: 10000 });
  assert.match(await page.textContent('.run[data-run="1"] .err'), /crashed on request/);
  assert.match(await page.textContent('.message.error'), /worker died/);
  await screenshot(page, 'persist-worker-crashed');

  await page.click('.run[data-run="1"] [data-act="restart"]');
  await page.waitForFunction(() => window.lunarLab.trainer.runs.get(1).state === 'training', null, { timeout: 30000 });
  const resumedAt = await progressOf(page, 1);
  assert.ok(resumedAt >= checkpointSteps, `resumed at ${resumedAt}, checkpoint was at ${checkpointSteps}`);
  await page.waitForFunction((s) => window.lunarLab.trainer.runs.get(1).progress.steps > s, resumedAt, { timeout: 60000 });
  await screenshot(page, 'persist-worker-restarted');
  await page.click('.run[data-run="1"] [data-act="stop"]');
  await page.waitForFunction(() => window.lunarLab.trainer.runs.get(1).state === 'finished', null, { timeout: 30000 });
});

test('"Clear saved data" empties the browser storage', async () => {
  const { page } = session;
  await page.click('#storage-clear');
  await page.waitForFunction(() => /no demonstrations, 0 runs saved/.test(document.getElementById('storage-status').textContent), null, { timeout: 10000 });
  await page.reload();
  await page.waitForFunction(() => document.body.dataset.ready === 'true');
  assert.equal(await page.evaluate(() => window.lunarLab.demoPanel.demos.len()), 0);
  assert.equal(await page.evaluate(() => window.lunarLab.trainer.runs.size), 0);
});
