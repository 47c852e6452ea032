// The flight loop on the main thread: input (keyboard, touch) -> action -> env.step_by at the
// env's steps/s (its FPS, from the module's `env_info`) times the chosen speed, the HUD, who is flying, and the end-of-episode banner. The env
// records each flight as it goes (in wasm), with who acted at every step; a finished flight is
// handed to the demonstrations panel. While a policy flies, a thruster key hands the controls to
// the person; they go back after HANDBACK_SECONDS of flight without input in the air, or on Space.
// The physics, the heuristic and every policy are wasm calls; this file only schedules them.
// The flight on screen can be put back to any of its steps (scrubTo: the module restores the env)
// and flown on from there by the person or the pilot (retryFromHere): a retry is a new flight, a
// branch of the first one (see timeline.js).

import { groupSums, termGroups, termText, termTotals } from './timeline.js';

// Wall-clock pacing only: the env steps 1/FPS s each time, so a flight is the same at any speed.
export const SPEEDS = [0.25, 0.5, 1, 2, 4];
// Nobody reacts fast enough to fly faster than real time: 2x and 4x are for watching policies,
// and a person who takes the controls flies at 1x at most until they hand back.
export const HUMAN_MAX_SPEED = 1;
// One second of flight time without a key held hands the controls back to the policy. Counted in
// env steps (the env's FPS of them), not wall time: in slow motion the person gets the same flight
// time to react, and a scripted flight hands back at the same step on any machine.
export const HANDBACK_SECONDS = 1;
const PAUSE_AFTER_EPISODE_MS = 1600;
// Figures that change 50 times a second cannot be read, and every HUD change costs the main thread
// a style, layout and paint pass: 10 updates a second are readable and cheap.
const HUD_MS = 100;

// Keys -> engines. Gymnasium's "left orientation engine" pushes the craft left and turns it
// counter-clockwise, so the left arrow fires it; the module turns held engines into an action.
const KEYMAP = {
  ArrowUp: 'up', KeyW: 'up', ArrowLeft: 'left', KeyA: 'left', ArrowRight: 'right', KeyD: 'right',
};

export class Flight {
  constructor({ wasm, renderer, hud, who, outcomeBox, onEpisode, onStep, onError }) {
    this.wasm = wasm;
    // The env's constants: its FPS (one env step is 1/FPS s of flight, whatever the speed) and
    // the observation's labels.
    this.envInfo = wasm.env_info();
    this.stepMs = 1000 / this.envInfo.fps;
    this.handbackSteps = Math.round(HANDBACK_SECONDS * this.envInfo.fps);
    // How the module names and colours each way a flight ends.
    this.outcomes = new Map(this.envInfo.outcomes.map((o) => [o.name, o]));
    // The reward's terms as the module groups them (shaping, fuel, crash, rest).
    this.termGroups = termGroups(this.envInfo);
    this.renderer = renderer;
    this.hud = hud;
    this.outcomeBox = outcomeBox;
    this.onEpisode = onEpisode;       // (episode, pilot) => void, at the end of every flight
    this.onStep = onStep || (() => {});
    this.onShow = null;               // (flight) => void: a scrubbed state is on screen
    this.onError = onError;
    this.pressed = new Map();         // engine name -> time pressed (most recent wins in discrete mode)
    this.pilot = { kind: 'human', source: 'human' };
    this.speed = 1;
    // Keys held since before this time do not take over (a key still held from the last flight).
    this.armedAt = 0;
    // For the browser tests: a function obs -> action or null that stands in for the keyboard
    // (null: no key held). It takes over exactly as a key press does.
    this.scriptedInput = null;
    this.paused = false;
    this.seed = 0;
    this.autoNextSeed = true;
    this.record = true;
    this.envConfig = null;
    this.stepsDone = 0;               // total env steps on this page (tests read it)
    this.dirty = true;                // the scene must be drawn again although no step was taken
    this.hudAt = -Infinity;
    // Per step of the flight on screen: { reward, actor, takeOver, terms } for the timeline.
    this.trace = [];
    this.scrub = null;                // the step shown while the flight is scrubbed, else null
    this.replaying = false;           // a scrubbed flight playing its recorded steps on
    this.finalOutcome = null;         // how the flight on screen ended, once it has
    this.branchFrom = null;           // { parent: flight id, step } for a retry
    this.demoId = null;               // the flight's id in the demonstrations, once kept
    this.viewLabel = null;            // what a flight brought onto the timeline is (an evaluation flight, ...)
    this.keepForBranch = null;        // (flight) => id: keeps the flight on screen as a demonstration
    this.holdEnd = false;             // a finished flight stays on screen until the person moves on
    this.lastSeekMs = null;           // how long the module took to restore the last scrubbed step
    this.timeline = null;
    this.who = who;
    this.buildHud();
    this.bindInput();
  }

