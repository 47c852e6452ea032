// Training in Web Workers: the form, progress, the live chart, a smooth main thread, flying the
// current policy, and error handling for bad hyperparameters and corrupt weights.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { join } from 'node:path';
import { sharedPage, openPage, screenshot, sleep, cpuMeter, stallProbe, clearMessages, ROOT } from './harness.js';

const shared = sharedPage();


const pct = (share) => (share === null || share === undefined ? '?' : `${Math.round(share * 100)}%`);
const runState = (page, id) => page.getAttribute(`.run[data-run="${id}"]`, 'data-state');

test('a bad hyperparameter is shown next to its field and blocks the start', async () => {
  const { page } = shared.session;
  await page.selectOption('#agent-kind', 'ppo');
  await page.evaluate(() => { document.getElementById('hparams-box').open = true; });
  const lrName = await page.evaluate(() => [...document.querySelectorAll('#hparams .field')]
    .map((f) => f.dataset.name).find((n) => n === 'learning_rate' || n === 'lr'));
  assert.ok(lrName, 'the PPO form has a learning-rate field');
  const field = `#hparams .field[data-name="${lrName}"]`;

  await page.fill(`${field} input`, '-0.001');
  await page.waitForSelector(`${field}.invalid`);
  assert.match(await page.textContent(`${field} .error`), /./);
  assert.equal(await page.isDisabled('#start'), true);

  await page.fill(`${field} input`, 'fast');
  await page.waitForSelector(`${field}.invalid`);
  assert.match(await page.textContent(`${field} .error`), /not a number/);
  await screenshot(page, 'train-bad-hyperparameter');

  await page.click('#hparams-reset');
  await page.waitForFunction(() => !document.querySelector('#hparams .field.invalid'));
  assert.equal(await page.isDisabled('#start'), false);
});

