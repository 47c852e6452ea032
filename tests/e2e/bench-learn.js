// Browser benchmark, not a test (`node --test` runs *.test.js only): how long a student waits, in
// the page, until a run's greedy evaluation first reaches a mean >= 200 over 20 episodes, for each
// of five training seeds fixed here before any run (issue "Fast enough to watch it learn").
//
//   node bench-learn.js [--agent ddqn,ppo,gail,dagger] [--cap-ddqn 180] [--cap-ppo 90] [--cap-gail 120]
//                       [--cap-dagger 60] [--json]
//
// Build the page first (`./build.sh build`: the release module). Each run is started as a student
// starts one: the agent chosen in the Agent menu, its Preset menu left at what the page selects
// (the registry's page default), Seeds 1, Rollout workers 1, then Start training. The clock runs
// from the click on Start to the first greedy evaluation the page reports with a mean >= 200; the
// run is then stopped with its card's Stop button and removed. A run that gets there after its
// cap, or ends its budget first, is "not reached".
//
// Evaluation is the page's own periodic greedy evaluation (the chart's evaluation band and the
// card's "greedy evaluation" line: every twentieth of the run's budget, in the training worker),
// on 20 episodes instead of the page's usual 5 (`data-eval-episodes` on the body), as the bar
// asks. Its time is part of the wall time: the student waits for it too.
//
// Seeds: a single run's training seed is its run number (www/train.js), so the five seeds are the
// page's runs #1..#5, trained one after the other in a page of the agent's own, each the page's
// only run, once the page's warm-up of the compiler is over.
//
// GAIL and DAgger learn from demonstrations: their page first records the heuristic's flights
// with the Demonstrations panel's button (10 flights), as a student who has not flown would. The
// issue sets no bar for them; they are timed against the DDQN one (120 s) for the report only.

import { loadavg, availableParallelism } from 'node:os';
import { startServer, openPage, option, screenshot } from './harness.js';

// Fixed before any run; the runs are the page's #1..#5 (see above).
const SEEDS = [1, 2, 3, 4, 5];
const EVAL_EPISODES = 20;
const TARGET = 200;
// The issue's bars (seconds from Start) and this script's caps per run.
const BAR = { ddqn: 120, ppo: 45, gail: 120, dagger: 120 };
const NEEDS_DEMOS = new Set(['gail', 'dagger']);

const args = process.argv.slice(2);
const opt = (name, fallback) => option(args, name, fallback);
const agents = opt('agent', 'ddqn,ppo').split(',');
const cap = { ddqn: Number(opt('cap-ddqn', '180')), ppo: Number(opt('cap-ppo', '90')), gail: Number(opt('cap-gail', '120')), dagger: Number(opt('cap-dagger', '60')) };
const json = args.includes('--json');
const say = (line) => { if (!json) console.log(line); };
for (const a of agents) {
  if (!(a in BAR)) { console.error(`bench-learn: unknown agent ${a} (ddqn, ppo, gail or dagger)`); process.exit(2); }
}

const median = (xs) => {
  const s = [...xs].sort((a, b) => a - b);
  const m = s.length >> 1;
  return s.length % 2 ? s[m] : (s[m - 1] + s[m]) / 2;
};

// One run of `kind` with the form as the page fills it; the run's number must be `seed`.
async function timeRun(page, kind, seed, capSeconds) {
  await page.selectOption('#agent-kind', kind);
  await page.fill('#seeds', '1');
  await page.fill('#rollout-workers', '1');
  await page.waitForFunction(() => !document.getElementById('start').disabled);
  const setup = await page.evaluate(() => {
    const { trainer } = window.lunarLab;
    const preset = document.getElementById('agent-preset');
    const total = document.querySelector('#hparams .field[data-name="total_steps"] input')
      || document.querySelector('#hparams .field[data-name="ppo.total_steps"] input');
    // An agent without presets starts from its defaults (the menu is hidden).
    return { nextId: trainer.nextId, preset: preset.closest('label').hidden ? 'defaults' : preset.value, total_steps: Number(total && total.value) };
  });
  if (setup.nextId !== seed) throw new Error(`the next run is #${setup.nextId}, so its seed would not be ${seed}`);
  const load0 = loadavg()[0];
  const t0 = await page.evaluate(() => performance.now());
  await page.click('#start');
  // Polled in the page: the first evaluation >= TARGET, the run's end, or the cap.
  const outcome = await (await page.waitForFunction(({ id, t0, capMs, target }) => {
    const run = window.lunarLab.trainer.runs.get(id);
    const now = performance.now();
    if (!run) return null;
    const hit = run.evaluations.find((e) => e.mean >= target);
    const best = run.evaluations.reduce((m, e) => Math.max(m, e.mean), -Infinity);
    const common = { evaluations: run.evaluations.length, best: Number.isFinite(best) ? best : null, state: run.state,
      done: run.progress ? run.progress.done : 0, episodes: run.evaluation ? run.evaluation.stats.episodes : null };
    if (hit) return { ...common, reached: true, seconds: (now - t0) / 1000, at: hit.at, mean: hit.mean };
    if (['finished', 'crashed', 'stopped'].includes(run.state)) return { ...common, reached: false, seconds: (now - t0) / 1000, why: `run ${run.state}` };
    if (now - t0 > capMs) return { ...common, reached: false, seconds: (now - t0) / 1000, why: 'cap' };
    return null;
  }, { id: seed, t0, capMs: capSeconds * 1000, target: TARGET }, { timeout: 0, polling: 100 })).jsonValue();
  const load1 = loadavg()[0];
  if (outcome.reached && outcome.seconds > capSeconds) Object.assign(outcome, { reached: false, why: 'cap' });
  if (outcome.reached && seed === SEEDS[0]) await screenshot(page, `bench-learn-${kind}-seed${seed}`);
  // Stopped with the card's button, then removed, so the next run has the page to itself.
  const card = `.run[data-run="${seed}"]`;
  if (!(await page.locator(`${card} [data-act="stop"]`).isDisabled())) await page.click(`${card} [data-act="stop"]`);
  await page.waitForFunction((sel) => ['finished', 'crashed', 'stopped'].includes(document.querySelector(sel)?.dataset.state), card, { timeout: 60000 });
  await page.click(`${card} [data-act="remove"]`);
  return { agent: kind, seed, preset: setup.preset, total_steps: setup.total_steps, cap_s: capSeconds, load_before: load0, load_after: load1, ...outcome };
}