  // (Re)creates the env; a bad configuration throws the env's own error message.
  configure(envConfig) {
    const env = new this.wasm.Env(envConfig);
    if (this.env) this.env.free();
    this.env = env;
    this.envConfig = env.config();
    this.reset();
  }

  get continuous() { return !!(this.envConfig && this.envConfig.continuous); }

  // `pilot`: { kind: 'human' | 'heuristic' | 'policy', source: the demonstrations' source name,
  // policy: { act(obs) } for a policy }.
  setPilot(pilot) {
    this.pilot = pilot;
    this.reset();
    if (this.onPilot) this.onPilot(pilot);
  }

  setSpeed(speed) {
    if (!SPEEDS.includes(speed)) throw new Error(`speed ${speed} is not one of ${SPEEDS.join(', ')}`);
    this.speed = speed;
    this.renderHud(true);
  }

  // Who is at the controls: the person flies a human flight, and a policy's flight once taken over.
  get humanFlying() { return this.pilot.kind === 'human' || this.takenOver; }

  get effectiveSpeed() { return this.humanFlying ? Math.min(this.speed, HUMAN_MAX_SPEED) : this.speed; }

  reset(seed = this.seed) {
    this.seed = seed >>> 0;
    this.obs = Array.from(this.env.reset(this.seed));
    this.lastReward = 0;
    this.ret = 0;
    this.len = 0;
    this.outcome = null;
    this.endedAt = 0;
    this.takenOver = false;
    this.idleSteps = 0;
    this.takeovers = 0;
    this.humanSteps = 0;
    this.flightSpeed = Infinity;      // the slowest pace any step of this flight was flown at
    this.trace = [];
    this.scrub = null;
    this.replaying = false;
    this.finalOutcome = null;
    this.branchFrom = null;
    this.demoId = null;
    this.viewLabel = null;
    this.armedAt = performance.now();
    // A human flight waits for the first key press, so nobody loses an episode while reading.
    this.waiting = this.pilot.kind === 'human';
    this.outcomeBox.hidden = true;
    this.showWaiting();
    this.onSeed && this.onSeed(this.seed);
    this.render(true);
    this.timeline?.changed();
  }

  // ---- the timeline: scrub, replay, retry -------------------------------------------------------

  // Puts the flight on screen back to just after step `k` (0: the reset); the canvas, HUD and
  // insight show that state. The flight stops there until it is played on or retried; scrubbed
  // (or played) back to the last step of a flight still under way, it goes on live from there
  // (paused, if the page is).
  scrubTo(k) {
    const n = this.trace.length;
    if (!n) return false;
    k = Math.max(0, Math.min(n, Math.round(k)));
    const t0 = performance.now();
    this.obs = Array.from(this.env.seek(k));
    this.lastSeekMs = performance.now() - t0;
    const live = k === n && !this.finalOutcome;
    this.scrub = live ? null : k;
    if (live) this.replaying = false;
    this.waiting = false;
    this.showPosition(k);
    return true;
  }

  // The HUD figures and the outcome box at step `k` of the trace.
  showPosition(k) {
    const n = this.trace.length;
    this.len = k;
    this.ret = 0;
    for (let t = 0; t < k; t++) this.ret += this.trace[t].reward;
    this.lastReward = k > 0 ? this.trace[k - 1].reward : 0;
    this.outcome = k === n ? this.finalOutcome : null;
    if (this.outcome) this.showOutcome();
    else this.outcomeBox.hidden = true;
    this.dirty = true;
    this.render(true);
    if (this.onShow) this.onShow(this);
    this.timeline?.changed();
  }

  // Plays the recorded steps on from the scrubbed one (at the chosen speed), or stops.
  toggleReplay() {
    if (this.scrub === null) return;
    this.replaying = !this.replaying && this.scrub < this.trace.length;
    this.timeline?.changed();
  }

