// Learning curves for several runs on one canvas: episode returns (dots), their moving mean (line),
// the periodic greedy evaluation (dashed line with a mean ± std band), the "solved" line (the module's `solved_return`), and
// the training loss below on a log scale. An experiment (several seeds of one configuration,
// www/experiment.js) is drawn as a group: the median of its runs' greedy evaluations (solid line)
// with their interquartile band, its runs' own series hidden unless asked for. Our own ~200 lines rather than
// a library: it needs two panels sharing an x axis, a moving mean and a fixed reference line,
// draws at most a few thousand points, and so stays within the page's no-build, self-origin rules.
// A run on reshaped reward weights is marked in the legend: its evaluations (and an experiment's
// band of such runs) are Gymnasium's return, as the page hands them over; its dots and moving
// mean stay its reshaped training returns, the only view of its learning between evaluations,
// and the legend says that they are.

import { observePixelSize } from './render.js';

const MEAN_WINDOW = 20;
// New points are drawn at most this often: a full redraw per progress message (several a second
// per run, several runs) is main-thread time the animation needs more than the curve does.
const DATA_REDRAW_MS = 250;

export const RUN_COLOURS = ['#8a74f0', '#3ccf8e', '#f2a541', '#4cc3ff', '#ff6b9a', '#d4e157', '#b388ff', '#ff8a65'];

export class Chart {
  // `solvedReturn`: the score a greedy evaluation counts as solved (`Agent.registry()`).
  constructor(canvas, legend, solvedReturn) {
    this.canvas = canvas;
    this.solved = solvedReturn;
    this.legend = legend;
    // Opaque: the compositor then copies the chart instead of blending it over the page, which is
    // half of its per-frame cost where compositing is done in software. The fill colour is the
    // canvas's own CSS background, read once.
    this.ctx = canvas.getContext('2d', { alpha: false });
    this.background = getComputedStyle(canvas).backgroundColor || '#161a30';
    this.series = new Map();
    this.groups = new Map();       // key -> { label, colour, band: [{ at, runs, median, q25, q75 }] }
    this.pending = false;
    this.drawnAt = -Infinity;
    this.size = null;
    // The observer hands over the size, so drawing never asks for layout (getBoundingClientRect in
    // a frame callback forces a synchronous layout of the whole page).
    observePixelSize(canvas, (size) => { this.size = size; this.requestDraw(true); });
  }

  // `hidden`: kept but not drawn (an experiment's run while its group shows the band).
  // `reshaped`: the run trains on reshaped reward weights (its evaluations are handed over as
  // Gymnasium's return, its episode returns are the reshaped ones).
  addSeries(id, label, colour, { hidden = false, reshaped = false } = {}) {
    this.series.set(id, { label, colour, hidden, reshaped, returns: [], means: [], losses: [], evals: [] });
    this.renderLegend();
    this.requestDraw();
  }

  setHidden(id, hidden) {
    const s = this.series.get(id);
    if (s && s.hidden !== hidden) { s.hidden = hidden; this.renderLegend(); this.requestDraw(); }
  }

  // An experiment's curve: `band` rows as the module's `experiment_curve` computes them.
  // `reshaped`: its runs train on reshaped weights (the band is of their Gymnasium returns).
  setGroup(key, label, colour, band, { reshaped = false } = {}) {
    this.groups.set(key, { label, colour, band: band || [], reshaped });
    this.renderLegend();
    this.requestDraw(false);
  }

  removeGroup(key) {
    if (this.groups.delete(key)) { this.renderLegend(); this.requestDraw(); }
  }

  // What an experiment's band shows, for the tests and the curious: rows drawn per group.
  bandRows(key) {
    const g = this.groups.get(key);
    return g ? g.band.length : 0;
  }

  removeSeries(id) {
    this.series.delete(id);
    this.renderLegend();
    this.requestDraw();
  }

  setLabel(id, label) {
    const s = this.series.get(id);
    if (s) { s.label = label; this.renderLegend(); }
  }

