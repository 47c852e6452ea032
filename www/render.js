// Draws the environment's RenderState on a canvas. Pure drawing: the physics lives in the wasm
// module; the only state kept here is decorative (stars, exhaust particles), which never feeds back.

const HULL_FILL = 'rgb(128,102,230)';
const HULL_EDGE = 'rgb(77,77,128)';
const FLAG = 'rgb(204,204,0)';

// Gymnasium draws its flags in viewport pixels: a 50 px pole, a flag 25 px long and 10 px high.
// Decoration only (not the env's): turned into world units with the env's pixels per unit.
const FLAG_PX = { pole: 50, length: 25, height: 10 };

// The drawing's sizes in world units, from the env's constants (the module's `env_info`): one
// Gymnasium pixel, and how far below the hull's origin its bottom edge (LANDER_POLY's third and
// fourth vertices, where the main engine's exhaust comes out) and how far out its sides are.
export function geometry(envInfo) {
  const px = 1 / envInfo.scale;
  const [bottomLeft, bottomRight] = envInfo.lander_poly.slice(2, 4);
  return { px, hullBottom: -bottomLeft[1] * px, hullSide: bottomRight[0] * px };
}

export class Renderer {
  // `envInfo`: the module's `env_info()`.
  constructor(canvas, envInfo) {
    this.canvas = canvas;
    this.geo = geometry(envInfo);
    // Opaque (every frame starts from the full backdrop): the compositor copies the canvas instead
    // of blending it, which halves its per-frame cost where compositing is done in software.
    this.ctx = canvas.getContext('2d', { alpha: false });
    this.particles = [];
    // The world's width and height (the RenderState's `world_size`); pixels per world unit.
    this.world = null;
    this.scale = 1;
    // Fixed star field (seeded so it does not jump on resize), as shares of the world's width and
    // height; it is scenery, not simulation.
    let s = 12345;
    const rand = () => ((s = (s * 1103515245 + 12345) >>> 0) / 4294967296);
    this.stars = Array.from({ length: 90 }, () => ({ x: rand(), y: 0.25 + 0.75 * rand(), r: rand() }));
    const rect = canvas.getBoundingClientRect();
    const dpr = window.devicePixelRatio || 1;
    this.resize({ width: Math.round(rect.width * dpr), height: Math.round(rect.height * dpr) });
    observePixelSize(canvas, (size) => this.resize(size));
  }

  // Backing store in device pixels so lines stay crisp on high-DPI screens.
  resize({ width, height }) {
    const w = Math.max(1, width);
    const h = Math.max(1, height);
    if (this.canvas.width !== w || this.canvas.height !== h) {
      this.canvas.width = w;
      this.canvas.height = h;
    }
    this.backdropKey = null;
    if (this.last) this.draw(this.last, false);
  }

  toPx([x, y]) { return [x * this.scale, this.canvas.height - y * this.scale]; }

  path(points, close = true) {
    const ctx = this.ctx;
    ctx.beginPath();
    points.forEach((p, i) => {
      const [px, py] = this.toPx(p);
      if (i === 0) ctx.moveTo(px, py); else ctx.lineTo(px, py);
    });
    if (close) ctx.closePath();
  }

  // `advance` is false for a redraw of the same frame (resize), so particles do not age twice.
  draw(raw, advance = true) {
    const st = readState(raw, this.geo);
    this.last = raw;
    this.world = st.world;
    this.scale = this.canvas.width / st.world[0];
    this.ctx.drawImage(this.backdrop(st), 0, 0);
    if (advance) this.emitExhaust(st);
    this.drawParticles(advance);
    if (this.decorate) this.decorate(this.ctx, st, this);   // www/goal.js: the landing-goal marker

    st.legs.forEach((leg, i) => this.drawBody(leg, st.legContact[i] ? '#3ccf8e' : HULL_EDGE));
    if (st.hull.length) this.drawBody(st.hull, HULL_EDGE);
    this.drawFlames(st);
    if (st.wind) this.drawWind(st.wind[0]);
  }

  // Whether exhaust is still fading, i.e. the scene changes even when the lander does not.
  animating() { return this.particles.length > 0; }

