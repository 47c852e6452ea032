// Frame gaps against the machine's freezes (diagnosis, not a test; run by hand:
// node tools/gap-probe.mjs [seconds] [idle|heuristic|ppo|spin]). Counts animation frames while the
// stall probes run, and prints every gap over 90 ms with each CPU's frozen time inside it, their
// union, the page's long animation frames, and the page's own work in it (flight steps and
// drawing, chart drawing, run-card updates, checkpoint saves). `spin`: a worker that only spins,
// the control for "is it the training or the CPU it takes".
import { startServer, openPage, sleep, stallProbe } from '../harness.js';

const secs = Number(process.argv[2] || 30);
const scenario = process.argv[3] || 'ppo';
const server = await startServer();
const s = await openPage(server);
const { page } = s;
// The page warms its training code after load (Trainer.warmUp); measure after that.
await page.waitForFunction(() => document.body.dataset.warm !== 'warming', null, { timeout: 60000 });
await page.evaluate(() => {
  window.__loaf = [];
  new PerformanceObserver((l) => {
    for (const e of l.getEntries()) window.__loaf.push([performance.timeOrigin + e.startTime, e.duration, e.blockingDuration || 0, (e.scripts || []).map((x) => `${x.invoker}:${Math.round(x.duration)}`).join(',')]);
  }).observe({ type: 'long-animation-frame', buffered: false });
  window.__frames = [];
  const tick = (t) => { window.__frames.push(t); requestAnimationFrame(tick); };
  requestAnimationFrame(tick);
});
if (scenario !== 'idle') await page.selectOption('#pilot', 'heuristic');
if (scenario === 'spin') {
  await page.evaluate(() => { window.__spin = new Worker(URL.createObjectURL(new Blob(['let x = 0; for (;;) x++;'], { type: 'text/javascript' }))); });
  await sleep(1000);
}
if (scenario === 'ppo') {
  await page.selectOption('#agent-kind', 'ppo');
  await page.click('#start');
  await page.waitForFunction(() => window.lunarLab.chart.pointCount() >= 5, null, { timeout: 120000 });
}
await page.evaluate(() => {
  window.__work = [];
  const wrap = (obj, name, label) => {
    const f = obj[name];
    obj[name] = function (...args) {
      const t = performance.now();
      try { return f.apply(this, args); } finally { window.__work.push([performance.timeOrigin + t, performance.now() - t, label]); }
    };
  };
  const L = window.lunarLab;
  const flight = Object.getPrototypeOf(L.flight);
  for (const name of ['reset', 'tick', 'render']) wrap(flight, name, name);
  wrap(Object.getPrototypeOf(L.chart), 'draw', 'chart');
  const run = [...L.trainer.runs.values()][0];
  if (run) { const proto = Object.getPrototypeOf(run); wrap(proto, 'save', 'save'); wrap(proto, 'renderStats', 'stats'); wrap(proto, 'onMessage', 'message'); }
});
const probe = stallProbe();
await sleep(500);
const p0 = await page.evaluate(() => performance.now());
await sleep(secs * 1000);
const p1 = await page.evaluate(() => performance.now());
await sleep(300);   // a probe reports a stall when it ends
probe.stop();
const { frames, origin, loaf, work } = await page.evaluate(([a, b]) => ({
  frames: window.__frames.filter((t) => t >= a && t <= b), origin: performance.timeOrigin, loaf: window.__loaf, work: window.__work,
}), [p0, p1]);
const cpus = [...new Set(probe.stalls.map((x) => x[2]))].sort();
const frozenOn = (cpu, a, b) => probe.stalls.filter((x) => x[2] === cpu).reduce((acc, [st, len]) => acc + Math.max(0, Math.min(b, st + len) - Math.max(a, st)), 0);
let over = 0, unexplained = 0;
for (let i = 1; i < frames.length; i++) {
  if (frames[i] - frames[i - 1] <= 90) continue;
  const a = origin + frames[i - 1], b = origin + frames[i];
  const union = probe.frozenWithin(a, b);
  if (b - a > 100) over++;
  if (b - a - union > 100) unexplained++;
  const long = loaf.filter(([st, d]) => st + d > a && st < b).map(([st, d, block, scripts]) => `frame@${(st - a).toFixed(0)}+${d.toFixed(0)} (blocking ${block.toFixed(0)}; ${scripts})`);
  const byKind = {};
  for (const [st, d, kind] of work) if (st + d > a - 30 && st < b) { byKind[kind] ||= [0, 0]; byKind[kind][0]++; byKind[kind][1] += d; }
  console.log(`gap ${(b - a).toFixed(1)} ms: frozen ${cpus.map((c) => `cpu${c} ${frozenOn(c, a, b).toFixed(0)}`).join(' / ')}, union ${union.toFixed(0)}; ${long.join(' ')}`);
  console.log(`    page work: ${Object.entries(byKind).map(([k, [n, d]]) => `${k} ${n}x ${d.toFixed(0)} ms`).join(', ') || 'none'}`);
}
console.log(`${scenario}: ${frames.length} frames in ${secs} s, ${over} gaps over 100 ms, ${unexplained} over 100 ms once the frozen time is taken out; ${probe.stalls.reduce((acc, x) => acc + x[1], 0).toFixed(0)} ms of stalls (${probe.mode})`);
await s.close();
server.stop();
