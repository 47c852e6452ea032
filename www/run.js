// One training run: its worker (www/protocol.js is what they say to each other), its state
// (queued, starting, training, paused, stopped, crashed, finished), its checkpoints and curve, restarts
// from the last checkpoint, and its card in the panel. The panel (www/train.js) owns the runs and
// hands each itself as `trainer`; this file imports nothing that imports it.

import { $, download, readFile, errorText, plural } from './dom.js';
import { yourFlights, flySeeds, renderCloneTable } from './clone.js';
import { FromWorker, toWorker } from './protocol.js';
import { startWorker } from './workers.js';

// A run card's figures are rewritten at most this often, however many progress messages arrive:
// each rewrite costs a style and layout pass on the main thread, which the animation needs.
const STATS_MS = 250;

// One training run and its card in the panel.
export class Run {
  // `expert`: the policy checkpoint that labels for a DAgger run, or null. `experiment`: the
  // experiment (www/experiment.js) this run is one seed of, or null; its card then holds this
  // run's card, and the chart draws the experiment's band instead of this run's own curve.
  constructor(trainer, { id, kindId, label, config, envConfig, demos, trainingSet, seed, colour, expert = null, experiment = null }) {
    Object.assign(this, { trainer, id, kindId, label, config, envConfig, demos, trainingSet, seed, colour, expert, experiment });
    // HG-DAgger with the person as the expert: the worker stays alive after each round, and every
    // flight of this policy the person took over is the next round.
    this.learnsFromCorrections = trainer.wasm.Agent.learns_from_corrections(kindId, config || {});
    this.state = 'starting';
    this.progress = null;
    this.checkpoint = null;        // last weights bytes the worker posted
    // Work done before the current worker's agent started counting: a restart from weights alone
    // (agents that cannot save their training state yet) continues the curve where the weights
    // were taken; a training-state checkpoint restores the counters themselves.
    this.base = 0;
    this.checkpointAt = 0;
    // On weights other than Gymnasium's the run trains on a reshaped reward: its evaluations are
    // drawn, exported and aggregated as Gymnasium's return of the same episodes (the module scores
    // them both ways), so it is never compared with other runs on its own terms; the reshaped
    // figures are kept beside them (`reshapedEvals`, the CSV's eval_reshaped_* columns).
    this.reshaped = reshapedTerms(envConfig, trainer.envInfo).length > 0;
    this.curve = { returns: [], losses: [], evals: [], reshapedEvals: [] };
    // Every greedy evaluation in full, in the shape the module's experiment statistics take.
    this.evaluations = [];
    this.finishedAt = null;        // Date.now() when the run reached its budget
    this.metricRows = [];          // [at, {name: value}] per chunk that reported metrics (CSV)
    this.worker = null;
    this.rounds = 0;               // HG-DAgger rounds: flights with take-overs learnt from
    this.pendingCorrections = [];  // flights waiting for a worker
    trainer.chart.addSeries(id, label, colour, { hidden: !!experiment && !experiment.showRuns, reshaped: this.reshaped });
    this.buildCard();
  }

  get total() { return this.progress ? this.progress.total : 0; }

  // Position of a Progress on the run's axis (env steps; BC: updates).
  at(p) { return this.base + (p ? p.done : 0); }


  spawn(fromCheckpoint = false) {
    this.trainer.stopWarmUp();
    const worker = startWorker({
      onMessage: (data) => { this.heardAt = performance.now(); this.onMessage(data); },
      onFailure: (text) => this.died(text),
    });
    this.worker = worker;
    this.restarting = fromCheckpoint;
    this.base = 0;
    this.heardAt = performance.now();
    worker.postMessage(toWorker.init({
      module: this.trainer.module, kind: this.kindId, config: this.config, envConfig: this.envConfig, seed: this.seed,
      demos: this.demos, weights: fromCheckpoint ? this.checkpoint : null, expert: this.expert,
      // A benchmark's evaluation size (tests/e2e/bench-learn.js scores on 20 episodes, as its bar
      // does): `data-eval-episodes` on the body; without it the worker's own.
      evalEpisodes: Number(document.body.dataset.evalEpisodes) || undefined,
    }));
    this.setState('starting');
  }