  // Sky, stars, terrain, pad and flags change only with the episode (and the canvas size), so they
  // are painted once into a second canvas and copied in each frame: one blit instead of gradients,
  // polygon fills and ninety colour strings per frame.
  backdrop(st) {
    const { canvas } = this;
    const key = `${canvas.width}x${canvas.height}:${st.terrain.map((p) => p[1].toFixed(4)).join(',')}:${st.flags.map((f) => f.x).join(',')}`;
    if (this.backdropKey === key) return this.backdropCanvas;
    if (!this.backdropCanvas) this.backdropCanvas = document.createElement('canvas');
    const bg = this.backdropCanvas;
    bg.width = canvas.width;
    bg.height = canvas.height;
    const main = this.ctx;
    const ctx = bg.getContext('2d');
    // The path helpers draw on this.ctx; point them at the backdrop while it is painted.
    this.ctx = ctx;
    try {
      const sky = ctx.createLinearGradient(0, 0, 0, bg.height);
      sky.addColorStop(0, '#05060f');
      sky.addColorStop(1, '#1a1d3d');
      ctx.fillStyle = sky;
      ctx.fillRect(0, 0, bg.width, bg.height);

      for (const star of this.stars) {
        const [px, py] = this.toPx([star.x * st.world[0], star.y * st.world[1]]);
        const size = Math.max(1, Math.round(this.scale * this.geo.px * (1 + star.r * 1.5)));
        ctx.fillStyle = `rgba(255,255,255,${0.35 + 0.5 * star.r})`;
        ctx.fillRect(Math.round(px), Math.round(py), size, size);
      }

      // Moon surface: the terrain polyline closed down to the bottom edge.
      if (st.terrain.length > 1) {
        const ground = [[st.terrain[0][0], 0], ...st.terrain, [st.terrain[st.terrain.length - 1][0], 0]];
        this.path(ground);
        const g = ctx.createLinearGradient(0, this.toPx([0, 4])[1], 0, bg.height);
        g.addColorStop(0, '#c9cbd6');
        g.addColorStop(1, '#6d7085');
        ctx.fillStyle = g;
        ctx.fill();
        this.path(st.terrain, false);
        ctx.strokeStyle = '#eef0f8';
        ctx.lineWidth = Math.max(1, this.scale * 0.04);
        ctx.stroke();
      }

      // Landing pad: a brighter strip between the flags, then the flags themselves.
      if (st.flags.length === 2) {
        const [a, b] = st.flags;
        this.path([[a.x, a.y], [b.x, b.y]], false);
        ctx.strokeStyle = 'rgba(242,193,78,.8)';
        ctx.lineWidth = Math.max(2, this.scale * 0.08);
        ctx.stroke();
      }
      for (const f of st.flags) {
        this.path([[f.x, f.y], [f.x, f.top]], false);
        ctx.strokeStyle = '#fff';
        ctx.lineWidth = Math.max(1, this.scale * 0.035);
        ctx.stroke();
        const { px } = this.geo;
        this.path([[f.x, f.top], [f.x, f.top - FLAG_PX.height * px], [f.x + FLAG_PX.length * px, f.top - FLAG_PX.height / 2 * px]]);
        ctx.fillStyle = FLAG;
        ctx.fill();
      }
    } finally {
      this.ctx = main;
    }
    this.backdropKey = key;
    return bg;
  }

  // A wind sock in the top-right corner: direction and strength of the last step's wind force.
  drawWind(force) {
    const ctx = this.ctx;
    const [x, y] = this.toPx([this.world[0] - 1.6, this.world[1] - 0.7]);
    const len = Math.max(-1, Math.min(1, force / 20)) * this.scale * 1.2;
    ctx.strokeStyle = '#4cc3ff';
    ctx.fillStyle = '#4cc3ff';
    ctx.lineWidth = Math.max(1.5, this.scale * 0.06);
    ctx.beginPath(); ctx.moveTo(x - len, y); ctx.lineTo(x + len, y); ctx.stroke();
    const head = Math.sign(len || 1) * this.scale * 0.25;
    ctx.beginPath(); ctx.moveTo(x + len + head, y); ctx.lineTo(x + len, y - head * 0.6); ctx.lineTo(x + len, y + head * 0.6); ctx.fill();
    ctx.font = `${Math.round(this.scale * 0.38)}px system-ui, sans-serif`;
    ctx.textAlign = 'center';
    ctx.fillText('wind', x, y - this.scale * 0.35);
  }

