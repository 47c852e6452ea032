// The demonstrations panel: the list of recorded flights (who flew them, at what speed, the
// person's take-over segments; retries listed under the flight they branch from, with their
// left-out steps), include/exclude per flight, a flight shown on the timeline, the filter that picks what the next
// imitation run learns from, download, upload and clear. The dataset and its selection live in
// wasm (Demos); this file shows them and passes the person's choices on.

import { $, notify, download, readFile, errorText, plural } from './dom.js';

export class DemoPanel {
  // `wasm`: the module; `onChange(panel)`: after every change (to save it); `continuous`: the
  // action kind of the first, empty set.
  constructor(wasm, onChange, continuous) {
    this.wasm = wasm;
    this.demos = new wasm.Demos(continuous);
    this.onChange = onChange;
    this.agentLabels = [];           // the agents that learn from demonstrations, for the line
    this.onView = null;              // (index, id) => void: shows a flight on the timeline
    this.rows = [];
    this.solvedReturn = wasm.Agent.registry().solved_return;   // a flight this good is marked good
    $('demos-download').onclick = () => this.download();
    $('demos-upload').onchange = (e) => this.upload(e.target);
    $('demos-clear').onclick = () => {
      if (this.demos.len() && !confirm(`Drop all ${this.demos.len()} demonstrations?`)) return;
      this.replace(new wasm.Demos(this.continuousEnv()));
    };
    for (const id of ['filter-landed', 'filter-mine', 'filter-min-return']) {
      $(id).oninput = $(id).onchange = () => this.renderSelection();
    }
    this.render();
  }

  continuousEnv() { return this.demos.continuous(); }

  // Takes the flight the env has just recorded; `speed`: the pace it was flown at. `keep`: into
  // this set (else only the flight's own bytes are made); `bytes`: also return the flight alone,
  // as a one-flight demonstrations file (what a DAgger round learns from). Returns
  // { kept, bytes }, or null when the flight could not be taken.
  // A retry (`flight.branchFrom`) is linked to the flight it branches from; the one-flight file
  // holds what it adds (its own steps, not the prefix its parent has). The flight's id in this
  // set is left in `flight.demoId`.
  pushFlight(flight, source, speed, { keep = true, bytes = false } = {}) {
    try {
      if (!keep) {
        const one = new this.wasm.Demos(flight.continuous);
        try {
          one.push_flight(flight.env, source, speed);
          return { kept: false, bytes: bytes ? one.to_bytes() : null };
        } finally {
          one.free();
        }
      }
      if (!this.matches(flight.continuous)) return null;
      this.demos.push_flight(flight.env, source, speed);
      const index = this.demos.len() - 1;
      const branch = flight.branchFrom;
      if (branch) {
        const parent = this.demos.index_of(branch.parent);
        // The parent was dropped meanwhile: the retry is kept as a flight of its own.
        if (parent !== undefined) this.demos.set_branch(index, branch.parent, branch.step);
        else notify(`The flight this retry branches from is no longer in your demonstrations: the retry is kept as a flight of its own, all ${flight.trace.length} steps.`, 'info');
      }
      flight.demoId = this.demos.summaries()[index].id;
      this.changed();
      return { kept: true, bytes: bytes ? this.demos.own_steps_bytes(index) : null };
    } catch (err) {
      notify(`The flight could not be recorded: ${errorText(err)}`, 'error');
      return null;
    }
  }

  // Keeps the flight on screen (a policy's own, not kept when it ended) so that a retry can
  // branch from it; returns its id, or null.
  keepForBranch(flight, source, speed) {
    const taken = this.pushFlight(flight, source, speed);
    return taken && taken.kept ? flight.demoId : null;
  }

  // The left-out ranges of the flight with id `id`, [[start, end], ...].
  leaveOutOf(id) {
    if (id === null) return [];
    const row = this.rows.find((r) => r.id === id);
    return row ? row.leave_out : [];
  }

  leaveOut(id, start, end) {
    const i = this.demos.index_of(id);
    if (i === undefined) return;
    try {
      this.demos.leave_out(i, start, end);
      this.changed();
      notify(`Steps ${start}–${end} of flight ${i + 1} are left out of training.`, 'ok');
    } catch (err) {
      notify(errorText(err), 'error');
    }
  }

