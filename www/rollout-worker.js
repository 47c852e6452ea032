// One shard of a PPO rollout (the library's RolloutShard), in a worker of its own so that a run's
// rollout is collected on several cores. The training worker (www/worker.js) starts one per shard
// with the shard's spec, then for each piece of the rollout sends the current weights and gets
// the shard's segment back (www/protocol.js: ToRollout / FromRollout). No learning happens here.

import init, * as wasm from './pkg/lunar_lab.js';
import { ToRollout, fromRollout } from './protocol.js';
import { errorText } from './dom.js';

let shard = null;
let crashRequested = false;
const post = (msg, transfer) => self.postMessage(msg, transfer || []);

self.onmessage = async (e) => {
  const msg = e.data;
  try {
    switch (msg.type) {
      case ToRollout.START:
        await init({ module_or_path: msg.module });
        if (shard) shard.free();
        shard = new wasm.RolloutShard(msg.spec);
        post(fromRollout.started());
        break;
      case ToRollout.CRASH: crashRequested = true; break;
      case ToRollout.COLLECT: {
        // Test hook: thrown outside this handler, as a bug in the module's glue would be, so the
        // training worker sees the worker fail (onerror) rather than an answer.
        if (crashRequested) { setTimeout(() => { throw new Error('rollout worker crashed on request'); }); break; }
        const segment = shard.collect(msg.weights, msg.steps, msg.finish);
        post(fromRollout.segment(segment), [segment.buffer]);
        break;
      }
      default: throw new Error(`unknown message ${msg.type}`);
    }
  } catch (err) {
    post(fromRollout.error(errorText(err)));
  }
};