test('PPO trains in a worker: the progress bar and the chart grow while frames keep coming', async (t) => {
  const { page, errors } = shared.session;
  await page.evaluate(() => {
    window.__frames = [];
    const tick = (t) => { window.__frames.push(t); requestAnimationFrame(tick); };
    requestAnimationFrame(tick);
  });
  // The page warms the training code once after load (Trainer.warmUp), so that the browser's
  // optimising compiler does not compete with the first run for the CPUs; a student who starts
  // within those first seconds stops the warm-up and gets the compile in the run instead.
  await page.waitForFunction(() => document.body.dataset.warm !== 'warming', null, { timeout: 60000 });
  assert.equal(await page.evaluate(() => document.body.dataset.warm), 'done', 'the warm-up worker finished');
  // The heuristic flies meanwhile, so the main thread is doing its full job while we watch.
  await page.selectOption('#pilot', 'heuristic');
  await page.selectOption('#agent-kind', 'ppo');
  await page.click('#start');
  await page.waitForFunction(() => document.querySelector('.run[data-run="1"]')?.dataset.state === 'training', null, { timeout: 30000 });
  const meter = cpuMeter(shared.session, shared.server);
  const probe = stallProbe();
  const t0 = await page.evaluate(() => performance.now());
  // The chart takes points as each message arrives; the run card is redrawn at the next animation
  // frame (at most 4x/s), so the first sample waits until both have shown progress.
  await page.waitForFunction(() => window.lunarLab.chart.pointCount() >= 5
    && document.querySelector('.run[data-run="1"] progress').value > 0, null, { timeout: 120000 });
  const first = await page.evaluate(() => ({ points: window.lunarLab.chart.pointCount(), bar: document.querySelector('.run[data-run="1"] progress').value }));
  await sleep(3000);
  const second = await page.evaluate(() => ({ points: window.lunarLab.chart.pointCount(), bar: document.querySelector('.run[data-run="1"] progress').value }));
  const t1 = await page.evaluate(() => performance.now());
  const cpu = meter.stop();
  await sleep(200);   // the probes report a stall when it ends
  probe.stop();
  const gaps = await page.evaluate(([a, b]) => {
    const f = window.__frames.filter((t) => t >= a && t <= b);
    let worst = 0;
    const long = [];
    for (let i = 1; i < f.length; i++) {
      worst = Math.max(worst, f[i] - f[i - 1]);
      if (f[i] - f[i - 1] > 100) long.push([performance.timeOrigin + f[i - 1], performance.timeOrigin + f[i]]);
    }
    return { worst, long, frames: f.length, seconds: (b - a) / 1000 };
  }, [t0, t1]);
  await screenshot(page, 'train-ppo-running');
  assert.ok(second.bar > first.bar && first.bar > 0, `progress ${first.bar} -> ${second.bar}`);
  assert.ok(second.points > first.points, `chart points ${first.points} -> ${second.points}`);
  assert.ok(gaps.frames > gaps.seconds * 10, `${gaps.frames} frames in ${gaps.seconds.toFixed(1)} s`);
  const starvation = cpu && `other processes used ${cpu.foreignCores.toFixed(2)} of ${cpu.cores} cores; the page's main thread ran ${pct(cpu.mainRan)} of the time and waited for a CPU ${pct(cpu.mainWaited)}`;
  const perFrame = cpu && cpu.mainRan !== null ? (cpu.mainRan * cpu.seconds * 1000) / gaps.frames : null;
  console.log(`# frames: worst gap ${gaps.worst.toFixed(1)} ms, ${gaps.frames} frames in ${gaps.seconds.toFixed(1)} s${cpu ? `; ${starvation}` : ''}${perFrame !== null ? `; main-thread CPU ${perFrame.toFixed(1)} ms per frame` : ''}`);
  // What the page itself costs, starved or not: main-thread CPU per frame (it was ~4.5 ms before the
  // HUD, chart and run cards stopped re-laying out the page per message; 2.3-3.8 ms since, on a
  // machine 7x oversubscribed). A guard against gross regressions, whatever the machine.
  if (perFrame !== null) assert.ok(perFrame < 6, `main thread used ${perFrame.toFixed(1)} ms of CPU per frame`);
  // The page's own main-thread work is ~2.5 ms of CPU per frame while PPO trains. What else takes
  // the CPUs in this window: the worker (one core), and for the first ~5 s of the first run V8
  // compiling the hot training code with its optimising tier on background threads
  // (tools/tierup.mjs). On a machine where other processes also take the CPUs (less than 1.75
  // cores left), gaps of 100-700 ms occur in which the main thread got 4-50 ms of CPU
  // (tools/gap-cpu.mjs), also with a worker that only spins: that says nothing about the page, so
  // it is reported, not failed. With the CPUs to itself, every gap should stay within 100 ms once
  // the time the machine itself was frozen (measured by the stall probes) is taken out: on the
  // idle 2-core CI machine, a thread sleeping 1 ms at real-time priority wakes 30-80 ms late about
  // once a second, which alone turns a 17 ms frame interval into a 100-130 ms gap now and then.
  // What was left over once the freezes were taken out (one or two gaps a minute over 100 ms
  // while PPO trained; in this test's window, one run in ten) came from two things the page now
  // avoids, and two minutes of training since showed none: the browser's
  // optimising compiler re-compiling the training code on background threads while the first run
  // starts (now done after load, by Trainer.warmUp), and the display compositor blending two
  // canvases over the page in software (they are opaque now, which halved its CPU).
  // tools/gap-probe.mjs and tools/threads.mjs are the measurements behind this.
  const unexplained = gaps.long.map(([a, b]) => ({ gap: b - a, frozen: probe.frozenWithin(a, b) }));
  const pageGap = Math.max(0, ...unexplained.map((g) => g.gap - g.frozen));
  const gapText = unexplained.map((g) => `${g.gap.toFixed(0)} ms (machine frozen ${g.frozen.toFixed(0)} ms of it)`).join(', ');
  console.log(`# gaps over 100 ms: ${gapText || 'none'}; ${probe.stalls.length} stalls seen by ${probe.mode}`);
  // A subtest of its own, so that on a starved machine the summary counts it as skipped, with the
  // reason, instead of the whole test passing as if the gaps had been judged.
  await t.test('no frame gap the machine does not explain', (judged) => {
    if (cpu && cpu.starved) {
      judged.skip(`the machine was busy (${starvation}); longest gap ${gaps.worst.toFixed(1)} ms not judged`);
      return;
    }
    assert.ok(pageGap <= 100, `a gap between animation frames the machine does not explain: ${gapText}${cpu ? ` (${starvation})` : ''}`);
  });
  assert.match(await page.textContent('.run[data-run="1"] .stats'), /\/s/);
  assert.deepEqual(errors, []);
});

