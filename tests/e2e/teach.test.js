// The person as the expert: slow motion, taking over a flying policy, the demonstrations a run
// learns from, HG-DAgger rounds in a worker and the clone-vs-you table.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { sharedPage, screenshot, sleep, clearMessages, flyWithKeys } from './harness.js';

const shared = sharedPage();


const flightState = (page) => page.evaluate(() => {
  const f = window.lunarLab.flight;
  return { steps: f.stepsDone, len: f.len, actor: document.getElementById('who').dataset.actor, who: document.getElementById('who').textContent, outcome: f.outcome };
});

// Steps the page takes per wall-clock second at `speed`, with a policy that hovers (the
// heuristic's steering, the main engine whenever it falls) so that no episode ends, and no pause
// between episodes comes, inside the window.
async function stepsPerSecond(page, speed, seconds) {
  await page.evaluate(() => {
    const { flight } = window.lunarLab;
    const hover = (obs) => {
      const steer = flight.env.heuristic(obs).Discrete;
      return { Discrete: steer === 1 || steer === 3 ? steer : obs[3] < 0 ? 2 : 0 };
    };
    flight.setPilot({ kind: 'policy', source: 'agent:hover', policy: { act: hover } });
  });
  await page.selectOption('#speed', String(speed));
  await sleep(300);
  const a = await page.evaluate(() => [window.lunarLab.flight.stepsDone, performance.now()]);
  await sleep(seconds * 1000);
  const b = await page.evaluate(() => [window.lunarLab.flight.stepsDone, performance.now(), window.lunarLab.flight.outcome]);
  assert.equal(b[2], null, 'the hovering flight was still going');
  return ((b[0] - a[0]) * 1000) / (b[1] - a[1]);
}

// One human flight on `seed` at `speed`, flown by the page's own frame loop, returning every
// observation and the return. The keyboard hook `scriptedInput` stands in for the keys here, and
// only here: the test compares two flights step for step at two paces of the real-time loop, so
// every action must land on the same step at 1x and at 0.25x, and a key pressed by the wall clock
// lands a step early or late whenever the machine is busy. (Stepping the flight by hand, as the
// take-over tests do, would leave the frame loop's pacing, which is what this test checks, out.)
// No take-over: the pilot is the person from the first step.
async function scriptedHumanFlight(page, seed, speed) {
  return page.evaluate(({ seed, speed }) => new Promise((resolve) => {
    const { flight } = window.lunarLab;
    flight.autoNextSeed = false;
    flight.paused = false;
    flight.setPilot({ kind: 'human', source: 'human' });
    flight.setSpeed(speed);
    document.getElementById('speed').value = String(speed);
    let i = 0;
    const trace = [];
    flight.scriptedInput = () => ({ Discrete: [2, 0, 0, 1, 0, 3, 0, 0][i++ % 8] });
    const onStep = flight.onStep;
    flight.onStep = (step, f) => { trace.push(...step.obs); onStep(step, f); };
    const onEpisode = flight.onEpisode;
    flight.onEpisode = (episode, pilot) => {
      flight.onEpisode = onEpisode;
      flight.onStep = onStep;
      flight.scriptedInput = null;
      flight.paused = true;
      onEpisode(episode, pilot);
      resolve({ ret: episode.ret, len: episode.len, outcome: episode.outcome, speed: episode.speed, trace });
    };
    flight.reset(seed);
    flight.press('up', true);    // a human flight starts on the first key press
    flight.press('up', false);
  }), { seed, speed });
}

const KEY_OF_ACTION = { 1: 'ArrowLeft', 2: 'ArrowUp', 3: 'ArrowRight' };

