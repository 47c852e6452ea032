// One training run: its own wasm instance and one agent, trained in bounded chunks (train_for) so
// that pause / stop / snapshot messages are answered between chunks. Posts progress after every
// chunk and a checkpoint (weights bytes) every few seconds, from which the page can restart a run
// whose worker died.

import init, * as wasm from './pkg/lunar_lab.js';

const TARGET_CHUNK_MS = 120;     // long enough to amortise messaging, short enough to stay responsive
const CHECKPOINT_MS = 2000;

let agent = null;
let running = false;
let looping = false;
let chunk = 256;
let lastCheckpoint = 0;
let crashRequested = false;
// A run restarted from a checkpoint continues its step count where the checkpoint was taken
// (the agent itself counts from zero again: checkpoints hold weights, not optimiser state).
let offset = 0;

// The agent's Progress, in the terms the page shows: steps of total, episodes on the x axis.
function view(p) {
  const byUpdates = p.unit === 'updates';
  const steps = p.done + offset;
  const extra = {};
  if (p.epsilon !== null && p.epsilon !== undefined) extra['ε'] = p.epsilon;
  if (p.entropy !== null && p.entropy !== undefined) extra.entropy = p.entropy;
  if (p.metrics && p.metrics.goal_success !== undefined) extra['at rest on goal'] = p.metrics.goal_success;   // GCSL
  return {
    steps, total: p.total, unit: byUpdates ? 'updates' : 'env steps', finished: p.finished || steps >= p.total,
    episodes: (p.episodes || []).map((e) => ({ step: (byUpdates ? p.done : e.at_env_step) + offset, ret: e.ret, outcome: e.outcome })),
    loss: p.metrics ? p.metrics.loss : undefined,
    extra,
  };
}

const post = (msg, transfer) => self.postMessage(msg, transfer || []);
const message = (err) => (err && err.message) || String(err);

function checkpoint(type = 'checkpoint') {
  const weights = agent.save();
  post({ type, weights, progress: view(agent.progress()) }, [weights.buffer]);
  lastCheckpoint = performance.now();
}

function loop() {
  looping = false;
  // Test hook: an uncaught exception, exactly like a bug in this file would raise.
  if (crashRequested) throw new Error('worker crashed on request');
  if (!running || !agent) return;
  const started = performance.now();
  let progress;
  try {
    progress = view(agent.train_for(chunk));
  } catch (err) {
    running = false;
    // A trap (a panic in Rust) leaves the instance unusable; a returned error (a diverging loss,
    // a bad setting) keeps the last good weights, which we hand back.
    const fatal = err instanceof WebAssembly.RuntimeError;
    post({ type: 'error', message: message(err), fatal });
    if (!fatal) { try { checkpoint(); } catch (_) { /* nothing better to offer */ } }
    return;
  }
  const took = performance.now() - started;
  chunk = Math.max(16, Math.min(65536, Math.round(chunk * (took > 0 ? Math.min(2, TARGET_CHUNK_MS / took) : 2))));
  post({ type: 'progress', progress });
  if (progress.finished) {
    running = false;
    checkpoint('done');
    return;
  }
  if (performance.now() - lastCheckpoint > CHECKPOINT_MS) checkpoint();
  schedule();
}

function schedule() {
  if (looping) return;
  looping = true;
  setTimeout(loop, 0);   // yield to the message queue between chunks
}

self.onmessage = async (e) => {
  const msg = e.data;
  try {
    switch (msg.type) {
      case 'init': {
        await init({ module_or_path: msg.module });
        agent = new wasm.Agent(msg.kind, msg.config, msg.envConfig, msg.seed, msg.demos || undefined);
        if (msg.weights) agent.load(msg.weights);
        offset = msg.stepsDone || 0;
        lastCheckpoint = performance.now();
        post({ type: 'ready', progress: view(agent.progress()) });
        break;
      }
      case 'warm': {
        // Runs each agent's training code briefly and is then dropped (see Trainer.warmUp): the
        // module is shared with every worker, so the code the browser optimises here is the code
        // the real runs use.
        await init({ module_or_path: msg.module });
        for (const { kind, config } of msg.agents) {
          const warm = new wasm.Agent(kind, config, msg.envConfig, 0, undefined);
          const until = performance.now() + msg.msPerAgent;
          while (performance.now() < until && !warm.progress().finished) warm.train_for(64);
          warm.free();
        }
        post({ type: 'warmed' });
        break;
      }
      case 'evaluate': {
        // A throwaway worker flies a checkpoint greedily, one episode per seed (the clone-vs-you
        // table), so that whole episodes never hold up the page's frames.
        await init({ module_or_path: msg.module });
        const flier = wasm.Agent.from_checkpoint(msg.weights, msg.demos || undefined);
        const episodes = msg.seeds.map((seed) => {
          const stats = flier.evaluate(seed, 1, true);
          return { seed, ret: stats.mean, landed: stats.landed_share > 0 };
        });
        flier.free();
        post({ type: 'evaluated', episodes });
        break;
      }
      case 'aggregate': {
        // HG-DAgger: the person's take-over steps of one flight join the aggregate and the agent
        // trains a round on it.
        const added = agent.aggregate(msg.demos);
        post({ type: 'aggregated', added });
        running = true;
        schedule();
        break;
      }
      case 'run': running = true; schedule(); break;
      case 'pause': running = false; checkpoint(); break;
      case 'stop': running = false; checkpoint('done'); break;
      case 'snapshot': checkpoint('snapshot'); break;
      case 'load': agent.load(msg.weights); post({ type: 'loaded' }); break;
      case 'crash': crashRequested = true; schedule(); break;
      default: throw new Error(`unknown message ${msg.type}`);
    }
  } catch (err) {
    post({ type: 'error', message: message(err), fatal: msg.type === 'init' || err instanceof WebAssembly.RuntimeError, during: msg.type });
  }
};