  // Puts the left-out steps of flight `id` within `start..end` back into training.
  putBack(id, start, end) {
    const i = this.demos.index_of(id);
    if (i === undefined) return;
    try {
      this.demos.keep_steps(i, start, end);
      this.changed();
      notify(`Steps ${start}–${end} of flight ${i + 1} are trained on again.`, 'ok');
    } catch (err) {
      notify(errorText(err), 'error');
    }
  }

  // Flights an automatic expert flies in the module (the heuristic, an imported model):
  // `record(demos)` adds them to this set; `label` names the expert in the message. Returns the
  // number of flights added.
  recordFlights(label, continuous, record) {
    try {
      if (!this.matches(continuous)) return 0;
      const before = this.demos.len();
      record(this.demos);
      this.changed();
      const added = this.demos.len() - before;
      notify(`Recorded ${plural(added, `${label} flight`)}.`, 'ok');
      return added;
    } catch (err) {
      notify(`Recording failed: ${errorText(err)}`, 'error');
      return 0;
    }
  }

  // One dataset holds one kind of action; an empty one simply switches kind.
  matches(continuous) {
    if (this.demos.continuous() === continuous) return true;
    if (!this.demos.len()) { this.replace(new this.wasm.Demos(continuous)); return true; }
    const kind = (c) => (c ? 'continuous' : 'discrete');
    notify(`This flight used ${kind(continuous)} actions but your demonstrations are ${kind(!continuous)}: download and clear them to record the other kind.`, 'error');
    return false;
  }

  replace(demos) {
    this.demos.free();
    this.demos = demos;
    this.changed();
  }

  changed() {
    this.render();
    this.onChange(this);
  }

  bytes() { return this.demos.to_bytes(); }

  // ---- selection ----------------------------------------------------------------------------

  // The filter as the module's `Demos.select` takes it.
  filter() {
    const min = $('filter-min-return').value.trim();
    const filter = { landed_only: $('filter-landed').checked };
    if ($('filter-mine').checked) filter.source = 'human';
    if (min !== '' && Number.isFinite(Number(min))) filter.min_return = Number(min);
    return filter;
  }

  // What the next run learns from: the included flights that pass the filter, counted by the
  // module (`learnable_steps`: the steps imitation learns from, the policy's own steps left out).
  // `withBytes`: also the set itself, as the safetensors bytes a run is started with.
  selection(withBytes = false) {
    const selected = this.demos.select(this.filter());
    try {
      return { flights: selected.len(), steps: selected.learnable_steps(), bytes: withBytes ? selected.to_bytes() : null };
    } finally {
      selected.free();
    }
  }

  renderSelection() {
    const box = $('demo-selection');
    let text;
    let counts = null;
    try {
      counts = this.selection();
      const who = this.agentLabels.length ? this.agentLabels.join(' / ') : 'imitation';
      text = `The next ${who} run uses ${plural(counts.flights, 'flight')}, ${plural(counts.steps, 'step')}.`;
    } catch (err) {
      text = `The selection could not be made: ${errorText(err)}`;
    }
    if (box.textContent !== text) box.textContent = text;
    box.dataset.flights = counts ? String(counts.flights) : '';
    box.dataset.steps = counts ? String(counts.steps) : '';
    box.classList.toggle('empty', !counts || counts.flights === 0);
  }

  // ---- file ---------------------------------------------------------------------------------

  download() {
    if (!this.demos.len()) { notify('There are no demonstrations to download yet: fly first.'); return; }
    download(this.bytes(), 'lunar-demos.safetensors');
  }

  async upload(input) {
    const file = await readFile(input);
    if (!file) return;
    try {
      // A bad file throws here, before anything replaces the current set.
      const loaded = this.wasm.Demos.from_bytes(file.bytes);
      this.replace(loaded);
      notify(`Loaded ${loaded.len()} demonstrations from ${file.name}.`, 'ok');
    } catch (err) {
      notify(`${file.name} is not a demonstrations file Lunar Lab can read: ${errorText(err)}. Your current demonstrations are unchanged.`, 'error');
    }
  }

  // ---- list ---------------------------------------------------------------------------------