function line(r) {
  const load = `load ${r.load_before.toFixed(2)} → ${r.load_after.toFixed(2)}`;
  if (r.reached) {
    return `  seed ${r.seed}: ${r.seconds.toFixed(1)} s to ${TARGET} (${r.agent === 'dagger' ? 'update' : 'env step'} ${r.at.toLocaleString('en')}, greedy mean ${r.mean.toFixed(1)} over ${r.episodes} episodes; ${load})`;
  }
  const why = r.why === 'cap' ? `within the ${r.cap_s} s cap` : `(${r.why} after ${r.seconds.toFixed(1)} s)`;
  return `  seed ${r.seed}: not reached ${why} (${r.done.toLocaleString('en')} ${r.agent === 'dagger' ? 'updates' : 'env steps'}, ${r.evaluations} evaluations, best mean ${r.best === null ? '-' : r.best.toFixed(1)}; ${load})`;
}

// The five runs of one agent in a page of their own (its runs are numbered from 1).
async function benchAgent(server, kind) {
  const session = await openPage(server);
  const { page } = session;
  try {
    await page.evaluate((n) => { document.body.dataset.evalEpisodes = String(n); }, EVAL_EPISODES);
    // The page warms the browser's optimising compiler first; a run started meanwhile cuts it short.
    await page.waitForFunction(() => document.body.dataset.warm !== 'warming', null, { timeout: 120000 });
    const cores = await page.evaluate(() => navigator.hardwareConcurrency);
    if (NEEDS_DEMOS.has(kind)) {
      await page.click('#record-heuristic');
      await page.waitForFunction(() => window.lunarLab.demoPanel.demos.len() >= 10, null, { timeout: 60000 });
    }
    say(`${kind}: seeds ${SEEDS.join(', ')}, bar ${TARGET} within ${BAR[kind]} s in at least 3 of 5, cap ${cap[kind]} s per run, ${cores} cores`);
    const results = [];
    for (const seed of SEEDS) {
      const r = await timeRun(page, kind, seed, cap[kind]);
      results.push(r);
      if (results.length === 1) {
        say(r.total_steps > 0
          ? `  preset "${r.preset}", a budget of ${r.total_steps.toLocaleString('en')} env steps, evaluated every ${(r.total_steps / 20).toLocaleString('en')}`
          : `  preset "${r.preset}", its default budget`);
      }
      say(line(r));
    }
    if (session.errors.length) throw new Error(`page errors: ${session.errors.join('; ')}`);
    const times = results.map((r) => (r.reached ? r.seconds : Infinity));
    const within = times.filter((t) => t <= BAR[kind]).length;
    const med = median(times);
    say(`  ${kind} "${results[0].preset}": ${within} of ${SEEDS.length} within ${BAR[kind]} s (bar: at least 3); median ${Number.isFinite(med) ? `${med.toFixed(1)} s` : 'not reached'}`);
    return { preset: results[0].preset, bar_s: BAR[kind], within_bar: within, median_s: Number.isFinite(med) ? med : null, runs: results };
  } finally {
    await session.close();
  }
}

const server = await startServer();
const report = { bench: 'learn', host_cores: availableParallelism(), eval_episodes: EVAL_EPISODES, target: TARGET, load_start: loadavg(), agents: {} };
try {
  say(`Greedy evaluation: the page's periodic one (every twentieth of the budget) on ${EVAL_EPISODES} episodes; its time counts in the wall time.`);
  say(`load average at the start ${report.load_start.map((x) => x.toFixed(2)).join(' ')}`);
  for (const kind of agents) report.agents[kind] = await benchAgent(server, kind);
  report.load_end = loadavg();
  say(`load average at the end ${report.load_end.map((x) => x.toFixed(2)).join(' ')}`);
  if (json) console.log(JSON.stringify(report));
} finally {
  server.stop();
}
