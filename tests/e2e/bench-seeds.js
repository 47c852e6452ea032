// Browser benchmark, not a test (`node --test` runs *.test.js only): the wall time of a PPO
// experiment of 4 seeds in the page against one PPO run alone, both measured in this one
// invocation, from Start to the last run's end. The experiment's runs train one per core, so on a
// machine with C cores the ideal ratio is 4 / C (2 on 2 cores); the bar is 2.3x on 2 cores.
//
//   node bench-seeds.js [--steps 200000] [--seeds 4] [--json]
//
// Build the page first (`./build.sh build`). Each run trains in one worker (rollout workers 1):
// the single run is the same configuration as every seed of the experiment. The periodic greedy
// evaluation (5 episodes every twentieth of the budget) is part of the wall time.

import { loadavg, availableParallelism } from 'node:os';
import { startServer, openPage, option, preparePpoRun } from './harness.js';

const args = process.argv.slice(2);
const opt = (name, fallback) => option(args, name, fallback);
const steps = Number(opt('steps', '200000'));
const seeds = Number(opt('seeds', '4'));
const json = args.includes('--json');

// Seconds from Start to every run of the start finished; `count` seeds (1: a single run).
async function time(server, count) {
  const session = await openPage(server);
  const { page } = session;
  try {
    await preparePpoRun(page, { steps, rolloutWorkers: 1, seeds: count });
    const load0 = loadavg()[0];
    const t0 = await page.evaluate(() => performance.now());
    await page.click('#start');
    await page.waitForFunction((n) => {
      const runs = [...window.lunarLab.trainer.runs.values()];
      return runs.length === n && runs.every((r) => r.state === 'finished');
    }, count, { timeout: 0, polling: 250 });
    const t1 = await page.evaluate(() => performance.now());
    const finals = await page.evaluate(() => [...window.lunarLab.trainer.runs.values()].map((r) => r.evaluation && r.evaluation.stats.mean));
    if (session.errors.length) throw new Error(`page errors: ${session.errors.join('; ')}`);
    const cores = await page.evaluate(() => navigator.hardwareConcurrency);
    return { seeds: count, seconds: (t1 - t0) / 1000, final_means: finals, cores, load_before: load0, load_after: loadavg()[0] };
  } finally {
    await session.close();
  }
}

const server = await startServer();
try {
  const one = await time(server, 1);
  if (!json) console.log(`1 seed: ${steps} PPO steps in ${one.seconds.toFixed(1)} s (load average ${one.load_before.toFixed(2)} → ${one.load_after.toFixed(2)})`);
  const many = await time(server, seeds);
  const ratio = many.seconds / one.seconds;
  if (!json) {
    console.log(`${seeds} seeds: ${many.seconds.toFixed(1)} s on ${many.cores} cores (load average ${many.load_before.toFixed(2)} → ${many.load_after.toFixed(2)})`);
    console.log(`wall-time ratio ${seeds} seeds / 1 seed: ${ratio.toFixed(2)}x (ideal ${(seeds / Math.min(seeds, many.cores)).toFixed(2)}x)`);
  } else {
    console.log(JSON.stringify({ bench: 'seeds', steps, host_cores: availableParallelism(), one, many, ratio }));
  }
} finally {
  server.stop();
}
