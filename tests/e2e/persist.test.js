// State that survives: a reload keeps the recorded flights and the trained weights (IndexedDB);
// a worker that throws, or falls silent, is reported and restarts from its last checkpoint; a save
// the browser refuses (quota) is reported; "Clear saved data" removes it all.

import { test, before, after } from 'node:test';
import assert from 'node:assert/strict';
import { startServer, openPage, screenshot, sleep, reloadPage, clearMessages } from './harness.js';

let server;
let session;

// FNV-1a over bytes: enough to tell two weight files apart without shipping them to node.
function installHash() {
  window.__hash = (bytes) => {
    if (!bytes) return null;
    let h = 0x811c9dc5;
    for (let i = 0; i < bytes.length; i++) { h ^= bytes[i]; h = Math.imul(h, 0x01000193) >>> 0; }
    return `${bytes.length}:${h.toString(16)}`;
  };
}

before(async () => {
  server = await startServer();
  session = await openPage(server);
  await session.page.addInitScript(installHash);
  await session.page.evaluate(installHash);
});

after(async () => {
  if (session) await session.close();
  if (server) server.stop();
});

// What IndexedDB holds, read directly (not through the page's own storage module).
const stored = (page) => page.evaluate(() => new Promise((resolve, reject) => {
  const open = indexedDB.open('lunar-lab');
  open.onerror = () => reject(open.error);
  open.onsuccess = () => {
    const db = open.result;
    const store = db.transaction('kv').objectStore('kv');
    const keys = store.getAllKeys();
    keys.onsuccess = () => {
      const out = { keys: keys.result.map(String), runs: {} };
      let left = keys.result.length;
      if (!left) { db.close(); resolve(out); return; }
      for (const key of keys.result) {
        const get = store.get(key);
        get.onsuccess = () => {
          const v = get.result;
          // Compared by content: the set's file header is not byte-stable between two saves.
          if (key === 'demos') {
            const set = window.lunarLab.wasm.Demos.from_bytes(v);
            out.demos = JSON.stringify(set.summaries());
            set.free();
          }
          else out.runs[key] = { weights: window.__hash(v.weights), steps: v.progress && v.progress.done, checkpointAt: v.checkpointAt };
          if (--left === 0) { db.close(); resolve(out); }
        };
      }
    };
  };
}));

const runView = (page, id) => page.evaluate((i) => {
  const run = window.lunarLab.trainer.runs.get(i);
  if (!run) return null;
  return {
    state: run.state, weights: window.__hash(run.checkpoint), steps: run.progress && run.at(run.progress),
    checkpointAt: run.checkpointAt, epsilon: run.checkpointProgress ? run.checkpointProgress.epsilon : null,
    points: window.lunarLab.chart.series.get(i).returns.length,
  };
}, id);

const demoRows = (page) => page.evaluate(() => JSON.stringify(window.lunarLab.demoPanel.demos.summaries()));

test('a flight and a run\'s weights are still there after a reload', async () => {
  const { page, errors } = session;
  await page.evaluate(() => window.lunarLab.flight.reset(11));
  await page.keyboard.press('ArrowRight');
  await page.waitForFunction(() => window.lunarLab.demoPanel.demos.len() === 1, null, { timeout: 30000 });
  const row = await page.textContent('#demo-list li[data-index="0"]');
  const demos = await demoRows(page);

  await page.selectOption('#agent-kind', 'dqn');
  await page.click('#start');
  // A checkpoint is posted every couple of seconds; wait for one with some training in it.
  await page.waitForFunction(() => (window.lunarLab.trainer.runs.get(1)?.checkpointAt ?? 0) > 0, null, { timeout: 60000 });
  await page.click('.run[data-run="1"] [data-act="pause"]');
  await page.waitForFunction(() => window.lunarLab.trainer.runs.get(1).state === 'paused');
  await sleep(500);
  const before = await runView(page, 1);
  assert.ok(before.weights && before.steps > 0, JSON.stringify(before));
  // The paused run's weights, step count and the flight are in IndexedDB itself.
  const deadline = Date.now() + 10000;
  let db;
  do {
    db = await stored(page);
    if (db.runs['run:1'] && db.runs['run:1'].weights === before.weights && db.demos === demos) break;
    await sleep(200);
  } while (Date.now() < deadline);
  assert.deepEqual(db.runs['run:1'], { weights: before.weights, steps: before.steps, checkpointAt: before.checkpointAt });
  assert.equal(db.demos, demos, 'the stored demonstrations are the flight');

  await reloadPage(page, () => window.lunarLab.trainer.runs.size === 1);
  assert.equal(await page.textContent('#demo-list li[data-index="0"]'), row);
  assert.equal(await demoRows(page), demos);
  const after = await runView(page, 1);
  assert.deepEqual({ ...after, state: undefined, epsilon: undefined }, { ...before, state: undefined, epsilon: undefined }, 'weights, steps and curve as before the reload');
  assert.equal(after.state, 'stopped');
  // The restored weights fly.
  await page.click('.run[data-run="1"] [data-act="fly"]');
  await page.waitForFunction(() => window.lunarLab.flight.pilot.kind === 'policy');
  const s0 = await page.evaluate(() => window.lunarLab.flight.stepsDone);
  await page.waitForFunction((s) => window.lunarLab.flight.stepsDone > s + 20, s0);
  await screenshot(page, 'persist-after-reload');
  assert.deepEqual(errors.filter((e) => !/worker/.test(e)), []);
});

