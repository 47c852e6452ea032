// One click on a pretrained agent loads pretrained/<agent>.safetensors and flies it. With the
// committed PPO file served, its first episode must score above 200; without it (before the
// pretrained weights exist), a PPO checkpoint trained in this test stands in for the file, which
// checks the loading and flying path but cannot check the score.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { existsSync } from 'node:fs';
import { join } from 'node:path';
import { sharedPage, screenshot, ROOT } from './harness.js';

const shared = sharedPage();
// Once the repository has the file, the page must serve it (a packaging gap fails the test).
const served = ['www/pretrained/ppo.safetensors', 'pretrained/ppo.safetensors'].some((p) => existsSync(join(ROOT, p)));


async function trainedInPage(page) {
  await page.selectOption('#agent-kind', 'ppo');
  await page.click('#start');
  const id = await page.evaluate(() => Math.max(...window.lunarLab.trainer.runs.keys()));
  await page.waitForFunction((i) => !!window.lunarLab.trainer.runs.get(i).checkpoint, id, { timeout: 60000 });
  await page.click(`.run[data-run="${id}"] [data-act="stop"]`);
  await page.waitForFunction((i) => window.lunarLab.trainer.runs.get(i).state === 'finished', id, { timeout: 30000 });
  return Buffer.from(await page.evaluate((i) => Array.from(window.lunarLab.trainer.runs.get(i).checkpoint), id));
}

test('the pretrained PPO button flies a whole episode', async () => {
  const { page, errors } = shared.session;
  if (!served) {
    const body = await trainedInPage(page);
    await page.route('**/pretrained/ppo.safetensors', (route) => route.fulfill({ status: 200, contentType: 'application/octet-stream', body }));
  }
  // The first episode flies seed 0 with the greedy policy: the same episode every run.
  await page.evaluate(() => window.lunarLab.flight.reset(0));
  await page.click('#pretrained button[data-agent="ppo"]');
  await page.waitForFunction(() => window.lunarLab.flight.pilot.kind === 'policy');
  assert.equal(await page.inputValue('#pilot'), 'pretrained:ppo');
  await page.waitForFunction(() => Number(document.getElementById('pretrained-score').dataset.episodes) >= 1, null, { timeout: 60000 });
  const last = Number(await page.getAttribute('#pretrained-score', 'data-last-return'));
  await screenshot(page, 'pretrained-ppo');
  assert.match(await page.textContent('#pretrained-score'), /PPO: .*mean/);
  if (served) {
    console.log(`# pretrained PPO, seed 0: return ${last.toFixed(1)}`);
    assert.ok(last > 200, `pretrained PPO scored ${last.toFixed(1)}`);
  }
  else console.log(`# no pretrained/ppo.safetensors served: flew a checkpoint trained in the test (return ${last.toFixed(1)}); the > 200 check needs the real file`);
  assert.deepEqual(errors, []);
});

test('every pretrained button loads its file and flies it', async () => {
  const { page, errors } = shared.session;
  const agents = await page.evaluate(() => [...document.querySelectorAll('#pretrained button[data-agent]')].map((b) => b.dataset.agent));
  // The buttons are the module's registry of pretrained files, in its menu order.
  assert.deepEqual(agents, await page.evaluate(() => window.lunarLab.wasm.Agent.registry().pretrained.map((p) => p.file)));
  assert.deepEqual(agents, ['dqn', 'ppo', 'bc', 'gail', 'gcsl']);
  for (const name of agents) {
    await page.click(`#pretrained button[data-agent="${name}"]`);
    await page.waitForFunction((key) => document.getElementById('pilot').value === key && window.lunarLab.flight.pilot.kind === 'policy', `pretrained:${name}`);
    assert.match(await page.textContent('#pretrained-score'), new RegExp(`^${name.toUpperCase()}: recorded `));
    const s = await page.evaluate(() => window.lunarLab.flight.stepsDone);
    await page.waitForFunction((n) => window.lunarLab.flight.stepsDone > n + 25, s);
    assert.equal(await page.inputValue('#pilot'), `pretrained:${name}`);
  }
  assert.deepEqual(errors, []);
});

test('a missing or corrupt pretrained file is reported and the current pilot keeps flying', async () => {
  const { page } = shared.session;
  await page.route('**/pretrained/dqn.safetensors', (route) => route.fulfill({ status: 200, body: Buffer.from('not weights') }));
  const before = await page.inputValue('#pilot');
  await page.click('#pretrained button[data-agent="dqn"]');
  await page.waitForSelector('.message.error');
  assert.match(await page.textContent('.message.error'), /Pretrained DQN could not be loaded/);
  assert.equal(await page.inputValue('#pilot'), before);
  const s = await page.evaluate(() => window.lunarLab.flight.stepsDone);
  await page.waitForFunction((n) => window.lunarLab.flight.stepsDone > n + 10, s);
});
