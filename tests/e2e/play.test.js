// The page loads cleanly, draws the scene, responds to the keyboard, and keeps human flights as
// demonstrations that survive a download/upload round trip.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { join } from 'node:path';
import { sharedPage, openPage, screenshot, sleep, clearMessages, ARTIFACTS } from './harness.js';

const shared = sharedPage();


test('the page loads with no console error and no foreign request', async () => {
  const { page, errors, foreign } = shared.session;
  await sleep(500);
  await screenshot(page, 'play-loaded');
  assert.deepEqual(errors, []);
  assert.deepEqual(foreign, []);
  assert.equal(await page.title(), 'Lunar Lab — land it yourself, then teach a machine');
});

// The settings form writes no default or range of its own: what it shows on load is the env the
// module builds when given no settings at all, and its ranges are the ones the module checks.
test('the environment form starts at the module\'s defaults, with its ranges and frame rate', async () => {
  const { page } = shared.session;
  const seen = await page.evaluate(() => {
    const { wasm, flight, trainer } = window.lunarLab;
    const env = new wasm.Env(undefined);
    const defaults = env.config();
    env.free();
    const field = (id) => { const el = document.getElementById(id); return { value: Number(el.value), min: Number(el.min), max: Number(el.max) }; };
    // Just past each end of each range: what the module refuses.
    const refused = (patch) => { try { new wasm.Env({ ...defaults, ...patch }).free(); return false; } catch { return true; } };
    const fields = { gravity: field('gravity'), wind_power: field('wind-power'), turbulence_power: field('turbulence') };
    const ends = Object.fromEntries(Object.entries(fields).map(([name, f]) => [name, [f.min - 0.01, f.min + 0.01, f.max - 0.01, f.max + 0.01].map((v) => refused({ [name]: v }))]));
    return {
      defaults, onScreen: flight.envConfig, fields, ends,
      continuous: document.getElementById('continuous').checked, wind: document.getElementById('wind').checked,
      speedTitle: document.getElementById('speed').title, fps: wasm.env_info().fps,
      workersMax: Number(document.getElementById('rollout-workers').max), ppoEnvs: trainer.kind('ppo').defaults.n_envs,
    };
  });
  assert.deepEqual(seen.onScreen, seen.defaults, 'the env on screen at load is the module\'s default env');
  assert.equal(seen.continuous, seen.defaults.continuous);
  assert.equal(seen.wind, seen.defaults.enable_wind);
  for (const [name, f] of Object.entries(seen.fields)) {
    assert.equal(f.value, seen.defaults[name], `${name} starts at the module's default`);
    assert.deepEqual(seen.ends[name], [true, false, false, true], `${name}: the module takes just inside [${f.min}, ${f.max}] and refuses just outside`);
  }
  assert.ok(seen.speedTitle.includes(`1/${seen.fps} s`), seen.speedTitle);
  assert.equal(seen.workersMax, seen.ppoEnvs, 'at most one rollout worker per lander of PPO\'s rollout');
});

test('the canvas shows a scene, not a blank rectangle', async () => {
  const { page } = shared.session;
  const stats = await page.evaluate(() => {
    const c = document.getElementById('view');
    const ctx = c.getContext('2d');
    const { data } = ctx.getImageData(0, 0, c.width, c.height);
    const colours = new Set();
    let lit = 0;
    const n = data.length / 4;
    for (let i = 0; i < data.length; i += 4 * 7) {
      colours.add((data[i] >> 3) << 10 | (data[i + 1] >> 3) << 5 | (data[i + 2] >> 3));
      if (data[i] + data[i + 1] + data[i + 2] > 300) lit++;
    }
    // The hull's purple must be somewhere on screen.
    let purple = 0;
    for (let i = 0; i < data.length; i += 4) {
      if (Math.abs(data[i] - 128) < 6 && Math.abs(data[i + 1] - 102) < 6 && Math.abs(data[i + 2] - 230) < 6) purple++;
    }
    return { width: c.width, height: c.height, colours: colours.size, litShare: lit / (n / 7), purple };
  });
  assert.ok(stats.width >= 300 && stats.height >= 200, `canvas is ${stats.width}x${stats.height}`);
  assert.ok(stats.colours > 30, `only ${stats.colours} distinct colours`);
  assert.ok(stats.litShare > 0.1, `bright terrain covers only ${(stats.litShare * 100).toFixed(1)}%`);
  assert.ok(stats.purple > 100, `lander hull not visible (${stats.purple} purple pixels)`);
});