  // returns: [[step, episodeReturn], ...]; losses: [[step, loss], ...]
  add(id, returns = [], losses = []) {
    const s = this.series.get(id);
    if (!s) return;
    for (const [step, ret] of returns) {
      if (!Number.isFinite(ret)) continue;
      s.returns.push([step, ret]);
      const from = Math.max(0, s.returns.length - MEAN_WINDOW);
      let total = 0;
      for (let i = from; i < s.returns.length; i++) total += s.returns[i][1];
      s.means.push([step, total / (s.returns.length - from)]);
    }
    for (const [step, loss] of losses) if (Number.isFinite(loss) && loss > 0) s.losses.push([step, loss]);
    this.requestDraw(false);
  }

  // evals: [[step, mean, std], ...] of the run's periodic greedy evaluations.
  addEvals(id, evals = []) {
    const s = this.series.get(id);
    if (!s) return;
    for (const e of evals) if (Number.isFinite(e[1])) s.evals.push(e);
    this.requestDraw(false);
  }

  // The latest evaluation drawn for a run, [at, mean, std], or null: what the dashed line ends on.
  lastEval(id) {
    const s = this.series.get(id);
    return s && s.evals.length ? s.evals[s.evals.length - 1] : null;
  }

  evalCount() {
    let n = 0;
    for (const s of this.series.values()) n += s.evals.length;
    return n;
  }

  // The latest moving mean of a run, or null before its first episode.
  latestMean(id) {
    const s = this.series.get(id);
    return s && s.means.length ? s.means[s.means.length - 1][1] : null;
  }

  pointCount() {
    let n = 0;
    for (const s of this.series.values()) n += s.returns.length;
    return n;
  }

  // Drawing is coalesced into one animation frame however many progress messages arrive, and new
  // data waits until DATA_REDRAW_MS have passed since the last drawing; a resize or a new series
  // (`now`) asks for the next frame, unless a drawing is already on its way.
  requestDraw(now = true) {
    if (this.pending) return;
    this.pending = true;
    const wait = Math.max(0, this.drawnAt + DATA_REDRAW_MS - performance.now());
    const frame = () => requestAnimationFrame(() => {
      this.pending = false;
      this.draw();
    });
    if (now || wait === 0) frame();
    else setTimeout(() => frame(), wait);
  }

  renderLegend() {
    const shown = [...this.groups.values(), ...[...this.series.values()].filter((s) => !s.hidden)];
    const items = shown.map((s) => {
      const el = document.createElement('span');
      const sw = document.createElement('span');
      sw.className = 'swatch';
      sw.style.background = s.colour;
      el.append(sw, s.label);
      if (s.reshaped) {
        const mark = document.createElement('span');
        mark.className = 'reshaped-mark';
        mark.textContent = s.band ? ' (reshaped reward: band of Gymnasium\'s return)' : ' (reshaped reward: dots and line reshaped, dashed Gymnasium\'s return)';
        el.append(mark);
      }
      return el;
    });
    const keys = [];
    if ([...this.series.values()].some((s) => !s.hidden)) keys.push('dots: training episodes · line: their moving mean · dashed with band: greedy evaluation, mean ± std');
    if (this.groups.size) keys.push('thick line with band: an experiment\'s median greedy evaluation over its seeds, band from the 25th to the 75th percentile');
    if (shown.some((s) => s.reshaped)) keys.push('a run on a reshaped reward: its evaluations are scored on Gymnasium\'s return, so they compare with every other run; its training episodes are on the reward it trains on');
    for (const text of keys) {
      const key = document.createElement('span');
      key.className = 'key';
      key.textContent = text;
      items.push(key);
    }
    this.legend.replaceChildren(...items);
  }