// One human flight on `seed` flown with real keys, a step at a time: at every step the key held
// is the heuristic's action from the state on screen (a person who flies well), none for its
// "do nothing".
async function heuristicFlightByKeys(page, seed) {
  await page.evaluate((seed) => {
    const { flight } = window.lunarLab;
    flight.paused = true;
    flight.autoNextSeed = false;
    flight.setPilot({ kind: 'human', source: 'human' });
    flight.reset(seed);
    if (document.activeElement) document.activeElement.blur();
  }, seed);
  // A human flight starts on the first key press; the flight is paused, so no step has it.
  await page.keyboard.press('ArrowUp');
  assert.equal(await page.evaluate(() => window.lunarLab.flight.waiting), false, 'the key started the flight');
  await flyWithKeys(page, (flight, keyOf) => {
    if (flight.outcome) return { stop: true };
    const action = flight.env.heuristic(Float32Array.from(flight.obs)).Discrete;
    return { keys: keyOf[action] ? [keyOf[action]] : [] };
  }, KEY_OF_ACTION);
  // The same flight computed by the module alone, the heuristic's action at every step: the keyed
  // flight equals it only if every key landed on its step.
  return page.evaluate((seed) => {
    const { flight, wasm } = window.lunarLab;
    const env = new wasm.Env(flight.envConfig);
    try {
      let obs = env.reset(seed);
      let ret = 0;
      let len = 0;
      for (let step = null; !(step?.terminated || step?.truncated); len++) {
        step = env.step(env.heuristic(obs));
        ret += step.reward;
        obs = step.obs;
      }
      return { outcome: flight.outcome, len: flight.len, ret: flight.ret, heuristic: { ret, len } };
    } finally {
      env.free();
    }
  }, seed);
}

// A clean start for a test: you at the controls (a human flight waits for a key, so nothing is
// recorded meanwhile), no script, 1x, the env kind asked for and an empty demonstrations set.
async function prepare(page, { continuous = false } = {}) {
  await page.selectOption('#pilot', 'human');
  await page.selectOption('#speed', '1');
  await page.evaluate((continuous) => {
    const { flight, demoPanel, wasm } = window.lunarLab;
    flight.paused = false;
    flight.scriptedInput = null;
    flight.autoNextSeed = true;
    if (flight.continuous !== continuous) {
      document.getElementById('continuous').checked = continuous;
      document.getElementById('apply-env').click();
    }
    demoPanel.replace(new wasm.Demos(continuous));
  }, continuous);
}

const resume = (page) => page.evaluate(() => { const f = window.lunarLab.flight; f.paused = false; f.autoNextSeed = true; });

test('slow motion: 0.25x takes a quarter of the steps per second, and the flight is the same step for step', async () => {
  const { page, errors } = shared.session;
  // The page warms its training code in a worker for a few seconds after load; measured during
  // that, the pace says more about the CPUs than about the page.
  await page.waitForFunction(() => document.body.dataset.warm !== 'warming', null, { timeout: 60000 });
  const full = await stepsPerSecond(page, 1, 3);
  const quarter = await stepsPerSecond(page, 0.25, 4);
  const fast = await stepsPerSecond(page, 4, 2);
  console.log(`# steps per wall second: 1x ${full.toFixed(1)}, 0.25x ${quarter.toFixed(1)}, 4x ${fast.toFixed(1)}`);
  assert.ok(full > 40 && full < 55, `1x flies ${full.toFixed(1)} steps/s`);
  assert.ok(Math.abs(quarter / full - 0.25) < 0.04, `0.25x flies ${quarter.toFixed(1)} steps/s against ${full.toFixed(1)} at 1x`);
  assert.ok(fast / full > 3.5, `4x flies ${fast.toFixed(1)} steps/s`);
  await screenshot(page, 'teach-slow-motion');

  await prepare(page);
  const normal = await scriptedHumanFlight(page, 11, 1);
  const slow = await scriptedHumanFlight(page, 11, 0.25);
  assert.ok(normal.len > 20, `the scripted flight lasted ${normal.len} steps`);
  assert.equal(slow.len, normal.len);
  assert.equal(slow.ret, normal.ret);
  assert.deepEqual(slow.trace, normal.trace, 'every observation of the slow flight equals the real-time one');
  // The speed is kept with the demonstration and shown in the list.
  const rows = await page.evaluate(() => window.lunarLab.demoPanel.demos.summaries());
  assert.deepEqual(rows.map((r) => r.speed), [1, 0.25]);
  assert.match(await page.textContent('#demo-list li[data-index="1"] .what'), /0\.25×/);
  assert.doesNotMatch(await page.textContent('#demo-list li[data-index="0"] .what'), /×/);
  const options = await page.evaluate(() => [...document.getElementById('speed').options].map((o) => [o.value, o.disabled]));
  assert.deepEqual(options, [['0.25', false], ['0.5', false], ['1', false], ['2', true], ['4', true]], 'a human pilot flies at 1x at most');
  assert.deepEqual(errors, []);
  await resume(page);
});