  drawBody(poly, edge) {
    this.path(poly);
    this.ctx.fillStyle = HULL_FILL;
    this.ctx.fill();
    this.ctx.strokeStyle = edge;
    this.ctx.lineWidth = Math.max(1, this.scale * 0.05);
    this.ctx.stroke();
  }

  // Engine nozzle positions in world units, from the hull's pose.
  nozzles(st) {
    const { cx, cy, angle } = st.pose;
    const tip = [-Math.sin(angle), Math.cos(angle)];      // the hull's "up", counter-clockwise angle
    const side = [Math.cos(angle), Math.sin(angle)];      // the hull's "right"
    const at = (along, up) => [cx + side[0] * along + tip[0] * up, cy + side[1] * along + tip[1] * up];
    // The side flames leave the hull's flanks a little below half its height (a drawing choice).
    const { hullBottom, hullSide, px } = this.geo;
    const flank = 7 * px;
    return {
      main: { p: at(0, -hullBottom), dir: [-tip[0], -tip[1]] },
      left: { p: at(-hullSide, flank), dir: [-side[0], -side[1]] },
      right: { p: at(hullSide, flank), dir: [side[0], side[1]] },
    };
  }

  drawFlames(st) {
    const ctx = this.ctx;
    const n = this.nozzles(st);
    const flame = (nozzle, engine, length) => {
      const power = engine.power;
      if (!(power > 0)) return;
      nozzle = { p: nozzle.p, dir: engine.dir || nozzle.dir };
      const flicker = 0.8 + 0.4 * Math.random();
      const len = length * power * flicker;
      const [x, y] = nozzle.p;
      const [dx, dy] = nozzle.dir;
      const w = length * 0.28;
      const tipP = [x + dx * len, y + dy * len];
      const l = [x - dy * w, y + dx * w];
      const r = [x + dy * w, y - dx * w];
      this.path([l, tipP, r]);
      const [x0, y0] = this.toPx(nozzle.p);
      const [x1, y1] = this.toPx(tipP);
      const g = ctx.createLinearGradient(x0, y0, x1, y1);
      g.addColorStop(0, 'rgba(255,255,220,.95)');
      g.addColorStop(0.35, 'rgba(255,170,40,.9)');
      g.addColorStop(1, 'rgba(255,60,0,0)');
      ctx.fillStyle = g;
      ctx.fill();
    };
    flame(n.main, st.engines.main, 1.1);
    // Gymnasium's "left engine" (action 1) pushes the craft left: its nozzle is on the right.
    flame(n.right, st.engines.left, 0.45);
    flame(n.left, st.engines.right, 0.45);
  }

  emitExhaust(st) {
    const n = this.nozzles(st);
    const spawn = (nozzle, engine, count) => {
      for (let i = 0; i < count * engine.power; i++) {
        const spread = (Math.random() - 0.5) * 0.6;
        const [dx, dy] = engine.dir || nozzle.dir;
        const speed = 4 + Math.random() * 3;
        this.particles.push({
          x: nozzle.p[0], y: nozzle.p[1],
          vx: (dx - dy * spread) * speed * 0.02, vy: (dy + dx * spread) * speed * 0.02,
          ttl: 1,
        });
      }
    };
    spawn(n.main, st.engines.main, 3);
    spawn(n.right, st.engines.left, 1);
    spawn(n.left, st.engines.right, 1);
    if (this.particles.length > 600) this.particles.splice(0, this.particles.length - 600);
  }

