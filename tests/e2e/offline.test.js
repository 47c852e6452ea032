// Works offline once loaded: after one visit the page reloads, flies a pretrained agent and trains
// in a new worker with its server gone, from the copies its service worker (www/sw.js) keeps.

import { test, before, after } from 'node:test';
import assert from 'node:assert/strict';
import { startServer, openPage, screenshot, sleep, reloadPage } from './harness.js';

let server;
let session;

before(async () => {
  server = await startServer();
  session = await openPage(server, { serviceWorkers: 'allow' });
});

after(async () => {
  if (session) await session.close();
  if (server) server.stop();
});

test('with the server gone, the page reloads, flies pretrained PPO and trains', async () => {
  const { page, errors } = session;
  // Every file the page offers must be in the copy before the network goes.
  const missing = await page.evaluate(async () => {
    const active = await Promise.race([navigator.serviceWorker.ready, new Promise((r) => setTimeout(() => r(null), 20000))]);
    if (!active) return ['(no service worker became active within 20 s)'];
    const offered = window.lunarLab.wasm.Agent.registry().pretrained.map((p) => p.file);
    const files = ['index.html', 'app.js', 'worker.js', 'hparams-form.js', 'pkg/lunar_lab.js', 'pkg/lunar_lab_bg.wasm', ...offered.map((n) => `pretrained/${n}.safetensors`)];
    const absent = [];
    for (const f of files) if (!(await caches.match(new URL(f, location.href).href))) absent.push(f);
    return absent;
  });
  assert.deepEqual(missing, [], 'files the service worker did not keep');

  server.stop();
  // Gone for real, not just slow: nothing answers on its port any more.
  let up = true;
  for (let i = 0; i < 50 && up; i++) {
    up = await fetch(server.url).then(() => true, () => false);
    if (up) await sleep(100);
  }
  assert.equal(up, false, 'the server is still answering');
  await reloadPage(page);

  await page.click('#pretrained button[data-agent="ppo"]');
  await page.waitForFunction(() => window.lunarLab.flight.pilot.kind === 'policy', null, { timeout: 30000 });
  assert.equal(await page.inputValue('#pilot'), 'pretrained:ppo');

  await page.selectOption('#agent-kind', 'ppo');
  await page.click('#start');
  await page.waitForFunction(() => window.lunarLab.chart.pointCount() >= 1
    && document.querySelector('.run[data-run="1"] progress').value > 0, null, { timeout: 120000 });
  await screenshot(page, 'offline-after-reload');
  assert.deepEqual(errors, []);
});
