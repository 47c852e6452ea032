// Learning and update-time figures of the wasm build under Node, one thread: the same Rust
// training code as `lunar train --eval-every ... --stop-at 200` and `lunar update-time`, driven
// through the wasm facade. Training time excludes the evaluations (timed apart), as natively.
//
//   node wasm_learning.mjs PKG_DIR update [ppo_updates=3] [dqn_steps=300]
//   node wasm_learning.mjs PKG_DIR learn AGENT SEED CONFIG_JSON MAX_STEPS [EVAL_EVERY=50000]
//   node wasm_learning.mjs PKG_DIR step [AGENT=ddqn] [PRESETS=rl-zoo,fast] [STEPS=1000] [REPEATS=3]
//
// `step`: µs per env step of a DQN run's `train_for` once it learns, per preset (the registry's,
// as the page's form takes them), wall and CPU time, median of REPEATS runs of STEPS env steps:
// the wasm counterpart of `lunar bench dqn`'s whole env step, set up as it is (2,000 random
// transitions first, ε at its final value from the start).
import { createRequire } from 'node:module';
import { resolve } from 'node:path';
import { performance } from 'node:perf_hooks';

const require = createRequire(import.meta.url);
const [pkgDir, mode, ...rest] = process.argv.slice(2);
const lunar = require(resolve(pkgDir, 'lunar_lab.js'));
const median = (xs) => [...xs].sort((a, b) => a - b)[Math.floor(xs.length / 2)];
// Process CPU time in seconds: Node runs the module on one thread, so this is its CPU time.
const cpu = () => { const u = process.cpuUsage(); return (u.user + u.system) / 1e6; };

function time(f) {
  const [w0, c0] = [performance.now(), cpu()];
  const out = f();
  return { out, wall: (performance.now() - w0) / 1000, cpu: cpu() - c0 };
}

if (mode === 'update') {
  const ppoUpdates = Number(rest[0] ?? 3);
  const dqnSteps = Number(rest[1] ?? 300);
  const bench = new lunar.UpdateBench();
  const ppo = [];
  for (let i = 0; i < ppoUpdates; i++) {
    bench.collect_ppo();
    const t = time(() => bench.update_ppo());
    ppo.push([1e6 * t.wall / t.out, 1e6 * t.cpu / t.out]);
  }
  const dqn = [];
  for (let i = 0; i < 5; i++) {
    const t = time(() => bench.dqn_steps(dqnSteps));
    dqn.push([1e6 * t.wall / dqnSteps, 1e6 * t.cpu / dqnSteps]);
  }
  for (const [name, runs] of [['ppo-minibatch-64x64', ppo], ['ddqn-step-64x64', dqn]]) {
    console.log(JSON.stringify({ update: name, engine: 'wasm', median_us: median(runs.map((r) => r[0])),
      median_cpu_us: median(runs.map((r) => r[1])), runs_us: runs }));
  }
} else if (mode === 'learn') {
  const [agentName, seed, configJson, maxSteps, evalEvery = '50000'] = rest;
  const config = JSON.parse(configJson);
  const agent = new lunar.Agent(agentName, { ...config, total_steps: Number(maxSteps) }, undefined, Number(seed));
  let [trainWall, trainCpu, evalWall] = [0, 0, 0];
  let result = null;
  let lastEval = null;
  for (;;) {
    const t = time(() => agent.train_for(Number(evalEvery)));
    trainWall += t.wall;
    trainCpu += t.cpu;
    const progress = t.out;
    const e = time(() => agent.evaluate(1000000, 100, true));
    evalWall += e.wall;
    lastEval = e.out.mean;
    console.error(`wasm ${agentName}: ${progress.env_steps} steps, train ${trainWall.toFixed(1)}s (cpu ${trainCpu.toFixed(1)}s), eval mean ${e.out.mean.toFixed(1)} (${(100 * e.out.solved_share).toFixed(0)}% >= 200)`);
    if (e.out.mean >= 200) {
      result = { steps: progress.env_steps, mean: e.out.mean };
      break;
    }
    if (progress.finished) break;
  }
  console.log(JSON.stringify({ learning: agentName, engine: 'wasm', seed: Number(seed), target: 200,
    reached_at_env_steps: result?.steps ?? null, train_wall_s: result ? trainWall : null,
    train_cpu_s: result ? trainCpu : null, reached_mean: result?.mean ?? null, eval_wall_s: evalWall,
    last_eval_mean: lastEval }));
} else if (mode === 'step') {
  const [agentName = 'ddqn', presetNames = 'rl-zoo,fast', stepsArg = '1000', repeatsArg = '3'] = rest;
  const steps = Number(stepsArg);
  const repeats = Number(repeatsArg);
  const entry = lunar.Agent.registry().agents.find((a) => a.name === agentName);
  if (!entry || !(entry.presets || []).length) {
    console.error(`step: \`${agentName}\` is not an agent with presets (dqn, ddqn)`);
    process.exit(2);
  }
  for (const presetName of presetNames.split(',')) {
    const preset = entry.presets.find((p) => p.name === presetName);
    if (!preset) {
      console.error(`step: ${agentName} has no preset \`${presetName}\` (it has ${entry.presets.map((p) => p.name).join(', ')})`);
      process.exit(2);
    }
    // As `lunar bench dqn`: learning from the 2,001st step on, ε at its floor (a budget so large
    // that no schedule moves while timed).
    const config = { ...preset.config, learning_starts: 2000, total_steps: 1e9, exploration_fraction: 1e-6 };
    const agent = new lunar.Agent(agentName, config, undefined, 0);
    agent.train_for(2000);
    const runs = [];
    for (let i = 0; i < repeats; i++) {
      const t = time(() => agent.train_for(steps));
      if (t.out.done !== 2000 + (i + 1) * steps) throw new Error(`train_for(${steps}) stopped at ${t.out.done}`);
      runs.push([1e6 * t.wall / steps, 1e6 * t.cpu / steps]);
    }
    agent.free();
    console.log(JSON.stringify({ bench: 'dqn', engine: 'wasm', agent: agentName, preset: presetName, steps,
      median_us_per_env_step: median(runs.map((r) => r[0])), median_cpu_us_per_env_step: median(runs.map((r) => r[1])), runs_us: runs }));
  }
} else {
  console.error('usage: wasm_learning.mjs PKG_DIR update|learn|step ...');
  process.exit(2);
}