test('take-over: a key hands the heuristic\'s flight to the person, the HUD says so, control comes back', async () => {
  const { page, errors } = shared.session;
  await prepare(page);
  await page.selectOption('#pilot', 'heuristic');
  await page.evaluate(() => { window.lunarLab.flight.autoNextSeed = false; window.lunarLab.flight.reset(5); });
  await page.waitForFunction(() => window.lunarLab.flight.len > 10);
  let s = await flightState(page);
  assert.equal(s.actor, 'expert');
  assert.match(s.who, /HEURISTIC flying/);

  // The main engine for 40 steps: high enough to coast through the second before the hand-back.
  await page.keyboard.down('ArrowUp');
  await page.waitForFunction(() => document.getElementById('who').dataset.actor === 'human');
  const takenAt = await page.evaluate(() => window.lunarLab.flight.len);
  // The person flies at 1x at most, whatever the speed chosen for watching.
  await page.selectOption('#speed', '4');
  assert.equal(await page.evaluate(() => window.lunarLab.flight.effectiveSpeed), 1);
  await page.waitForFunction((n) => window.lunarLab.flight.len >= n + 40, takenAt);
  await page.keyboard.up('ArrowUp');
  await page.waitForFunction(() => /returns to heuristic in 0\.[0-9] s/.test(document.getElementById('who').textContent));
  s = await flightState(page);
  await screenshot(page, 'teach-takeover-countdown');
  assert.equal(s.actor, 'human');
  // The long take-over banner sits beside the HUD, not over its figures.
  const [who, hud] = await page.evaluate(() => ['who', 'hud'].map((id) => {
    const r = document.getElementById(id).getBoundingClientRect();
    return { left: r.left, right: r.right, top: r.top, bottom: r.bottom };
  }));
  const overlap = who.left < hud.right && hud.left < who.right && who.top < hud.bottom && hud.top < who.bottom;
  assert.ok(!overlap, `the banner ${JSON.stringify(who)} covers the HUD ${JSON.stringify(hud)}`);
  // About one second of flight without input gives the controls back, and the watching speed.
  await page.waitForFunction(() => document.getElementById('who').dataset.actor === 'expert', null, { timeout: 5000 });
  const back = await page.evaluate(() => ({ len: window.lunarLab.flight.len, outcome: window.lunarLab.flight.outcome, speed: window.lunarLab.flight.effectiveSpeed }));
  assert.equal(back.outcome, null, 'the flight was still going when control came back');
  assert.equal(back.speed, 4);
  await page.waitForFunction(() => window.lunarLab.flight.outcome, null, { timeout: 30000 });
  let rows = await page.evaluate(() => window.lunarLab.demoPanel.demos.summaries());
  assert.equal(rows.length, 1, 'the flight with a take-over is a demonstration');
  let r = rows[0];
  console.log(`# take-over flight: ${r.len} steps, human ${r.human_steps}, expert ${r.expert_steps}, ${r.interventions} take-over (taken at step ${takenAt}, back at ${back.len})`);
  assert.equal(r.source, 'heuristic');
  assert.equal(r.interventions, 1);
  assert.equal(r.human_steps + r.expert_steps, r.len);
  // Held 40 steps, then 50 steps without input before the hand-back.
  assert.ok(r.human_steps >= 40 + 49 && r.human_steps < r.len, `human steps ${r.human_steps} of ${r.len}`);
  assert.ok(back.len - takenAt >= 40 + 49, `control came back after ${back.len - takenAt} steps`);
  assert.match(await page.textContent('#demo-list li[data-index="0"] .what'), /heuristic · seed 5 · \d+ steps · you \d+ steps in 1 take-over$/);
  await screenshot(page, 'teach-takeover-recorded');

  // The next flight (the same seed): a take-over that Space ends at once.
  await page.selectOption('#speed', '1');
  await page.waitForFunction(() => !window.lunarLab.flight.outcome && window.lunarLab.flight.len > 10, null, { timeout: 10000 });
  await page.keyboard.down('ArrowLeft');
  await page.waitForFunction(() => document.getElementById('who').dataset.actor === 'human');
  await page.keyboard.up('ArrowLeft');
  await page.keyboard.press('Space');
  await page.waitForFunction(() => document.getElementById('who').dataset.actor === 'expert');
  await page.waitForFunction(() => window.lunarLab.demoPanel.demos.len() === 2, null, { timeout: 30000 });
  rows = await page.evaluate(() => window.lunarLab.demoPanel.demos.summaries());
  r = rows[1];
  console.log(`# Space: ${r.len} steps, human ${r.human_steps}, ${r.interventions} take-over`);
  assert.equal(r.interventions, 1);
  assert.ok(r.human_steps >= 1 && r.human_steps < 20, `Space handed back after ${r.human_steps} steps`);
  assert.deepEqual(errors, []);
  await resume(page);
});

