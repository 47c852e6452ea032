// Behavioural Cloning in the wasm build under Node, one thread: records the heuristic expert's
// demonstrations, trains BC with its defaults to the end (early stopping or max_epochs) in the
// page's chunked way, times the training alone from JS (wall and CPU), and evaluates greedily on the CLI's
// evaluation seeds. Prints one JSON line for the benchmark summary.
import { createRequire } from 'node:module';
import { resolve } from 'node:path';
import { performance } from 'node:perf_hooks';

const require = createRequire(import.meta.url);
const pkgDir = process.argv[2];
const demoEpisodes = Number(process.argv[3] ?? 50);
const evalEpisodes = Number(process.argv[4] ?? 100);
const configJson = process.argv[5];
const lunar = require(resolve(pkgDir, 'lunar_lab.js'));

// The CLI's defaults: demonstrations on seeds 0.., evaluation on seeds 1,000,000..
const FIRST_EVAL_SEED = 1_000_000;
// Gradient updates per train_for call, as a worker would chunk them.
const CHUNK = 200;

const demos = new lunar.Demos(false);
demos.record_heuristic({}, demoEpisodes, 0);
const expert = demos.summaries().reduce((sum, e) => sum + e.ret, 0) / demos.len();
const config = configJson ? JSON.parse(configJson) : undefined;
const agent = new lunar.Agent('bc', config, undefined, 0, demos.to_bytes());

// CPU time as well as wall time: on a busy machine the wall figure also counts other processes.
const started = performance.now();
const cpuBefore = process.cpuUsage();
let progress;
do {
  progress = agent.train_for(CHUNK);
} while (!progress.finished);
const trainSeconds = (performance.now() - started) / 1000;
const cpu = process.cpuUsage(cpuBefore);
const trainCpuSeconds = (cpu.user + cpu.system) / 1e6;

const stats = agent.evaluate(FIRST_EVAL_SEED, evalEpisodes, true);
console.log(JSON.stringify({
  bench: 'bc-wasm', demo_episodes: demoEpisodes, expert_mean: expert, train_s: trainSeconds, train_cpu_s: trainCpuSeconds,
  updates: progress.updates, eval_episodes: evalEpisodes, mean: stats.mean,
  share_of_expert: stats.mean / expert,
}));
