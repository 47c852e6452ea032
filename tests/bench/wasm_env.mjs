// Env throughput of the wasm build under Node, one thread: the same random-action loop as the
// native `lunar bench env`, timed from JS so the figure includes the wasm boundary of one call.
import { createRequire } from 'node:module';
import { resolve } from 'node:path';
import { performance } from 'node:perf_hooks';

const require = createRequire(import.meta.url);
const pkgDir = process.argv[2];
const steps = Number(process.argv[3] ?? 200000);
const repeats = Number(process.argv[4] ?? 5);
const lunar = require(resolve(pkgDir, 'lunar_lab.js'));

const median = (xs) => [...xs].sort((a, b) => a - b)[Math.floor(xs.length / 2)];
for (const continuous of [false, true]) {
  const runs = [];
  for (let seed = 0; seed < repeats; seed++) {
    const started = performance.now();
    lunar.bench_env_random(steps, BigInt(seed), continuous);
    runs.push(steps / ((performance.now() - started) / 1000));
  }
  console.log(JSON.stringify({ engine: 'lunar-wasm', mode: continuous ? 'continuous' : 'discrete',
    median_steps_per_s: median(runs), runs }));
}
