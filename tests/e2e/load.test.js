// Time from navigation to a flying lander, on a first visit (empty browser cache) and on a second
// visit, and what the second visit fetched again. The times are a measurement, printed and written to
// artifacts/load-times.json, not a pass/fail bar (they depend on the machine's load); what is
// asserted is the behaviour behind a fast reload: the dev server's `no-cache` with validators lets
// the browser revalidate the module (a 304, no body) instead of downloading it again.

import { test, after } from 'node:test';
import assert from 'node:assert/strict';
import { writeFileSync } from 'node:fs';
import { join } from 'node:path';
import { startServer, openPage, waitUntilReady, sleep, ARTIFACTS } from './harness.js';

const SETTLE_MS = 8000;

// Runs in the page before its scripts: records when the page is ready and when the first env step
// of the flight loop has run (the lander flies), against the navigation's time origin.
function watchFirstFlight() {
  const poll = () => {
    const flight = window.lunarLab && window.lunarLab.flight;
    if (window.__readyAt === undefined && document.body && document.body.dataset.ready === 'true') {
      window.__readyAt = performance.now();
    }
    if (flight && flight.stepsDone > 0) {
      window.__flyingAt = performance.now();
      return;
    }
    requestAnimationFrame(poll);
  };
  requestAnimationFrame(poll);
}

// After the page is ready the pilot presses "up" (a human flight starts with a key), then waits for
// the first step. Returns the times and the module's transfer figures.
async function timeFirstFlight(page) {
  await page.keyboard.down('ArrowUp');
  await page.waitForFunction(() => window.__flyingAt !== undefined, null, { timeout: 30000 });
  await page.keyboard.up('ArrowUp');
  return page.evaluate(() => {
    const nav = performance.getEntriesByType('navigation')[0];
    const wasm = performance.getEntriesByType('resource').find((r) => r.name.endsWith('.wasm'));
    return {
      readyMs: Math.round(window.__readyAt),
      flyingMs: Math.round(window.__flyingAt),
      domContentLoadedMs: Math.round(nav.domContentLoadedEventEnd),
      wasm: wasm && {
        transferBytes: wasm.transferSize,
        bodyBytes: wasm.encodedBodySize,
        fetchMs: Math.round(wasm.responseEnd - wasm.startTime),
      },
    };
  });
}

let server;
let session;
after(async () => {
  if (session) await session.close();
  if (server) server.stop();
});

test('first and second visit: time to a flying lander, and the second visit revalidates the module', async () => {
  server = await startServer();
  session = await openPage(server, { initScript: watchFirstFlight, watchRequests: false });
  const cold = await timeFirstFlight(session.page);
  // A later visit, not a reload in the middle of the first one: the first page has finished its
  // start-up work (the training code's warm-up, the browser's optimising compile and its write to
  // the code cache) before the user comes back.
  await sleep(SETTLE_MS);
  await session.page.goto('about:blank');
  await session.page.goto(server.url);
  await waitUntilReady(session.page);
  const warm = await timeFirstFlight(session.page);
  const report = { cold, warm, note: 'ms since navigation start; headless Chromium, service worker blocked; warm = a new visit 8 s after the first' };
  console.log(JSON.stringify(report));
  writeFileSync(join(ARTIFACTS, 'load-times.json'), JSON.stringify(report, null, 2) + '\n');

  assert.deepEqual(session.errors, []);
  assert.ok(cold.flyingMs >= cold.readyMs, 'the lander flies after the page is ready');
  assert.ok(cold.wasm && cold.wasm.transferBytes > cold.wasm.bodyBytes, 'the first visit downloads the module');
  // A revalidated response transfers its headers only.
  assert.ok(warm.wasm && warm.wasm.transferBytes < 4096,
    `the second visit fetched the module again (${warm.wasm && warm.wasm.transferBytes} bytes)`);
});