  onMessage(msg) {
    switch (msg.type) {
      case FromWorker.READY:
        // A training-state checkpoint resumes its counters; weights alone start them at zero.
        if (this.restarting && msg.progress.done === 0) this.base = this.checkpointAt;
        // What was drawn after the checkpoint is trained again: it goes from the curve.
        if (this.restarting) this.trimCurve(this.checkpointAt);
        this.restarting = false;
        this.progress = msg.progress;
        this.worker.postMessage(toWorker.run());
        this.setState('training');
        for (const bytes of this.pendingCorrections.splice(0)) this.worker.postMessage(toWorker.aggregate(bytes));
        break;
      case FromWorker.AGGREGATED:
        if (msg.added > 0) this.rounds++;
        this.save();
        this.renderStats();
        break;
      case FromWorker.PROGRESS: this.onProgress(msg.progress); break;
      case FromWorker.CHECKPOINT:
      case FromWorker.SNAPSHOT:
      case FromWorker.DONE:
        this.checkpoint = msg.weights;
        this.checkpointAt = this.at(msg.progress);
        this.checkpointProgress = msg.progress;
        this.onProgress(msg.progress, false);
        if (msg.type === FromWorker.DONE && msg.progress && msg.progress.finished && !this.finishedAt) this.finishedAt = Date.now();
        this.save();
        if (msg.type === FromWorker.DONE) {
          this.setState('finished');
          // The aggregate lives in the worker's agent: a run that learns from the person's
          // corrections keeps it for the next round.
          if (!this.learnsFromCorrections) this.stopWorker();
          if (this.trainer.swapWeights(`run:${this.id}`, this.checkpoint, this.demos)) this.trainer.notify(`${this.label}: now flying the policy of round ${this.rounds}.`, 'ok', 2500);
          this.compareWithYou();
        }
        if (msg.type === FromWorker.SNAPSHOT && this.pendingFly) { this.pendingFly = false; this.flyCheckpoint(); }
        break;
      case FromWorker.LOADED: this.trainer.notify(`${this.label}: uploaded weights loaded.`, 'ok'); break;
      case FromWorker.ROLLOUT:
        this.rolloutWorkers = msg.workers;
        if (msg.failure) this.trainer.notify(`${this.label}: a rollout worker failed (${msg.failure}); the training worker collects the rollout itself from now on: the same run, only slower.`, 'error');
        this.renderStats();
        break;
      case FromWorker.ERROR:
        if (msg.fatal) this.died(msg.message);
        else { this.error = msg.message; this.setState('stopped'); this.trainer.notify(`${this.label} stopped: ${msg.message}. Its last good weights are kept.`, 'error'); }
        break;
    }
  }

  onProgress(p, addPoints = true) {
    if (!p) return;
    this.progress = p;
    if (p.steps_per_second) this.rate = p.steps_per_second;
    // Kept as they arrive: the card is drawn at most 4 times a second, and the Progress it then
    // shows may be a later one without an update (a checkpoint's, a chunk between updates).
    if (Object.keys(p.metrics || {}).length) this.lastMetrics = p.metrics;
    // A run restarted from weights alone counts its budget again from zero: it ends where the
    // first worker would have.
    if (this.base > 0 && this.at(p) >= p.total && this.worker && !p.finished) this.worker.postMessage(toWorker.stop());
    if (p.evaluation) this.evaluation = { ...p.evaluation, at: this.base + p.evaluation.at };
    if (addPoints) {
      const at = this.at(p);
      const byUpdates = p.unit === 'updates';
      const returns = (p.episodes || []).map((e) => [byUpdates ? at : this.base + e.at_env_step, e.ret]);
      const loss = p.metrics && p.metrics.loss;
      const losses = Number.isFinite(loss) ? [[at, loss]] : [];
      const score = p.evaluation ? scoreOf(p.evaluation.stats) : null;
      const evals = score ? [[this.evaluation.at, score.mean, score.std]] : [];
      this.curve.returns.push(...returns);
      this.curve.losses.push(...losses);
      this.curve.evals.push(...evals);
      if (p.evaluation && p.evaluation.stats.standard) this.curve.reshapedEvals.push([this.evaluation.at, p.evaluation.stats.mean, p.evaluation.stats.std]);
      this.trainer.chart.add(this.id, returns, losses);
      this.trainer.chart.addEvals(this.id, evals);
      if (p.evaluation) {
        this.evaluations.push(evaluationRecord(this.evaluation, p));
        if (this.experiment) this.experiment.changed();
      }
      if (p.metrics && Object.keys(p.metrics).length) this.metricRows.push([at, p]);
    }
    this.scheduleStats();
  }

