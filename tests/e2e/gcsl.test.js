// GCSL's landing goals on the page: a click on the ground sets the goal the flying agent commands
// itself (read back through the insight overlay, which asks the agent), a click off the terrain or
// on ground too steep for both legs is refused with the reason and keeps the goal, and a GCSL run
// in a worker reports how often its flights come to rest on their goals.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { sharedPage, screenshot, clearMessages } from './harness.js';

const shared = sharedPage();


// Clicks the lander canvas at observation x (-1 left edge .. 1 right edge), half-way up.
async function clickAtX(page, x) {
  const box = await page.locator('#view').boundingBox();
  await page.mouse.click(box.x + ((x + 1) / 2) * box.width, box.y + box.height * 0.5);
}

test('a click on the ground sets the goal the GCSL pilot flies to; bad spots are refused', async () => {
  const { page, errors } = shared.session;
  await page.click('#pretrained button[data-agent="gcsl"]');
  await page.waitForFunction(() => window.lunarLab.flight.pilot.kind === 'policy' && document.getElementById('pilot').value === 'pretrained:gcsl');
  await page.check('#show-insight');
  await page.waitForSelector('#insight:not([hidden]) .goal');
  assert.match(await page.textContent('#insight .goal'), /goal: at rest on the pad/);
  // One terrain for the whole test: the flight waits (a new episode would bring a new terrain).
  await page.click('#pause');

  // x 0.1 lies on the pad, flat on every terrain.
  await clickAtX(page, 0.1);
  await page.waitForSelector('.message.ok');
  const agentGoal = await page.evaluate(() => window.lunarLab.trainer.flying.agent.goal().x);
  assert.ok(Math.abs(agentGoal - 0.1) < 0.01, `the agent commands x ${agentGoal}`);
  await page.click('#pause');
  await page.waitForFunction(() => /x 0\.10/.test(document.querySelector('#insight .goal')?.textContent || ''));
  assert.ok(Math.abs(Number(await page.getAttribute('#insight .goal', 'data-goal-x')) - 0.1) < 0.01);
  await screenshot(page, 'gcsl-goal-set');
  await page.click('#pause');

  // Off the terrain: the screen's edge, where the episode ends.
  await clearMessages(page);
  await clickAtX(page, 0.985);
  await page.waitForSelector('.message.error');
  assert.match(await page.textContent('.message.error'), /off the terrain/);

  // Too steep: a spot of this terrain that the agent refuses (found by asking it, then restoring).
  const steep = await page.evaluate(() => {
    const { trainer, flight } = window.lunarLab;
    const agent = trainer.flying.agent;
    let found = null;
    for (let x = -0.85; x <= 0.85 && found === null; x += 0.01) {
      try { agent.set_goal(flight.env, x); } catch (err) { if (/too steep/.test(err.message)) found = x; }
    }
    agent.set_goal(flight.env, 0.1);
    return found;
  });
  if (steep !== null) {
    await clearMessages(page);
    await clickAtX(page, steep);
    await page.waitForSelector('.message.error');
    assert.match(await page.textContent('.message.error'), /too steep for both legs/);
  } else console.log('# this terrain had no spot too steep to land on');
  const kept = await page.evaluate(() => window.lunarLab.trainer.flying.agent.goal().x);
  assert.ok(Math.abs(kept - 0.1) < 0.01, `a refused click kept the goal (now ${kept})`);
  await page.click('#pause');
  assert.deepEqual(errors, []);
});

test('a click with a pilot that takes no goals explains itself and changes nothing', async () => {
  const { page, errors } = shared.session;
  await page.selectOption('#pilot', 'heuristic');
  await clearMessages(page);
  await clickAtX(page, 0.1);
  await page.waitForSelector('.message');
  assert.match(await page.textContent('.message'), /for a GCSL pilot/);
  assert.deepEqual(errors, []);
});

test('a GCSL run in a worker reports how often it comes to rest on its goals', async () => {
  const { page, errors } = shared.session;
  await page.selectOption('#agent-kind', 'gcsl');
  const id = await page.evaluate(() => window.lunarLab.trainer.nextId);
  await page.click('#start');
  await page.waitForFunction(
    (i) => Number.isFinite(window.lunarLab.trainer.runs.get(i)?.progress?.metrics?.goal_success),
    id, { timeout: 120000 },
  );
  // The worker forwards the agent's Progress: GCSL's share of exploration flights at rest on goal.
  const share = await page.evaluate((i) => window.lunarLab.trainer.runs.get(i).progress.metrics.goal_success, id);
  assert.ok(share >= 0 && share <= 1, `goal success ${share}`);
  await page.waitForFunction((i) => /goal_success/.test(document.querySelector(`.run[data-run="${i}"] .metrics`)?.textContent || ''), id);
  await page.click(`.run[data-run="${id}"] [data-act="stop"]`);
  await page.waitForFunction((i) => window.lunarLab.trainer.runs.get(i).state === 'finished', id, { timeout: 60000 });
  await screenshot(page, 'gcsl-run');
  assert.deepEqual(errors, []);
});