  draw() {
    if (!this.size) return;           // not laid out yet: the observer draws once it is
    this.drawnAt = performance.now();
    const { width: W, height: H, cssWidth: w, cssHeight: h } = this.size;
    if (!(w > 0 && h > 0)) return;
    if (this.canvas.width !== W || this.canvas.height !== H) { this.canvas.width = W; this.canvas.height = H; }
    const ctx = this.ctx;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.fillStyle = this.background;
    ctx.fillRect(0, 0, W, H);
    ctx.scale(W / w, H / h);
    const left = 52, right = 12, top = 10, gap = 26, bottom = 22;
    const plotW = Math.max(10, w - left - right);
    const upperH = Math.max(10, (h - top - gap - bottom) * 0.68);
    const lowerH = Math.max(10, h - top - gap - bottom - upperH);
    const upper = { x: left, y: top, w: plotW, h: upperH };
    const lower = { x: left, y: top + upperH + gap, w: plotW, h: lowerH };

    const all = [...this.series.values()].filter((s) => !s.hidden);
    const groups = [...this.groups.values()];
    let maxStep = 1, lo = -300, hi = 300, lossLo = Infinity, lossHi = -Infinity;
    for (const s of all) {
      for (const [x, y] of s.returns) { maxStep = Math.max(maxStep, x); lo = Math.min(lo, y); hi = Math.max(hi, y); }
      for (const [x, l] of s.losses) { maxStep = Math.max(maxStep, x); lossLo = Math.min(lossLo, l); lossHi = Math.max(lossHi, l); }
      for (const [x, m, sd] of s.evals) { maxStep = Math.max(maxStep, x); lo = Math.min(lo, m - sd); hi = Math.max(hi, m + sd); }
    }
    for (const g of groups) {
      for (const r of g.band) { maxStep = Math.max(maxStep, r.at); lo = Math.min(lo, r.q25); hi = Math.max(hi, r.q75); }
    }
    lo = Math.max(lo, -1000); hi = Math.min(hi, 400);
    const xOf = (x) => left + (x / maxStep) * plotW;
    const yOf = (y) => upper.y + upper.h - ((Math.min(Math.max(y, lo), hi) - lo) / (hi - lo)) * upper.h;

    ctx.font = '11px system-ui, sans-serif';
    ctx.textBaseline = 'middle';
    // Grid and axis labels for returns.
    ctx.strokeStyle = '#2b3157';
    ctx.fillStyle = '#9aa0bd';
    ctx.lineWidth = 1;
    for (const tick of niceTicks(lo, hi, 5)) {
      const y = yOf(tick);
      ctx.beginPath(); ctx.moveTo(left, y); ctx.lineTo(left + plotW, y); ctx.stroke();
      ctx.textAlign = 'right';
      ctx.fillText(String(tick), left - 6, y);
    }
    ctx.save();
    ctx.translate(12, upper.y + upper.h / 2); ctx.rotate(-Math.PI / 2);
    ctx.textAlign = 'center'; ctx.fillText('episode return', 0, 0);
    ctx.restore();

    // The "solved" threshold.
    const solved = this.solved;
    if (Number.isFinite(solved) && solved >= lo && solved <= hi) {
      ctx.save();
      ctx.setLineDash([6, 4]);
      ctx.strokeStyle = '#3ccf8e';
      ctx.beginPath(); ctx.moveTo(left, yOf(solved)); ctx.lineTo(left + plotW, yOf(solved)); ctx.stroke();
      ctx.restore();
      ctx.fillStyle = '#3ccf8e'; ctx.textAlign = 'left';
      ctx.fillText(`${solved} = solved`, left + 4, yOf(solved) - 8);
    }

    for (const s of all) {
      ctx.fillStyle = s.colour + '77';
      forEachDistinctPixel(s.returns, xOf, yOf, (px, py) => ctx.fillRect(px - 1.5, py - 1.5, 3, 3));
      line(ctx, s.means, xOf, yOf, s.colour, 2.2);
      evalBand(ctx, s, xOf, yOf);
    }
    for (const g of groups) groupBand(ctx, g, xOf, yOf);

    // Loss panel (log scale: losses of different agents differ by orders of magnitude).
    ctx.strokeStyle = '#2b3157';
    ctx.strokeRect(lower.x, lower.y, lower.w, lower.h);
    ctx.fillStyle = '#9aa0bd'; ctx.textAlign = 'right';
    if (lossHi > 0 && Number.isFinite(lossLo)) {
      // At least one decade tall, so a nearly flat loss is a visible line, not a border.
      const mid = (Math.log10(lossLo) + Math.log10(lossHi)) / 2;
      const a = Math.min(Math.log10(lossLo), mid - 0.5), b = Math.max(Math.log10(lossHi), mid + 0.5);
      const lyOf = (l) => lower.y + lower.h - ((Math.log10(l) - a) / (b - a)) * lower.h;
      ctx.fillText(fmt(10 ** b), left - 6, lower.y + 4);
      ctx.fillText(fmt(10 ** a), left - 6, lower.y + lower.h - 4);
      for (const s of all) {
        line(ctx, s.losses, xOf, lyOf, s.colour, 1.2);
        if (s.losses.length === 1) { ctx.fillStyle = s.colour; ctx.fillRect(xOf(s.losses[0][0]) - 2, lyOf(s.losses[0][1]) - 2, 4, 4); }
      }
      ctx.fillStyle = '#9aa0bd';
    } else if (all.some((s) => s.returns.length) && !groups.length) {
      ctx.textAlign = 'center';
      ctx.fillText('the loss appears after the first update', lower.x + lower.w / 2, lower.y + lower.h / 2);
    }
    ctx.save();
    ctx.translate(12, lower.y + lower.h / 2); ctx.rotate(-Math.PI / 2);
    ctx.textAlign = 'center'; ctx.fillText('loss (log)', 0, 0);
    ctx.restore();

    // Shared x axis: env steps.
    ctx.textAlign = 'center';
    for (const tick of maxStep > 1 ? niceTicks(0, maxStep, 6) : []) {
      ctx.fillText(fmtSteps(tick), xOf(tick), lower.y + lower.h + 12);
    }
    ctx.textAlign = 'right';
    ctx.fillText('env steps →', left + plotW, lower.y - 8);
    if (!groups.some((g) => g.band.length) && (!all.length || !all.some((s) => s.returns.length))) {
      // Shrunk to fit a phone's plot width, and placed between grid lines rather than on the 0 line.
      const text = all.length ? 'Training: each return appears as its episode ends.' : 'Start a training run: its episode returns appear here.';
      ctx.font = '13px system-ui, sans-serif';
      const size = Math.max(9, Math.min(13, 13 * (plotW - 16) / ctx.measureText(text).width));
      ctx.font = `${size.toFixed(1)}px system-ui, sans-serif`;
      ctx.fillStyle = '#9aa0bd'; ctx.textAlign = 'center';
      ctx.fillText(text, left + plotW / 2, yOf(-100));
    }
  }
}