  replayStep() {
    if (this.scrub === null || this.scrub >= this.trace.length) {
      this.replaying = false;
      this.timeline?.changed();
      return;
    }
    this.scrubTo(this.scrub + 1);
    this.stepsDone++;
  }

  // Flies on from the scrubbed step: `who` 'you' (the person takes the controls) or 'pilot'
  // (the heuristic or the agent on screen). The flight's steps after this one are replaced; the
  // first flight stays in the demonstrations (kept now if it was not) and the new one is its
  // branch.
  retryFromHere(who) {
    const k = this.scrub;
    if (k === null) throw new Error('scrub the timeline to a moment first');
    if (this.finalOutcome && k >= this.trace.length) throw new Error('the flight has ended there: scrub back first');
    if (this.demoId === null && this.keepForBranch) this.demoId = this.keepForBranch(this);
    if (this.demoId === null) throw new Error('the flight could not be kept as a demonstration to branch from');
    this.branchFrom = { parent: this.demoId, step: k };
    this.demoId = null;
    this.viewLabel = null;
    this.trace.length = k;
    this.humanSteps = this.trace.filter((s) => s.actor === 'human').length;
    this.takeovers = this.trace.filter((s, t) => s.takeOver && !(t > 0 && this.trace[t - 1].takeOver)).length;
    this.scrub = null;
    this.replaying = false;
    this.finalOutcome = null;
    this.outcome = null;
    this.outcomeBox.hidden = true;
    this.waiting = false;
    this.idleSteps = 0;
    this.armedAt = performance.now();
    this.takenOver = false;
    if (who === 'you' && this.pilot.kind !== 'human') {
      this.takenOver = true;
      this.takeovers++;
    }
    this.flightSpeed = Infinity;
    this.renderHud(true);
    this.timeline?.changed();
  }

  // Shows flight `index` of `demos` on the timeline, scrubbed to its end (the module replays it).
  viewDemo(demos, index, id) {
    this.env.load_demo(demos, index);
    this.showLoadedFlight({ demoId: id, label: null });
  }

  // Flies `agent` (the pilot on screen, e.g. a run's weights) for one greedy episode from `seed`
  // in the module and shows it on the timeline, scrubbed to its end: an evaluation flight, or a
  // clone's flight on the seed of one of the person's. `label` says which on the timeline.
  viewAgentFlight(agent, seed, label) {
    this.env.fly_agent(agent, seed >>> 0, true);
    this.showLoadedFlight({ demoId: null, label });
  }

  // The flight the env has just been given (load_demo, fly_agent) on the timeline, at its end.
  showLoadedFlight({ demoId, label }) {
    const steps = this.env.flight_steps();
    this.trace = Array.from(steps, (s) => ({ reward: s.reward, actor: s.actor, takeOver: s.take_over, terms: s.terms || null }));
    const last = steps.at(-1);
    this.finalOutcome = last ? last.outcome : null;
    this.seed = this.env.flight_seed();
    this.onSeed && this.onSeed(this.seed);
    this.branchFrom = null;
    this.demoId = demoId;
    this.viewLabel = label;
    this.takenOver = false;
    this.humanSteps = this.trace.filter((s) => s.actor === 'human').length;
    this.takeovers = 0;
    this.flightSpeed = Infinity;
    this.scrubTo(this.trace.length);
  }

  showWaiting() {
    if (!this.waiting) return;
    this.outcomeBox.hidden = false;
    this.outcomeBox.className = 'outcome';
    delete this.outcomeBox.dataset.kind;
    this.outcomeBox.innerHTML = 'Press <kbd>↑</kbd> or <kbd>▲</kbd> to start<small>← → steer, ↑ main engine</small>';
  }

