// Browser benchmark, not a test (`node --test` runs *.test.js only): how long the page takes to
// put a 1000-step flight back to step 900 (the module's Env.seek, what a scrub of the timeline
// waits for), median and worst over many restores, each from the flight's end so that no restore
// starts where the last one left the env. Also the whole scrub (restore, HUD, canvas, timeline)
// and restores of random steps.
//
//   node bench-scrub.js [--repeats 200] [--json]
//
// Build the page first (`./build.sh build`, or `--dev` for the unoptimised module). Bar: the
// worst restore of step 900 at most 20 ms.

import { startServer, openPage } from './harness.js';

const args = process.argv.slice(2);
const opt = (name, fallback) => {
  const i = args.indexOf(`--${name}`);
  return i >= 0 && i + 1 < args.length ? args[i + 1] : fallback;
};
const repeats = Number(opt('repeats', '200'));
const json = args.includes('--json');
const BAR_MS = 20;

const server = await startServer();
const session = await openPage(server);
const { page } = session;
try {
  await page.waitForFunction(() => document.body.dataset.ready === 'true', null, { timeout: 60000 });
  const result = await page.evaluate(({ repeats }) => {
    const { flight } = window.lunarLab;
    flight.paused = true;
    // A flight that hovers to the time limit: the heuristic's steering, the main engine whenever
    // the lander sinks. Flown in the module step by step, as the page flies.
    const hover = (obs) => {
      const steer = flight.env.heuristic(obs).Discrete;
      return { Discrete: steer === 1 || steer === 3 ? steer : obs[3] < -0.05 || obs[1] < 0.8 ? 2 : 0 };
    };
    flight.setPilot({ kind: 'policy', source: 'agent:hover', policy: { act: hover } });
    flight.paused = true;
    let obs = flight.env.reset(flight.seed);
    flight.trace = [];
    let step;
    for (let t = 0; t < 1000; t++) {
      const a = hover(Float32Array.from(obs));
      step = flight.env.step_by(a, 'policy', a);
      flight.trace.push({ reward: step.reward, actor: 'policy', takeOver: false, terms: step.terms || null });
      obs = step.obs;
      if (step.terminated || step.truncated) break;
    }
    const n = flight.trace.length;
    const median = (xs) => { const s = [...xs].sort((a, b) => a - b); return s[Math.floor(s.length / 2)]; };
    const time = (fn) => { const t0 = performance.now(); fn(); return performance.now() - t0; };
    const target = Math.min(900, n);
    const seek = [];
    const scrub = [];
    const random = [];
    for (let i = 0; i < repeats; i++) {
      flight.env.seek(n);
      seek.push(time(() => flight.env.seek(target)));
      flight.env.seek(n);
      scrub.push(time(() => flight.scrubTo(target)));
      const k = Math.floor(Math.random() * (n + 1));
      flight.env.seek(n);
      random.push(time(() => flight.env.seek(k)));
    }
    const stats = (xs) => {
      const sorted = [...xs].sort((a, b) => a - b);
      return { median: median(xs), p99: sorted[Math.floor(0.99 * (sorted.length - 1))], worst: sorted.at(-1), over20: xs.filter((x) => x > 20).length };
    };
    return { steps: n, outcome: step.outcome, target, seek: stats(seek), scrub: stats(scrub), random: stats(random) };
  }, { repeats });
  if (session.errors.length) throw new Error(`page errors: ${session.errors.join('; ')}`);
  if (json) {
    console.log(JSON.stringify({ repeats, ...result }));
  } else {
    const f = (s) => `median ${s.median.toFixed(2)} ms, p99 ${s.p99.toFixed(2)} ms, worst ${s.worst.toFixed(2)} ms (${s.over20} over 20 ms)`;
    console.log(`flight of ${result.steps} steps (${result.outcome ?? 'time limit'}), ${repeats} restores each`);
    console.log(`restore step ${result.target} (Env.seek):            ${f(result.seek)}`);
    console.log(`scrub to step ${result.target} (restore + HUD + draw): ${f(result.scrub)}`);
    console.log(`restore a random step:                 ${f(result.random)}`);
    console.log(`bar: worst restore of step ${result.target} <= ${BAR_MS} ms: ${result.seek.worst <= BAR_MS ? 'met' : 'NOT met'}`);
  }
  console.log('(the page clock has a 0.1 ms grain: a median of 0.00 ms means under 0.1 ms)');
  if (result.steps < 1000) console.log(`note: the hovering flight ended after ${result.steps} steps, not 1000`);
} finally {
  await session.close();
  server.stop();
}