  trimCurve(at) {
    const keep = (rows) => rows.filter((r) => r[0] <= at);
    this.curve = { returns: keep(this.curve.returns), losses: keep(this.curve.losses), evals: keep(this.curve.evals), reshapedEvals: keep(this.curve.reshapedEvals) };
    this.metricRows = this.metricRows.filter((r) => r[0] <= at);
    this.evaluations = this.evaluations.filter((e) => e.at <= at);
    if (this.evaluation && this.evaluation.at > at) this.evaluation = null;
    const { chart } = this.trainer;
    chart.removeSeries(this.id);
    chart.addSeries(this.id, this.label, this.colour, { hidden: !!this.experiment && !this.experiment.showRuns, reshaped: this.reshaped });
    chart.add(this.id, this.curve.returns, this.curve.losses);
    chart.addEvals(this.id, this.curve.evals);
  }

  scheduleStats() {
    if (this.statsTimer) return;
    const wait = Math.max(0, (this.statsAt || -Infinity) + STATS_MS - performance.now());
    this.statsTimer = setTimeout(() => requestAnimationFrame(() => { this.statsTimer = null; this.renderStats(); }), wait);
  }

  // Paused runs are silent by design; starting and training ones must keep talking.
  checkAlive(now) {
    if (!this.worker || !(this.state === 'training' || this.state === 'starting')) return;
    if (now - this.heardAt > this.trainer.silentWorkerMs) {
      this.died(`no word from it for ${Math.round((now - this.heardAt) / 1000)} s`);
    }
  }

  died(message) {
    this.stopWorker();
    this.error = message;
    this.setState('crashed');
    this.trainer.notify(`${this.label}: the training worker died (${message}). Restart continues from its last checkpoint.`, 'error');
  }

  stopWorker() {
    if (this.worker) { this.worker.terminate(); this.worker = null; }
  }

  save() {
    if (this.removed) return;
    this.trainer.persist.saveRun(this.id, {
      id: this.id, kindId: this.kindId, label: this.label, config: this.config, envConfig: this.envConfig,
      seed: this.seed, colour: this.colour, weights: this.checkpoint, checkpointAt: this.checkpointAt, base: this.base,
      progress: this.progress, evaluation: this.evaluation, curve: packCurve(this.curve),
      demos: this.demos, trainingSet: this.trainingSet, rounds: this.rounds, expert: this.expert,
      evaluations: this.evaluations, finishedAt: this.finishedAt,
      experiment: this.experiment ? this.experiment.meta() : null,
    });
  }

  restored(record) {
    this.checkpoint = record.weights;
    // Records saved before the worker forwarded Progress unchanged held the page's own view of it.
    const old = record.progress && record.progress.done === undefined;
    this.progress = old ? { ...record.progress, done: record.progress.steps, unit: record.progress.unit === 'updates' ? 'updates' : 'env_steps' } : record.progress;
    this.checkpointAt = record.checkpointAt ?? record.checkpointSteps ?? 0;
    this.base = record.base || 0;
    this.evaluation = record.evaluation || null;
    this.rounds = record.rounds || 0;
    this.curve = unpackCurve(record.curve);
    this.evaluations = Array.isArray(record.evaluations) ? record.evaluations : [];
    // A reshaped run saved before its evaluations were scored on Gymnasium's return holds reshaped
    // means only: they are kept as what they are, and nothing of them is drawn or aggregated.
    if (this.reshaped && !(record.curve && record.curve.reshapedEvals)) {
      this.curve.reshapedEvals = this.curve.evals;
      this.curve.evals = [];
      this.evaluations = [];
    }
    this.finishedAt = record.finishedAt || null;
    this.trainer.chart.add(this.id, this.curve.returns, this.curve.losses);
    this.trainer.chart.addEvals(this.id, this.curve.evals);
    this.setState(this.progress && this.progress.finished ? 'finished' : 'stopped');
    this.renderStats();
  }