  start() {
    let last = performance.now();
    let acc = 0;
    const frame = (now) => {
      // After a stalled frame the flight slows down rather than replaying a burst of steps in one
      // frame (which would stall the next one too); a background tab does not replay minutes.
      const dt = Math.min(now - last, 100);
      last = now;
      if (!this.paused) acc += dt;
      try {
        const before = this.stepsDone;
        // A step costs stepMs of wall time divided by the speed, asked again after every step:
        // a take-over in the middle of a 4x frame slows the rest of that frame down at once.
        for (let cost = this.stepMs / this.effectiveSpeed; acc >= cost; cost = this.stepMs / this.effectiveSpeed) {
          acc -= cost;
          this.tick(now);
        }
        // The scene moves with the env's steps, so a frame without a step is not drawn again
        // (each canvas frame costs the compositor a full-size copy, and on a 60 Hz screen one frame
        // in six has no step); the exhaust ages per step too. Between episodes, when no steps
        // come, it still fades frame by frame.
        const fading = this.outcome && !this.paused && this.renderer.animating();
        if (this.stepsDone !== before || this.dirty || fading) this.render();
      } catch (err) {
        this.onError(err);
        this.paused = true;
      }
      requestAnimationFrame(frame);
    };
    requestAnimationFrame(frame);
  }

  tick(now) {
    if (this.scrub !== null) {
      if (this.replaying) this.replayStep();
      return;
    }
    if (this.outcome) {
      if (this.holdEnd) return;
      if (now - this.endedAt > PAUSE_AFTER_EPISODE_MS) this.reset(this.autoNextSeed ? this.seed + 1 : this.seed);
      return;
    }
    if (this.waiting) return;
    const obs = Float32Array.from(this.obs);
    const input = this.readInput(obs);
    let action;
    let actor;
    let policyAction = null;
    if (this.pilot.kind === 'human') {
      action = input.action;
      actor = 'human';
    } else {
      // The policy is asked at every step, also while the person flies: its action at the states
      // the person corrected is what the correction is measured against.
      const own = this.pilot.kind === 'heuristic' ? this.env.heuristic(obs) : this.pilot.policy.act(obs);
      this.updateControl(input.active);
      if (this.takenOver) {
        action = input.action;
        actor = 'human';
        policyAction = own;
      } else {
        action = own;
        actor = this.pilot.kind === 'heuristic' ? 'expert' : 'policy';
      }
    }
    if (actor === 'human') this.humanSteps++;
    this.flightSpeed = Math.min(this.flightSpeed, this.effectiveSpeed);
    const step = this.env.step_by(action, actor, policyAction);
    this.stepsDone++;
    this.trace.push({ reward: step.reward, actor, takeOver: actor === 'human' && policyAction !== null, terms: step.terms || null });
    this.obs = Array.from(step.obs);
    this.lastReward = step.reward;
    this.ret += step.reward;
    this.len++;
    this.onStep(step, this);
    if (step.terminated || step.truncated) this.finish(step, now);
    else if (this.timeline && (this.len % 5 === 0)) this.timeline.changed();
  }

  // Take-over: a key pressed during this flight (or the test's script) gives the person the
  // controls at once; HANDBACK_SECONDS of flight without one give them back.
  updateControl(active) {
    if (active) {
      if (!this.takenOver) {
        this.takenOver = true;
        this.takeovers++;
        this.renderHud(true);
      }
      this.idleSteps = 0;
    } else if (this.takenOver && !this.standing() && ++this.idleSteps >= this.handbackSteps) {
      this.handBack();
    }
  }

  // Both legs on the ground: a person who has set the lander down waits for it to come to rest
  // without a key held, and the landing stays theirs (the controls do not go back meanwhile).
  standing() {
    const contact = this.envInfo.obs_is_contact;
    return contact.some((c) => c) && this.obs.every((v, i) => !contact[i] || v > 0.5);
  }

  // The person's action this step, and whether they are giving input at all (a key pressed
  // during this flight; keys held from before it do not count).
  readInput(obs) {
    if (this.scriptedInput) {
      const scripted = this.scriptedInput(obs);
      return { active: scripted !== null, action: scripted ?? this.keyAction() };
    }
    let active = false;
    for (const t of this.pressed.values()) if (t >= this.armedAt) active = true;
    return { active, action: this.keyAction() };
  }

  // Space, or a second without input: the policy flies again. Keys still held do not take over
  // again until pressed anew.
  handBack() {
    if (!this.takenOver) return;
    this.takenOver = false;
    this.idleSteps = 0;
    this.armedAt = performance.now();
    this.renderHud(true);
  }

  // The engines held, as the module's action: in the discrete env only the key pressed last fires.
  keyAction() {
    let held = [...this.pressed.keys()];
    if (!this.continuous && held.length > 1) held = [[...this.pressed].reduce((a, b) => (b[1] > a[1] ? b : a))[0]];
    const on = (engine) => held.includes(engine);
    return this.wasm.thruster_action(on('up'), on('left'), on('right'), this.continuous);
  }