test('a worker that throws is reported and restarts from its last checkpoint', async () => {
  const { page } = session;
  // Every init message a worker receives, as (weights hash, whether it holds a training state).
  await page.evaluate(() => {
    window.__inits = [];
    const post = Worker.prototype.postMessage;
    Worker.prototype.postMessage = function (msg, ...rest) {
      if (msg && msg.type === 'init') window.__inits.push({ weights: window.__hash(msg.weights), state: !!msg.weights && window.lunarLab.wasm.Agent.has_state(msg.weights) });
      return post.call(this, msg, ...rest);
    };
  });
  const restored = await runView(page, 1);
  await page.click('.run[data-run="1"] [data-act="restart"]');
  await page.waitForFunction(() => window.lunarLab.trainer.runs.get(1).state === 'training', null, { timeout: 30000 });
  await page.waitForFunction((s) => window.lunarLab.trainer.runs.get(1).checkpointAt > s, restored.checkpointAt, { timeout: 60000 });

  await page.evaluate(() => window.lunarLab.trainer.runs.get(1).worker.postMessage({ type: 'crash' }));
  await page.waitForFunction(() => window.lunarLab.trainer.runs.get(1).state === 'crashed', null, { timeout: 10000 });
  assert.match(await page.textContent('.run[data-run="1"] .err'), /crashed on request/);
  assert.match(await page.textContent('.message.error'), /worker died/);
  assert.equal(await page.isVisible('.run[data-run="1"] [data-act="restart"]'), true);
  const crashed = await runView(page, 1);
  const curveSteps = () => page.evaluate(() => window.lunarLab.chart.series.get(1).returns.map(([step]) => step));
  const crashedCurve = await curveSteps();
  assert.ok(crashed.checkpointAt > restored.checkpointAt, JSON.stringify({ restored, crashed }));
  await screenshot(page, 'persist-worker-crashed');

  await page.click('.run[data-run="1"] [data-act="restart"]');
  await page.waitForFunction(() => window.lunarLab.trainer.runs.get(1).state === 'training', null, { timeout: 30000 });
  const inits = await page.evaluate(() => window.__inits);
  assert.deepEqual(inits[inits.length - 1], { weights: crashed.weights, state: true }, 'the new worker starts from the last checkpoint, a training state');
  const resumedAt = (await runView(page, 1)).steps;
  assert.ok(resumedAt >= crashed.checkpointAt, `resumed at ${resumedAt}, checkpoint was at ${crashed.checkpointAt}`);
  // The curve up to the checkpoint is kept; the episodes drawn between it and the crash go and
  // come back as the run trains them again from the checkpoint, at the same steps (the resume is
  // exact). A fast run ends many episodes in that gap, so the count dips meanwhile.
  const kept = await curveSteps();
  assert.ok(kept.filter((step) => step <= crashed.checkpointAt).length === crashedCurve.filter((step) => step <= crashed.checkpointAt).length, 'every episode up to the checkpoint is kept');
  assert.deepEqual(kept, crashedCurve.slice(0, kept.length), 'the curve is the crashed one\'s start: up to the checkpoint, then the episodes trained again');
  await page.waitForFunction((s) => window.lunarLab.trainer.runs.get(1).progress.done > s, crashed.steps, { timeout: 60000 });
  assert.deepEqual((await curveSteps()).slice(0, crashedCurve.length), crashedCurve, 'past the step it crashed at, the curve holds every episode it had, at the same steps');
  await screenshot(page, 'persist-worker-restarted');
  await page.click('.run[data-run="1"] [data-act="stop"]');
  await page.waitForFunction(() => window.lunarLab.trainer.runs.get(1).state === 'finished', null, { timeout: 30000 });
});

