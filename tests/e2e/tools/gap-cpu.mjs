// Frame-gap diagnosis (not a test; run by hand: node tools/gap-cpu.mjs ppo|busy|none [seconds]).
// Traces the page for a few seconds while PPO trains (ppo), while a worker only spins and posts
// nothing (busy), or with no worker (none), all with the heuristic flying. For every gap > 100 ms
// between animation frames it prints how much CPU the main thread actually got inside the gap
// (trace thread time): a long gap with little main-thread CPU is a starved thread, not page work.
import { startServer, openPage, sleep } from '../harness.js';
import { readFileSync } from 'node:fs';
const scenario = process.argv[2] || 'ppo';
const server = await startServer();
const s = await openPage(server);
const { page, context } = s;
await context.route('**/busy-worker.js', (r) => r.fulfill({ status: 200, contentType: 'text/javascript', body: 'let x=0; for(;;){ x++; }' }));
await page.selectOption('#pilot', 'heuristic');
if (scenario === 'ppo') {
  await page.selectOption('#agent-kind', 'ppo');
  await page.click('#start');
  await page.waitForFunction(() => window.lunarLab.chart.pointCount() >= 5, null, { timeout: 120000 });
} else if (scenario === 'busy') {
  await page.evaluate(() => { window.__busy = new Worker('busy-worker.js'); });
  await sleep(1000);
}
const cdp = await context.newCDPSession(page);
const events = [];
cdp.on('Tracing.dataCollected', (e) => events.push(...e.value));
const done = new Promise((r) => cdp.once('Tracing.tracingComplete', r));
await cdp.send('Tracing.start', { transferMode: 'ReportEvents', traceConfig: { enableThreadInstructionCount: false, includedCategories: ['devtools.timeline', 'toplevel', 'v8', 'blink', 'disabled-by-default-v8.gc', 'devtools.timeline.frame'] } });
const load0 = readFileSync('/proc/loadavg', 'utf8').split(' ')[0];
await sleep(Number(process.argv[3] || 8) * 1000);
await cdp.send('Tracing.end');
await done;
const names = {};
for (const e of events) if (e.ph === 'M' && e.name === 'thread_name') names[`${e.pid}:${e.tid}`] = e.args.name;
const mainKey = Object.keys(names).find((k) => names[k] === 'CrRendererMain');
const main = events.filter((e) => `${e.pid}:${e.tid}` === mainKey && e.ph === 'X' && e.dur !== undefined).sort((a, b) => a.ts - b.ts);
const frames = main.filter((e) => e.name === 'FireAnimationFrame').map((e) => e.ts);
// top-level tasks: not nested in another
const top = [];
let end = -1;
for (const e of main) { if (e.ts >= end) { top.push(e); end = e.ts + e.dur; } }
const rows = [];
let worst = 0;
for (let i = 1; i < frames.length; i++) {
  const gap = (frames[i] - frames[i - 1]) / 1000;
  worst = Math.max(worst, gap);
  if (gap <= 100) continue;
  const inGap = top.filter((t) => t.ts < frames[i] && t.ts + t.dur > frames[i - 1]);
  const cpu = inGap.reduce((a, t) => a + (t.tdur || 0), 0) / 1000;
  const wall = inGap.reduce((a, t) => a + t.dur, 0) / 1000;
  const longest = inGap.reduce((m, t) => (t.dur > m.dur ? t : m), { dur: 0, tdur: 0 });
  rows.push(`gap ${gap.toFixed(0)} ms: main-thread tasks ${wall.toFixed(0)} ms wall, ${cpu.toFixed(1)} ms CPU; longest task ${(longest.dur / 1000).toFixed(0)} ms wall / ${((longest.tdur || 0) / 1000).toFixed(1)} ms CPU (${longest.name})`);
}
// The heaviest top-level tasks by CPU, with their heaviest nested events.
const heavy = [...top].sort((a, b) => (b.tdur || 0) - (a.tdur || 0)).slice(0, Number(process.env.HEAVY || 4));
for (const t of heavy) {
  const kids = main.filter((e) => e !== t && e.ts >= t.ts && e.ts + e.dur <= t.ts + t.dur).sort((a, b) => (b.tdur || 0) - (a.tdur || 0)).slice(0, 6);
  console.log(`task ${(t.dur / 1000).toFixed(0)} ms wall / ${((t.tdur || 0) / 1000).toFixed(1)} ms CPU: ` + kids.map((k) => `${k.name}${k.args && k.args.data && k.args.data.functionName ? '(' + k.args.data.functionName + ')' : ''}${k.args && k.args.data && k.args.data.url ? '[' + String(k.args.data.url).split('/').pop() + ']' : ''} ${((k.tdur || 0) / 1000).toFixed(1)}`).join(', '));
}
const totalCpu = top.reduce((a, t) => a + (t.tdur || 0), 0) / 1000;
console.log(`${scenario}: load ${load0}, ${frames.length} frames, worst gap ${worst.toFixed(0)} ms, ${rows.length} gaps > 100 ms, main-thread CPU ${(totalCpu / frames.length).toFixed(2)} ms per frame`);
console.log(rows.join('\n'));
await s.close();
server.stop();
if (process.env.GC) {
  const gc = main.filter((e) => /GC|Scavenge|MarkCompact|Sweep/i.test(e.name));
  const byName = {};
  for (const e of gc) { const k = e.name; byName[k] = byName[k] || { n: 0, cpu: 0, max: 0 }; byName[k].n++; byName[k].cpu += (e.tdur || e.dur) / 1000; byName[k].max = Math.max(byName[k].max, (e.tdur || e.dur) / 1000); }
  for (const [k, v] of Object.entries(byName).sort((a, b) => b[1].cpu - a[1].cpu).slice(0, 15)) console.log(`GC ${k}: ${v.n}x, ${v.cpu.toFixed(1)} ms CPU, max ${v.max.toFixed(1)}`);
}