  // The end-of-flight banner: outcome, return, and the reward's totals per term.
  showOutcome() {
    const text = this.outcomeLabel(this.outcome);
    this.outcomeBox.hidden = false;
    this.outcomeBox.className = 'outcome';
    this.outcomeBox.dataset.kind = this.outcomes.get(this.outcome)?.kind ?? '';
    const terms = termText(termTotals(this.termGroups, this.trace, this.len));
    this.outcomeBox.innerHTML = `${text}<small>return ${this.ret.toFixed(1)} in ${this.len} steps</small>${terms ? `<small class="terms">${terms}</small>` : ''}`;
  }

  outcomeLabel(outcome) { return this.outcomes.get(outcome)?.label ?? String(outcome); }

  finish(step, now) {
    const outcome = step.outcome;
    this.outcome = outcome;
    this.finalOutcome = outcome;
    this.endedAt = now;
    this.showOutcome();
    this.takenOver = false;
    this.renderHud(true);
    // The env recorded the flight itself; the listener may take it as a demonstration now,
    // before the next reset starts a new recording.
    const episode = {
      seed: this.seed, ret: this.ret, len: this.len, outcome, continuous: this.continuous,
      takeovers: this.takeovers, humanSteps: this.humanSteps,
      speed: Number.isFinite(this.flightSpeed) ? this.flightSpeed : this.speed,
      branch: this.branchFrom,
    };
    if (this.onEpisode) this.onEpisode(episode, this.pilot);
    this.timeline?.changed();
  }

  render(forceHud = false) {
    if (!this.env) return;
    this.dirty = false;
    this.renderer.draw(this.env.render_state(), !this.paused && !this.waiting && this.scrub === null);
    this.renderHud(forceHud);
  }

  // The HUD's nodes are made once; updates only change the text of the values that moved. Under
  // the flight's figures, one row per group of reward terms: this step's and the flight's so far.
  buildHud() {
    const obsLabels = this.envInfo.obs_labels;
    const labels = [...obsLabels, null, 'step reward', 'return', 'step', 'outcome', null, 'terms',
      ...this.termGroups.map(([group]) => group)];
    this.hudValues = [];
    const nodes = [];
    for (const label of labels) {
      if (label === null) {
        const sep = document.createElement('span');
        sep.className = 'sep';
        nodes.push(sep);
        continue;
      }
      const k = document.createElement('span');
      k.className = 'k';
      k.textContent = label;
      const v = document.createElement('span');
      v.className = 'v';
      v.textContent = '–';
      nodes.push(k, v);
      this.hudValues.push(v);
    }
    this.hudValues.slice(0, obsLabels.length).forEach((v, i) => { v.dataset.obs = String(i); });
    this.hudTermsAt = obsLabels.length + 4;
    this.hudValues[this.hudTermsAt].textContent = 'step · flight';
    this.hudValues[this.hudTermsAt].classList.add('term');
    // Each group's value is two figures, this step's and the flight's (a phone shows the latter).
    this.termGroups.forEach(([group], i) => {
      const v = this.hudValues[this.hudTermsAt + 1 + i];
      v.dataset.group = group;
      v.classList.add('term');
      const now = document.createElement('span');
      now.className = 'now';
      const total = document.createElement('span');
      total.className = 'total';
      v.replaceChildren(now, total);
    });
    this.hud.replaceChildren(...nodes);
  }

  // Per group of terms: this step's value and the flight's total up to it, e.g. "+0.31 · +142".
  termRows() {
    const k = this.len;
    const groups = this.termGroups;
    const step = k > 0 && this.trace[k - 1]?.terms ? groupSums(groups, this.trace[k - 1].terms) : null;
    const totals = groups.map(() => 0);
    for (let t = 0; t < k; t++) {
      const terms = this.trace[t].terms;
      if (terms) groupSums(groups, terms).forEach(([, v], i) => { totals[i] += v; });
    }
    // A figure that rounds to zero is +0, not −0.
    const sign = (v, digits) => `${Number(v.toFixed(digits)) < 0 ? '−' : '+'}${Math.abs(v).toFixed(digits)}`;
    return totals.map((total, i) => [sign(step ? step[i][1] : 0, 2), sign(total, Math.abs(total) >= 100 ? 0 : 1)]);
  }

