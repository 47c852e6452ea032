// Prints the benchmark table and the ratios of Lunar Lab against Gymnasium measured in the same run.
import { readFileSync } from 'node:fs';

const rows = readFileSync(process.argv[2], 'utf8').split('\n')
  .filter((line) => line.startsWith('{')).map((line) => JSON.parse(line));
const throughput = rows.filter((r) => r.median_steps_per_s !== undefined);
const fmt = (x) => `${(x / 1000).toFixed(1)}k`;
console.log('env steps/s, random actions, one thread (median of runs):');
for (const mode of ['discrete', 'continuous']) {
  const of = (engine) => throughput.find((r) => r.engine === engine && r.mode === mode);
  const gym = of('gymnasium');
  const cells = ['lunar-native', 'lunar-wasm', 'gymnasium'].map((engine) => {
    const r = of(engine);
    if (!r) return `${engine} -`;
    const ratio = gym && engine !== 'gymnasium' ? ` (${(r.median_steps_per_s / gym.median_steps_per_s).toFixed(1)}x gymnasium)` : '';
    return `${engine} ${fmt(r.median_steps_per_s)}${ratio}`;
  });
  console.log(`  ${mode.padEnd(10)} ${cells.join('   ')}`);
}
const updates = rows.filter((r) => r.update !== undefined);
if (updates.length) {
  console.log('\ntime of one update, one thread (median; wall / CPU microseconds):');
  const names = [...new Set(updates.map((r) => r.update))];
  for (const name of names) {
    const cell = (engine) => {
      const r = updates.find((u) => u.update === name && u.engine === engine);
      return r ? `${r.median_us.toFixed(0).padStart(6)} / ${r.median_cpu_us.toFixed(0).padStart(6)}` : '     -          ';
    };
    const n = updates.find((u) => u.update === name && u.engine === 'native');
    const w = updates.find((u) => u.update === name && u.engine === 'wasm');
    const ratio = n && w ? `   wasm/native cpu ${(w.median_cpu_us / n.median_cpu_us).toFixed(2)}x` : '';
    console.log(`  ${name.padEnd(24)} native ${cell('native')}   wasm ${cell('wasm')}${ratio}`);
  }
}
const steps = rows.filter((r) => r.bench === 'dqn' && r.engine === 'wasm');
if (steps.length) {
  console.log('\nDQN env step once learning, wasm (median; wall / CPU microseconds per env step):');
  for (const r of steps) console.log(`  ${`${r.agent} ${r.preset}`.padEnd(24)} ${r.median_us_per_env_step.toFixed(0).padStart(6)} / ${r.median_cpu_us_per_env_step.toFixed(0).padStart(6)}`);
}
const learning = rows.filter((r) => r.learning !== undefined);
if (learning.length) {
  console.log('\nfirst greedy mean >= 200 over 100 episodes (evaluated every 50k steps, Double DQN every 20k; training time excludes evaluation):');
  console.log(`  ${'agent'.padEnd(6)} ${'engine'.padEnd(7)} ${'env steps'.padStart(10)} ${'train wall s'.padStart(13)} ${'train cpu s'.padStart(12)} ${'eval wall s'.padStart(12)}  mean`);
  const f = (x, d = 1) => (x === null || x === undefined ? '-' : Number(x).toFixed(d));
  for (const r of learning) {
    console.log(`  ${r.learning.padEnd(6)} ${r.engine.padEnd(7)} ${String(r.reached_at_env_steps ?? 'not reached').padStart(10)} ${f(r.train_wall_s).padStart(13)} ${f(r.train_cpu_s).padStart(12)} ${f(r.eval_wall_s).padStart(12)}  ${f(r.reached_mean ?? r.last_eval_mean)}`);
  }
}
