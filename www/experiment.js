// An experiment: one agent configuration trained over several seeds (s, s+1, …), each seed a Run
// of its own (www/run.js) in its own worker. Its card holds its runs' cards and shows the
// aggregate; the chart draws it as the median of its runs' greedy evaluations with their
// interquartile band. Every figure is the module's (`experiment_summary`: the IQM with its seeded
// bootstrap interval, the share solved, the work to 200 with the runs that never got there
// counted; `experiment_curve`: the band): this file only lays them out.

import { errorText, plural } from './dom.js';

// The card and the band follow new evaluations at most this often (a bootstrap per refresh).
const REFRESH_MS = 400;

export class Experiment {
  // `seeds`: how many runs; `firstSeed`: the first one's training seed (the others follow it).
  constructor(trainer, { id, label, kindId, colour, seeds, firstSeed, startedAt = Date.now() }) {
    Object.assign(this, { trainer, id, label, kindId, colour, seeds, firstSeed, startedAt });
    this.members = [];
    this.showRuns = false;
    this.summary = null;
    this.band = [];
    this.error = null;
    this.buildCard();
    trainer.chart.setGroup(this.key, this.title(), colour, []);
  }

  get key() { return `experiment:${this.id}`; }

  title() { return `${this.label} × ${plural(this.seeds, 'seed')}`; }

  // What each run's saved record carries about its experiment, so a reload rebuilds it.
  meta() {
    const { id, label, kindId, colour, seeds, firstSeed, startedAt } = this;
    return { id, label, kindId, colour, seeds, firstSeed, startedAt };
  }

  add(run) {
    this.members.push(run);
    this.members.sort((a, b) => a.seed - b.seed);
    this.changed();
  }

  // A run's card goes into the experiment's card, in seed order.
  holdCard(card, seed) {
    card.dataset.seed = String(seed);
    const box = this.card.querySelector('.members');
    const after = [...box.children].find((c) => Number(c.dataset.seed) > seed);
    box.insertBefore(card, after || null);
  }

  detach(run) {
    this.members = this.members.filter((r) => r !== run);
    if (!this.members.length) this.remove(false);
    else this.changed();
  }

  // The runs as the module's experiment functions take them: each run with at least one
  // evaluation (its latest counts as its final one so far).
  records() {
    return this.members.filter((r) => r.evaluations.length).map((r) => ({ seed: r.seed, evaluations: r.evaluations }));
  }

  // Its runs train on reshaped reward weights (they share one env): every figure of it is then of
  // Gymnasium's return, which the runs' evaluation records hold (www/run.js).
  reshaped() { return this.members.some((r) => r.reshaped); }

  finished() { return this.members.length === this.seeds && this.members.every((r) => r.state === 'finished'); }

  // Wall time from the start to the last run's end (null until every run has finished); the time
  // the workers spent training, summed over the runs.
  times() {
    const ends = this.members.map((r) => r.finishedAt);
    const wall = this.finished() && ends.every(Boolean) ? (Math.max(...ends) - this.startedAt) / 1000 : null;
    const train = this.members.reduce((t, r) => t + trainSeconds(r), 0);
    return { wall, train };
  }

  changed() {
    if (this.timer) return;
    this.timer = setTimeout(() => { this.timer = null; this.refresh(); }, REFRESH_MS);
  }

  refresh() {
    if (this.removed) return;
    const runs = this.records();
    this.error = null;
    try {
      this.band = runs.length ? this.trainer.stats.curve(runs) : [];
      this.summary = runs.length ? this.trainer.stats.summary(runs) : null;
    } catch (err) {
      this.error = errorText(err);
      this.summary = null;
    }
    this.trainer.chart.setGroup(this.key, this.title(), this.colour, this.band, { reshaped: this.reshaped() });
    this.render(runs.length);
  }

  // ---- card -------------------------------------------------------------------------------------