  renderHud(force = false) {
    const now = performance.now();
    if (!force && now - this.hudAt < HUD_MS) return;
    this.hudAt = now;
    const contact = this.envInfo.obs_is_contact;
    const texts = this.obs.map((v, i) => (contact[i] ? (v > 0.5 ? 'contact' : '–') : v.toFixed(3)));
    texts.push(this.lastReward.toFixed(2), this.ret.toFixed(1), String(this.len),
      this.outcome ? this.outcomeLabel(this.outcome) : this.scrub !== null ? 'rewound' : 'flying',
      'step · flight', ...this.termRows());
    texts.forEach((text, i) => {
      const node = this.hudValues[i];
      if (Array.isArray(text)) {
        text.forEach((t, j) => { if (node.children[j].textContent !== t) node.children[j].textContent = t; });
      } else if (node.textContent !== text) {
        node.textContent = text;
      }
    });
    this.renderWho();
  }

  // The banner that says who has the controls, with the take-over countdown.
  renderWho() {
    if (!this.who) return;
    const kind = this.pilot.kind;
    const pilotName = kind === 'heuristic' ? 'heuristic' : 'agent';
    let text;
    let hint = '';
    if (this.scrub !== null) {
      text = `REWOUND to step ${this.scrub}`;
      if (!(this.finalOutcome && this.scrub >= this.trace.length)) hint = 'a thruster key flies on from here';
    } else if (kind === 'human') {
      text = 'YOU flying';
    } else if (this.takenOver) {
      const left = ((this.handbackSteps - this.idleSteps) * this.stepMs) / this.effectiveSpeed / 1000;
      text = `YOU flying — returns to ${pilotName} in ${left.toFixed(1)} s`;
      hint = 'Space hands back now';
    } else {
      text = `${pilotName.toUpperCase()} flying`;
      if (!this.outcome && !this.paused) hint = 'a thruster key takes over';
    }
    const pace = this.effectiveSpeed === this.speed ? `${this.speed}×` : `${this.effectiveSpeed}× while you fly`;
    const full = `${text} · ${this.paused ? 'paused' : pace}${hint ? ` · ${hint}` : ''}`;
    const actor = this.humanFlying ? 'human' : kind === 'heuristic' ? 'expert' : 'policy';
    if (this.who.textContent !== full) this.who.textContent = full;
    if (this.who.dataset.actor !== actor) this.who.dataset.actor = actor;
  }

  press(engine, down) {
    if (down) {
      if (!this.pressed.has(engine)) this.pressed.set(engine, performance.now());
      if (this.waiting && this.pilot.kind === 'human') {
        this.waiting = false;
        this.outcomeBox.hidden = true;
      }
    } else {
      this.pressed.delete(engine);
    }
  }

  bindInput() {
    const editable = (el) => el && (el.tagName === 'INPUT' || el.tagName === 'SELECT' || el.tagName === 'TEXTAREA');
    window.addEventListener('keydown', (e) => {
      if (!editable(e.target) && this.timeline && this.timeline.handleKey(e)) return;
      if (e.code === 'Space' && this.takenOver && !editable(e.target)) {
        e.preventDefault();            // not a click on the focused button as well
        this.handBack();
        return;
      }
      const engine = KEYMAP[e.code];
      if (!engine || editable(e.target)) return;
      e.preventDefault();              // arrows must not scroll the page while flying
      // A thruster key on a rewound flight: the person flies on from there.
      if (this.scrub !== null && !e.repeat && !this.timeline.retry('you')) return;
      this.press(engine, true);
    });
    window.addEventListener('keyup', (e) => {
      const engine = KEYMAP[e.code];
      if (engine) this.press(engine, false);
    });
    window.addEventListener('blur', () => this.pressed.clear());
    for (const btn of document.querySelectorAll('.thruster')) {
      const engine = btn.dataset.key;
      const down = (e) => { e.preventDefault(); btn.classList.add('on'); this.press(engine, true); };
      const up = (e) => { e.preventDefault(); btn.classList.remove('on'); this.press(engine, false); };
      btn.addEventListener('pointerdown', down);
      btn.addEventListener('pointerup', up);
      btn.addEventListener('pointercancel', up);
      btn.addEventListener('pointerleave', up);
    }
  }
}
