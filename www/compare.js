// The comparison view: two or more experiments (or single runs, an experiment of one seed) on
// one chart, each as its median greedy evaluation with the interquartile band, and a table of
// their aggregates (IQM of the final evaluations with its 95 % bootstrap interval, median steps
// to 200 with the unreached runs counted, share solved, time), a sentence that reads the table
// out, and the table as CSV and JSON. The figures are the module's (`experiment_summary`,
// `experiment_curve`, through the trainer's `stats`); this file lays them out and words them.
// Runs on reshaped reward weights come with their evaluations scored on Gymnasium's return (their
// records hold it, www/run.js), so they rank against the others on the same reward; the table says so.

import { $, download, errorText, plural } from './dom.js';
import { Chart } from './chart.js';
import { formatInterval, toThresholdText, trainSeconds } from './experiment.js';

export class Compare {
  constructor(trainer) {
    this.trainer = trainer;
    this.items = [];
    this.chart = new Chart($('compare-chart'), $('compare-legend'), trainer.solvedReturn);
    $('compare-box').addEventListener('toggle', () => this.refreshChoices());
    $('compare-go').onclick = () => this.show();
    $('compare-csv').onclick = () => download(new TextEncoder().encode(this.csv()), 'lunar-comparison.csv');
    $('compare-json').onclick = () => download(new TextEncoder().encode(JSON.stringify(this.json(), null, 1)), 'lunar-comparison.json');
  }

  // What can be compared: every experiment, and every single run with an evaluation.
  candidates() {
    const { experiments, runs } = this.trainer;
    const out = [...experiments.values()].map((e) => ({
      key: e.key, label: e.title(), colour: e.colour, kindId: e.kindId, seeds: e.members.map((r) => r.seed), reshaped: e.reshaped(),
      runs: () => e.records(), times: () => e.times(), finished: () => e.finished(),
    }));
    for (const run of runs.values()) {
      if (run.experiment || !run.evaluations.length) continue;
      out.push({
        key: `run:${run.id}`, label: `${run.label} (1 seed)`, colour: run.colour, kindId: run.kindId, seeds: [run.seed], reshaped: run.reshaped,
        runs: () => [{ seed: run.seed, evaluations: run.evaluations }],
        times: () => ({ wall: null, train: trainSeconds(run) }),
        finished: () => run.state === 'finished',
      });
    }
    return out;
  }

  refreshChoices() {
    const box = $('compare-choices');
    const ticked = new Set([...box.querySelectorAll('input:checked')].map((i) => i.value));
    const rows = this.candidates().map((c) => {
      const label = document.createElement('label');
      label.className = 'check';
      const input = document.createElement('input');
      input.type = 'checkbox';
      input.value = c.key;
      input.checked = ticked.has(c.key);
      label.append(input, c.label);
      return label;
    });
    if (!rows.length) {
      const p = document.createElement('p');
      p.className = 'hint';
      p.textContent = 'Nothing to compare yet: start an experiment (Seeds above 1) or a run, and wait for its first greedy evaluation.';
      rows.push(p);
    }
    box.replaceChildren(...rows);
  }

  // `keys`: what to compare (default: what is ticked).
  show(keys = [...$('compare-choices').querySelectorAll('input:checked')].map((i) => i.value)) {
    const chosen = this.candidates().filter((c) => keys.includes(c.key));
    if (chosen.length < 2) {
      this.trainer.notify('Compare: tick at least two experiments or runs (each needs a greedy evaluation).', 'error');
      return;
    }
    const items = [];
    for (const c of chosen) {
      const runs = c.runs();
      if (!runs.length) {
        this.trainer.notify(`Compare: ${c.label} has no greedy evaluation yet.`, 'error');
        return;
      }
      try {
        items.push({ ...c, runs, summary: this.trainer.stats.summary(runs), band: this.trainer.stats.curve(runs), times: c.times(), finished: c.finished() });
      } catch (err) {
        this.trainer.notify(`Compare: the figures of ${c.label} could not be computed: ${errorText(err)}`, 'error');
        return;
      }
    }
    this.items = items;
    for (const key of [...this.chart.groups.keys()]) this.chart.removeGroup(key);
    for (const item of items) this.chart.setGroup(item.key, item.label, item.colour, item.band, { reshaped: item.reshaped });
    this.renderTable();
    $('compare-words').textContent = words(items);
    $('compare-out').hidden = false;
  }