test('take-over does nothing while paused or after the episode ended; a policy\'s own flights are not kept', async () => {
  const { page, errors } = shared.session;
  await prepare(page);
  await page.click('#pretrained button[data-agent="ppo"]');
  await page.waitForFunction(() => window.lunarLab.flight.pilot.kind === 'policy', null, { timeout: 30000 });
  await page.waitForFunction(() => window.lunarLab.flight.len > 5);
  assert.match((await flightState(page)).who, /AGENT flying/);

  await page.click('#pause');
  const paused = await flightState(page);
  await page.keyboard.down('ArrowRight');
  await sleep(400);
  let s = await flightState(page);
  assert.equal(s.steps, paused.steps, 'no step while paused');
  assert.equal(s.actor, 'policy', 'a key while paused does not take over');
  await page.keyboard.up('ArrowRight');
  await page.click('#pause');

  await page.waitForFunction(() => window.lunarLab.flight.outcome, null, { timeout: 60000 });
  await page.keyboard.down('ArrowUp');
  await sleep(300);
  s = await flightState(page);
  assert.equal(s.actor, 'policy', 'a key after the end does not take over the finished flight');
  // Held over into the next flight, the same key does not take that one either: a fresh press does.
  await page.waitForFunction(() => !window.lunarLab.flight.outcome && window.lunarLab.flight.len > 10, null, { timeout: 10000 });
  assert.equal((await flightState(page)).actor, 'policy');
  await page.keyboard.up('ArrowUp');
  assert.equal(await page.evaluate(() => window.lunarLab.demoPanel.demos.len()), 0, 'the policy\'s own flight is no demonstration');

  // A touch thruster button takes over like a key.
  const up = page.locator('.thruster[data-key="up"]');
  await up.dispatchEvent('pointerdown');
  await page.waitForFunction(() => document.getElementById('who').dataset.actor === 'human');
  await up.dispatchEvent('pointerup');
  await page.keyboard.press('Space');
  await page.waitForFunction(() => document.getElementById('who').dataset.actor === 'policy');
  await page.waitForFunction(() => window.lunarLab.demoPanel.demos.len() === 1, null, { timeout: 60000 });
  const [row] = await page.evaluate(() => window.lunarLab.demoPanel.demos.summaries());
  assert.equal(row.source, 'agent:ppo');
  assert.equal(row.interventions, 1);
  assert.equal(row.human_steps + row.policy_steps, row.len);
  assert.deepEqual(errors, []);
});