test('a run started while the page warms up its training code stops the warm-up and trains', async () => {
  const fresh = await openPage(shared.server);
  try {
    const { page, errors } = fresh;
    assert.equal(await page.evaluate(() => document.body.dataset.warm), 'warming');
    await page.selectOption('#agent-kind', 'ppo');
    await page.click('#start');
    await page.waitForFunction(() => document.body.dataset.warm === 'skipped');
    await page.waitForFunction(() => (window.lunarLab.trainer.runs.get(1)?.progress?.done ?? 0) > 0, null, { timeout: 60000 });
    assert.equal(await page.evaluate(() => window.lunarLab.trainer.warmWorker), null);
    assert.deepEqual(errors, []);
  } finally {
    await fresh.close();
  }
});

test('the current policy flies on the canvas, and a corrupt weights upload leaves it flying', async () => {
  const { page, errors } = shared.session;
  await page.click('.run[data-run="1"] [data-act="fly"]');
  await page.waitForFunction(() => window.lunarLab.flight.pilot.kind === 'policy', null, { timeout: 30000 });
  assert.equal(await page.inputValue('#pilot'), 'run:1');
  await page.check('#show-insight');
  const s0 = await page.evaluate(() => window.lunarLab.flight.stepsDone);
  await page.waitForFunction((s) => window.lunarLab.flight.stepsDone > s + 25, s0);
  await page.waitForSelector('#insight:not([hidden]) .bar');
  await screenshot(page, 'train-fly-policy-insight');

  await clearMessages(page);
  await page.setInputFiles('.run[data-run="1"] input[data-act="upload"]', {
    name: 'corrupt.safetensors', mimeType: 'application/octet-stream', buffer: Buffer.from([1, 2, 3, 4, 5, 6, 7, 8, 9]),
  });
  await page.waitForSelector('.message.error');
  assert.match(await page.textContent('.message.error'), /corrupt\.safetensors/);
  const s1 = await page.evaluate(() => window.lunarLab.flight.stepsDone);
  await page.waitForFunction((s) => window.lunarLab.flight.stepsDone > s + 25, s1);
  assert.equal(await page.evaluate(() => window.lunarLab.flight.pilot.kind), 'policy');
  assert.notEqual(await runState(page, 1), 'crashed');
  await screenshot(page, 'train-corrupt-weights');
  assert.deepEqual(errors, []);
  await clearMessages(page);
});