  rows() {
    return this.items.map((item) => {
      const s = item.summary;
      return {
        label: item.label, runs: s.runs, seeds: item.seeds.join(' '), finished: item.finished, reshaped_reward: !!item.reshaped,
        iqm: s.iqm.estimate, iqm_lo: s.iqm.lo, iqm_hi: s.iqm.hi, median: s.median, solved_share: s.solved_share,
        median_env_steps_to_200: s.env_steps_to_200.median, reached_200: s.env_steps_to_200.reached,
        train_seconds: item.times.train, wall_seconds: item.times.wall,
      };
    });
  }

  renderTable() {
    const solved = this.trainer.solvedReturn;
    const head = ['', 'runs', 'IQM of the final evaluations [95 % CI]', 'median', `share ≥ ${solved}`, `median env steps to ${solved}`, 'training (workers)', 'wall'];
    const table = $('compare-table');
    const tr = (cells, tag) => {
      const row = document.createElement('tr');
      for (const c of cells) { const el = document.createElement(tag); el.textContent = c; row.append(el); }
      return row;
    };
    const body = this.items.map((item) => {
      const s = item.summary;
      const row = tr([
        item.label + (item.reshaped ? ' (trains on a reshaped reward; Gymnasium\'s return)' : '') + (item.finished ? '' : ' (still training: latest evaluations)'), String(s.runs), formatInterval(s.iqm, false), s.median.toFixed(1),
        `${Math.round(100 * s.solved_share)} %`, toThresholdText(s.env_steps_to_200),
        `${item.times.train.toFixed(1)} s`, item.times.wall === null ? '–' : `${item.times.wall.toFixed(1)} s`,
      ], 'td');
      row.dataset.key = item.key;
      row.dataset.iqm = String(s.iqm.estimate);
      return row;
    });
    table.replaceChildren(tr(head, 'th'), ...body);
  }

  csv() {
    const rows = this.rows();
    if (!rows.length) return '';
    const cols = Object.keys(rows[0]);
    const cell = (v) => (v === null || v === undefined ? '' : typeof v === 'string' && /[",\n]/.test(v) ? `"${v.replace(/"/g, '""')}"` : String(v));
    return [cols.join(','), ...rows.map((r) => cols.map((c) => cell(r[c])).join(','))].join('\n') + '\n';
  }

  json() {
    return {
      format: 'lunar-lab-comparison',
      version: 1,
      solved_return: this.trainer.solvedReturn,
      summary_line: $('compare-words').textContent,
      items: this.items.map((item) => ({
        label: item.label, agent: item.kindId, seeds: item.seeds, finished: item.finished, reshaped_reward: !!item.reshaped, summary: item.summary,
        band: item.band, times: item.times, runs: item.runs,
      })),
    };
  }
}

// The table in words: the leader against each of the others, and whether the intervals say
// anything. Presentation only: every number is one the table shows.
function words(items) {
  const ranked = [...items].sort((a, b) => b.summary.iqm.estimate - a.summary.iqm.estimate);
  const [top, ...rest] = ranked;
  const fig = (item) => `${item.summary.iqm.estimate.toFixed(0)} [${item.summary.iqm.lo.toFixed(0)}, ${item.summary.iqm.hi.toFixed(0)}]`;
  return rest.map((other) => {
    const a = top.summary.iqm, b = other.summary.iqm;
    const seeds = Math.min(top.summary.runs, other.summary.runs);
    const head = a.estimate === b.estimate ? `${top.label}'s IQM ${fig(top)} equals ${other.label}'s ${fig(other)}`
      : `${top.label}'s IQM ${fig(top)} is above ${other.label}'s ${fig(other)}`;
    if (seeds < 2) return `${head} — with one seed the interval is the run itself, so this says nothing about the agents.`;
    const overlap = a.lo <= b.hi && b.lo <= a.hi;
    return overlap
      ? `${head} — the intervals overlap, so ${plural(seeds, 'seed')} cannot tell them apart.`
      : `${head} — the intervals do not overlap: over these ${plural(seeds, 'seed')}, ${top.label} did better.`;
  }).join(' ');
}
