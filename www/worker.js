// One training run: its own wasm instance and one agent, trained in bounded chunks (train_for, the
// library's training session: it evaluates the greedy policy periodically) so that pause / stop /
// snapshot messages are answered between chunks. Posts the agent's Progress unchanged after every
// chunk, and a checkpoint (weights bytes) every few seconds, from which the page can restart a
// run whose worker died.
//
// A PPO or GAIL run whose rollout is split into shards (`rollout_shards`, the run form's rollout
// workers) has each shard collected by a rollout worker of its own (www/rollout-worker.js): for
// each piece of the rollout this worker sends them the current weights, waits for their segments
// and hands them to the agent, which learns as if it had collected them itself. Should a rollout
// worker fail, the agent collects its shards here from then on: the same run, only slower.
//
// A worker may instead train one trial of a hyperparameter study (TRIAL, from www/tune.js): the
// module's TuneTrial in bounded chunks, pausing after each evaluation until the page's pruner
// says it goes on.

import init, * as wasm from './pkg/lunar_lab.js';
import { ToWorker, FromWorker, fromWorker, FromRollout, toRollout } from './protocol.js';
import { errorText } from './dom.js';

const TARGET_CHUNK_MS = 120;     // long enough to amortise messaging, short enough to stay responsive
const CHECKPOINT_MS = 2000;

let agent = null;
let trial = null;               // a study's trial (TuneTrial) instead of a run's agent
let running = false;
let looping = false;
let chunk = 256;
let lastCheckpoint = 0;
let crashRequested = false;
let busy = false;               // a piece of the rollout is out with the rollout workers
let wasmModule = null;
let rollout = null;             // the rollout workers, one per shard, once the first piece is due
let collectHere = false;        // a rollout worker failed: the agent collects its shards itself
let crashRolloutRequested = false;
// A piece of the rollout for the rollout workers is all of what remains of it: one round trip
// per rollout, and the most work per worker between two updates.
const WHOLE_ROLLOUT = 0xffffffff;
const post = (msg, transfer) => self.postMessage(msg, transfer || []);

// The training state with the weights where the agent can save it (a restart then continues
// exactly: counters, ε, optimiser, replay buffer), else the weights alone.
function checkpoint(kind = FromWorker.CHECKPOINT) {
  const weights = agent.save_state();
  post(fromWorker.checkpoint(kind, weights, agent.progress()), [weights.buffer]);
  lastCheckpoint = performance.now();
}

// One request to a rollout worker, answered by its next message.
function ask(worker, msg, transfer) {
  return new Promise((resolve, reject) => {
    worker.onmessage = (e) => (e.data.type === FromRollout.ERROR ? reject(new Error(e.data.message)) : resolve(e.data));
    worker.onerror = (e) => { e.preventDefault(); reject(new Error(e.message || 'a rollout worker failed')); };
    worker.postMessage(msg, transfer || []);
  });
}

function stopRollout() {
  if (rollout) for (const w of rollout) w.terminate();
  rollout = null;
}

// One piece of the rollout collected by the rollout workers, then trained on; null when a rollout
// worker failed (the caller trains here instead).
async function trainElsewhere(job) {
  try {
    if (!rollout) {
      rollout = Array.from({ length: job.shards }, () => new Worker(new URL('./rollout-worker.js', import.meta.url), { type: 'module' }));
      await Promise.all(rollout.map((w, k) => ask(w, toRollout.start(wasmModule, agent.shard_spec(k)))));
      post(fromWorker.rollout(rollout.length));
    }
    if (crashRolloutRequested) { crashRolloutRequested = false; rollout[0].postMessage(toRollout.crash()); }
    const weights = agent.policy_bytes();
    const answers = await Promise.all(rollout.map((w) => ask(w, toRollout.collect(weights, job.steps, job.finish))));
    return agent.train_with_segments(job.steps, answers.map((a) => a.segment));
  } catch (err) {
    if (err instanceof WebAssembly.RuntimeError) throw err;
    stopRollout();
    collectHere = true;
    post(fromWorker.rollout(0, errorText(err)));
    return null;
  }
}

function loop() {
  looping = false;
  // Test hook: an uncaught exception, exactly like a bug in this file would raise (thrown here,
  // outside the async step, where the page's onerror sees it).
  if (crashRequested) throw new Error('worker crashed on request');
  if (!running || busy) return;
  if (trial) trialStep();
  else if (agent) step();
}

