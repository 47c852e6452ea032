// The timeline with real key presses: the pretrained PPO crashes, the person scrubs back 60 steps
// with Shift+←, takes over with a thruster key and lands; the demonstrations hold the retry as a
// branch of the crashed flight, and an HG-DAgger round from it learns exactly the person's steps.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { sharedPage, waitUntilReady, screenshot } from './harness.js';

const shared = sharedPage();
const BACK = 60;
const KEY_OF_ACTION = { 1: 'ArrowLeft', 2: 'ArrowUp', 3: 'ArrowRight' };

// In the page, without touching the flight on screen: the first seed from `first` where the
// pretrained PPO (the pilot on screen) crashes after at least 2 * BACK steps, and where the
// heuristic, flying on from BACK steps before the crash, lands without ever coasting (no key
// held) long enough for the controls to go back to the policy. The module flies both.
function findSeed(page, first) {
  return page.evaluate(async ({ first, back }) => {
    const { wasm, flight } = window.lunarLab;
    const { HANDBACK_STEPS } = await import(new URL('play.js', document.baseURI).href);
    const env = new wasm.Env(flight.envConfig);
    const contact = wasm.env_info().obs_is_contact;
    const fly = (seed, actions, then) => {
      let obs = env.reset(seed);
      const taken = [];
      const seen = [];
      let step = null;
      for (let t = 0; t < 1000; t++) {
        const a = t < actions.length ? actions[t] : then(obs);
        seen.push(Array.from(obs));
        step = env.step(a);
        taken.push(a);
        obs = step.obs;
        if (step.terminated || step.truncated) break;
      }
      // Steps without a key while not standing on both legs.
      let coast = 0;
      let longestCoast = 0;
      for (let t = actions.length; t < taken.length; t++) {
        const standing = contact.some((c) => c) && seen[t].every((v, i) => !contact[i] || v > 0.5);
        coast = taken[t].Discrete === 0 && !standing ? coast + 1 : 0;
        longestCoast = Math.max(longestCoast, coast);
      }
      return { outcome: step.outcome, actions: taken, longestCoast };
    };
    try {
      for (let seed = first; seed < first + 200; seed++) {
        const ppo = fly(seed, [], (obs) => flight.pilot.policy.act(Float32Array.from(obs)));
        if (ppo.outcome !== 'Crashed' || ppo.actions.length < 2 * back) continue;
        const k = ppo.actions.length - back;
        const retry = fly(seed, ppo.actions.slice(0, k), (obs) => env.heuristic(Float32Array.from(obs)));
        // A margin of ten steps: a key may reach the page a step late.
        if (retry.outcome === 'Landed' && retry.longestCoast < HANDBACK_STEPS - 10) return { seed, crashAt: ppo.actions.length };
      }
      return null;
    } finally {
      env.free();
    }
  }, { first, back: BACK });
}