// A long run has tens of thousands of episodes but the plot is a few hundred pixels wide: the
// drawing cost must follow the pixels, not the points, or each redraw of a long run becomes a
// main-thread stall. Returns are drawn once per occupied pixel, lines through at most four
// vertices per pixel column (the first, lowest, highest and last point in it), which draws the
// same picture as every vertex would.
function forEachDistinctPixel(pts, xOf, yOf, visit) {
  const seen = new Set();
  for (const [x, y] of pts) {
    const px = Math.round(xOf(x)), py = Math.round(yOf(y));
    const key = px * 65536 + py;
    if (seen.has(key)) continue;
    seen.add(key);
    visit(px, py);
  }
}

// Calls `visit(px, py)` for the kept vertices in order. Per column only indices are tracked; the
// pixel coordinates of the up-to-four kept points are recomputed when the column closes.
function forEachColumnExtreme(pts, xOf, yOf, visit) {
  let column = null, first = 0, low = 0, high = 0, lowY = 0, highY = 0, last = 0;
  const flush = () => {
    const kept = [first, low, high, last].sort((a, b) => a - b);
    for (let k = 0; k < 4; k++) if (k === 0 || kept[k] !== kept[k - 1]) visit(xOf(pts[kept[k]][0]), yOf(pts[kept[k]][1]));
  };
  for (let i = 0; i < pts.length; i++) {
    const c = Math.round(xOf(pts[i][0]));
    const py = yOf(pts[i][1]);
    if (c !== column) {
      if (column !== null) flush();
      column = c; first = low = high = last = i; lowY = highY = py;
      continue;
    }
    if (py < lowY) { low = i; lowY = py; }
    if (py > highY) { high = i; highY = py; }
    last = i;
  }
  if (column !== null) flush();
}

