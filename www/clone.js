// "Your clone vs you": a run that learnt from the person's flights flies the seeds of those
// flights (greedily, in a throwaway worker, so whole episodes never hold up the page's frames)
// and the table shows the person's return and the clone's side by side.

import { plural } from './dom.js';
import { FromWorker, toWorker } from './protocol.js';
import { startWorker } from './workers.js';

// The newest flights compared; each is one greedy episode in the worker.
const MAX_FLIGHTS = 20;

// The person's own flights in a training set (bytes of a demonstrations file).
export function yourFlights(wasm, demosBytes) {
  if (!demosBytes) return [];
  const demos = wasm.Demos.from_bytes(demosBytes);
  try {
    return demos.summaries().filter((r) => r.source === 'human').slice(-MAX_FLIGHTS);
  } finally {
    demos.free();
  }
}

// One greedy episode of the checkpoint per seed: [{ seed, ret, landed }].
export function flySeeds(module, weights, demos, seeds) {
  let worker;
  const done = new Promise((resolve, reject) => {
    worker = startWorker({
      onMessage: (data) => {
        if (data.type === FromWorker.EVALUATED) resolve(data.episodes);
        else if (data.type === FromWorker.ERROR) reject(new Error(data.message));
      },
      onFailure: (text) => reject(new Error(text)),
    });
  });
  worker.postMessage(toWorker.evaluate({ module, weights, demos, seeds }));
  return done.finally(() => worker.terminate());
}

// `flights`: the person's summaries; `episodes`: the clone's, seed for seed; a return of
// `solvedReturn` or more is marked good. `onView(who, flight)`: shows the person's flight
// (`who` 'you') or the clone's (`who` 'clone') on the timeline.
export function renderCloneTable(box, flights, episodes, solvedReturn, onView = null) {
  const table = document.createElement('table');
  table.className = 'clone-table';
  const caption = document.createElement('caption');
  caption.textContent = `Your clone vs you, on the seeds of ${plural(flights.length, 'flight')} of yours`;
  const row = (cells, tag = 'td') => {
    const tr = document.createElement('tr');
    for (const [text, cls] of cells) {
      const cell = document.createElement(tag);
      cell.textContent = text;
      if (cls) cell.className = cls;
      tr.append(cell);
    }
    return tr;
  };
  const ret = (value, landed) => [`${value.toFixed(1)}${landed ? ' ✓' : ''}`, value >= solvedReturn ? 'good' : value < 0 ? 'bad' : ''];
  const head = document.createElement('thead');
  head.append(row([['seed'], ['you'], ['clone'], ...(onView ? [['timeline']] : [])], 'th'));
  const body = document.createElement('tbody');
  flights.forEach((f, i) => {
    const tr = row([[String(f.seed)], ret(f.ret, f.landed), ret(episodes[i].ret, episodes[i].landed)]);
    tr.dataset.seed = String(f.seed);
    tr.dataset.you = String(f.ret);
    tr.dataset.clone = String(episodes[i].ret);
    if (onView) {
      const cell = document.createElement('td');
      for (const who of ['you', 'clone']) {
        const b = document.createElement('button');
        b.type = 'button';
        b.className = 'small';
        b.textContent = who;
        b.dataset.view = who;
        b.title = `${who === 'you' ? 'Your' : "The clone's"} flight on seed ${f.seed} on the timeline`;
        b.onclick = () => onView(who, f);
        cell.append(b);
      }
      tr.append(cell);
    }
    body.append(tr);
  });
  const mean = (values) => values.reduce((a, b) => a + b, 0) / values.length;
  const landed = (n) => `${n}/${flights.length} landed`;
  const foot = document.createElement('tfoot');
  foot.append(row([['mean'], [mean(flights.map((f) => f.ret)).toFixed(1)], [mean(episodes.map((e) => e.ret)).toFixed(1)]]));
  foot.append(row([[''], [landed(flights.filter((f) => f.landed).length)], [landed(episodes.filter((e) => e.landed).length)]]));
  table.append(caption, head, body, foot);
  box.replaceChildren(table);
}