  // ---- card -------------------------------------------------------------------------------------

  buildCard() {
    const card = document.createElement('div');
    card.className = 'run';
    card.dataset.run = String(this.id);
    card.style.setProperty('--c', this.colour);
    card.innerHTML = `
      <div class="title"><span class="name"></span><span class="state"></span></div>
      <progress max="1" value="0"></progress>
      <div class="stats"></div>
      <div class="stats eval"></div>
      <div class="stats eval-flights" hidden></div>
      <div class="stats weights" hidden></div>
      <div class="stats metrics"></div>
      <div class="err" hidden></div>
      <div class="clone" hidden></div>
      <div class="buttons">
        <button type="button" class="small" data-act="pause">Pause</button>
        <button type="button" class="small" data-act="stop">Stop</button>
        <button type="button" class="small" data-act="restart" hidden>Restart from checkpoint</button>
        <button type="button" class="small" data-act="fly">Fly it</button>
        <button type="button" class="small" data-act="clone" hidden>Clone vs you</button>
        <button type="button" class="small" data-act="download">Download weights</button>
        <button type="button" class="small" data-act="csv">Download metrics (CSV)</button>
        <label class="button small">Upload weights<input type="file" accept=".safetensors" data-act="upload" hidden></label>
        <button type="button" class="small danger" data-act="remove">Remove</button>
      </div>`;
    card.querySelector('.name').textContent = this.label;
    if (this.trainingSet) {
      card.dataset.flights = String(this.trainingSet.flights);
      card.dataset.steps = String(this.trainingSet.steps);
    }
    const act = (name) => card.querySelector(`[data-act="${name}"]`);
    act('pause').onclick = () => this.togglePause();
    act('stop').onclick = () => { if (this.worker) this.worker.postMessage(toWorker.stop()); };
    act('restart').onclick = () => this.restart();
    act('fly').onclick = () => this.fly();
    act('download').onclick = () => {
      if (!this.checkpoint) { this.trainer.notify(`${this.label} has no weights yet.`); return; }
      download(this.checkpoint, `lunar-${this.kindId}-run${this.id}.safetensors`);
    };
    act('csv').onclick = () => download(new TextEncoder().encode(this.metricsCsv()), `lunar-${this.kindId}-run${this.id}-metrics.csv`);
    act('upload').onchange = (e) => this.upload(e.target);
    act('clone').onclick = () => this.compareWithYou();
    act('clone').hidden = !this.yourFlights().length;
    act('remove').onclick = () => this.remove();
    this.card = card;
    if (this.experiment) this.experiment.holdCard(card, this.seed);
    else $('runs').prepend(card);
  }

  remove() {
    this.stopWorker();
    clearTimeout(this.statsTimer);
    this.removed = true;
    this.card.remove();
    this.trainer.removeRun(this);
  }

  setState(state) {
    this.state = state;
    const el = this.card.querySelector('.state');
    el.textContent = state;
    el.classList.toggle('error', state === 'crashed');
    const alive = !!this.worker && (state === 'training' || state === 'paused' || state === 'starting');
    const btn = (n) => this.card.querySelector(`[data-act="${n}"]`);
    btn('pause').disabled = !alive;
    btn('pause').textContent = state === 'paused' ? 'Resume' : 'Pause';
    btn('stop').disabled = !alive;
    btn('restart').hidden = !(state === 'crashed' || state === 'stopped') || !this.checkpoint;
    const err = this.card.querySelector('.err');
    err.hidden = !(state === 'crashed' || (state === 'stopped' && this.error));
    err.textContent = this.error ? `Error: ${this.error}` : '';
    this.card.dataset.state = state;
    this.renderStats();
    this.trainer.runChanged(this);
  }

  togglePause() {
    if (!this.worker) return;
    if (this.state === 'paused') { this.worker.postMessage(toWorker.run()); this.setState('training'); }
    else { this.worker.postMessage(toWorker.pause()); this.setState('paused'); }
  }