test('continuous mode: the throttle keys take over the same way', async () => {
  const { page, errors } = shared.session;
  await prepare(page, { continuous: true });
  await page.selectOption('#pilot', 'heuristic');
  await page.evaluate(() => { window.lunarLab.flight.autoNextSeed = false; window.lunarLab.flight.reset(3); });
  await page.waitForFunction(() => window.lunarLab.flight.len > 5);
  await page.keyboard.down('KeyW');
  await page.waitForFunction(() => document.getElementById('who').dataset.actor === 'human');
  const vy0 = await page.evaluate(() => [window.lunarLab.flight.obs[3], window.lunarLab.flight.len]);
  await page.waitForFunction((n) => window.lunarLab.flight.len >= n + 25, vy0[1]);
  const vy1 = await page.evaluate(() => window.lunarLab.flight.obs[3]);
  await page.keyboard.up('KeyW');
  assert.ok(vy1 > vy0[0] + 0.1, `full throttle while taken over: vy ${vy0[0].toFixed(3)} -> ${vy1.toFixed(3)}`);
  await page.waitForFunction(() => document.getElementById('who').dataset.actor === 'expert', null, { timeout: 5000 });
  await page.waitForFunction(() => window.lunarLab.flight.outcome, null, { timeout: 60000 });
  await page.evaluate(() => { window.lunarLab.flight.paused = true; });
  const rows = await page.evaluate(() => window.lunarLab.demoPanel.demos.summaries());
  const last = rows[rows.length - 1];
  assert.equal(last.interventions, 1);
  assert.ok(last.human_steps >= 25 + 49, `human steps ${last.human_steps}`);
  await screenshot(page, 'teach-continuous-takeover');
  await prepare(page);
  assert.deepEqual(errors, []);
  await resume(page);
});

test('curation: excluding flights and the filter change what the next run trains on', async () => {
  const { page, errors } = shared.session;
  await prepare(page);
  await page.click('#record-heuristic');
  await page.waitForFunction(() => window.lunarLab.demoPanel.demos.len() === 10);
  const line = () => page.evaluate(() => { const b = document.getElementById('demo-selection'); return { text: b.textContent, flights: Number(b.dataset.flights), steps: Number(b.dataset.steps) }; });
  const all = await line();
  assert.equal(all.flights, 10);
  assert.match(all.text, /uses 10 flights, \d+ steps/);

  for (const i of [0, 3, 7]) await page.uncheck(`#demo-list li[data-index="${i}"] input.use`);
  const seven = await line();
  assert.equal(seven.flights, 7);
  assert.ok(seven.steps < all.steps, `steps ${all.steps} -> ${seven.steps}`);
  await screenshot(page, 'teach-curation');

  const startBc = async () => {
    await page.selectOption('#agent-kind', 'bc');
    await page.evaluate(() => { document.getElementById('hparams-box').open = true; });
    await page.fill('#hparams .field[data-name="max_epochs"] input', '3');
    const id = await page.evaluate(() => window.lunarLab.trainer.nextId);
    await page.click('#start');
    await page.waitForSelector(`.run[data-run="${id}"]`);
    return page.evaluate((i) => { const c = document.querySelector(`.run[data-run="${i}"]`); return { id: i, flights: Number(c.dataset.flights), steps: Number(c.dataset.steps), stats: c.querySelector('.stats').textContent }; }, id);
  };
  const first = await startBc();
  assert.equal(first.flights, 7);
  assert.equal(first.steps, seven.steps);

  // Only landings with a return of at least 200.
  await page.check('#filter-landed');
  await page.fill('#filter-min-return', '200');
  const good = await line();
  const rows = await page.evaluate(() => window.lunarLab.demoPanel.demos.summaries());
  const expected = rows.filter((r) => r.included && r.outcome === 'Landed' && r.ret >= 200);
  assert.equal(good.flights, expected.length);
  const second = await startBc();
  assert.equal(second.flights, expected.length);
  assert.equal(second.steps, good.steps);
  console.log(`# curation: 10 flights ${all.steps} steps; 7 included ${seven.steps}; landed and >= 200: ${good.flights} flights ${good.steps} steps`);

  // Nothing selected: the run does not start, and says why.
  await page.fill('#filter-min-return', '100000');
  await clearMessages(page);
  const none = await page.evaluate(() => window.lunarLab.trainer.nextId);
  await page.click('#start');
  await page.waitForSelector('.message.error');
  assert.match(await page.textContent('.message.error'), /filter/);
  assert.equal(await page.evaluate(() => window.lunarLab.trainer.nextId), none);
  await page.uncheck('#filter-landed');
  await page.fill('#filter-min-return', '');
  await clearMessages(page);
  for (const id of [first.id, second.id]) await page.evaluate((i) => window.lunarLab.trainer.runs.get(i).remove(), id);
  assert.deepEqual(errors, []);
});

