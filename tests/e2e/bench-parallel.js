// Browser benchmark, not a test (`node --test` runs *.test.js only): the wall time of one PPO run
// in the page, rl-zoo's preset (16 landers, 1024 steps each per rollout), from its Start to its
// end, with 1 rollout worker (the training worker collects alone) and with more (the rollout's
// shards collected in rollout workers while the training worker learns).
//
//   node bench-parallel.js [--steps 1000000] [--workers 1,2] [--json]
//
// Build the page first (`./build.sh build`). The periodic greedy evaluation the page runs (5
// episodes every twentieth of the budget) is part of the wall time, as a user waits for it too.

import { startServer, openPage, option, preparePpoRun } from './harness.js';

const args = process.argv.slice(2);
const opt = (name, fallback) => option(args, name, fallback);
const steps = Number(opt('steps', '1000000'));
const workerCounts = opt('workers', '1,2').split(',').map(Number);
const json = args.includes('--json');

async function timeRun(server, workers) {
  const session = await openPage(server);
  const { page } = session;
  try {
    await preparePpoRun(page, { steps, rolloutWorkers: workers });
    const t0 = await page.evaluate(() => performance.now());
    await page.click('#start');
    await page.waitForFunction(() => document.querySelector('.run[data-run="1"]')?.dataset.state === 'finished', null, { timeout: 0, polling: 500 });
    const t1 = await page.evaluate(() => performance.now());
    const run = await page.evaluate(() => {
      const r = window.lunarLab.trainer.runs.get(1);
      return { done: r.progress.done, config: r.config, evaluation: r.evaluation && r.evaluation.stats.mean };
    });
    if (session.errors.length) throw new Error(`page errors: ${session.errors.join('; ')}`);
    return { workers, steps: run.done, seconds: (t1 - t0) / 1000, last_eval_mean: run.evaluation, shards: run.config.rollout_shards ?? 1 };
  } finally {
    await session.close();
  }
}

const server = await startServer();
try {
  const results = [];
  for (const workers of workerCounts) {
    const r = await timeRun(server, workers);
    results.push(r);
    if (!json) {
      console.log(`${workers} rollout worker(s) (${r.shards} shard(s)): ${r.steps} PPO steps in ${r.seconds.toFixed(1)} s `
        + `(${Math.round(r.steps / r.seconds)} steps/s; last greedy evaluation ${r.last_eval_mean?.toFixed(1) ?? '-'})`);
    }
  }
  const base = results.find((r) => r.workers === 1);
  if (base && !json) {
    for (const r of results) if (r !== base) console.log(`${r.workers} workers: ${(base.seconds / r.seconds).toFixed(2)}x the speed of 1`);
  }
  if (json) console.log(JSON.stringify({ bench: 'parallel', hardware_concurrency_host: (await import('node:os')).availableParallelism(), results }));
} finally {
  server.stop();
}