  restart() {
    if (!this.checkpoint) return;
    this.error = null;
    this.spawn(true);
  }

  renderStats() {
    const p = this.progress;
    if (!p) return;
    this.statsAt = performance.now();
    const at = this.at(p);
    const total = p.total || 1;
    const bar = this.card.querySelector('progress');
    bar.max = total;
    bar.value = Math.min(at, total);
    // The session's rate counts time spent training only (not pauses, not evaluations).
    const rate = this.rate || 0;
    const left = rate > 0 ? (p.total - at) / rate : NaN;
    const mean = this.trainer.chart.latestMean(this.id);
    const unit = p.unit === 'updates' ? 'updates' : 'env steps';
    const parts = [`${at.toLocaleString()} / ${(p.total || 0).toLocaleString()} ${unit}`];
    if (this.trainingSet) parts.push(`learns from ${plural(this.trainingSet.flights, 'flight')}, ${plural(this.trainingSet.steps, 'step')}`);
    if (this.rolloutWorkers !== undefined) parts.push(this.rolloutWorkers > 0 ? `rollout on ${plural(this.rolloutWorkers, 'worker')}` : 'rollout collected by the training worker');
    if (this.learnsFromCorrections) parts.push(`round ${this.rounds} (fly it and take over where it goes wrong: each flight with take-overs is a round)`);
    if (this.state === 'training' && rate > 0) parts.push(`${Math.round(rate).toLocaleString()}/s`, `${formatTime(left)} left`);
    if (mean !== null) parts.push(`training mean ${mean.toFixed(1)}`);
    setText(this.card.querySelector('.stats'), parts.join(' · '));

    const e = this.evaluation;
    const evalBox = this.card.querySelector('.eval');
    // On reshaped weights the module scores the same episodes on Gymnasium's reward too: that is
    // the figure "solved" means, and it comes first, so a reshaped return is never read as one.
    const standard = e && e.stats.standard;
    const solved = !!e && (standard ? standard.mean : e.stats.mean) >= this.trainer.solvedReturn;
    const score = (s) => `${s.mean.toFixed(1)} ± ${s.std.toFixed(1)}`;
    const scores = !e ? '' : standard ? `Gymnasium's return ${score(standard)}, reshaped reward ${score(e.stats)}` : score(e.stats);
    setText(evalBox, e ? `greedy evaluation at ${e.at.toLocaleString()}: ${scores} over ${e.stats.episodes} episodes`
      + (e.stats.goal_success !== undefined && e.stats.goal_success !== null ? `, goal reached ${Math.round(100 * e.stats.goal_success)}%` : '')
      + (solved ? ' · solved' : '') : 'greedy evaluation: not yet');
    evalBox.classList.toggle('solved', solved);
    this.card.dataset.solved = String(solved);
    if (e) evalBox.dataset.mean = String(e.stats.mean);
    this.renderEvalFlights(e);
    if (standard) evalBox.dataset.standardMean = String(standard.mean);
    const reshaped = reshapedTerms(this.envConfig, this.trainer.envInfo);
    const weightsBox = this.card.querySelector('.weights');
    weightsBox.hidden = !reshaped.length;
    setText(weightsBox, reshaped.length ? `trains on a reshaped reward: ${reshaped.map(([name, w]) => `${name.replace(/_/g, ' ')} ×${w}`).join(', ')} (other terms as Gymnasium's)` : '');

    const metrics = metricsOf(p, this.lastMetrics);
    // Checkpoint messages carry the agent's own Progress, without the session's clock figures.
    if (metrics.steps_per_s === undefined && rate > 0) metrics.steps_per_s = rate;
    setText(this.card.querySelector('.metrics'), Object.entries(metrics).map(([k, v]) => `${k} ${formatNumber(v)}`).join(' · '));
    if (this.checkpoint && !this.pilotRegistered) {
      this.trainer.registerPilot(`run:${this.id}`, `${this.label} (current policy)`);
      this.pilotRegistered = true;
    }
  }

