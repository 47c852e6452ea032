// The flight loop on the main thread: input (keyboard, touch) -> action -> env.step at 50 steps/s,
// the HUD and the end-of-episode banner. The env records each flight as it goes (in wasm); a
// finished human or heuristic flight is handed to the demonstrations panel.
// The physics, the heuristic and every policy are wasm calls; this file only schedules them.

const STEP_MS = 20;              // 50 steps per second, the env's FPS
const PAUSE_AFTER_EPISODE_MS = 1600;
// Figures that change 50 times a second cannot be read, and every HUD change costs the main thread
// a style, layout and paint pass: 10 updates a second are readable and cheap.
const HUD_MS = 100;

const OUTCOME_TEXT = {
  Landed: ['Landed!', 'landed'],
  Crashed: ['Crashed', 'crashed'],
  OutOfBounds: ['Out of bounds', 'out_of_bounds'],
  TimeLimit: ['Time limit', 'time_limit'],
};

const OBS_LABELS = ['x', 'y', 'vx', 'vy', 'angle', 'ang. vel', 'right leg', 'left leg'];

// Keys -> engines. Gymnasium's action 1 ("left orientation engine") pushes the craft left and
// turns it counter-clockwise, so the left arrow maps to it; 3 is its mirror.
const KEYMAP = {
  ArrowUp: 'up', KeyW: 'up', ArrowLeft: 'left', KeyA: 'left', ArrowRight: 'right', KeyD: 'right',
};
const DISCRETE = { none: 0, left: 1, up: 2, right: 3 };

export class Flight {
  constructor({ wasm, renderer, hud, outcomeBox, onEpisode, onStep, onError }) {
    this.wasm = wasm;
    this.renderer = renderer;
    this.hud = hud;
    this.outcomeBox = outcomeBox;
    this.onEpisode = onEpisode;       // (episode) => void, for human and heuristic flights
    this.onStep = onStep || (() => {});
    this.onError = onError;
    this.pressed = new Map();         // engine name -> time pressed (most recent wins in discrete mode)
    this.pilot = { kind: 'human' };
    this.paused = false;
    this.seed = 0;
    this.autoNextSeed = true;
    this.record = true;
    this.envConfig = null;
    this.stepsDone = 0;               // total env steps on this page (tests read it)
    this.dirty = true;                // the scene must be drawn again although no step was taken
    this.hudAt = -Infinity;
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

  setPilot(pilot) {
    this.pilot = pilot;
    this.reset();
  }

  reset(seed = this.seed) {
    this.seed = seed >>> 0;
    this.obs = Array.from(this.env.reset(this.seed));
    this.lastReward = 0;
    this.ret = 0;
    this.len = 0;
    this.outcome = null;
    this.endedAt = 0;
    // A human flight waits for the first key press, so nobody loses an episode while reading.
    this.waiting = this.pilot.kind === 'human';
    this.outcomeBox.hidden = true;
    this.showWaiting();
    this.onSeed && this.onSeed(this.seed);
    this.render(true);
  }

  showWaiting() {
    if (!this.waiting) return;
    this.outcomeBox.hidden = false;
    this.outcomeBox.className = 'outcome';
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
        while (acc >= STEP_MS) {
          acc -= STEP_MS;
          this.tick(now);
        }
        // The scene moves with the env's 50 steps/s, so a frame without a step is not drawn again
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
    if (this.outcome) {
      if (now - this.endedAt > PAUSE_AFTER_EPISODE_MS) this.reset(this.autoNextSeed ? this.seed + 1 : this.seed);
      return;
    }
    if (this.waiting) return;
    const action = this.chooseAction(this.obs);
    const step = this.env.step(action);
    this.stepsDone++;
    this.obs = Array.from(step.obs);
    this.lastReward = step.reward;
    this.ret += step.reward;
    this.len++;
    this.onStep(step, this);
    if (step.terminated || step.truncated) this.finish(step, now);
  }

  chooseAction(obs) {
    switch (this.pilot.kind) {
      case 'heuristic': return this.env.heuristic(Float32Array.from(obs));
      case 'policy': return this.pilot.policy.act(Float32Array.from(obs));
      default: return this.humanAction();
    }
  }

  humanAction() {
    const on = (k) => this.pressed.has(k);
    if (this.continuous) {
      const lateral = (on('right') ? 1 : 0) - (on('left') ? 1 : 0);
      return { Continuous: [on('up') ? 1 : -1, lateral] };
    }
    let best = 'none';
    let bestT = -1;
    for (const [k, t] of this.pressed) if (t > bestT) { best = k; bestT = t; }
    return { Discrete: DISCRETE[best] };
  }

  finish(step, now) {
    const outcome = step.outcome || (step.truncated ? 'TimeLimit' : 'Crashed');
    this.outcome = outcome;
    this.endedAt = now;
    const [text, cls] = OUTCOME_TEXT[outcome] || [outcome, ''];
    this.outcomeBox.hidden = false;
    this.outcomeBox.className = `outcome ${cls}`;
    this.outcomeBox.innerHTML = `${text}<small>return ${this.ret.toFixed(1)} in ${this.len} steps</small>`;
    this.renderHud(true);
    // The env recorded the flight itself; the listener may take it as a demonstration now,
    // before the next reset starts a new recording.
    const episode = { seed: this.seed, ret: this.ret, len: this.len, outcome, continuous: this.continuous };
    if (this.onEpisode) this.onEpisode(episode, this.pilot);
  }

  render(forceHud = false) {
    if (!this.env) return;
    this.dirty = false;
    this.renderer.draw(this.env.render_state(), !this.paused && !this.waiting);
    this.renderHud(forceHud);
  }

  // The HUD's nodes are made once; updates only change the text of the values that moved.
  buildHud() {
    const labels = [...OBS_LABELS, null, 'step reward', 'return', 'step', 'outcome'];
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
    this.hudValues.slice(0, OBS_LABELS.length).forEach((v, i) => { v.dataset.obs = String(i); });
    this.hud.replaceChildren(...nodes);
  }

  renderHud(force = false) {
    const now = performance.now();
    if (!force && now - this.hudAt < HUD_MS) return;
    this.hudAt = now;
    const texts = this.obs.map((v, i) => (i >= 6 ? (v > 0.5 ? 'contact' : '–') : v.toFixed(3)));
    texts.push(this.lastReward.toFixed(2), this.ret.toFixed(1), String(this.len),
      this.outcome ? OUTCOME_TEXT[this.outcome]?.[0] ?? this.outcome : 'flying');
    texts.forEach((text, i) => {
      const node = this.hudValues[i];
      if (node.textContent !== text) node.textContent = text;
    });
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
      const engine = KEYMAP[e.code];
      if (!engine || editable(e.target)) return;
      e.preventDefault();              // arrows must not scroll the page while flying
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
