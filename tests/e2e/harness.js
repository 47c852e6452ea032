// Shared set-up for the browser tests: a static server for www/ on a free port, a headless
// Chromium with a fresh profile, console-error collection, and screenshots into artifacts/.

import { spawn, spawnSync } from 'node:child_process';
import { mkdtempSync, mkdirSync, readFileSync, readdirSync, rmSync } from 'node:fs';
import { createServer } from 'node:net';
import { availableParallelism, tmpdir } from 'node:os';
import { dirname, join } from 'node:path';
import { fileURLToPath } from 'node:url';
import { before, after } from 'node:test';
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
    pid: child.pid,
    stop() { try { process.kill(-child.pid, 'SIGTERM'); } catch (_) { /* already gone */ } },
  };
}

// A browser page with every console error and uncaught exception collected in `errors`.
// `device`: browser-context options for another screen, e.g. a phone's viewport, pixel ratio, touch.
// The page's offline copy (www/sw.js) is blocked unless a test asks for it with
// `serviceWorkers: 'allow'`: requests a service worker answers bypass the routes tests set up.
// `initScript`: a function run in every document before the page's own scripts (e.g. a timer).
// `watchRequests: false` leaves requests alone (no foreign-request check): Playwright's request
// routing turns the browser's HTTP cache off, which a test of caching must not have.
export async function openPage(server, { path = '', device = {}, serviceWorkers = 'block', initScript, watchRequests = true } = {}) {
  const profile = mkdtempSync(join(tmpdir(), 'lunar-e2e-'));
  const context = await chromium.launchPersistentContext(profile, {
    executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
    headless: true,
    args: CHROMIUM_ARGS,
    viewport: { width: 1360, height: 900 },
    acceptDownloads: true,
    serviceWorkers,
    ...device,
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
  if (watchRequests) {
    await context.route('**/*', (route) => {
      const u = route.request().url();
      if (u.startsWith(origin) || u.startsWith('data:') || u.startsWith('blob:')) return route.continue();
      foreign.push(u);
      return route.abort();
    });
  }
  page.on('dialog', (d) => d.accept());
  if (initScript) await context.addInitScript(initScript);
  await page.goto(server.url + path);
  await waitUntilReady(page);
  return {
    page, context, errors, foreign, profile,
    async close() { await context.close(); rmSync(profile, { recursive: true, force: true }); },
  };
}

// The page has loaded its wasm module and wired itself up; `also` (a function run in the page) adds
// a condition, e.g. that restored runs are back.
// One server and one page for a whole test file, opened before its first test and closed after
// its last, so the file's tests share the page and its one start-up.
export function sharedPage(options) {
  const shared = { server: null, session: null };
  before(async () => {
    shared.server = await startServer();
    shared.session = await openPage(shared.server, options);
  });
  after(async () => {
    if (shared.session) await shared.session.close();
    if (shared.server) shared.server.stop();
  });
  return shared;
}

export async function waitUntilReady(page, also) {
  await page.waitForFunction(() => document.body.dataset.ready === 'true', null, { timeout: 30000 });
  if (also) await page.waitForFunction(also, null, { timeout: 30000 });
}

export async function reloadPage(page, also) {
  await page.reload();
  await waitUntilReady(page, also);
}

// Removes the floating messages, so that the next one a test waits for is new.
export async function clearMessages(page) {
  await page.evaluate(() => document.querySelectorAll('.message').forEach((m) => m.remove()));
}

// `fullPage: false` for emulated phones: capturing beyond the viewport drops the touch emulation
// for the capture, so the picture would show a layout the phone never has.
export async function screenshot(page, name, { fullPage = true } = {}) {
  await page.screenshot({ path: join(ARTIFACTS, `${name}.png`), fullPage });
}

export const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

// ---- CPU accounting (Linux /proc) ----------------------------------------------------------------
// A frame-timing assertion is only meaningful when the page has the CPUs it was promised. This
// measures, over a time window, how much CPU processes other than this test's browser, server and
// node used, and how long the page's renderer main thread waited for a CPU while it was ready to
// run (the scheduler's run-queue delay). Returns null where /proc is not available.

const CLK_TCK = 100;   // USER_HZ on every Linux architecture Chromium ships for

function procTicks(pid) {
  try {
    const stat = readFileSync(`/proc/${pid}/stat`, 'utf8');
    const fields = stat.slice(stat.lastIndexOf(')') + 2).split(' ');
    return Number(fields[11]) + Number(fields[12]);          // utime + stime
  } catch (_) { return 0; }
}

function cmdline(pid) {
  try { return readFileSync(`/proc/${pid}/cmdline`, 'utf8'); } catch (_) { return ''; }
}

function snapshot(session, server) {
  const [, ...cpu] = readFileSync('/proc/stat', 'utf8').split('\n')[0].trim().split(/\s+/).map(Number);
  const idle = cpu[3] + cpu[4];
  const busy = cpu.slice(0, 8).reduce((a, b) => a + b, 0) - idle;
  const browser = readdirSync('/proc').filter((d) => /^\d+$/.test(d) && cmdline(d).includes(session.profile));
  let ours = procTicks(process.pid) + procTicks(process.ppid) + (server ? procTicks(server.pid) : 0);
  const renderers = {};
  for (const pid of browser) {
    ours += procTicks(pid);
    if (cmdline(pid).includes('--type=renderer')) {
      try {
        const [run, wait] = readFileSync(`/proc/${pid}/task/${pid}/schedstat`, 'utf8').trim().split(' ').map(Number);
        renderers[pid] = { run, wait };
      } catch (_) { /* gone */ }
    }
  }
  return { at: performance.now(), busy, ours, renderers };
}

export function cpuMeter(session, server) {
  let first;
  try { first = snapshot(session, server); } catch (_) { return { stop: () => null }; }
  return {
    stop() {
      let last;
      try { last = snapshot(session, server); } catch (_) { return null; }
      const seconds = (last.at - first.at) / 1000;
      const foreignCores = Math.max(0, (last.busy - first.busy) - (last.ours - first.ours)) / CLK_TCK / seconds;
      // The page's renderer is the one whose main thread ran the most in the window.
      let main = null;
      for (const [pid, r] of Object.entries(last.renderers)) {
        const r0 = first.renderers[pid];
        if (!r0) continue;
        const d = { ran: (r.run - r0.run) / 1e9 / seconds, waited: (r.wait - r0.wait) / 1e9 / seconds };
        if (!main || d.ran > main.ran) main = d;
      }
      const cores = availableParallelism();
      return {
        cores, seconds, foreignCores,
        mainRan: main ? main.ran : null, mainWaited: main ? main.waited : null,
        // The page asks for two cores at most (a training worker, and the main thread with the
        // compositor); with less than 1.75 of them left by other processes its frame timing says
        // more about the machine than about the page.
        starved: cores - foreignCores < 1.75,
      };
    },
  };
}

// ---- Machine stalls ---------------------------------------------------------------------------
// A frame gap can be the machine's, not the page's: on the 2-core virtual machine these tests run
// on, a real-time thread that sleeps 1 ms wakes up to ~80 ms late about once a second with nothing
// else running (the host has not scheduled that vCPU), and a thread that never sleeps sees the
// same freezes. One probe (stall-probe.js) per CPU, pinned to it and at real-time priority where
// `taskset` and `chrt` allow, records those freezes while a test measures frames; a gap is the
// page's fault only for the part of it that no probe saw frozen.

function probeCommand(cpu, pin, realtime) {
  const node = [process.execPath, join(HERE, 'stall-probe.js')];
  const pinned = pin ? ['taskset', '-c', String(cpu), ...node] : node;
  return realtime ? ['chrt', '-f', '10', ...pinned] : pinned;
}

function works(cmd) {
  return spawnSync(cmd[0], [...cmd.slice(1), '--version'], { stdio: 'ignore', timeout: 5000 }).status === 0;
}

export function stallProbe() {
  const cpus = availableParallelism();
  const pin = works(['taskset', '-c', '0', process.execPath]);
  const realtime = works(['chrt', '-f', '10', process.execPath]);
  const stalls = [];
  const children = [];
  for (let cpu = 0; cpu < cpus; cpu++) {
    const [cmd, ...args] = probeCommand(cpu, pin, realtime);
    const child = spawn(cmd, args, { stdio: ['ignore', 'pipe', 'inherit'] });
    let buffered = '';
    child.stdout.on('data', (chunk) => {
      buffered += chunk;
      const lines = buffered.split('\n');
      buffered = lines.pop();
      for (const line of lines) if (line) stalls.push([...JSON.parse(line), cpu]);
    });
    // A test that fails before stop() must not be kept alive by its probes.
    child.unref();
    child.stdout.unref();
    children.push(child);
  }
  return {
    mode: `${cpus} probes${pin ? ', one pinned to each CPU' : ''}${realtime ? ', real-time priority' : ''}`,
    // How much of [from, to] (epoch ms) some CPU was frozen: the union of every probe's stalls.
    // One frame passes through threads on both CPUs (the page's main thread and compositor, the
    // browser's display compositor; a scheduler trace shows them on either CPU within one gap), so
    // a freeze of either CPU holds the frame up.
    frozenWithin(from, to) {
      const spans = stalls.map(([start, len]) => [Math.max(from, start), Math.min(to, start + len)])
        .filter(([a, b]) => b > a).sort((p, q) => p[0] - q[0]);
      let frozen = 0, reached = -Infinity;
      for (const [a, b] of spans) {
        if (b <= reached) continue;
        frozen += b - Math.max(a, reached);
        reached = b;
      }
      return frozen;
    },
    stalls,
    stop() { for (const c of children) c.kill('SIGTERM'); },
  };
}

// ---- Flying with real keys ----------------------------------------------------------------------
// Flies the flight on screen with real key presses (page.keyboard, read by the page's own keyboard
// handler), one env step at a time: the flight is paused and every step is the page's own tick,
// taken once the keys asked for are held, so that each key lands on its step however busy the
// machine is. `decide` is the person: a function run in the page before every step as
// decide(flight, arg), returning { keys: key codes to hold, space: true to press Space (hand back),
// stop: true to end } (keys not listed are released). Between flights it ticks past the page's
// pause after an episode. Returns the number of ticks taken and of Space presses.
export async function flyWithKeys(page, decide, arg = null, { maxTicks = 20000 } = {}) {
  // Installed as a page expression (the debugger protocol's, which the page's CSP does not stop).
  await page.evaluate(`window.__flyWithKeysDecide = (${decide.toString()});`);
  await page.evaluate(() => {
    window.lunarLab.flight.paused = true;
    if (document.activeElement) document.activeElement.blur();   // keys go to the page, not a menu
  });
  const held = new Set();
  let ticks = 0;
  let spaces = 0;
  for (let tick = false; ticks < maxTicks; tick = true) {
    const want = await page.evaluate(({ tick, arg }) => {
      const { flight } = window.lunarLab;
      if (tick) {
        // After an episode the page waits before the next one; the test does not.
        flight.tick(flight.outcome ? flight.endedAt + 10000 : performance.now());
        flight.render();
      }
      return window.__flyWithKeysDecide(flight, arg);
    }, { tick, arg });
    if (want.stop) break;
    const keys = new Set(want.keys || []);
    for (const k of [...held]) if (!keys.has(k)) { await page.keyboard.up(k); held.delete(k); }
    for (const k of keys) if (!held.has(k)) { await page.keyboard.down(k); held.add(k); }
    if (want.space) { await page.keyboard.press('Space'); spaces++; }
    if (tick) ticks++;
  }
  for (const k of held) await page.keyboard.up(k);
  return { ticks, spaces };
}

// ---- the browser benchmarks' shared pieces --------------------------------------------------

/// `--name value` from a benchmark's command line, or `fallback`.
export function option(args, name, fallback) {
  const i = args.indexOf(`--${name}`);
  return i >= 0 && i + 1 < args.length ? args[i + 1] : fallback;
}

/// Fills the training form for a PPO run of `steps` on `rolloutWorkers` rollout workers (and,
/// where given, `seeds` training seeds), once the warm-up is over, and waits until Start may be
/// pressed. `preset`: rl-zoo's unless told, the settings the benchmarks that call this document
/// (the page itself starts PPO from its `fast` preset).
export async function preparePpoRun(page, { steps, rolloutWorkers, seeds = null, preset = 'rl-zoo' }) {
  await page.waitForFunction(() => document.body.dataset.warm !== 'warming', null, { timeout: 120000 });
  await page.selectOption('#agent-kind', 'ppo');
  await page.selectOption('#agent-preset', preset);
  await page.evaluate(() => { document.getElementById('hparams-box').open = true; });
  await page.fill('#hparams .field[data-name="total_steps"] input', String(steps));
  await page.fill('#rollout-workers', String(rolloutWorkers));
  if (seeds !== null) await page.fill('#seeds', String(seeds));
  await page.waitForFunction(() => !document.getElementById('start').disabled);
}
