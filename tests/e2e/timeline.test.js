// The timeline with real key presses: the pretrained PPO crashes (in wind, where it does), the
// person scrubs back 60 steps with Shift+←, takes over with a thruster key and lands; the
// demonstrations hold the retry as a branch of the crashed flight, and an HG-DAgger round from it
// learns exactly the person's steps: in the module, and in the worker of an HG-DAgger run whose
// policy is at the controls when the person takes the crash over again. Scrubbing while the
// flight is paused, leaving steps out and putting them back, the reward's terms in the HUD and on
// the timeline.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { sharedPage, waitUntilReady, screenshot, flyWithKeys, ARTIFACTS } from './harness.js';
import { join } from 'node:path';

const shared = sharedPage();
const BACK = 60;
const KEY_OF_ACTION = { 1: 'ArrowLeft', 2: 'ArrowUp', 3: 'ArrowRight' };

// In the page, without touching the flight on screen: the first seed from `first` where the
// pretrained PPO (the pilot on screen, in the env on screen) crashes after at least 2 * BACK steps, and where
// carefulPilot's keys, flying on from BACK steps before the crash, land without ever coasting (no
// key held) long enough for the controls to go back to the policy. The module flies both.
function findSeed(page, first) {
  return page.evaluate(async ({ first, back }) => {
    const { wasm, flight } = window.lunarLab;
    const HANDBACK_STEPS = flight.handbackSteps;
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
        // As carefulPilot flies it: its first key is a main-engine burst where the heuristic would
        // coast, then the heuristic's keys.
        let first = true;
        const retry = fly(seed, ppo.actions.slice(0, k), (obs) => {
          const a = env.heuristic(Float32Array.from(obs));
          const taken = first && a.Discrete === 0 ? { Discrete: 2 } : a;
          first = false;
          return taken;
        });
        // A margin of ten steps: a key may reach the page a step late.
        if (retry.outcome === 'Landed' && retry.longestCoast < HANDBACK_STEPS - 10) return { seed, crashAt: ppo.actions.length };
      }
      return null;
    } finally {
      env.free();
    }
  }, { first, back: BACK });
}

// The strip's pixels at the middle of each of `xs` (shares of its width): which colours it drew.
const stripColours = (page, xs) => page.evaluate((xs) => {
  const c = document.getElementById('timeline');
  const ctx = c.getContext('2d');
  return xs.map((f) => Array.from(ctx.getImageData(Math.min(c.width - 1, Math.round(f * c.width)), 2, 1, 1).data.slice(0, 3)));
}, xs);

// The page's own keyboard handler reads these; the focus must not be on a menu.
const blur = (page) => page.evaluate(() => document.activeElement && document.activeElement.blur());

const state = (page) => page.evaluate(() => {
  const { flight } = window.lunarLab;
  const box = document.getElementById('timeline-box');
  return {
    position: Number(box.dataset.position), steps: Number(box.dataset.steps), scrub: flight.scrub, hudStep: flight.len,
    obs: flight.obs, envObs: Array.from(flight.env.seek(flight.env.position())), envPosition: flight.env.position(),
    pos: document.getElementById('timeline-pos').textContent, outcome: flight.finalOutcome,
  };
});


// A careful person at the keys: at every step the keys held are what the heuristic would do from
// the state on screen; the first key, pressed on a rewound flight, takes over from there (a main
// engine burst when the heuristic would coast). Runs in the page, for `flyWithKeys`.
const carefulPilot = (flight, keys) => {
  if (flight.scrub === null && flight.finalOutcome !== null) return { stop: true };
  const action = flight.env.heuristic(Float32Array.from(flight.obs)).Discrete;
  const key = keys[action];
  if (flight.scrub !== null) return { keys: [key || 'ArrowUp'] };
  return { keys: key ? [key] : [] };
};