  // Particles are drawn in a few brightness bands, one path and one colour per band, rather than
  // one fill (and one colour string to parse) per particle.
  drawParticles(advance) {
    const ctx = this.ctx;
    const BANDS = 6;
    const bands = Array.from({ length: BANDS }, () => []);
    for (const p of this.particles) {
      if (advance) {
        p.x += p.vx; p.y += p.vy; p.vy -= 0.002; p.ttl -= 0.04;
        if (p.y < 0) p.vy = 0;
      }
      if (p.ttl <= 0) continue;
      bands[Math.min(BANDS - 1, Math.floor(p.ttl * BANDS))].push(p);
    }
    bands.forEach((band, i) => {
      if (!band.length) return;
      const ttl = (i + 0.5) / BANDS;
      const r = Math.max(1, this.scale * 0.06 * (1.5 - ttl));
      ctx.fillStyle = `rgba(255,${Math.round(120 + 120 * ttl)},${Math.round(60 * ttl)},${(ttl * 0.7).toFixed(2)})`;
      ctx.beginPath();
      for (const p of band) {
        const [px, py] = this.toPx([p.x, p.y]);
        ctx.moveTo(px + r, py);
        ctx.arc(px, py, r, 0, Math.PI * 2);
      }
      ctx.fill();
    });
    if (advance) this.particles = this.particles.filter((p) => p.ttl > 0);
  }
}

// Calls `onSize({ width, height, cssWidth, cssHeight })` with a canvas's size in device pixels
// whenever it changes, including when only the pixel ratio does (browser zoom, a window moved to
// another screen). The exact device-pixel box, where the browser reports it, keeps one canvas
// pixel per screen pixel; rounding CSS size times ratio can be a pixel off and blur every line.
export function observePixelSize(canvas, onSize) {
  const report = (entry) => {
    const css = entry ? entry.contentRect : canvas.getBoundingClientRect();
    const dpr = window.devicePixelRatio || 1;
    let width = Math.round(css.width * dpr);
    let height = Math.round(css.height * dpr);
    const exact = entry && entry.devicePixelContentBoxSize && entry.devicePixelContentBoxSize[0];
    // Trusted only when it agrees with size x ratio to a pixel (device emulation reports CSS pixels).
    if (exact && Math.abs(exact.inlineSize - width) <= 1 && Math.abs(exact.blockSize - height) <= 1) {
      width = exact.inlineSize;
      height = exact.blockSize;
    }
    onSize({
      width,
      height,
      cssWidth: css.width,
      cssHeight: css.height,
    });
  };
  const observer = new ResizeObserver((entries) => report(entries[entries.length - 1]));
  try { observer.observe(canvas, { box: 'device-pixel-content-box' }); } catch (_) { observer.observe(canvas); }
  const watchRatio = () => {
    matchMedia(`(resolution: ${window.devicePixelRatio || 1}dppx)`).addEventListener('change', () => { report(null); watchRatio(); }, { once: true });
  };
  watchRatio();
}

// The one place that knows the RenderState's field names (serialised from src/env/render.rs).
// Points arrive as [x, y] pairs in world units. `geo`: `geometry(envInfo)`.
export function readState(rs, geo) {
  const hull = rs.hull || [];
  const legs = rs.legs || [];
  const terrain = rs.terrain || [];
  const top = rs.pad_y + FLAG_PX.pole * geo.px;
  const flags = (rs.pad_x || []).map((x) => ({ x, y: rs.pad_y, top }));
  const e = rs.engines || {};
  // An engine that fired reports its impulse; the exhaust leaves along its negation.
  const firing = (f) => (f ? { power: f.power, dir: unit([-f.impulse[0], -f.impulse[1]]) } : { power: 0, dir: null });
  const engines = { main: firing(e.main), left: firing(e.left), right: firing(e.right) };
  const world = rs.world_size;
  let pose = { cx: world[0] / 2, cy: world[1], angle: 0 };
  if (hull.length >= 4) {
    // LANDER_POLY's third and fourth vertices are the bottom corners: their mid-point sits
    // `hullBottom` below the body origin, and their direction gives the hull angle.
    const [a, b] = [hull[2], hull[3]];
    const angle = Math.atan2(b[1] - a[1], b[0] - a[0]);
    const mx = (a[0] + b[0]) / 2, my = (a[1] + b[1]) / 2;
    pose = { cx: mx - Math.sin(angle) * geo.hullBottom, cy: my + Math.cos(angle) * geo.hullBottom, angle };
  }
  return { world, hull, legs, legContact: rs.leg_contact || [false, false], terrain, flags, engines, pose, wind: rs.wind };
}

function unit([x, y]) {
  const n = Math.hypot(x, y);
  return n > 0 ? [x / n, y / n] : null;
}