  // Every figure the run reported, one row per chunk that updated, as CSV: episodes and
  // evaluations too, each kind of row filling its own columns.
  metricsCsv() {
    const names = [...new Set(this.metricRows.flatMap(([, p]) => Object.keys(metricsOf(p))))].sort();
    // eval_mean / eval_std: Gymnasium's return, whatever the run trains on. A reshaped run's
    // training episodes are its reshaped reward, and their column says so.
    const header = ['kind', 'step', this.reshaped ? 'episode_reshaped_return' : 'episode_return', 'eval_mean', 'eval_std', 'eval_reshaped_mean', 'eval_reshaped_std', ...names];
    // By step: a reshaped run saved before its evaluations were scored both ways has reshaped ones only.
    const scoredAt = new Map(this.curve.evals.map(([step, m, sd]) => [step, [m, sd]]));
    const reshapedAt = new Map(this.curve.reshapedEvals.map(([step, m, sd]) => [step, [m, sd]]));
    const evalSteps = [...new Set([...scoredAt.keys(), ...reshapedAt.keys()])];
    const rows = [
      ...this.curve.returns.map(([step, ret]) => ['episode', step, ret]),
      ...evalSteps.map((step) => ['evaluation', step, '', ...(scoredAt.get(step) || ['', '']), ...(reshapedAt.get(step) || ['', ''])]),
      ...this.metricRows.map(([step, p]) => { const m = metricsOf(p); return ['update', step, '', '', '', '', '', ...names.map((n) => m[n] ?? '')]; }),
    ].sort((a, b) => a[1] - b[1]);
    return [header, ...rows].map((r) => r.join(',')).join('\n') + '\n';
  }

  // The person's own flights in this run's training set (none for agents without demonstrations).
  yourFlights() {
    try { return yourFlights(this.trainer.wasm, this.demos); } catch (_) { return []; }
  }

  // "Your clone vs you": the latest weights fly the seeds of the person's flights it learnt from.
  async compareWithYou() {
    const flights = this.yourFlights();
    if (!flights.length || !this.checkpoint) return;
    const box = this.card.querySelector('.clone');
    box.hidden = false;
    box.dataset.state = 'flying';
    box.textContent = `Flying your ${flights.length} seeds with ${this.label}…`;
    try {
      const episodes = await flySeeds(this.trainer.module, this.checkpoint, this.demos, flights.map((f) => f.seed));
      renderCloneTable(box, flights, episodes, this.trainer.solvedReturn, (who, f) => {
        if (who === 'clone') this.viewFlight(f.seed, `${this.label}: your clone on seed ${f.seed}`);
        else this.viewYourFlight(f);
      });
      box.dataset.state = 'done';
    } catch (err) {
      box.textContent = `Your clone could not fly: ${errorText(err)}`;
      box.dataset.state = 'failed';
    }
  }

  // ---- flights on the timeline ----------------------------------------------------------------

  // One button per episode of the evaluation: the run's weights fly that evaluation seed greedily
  // (as the evaluation flies it) and the flight is shown on the timeline to scrub and retry.
  renderEvalFlights(e) {
    const box = this.card.querySelector('.eval-flights');
    const n = e && this.checkpoint ? e.stats.episodes : 0;
    box.hidden = !n;
    if (box.dataset.episodes === String(n)) return;
    box.dataset.episodes = String(n);
    const first = this.trainer.wasm.eval_first_seed();
    const buttons = Array.from({ length: n }, (_, i) => {
      const b = document.createElement('button');
      b.type = 'button';
      b.className = 'small';
      b.textContent = String(i + 1);
      b.dataset.evalFlight = String(i);
      b.title = `Evaluation flight ${i + 1} (seed ${first + i}) on the timeline`;
      b.onclick = () => this.viewEvaluationFlight(i);
      return b;
    });
    box.replaceChildren('evaluation flights on the timeline: ', ...buttons);
  }

