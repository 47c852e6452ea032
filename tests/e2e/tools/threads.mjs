// Which threads take the CPUs (diagnosis, not a test; run by hand: node tools/threads.mjs [seconds]
// [idle|heuristic|ppo|ppo-nofly]): every thread on the machine that ran or waited for a CPU, with its
// share of running and of waiting in the run queue, and the worst frame gaps. NODRAW=1 stops the
// lander's canvas drawing, to see what the drawing costs; LATER=s starts measuring s seconds later.
import { startServer, openPage, sleep } from '../harness.js';
import { readFileSync, readdirSync } from 'node:fs';
const secs = Number(process.argv[2] || 10);
const scenario = process.argv[3] || 'ppo';
function snap() {
  const out = new Map();
  for (const pid of readdirSync('/proc').filter((d) => /^\d+$/.test(d))) {
    let tasks = [];
    try { tasks = readdirSync(`/proc/${pid}/task`); } catch (_) { continue; }
    let pcomm = '';
    try { pcomm = readFileSync(`/proc/${pid}/cmdline`, 'utf8').split('\0').slice(0, 3).join(' ').replace(/.*\//, '').slice(0, 40); const t = readFileSync(`/proc/${pid}/cmdline`, 'utf8').match(/--type=([a-z-]+)/); if (t) pcomm = 'chromium:' + t[1]; } catch (_) {}
    for (const tid of tasks) {
      try {
        const [run, wait, n] = readFileSync(`/proc/${pid}/task/${tid}/schedstat`, 'utf8').trim().split(' ').map(Number);
        const comm = readFileSync(`/proc/${pid}/task/${tid}/comm`, 'utf8').trim();
        out.set(`${pid}/${tid}`, { run, wait, n, name: `${pcomm} [${comm}]` });
      } catch (_) {}
    }
  }
  return out;
}
const server = await startServer();
const s = await openPage(server);
const { page } = s;
// The page warms its training code after load (Trainer.warmUp); measure after that.
await page.waitForFunction(() => document.body.dataset.warm !== 'warming', null, { timeout: 60000 });
await page.evaluate(() => { window.__frames = []; const tick = (t) => { window.__frames.push(t); requestAnimationFrame(tick); }; requestAnimationFrame(tick); });
if (scenario !== 'idle') await page.selectOption('#pilot', 'heuristic');
if (process.env.NODRAW) await page.evaluate(() => { const r = window.lunarLab.flight.renderer; Object.getPrototypeOf(r).draw = function () {}; });
if (scenario === 'ppo-second') {
  // A first run warms the shared module (its optimised code is the second run's too), then stops.
  await page.selectOption('#agent-kind', 'ppo');
  await page.click('#start');
  await sleep(10000);
  await page.click('.run[data-run="1"] [data-act="stop"]');
  await page.waitForFunction(() => window.lunarLab.trainer.runs.get(1).state === 'finished', null, { timeout: 60000 });
  await page.click('#start');
  await page.waitForFunction(() => window.lunarLab.trainer.runs.get(2)?.state === 'training' && window.lunarLab.chart.pointCount() >= 5 + window.lunarLab.trainer.runs.get(1).curve.returns.length, null, { timeout: 120000 });
}
if (scenario === 'ppo' || scenario === 'ppo-nofly') {
  if (scenario === 'ppo-nofly') await page.selectOption('#pilot', 'human');
  await page.selectOption('#agent-kind', 'ppo');
  await page.click('#start');
  await page.waitForFunction(() => window.lunarLab.chart.pointCount() >= 5, null, { timeout: 120000 });
}
if (process.env.LATER) await sleep(Number(process.env.LATER) * 1000);
const a = snap(); const t0 = performance.now(); const p0 = await page.evaluate(() => performance.now());
await sleep(secs * 1000);
const b = snap(); const dt = (performance.now() - t0) / 1000; const p1 = await page.evaluate(() => performance.now());
const gaps = await page.evaluate(([a, b]) => { const f = window.__frames.filter((t) => t >= a && t <= b); const g = []; for (let i = 1; i < f.length; i++) g.push(f[i] - f[i - 1]); g.sort((x, y) => y - x); return { n: f.length, top: g.slice(0, 6).map((x) => Math.round(x)) }; }, [p0, p1]);
const rows = [];
for (const [k, v] of b) { const u = a.get(k); if (!u) continue; const run = (v.run - u.run) / 1e9 / dt, wait = (v.wait - u.wait) / 1e9 / dt; if (run > 0.005 || wait > 0.02) rows.push({ k, name: v.name, run, wait, sw: Math.round((v.n - u.n) / dt) }); }
rows.sort((x, y) => y.run - x.run);
let total = 0; for (const r of rows) total += r.run;
console.log(`${scenario}: ${gaps.n} frames in ${dt.toFixed(1)} s, worst gaps ${gaps.top.join(' ')}; total CPU ${total.toFixed(2)} cores`);
for (const r of rows.slice(0, 25)) console.log(`${(r.run * 100).toFixed(1).padStart(6)}% run ${(r.wait * 100).toFixed(1).padStart(6)}% wait ${String(r.sw).padStart(5)}/s  ${r.name}`);
await s.close(); server.stop();