// A study's trial trains like a run, chunk by chunk; after each evaluation it waits for the page,
// whose pruner decides whether it goes on (RUN) or stops (the page ends the worker).
function trialStep() {
  const started = performance.now();
  let advanced;
  try {
    advanced = trial.advance(chunk);
  } catch (err) {
    running = false;
    post(fromWorker.error(message(err), true));
    return;
  }
  const took = performance.now() - started;
  chunk = Math.max(16, Math.min(65536, Math.round(chunk * (took > 0 ? Math.min(2, TARGET_CHUNK_MS / took) : 2))));
  post(fromWorker.trial(advanced));
  if (advanced.finished || advanced.evaluation) { running = false; return; }
  schedule();
}

async function step() {
  const started = performance.now();
  let progress = null;
  try {
    const job = collectHere ? null : agent.rollout_job(WHOLE_ROLLOUT);
    if (job) {
      busy = true;
      try { progress = await trainElsewhere(job); } finally { busy = false; }
    }
    if (!progress) progress = agent.train_for(chunk);
  } catch (err) {
    running = false;
    // A trap (a panic in Rust) leaves the instance unusable; a returned error (a diverging loss,
    // a bad setting) keeps the last good weights, which we hand back.
    const fatal = err instanceof WebAssembly.RuntimeError;
    post(fromWorker.error(errorText(err), fatal));
    if (!fatal) { try { checkpoint(); } catch (_) { /* nothing better to offer */ } }
    return;
  }
  const took = performance.now() - started;
  if (!rollout) chunk = Math.max(16, Math.min(65536, Math.round(chunk * (took > 0 ? Math.min(2, TARGET_CHUNK_MS / took) : 2))));
  post(fromWorker.progress(progress));
  if (progress.finished) {
    running = false;
    checkpoint(FromWorker.DONE);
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
      case ToWorker.INIT: {
        await init({ module_or_path: msg.module });
        wasmModule = msg.module;
        if (msg.weights && wasm.Agent.has_state(msg.weights)) {
          agent = wasm.Agent.resume(msg.weights, msg.demos || undefined);
        } else {
          agent = new wasm.Agent(msg.kind, msg.config, msg.envConfig, msg.seed, msg.demos || undefined);
          if (msg.weights) agent.load(msg.weights);
          // A policy expert's weights are not in a DAgger run's own checkpoint.
          if (msg.expert) agent.set_expert(msg.expert);
        }
        // Periodic greedy evaluation on seeds disjoint from training (the agent's defaults unless
        // `evalEpisodes` is given), reported in the Progress of the chunk it follows.
        agent.evaluate_every(undefined, msg.evalEpisodes);
        lastCheckpoint = performance.now();
        post(fromWorker.ready(agent.progress()));
        break;
      }
      case ToWorker.WARM: {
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
        post(fromWorker.warmed());
        break;
      }
      case ToWorker.EVALUATE: {
        // A throwaway worker flies a checkpoint greedily, one episode per seed (the clone-vs-you
        // table), so that whole episodes never hold up the page's frames.
        await init({ module_or_path: msg.module });
        const flier = wasm.Agent.from_checkpoint(msg.weights, msg.demos || undefined);
        const episodes = msg.seeds.map((seed) => {
          const stats = flier.evaluate(seed, 1, true);
          return { seed, ret: stats.mean, landed: stats.landed_share > 0 };
        });
        flier.free();
        post(fromWorker.evaluated(episodes));
        break;
      }
      case ToWorker.AGGREGATE: {
        // HG-DAgger: the person's take-over steps of one flight join the aggregate and the agent
        // trains a round on it.
        const added = agent.aggregate(msg.demos);
        post(fromWorker.aggregated(added));
        running = true;
        schedule();
        break;
      }
      case ToWorker.TRIAL: {
        await init({ module_or_path: msg.module });
        trial = new wasm.TuneTrial(msg.settings, msg.config, msg.seed, msg.demos || undefined);
        running = true;
        schedule();
        break;
      }
      case ToWorker.RUN: running = true; schedule(); break;
      case ToWorker.PAUSE: running = false; checkpoint(); break;
      case ToWorker.STOP: running = false; checkpoint(FromWorker.DONE); break;
      case ToWorker.SNAPSHOT: checkpoint(FromWorker.SNAPSHOT); break;
      case ToWorker.LOAD: agent.load(msg.weights); post(fromWorker.loaded()); break;
      case ToWorker.CRASH: crashRequested = true; schedule(); break;
      case ToWorker.CRASH_ROLLOUT: crashRolloutRequested = true; break;
      default: throw new Error(`unknown message ${msg.type}`);
    }
  } catch (err) {
    post(fromWorker.error(errorText(err), msg.type === ToWorker.INIT || err instanceof WebAssembly.RuntimeError, msg.type));
  }
};