test('holding the up arrow fires the main engine: vertical speed rises', async () => {
  const { page } = shared.session;
  await page.evaluate(() => window.lunarLab.flight.reset(7));
  const before = await page.evaluate(() => ({ vy: window.lunarLab.flight.obs[3], steps: window.lunarLab.flight.stepsDone }));
  await page.keyboard.down('ArrowUp');
  await page.waitForFunction((s) => window.lunarLab.flight.stepsDone >= s + 30, before.steps);
  const during = await page.evaluate(() => ({ vy: window.lunarLab.flight.obs[3], steps: window.lunarLab.flight.stepsDone }));
  await screenshot(page, 'play-main-engine');
  await page.keyboard.up('ArrowUp');
  // Gravity alone takes vy down by ~0.025 per step in observation units; the engine nets ~+0.01.
  assert.ok(during.vy > before.vy + 0.1, `vy went ${before.vy.toFixed(3)} -> ${during.vy.toFixed(3)} over ${during.steps - before.steps} steps`);
  // And without the engine it falls: the same check must fail when nothing is pressed.
  const fall0 = await page.evaluate(() => ({ vy: window.lunarLab.flight.obs[3], steps: window.lunarLab.flight.stepsDone }));
  await page.waitForFunction((s) => window.lunarLab.flight.stepsDone >= s + 20 || window.lunarLab.flight.outcome, fall0.steps);
  const fall1 = await page.evaluate(() => window.lunarLab.flight.obs[3]);
  assert.ok(fall1 < fall0.vy, `without thrust vy should fall: ${fall0.vy} -> ${fall1}`);
});

test('a human flight appears in the list and survives a download/upload round trip', async () => {
  const { page, errors } = shared.session;
  await page.evaluate(() => window.lunarLab.demoPanel.replace(new window.lunarLab.wasm.Demos(false)));
  await page.evaluate(() => window.lunarLab.flight.reset(3));
  // A short burst starts the flight; then the lander falls until the episode ends.
  await page.keyboard.down('ArrowLeft');
  await sleep(200);
  await page.keyboard.up('ArrowLeft');
  await page.waitForFunction(() => document.querySelectorAll('#demo-list li[data-index]').length === 1, null, { timeout: 30000 });
  const row = await page.textContent('#demo-list li[data-index="0"]');
  assert.match(row, /human · seed 3/);
  await screenshot(page, 'play-recorded');

  const [dl] = await Promise.all([page.waitForEvent('download'), page.click('#demos-download')]);
  const file = join(ARTIFACTS, 'demos-roundtrip.safetensors');
  await dl.saveAs(file);

  await page.click('#demos-clear');
  await page.waitForFunction(() => document.getElementById('demo-count').textContent === '0');

  await page.setInputFiles('#demos-upload', file);
  await page.waitForFunction(() => document.querySelectorAll('#demo-list li[data-index]').length === 1);
  assert.equal(await page.textContent('#demo-list li[data-index="0"]'), row);
  assert.deepEqual(errors, []);
});

test('an upload that is not a demonstrations file is refused and the list is kept', async () => {
  const { page } = shared.session;
  const before = await page.textContent('#demo-list');
  await page.setInputFiles('#demos-upload', { name: 'broken.safetensors', mimeType: 'application/octet-stream', buffer: Buffer.from('this is not safetensors') });
  await page.waitForSelector('.message.error');
  assert.match(await page.textContent('.message.error'), /broken\.safetensors/);
  assert.equal(await page.textContent('#demo-list'), before);
  await screenshot(page, 'play-bad-demos-upload');
  await clearMessages(page);
  shared.session.errors.length = 0;
});

// How well the heuristic lands is the env's fidelity test (tests/env.rs); here: the button records
// ten complete heuristic episodes with consistent summaries, and the heuristic pilot records too.
test('the heuristic expert records ten flights into the list', async () => {
  const { page, errors } = shared.session;
  const before = await page.evaluate(() => window.lunarLab.demoPanel.demos.len());
  await page.click('#record-heuristic');
  await page.waitForFunction((n) => window.lunarLab.demoPanel.demos.len() === n + 10, before);
  const rows = await page.evaluate(() => window.lunarLab.demoPanel.demos.summaries());
  const added = rows.slice(before);
  assert.ok(added.every((r) => r.source === 'heuristic' && r.len > 0 && r.outcome), JSON.stringify(added));
  assert.equal(new Set(added.map((r) => r.seed)).size, 10, 'ten different seeds');
  await page.selectOption('#pilot', 'heuristic');
  await page.waitForFunction((n) => window.lunarLab.demoPanel.demos.len() > n, before + 10, { timeout: 30000 });
  await screenshot(page, 'play-heuristic');
  assert.deepEqual(errors, []);
});