function line(ctx, pts, xOf, yOf, colour, width) {
  if (pts.length < 2) return;
  ctx.strokeStyle = colour;
  ctx.lineWidth = width;
  ctx.beginPath();
  let started = false;
  forEachColumnExtreme(pts, xOf, yOf, (px, py) => {
    if (started) ctx.lineTo(px, py); else { ctx.moveTo(px, py); started = true; }
  });
  ctx.stroke();
}

// The greedy evaluations: a translucent mean ± std band, a dashed line through the means and a
// ring at each evaluation (a few dozen points per run, so no decimation is needed).
function evalBand(ctx, s, xOf, yOf) {
  const pts = s.evals;
  if (!pts.length) return;
  ctx.save();
  if (pts.length > 1) {
    ctx.fillStyle = s.colour + '33';
    ctx.beginPath();
    pts.forEach(([x, m, sd], i) => (i ? ctx.lineTo(xOf(x), yOf(m + sd)) : ctx.moveTo(xOf(x), yOf(m + sd))));
    for (let i = pts.length - 1; i >= 0; i--) ctx.lineTo(xOf(pts[i][0]), yOf(pts[i][1] - pts[i][2]));
    ctx.closePath();
    ctx.fill();
    ctx.setLineDash([5, 3]);
    ctx.strokeStyle = s.colour;
    ctx.lineWidth = 1.6;
    ctx.beginPath();
    pts.forEach(([x, m], i) => (i ? ctx.lineTo(xOf(x), yOf(m)) : ctx.moveTo(xOf(x), yOf(m))));
    ctx.stroke();
    ctx.setLineDash([]);
  }
  ctx.strokeStyle = '#ffffff';
  ctx.fillStyle = s.colour;
  ctx.lineWidth = 1.2;
  for (const [x, m] of pts) {
    ctx.beginPath();
    ctx.arc(xOf(x), yOf(m), 3.2, 0, 2 * Math.PI);
    ctx.fill();
    ctx.stroke();
  }
  ctx.restore();
}

// An experiment: the interquartile band of its runs' evaluations, the median through it and a
// dot at each evaluation (filled once every run has reached it, hollow while some are behind).
function groupBand(ctx, g, xOf, yOf) {
  const rows = g.band;
  if (!rows.length) return;
  ctx.save();
  if (rows.length > 1) {
    ctx.fillStyle = g.colour + '44';
    ctx.beginPath();
    rows.forEach((r, i) => (i ? ctx.lineTo(xOf(r.at), yOf(r.q75)) : ctx.moveTo(xOf(r.at), yOf(r.q75))));
    for (let i = rows.length - 1; i >= 0; i--) ctx.lineTo(xOf(rows[i].at), yOf(rows[i].q25));
    ctx.closePath();
    ctx.fill();
    ctx.strokeStyle = g.colour;
    ctx.lineWidth = 2.6;
    ctx.beginPath();
    rows.forEach((r, i) => (i ? ctx.lineTo(xOf(r.at), yOf(r.median)) : ctx.moveTo(xOf(r.at), yOf(r.median))));
    ctx.stroke();
  }
  const most = Math.max(...rows.map((r) => r.runs));
  ctx.lineWidth = 1.4;
  for (const r of rows) {
    ctx.beginPath();
    ctx.arc(xOf(r.at), yOf(r.median), 3.6, 0, 2 * Math.PI);
    ctx.fillStyle = r.runs === most ? g.colour : '#161a30';
    ctx.strokeStyle = g.colour;
    ctx.fill();
    ctx.stroke();
  }
  ctx.restore();
}

function niceTicks(lo, hi, count) {
  const span = hi - lo;
  if (!(span > 0)) return [lo];
  const raw = span / count;
  const mag = 10 ** Math.floor(Math.log10(raw));
  const step = [1, 2, 5, 10].map((m) => m * mag).find((s) => s >= raw) || raw;
  const out = [];
  for (let t = Math.ceil(lo / step) * step; t <= hi + 1e-9; t += step) out.push(Math.round(t * 1e6) / 1e6);
  return out;
}

const fmt = (v) => (v >= 100 || v < 0.01 ? v.toExponential(0) : v.toPrecision(2));
const fmtSteps = (v) => (v >= 1e6 ? `${v / 1e6}M` : v >= 1e3 ? `${v / 1e3}k` : String(v));