test('a crashed PPO flight, scrubbed back 60 steps with keys, taken over and landed, is a branch HG-DAgger learns from', async () => {
  const { page, errors } = shared.session;
  await waitUntilReady(page);
  await page.check('#hold-end');
  // The pretrained PPO lands nearly every calm flight; in wind it crashes about half of them.
  await page.evaluate(() => { document.querySelector('.env-settings').open = true; });
  await page.check('#wind');
  await page.click('#apply-env');
  await page.click('#pretrained button[data-agent="ppo"]');
  await page.waitForFunction(() => window.lunarLab.flight.pilot.kind === 'policy' && document.getElementById('pilot').value === 'pretrained:ppo', null, { timeout: 60000 });
  await page.evaluate(() => { window.lunarLab.flight.paused = true; });
  assert.equal(await page.evaluate(() => window.lunarLab.flight.envConfig.enable_wind), true);
  const found = await findSeed(page, 0);
  assert.ok(found, 'a seed where the pretrained PPO crashes in wind within 200 seeds');

  // The PPO flight on screen, at 4x. Paused on the way with the Pause button, it is scrubbed back
  // and forth with Shift+←/→: the canvas and HUD show each step's state, and back at the last step
  // flown the flight goes on where it was.
  await page.selectOption('#speed', '4');
  await page.evaluate((seed) => {
    const { flight } = window.lunarLab;
    flight.autoNextSeed = false;
    flight.reset(seed);
    flight.paused = false;
  }, found.seed);
  await page.waitForFunction(() => window.lunarLab.flight.trace.length >= 40, null, { timeout: 60000 });
  await page.click('#pause');
  const pausedAt = await page.evaluate(() => window.lunarLab.flight.trace.length);
  assert.ok(pausedAt < found.crashAt, `paused at step ${pausedAt}, before the crash at ${found.crashAt}`);
  await blur(page);
  for (let i = 0; i < 12; i++) await page.keyboard.press('Shift+ArrowLeft');
  const back = await state(page);
  assert.deepEqual({ position: back.position, scrub: back.scrub, hudStep: back.hudStep, env: back.envPosition, steps: back.steps },
    { position: pausedAt - 12, scrub: pausedAt - 12, hudStep: pausedAt - 12, env: pausedAt - 12, steps: pausedAt }, 'scrubbed while paused');
  assert.deepEqual(back.obs, back.envObs, 'the HUD shows the env\'s state at that step');
  assert.match(await page.textContent('#who'), new RegExp(`REWOUND to step ${pausedAt - 12}`));
  await page.keyboard.press('Shift+Control+ArrowRight');
  assert.equal((await state(page)).position, pausedAt - 2, 'Shift+Ctrl+→: ten steps on');
  await page.keyboard.press('Shift+ArrowRight');
  await page.keyboard.press('Shift+ArrowRight');
  const live = await state(page);
  assert.deepEqual({ scrub: live.scrub, position: live.position, hudStep: live.hudStep }, { scrub: null, position: pausedAt, hudStep: pausedAt }, 'back at the last step, the flight is live again');
  await page.click('#pause');
  await page.waitForFunction(() => window.lunarLab.flight.finalOutcome !== null, null, { timeout: 60000 });
  const crashed = await page.evaluate(() => ({ outcome: window.lunarLab.flight.finalOutcome, n: window.lunarLab.flight.trace.length }));
  assert.deepEqual(crashed, { outcome: 'Crashed', n: found.crashAt }, 'the flight on screen, scrubbed on the way, is the one the module predicted');
  // The finished flight's totals per group of terms, on the banner and the timeline.
  const totals = await page.evaluate(() => ({ banner: document.querySelector('#outcome .terms')?.textContent, bar: document.getElementById('timeline-terms').textContent }));
  // The module's totals, per group, largest first: "shaping +171, crash −100, fuel −37".
  const expected = await page.evaluate(() => {
    const { flight } = window.lunarLab;
    const steps = flight.env.flight_steps();
    return flight.termGroups
      .map(([g, names]) => [g, steps.reduce((a, s) => a + names.reduce((b, n) => b + s.terms[n], 0), 0)])
      .filter(([, v]) => Math.abs(v) >= 0.05)
      .sort((a, b) => Math.abs(b[1]) - Math.abs(a[1]))
      .map(([g, v]) => `${g} ${v < 0 ? '−' : '+'}${Math.abs(v).toFixed(Math.abs(v) >= 10 ? 0 : 1)}`).join(', ');
  });
  assert.equal(totals.banner, expected, 'the banner\'s totals are the module\'s terms summed');
  assert.match(totals.banner, /crash −100/);
  assert.equal(totals.bar, totals.banner);

  // Scrub back 60 steps after the flight ended, with Shift+← (real key presses).
  await blur(page);
  for (let i = 0; i < BACK; i++) await page.keyboard.press('Shift+ArrowLeft');
  const k = found.crashAt - BACK;
  const scrubbed = await state(page);
  assert.equal(scrubbed.position, k);
  assert.equal(scrubbed.hudStep, k);
  assert.deepEqual(scrubbed.obs, scrubbed.envObs);
  // The HUD's terms at that step: this step's per group, and the flight's so far, from the module.
  const hud = await page.evaluate((k) => {
    const { flight } = window.lunarLab;
    const value = (g) => [...document.querySelector(`#hud .v[data-group="${g}"]`).children].map((c) => c.textContent);
    const steps = flight.env.flight_steps();
    const groups = flight.termGroups;
    const sum = (terms, names) => names.reduce((a, n) => a + terms[n], 0);
    return groups.map(([g, names]) => ({
      group: g, shown: value(g),
      step: sum(steps[k - 1].terms, names),
      total: steps.slice(0, k).reduce((a, s) => a + sum(s.terms, names), 0),
    }));
  }, k);
  assert.deepEqual(hud.map((h) => h.group), ['shaping', 'fuel', 'crash', 'rest'], 'the module\'s groups');
  for (const h of hud) {
    const [now, total] = h.shown.map((t) => Number(t.replace('−', '-')));
    // The flight's total is shown to 0.1, or to 1 from 100 on (play.js's termRows).
    const totalHalfUnit = Math.abs(h.total) >= 100 ? 0.5 : 0.05;
    assert.ok(Math.abs(now - h.step) <= 0.005 + 1e-9 && Math.abs(total - h.total) <= totalHalfUnit + 1e-9, `HUD ${h.group}: ${h.shown} for ${h.step}, ${h.total}`);
  }
  await screenshot(page, 'timeline-scrubbed', { fullPage: false });

  // Take over with a thruster key and fly the lander down, key by key (flyWithKeys: the flight
  // paused, one step per page tick once the keys are held): at every step the keys held are what
  // the heuristic would do from the state on screen (a careful person). The first key, pressed
  // on the rewound flight, takes over from there.
  await page.selectOption('#speed', '0.25');
  const flown = await flyWithKeys(page, carefulPilot, KEY_OF_ACTION, { maxTicks: 2000 });
  assert.ok(flown.ticks > 20 && flown.ticks < 2000, `ticks ${flown.ticks}`);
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
  assert.equal(branch.policy_steps, k, 'the prefix keeps the policy as its actor');
  assert.ok(branch.human_steps >= 20 && branch.human_steps === retry.humanAfter, `person steps ${branch.human_steps}`);
  assert.equal(branch.interventions, 1, 'one take-over, from the branch step on');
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
  // The strip: the policy's prefix in its colour, the person's steps in the take-over colour.
  const [prefix, mine] = await stripColours(page, [(k / 2) / retry.trace, (k + (retry.trace - k) / 2) / retry.trace]);
  // (Each step's stripe starts at a fractional pixel, so a pixel may be a blend at a seam: the
  // nearest of the actors' colours names it.)
  const ACTORS = { expert: [0x6c, 0xb4, 0xff], human: [0xff, 0xb3, 0x47], policy: [0xb4, 0x8c, 0xff], takeOver: [0xff, 0x7a, 0x45] };
  const nearest = (rgb) => Object.entries(ACTORS).map(([name, c]) => [name, c.reduce((a, v, i) => a + (v - rgb[i]) ** 2, 0)]).sort((a, b) => a[1] - b[1])[0][0];
  assert.equal(nearest(prefix), 'policy', `the prefix: the policy (${prefix})`);
  assert.equal(nearest(mine), 'takeOver', `after the branch: the person, taking over (${mine})`);
  await screenshot(page, 'timeline-retry-landed', { fullPage: false });

  // Leave out 10 of the person's steps on the timeline, with the mouse on the strip: the count
  // follows; scrubbed inside them, the same button puts them back.
  const clickStep = async (step) => {
    const box = await page.locator('#timeline').boundingBox();
    await page.mouse.click(box.x + (step / retry.trace) * box.width, box.y + box.height / 2);
    assert.equal((await state(page)).position, step, `the mouse on the strip scrubbed to step ${step}`);
  };
  await clickStep(retry.trace - 30);
  await page.click('#leave-out');
  await clickStep(retry.trace - 20);
  await page.click('#leave-out');
  const after = await page.evaluate(() => {
    const { flight, demoPanel } = window.lunarLab;
    const n = flight.trace.length;
    return {
      steps: Number(document.getElementById('demo-selection').dataset.steps),
      text: document.getElementById('demo-selection').textContent,
      leftOut: demoPanel.demos.summaries()[1].leave_out,
      personInRange: flight.trace.slice(n - 30, n - 20).filter((s) => s.actor === 'human').length,
    };
  });
  assert.deepEqual(after.leftOut, [[retry.trace - 30, retry.trace - 20]]);
  assert.equal(after.steps, branch.human_steps - after.personInRange, '"the next run uses" counts without them');
  assert.match(after.text, new RegExp(`uses 2 flights, ${after.steps} steps`));
  assert.ok(after.personInRange > 0);
  await screenshot(page, 'timeline-left-out', { fullPage: false });
  await page.locator('#timeline-box').screenshot({ path: join(ARTIFACTS, 'timeline-strip.png') });
  await page.locator('#demo-list').screenshot({ path: join(ARTIFACTS, 'timeline-demo-list.png') });

  await clickStep(retry.trace - 25);
  assert.equal(await page.textContent('#leave-out'), `Put back steps ${retry.trace - 30}–${retry.trace - 20}`);
  await page.click('#leave-out');
  const putBack = await page.evaluate(() => ({
    steps: Number(document.getElementById('demo-selection').dataset.steps),
    leftOut: window.lunarLab.demoPanel.demos.summaries()[1].leave_out,
    button: document.getElementById('leave-out').textContent,
  }));
  assert.deepEqual(putBack, { steps: branch.human_steps, leftOut: [], button: 'Leave out from here' }, 'put back: counted again');
  // The list row's "put back" does the same for a whole flight.
  await clickStep(retry.trace - 30);
  await page.click('#leave-out');
  await clickStep(retry.trace - 20);
  await page.click('#leave-out');
  assert.equal(await page.evaluate(() => Number(document.getElementById('demo-selection').dataset.steps)), after.steps);
  await page.click('#demo-list li.branch [data-act="put-back"]');
  assert.equal(await page.evaluate(() => Number(document.getElementById('demo-selection').dataset.steps)), branch.human_steps);
  assert.deepEqual(errors, []);
});