  viewEvaluationFlight(i) {
    const e = this.evaluation;
    if (!e) return;
    const seed = this.trainer.wasm.eval_first_seed() + i;
    const label = `${this.label}: evaluation flight ${i + 1}, seed ${seed}`;
    if (!this.viewFlight(seed, label)) return;
    // The weights are the run's latest. When the evaluation on show scored other ones (earlier
    // weights), or flew otherwise (GCSL's evaluation commands a landing with the time left in the
    // episode), its return for this seed differs, and the timeline says so.
    const { flight } = this.trainer;
    const ret = flight.trace.reduce((a, s) => a + s.reward, 0);
    const scored = e.stats.returns && e.stats.returns[i];
    if (Number.isFinite(scored) && Math.abs(ret - scored) > 1e-3 * Math.max(1, Math.abs(scored))) {
      flight.viewLabel = `${label}, the latest weights flying on their own (the evaluation at ${e.at.toLocaleString()} scored ${scored.toFixed(1)} here)`;
      flight.timeline?.changed();
    }
  }

  // Flies the run's latest weights greedily from `seed` and shows the flight on the timeline, the
  // run at the controls (a retry by the pilot is the run's, a person's a take-over it learns from
  // when it learns from corrections). Returns whether the flight is on screen.
  viewFlight(seed, label) {
    if (!this.checkpoint) { this.trainer.notify(`${this.label} has no weights yet.`); return false; }
    this.flyCheckpoint();
    const flying = this.trainer.flying;
    if (!flying || flying.key !== `run:${this.id}`) return false;
    try {
      this.trainer.flight.viewAgentFlight(flying.agent, seed, label);
      return true;
    } catch (err) {
      this.trainer.notify(`${label} cannot be shown: ${errorText(err)}`, 'error');
      return false;
    }
  }

  // A flight of the person's in the clone-vs-you table, from the demonstrations on the page.
  viewYourFlight(f) {
    const panel = this.trainer.demos();
    const index = panel.demos.index_of(f.id);
    const row = index === undefined ? null : panel.demos.summaries()[index];
    if (!row || row.seed !== f.seed) {
      this.trainer.notify(`Your flight on seed ${f.seed} is no longer in your demonstrations.`, 'error');
      return;
    }
    panel.onView(index, f.id);
  }

  // Flies the newest weights: asks a live worker for a snapshot, else uses the last checkpoint.
  fly() {
    if (this.worker && this.state !== 'crashed') {
      this.pendingFly = true;
      this.worker.postMessage(toWorker.snapshot());
    } else if (this.checkpoint) {
      this.flyCheckpoint();
    } else {
      this.trainer.notify(`${this.label} has no weights yet.`);
    }
  }

  flyCheckpoint() {
    try {
      this.trainer.flyWeights(`run:${this.id}`, `${this.label} (current policy)`, this.checkpoint, this.demos, {
        learnsFromCorrections: this.learnsFromCorrections,
        onEpisode: (episode) => this.flown(episode),
      });
    } catch (err) {
      this.trainer.notify(`${this.label}: could not fly these weights: ${errorText(err)}`, 'error');
    }
  }

  // A flight of this policy ended. One the person took over is an HG-DAgger round.
  flown(episode) {
    if (!this.learnsFromCorrections || !episode.takeovers || !episode.flightBytes) return;
    if (this.worker && this.state !== 'crashed') {
      this.worker.postMessage(toWorker.aggregate(episode.flightBytes));
      this.setState('training');
    } else if (this.checkpoint) {
      // The worker is gone (finished before a reload, crashed): a new one starts from the last
      // weights and the flight follows. Corrections of earlier rounds live in those weights only.
      this.pendingCorrections.push(episode.flightBytes);
      if (!this.worker) this.spawn(true);
    }
  }

  // Uploaded weights are checked on a scratch agent first; a bad file changes nothing.
  async upload(input) {
    const file = await readFile(input);
    if (!file) return;
    const { wasm } = this.trainer;
    let probe;
    try {
      probe = new wasm.Agent(this.kindId, this.config, this.envConfig, 0, this.demos || undefined);
      probe.load(file.bytes);
    } catch (err) {
      this.trainer.notify(`${file.name} does not fit ${this.label}: ${errorText(err)}. The run's weights are unchanged.`, 'error');
      return;
    } finally {
      if (probe) probe.free();
    }
    this.checkpoint = file.bytes;
    if (this.worker) this.worker.postMessage(toWorker.load(file.bytes));
    this.save();
    this.renderStats();
    if (this.trainer.flying && this.trainer.flying.key === `run:${this.id}`) this.flyCheckpoint();
    else this.trainer.notify(`${this.label}: weights from ${file.name} loaded.`, 'ok');
  }
}