test('your clone vs you: a BC run on your flights flies their seeds, returns side by side', async () => {
  const { page, errors } = shared.session;
  await prepare(page);
  // "You" fly as the heuristic would, with real keys, at 1x, on three seeds.
  const seeds = [21, 22, 23];
  for (const seed of seeds) {
    const flown = await heuristicFlightByKeys(page, seed);
    assert.ok(flown.outcome && flown.len > 20, `your flight on seed ${seed}: ${JSON.stringify(flown)}`);
    assert.deepEqual({ ret: flown.ret, len: flown.len }, flown.heuristic, `the keys flew the heuristic's flight on seed ${seed}`);
  }
  const mine = await page.evaluate(() => window.lunarLab.demoPanel.demos.summaries());
  assert.deepEqual(mine.map((r) => [r.source, r.seed]), seeds.map((s) => ['human', s]));
  await page.selectOption('#agent-kind', 'bc');
  await page.evaluate(() => { document.getElementById('hparams-box').open = true; });
  await page.fill('#hparams .field[data-name="max_epochs"] input', '20');
  const id = await page.evaluate(() => window.lunarLab.trainer.nextId);
  await page.click('#start');
  await page.waitForFunction((i) => window.lunarLab.trainer.runs.get(i)?.state === 'finished', id, { timeout: 120000 });
  await page.waitForFunction((i) => document.querySelector(`.run[data-run="${i}"] .clone`).dataset.state === 'done', id, { timeout: 60000 });
  const table = await page.evaluate((i) => [...document.querySelectorAll(`.run[data-run="${i}"] .clone-table tbody tr`)]
    .map((tr) => ({ seed: Number(tr.dataset.seed), you: Number(tr.dataset.you), clone: Number(tr.dataset.clone) })), id);
  console.log(`# clone vs you: ${table.map((r) => `seed ${r.seed}: you ${r.you.toFixed(1)}, clone ${r.clone.toFixed(1)}`).join('; ')}`);
  assert.deepEqual(table.map((r) => r.seed), seeds);
  table.forEach((r, i) => assert.equal(r.you, mine[i].ret));
  assert.ok(table.every((r) => Number.isFinite(r.clone)));
  await page.locator(`.run[data-run="${id}"]`).scrollIntoViewIfNeeded();
  await screenshot(page, 'teach-clone-vs-you');
  assert.deepEqual(errors, []);
  await resume(page);
});

// Landings and mean return of a checkpoint over `seeds`, flown greedily in a worker.
const landings = (page, weights, seeds) => page.evaluate(async ({ weights, seeds }) => {
  const { flySeeds } = await import('./clone.js');
  const episodes = await flySeeds(window.lunarLab.trainer.module, Uint8Array.from(weights), undefined, seeds);
  return { landed: episodes.filter((e) => e.landed).length, mean: episodes.reduce((a, e) => a + e.ret, 0) / episodes.length };
}, { weights, seeds });

