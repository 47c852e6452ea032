// The timeline under the canvas: one strip for the flight on screen (the one being flown, or a
// recorded one brought back from the demonstrations list) with who acted at each step, the reward
// of each step (split into its terms where the module reports them), the left-out stretches and
// the outcome at the end. Dragging it, or Shift+←/→ (Shift+Ctrl: ten steps), puts the flight back
// to that step: the module restores the env (Env.seek), this file only draws and asks.

import { $, notify, errorText } from './dom.js';

const ACTOR_COLOURS = { expert: '#6cb4ff', human: '#ffb347', policy: '#b48cff' };
const TAKE_OVER_COLOUR = '#ff7a45';
// The colour of each group of terms; the groups and their terms are the module's
// (env_info().reward_terms, each term's `group`).
const GROUP_COLOURS = { shaping: '#58c48a', fuel: '#e0a030', crash: '#e05050', rest: '#50a0f0' };
const OTHER_GROUP_COLOUR = '#a0a0a0';
const STEPS_PER_KEY = 1;
const STEPS_PER_CTRL_KEY = 10;

// The module's terms grouped as a person reads them: [[group, [term names], colour], ...] in the
// order the groups first appear.
export function termGroups(envInfo) {
  const groups = new Map();
  for (const { name, group } of envInfo.reward_terms) {
    const key = group || name;
    if (!groups.has(key)) groups.set(key, []);
    groups.get(key).push(name);
  }
  return [...groups].map(([group, names]) => [group, names, GROUP_COLOURS[group] || OTHER_GROUP_COLOUR]);
}

// The terms of one step summed per group: [[group, value], ...].
export function groupSums(groups, terms) {
  return groups.map(([group, names]) => [group, names.reduce((s, k) => s + (terms[k] || 0), 0)]);
}

// A flight's totals per group of terms up to step `upTo`, e.g. "rest +100, shaping +142, fuel −24"
// once through termText (the groups that are not zero, largest first); null without terms.
export function termTotals(groups, trace, upTo = trace.length) {
  const totals = new Map(groups.map(([group]) => [group, 0]));
  let any = false;
  for (let t = 0; t < upTo; t++) {
    const terms = trace[t].terms;
    if (!terms) continue;
    any = true;
    for (const [group, v] of groupSums(groups, terms)) totals.set(group, totals.get(group) + v);
  }
  if (!any) return null;
  return [...totals].filter(([, v]) => Math.abs(v) >= 0.05).sort((a, b) => Math.abs(b[1]) - Math.abs(a[1]));
}

const signed = (v, digits) => `${Number(v.toFixed(digits)) < 0 ? '−' : '+'}${Math.abs(v).toFixed(digits)}`;

export function termText(totals) {
  if (!totals) return '';
  return totals.map(([name, v]) => `${name} ${signed(v, Math.abs(v) >= 10 ? 0 : 1)}`).join(', ');
}

export class Timeline {
  // `flight`: the Flight (play.js); `leaveOut()`: the left-out ranges [[start, end], ...] of the
  // flight on screen when it is a demonstration; `markLeaveOut(start, end)`: leaves them out;
  // `putBack(start, end)`: puts left-out steps back into training.
  constructor({ canvas, flight, leaveOut, markLeaveOut, putBack }) {
    this.canvas = canvas;
    this.ctx = canvas.getContext('2d');
    this.flight = flight;
    this.leaveOut = leaveOut;
    this.markLeaveOut = markLeaveOut;
    this.putBack = putBack;
    this.markStart = null;
    this.drawnAt = -1;
    this.bindPointer();
    this.bindButtons();
    flight.timeline = this;
    this.changed();
  }

  get steps() { return this.flight.trace.length; }

  // Step index under a pointer x.
  stepAt(clientX) {
    const r = this.canvas.getBoundingClientRect();
    const f = Math.min(1, Math.max(0, (clientX - r.left) / r.width));
    return Math.round(f * this.steps);
  }

  bindPointer() {
    let dragging = false;
    const to = (e) => { if (this.steps) this.flight.scrubTo(this.stepAt(e.clientX)); };
    this.canvas.addEventListener('pointerdown', (e) => {
      e.preventDefault();
      dragging = true;
      this.canvas.setPointerCapture?.(e.pointerId);
      to(e);
    });
    this.canvas.addEventListener('pointermove', (e) => { if (dragging) to(e); });
    const stop = () => { dragging = false; };
    this.canvas.addEventListener('pointerup', stop);
    this.canvas.addEventListener('pointercancel', stop);
  }