// A greedy evaluation as the module's experiment statistics take it (`experiment_summary`): the
// work and env steps it came at, its episode statistics, and the time the worker had spent
// training by then. A browser tells no thread's CPU time, so that stays unknown.
// A reshaped run's record holds Gymnasium's return of its episodes (`scoreOf`), so experiments and
// comparisons never rank it on its own reward.
function evaluationRecord(evaluation, p) {
  const s = evaluation.stats;
  const score = scoreOf(s);
  const record = {
    at: evaluation.at, env_steps: evaluation.env_steps ?? evaluation.at,
    mean: score.mean, std: score.std, min: score.min, max: score.max, solved_share: score.solved_share,
    landed_share: s.landed_share, mean_length: s.mean_length,
    train_wall_seconds: Number.isFinite(p.train_seconds) ? p.train_seconds : 0, train_cpu_seconds: null,
  };
  if (Number.isFinite(s.goal_success)) record.goal_success = s.goal_success;
  return record;
}

// The figures an evaluation is drawn, exported and compared by: Gymnasium's return where the run
// trains on a reshaped reward (`stats.standard`, which the module sends only then), else its own.
function scoreOf(stats) {
  const st = stats.standard;
  if (!st) return stats;
  return { mean: st.mean, std: st.std, solved_share: st.solved_share, min: st.min, max: st.max };
}

// The reward terms whose weight in `envConfig` differs from Gymnasium's, as [name, weight].
function reshapedTerms(envConfig, envInfo) {
  const weights = (envConfig && envConfig.reward_weights) || {};
  const standard = envInfo.standard_reward_weights;
  return envInfo.reward_terms.map(({ name }) => [name, weights[name] ?? standard[name]]).filter(([name, w]) => w !== standard[name]);
}

// The stored curve is two flat Float64Arrays (step, value, step, value, ...): IndexedDB copies one
// block of numbers much faster than thousands of two-element arrays, and the copy happens on the
// main thread at every checkpoint.
function packCurve(curve) {
  const pack = (rows) => Float64Array.from(rows.flat());
  return { returns: pack(curve.returns), losses: pack(curve.losses), evals: pack(curve.evals), reshapedEvals: pack(curve.reshapedEvals) };
}

function unpackCurve(stored) {
  const unpack = (v, width) => {
    if (!v) return [];
    if (Array.isArray(v)) return v;          // records saved before the curve was packed
    const rows = [];
    for (let i = 0; i + width - 1 < v.length; i += width) rows.push(Array.from(v.subarray(i, i + width)));
    return rows;
  };
  return {
    returns: unpack(stored && stored.returns, 2), losses: unpack(stored && stored.losses, 2), evals: unpack(stored && stored.evals, 3),
    reshapedEvals: unpack(stored && stored.reshapedEvals, 3),
  };
}

function setText(el, text) {
  if (el.textContent !== text) el.textContent = text;
}

// The scalars of one Progress for the card and the CSV: the agent's metrics (the last ones
// reported when this chunk ran no update), then ε, entropy and the learning rate where it has them.
function metricsOf(p, previous = {}) {
  const out = { ...(Object.keys(p.metrics || {}).length ? p.metrics : previous) };
  if (p.epsilon !== null && p.epsilon !== undefined) out['ε'] = p.epsilon;
  if (p.entropy !== null && p.entropy !== undefined && out.entropy === undefined) out.entropy = p.entropy;
  if (Number.isFinite(p.learning_rate)) out.learning_rate = p.learning_rate;
  if (Number.isFinite(p.steps_per_second)) out.steps_per_s = p.steps_per_second;
  return out;
}

const formatNumber = (v) => (Number.isInteger(v) && Math.abs(v) < 1e6 ? String(v) : Number(v).toPrecision(3));

function formatTime(s) {
  if (!Number.isFinite(s) || s < 0) return '–';
  if (s < 90) return `${Math.round(s)} s`;
  return `${Math.floor(s / 60)} min ${Math.round(s % 60)} s`;
}