  render() {
    this.renderSelection();
    const list = $('demo-list');
    const rows = this.demos.summaries();
    this.rows = rows;                // what the timeline reads (a flight's left-out steps)
    $('demo-count').textContent = String(rows.length);
    if (!rows.length) {
      const li = document.createElement('li');
      li.className = 'empty';
      li.textContent = 'No flights yet. Fly the lander (or record the heuristic) and they appear here.';
      list.replaceChildren(li);
      return;
    }
    // Newest first, so a new flight is visible without scrolling the list (reading scrollHeight
    // to scroll would force a layout in the middle of a frame); each retry under the flight it
    // branches from.
    const index = new Map(rows.map((r, i) => [r.id, i]));
    const children = new Map();
    const roots = [];
    rows.forEach((r, i) => {
      if (r.parent != null && index.has(r.parent)) {
        if (!children.has(r.parent)) children.set(r.parent, []);
        children.get(r.parent).push(i);
      } else {
        roots.push(i);
      }
    });
    const items = [];
    const add = (i, depth) => {
      items.push(this.row(rows[i], i, depth));
      for (const c of (children.get(rows[i].id) || []).slice().reverse()) add(c, depth + 1);
    };
    for (const i of roots.reverse()) add(i, 0);
    list.replaceChildren(...items);
  }

  row(r, i, depth = 0) {
    const li = document.createElement('li');
    li.dataset.index = String(i);
    li.dataset.id = String(r.id);
    if (r.parent != null) {
      li.classList.add('branch');
      li.dataset.parent = String(r.parent);
      li.dataset.branchStep = String(r.branch_step);
      li.style.setProperty('--depth', String(depth));
    }
    li.classList.toggle('excluded', !r.included);
    const use = document.createElement('input');
    use.type = 'checkbox';
    use.checked = r.included;
    use.className = 'use';
    use.setAttribute('aria-label', `use flight ${i + 1} for training`);
    use.onchange = () => {
      try { this.demos.set_included(i, use.checked); } catch (err) { notify(errorText(err), 'error'); }
      this.changed();
    };
    const idx = document.createElement('span'); idx.className = 'idx'; idx.textContent = `${i + 1}.`;
    const what = document.createElement('span');
    what.className = 'what';
    const parts = [r.source, `seed ${r.seed}`, `${r.len} steps`];
    // A trained policy recorded as the expert: its steps are imitated, unlike a policy's own.
    li.dataset.expertSteps = String(r.expert_steps);
    if (r.source !== 'heuristic' && r.expert_steps > 0) parts.splice(1, 0, r.expert_steps === r.len ? 'as expert' : `expert ${r.expert_steps} steps`);
    if (r.speed !== 1) parts.push(`${r.speed}×`);
    // A flight the person took over: how much of it was theirs.
    if (r.source !== 'human' && r.human_steps > 0) parts.push(`you ${r.human_steps} steps in ${plural(r.interventions, 'take-over')}`);
    if (r.parent != null) parts.unshift(`↳ retry from step ${r.branch_step}`);
    const left = r.leave_out.reduce((n, [a, b]) => n + b - a, 0);
    li.dataset.leftOut = String(left);
    if (left) parts.push(`${left} steps left out`);
    what.textContent = parts.join(' · ');
    what.title = `${what.textContent}${r.outcome ? ` · ${r.outcome}` : ''}`;
    const ret = document.createElement('span');
    ret.className = `ret ${r.ret >= this.solvedReturn ? 'good' : r.ret < 0 ? 'bad' : ''}`;
    ret.textContent = r.ret.toFixed(1);
    const drop = document.createElement('button');
    drop.className = 'small'; drop.textContent = 'drop'; drop.setAttribute('aria-label', `drop flight ${i + 1}`);
    drop.onclick = () => { this.demos.remove(i); this.changed(); };
    const view = document.createElement('button');
    view.className = 'small'; view.textContent = 'view'; view.setAttribute('aria-label', `show flight ${i + 1} on the timeline`);
    view.onclick = () => this.onView && this.onView(i, r.id);
    li.append(use, idx, what, ret, drop, view);
    if (left) {
      const back = document.createElement('button');
      back.className = 'small'; back.textContent = 'put back'; back.dataset.act = 'put-back';
      back.setAttribute('aria-label', `train on the left-out steps of flight ${i + 1} again`);
      back.onclick = () => this.putBack(r.id, 0, r.len);
      li.append(back);
    }
    return li;
  }
}
