// The messages between the page and a training worker (www/worker.js), in one place: their type
// names and the constructors that give each its shape. The page and the worker both import this
// file and never write a type name themselves, so the two sides cannot drift apart. It imports
// nothing (and so can join no import cycle); training workers are started by www/workers.js, since
// this file naming worker.js would make it depend on the module that depends on it.

// Page → worker.
export const ToWorker = Object.freeze({
  INIT: 'init',           // build the agent (or resume it from a training-state checkpoint)
  WARM: 'warm',           // run each agent's training code briefly, then report WARMED
  EVALUATE: 'evaluate',   // fly a checkpoint greedily, one episode per seed
  AGGREGATE: 'aggregate', // HG-DAgger: one flight's take-over steps join the aggregate
  RUN: 'run',
  PAUSE: 'pause',         // answered with CHECKPOINT
  STOP: 'stop',           // answered with DONE
  SNAPSHOT: 'snapshot',   // answered with SNAPSHOT
  LOAD: 'load',           // replace the weights, answered with LOADED
  CRASH: 'crash',         // test hook: the worker throws an uncaught exception
  CRASH_ROLLOUT: 'crash-rollout', // test hook: a rollout worker throws one at its next piece
  TRIAL: 'trial',         // train one trial of a hyperparameter study (www/tune.js); RUN goes on after each evaluation
});

// Worker → page.
export const FromWorker = Object.freeze({
  READY: 'ready',
  WARMED: 'warmed',
  EVALUATED: 'evaluated',
  AGGREGATED: 'aggregated',
  PROGRESS: 'progress',
  CHECKPOINT: 'checkpoint',
  SNAPSHOT: 'snapshot',
  DONE: 'done',
  LOADED: 'loaded',
  ROLLOUT: 'rollout',     // who collects the rollout: rollout workers, or the training worker after one failed
  TRIAL: 'trial',         // a study trial's piece of training (TuneTrial.advance); it waits for RUN after an evaluation
  ERROR: 'error',
});

// The page's messages. `module`: the compiled WebAssembly.Module, shared by every worker.
export const toWorker = Object.freeze({
  // `weights`: a checkpoint to start from (training state or weights alone), or null.
  // `expert`: a policy checkpoint that labels for a DAgger run (its config's expert `policy`), or null.
  init: ({ module, kind, config, envConfig, seed, demos = null, weights = null, expert = null, evalEpisodes }) =>
    ({ type: ToWorker.INIT, module, kind, config, envConfig, seed, demos, weights, expert, evalEpisodes }),
  // `agents`: [{ kind, config }] trained for about `msPerAgent` ms each.
  warm: ({ module, agents, envConfig, msPerAgent }) => ({ type: ToWorker.WARM, module, agents, envConfig, msPerAgent }),
  evaluate: ({ module, weights, demos = null, seeds }) => ({ type: ToWorker.EVALUATE, module, weights, demos, seeds }),
  aggregate: (demos) => ({ type: ToWorker.AGGREGATE, demos }),
  run: () => ({ type: ToWorker.RUN }),
  pause: () => ({ type: ToWorker.PAUSE }),
  stop: () => ({ type: ToWorker.STOP }),
  snapshot: () => ({ type: ToWorker.SNAPSHOT }),
  load: (weights) => ({ type: ToWorker.LOAD, weights }),
  crash: () => ({ type: ToWorker.CRASH }),
  crashRollout: () => ({ type: ToWorker.CRASH_ROLLOUT }),
  // `settings`: the study's settings; `config`, `seed`: the trial TuneStudy.ask handed out.
  trial: ({ module, settings, config, seed, demos = null }) => ({ type: ToWorker.TRIAL, module, settings, config, seed, demos }),
});

// The worker's messages. `progress`: the agent's Progress as the wasm facade returns it,
// forwarded unchanged.
export const fromWorker = Object.freeze({
  ready: (progress) => ({ type: FromWorker.READY, progress }),
  warmed: () => ({ type: FromWorker.WARMED }),
  // `episodes`: [{ seed, ret, landed }], seed for seed.
  evaluated: (episodes) => ({ type: FromWorker.EVALUATED, episodes }),
  aggregated: (added) => ({ type: FromWorker.AGGREGATED, added }),
  progress: (progress) => ({ type: FromWorker.PROGRESS, progress }),
  // `kind`: CHECKPOINT, SNAPSHOT or DONE; `weights`: the bytes `Agent.save_state` wrote.
  checkpoint: (kind, weights, progress) => {
    if (![FromWorker.CHECKPOINT, FromWorker.SNAPSHOT, FromWorker.DONE].includes(kind)) throw new Error(`${kind} is not a checkpoint message`);
    return { type: kind, weights, progress };
  },
  loaded: () => ({ type: FromWorker.LOADED }),
  // `workers`: how many rollout workers collect the rollout (0: the training worker itself);
  // `failure`: why they stopped, when one failed.
  rollout: (workers, failure = null) => ({ type: FromWorker.ROLLOUT, workers, failure }),
  // `advanced`: what TuneTrial.advance returned, unchanged.
  trial: (advanced) => ({ type: FromWorker.TRIAL, advanced }),
  // `fatal`: the worker's agent is gone (a trap, a failed init); `during`: the message it answered.
  error: (message, fatal, during = null) => ({ type: FromWorker.ERROR, message, fatal, during }),
});

// The training worker ↔ its rollout workers (www/rollout-worker.js), for a run whose PPO rollout
// is split into shards: one request at a time per rollout worker, each answered by one message.
export const ToRollout = Object.freeze({
  START: 'start',         // build the shard from its spec (Agent.shard_spec), answered with STARTED
  COLLECT: 'collect',     // one piece of the rollout with the current weights, answered with SEGMENT
  CRASH: 'crash',         // test hook: throw an uncaught exception at the next COLLECT (no answer)
});

export const FromRollout = Object.freeze({
  STARTED: 'started',
  SEGMENT: 'segment',
  ERROR: 'error',
});

export const toRollout = Object.freeze({
  // `module`: the compiled WebAssembly.Module; `spec`: the bytes Agent.shard_spec wrote.
  start: (module, spec) => ({ type: ToRollout.START, module, spec }),
  // `weights`: Agent.policy_bytes; `steps`, `finish`: the piece (Agent.rollout_job).
  collect: (weights, steps, finish) => ({ type: ToRollout.COLLECT, weights, steps, finish }),
  crash: () => ({ type: ToRollout.CRASH }),
});

export const fromRollout = Object.freeze({
  started: () => ({ type: FromRollout.STARTED }),
  // `segment`: the bytes RolloutShard.collect wrote, for Agent.train_with_segments.
  segment: (segment) => ({ type: FromRollout.SEGMENT, segment }),
  error: (message) => ({ type: FromRollout.ERROR, message }),
});
