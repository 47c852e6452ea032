// Keeps a copy of every file the page uses, pretrained weights included, so that a page loaded once
// keeps working without a network: reloads, new training workers and "Load pretrained" included.
// Network first: while online every request goes to the server, so a rebuilt page shows at the
// next reload; the copy answers only when the network does not. Same-origin GETs only: the page
// makes no other requests.

const CACHE = 'lunar-lab';
// The weights the page offers (the module's registry, `Agent.registry().pretrained`; the service
// worker cannot ask the module before it is cached); the e2e offline test checks the two agree.
const PRETRAINED = ['dqn', 'ppo', 'bc', 'gail', 'gcsl'];
const FILES = [
  './', 'index.html', 'style.css', 'app.js', 'chart.js', 'play.js', 'render.js', 'storage.js', 'train.js', 'hparams-form.js', 'worker.js', 'rollout-worker.js', 'protocol.js', 'run.js', 'dom.js', 'demos.js', 'clone.js', 'goal.js',
  'sb3.js', 'experiment.js', 'compare.js', 'timeline.js', 'tune.js', 'workers.js',
  'pkg/lunar_lab.js', 'pkg/lunar_lab_bg.wasm',
  ...PRETRAINED.map((name) => `pretrained/${name}.safetensors`),
];

self.addEventListener('install', (event) => {
  event.waitUntil(caches.open(CACHE).then((cache) => cache.addAll(FILES)).then(() => self.skipWaiting()));
});

self.addEventListener('activate', (event) => event.waitUntil(self.clients.claim()));

self.addEventListener('fetch', (event) => {
  const request = event.request;
  if (request.method !== 'GET' || new URL(request.url).origin !== self.location.origin) return;
  event.respondWith((async () => {
    try {
      const response = await fetch(request);
      if (response.ok) {
        const copy = response.clone();
        event.waitUntil(caches.open(CACHE).then((cache) => cache.put(request, copy)));
      }
      return response;
    } catch (offline) {
      const cached = await caches.match(request, { ignoreSearch: true });
      if (cached) return cached;
      throw offline;
    }
  })());
});