  buildCard() {
    const card = document.createElement('div');
    card.className = 'experiment';
    card.dataset.experiment = String(this.id);
    card.style.setProperty('--c', this.colour);
    card.innerHTML = `
      <div class="title"><span class="name"></span><span class="state"></span></div>
      <div class="stats progress-line"></div>
      <div class="aggregate"></div>
      <div class="err" hidden></div>
      <div class="buttons">
        <label class="check small"><input type="checkbox" data-act="show-runs"> runs on the chart</label>
        <button type="button" class="small" data-act="continue" hidden>Continue</button>
        <button type="button" class="small" data-act="stop">Stop all</button>
        <button type="button" class="small danger" data-act="remove">Remove</button>
      </div>
      <details class="members-box"><summary>Runs</summary><div class="members runs"></div></details>`;
    card.querySelector('.name').textContent = this.title();
    const act = (name) => card.querySelector(`[data-act="${name}"]`);
    act('show-runs').onchange = (e) => this.setShowRuns(e.target.checked);
    act('continue').onclick = () => this.trainer.continueExperiment(this);
    act('stop').onclick = () => this.trainer.stopExperiment(this);
    act('remove').onclick = () => this.remove(true);
    this.card = card;
    this.trainer.experimentsBox().prepend(card);
  }

  setShowRuns(show) {
    this.showRuns = show;
    for (const run of this.members) this.trainer.chart.setHidden(run.id, !show);
  }

  remove(withRuns) {
    if (this.removed) return;
    this.removed = true;
    clearTimeout(this.timer);
    if (withRuns) for (const run of [...this.members]) run.remove();
    this.card.remove();
    this.trainer.chart.removeGroup(this.key);
    this.trainer.experimentRemoved(this);
  }

  render(evaluated) {
    const counts = {};
    for (const r of this.members) counts[r.state] = (counts[r.state] || 0) + 1;
    const state = this.finished() ? 'finished'
      : (counts.training || counts.starting || counts.paused) ? 'training'
      : counts.queued ? 'queued' : 'stopped';
    const card = this.card;
    card.dataset.state = state;
    card.querySelector('.state').textContent = state;
    const last = this.firstSeed + this.seeds - 1;
    const parts = [`seeds ${this.firstSeed}–${last}`, ...Object.entries(counts).map(([s, n]) => `${n} ${s}`)];
    const { wall, train } = this.times();
    if (wall !== null) parts.push(`${wall.toFixed(1)} s wall`);
    if (train > 0) parts.push(`${train.toFixed(1)} s training in the workers`);
    card.querySelector('.progress-line').textContent = parts.join(' · ');
    card.querySelector('[data-act="continue"]').hidden = state !== 'stopped';
    card.querySelector('[data-act="stop"]').disabled = state !== 'training' && state !== 'queued';
    const err = card.querySelector('.err');
    err.hidden = !this.error;
    err.textContent = this.error ? `The aggregate could not be computed: ${this.error}` : '';
    const box = card.querySelector('.aggregate');
    const s = this.summary;
    if (!s) {
      box.textContent = 'aggregate: after the first greedy evaluation';
      delete box.dataset.iqm;
      return;
    }
    const which = this.finished() ? 'final evaluations' : `latest evaluations (${evaluated} of ${this.seeds} runs so far)`;
    const score = this.reshaped() ? ' (Gymnasium\'s return; the runs train on a reshaped reward)' : '';
    box.textContent = `IQM of the ${which}${score}: ${formatInterval(s.iqm)} · ${solvedText(s, this.trainer.solvedReturn)} · median steps to ${this.trainer.solvedReturn}: ${toThresholdText(s.env_steps_to_200)}`;
    Object.assign(box.dataset, { iqm: String(s.iqm.estimate), lo: String(s.iqm.lo), hi: String(s.iqm.hi), solvedShare: String(s.solved_share), runs: String(s.runs) });
  }
}

// The time a run's worker spent training up to its latest evaluation (its last Progress may be
// a checkpoint's, which carries no clock figures).
export function trainSeconds(run) {
  const last = run.evaluations[run.evaluations.length - 1];
  return last ? last.train_wall_seconds : 0;
}

// ---- wording shared with the comparison view (www/compare.js) ---------------------------------

// `withLevel`: followed by the confidence level (a table's header may say it instead).
export const formatInterval = (iv, withLevel = true) => `${iv.estimate.toFixed(1)} [${iv.lo.toFixed(1)}, ${iv.hi.toFixed(1)}]${withLevel ? ` (${Math.round(iv.confidence * 100)} % CI)` : ''}`;

export const solvedText = (s, solved) => `${Math.round(s.solved_share * s.runs)} of ${s.runs} ≥ ${solved}`;

// The median of the work to 200 over every run, the ones that never reached it counted as never.
export function toThresholdText(t) {
  if (!t) return 'unknown';
  const reached = `${t.reached} of ${t.runs} reached it`;
  return t.median === null || t.median === undefined ? `not reached (${reached})` : `${Math.round(t.median).toLocaleString()} (${reached})`;
}