test('a worker killed without a word is reported and restarts from its last checkpoint', async () => {
  const { page } = session;
  await page.selectOption('#agent-kind', 'dqn');
  // ε decays over the whole run, so it is still decaying whenever the kill comes (the page's fast
  // preset trains past a decay over 12 % of the run within seconds).
  await page.evaluate(() => { document.getElementById('hparams-box').open = true; });
  await page.fill('#hparams .field[data-name="exploration_fraction"] input', '1');
  const id = await page.evaluate(() => window.lunarLab.trainer.nextId);
  await page.click('#start');
  await page.waitForFunction((i) => (window.lunarLab.trainer.runs.get(i)?.checkpointAt ?? 0) > 0, id, { timeout: 60000 });
  // As when the browser reclaims a worker: no error event, no message, just silence.
  await page.evaluate((i) => {
    window.lunarLab.trainer.silentWorkerMs = 3000;
    window.lunarLab.trainer.runs.get(i).worker.terminate();
  }, id);
  await page.waitForFunction((i) => window.lunarLab.trainer.runs.get(i).state === 'crashed', id, { timeout: 15000 });
  assert.match(await page.textContent(`.run[data-run="${id}"] .err`), /no word from it/);
  const killed = await runView(page, id);
  await page.evaluate(() => { window.lunarLab.trainer.silentWorkerMs = 60000; });
  await page.click(`.run[data-run="${id}"] [data-act="restart"]`);
  await page.waitForFunction((i) => window.lunarLab.trainer.runs.get(i).state === 'training', id, { timeout: 30000 });
  const inits = await page.evaluate(() => window.__inits);
  assert.deepEqual(inits[inits.length - 1], { weights: killed.weights, state: true });
  // The agent itself resumed: its own step count and ε are those of the stored state (no offset
  // added by the page), and they go on from there.
  const resumed = await page.evaluate((i) => { const r = window.lunarLab.trainer.runs.get(i); return { base: r.base, done: r.progress.done, epsilon: r.progress.epsilon }; }, id);
  assert.deepEqual(resumed, { base: 0, done: killed.checkpointAt, epsilon: killed.epsilon }, JSON.stringify({ killed, resumed }));
  assert.ok(killed.epsilon < 1, `ε had decayed before the kill (${killed.epsilon})`);
  await page.waitForFunction(([i, s]) => window.lunarLab.trainer.runs.get(i).progress.done > s, [id, killed.checkpointAt], { timeout: 60000 });
  const later = await page.evaluate((i) => window.lunarLab.trainer.runs.get(i).progress.epsilon, id);
  assert.ok(later < killed.epsilon, `ε went on decaying from ${killed.epsilon} (now ${later})`);
  console.log(`# DQN killed with its state at ${killed.checkpointAt} steps, ε ${killed.epsilon.toFixed(4)}; resumed at ${resumed.done}, ε ${resumed.epsilon.toFixed(4)}, then ${later.toFixed(4)}`);
  await page.click(`.run[data-run="${id}"] [data-act="stop"]`);
  await page.waitForFunction((i) => window.lunarLab.trainer.runs.get(i).state === 'finished', id, { timeout: 30000 });
});

test('a save refused for lack of quota is reported, and saving resumes once there is room', async () => {
  const { page } = session;
  await clearMessages(page);
  // IndexedDB refuses every write, as it does when the origin's quota is used up.
  await page.evaluate(() => {
    window.__put = IDBObjectStore.prototype.put;
    IDBObjectStore.prototype.put = function () { throw new DOMException('The quota has been exceeded.', 'QuotaExceededError'); };
  });
  const before = await stored(page);
  await page.click('#record-heuristic');
  await page.waitForSelector('.message.error');
  assert.match(await page.textContent('.message.error'), /Could not save the demonstrations.*QuotaExceededError/);
  await page.waitForFunction(() => document.getElementById('storage-status').classList.contains('error'));
  assert.match(await page.textContent('#storage-status'), /demonstrations could not be saved: .*quota/);
  // The page keeps working: the flights are in the list, only not saved.
  assert.equal(await page.evaluate(() => window.lunarLab.demoPanel.demos.len()), 11);
  assert.equal((await stored(page)).demos, before.demos, 'storage still holds the previous set');
  // A second refusal of the same kind does not stack another message.
  await page.click('#record-heuristic');
  await sleep(500);
  assert.equal(await page.locator('.message.error').count(), 1);
  await screenshot(page, 'persist-quota-error');

  await page.evaluate(() => { IDBObjectStore.prototype.put = window.__put; });
  await page.click('.demo-list li[data-index="20"] button');
  await page.waitForFunction(() => !document.getElementById('storage-status').classList.contains('error'), null, { timeout: 10000 });
  const now = await demoRows(page);
  const deadline = Date.now() + 10000;
  while ((await stored(page)).demos !== now && Date.now() < deadline) await sleep(200);
  assert.equal((await stored(page)).demos, now, 'the current set is saved once writes work again');
});

test('"Clear saved data" removes the flights and runs from the page and the browser', async () => {
  const { page } = session;
  assert.ok((await stored(page)).keys.length >= 2, 'there is something to clear');
  await page.click('#storage-clear');
  await page.waitForFunction(() => /no demonstrations, 0 runs saved/.test(document.getElementById('storage-status').textContent), null, { timeout: 10000 });
  assert.equal(await page.evaluate(() => window.lunarLab.demoPanel.demos.len()), 0);
  assert.equal(await page.evaluate(() => window.lunarLab.trainer.runs.size), 0);
  assert.equal(await page.locator('.run').count(), 0);
  assert.deepEqual((await stored(page)).keys, []);
  await reloadPage(page);
  assert.equal(await page.evaluate(() => window.lunarLab.demoPanel.demos.len()), 0);
  assert.equal(await page.evaluate(() => window.lunarLab.trainer.runs.size), 0);
  assert.deepEqual((await stored(page)).keys, []);
});
