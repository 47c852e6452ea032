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
for (const r of rows.filter((r) => r.median_steps_per_s === undefined)) console.log(' ', JSON.stringify(r));