  // Shift+←/→: one step (with Ctrl: ten), handled before the flying keys (play.js asks).
  handleKey(e) {
    if (!e.shiftKey || (e.code !== 'ArrowLeft' && e.code !== 'ArrowRight')) return false;
    e.preventDefault();
    if (!this.steps) return true;
    const by = (e.ctrlKey || e.metaKey ? STEPS_PER_CTRL_KEY : STEPS_PER_KEY) * (e.code === 'ArrowLeft' ? -1 : 1);
    const from = this.flight.scrub ?? this.flight.trace.length;
    this.flight.scrubTo(from + by);
    return true;
  }

  bindButtons() {
    $('retry-you').onclick = () => this.retry('you');
    $('retry-pilot').onclick = () => this.retry('pilot');
    $('replay').onclick = () => this.flight.toggleReplay();
    $('leave-out').onclick = () => this.leaveOutClick();
  }

  // Returns whether the flight flies on.
  retry(who) {
    try {
      this.flight.retryFromHere(who);
      return true;
    } catch (err) {
      notify(`Cannot fly on from here: ${errorText(err)}`, 'error');
      return false;
    }
  }

  // The left-out range the cursor is in (its ends included), or null.
  leftOutAt(k) {
    if (k === null || this.markStart !== null) return null;
    return (this.leaveOut() || []).find(([a, b]) => k >= a && k <= b) || null;
  }

  leaveOutClick() {
    const k = this.flight.scrub;
    if (k === null) return;
    const inside = this.leftOutAt(k);
    if (inside) {
      this.putBack(inside[0], inside[1]);
    } else if (this.markStart === null) {
      this.markStart = k;
    } else {
      const [a, b] = [Math.min(this.markStart, k), Math.max(this.markStart, k)];
      this.markStart = null;
      if (b > a) this.markLeaveOut(a, b);
    }
    this.changed();
  }

  // The flight's steps or the cursor moved.
  changed() {
    this.renderBar();
    this.draw();
  }

  renderBar() {
    const f = this.flight;
    const n = this.steps;
    const scrubbed = f.scrub !== null;
    const box = $('timeline-box');
    box.dataset.steps = String(n);
    box.dataset.position = String(scrubbed ? f.scrub : n);
    box.dataset.scrubbed = String(scrubbed);
    const pos = $('timeline-pos');
    const at = scrubbed ? `step ${f.scrub} of ${n}` : `${n} steps`;
    const end = f.finalOutcome ? ` · ${f.finalOutcome}` : '';
    const text = `${f.viewLabel ? `${f.viewLabel} · ` : ''}${at}${end}${f.branchFrom ? ` · retry from step ${f.branchFrom.step}` : ''}`;
    if (pos.textContent !== text) pos.textContent = text;
    const canFlyOn = scrubbed && f.scrub < n + (f.finalOutcome ? 0 : 1);
    $('retry-you').disabled = !canFlyOn;
    $('retry-pilot').disabled = !canFlyOn || f.pilot.kind === 'human';
    $('retry-pilot').textContent = `Retry from here: ${f.pilot.kind === 'heuristic' ? 'heuristic' : f.pilot.kind === 'policy' ? 'agent' : 'pilot'}`;
    $('replay').disabled = !scrubbed || f.scrub >= n;
    $('replay').textContent = f.replaying ? 'Stop' : 'Play recording';
    const leave = $('leave-out');
    leave.disabled = !scrubbed || f.demoId === null;
    const inside = f.demoId === null ? null : this.leftOutAt(f.scrub);
    leave.textContent = inside ? `Put back steps ${inside[0]}–${inside[1]}` : this.markStart === null ? 'Leave out from here' : `…to here (from ${this.markStart})`;
    leave.dataset.action = inside ? 'put-back' : 'leave-out';
    leave.title = f.demoId === null ? 'only a flight in your demonstrations can have steps left out'
      : inside ? 'these steps are trained on again' : 'these steps are not trained on';
    const totals = termText(termTotals(f.termGroups, f.trace, scrubbed ? f.scrub : n));
    const t = $('timeline-terms');
    if (t.textContent !== totals) t.textContent = totals;
  }