test('trained weights download as safetensors and upload back; another agent\'s weights are refused', async () => {
  const { page, errors } = shared.session;
  // Paused, once the worker's pause checkpoint is in, the run's weights change only by upload.
  await page.evaluate(() => { window.__checkpoint = window.lunarLab.trainer.runs.get(1).checkpoint; });
  await page.click('.run[data-run="1"] [data-act="pause"]');
  await page.waitForFunction(() => window.lunarLab.trainer.runs.get(1).checkpoint !== window.__checkpoint);
  await sleep(1000);   // a periodic checkpoint may have come first; the pause's own follows within a chunk
  const [download] = await Promise.all([page.waitForEvent('download'), page.click('.run[data-run="1"] [data-act="download"]')]);
  const bytes = readFileSync(await download.path());
  const headerLen = Number(bytes.readBigUInt64LE(0));
  const header = JSON.parse(bytes.subarray(8, 8 + headerLen).toString('utf8'));
  assert.equal(JSON.parse(header.__metadata__.agent), 'ppo');
  assert.ok(header['actor.0.weight'] && header['critic.0.weight'], `tensors: ${Object.keys(header).join(', ')}`);

  await clearMessages(page);
  await page.setInputFiles('.run[data-run="1"] input[data-act="upload"]', { name: 'mine.safetensors', mimeType: 'application/octet-stream', buffer: bytes });
  await page.waitForFunction((n) => window.lunarLab.trainer.runs.get(1).checkpoint?.length === n, bytes.length);
  assert.equal(await page.locator('.message.error').count(), 0);
  const loaded = Buffer.from(await page.evaluate(() => Array.from(window.lunarLab.trainer.runs.get(1).checkpoint)));
  assert.ok(loaded.equals(bytes), 'the run holds the uploaded weights');

  const dqn = readFileSync(join(ROOT, 'pretrained', 'dqn.safetensors'));
  await page.setInputFiles('.run[data-run="1"] input[data-act="upload"]', { name: 'dqn.safetensors', mimeType: 'application/octet-stream', buffer: dqn });
  await page.waitForSelector('.message.error');
  assert.match(await page.textContent('.message.error'), /dqn\.safetensors does not fit PPO #1/);
  const kept = Buffer.from(await page.evaluate(() => Array.from(window.lunarLab.trainer.runs.get(1).checkpoint)));
  assert.ok(kept.equals(bytes), 'the refused upload left the run\'s weights as they were');
  await page.click('.run[data-run="1"] [data-act="pause"]');
  await page.waitForFunction(() => document.querySelector('.run[data-run="1"]').dataset.state === 'training');
  assert.deepEqual(errors, []);
  await clearMessages(page);
});

test('several runs train at once, each with its own curve', async () => {
  const { page, errors } = shared.session;
  await page.selectOption('#agent-kind', 'dqn');
  await page.click('#start');
  await page.waitForFunction(() => document.querySelector('.run[data-run="2"]')?.dataset.state === 'training', null, { timeout: 30000 });
  await page.waitForFunction(() => window.lunarLab.chart.series.get(2).returns.length >= 2, null, { timeout: 120000 });
  const legend = await page.textContent('#chart-legend');
  assert.match(legend, /#1/);
  assert.match(legend, /#2/);
  await screenshot(page, 'train-two-runs');
  for (const id of [1, 2]) await page.click(`.run[data-run="${id}"] [data-act="stop"]`);
  await page.waitForFunction(() => [...document.querySelectorAll('.run')].every((r) => r.dataset.state === 'finished'), null, { timeout: 30000 });
  assert.deepEqual(errors, []);
});

test('BC asks for demonstrations, then learns from recorded heuristic flights and flies', async () => {
  const { page, errors } = shared.session;
  await page.evaluate(() => window.lunarLab.demoPanel.replace(new window.lunarLab.wasm.Demos(false)));
  await clearMessages(page);
  await page.selectOption('#agent-kind', 'bc');
  await page.click('#start');
  await page.waitForSelector('.message.error');
  assert.match(await page.textContent('.message.error'), /demonstrations/);
  await clearMessages(page);

  await page.click('#record-heuristic');
  await page.waitForFunction(() => window.lunarLab.demoPanel.demos.len() === 10);
  const id = await page.evaluate(() => window.lunarLab.trainer.nextId);
  await page.click('#start');
  await page.waitForFunction((i) => window.lunarLab.trainer.runs.get(i)?.state === 'finished', id, { timeout: 120000 });
  const stats = await page.textContent(`.run[data-run="${id}"] .stats`);
  assert.match(stats, /updates/);
  await page.click(`.run[data-run="${id}"] [data-act="fly"]`);
  await page.waitForFunction((i) => window.lunarLab.flight.pilot.kind === 'policy' && document.getElementById('pilot').value === `run:${i}`, id);
  const s0 = await page.evaluate(() => window.lunarLab.flight.stepsDone);
  await page.waitForFunction((s) => window.lunarLab.flight.stepsDone > s + 50, s0);
  await screenshot(page, 'train-bc-flying');
  assert.deepEqual(errors, []);
});

test('GAIL (with the nested PPO settings) and GCSL start and report progress', async () => {
  const { page, errors } = shared.session;
  for (const kind of ['gail', 'gcsl']) {
    await page.selectOption('#agent-kind', kind);
    if (kind === 'gail') assert.ok(await page.$('#hparams .field[data-name="ppo.learning_rate"]'), 'nested PPO settings are in the form');
    const id = await page.evaluate(() => window.lunarLab.trainer.nextId);
    await page.click('#start');
    await page.waitForFunction((i) => (window.lunarLab.trainer.runs.get(i)?.progress?.done ?? 0) > 0, id, { timeout: 120000 });
    await page.click(`.run[data-run="${id}"] [data-act="stop"]`);
    await page.waitForFunction((i) => window.lunarLab.trainer.runs.get(i).state === 'finished', id, { timeout: 60000 });
  }
  await screenshot(page, 'train-imitation-runs');
  assert.deepEqual(errors, []);
});

test('the menu, form and pretrained buttons come from the module\'s agent registry', async () => {
  const { page, errors } = shared.session;
  const seen = await page.evaluate(() => {
    const registry = window.lunarLab.wasm.Agent.registry();
    const menu = [...document.querySelectorAll('#agent-kind option')].map((o) => [o.value, o.textContent]);
    const buttons = [...document.querySelectorAll('#pretrained button')].map((b) => b.dataset.agent);
    return { registry, menu, buttons };
  });
  assert.deepEqual(seen.menu, seen.registry.agents.map((a) => [a.name, a.label]));
  assert.deepEqual(seen.buttons, seen.registry.pretrained.map((p) => p.file));
  for (const agent of seen.registry.agents) {
    await page.selectOption('#agent-kind', agent.name);
    const fields = await page.evaluate(() => [...document.querySelectorAll('#hparams .field')].map((f) => [f.dataset.name, f.querySelector('.doc').textContent, f.querySelector('input, select').title]));
    assert.deepEqual(fields.map((f) => f[0]), agent.params.map((p) => p.name), `${agent.name}: one field per hyperparameter`);
    for (const [name, doc, title] of fields) {
      const p = agent.params.find((q) => q.name === name);
      assert.ok(doc.startsWith(p.doc) && title.startsWith(p.doc), `${agent.name}.${name}: its doc is shown`);
    }
  }
  await page.selectOption('#agent-kind', 'gcsl');
  assert.match(await page.textContent('#hparams .field[data-name="goal_space"]'), /which parts of the state/);
  assert.equal(await page.evaluate(() => document.querySelector('#hparams .field[data-name="goal_space"] select').tagName), 'SELECT');
  assert.deepEqual(errors, []);
});

test('the card shows the periodic greedy evaluation and every metric, the chart draws it, metrics download as CSV', async () => {
  const { page, errors } = shared.session;
  await page.selectOption('#agent-kind', 'dqn');
  await page.evaluate(() => { document.getElementById('hparams-box').open = true; });
  // A short run: an evaluation (5 greedy episodes) every twentieth of 6,000 steps.
  for (const [name, value] of [['total_steps', '6000'], ['learning_starts', '500'], ['hidden', '64, 64'], ['buffer_size', '5000']]) {
    await page.fill(`#hparams .field[data-name="${name}"] input`, value);
  }
  const id = await page.evaluate(() => window.lunarLab.trainer.nextId);
  await page.click('#start');
  // Finished first, so that nothing arrives between reading the card and the download. Its 6,000
  // steps end by themselves (with the page's fast DQN preset within a second or so, before a Stop
  // could be pressed).
  await page.waitForFunction((i) => window.lunarLab.trainer.runs.get(i)?.state === 'finished', id, { timeout: 180000 });
  assert.ok(await page.evaluate((i) => window.lunarLab.trainer.runs.get(i).curve.evals.length >= 3, id), 'at least 3 evaluations on the way');
  // The card is redrawn at most 4x a second: wait until it shows the last evaluation.
  await page.waitForFunction((i) => {
    const run = window.lunarLab.trainer.runs.get(i);
    const el = document.querySelector(`.run[data-run="${i}"]`);
    return run.evaluation && el.querySelector('.eval').textContent.includes(run.evaluation.stats.mean.toFixed(1))
      && /loss/.test(el.querySelector('.metrics').textContent);
  }, id, { timeout: 30000 });
  const card = await page.evaluate((i) => {
    const run = window.lunarLab.trainer.runs.get(i);
    const el = document.querySelector(`.run[data-run="${i}"]`);
    return { eval: el.querySelector('.eval').textContent, metrics: el.querySelector('.metrics').textContent, solved: el.dataset.solved,
      last: run.evaluation, evals: run.curve.evals, drawn: window.lunarLab.chart.series.get(i).evals.length };
  }, id);
  console.log(`# card: ${card.eval} | ${card.metrics}`);
  for (const name of ['loss', 'q_mean', 'grad_norm', 'ε', 'learning_rate', 'steps_per_s']) assert.match(card.metrics, new RegExp(`${name} `), `${name} on the card`);
  assert.equal(card.drawn, card.evals.length, 'every evaluation is on the chart');
  assert.ok(card.evals.every(([at], k) => k === 0 || at > card.evals[k - 1][0]), 'evaluations in step order');
  assert.equal(card.last.stats.episodes, 5);
  assert.match(card.eval, new RegExp(`${card.last.stats.mean.toFixed(1)} ± ${card.last.stats.std.toFixed(1)}`));
  assert.equal(card.solved, String(card.last.stats.mean >= 200), 'solved is judged on the evaluation mean');
  await screenshot(page, 'train-evaluation-band');

  const [download] = await Promise.all([page.waitForEvent('download'), page.click(`.run[data-run="${id}"] [data-act="csv"]`)]);
  const csv = readFileSync(await download.path(), 'utf8').trim().split('\n');
  const header = csv[0].split(',');
  for (const column of ['kind', 'step', 'episode_return', 'eval_mean', 'eval_std', 'loss', 'q_mean', 'ε']) assert.ok(header.includes(column), `CSV column ${column}: ${csv[0]}`);
  const kinds = new Set(csv.slice(1).map((r) => r.split(',')[0]));
  assert.deepEqual([...kinds].sort(), ['episode', 'evaluation', 'update']);
  assert.equal(csv.filter((r) => r.startsWith('evaluation,')).length, card.evals.length);
  assert.deepEqual(errors, []);
});

test('PPO reports CleanRL\'s diagnostics on its card', async () => {
  const { page, errors } = shared.session;
  await page.selectOption('#agent-kind', 'ppo');
  await page.evaluate(() => { document.getElementById('hparams-box').open = true; });
  await page.fill('#hparams .field[data-name="n_steps"] input', '64');
  const id = await page.evaluate(() => window.lunarLab.trainer.nextId);
  await page.click('#start');
  await page.waitForFunction((i) => /explained_variance/.test(document.querySelector(`.run[data-run="${i}"] .metrics`)?.textContent || ''), id, { timeout: 120000 });
  const metrics = await page.textContent(`.run[data-run="${id}"] .metrics`);
  console.log(`# PPO card: ${metrics}`);
  for (const name of ['policy_loss', 'value_loss', 'entropy', 'approx_kl', 'clip_fraction', 'explained_variance', 'steps_per_s']) assert.match(metrics, new RegExp(`${name} `));
  await page.click(`.run[data-run="${id}"] [data-act="stop"]`);
  await page.waitForFunction((i) => window.lunarLab.trainer.runs.get(i).state === 'finished', id, { timeout: 30000 });
  assert.deepEqual(errors, []);
});

test('a long run is drawn through a number of canvas calls bounded by the plot, not by its episodes', async () => {
  const { page, errors } = shared.session;
  const counts = await page.evaluate(() => {
    const chart = window.lunarLab.chart;
    const ctx = chart.ctx;
    const count = (n) => {
      // n returns spread over 1M steps and over the return axis, a loss every 20 episodes.
      const returns = [], losses = [];
      for (let i = 0; i < n; i++) returns.push([(i * 1e6) / n, -200 + 400 * ((i * 7919) % 1000) / 1000]);
      for (let i = 0; i < n / 20; i++) losses.push([(i * 20 * 1e6) / n, 1 + ((i * 31) % 17)]);
      chart.addSeries('bounded', 'bounded', '#ffffff');
      chart.add('bounded', returns, losses);
      const calls = { fillRect: 0, lineTo: 0 };
      const originals = {};
      for (const name of Object.keys(calls)) {
        originals[name] = ctx[name];
        ctx[name] = function (...args) { calls[name]++; return originals[name].apply(this, args); };
      }
      try { chart.draw(); } finally { for (const name of Object.keys(calls)) delete ctx[name]; chart.removeSeries('bounded'); }
      return calls;
    };
    return { small: count(2000), large: count(200000), width: chart.size.cssWidth, height: chart.size.cssHeight };
  });
  // Dots: at most one per pixel of the plot; lines: at most four vertices per pixel column (the
  // mean and the loss line), however many episodes there are.
  const pixels = counts.width * counts.height;
  assert.ok(counts.large.fillRect < pixels / 2, `${counts.large.fillRect} dots drawn for 200,000 returns on a ${counts.width}x${counts.height} chart`);
  assert.ok(counts.large.lineTo < 3 * 4 * counts.width, `${counts.large.lineTo} line vertices for 200,000 returns`);
  assert.ok(counts.small.fillRect >= 1900, `${counts.small.fillRect} dots for 2,000 spread-out returns: each should be drawn`);
  assert.deepEqual(errors, []);
});

// The tensors of a safetensors file, name → bytes, to compare two runs' weights.
function tensors(bytes) {
  const buf = Buffer.from(bytes);
  const headerLen = Number(buf.readBigUInt64LE(0));
  const header = JSON.parse(buf.subarray(8, 8 + headerLen).toString('utf8'));
  const data = buf.subarray(8 + headerLen);
  return Object.fromEntries(Object.entries(header).filter(([name]) => name !== '__metadata__')
    .map(([name, t]) => [name, data.subarray(t.data_offsets[0], t.data_offsets[1])]));
}

test('a PPO run collects its rollout in 2 rollout workers; when one fails the training worker goes on with the same run', async () => {
  // Each run in a page of its own, so both are run 1 with the same seed. Three rollouts of 16
  // landers x 64 steps, in two shards of 8 landers.
  const run = async (crashARolloutWorker) => {
    const fresh = await openPage(shared.server);
    try {
      const { page, errors } = fresh;
      await page.waitForFunction(() => document.body.dataset.warm !== 'warming', null, { timeout: 120000 });
      await page.selectOption('#agent-kind', 'ppo');
      await page.evaluate(() => { document.getElementById('hparams-box').open = true; });
      await page.fill('#hparams .field[data-name="total_steps"] input', '3072');
      await page.fill('#hparams .field[data-name="n_steps"] input', '64');
      await page.fill('#rollout-workers', '2');
      const id = await page.evaluate(() => window.lunarLab.trainer.nextId);
      await page.click('#start');
      // The hook fails a rollout worker at its first piece, before any segment came back.
      if (crashARolloutWorker) await page.evaluate((i) => window.lunarLab.trainer.runs.get(i).worker.postMessage({ type: 'crash-rollout' }), id);
      await page.waitForFunction((i) => window.lunarLab.trainer.runs.get(i)?.state === 'finished', id, { timeout: 180000 });
      const view = await page.evaluate((i) => {
        const r = window.lunarLab.trainer.runs.get(i);
        const error = document.querySelector('.message.error');
        return {
          seed: r.seed, done: r.progress.done, checkpoint: Array.from(r.checkpoint),
          stats: document.querySelector(`.run[data-run="${i}"] .stats`).textContent, error: error && error.textContent,
          metrics: document.querySelector(`.run[data-run="${i}"] .metrics`).textContent,
        };
      }, id);
      await screenshot(page, crashARolloutWorker ? 'train-rollout-worker-failed' : 'train-rollout-workers');
      return { ...view, errors: errors.filter((e) => !/crashed on request/.test(e)) };
    } finally {
      await fresh.close();
    }
  };
  const parallel = await run(false);
  assert.match(parallel.stats, /rollout on 2 workers/);
  assert.equal(parallel.done, 3072);
  assert.equal(parallel.error, null);
  // The card shows the last update's diagnostics, however few messages the run sent.
  assert.match(parallel.metrics, /policy_loss .*value_loss/);
  const fallback = await run(true);
  assert.match(fallback.stats, /rollout collected by the training worker/);
  assert.match(fallback.error || '', /a rollout worker failed \(.*crashed on request\)/);
  assert.equal(fallback.done, 3072);
  assert.equal(fallback.seed, parallel.seed);
  assert.match(fallback.metrics, /policy_loss .*value_loss/);
  // The shards are the agent's: collected elsewhere or here, the run learns the same weights.
  const [a, b] = [tensors(parallel.checkpoint), tensors(fallback.checkpoint)];
  const weights = Object.keys(a).filter((name) => /^(actor|critic)\./.test(name));
  assert.ok(weights.length >= 4, `tensors: ${Object.keys(a).join(', ')}`);
  for (const name of weights) assert.ok(a[name].equals(b[name]), `${name} differs between the two runs`);
  assert.deepEqual([...parallel.errors, ...fallback.errors], []);
});
