// Landing goals for a GCSL pilot: a click on the scene commands the agent to come to rest at that
// x, the canvas marks the spot, and the insight overlay shows the goal and the lander's distance
// to it. Whether a spot can be a goal (on the terrain, flat enough for both legs) and what the
// policy is given are decided in wasm (`Agent.set_goal`); this file turns clicks into that call,
// keeps the goal across episodes (each has a new terrain: the spot is checked again), and draws.

import { errorText } from './dom.js';

export class GoalControl {
  constructor({ canvas, renderer, flight, trainer, notify }) {
    this.canvas = canvas;
    this.renderer = renderer;
    this.flight = flight;
    this.trainer = trainer;
    this.notify = notify;
    this.x = null;             // the commanded goal's observation x, null: the pad
    canvas.addEventListener('click', (e) => this.click(e));
    renderer.decorate = (ctx, st, r) => this.draw(ctx, st, r);
    const onSeed = flight.onSeed;
    flight.onSeed = (seed) => { if (onSeed) onSeed(seed); this.episodeStarted(); };
  }

  // The agent at the controls, if it takes landing goals (the module's `goal()` is null for
  // one that does not).
  agent() {
    const flying = this.trainer.flying;
    if (this.flight.pilot.kind !== 'policy' || !flying) return null;
    return flying.agent.goal() !== null ? flying.agent : null;
  }

  click(e) {
    const agent = this.agent();
    if (!agent) {
      this.notify('Landing goals are for a GCSL pilot: fly a GCSL run or the pretrained GCSL, then click the ground.', 'info');
      return;
    }
    // The canvas shows the whole world's width (the renderer's `world`); the module turns the
    // world x into the observation's.
    const rect = this.canvas.getBoundingClientRect();
    const share = (e.clientX - rect.left) / rect.width;
    this.command(agent, { worldX: share * this.renderer.world[0] }, true);
  }

  // Sets the goal on the agent at `{ worldX }` (a click) or `{ x }` (an observation x); a refused
  // spot keeps the previous goal and says why.
  command(agent, { x, worldX }, fromClick) {
    try {
      const env = this.flight.env;
      const goal = worldX === undefined ? agent.set_goal(env, x) : agent.set_goal_at_world(env, worldX);
      this.x = goal.x;
      if (fromClick) this.notify(`Landing goal set at x ${goal.x.toFixed(2)}.`, 'ok', 2500);
      this.flight.dirty = true;
      return true;
    } catch (err) {
      if (fromClick) this.notify(`No landing there: ${errorText(err)}.`, 'error', 5000);
      return false;
    }
  }

  // A new episode has new terrain: the spot stays the goal if a lander can still rest there.
  episodeStarted() {
    const agent = this.agent();
    if (this.x === null || !agent) return;
    if (!this.command(agent, { x: this.x }, false)) {
      agent.clear_goal();
      this.notify(`x ${this.x.toFixed(2)} is not flat ground on this terrain: the goal is the pad again.`, 'info', 4000);
      this.x = null;
    }
  }

  // The goal the agent commands itself ({x, y} in observation coordinates), or null.
  goal() {
    const agent = this.agent();
    return agent ? agent.goal() : null;
  }

  // A marker on the ground at the goal: a post with a ring, drawn below the lander.
  draw(ctx, st, r) {
    const goal = this.x === null ? null : this.goal();
    if (!goal || st.terrain.length < 2) return;
    const wx = goal.world_x;
    const i = Math.max(0, Math.min(st.terrain.length - 2, st.terrain.findIndex((p) => p[0] > wx) - 1));
    const [[x0, y0], [x1, y1]] = [st.terrain[i], st.terrain[i + 1]];
    const ground = y0 + ((wx - x0) / ((x1 - x0) || 1)) * (y1 - y0);
    const [px, py] = r.toPx([wx, ground]);
    const [, top] = r.toPx([wx, ground + 1.2]);
    ctx.strokeStyle = '#4cf0b0';
    ctx.lineWidth = Math.max(1.5, r.scale * 0.06);
    ctx.beginPath(); ctx.moveTo(px, py); ctx.lineTo(px, top); ctx.stroke();
    ctx.beginPath(); ctx.arc(px, top, r.scale * 0.22, 0, Math.PI * 2); ctx.stroke();
    ctx.beginPath(); ctx.moveTo(px - r.scale * 0.7, py); ctx.lineTo(px + r.scale * 0.7, py); ctx.stroke();
  }
}

// Lines for the insight overlay: the goal the agent commands and the lander's distance to it.
// `index`: where x and y sit in an observation (the module's `env_info().obs_index`).
export function goalRows(agent, obs, index) {
  const goal = agent ? agent.goal() : null;
  if (!goal) return [];
  const row = document.createElement('div');
  row.className = 'goal';
  row.dataset.goalX = goal.x.toFixed(3);
  const dx = obs[index.x] - goal.x;
  const dy = obs[index.y] - goal.y;
  const where = Math.abs(goal.x) < 1e-6 ? 'the pad' : `x ${goal.x.toFixed(2)}`;
  row.textContent = `goal: at rest on ${where} · distance ${Math.hypot(dx, dy).toFixed(2)} (Δx ${dx.toFixed(2)})`;
  return [row];
}