  draw() {
    const c = this.canvas;
    const dpr = window.devicePixelRatio || 1;
    const w = Math.max(1, Math.round(c.clientWidth * dpr));
    const h = Math.max(1, Math.round(c.clientHeight * dpr));
    if (c.width !== w || c.height !== h) { c.width = w; c.height = h; }
    // The strip changes only with the flight's steps and marks; a scrub moves only the cursor,
    // drawn over a copy of the strip.
    const leaveOut = this.leaveOut() || [];
    const branch = this.flight.branchFrom;
    const key = `${this.flight.trace.length}|${w}|${h}|${JSON.stringify(leaveOut)}|${this.markStart}|${branch ? branch.step : ''}|${this.flight.finalOutcome}`;
    if (!this.strip || this.stripKey !== key) {
      this.strip = this.strip || document.createElement('canvas');
      this.strip.width = w;
      this.strip.height = h;
      this.drawStrip(this.strip.getContext('2d'), w, h, dpr, leaveOut, branch);
      this.stripKey = key;
    }
    const ctx = this.ctx;
    ctx.clearRect(0, 0, w, h);
    ctx.drawImage(this.strip, 0, 0);
    const n = this.flight.trace.length;
    const k = this.flight.scrub;
    if (k !== null && n) {
      ctx.fillStyle = '#ffe066';
      ctx.fillRect(Math.min(w - 2 * dpr, (k / n) * w) - dpr, 0, 2 * dpr, h);
    }
  }

  drawStrip(ctx, w, h, dpr, leaveOut, branch) {
    const trace = this.flight.trace;
    const groups = this.flight.termGroups;
    const n = trace.length;
    ctx.clearRect(0, 0, w, h);
    ctx.fillStyle = '#0d1220';
    ctx.fillRect(0, 0, w, h);
    if (!n) return;
    const x = (k) => (k / n) * w;
    const band = Math.round(8 * dpr);
    // Who acted: one colour per actor, take-overs in their own.
    for (let t = 0; t < n; t++) {
      const s = trace[t];
      ctx.fillStyle = s.takeOver ? TAKE_OVER_COLOUR : ACTOR_COLOURS[s.actor] || '#888';
      ctx.fillRect(x(t), 0, Math.max(1, x(t + 1) - x(t)), band);
    }
    // The reward per step, stacked by terms when there are terms: up positive, down negative.
    // A square-root scale, so that the ±100 of a landing or a crash does not flatten the rest.
    const mid = band + (h - band) / 2;
    const half = (h - band) / 2 - 2 * dpr;
    const scale = (v) => Math.sign(v) * Math.min(1, Math.sqrt(Math.abs(v) / 100)) * half;
    for (let t = 0; t < n; t++) {
      const s = trace[t];
      const x0 = x(t);
      const bw = Math.max(1, x(t + 1) - x0);
      if (s.terms) {
        let up = 0;
        let down = 0;
        for (const [, names, colour] of groups) {
          const v = names.reduce((a, k) => a + (s.terms[k] || 0), 0);
          if (!v) continue;
          ctx.fillStyle = colour;
          if (v > 0) { const y0 = scale(up); up += v; const y1 = scale(up); ctx.fillRect(x0, mid - y1, bw, y1 - y0); }
          else { const y0 = scale(down); down += v; const y1 = scale(down); ctx.fillRect(x0, mid - y0, bw, y0 - y1); }
        }
      } else {
        const y = scale(s.reward);
        ctx.fillStyle = s.reward >= 0 ? '#58c48a' : '#e05050';
        ctx.fillRect(x0, y >= 0 ? mid - y : mid, bw, Math.max(1, Math.abs(y)));
      }
    }
    ctx.fillStyle = 'rgba(255,255,255,0.25)';
    ctx.fillRect(0, mid, w, Math.max(1, dpr));
    // Left-out stretches: greyed over.
    for (const [a, b] of leaveOut) {
      ctx.fillStyle = 'rgba(160,160,160,0.55)';
      ctx.fillRect(x(a), 0, x(b) - x(a), h);
    }
    if (this.markStart !== null) {
      ctx.fillStyle = 'rgba(255,255,255,0.8)';
      ctx.fillRect(x(this.markStart), 0, Math.max(1, dpr), h);
    }
    // The branch point of a retry.
    if (branch) {
      ctx.fillStyle = '#ffffff';
      ctx.beginPath();
      ctx.moveTo(x(branch.step), band);
      ctx.lineTo(x(branch.step) - 5 * dpr, band + 7 * dpr);
      ctx.lineTo(x(branch.step) + 5 * dpr, band + 7 * dpr);
      ctx.fill();
    }
    // The outcome at the end.
    const outcome = this.flight.finalOutcome;
    if (outcome) {
      const kind = this.flight.outcomes.get(outcome)?.kind;
      ctx.fillStyle = kind === 'success' ? '#58c48a' : kind === 'neither' ? '#c0c0c0' : '#e05050';
      ctx.fillRect(w - 4 * dpr, 0, 4 * dpr, h);
    }
  }
}