test('a crashed PPO flight, scrubbed back 60 steps with keys, taken over and landed, is a branch HG-DAgger learns from', async () => {
  const { page, errors } = shared.session;
  await waitUntilReady(page);
  await page.check('#hold-end');
  await page.click('#pretrained button[data-agent="ppo"]');
  await page.waitForFunction(() => window.lunarLab.flight.pilot.kind === 'policy' && document.getElementById('pilot').value === 'pretrained:ppo', null, { timeout: 60000 });
  await page.evaluate(() => { window.lunarLab.flight.paused = true; });
  const found = await findSeed(page, 0);
  assert.ok(found, 'a seed where the pretrained PPO crashes within 200 seeds');

  // The PPO flight on screen, at 4x, until it crashes (held on the timeline).
  await page.selectOption('#speed', '4');
  await page.evaluate((seed) => {
    const { flight } = window.lunarLab;
    flight.autoNextSeed = false;
    flight.reset(seed);
    flight.paused = false;
  }, found.seed);
  await page.waitForFunction(() => window.lunarLab.flight.finalOutcome !== null, null, { timeout: 60000 });
  const crashed = await page.evaluate(() => ({ outcome: window.lunarLab.flight.finalOutcome, n: window.lunarLab.flight.trace.length }));
  assert.deepEqual(crashed, { outcome: 'Crashed', n: found.crashAt }, 'the flight on screen is the one the module predicted');

  // Scrub back with Shift+← (real key presses): the canvas and HUD show that step's state.
  // Keys go to the page, not to the speed menu that has the focus.
  await page.evaluate(() => document.activeElement && document.activeElement.blur());
  for (let i = 0; i < BACK; i++) await page.keyboard.press('Shift+ArrowLeft');
  const k = found.crashAt - BACK;
  const scrubbed = await page.evaluate(() => {
    const { flight } = window.lunarLab;
    const box = document.getElementById('timeline-box');
    return { position: Number(box.dataset.position), scrub: flight.scrub, hudStep: flight.len, obs: flight.obs, envObs: Array.from(flight.env.seek(flight.scrub)) };
  });
  assert.equal(scrubbed.position, k);
  assert.equal(scrubbed.hudStep, k);
  assert.deepEqual(scrubbed.obs, scrubbed.envObs);
  await screenshot(page, 'timeline-scrubbed', { fullPage: false });

  // Take over with a thruster key and fly the lander down, key by key: at every step the keys
  // held are what the heuristic would do from the state on screen (a careful person). The
  // flight is paused and the test takes one step at a time with the page's own tick, so that
  // each key lands on its step however busy the machine is; the keys are real key presses,
  // read by the page's keyboard handler.
  await page.selectOption('#speed', '0.25');
  await page.evaluate(() => document.activeElement && document.activeElement.blur());
  await page.evaluate(() => { window.lunarLab.flight.paused = true; });
  await page.keyboard.down('ArrowUp');
  let held = 'ArrowUp';
  assert.ok(await page.evaluate(() => window.lunarLab.flight.takenOver && window.lunarLab.flight.scrub === null), 'the key took over');
  for (let guard = 0; guard < 2000; guard++) {
    const state = await page.evaluate(() => {
      const { flight } = window.lunarLab;
      return { done: flight.finalOutcome !== null, action: flight.env.heuristic(Float32Array.from(flight.obs)).Discrete };
    });
    if (state.done) break;
    const want = KEY_OF_ACTION[state.action] || null;
    if (want !== held) {
      if (held) await page.keyboard.up(held);
      if (want) await page.keyboard.down(want);
      held = want;
    }
    await page.evaluate(() => {
      const { flight } = window.lunarLab;
      flight.tick(performance.now());
      flight.render();
    });
  }
  if (held) await page.keyboard.up(held);
  const retry = await page.evaluate(() => {
    const { flight, demoPanel } = window.lunarLab;
    const rows = demoPanel.demos.summaries();
    const humanAfter = flight.trace.filter((s, t) => t >= flight.branchFrom?.step && s.actor === 'human').length;
    const rle = [];
    for (const s of flight.trace.slice(flight.branchFrom?.step ?? 0)) {
      const last = rle.at(-1);
      if (last && last[0] === s.actor) last[1]++; else rle.push([s.actor, 1]);
    }
    return { outcome: flight.finalOutcome, rows, branchFrom: flight.branchFrom, humanAfter, trace: flight.trace.length, rle: JSON.stringify(rle) };
  });
  const runs = retry.rle;
  assert.equal(retry.outcome, 'Landed', `the person landed the retry (actors after the branch: ${runs})`);
  assert.equal(retry.rows.length, 2, 'the crashed flight and its retry');
  const [parent, branch] = retry.rows;
  assert.equal(parent.source, 'agent:ppo');
  assert.equal(parent.outcome, 'Crashed');
  assert.equal(parent.len, found.crashAt);
  assert.equal(branch.parent, parent.id, 'the retry names its parent');
  assert.equal(branch.branch_step, k);
  assert.equal(branch.len, retry.trace);
  assert.equal(branch.policy_steps + branch.human_steps, branch.len);
  assert.ok(branch.human_steps >= 20 && branch.human_steps === retry.humanAfter, `person steps ${branch.human_steps}`);
  assert.ok(branch.interventions >= 1);
  // The list shows the retry under its parent.
  const listed = await page.$$eval('#demo-list li', (lis) => lis.map((li) => ({ id: li.dataset.id, parent: li.dataset.parent || null, text: li.textContent })));
  assert.equal(listed[0].id, String(parent.id));
  assert.equal(listed[1].parent, String(parent.id));
  assert.match(listed[1].text, new RegExp(`retry from step ${k}`));

  // An HG-DAgger round from the retry: exactly the person's steps after the branch point.
  const round = await page.evaluate(() => {
    const { wasm, flight, demoPanel } = window.lunarLab;
    const demos = demoPanel.demos;
    const start = new wasm.Demos(false);
    start.record_heuristic(flight.envConfig, 1, 500);
    const agent = new wasm.Agent('dagger', { expert: 'human', iterations: 1, updates_per_iteration: 10 }, flight.envConfig, 0, start.to_bytes());
    try {
      const added = agent.aggregate(demos.own_steps_bytes(1));
      const whole = new wasm.Agent('dagger', { expert: 'human', iterations: 1, updates_per_iteration: 10 }, flight.envConfig, 0, start.to_bytes());
      const fromParent = whole.aggregate(demos.own_steps_bytes(0));
      whole.free();
      return { added, fromParent, counted: demos.learnable_steps() };
    } finally {
      agent.free();
      start.free();
    }
  });
  assert.equal(round.added, branch.human_steps, 'the round adds exactly the person steps of the retry');
  assert.equal(round.fromParent, 0, 'the crashed policy flight teaches nothing');
  assert.equal(round.counted, branch.human_steps, 'the next run uses the person steps only');
  await screenshot(page, 'timeline-retry-landed', { fullPage: false });

  // Leave out 10 of the person's steps on the timeline: the count follows.
  await page.evaluate(() => window.lunarLab.flight.scrubTo(window.lunarLab.flight.trace.length - 30));
  await page.click('#leave-out');
  await page.evaluate(() => window.lunarLab.flight.scrubTo(window.lunarLab.flight.trace.length - 20));
  await page.click('#leave-out');
  const after = await page.evaluate(() => {
    const { flight, demoPanel } = window.lunarLab;
    const n = flight.trace.length;
    return {
      steps: Number(document.getElementById('demo-selection').dataset.steps),
      leftOut: demoPanel.demos.summaries()[1].leave_out,
      personInRange: flight.trace.slice(n - 30, n - 20).filter((s) => s.actor === 'human').length,
    };
  });
  assert.deepEqual(after.leftOut, [[retry.trace - 30, retry.trace - 20]]);
  assert.equal(after.steps, branch.human_steps - after.personInRange, '"the next run uses" counts without them');
  assert.ok(after.personInRange > 0);
  await screenshot(page, 'timeline-left-out', { fullPage: false });
  await page.locator('#demo-list').screenshot({ path: new URL('./artifacts/timeline-demo-list.png', import.meta.url).pathname });
  assert.deepEqual(errors, []);
});