test('HG-DAgger: five flights with take-overs by keys, each a round in the worker, and the policy lands more often', async () => {
  const { page, errors } = shared.session;
  await prepare(page);
  // The BC start: one heuristic flight, too little to land reliably.
  await page.evaluate(() => {
    const { demoPanel, flight } = window.lunarLab;
    demoPanel.demos.record_heuristic(flight.envConfig, 1, 500);
    demoPanel.changed();
  });
  await page.selectOption('#agent-kind', 'dagger');
  await page.evaluate(() => { document.getElementById('hparams-box').open = true; });
  // A choice from the registry: a select, not a text field.
  await page.selectOption('#hparams .field[data-name="expert"] select', 'human');
  const id = await page.evaluate(() => window.lunarLab.trainer.nextId);
  await page.click('#start');
  await page.waitForFunction((i) => window.lunarLab.trainer.runs.get(i)?.state === 'finished', id, { timeout: 120000 });
  const seeds = Array.from({ length: 20 }, (_, i) => 2000000 + i);
  const weights0 = await page.evaluate((i) => Array.from(window.lunarLab.trainer.runs.get(i).checkpoint), id);
  const before = await landings(page, weights0, seeds);

  // "The person" takes over with real keys when the policy gets into trouble: tilted, drifting
  // off the pad, or falling fast near the ground. Taken over, they hold the key of the
  // heuristic's action from the state on screen, and hand back with Space once calm. The flight
  // goes a step at a time (flyWithKeys), so every key lands on its step; the policy flies on
  // until five flights with take-overs have been learnt from.
  await page.click(`.run[data-run="${id}"] [data-act="fly"]`);
  await page.waitForFunction((i) => document.getElementById('pilot').value === `run:${i}`, id);
  await page.evaluate(() => { window.lunarLab.flight.autoNextSeed = true; });
  // What each round adds to the run's aggregate, as its worker reports it.
  await page.evaluate(async (i) => {
    const { FromWorker } = await import('./protocol.js');
    const run = window.lunarLab.trainer.runs.get(i);
    const onMessage = run.onMessage.bind(run);
    window.aggregatedByRound = [];
    run.onMessage = (msg) => { if (msg.type === FromWorker.AGGREGATED) window.aggregatedByRound.push(msg.added); onMessage(msg); };
  }, id);
  const keyed = await flyWithKeys(page, (flight, { id, keyOf }) => {
    if (window.lunarLab.trainer.runs.get(id).rounds >= 5) return { stop: true };
    if (flight.outcome) return { keys: [] };
    const [x, y, , vy, angle] = flight.obs;
    const trouble = Math.abs(angle) > 0.25 || Math.abs(x) > 0.35 || (y < 0.6 && vy < -0.3);
    const calm = Math.abs(angle) < 0.1 && Math.abs(x) < 0.2 && vy > -0.2;
    if (flight.takenOver && calm) return { keys: [], space: true };
    if (!trouble && !flight.takenOver) return { keys: [] };
    // The heuristic's "do nothing" is no key: a take-over waits for its first engine.
    const action = flight.env.heuristic(Float32Array.from(flight.obs)).Discrete;
    return { keys: keyOf[action] ? [keyOf[action]] : [] };
  }, { id, keyOf: KEY_OF_ACTION }, { maxTicks: 40000 });
  console.log(`# HG-DAgger: ${keyed.ticks} steps flown with keys, ${keyed.spaces} hand-backs with Space`);
  assert.ok(keyed.spaces >= 1, 'the person handed back with Space');
  await page.waitForFunction((i) => window.lunarLab.trainer.runs.get(i).rounds >= 5, id, { timeout: 30000, polling: 500 });
  await page.waitForFunction((i) => window.lunarLab.trainer.runs.get(i).state === 'finished', id, { timeout: 120000 });
  await screenshot(page, 'teach-dagger-rounds');
  const state = await page.evaluate((i) => { const r = window.lunarLab.trainer.runs.get(i); return { rounds: r.rounds, weights: Array.from(r.checkpoint), stats: document.querySelector(`.run[data-run="${i}"] .stats`).textContent }; }, id);
  const after = await landings(page, state.weights, seeds);
  const flights = await page.evaluate(() => window.lunarLab.demoPanel.demos.summaries().filter((r) => r.source === 'agent:dagger'));
  console.log(`# HG-DAgger: before ${before.landed}/20 landed (mean ${before.mean.toFixed(1)}), after ${state.rounds} rounds ${after.landed}/20 (mean ${after.mean.toFixed(1)}); take-over flights ${flights.length}, human steps ${flights.map((f) => f.human_steps).join(', ')}`);
  assert.match(state.stats, /round \d+/);
  assert.ok(flights.every((f) => f.human_steps > 0 && f.policy_steps > 0));
  // Each round learns exactly the person's steps of its flight: the keys pressed, nothing else.
  assert.deepEqual(await page.evaluate(() => window.aggregatedByRound), flights.map((f) => f.human_steps));
  assert.ok(after.landed > before.landed, `landings ${before.landed}/20 before, ${after.landed}/20 after ${state.rounds} rounds`);
  assert.deepEqual(errors, []);
  await resume(page);
});
