// Start-of-training diagnosis (not a test; run by hand: node tools/tierup.mjs [seconds]). From the
// click on Start, per second: the time V8 spends compiling the wasm module's hot functions with its
// optimising tier on background threads, and the worst gap between animation frames.
import { startServer, openPage, sleep } from '../harness.js';
const secs = Number(process.argv[2] || 20);
const server = await startServer();
const s = await openPage(server);
const { page, context } = s;
await page.selectOption('#pilot', 'heuristic');
await page.selectOption('#agent-kind', process.env.AGENT || 'ppo');
const cdp = await context.newCDPSession(page);
const events = [];
cdp.on('Tracing.dataCollected', (e) => events.push(...e.value));
const done = new Promise((r) => cdp.once('Tracing.tracingComplete', r));
await cdp.send('Tracing.start', { transferMode: 'ReportEvents', traceConfig: { includedCategories: ['devtools.timeline', 'v8.wasm', 'disabled-by-default-v8.wasm.detailed', 'toplevel'] } });
await sleep(300);
await page.click('#start');
await sleep(secs * 1000);
await cdp.send('Tracing.end');
await done;
const names = {};
for (const e of events) if (e.ph === 'M' && e.name === 'thread_name') names[`${e.pid}:${e.tid}`] = e.args.name;
const mainKey = Object.keys(names).find((k) => names[k] === 'CrRendererMain');
const frames = events.filter((e) => `${e.pid}:${e.tid}` === mainKey && e.name === 'FireAnimationFrame' && e.ph === 'X').map((e) => e.ts).sort((a, b) => a - b);
const t0 = frames[0];
const compile = new Array(secs + 2).fill(0), cpu = new Array(secs + 2).fill(0), worst = new Array(secs + 2).fill(0);
for (const e of events) {
  if (e.name !== 'wasm.TopTierCompilation' || e.ph !== 'X') continue;
  const b = Math.floor((e.ts - t0) / 1e6);
  if (b >= 0 && b < compile.length) { compile[b] += e.dur / 1000; cpu[b] += (e.tdur || 0) / 1000; }
}
for (let i = 1; i < frames.length; i++) { const b = Math.floor((frames[i] - t0) / 1e6); if (b < worst.length) worst[b] = Math.max(worst[b], (frames[i] - frames[i - 1]) / 1000); }
for (let b = 0; b < secs; b++) console.log(`s${String(b).padStart(2)}  top-tier compile ${compile[b].toFixed(0).padStart(5)} ms wall ${cpu[b].toFixed(0).padStart(5)} ms CPU   worst frame gap ${worst[b].toFixed(0)} ms`);
await s.close();
server.stop();