// The crashed PPO flight of the test above, flown on from the same step under an HG-DAgger run
// with the person as its expert: the run's policy at the controls, the crashed flight shown from
// the demonstrations, scrubbed back 60 steps with Shift+← and taken over with a thruster key.
// The landed retry is the run's next round, in its worker: the aggregate grows by the retry's
// own person steps, none of the parent's (which stay the PPO's, from the branch point back).
test('that crash, taken over again with an HG-DAgger run at the controls, is a round in its worker that learns exactly the retry\'s person steps', async () => {
  const { page, errors } = shared.session;
  const [parent, firstRetry] = await page.evaluate(() => window.lunarLab.demoPanel.demos.summaries());
  assert.equal(parent.source, 'agent:ppo', 'the crashed PPO flight of the test above');
  assert.equal(firstRetry.parent, parent.id);
  const k = parent.len - BACK;

  // An HG-DAgger run, the person its expert, started from what the demonstrations hold (the
  // first retry's person steps); its worker stays alive after the start for the rounds.
  await page.selectOption('#agent-kind', 'dagger');
  await page.evaluate(() => { document.getElementById('hparams-box').open = true; });
  await page.selectOption('#hparams .field[data-name="expert"] select', 'human');
  await page.waitForFunction(() => !document.getElementById('start').disabled, null, { timeout: 120000 });
  const id = await page.evaluate(() => window.lunarLab.trainer.nextId);
  await page.click('#start');
  await page.waitForFunction((i) => window.lunarLab.trainer.runs.get(i)?.state === 'finished', id, { timeout: 300000, polling: 500 });
  // Everything the worker reports from here on: the rounds' additions and the aggregate's size.
  await page.evaluate(async (i) => {
    const { FromWorker } = await import('./protocol.js');
    const run = window.lunarLab.trainer.runs.get(i);
    const onMessage = run.onMessage.bind(run);
    window.workerReports = [];
    run.onMessage = (msg) => {
      if (msg.type === FromWorker.AGGREGATED) window.workerReports.push({ aggregated: msg.added });
      const m = msg.progress && msg.progress.metrics;
      if (m && m.aggregate_steps !== undefined) window.workerReports.push({ aggregateSteps: m.aggregate_steps, round: m.round });
      onMessage(msg);
    };
  }, id);
  const started = await page.evaluate((i) => {
    const run = window.lunarLab.trainer.runs.get(i);
    return { rounds: run.rounds, live: !!run.worker, learns: run.learnsFromCorrections, metrics: run.lastMetrics };
  }, id);
  assert.deepEqual([started.rounds, started.live, started.learns], [0, true, true], 'a finished HG-DAgger run keeps its worker for the rounds');
  assert.ok(started.metrics && Number.isFinite(started.metrics.aggregate_steps), 'the worker reports its aggregate\'s size');

  // The run's policy at the controls (paused: its own flight is no demonstration), then the
  // crashed flight from the demonstrations on the timeline, at its end.
  await page.evaluate(() => { window.lunarLab.flight.paused = true; });
  await page.click(`.run[data-run="${id}"] [data-act="fly"]`);
  await page.waitForFunction((i) => document.getElementById('pilot').value === `run:${i}` && window.lunarLab.flight.pilot.learnsFromCorrections, id, { timeout: 60000 });
  await page.click(`#demo-list li[data-id="${parent.id}"] button[aria-label^="show flight"]`);
  const shown = await state(page);
  assert.deepEqual({ position: shown.position, steps: shown.steps, outcome: shown.outcome }, { position: parent.len, steps: parent.len, outcome: 'Crashed' });
  await blur(page);
  for (let i = 0; i < BACK; i++) await page.keyboard.press('Shift+ArrowLeft');
  assert.equal((await state(page)).position, k, `scrubbed back ${BACK} steps`);
  await page.evaluate(() => document.getElementById('view').scrollIntoView({ block: 'start' }));
  await screenshot(page, 'timeline-dagger-rewound', { fullPage: false });

  // The person takes over with a thruster key and lands, key by key, as in the test above.
  const flown = await flyWithKeys(page, carefulPilot, KEY_OF_ACTION, { maxTicks: 2000 });
  assert.ok(flown.ticks > 20 && flown.ticks < 2000, `ticks ${flown.ticks}`);
  assert.equal(await page.evaluate(() => window.lunarLab.flight.finalOutcome), 'Landed', 'the person landed the retry');

  // The demonstrations: a second branch of the crashed flight, the run's, its steps after the
  // branch point the person's, one take-over.
  const rows = await page.evaluate(() => window.lunarLab.demoPanel.demos.summaries());
  assert.equal(rows.length, 3, 'the crashed flight and its two retries');
  const retry = rows[2];
  assert.deepEqual({ source: retry.source, parent: retry.parent, branchStep: retry.branch_step, outcome: retry.outcome, interventions: retry.interventions, policySteps: retry.policy_steps },
    { source: 'agent:dagger', parent: parent.id, branchStep: k, outcome: 'Landed', interventions: 1, policySteps: k }, 'the retry, a branch of the crashed flight');
  assert.equal(retry.human_steps, retry.len - k, 'every step after the branch point is the person\'s');
  assert.ok(retry.human_steps >= 20, `person steps ${retry.human_steps}`);
  // What the demonstrations say the retry adds on its own: its person steps, not its prefix.
  const own = await page.evaluate(() => {
    const { wasm, demoPanel } = window.lunarLab;
    const one = wasm.Demos.from_bytes(demoPanel.demos.own_steps_bytes(2));
    try {
      return { learnable: one.learnable_steps(), human: one.summaries()[0].human_steps };
    } finally {
      one.free();
    }
  });
  assert.deepEqual(own, { learnable: retry.human_steps, human: retry.human_steps }, 'the retry\'s own steps: the person\'s');

  // The round in the worker: it reports adding exactly those steps, and its aggregate grows by
  // them and by nothing of the parent.
  await page.waitForFunction((i) => {
    const run = window.lunarLab.trainer.runs.get(i);
    return run.rounds === 1 && run.state === 'finished' && window.workerReports.some((r) => r.aggregateSteps !== undefined && r.round > 0);
  }, id, { timeout: 300000, polling: 500 });
  const reports = await page.evaluate(() => window.workerReports);
  const aggregated = reports.filter((r) => r.aggregated !== undefined).map((r) => r.aggregated);
  assert.deepEqual(aggregated, [own.learnable], `the worker's round adds the retry's ${own.learnable} person steps (reports: ${JSON.stringify(reports)})`);
  const sizes = reports.filter((r) => r.aggregateSteps !== undefined);
  const grown = sizes.at(-1).aggregateSteps - started.metrics.aggregate_steps;
  console.log(`# HG-DAgger round in the worker: retry of a ${parent.len}-step crash from step ${k}, ${retry.len} steps, ${retry.human_steps} the person's; worker added ${aggregated.join(', ')}, aggregate ${started.metrics.aggregate_steps} -> ${sizes.at(-1).aggregateSteps}, round ${started.metrics.round} -> ${sizes.at(-1).round}`);
  assert.equal(grown, own.learnable, `the aggregate grew by ${grown}, the retry's person steps are ${own.learnable}, its parent's ${parent.len} steps`);
  assert.equal(sizes.at(-1).round, started.metrics.round + 1, 'one round more');
  assert.match(await page.textContent(`.run[data-run="${id}"] .stats`), /round 1 \(/);
  await page.evaluate(() => document.getElementById('view').scrollIntoView({ block: 'start' }));
  await screenshot(page, 'timeline-dagger-round', { fullPage: false });
  await page.locator(`.run[data-run="${id}"]`).screenshot({ path: join(ARTIFACTS, 'timeline-dagger-run-card.png') });
  assert.deepEqual(errors, []);
});

// Calm air again, no demonstrations, the person at the controls.
async function freshStart(page) {
  await page.evaluate(() => { document.querySelector('.env-settings').open = true; });
  await page.uncheck('#wind');
  await page.click('#apply-env');
  await page.click('#demos-clear');
  await page.selectOption('#pilot', 'human');
  if (await page.evaluate(() => window.lunarLab.flight.paused)) await page.click('#pause');
  await page.evaluate(() => document.querySelectorAll('.message').forEach((m) => m.remove()));
}

const sumReward = (page) => page.evaluate(() => window.lunarLab.flight.trace.reduce((a, s) => a + s.reward, 0));
const close = (a, b) => Math.abs(a - b) <= 1e-3 * Math.max(1, Math.abs(b));

test('an agent\'s evaluation flights and the clone-vs-you flights come onto the timeline, to scrub and retry', async () => {
  const { page, errors } = shared.session;
  await freshStart(page);
  // Two flights of "yours" (the heuristic's actions, recorded as the person's).
  const seeds = [41, 42];
  await page.evaluate((seeds) => {
    const { wasm, flight, demoPanel } = window.lunarLab;
    const env = new wasm.Env(flight.envConfig);
    for (const seed of seeds) {
      let obs = env.reset(seed);
      for (let t = 0; t < 1000; t++) {
        const step = env.step_by(env.heuristic(obs), 'human', null);
        obs = step.obs;
        if (step.terminated || step.truncated) break;
      }
      demoPanel.demos.push_flight(env, 'human', 1);
    }
    env.free();
    demoPanel.changed();
  }, seeds);
  const mine = await page.evaluate(() => window.lunarLab.demoPanel.demos.summaries());
  assert.deepEqual(mine.map((r) => [r.source, r.seed]), seeds.map((s) => ['human', s]));

  await page.selectOption('#agent-kind', 'bc');
  await page.evaluate(() => { document.getElementById('hparams-box').open = true; });
  await page.fill('#hparams .field[data-name="max_epochs"] input', '5');
  const id = await page.evaluate(() => window.lunarLab.trainer.nextId);
  await page.click('#start');
  await page.waitForFunction((i) => window.lunarLab.trainer.runs.get(i)?.state === 'finished', id, { timeout: 120000 });
  await page.waitForFunction((i) => document.querySelector(`.run[data-run="${i}"] .clone`).dataset.state === 'done', id, { timeout: 60000 });
  const card = `.run[data-run="${id}"]`;
  const table = await page.$$eval(`${card} .clone-table tbody tr`, (trs) => trs.map((tr) => ({ seed: Number(tr.dataset.seed), you: Number(tr.dataset.you), clone: Number(tr.dataset.clone) })));
  assert.deepEqual(table.map((r) => r.seed), seeds);

  // The clone's flight on your first seed: flown by the run's weights in the module, the one the
  // table scored, all the policy's steps, at its end on the timeline with the run at the controls.
  await page.click(`${card} .clone-table tbody tr:first-child [data-view="clone"]`);
  const clone = await page.evaluate(() => {
    const { flight } = window.lunarLab;
    return { seed: flight.seed, label: flight.viewLabel, actors: [...new Set(flight.trace.map((s) => s.actor))], scrub: flight.scrub, n: flight.trace.length,
      pos: document.getElementById('timeline-pos').textContent, pilot: document.getElementById('pilot').value, outcome: flight.finalOutcome };
  });
  assert.equal(clone.seed, seeds[0]);
  assert.deepEqual(clone.actors, ['policy']);
  assert.equal(clone.scrub, clone.n);
  assert.ok(clone.outcome);
  assert.equal(clone.pilot, `run:${id}`);
  assert.match(clone.pos, new RegExp(`your clone on seed ${seeds[0]} · step ${clone.n} of ${clone.n}`));
  const cloneRet = await sumReward(page);
  assert.ok(close(cloneRet, table[0].clone), `the timeline's clone flight returns ${cloneRet}, the table ${table[0].clone}`);
  await page.locator('#timeline-box').screenshot({ path: join(ARTIFACTS, 'timeline-clone-flight.png') });
  await page.locator(card).screenshot({ path: join(ARTIFACTS, 'timeline-run-card.png') });

  // Your flight on that seed, from the demonstrations.
  await page.click(`${card} .clone-table tbody tr:first-child [data-view="you"]`);
  const you = await page.evaluate(() => ({ demoId: window.lunarLab.flight.demoId, seed: window.lunarLab.flight.seed, actors: [...new Set(window.lunarLab.flight.trace.map((s) => s.actor))] }));
  assert.deepEqual(you, { demoId: mine[0].id, seed: seeds[0], actors: ['human'] });
  assert.ok(close(await sumReward(page), table[0].you));

  // The run's evaluation flights: one button per episode of its evaluation; the second is the
  // evaluation's second seed, and returns what the evaluation scored for it.
  const evaluation = await page.evaluate((i) => ({ ...window.lunarLab.trainer.runs.get(i).evaluation, first: window.lunarLab.wasm.eval_first_seed() }), id);
  const buttons = await page.$$eval(`${card} .eval-flights button`, (bs) => bs.length);
  assert.equal(buttons, evaluation.stats.episodes);
  await page.click(`${card} .eval-flights button[data-eval-flight="1"]`);
  const evalFlight = await page.evaluate(() => ({ seed: window.lunarLab.flight.seed, label: window.lunarLab.flight.viewLabel }));
  assert.equal(evalFlight.seed, evaluation.first + 1);
  const evalRet = await sumReward(page);
  assert.ok(close(evalRet, evaluation.stats.returns[1]), `evaluation flight 2 returns ${evalRet} on the timeline, ${evaluation.stats.returns[1]} in the evaluation`);
  assert.doesNotMatch(evalFlight.label, /latest weights/, 'the finished run\'s weights are the ones its last evaluation scored');

  // Scrubbed back 20 steps, the agent flies on from there: the evaluation flight is kept as the
  // parent, the retry its branch.
  await blur(page);
  const n = await page.evaluate(() => window.lunarLab.flight.trace.length);
  for (let i = 0; i < 2; i++) await page.keyboard.press('Shift+Control+ArrowLeft');
  assert.equal((await state(page)).position, n - 20);
  await page.selectOption('#speed', '4');
  await page.click('#retry-pilot');
  await page.waitForFunction(() => window.lunarLab.flight.finalOutcome !== null && window.lunarLab.flight.scrub === null, null, { timeout: 60000 });
  const rows = await page.evaluate(() => window.lunarLab.demoPanel.demos.summaries());
  assert.equal(rows.length, 4, 'your two flights, the evaluation flight and its retry');
  assert.deepEqual([rows[2].source, rows[2].seed, rows[2].len], ['agent:bc', evaluation.first + 1, n]);
  assert.deepEqual([rows[3].parent, rows[3].branch_step], [rows[2].id, n - 20]);

  // On other env settings than the run's, the evaluation flight is refused with the reason.
  await page.fill('#gravity', '-9');
  await page.click('#apply-env');
  await page.evaluate(() => document.querySelectorAll('.message').forEach((m) => m.remove()));
  await page.click(`${card} .eval-flights button[data-eval-flight="0"]`);
  await page.waitForSelector('.message.error');
  assert.match(await page.textContent('.message.error'), /evaluation flight 1.*cannot be shown: .*other environment settings/);
  await page.fill('#gravity', '-10');
  await page.click('#apply-env');
  assert.deepEqual(errors, []);
});

// A demonstrations file with its flights' metadata edited (the safetensors header's `episodes`).
function rewriteEpisodes(bytes, edit) {
  const buf = Buffer.from(bytes);
  const n = Number(buf.readBigUInt64LE(0));
  const header = JSON.parse(buf.subarray(8, 8 + n).toString('utf8'));
  const infos = JSON.parse(header.__metadata__.episodes);
  edit(infos);
  header.__metadata__.episodes = JSON.stringify(infos);
  let text = Buffer.from(JSON.stringify(header), 'utf8');
  text = Buffer.concat([text, Buffer.alloc((8 - (text.length % 8)) % 8, ' ')]);
  const size = Buffer.alloc(8);
  size.writeBigUInt64LE(BigInt(text.length));
  return Buffer.concat([size, text, buf.subarray(8 + n)]);
}

test('bad input: a retry whose parent was dropped, files with a missing parent, a cycle or a branch point past the end, an infinite weight: a message, nothing lost', async () => {
  const { page, errors } = shared.session;
  await freshStart(page);
  await page.selectOption('#pilot', 'heuristic');
  // The set on the page: a heuristic flight and a retry of it from step 30.
  const bytes = await page.evaluate(() => {
    const { wasm, flight, demoPanel } = window.lunarLab;
    const env = new wasm.Env(flight.envConfig);
    const flyOn = (obs) => {
      for (let t = 0; t < 1000; t++) {
        const step = env.step(env.heuristic(obs));
        obs = step.obs;
        if (step.terminated || step.truncated) return;
      }
    };
    flyOn(env.reset(7));
    demoPanel.demos.push_flight(env, 'heuristic', 1);
    flyOn(env.seek(30));
    demoPanel.demos.push_flight(env, 'heuristic', 1);
    demoPanel.demos.set_branch(1, demoPanel.demos.summaries()[0].id, 30);
    demoPanel.changed();
    env.free();
    return Array.from(demoPanel.demos.to_bytes());
  });
  const before = await page.evaluate(() => JSON.stringify(window.lunarLab.demoPanel.demos.summaries()));
  const [parent, branch] = JSON.parse(before);
  assert.deepEqual([branch.parent, branch.branch_step], [parent.id, 30]);

  for (const [name, edit, reason] of [
    ['orphan', (i) => { i[1].parent = 99; }, /parent flight \(id 99\) is not in the set/],
    ['past-end', (i) => { i[1].branch_step = 5000; }, /past the end of its parent/],
    ['cycle', (i) => { i[0].parent = i[1].id; i[0].branch_step = 10; i[1].branch_step = 10; }, /cycle/],
  ]) {
    await page.evaluate(() => document.querySelectorAll('.message').forEach((m) => m.remove()));
    await page.setInputFiles('#demos-upload', { name: `${name}.safetensors`, mimeType: 'application/octet-stream', buffer: rewriteEpisodes(bytes, edit) });
    await page.waitForSelector('.message.error');
    const text = await page.textContent('.message.error');
    assert.match(text, new RegExp(`${name}\\.safetensors is not a demonstrations file`));
    assert.match(text, reason, `${name}: ${text}`);
    assert.match(text, /Your current demonstrations are unchanged/);
    assert.equal(await page.evaluate(() => JSON.stringify(window.lunarLab.demoPanel.demos.summaries())), before, `${name}: nothing lost`);
  }
  await screenshot(page, 'timeline-bad-file', { fullPage: false });

  // The parent on the timeline, rewound; dropped from the list meanwhile; the heuristic flies on
  // from there: the retry is kept on its own, and says so.
  const learnableBefore = await page.evaluate(() => window.lunarLab.demoPanel.demos.learnable_steps());
  assert.equal(learnableBefore, parent.len + branch.len - 30, 'the shared prefix counted once');
  await page.click(`#demo-list li[data-id="${parent.id}"] button[aria-label^="show flight"]`);
  await blur(page);
  await page.keyboard.press('Shift+Control+ArrowLeft');
  assert.equal((await state(page)).position, parent.len - 10);
  await page.click(`#demo-list li[data-id="${parent.id}"] button[aria-label^="drop flight"]`);
  const orphaned = await page.evaluate(() => window.lunarLab.demoPanel.demos.summaries());
  assert.deepEqual(orphaned.map((r) => [r.id, r.parent ?? null]), [[branch.id, null]], 'the retry of a dropped flight stands on its own');
  assert.equal(await page.evaluate(() => window.lunarLab.demoPanel.demos.learnable_steps()), branch.len, 'its prefix counts for it now');
  await page.evaluate(() => document.querySelectorAll('.message').forEach((m) => m.remove()));
  await page.click('#retry-pilot');
  await page.waitForFunction(() => window.lunarLab.flight.finalOutcome !== null && window.lunarLab.flight.scrub === null, null, { timeout: 60000 });
  await page.waitForFunction(() => window.lunarLab.demoPanel.demos.len() === 2);
  assert.match(await page.textContent('.message.info'), /no longer in your demonstrations: the retry is kept as a flight of its own/);
  const kept = await page.evaluate(() => window.lunarLab.demoPanel.demos.summaries()[1]);
  assert.deepEqual([kept.parent ?? null, kept.len], [null, parent.len], 'the retry, whole, as a flight of its own');

  // An infinite reward weight: refused, the env in force and the demonstrations as they were.
  const envBefore = await page.evaluate(() => JSON.stringify(window.lunarLab.flight.envConfig));
  const demosBefore = await page.evaluate(() => JSON.stringify(window.lunarLab.demoPanel.demos.summaries()));
  // (The browser holds no number past the largest double in a number field: it reads as empty.)
  await page.fill('#reward-weights label[data-term="main_engine"] input', '1e309');
  await page.click('#apply-env');
  await page.waitForSelector('.message.error');
  assert.match(await page.textContent('.message.error'), /not valid: reward_weights\.main_engine: "[^"]*" is not a number/);
  assert.equal(await page.evaluate(() => JSON.stringify(window.lunarLab.flight.envConfig)), envBefore);
  assert.equal(await page.evaluate(() => JSON.stringify(window.lunarLab.demoPanel.demos.summaries())), demosBefore);
  await page.click('#reward-standard');
  assert.deepEqual(errors, []);
});
