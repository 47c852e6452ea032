// The one place the page starts a training worker (www/worker.js: a run, the warm-up, a clone's
// evaluation, a study's trial), each wired the same way. Only the training worker starts rollout
// workers, in worker.js itself: naming rollout-worker.js here would let worker.js import the file
// that starts it, a cycle.

// `onMessage(data)`: each message; `onFailure(text)`: an uncaught exception in the worker, a script
// that failed to load, or a message that could not be read.
export function startWorker({ onMessage, onFailure }) {
  const worker = new Worker(new URL('./worker.js', import.meta.url), { type: 'module' });
  worker.onmessage = (e) => onMessage(e.data);
  worker.onerror = (e) => { e.preventDefault(); onFailure(e.message || 'the worker failed'); };
  worker.onmessageerror = () => onFailure('the worker sent a message that could not be read');
  return worker;
}
