// Shared set-up for the browser tests: a static server for www/ on a free port, a headless
// Chromium with a fresh profile, console-error collection, and screenshots into artifacts/.

import { spawn } from 'node:child_process';
import { mkdtempSync, mkdirSync, rmSync } from 'node:fs';
import { createServer } from 'node:net';
import { tmpdir } from 'node:os';
import { dirname, join } from 'node:path';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';

const HERE = dirname(fileURLToPath(import.meta.url));
export const ROOT = join(HERE, '..', '..');
export const ARTIFACTS = join(HERE, 'artifacts');
mkdirSync(ARTIFACTS, { recursive: true });

const CHROMIUM_ARGS = [
  '--headless', '--no-sandbox', '--disable-gpu', '--disable-background-networking',
  '--disable-component-update', '--disable-quic', '--no-first-run', '--disable-sync',
];

function freePort() {
  return new Promise((resolve, reject) => {
    const srv = createServer();
    srv.unref();
    srv.on('error', reject);
    srv.listen(0, '127.0.0.1', () => {
      const { port } = srv.address();
      srv.close(() => resolve(port));
    });
  });
}

async function waitForServer(url, child, timeoutMs) {
  const deadline = Date.now() + timeoutMs;
  while (Date.now() < deadline) {
    if (child.exitCode !== null) throw new Error(`the server exited with ${child.exitCode}`);
    try {
      const res = await fetch(url);
      if (res.ok) return;
    } catch (_) { /* not up yet */ }
    await new Promise((r) => setTimeout(r, 100));
  }
  throw new Error(`no server at ${url} after ${timeoutMs} ms`);
}

// Serves the already built page with `./build.sh serve` (LUNAR_NO_BUILD=1: `./build.sh test`
// has built it just before).
export async function startServer() {
  const port = await freePort();
  const child = spawn('bash', [join(ROOT, 'build.sh'), 'serve', String(port)], {
    cwd: ROOT, env: { ...process.env, LUNAR_NO_BUILD: '1' }, stdio: ['ignore', 'ignore', 'inherit'], detached: true,
  });
  const url = `http://127.0.0.1:${port}/`;
  await waitForServer(url, child, 30000);
  return {
    url,
    stop() { try { process.kill(-child.pid, 'SIGTERM'); } catch (_) { /* already gone */ } },
  };
}

// A browser page with every console error and uncaught exception collected in `errors`.
export async function openPage(server, { path = '' } = {}) {
  const profile = mkdtempSync(join(tmpdir(), 'lunar-e2e-'));
  const context = await chromium.launchPersistentContext(profile, {
    executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
    headless: true,
    args: CHROMIUM_ARGS,
    viewport: { width: 1360, height: 900 },
    acceptDownloads: true,
  });
  const page = context.pages()[0] || await context.newPage();
  const errors = [];
  const watch = (p) => {
    p.on('console', (m) => { if (m.type() === 'error') errors.push(`console: ${m.text()}`); });
    p.on('pageerror', (e) => errors.push(`pageerror: ${e.message}`));
  };
  watch(page);
  // Requests leaving the page's own origin are a failure of the no-network rule.
  const origin = new URL(server.url).origin;
  const foreign = [];
  await context.route('**/*', (route) => {
    const u = route.request().url();
    if (u.startsWith(origin) || u.startsWith('data:') || u.startsWith('blob:')) return route.continue();
    foreign.push(u);
    return route.abort();
  });
  page.on('dialog', (d) => d.accept());
  await page.goto(server.url + path);
  await page.waitForFunction(() => document.body.dataset.ready === 'true', null, { timeout: 30000 });
  return {
    page, context, errors, foreign,
    async close() { await context.close(); rmSync(profile, { recursive: true, force: true }); },
  };
}

export async function screenshot(page, name) {
  await page.screenshot({ path: join(ARTIFACTS, `${name}.png`), fullPage: true });
}

export const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
