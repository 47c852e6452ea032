// The page's messages (toasts): at most three rows at once, the earlier ones collapsed into one
// row that counts them, a repeated message counted instead of stacked, and none over a control.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { sharedPage, waitUntilReady, screenshot } from './harness.js';

const shared = sharedPage();

// What is on screen of the messages, and every visible control outside them that a message's box
// overlaps (at the top of the page).
const layout = (page) => page.evaluate(() => {
  const shown = [...document.querySelectorAll('#messages > .message')].filter((m) => !m.hidden && m.getClientRects().length);
  const boxes = shown.map((m) => m.getBoundingClientRect());
  const controls = [...document.querySelectorAll('button, input, select, textarea, summary, label.button, canvas, a[href]')]
    .filter((c) => !c.closest('#messages') && c.getClientRects().length && getComputedStyle(c).visibility !== 'hidden');
  const covered = [];
  for (const c of controls) {
    const r = c.getBoundingClientRect();
    if (r.width === 0 || r.height === 0) continue;
    for (const b of boxes) {
      if (r.left < b.right && b.left < r.right && r.top < b.bottom && b.top < r.bottom) {
        covered.push(`${c.tagName.toLowerCase()}#${c.id || ''}.${c.className || ''} "${(c.textContent || c.value || '').trim().slice(0, 30)}"`);
        break;
      }
    }
  }
  return {
    texts: shown.map((m) => m.querySelector('span').textContent),
    kinds: shown.map((m) => m.dataset.kind || 'more'),
    more: document.querySelector('#messages > .message.more')?.dataset.count ?? null,
    all: document.querySelectorAll('#messages > .message:not(.more)').length,
    covered,
  };
});

const notify = (page, items) => page.evaluate(async (items) => {
  const { notify } = await import(new URL('dom.js', document.baseURI).href);
  for (const [text, kind] of items) notify(text, kind);
}, items);

test('ten errors at once: three rows, the newest two and a row counting the eight before; none over a control', async () => {
  const { page, errors } = shared.session;
  await waitUntilReady(page);
  await page.evaluate(() => document.querySelectorAll('#messages > .message').forEach((m) => m.remove()));
  const long = 'went wrong, with a long explanation of what happened, why, and what to do about it now';
  await notify(page, Array.from({ length: 10 }, (_, i) => [`Error ${i} ${long}`, 'error']));
  const ten = await layout(page);
  assert.deepEqual(ten.kinds, ['more', 'error', 'error']);
  assert.equal(ten.more, '8');
  assert.match(ten.texts[0], /^8 earlier messages$/);
  assert.deepEqual(ten.texts.slice(1), [`Error 8 ${long}`, `Error 9 ${long}`]);
  assert.equal(ten.all, 10, 'the earlier ones are kept, collapsed');
  assert.deepEqual(ten.covered, [], 'no message covers a control');
  await screenshot(page, 'messages-ten-errors', { fullPage: false });

  // The same message again is counted on the one shown, not added.
  await notify(page, [[`Error 9 ${long}`, 'error'], [`Error 9 ${long}`, 'error']]);
  const repeated = await layout(page);
  assert.equal(repeated.all, 10);
  assert.equal(repeated.texts.at(-1), `Error 9 ${long} (×3)`);

  // "show" lists them all until pressed again; the row's × dismisses the earlier ones.
  await page.click('#messages .message.more button.show');
  assert.equal((await layout(page)).texts.length, 11);
  await page.click('#messages .message.more button.show');
  assert.equal((await layout(page)).texts.length, 3);
  await page.click('#messages .message.more button[aria-label="dismiss the earlier messages"]');
  const dismissed = await layout(page);
  assert.deepEqual(dismissed.texts, [`Error 8 ${long}`, `Error 9 ${long} (×3)`]);
  assert.equal(dismissed.more, null);
  // A message's own × still closes it.
  await page.click('#messages .message.error:last-child button');
  assert.deepEqual((await layout(page)).texts, [`Error 8 ${long}`]);

  // On a phone's width, too, at most three rows and none over a control.
  await page.setViewportSize({ width: 390, height: 800 });
  await notify(page, Array.from({ length: 6 }, (_, i) => [`Phone error ${i} ${long}`, i % 2 ? 'error' : 'info']));
  const phone = await layout(page);
  assert.equal(phone.texts.length, 3);
  assert.deepEqual(phone.covered, [], 'no message covers a control on a phone');
  await screenshot(page, 'messages-phone', { fullPage: false });
  assert.deepEqual(errors, []);
});