test('continuous mode: the settings apply, and up is full throttle', async () => {
  const { page, errors } = shared.session;
  await page.selectOption('#pilot', 'human');
  await page.evaluate(() => { document.querySelector('.env-settings').open = true; });
  await page.check('#continuous');
  await page.click('#apply-env');
  assert.equal(await page.evaluate(() => window.lunarLab.flight.continuous), true);
  await page.evaluate(() => window.lunarLab.flight.reset(7));
  const before = await page.evaluate(() => ({ vy: window.lunarLab.flight.obs[3], steps: window.lunarLab.flight.stepsDone }));
  await page.keyboard.down('KeyW');
  await page.waitForFunction((s) => window.lunarLab.flight.stepsDone >= s + 30, before.steps);
  const vy = await page.evaluate(() => window.lunarLab.flight.obs[3]);
  await page.keyboard.up('KeyW');
  assert.ok(vy > before.vy + 0.1, `vy went ${before.vy.toFixed(3)} -> ${vy.toFixed(3)}`);

  await page.fill('#gravity', '3');
  await page.click('#apply-env');
  await page.waitForSelector('.message.error');
  assert.match(await page.textContent('.message.error'), /not valid/);
  assert.equal(await page.evaluate(() => window.lunarLab.flight.continuous), true, 'the previous env keeps running');
  await screenshot(page, 'play-continuous-bad-gravity');
  assert.deepEqual(errors, []);
});

test('on a phone: crisp canvases, no sideways scrolling, the HUD under the scene, touch buttons fly', async () => {
  const phone = await openPage(shared.server, { device: { viewport: { width: 390, height: 844 }, deviceScaleFactor: 2, isMobile: true, hasTouch: true } });
  try {
    const { page, errors } = phone;
    const layout = await page.evaluate(() => {
      const box = (el) => el.getBoundingClientRect();
      const view = document.getElementById('view');
      const chart = document.getElementById('chart');
      return {
        dpr: devicePixelRatio, innerWidth, scrollWidth: document.scrollingElement.scrollWidth,
        view: [view.width, view.height, box(view).width, box(view).height],
        chart: [chart.width, chart.height, box(chart).width, box(chart).height],
        viewBottom: box(view).bottom, hudTop: box(document.getElementById('hud')).top,
        touch: getComputedStyle(document.querySelector('.touch')).display,
      };
    });
    // One canvas pixel per screen pixel: a backing store at CSS size would be blurred 2x.
    for (const [w, h, cssW, cssH] of [layout.view, layout.chart]) {
      assert.ok(Math.abs(w - cssW * layout.dpr) <= 1 && Math.abs(h - cssH * layout.dpr) <= 1, `canvas ${w}x${h} for ${cssW}x${cssH} CSS px at ratio ${layout.dpr}`);
    }
    assert.ok(layout.scrollWidth <= layout.innerWidth, `page is ${layout.scrollWidth} px wide on a ${layout.innerWidth} px screen`);
    assert.ok(layout.hudTop >= layout.viewBottom - 1, `HUD at ${layout.hudTop} covers the scene (canvas ends at ${layout.viewBottom})`);
    assert.equal(layout.touch, 'flex');

    await page.evaluate(() => window.lunarLab.flight.reset(7));
    const before = await page.evaluate(() => ({ vy: window.lunarLab.flight.obs[3], steps: window.lunarLab.flight.stepsDone }));
    const up = page.locator('.thruster[data-key="up"]');
    await up.dispatchEvent('pointerdown');
    await page.waitForFunction((s) => window.lunarLab.flight.stepsDone >= s + 30, before.steps);
    const vy = await page.evaluate(() => window.lunarLab.flight.obs[3]);
    await screenshot(page, 'mobile-main-engine', { fullPage: false });
    await up.dispatchEvent('pointerup');
    assert.ok(vy > before.vy + 0.1, `vy went ${before.vy.toFixed(3)} -> ${vy.toFixed(3)} with the touch button held`);
    assert.deepEqual(errors, []);
  } finally {
    await phone.close();
  }
});
