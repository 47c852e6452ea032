// IndexedDB persistence: the demonstrations (safetensors bytes) and every run's last weights and
// curve, so a reload or a crashed tab loses nothing. Failures (quota, private mode) are returned
// to the caller to show, never swallowed.

const DB_NAME = 'lunar-lab';
const STORE = 'kv';
const VERSION = 1;

let dbPromise = null;

function open() {
  if (!dbPromise) {
    dbPromise = new Promise((resolve, reject) => {
      if (!('indexedDB' in self)) { reject(new Error('this browser has no IndexedDB')); return; }
      const req = indexedDB.open(DB_NAME, VERSION);
      req.onupgradeneeded = () => req.result.createObjectStore(STORE);
      req.onsuccess = () => resolve(req.result);
      req.onerror = () => reject(req.error);
      req.onblocked = () => reject(new Error('the saved data is locked by another tab of this page'));
    });
    dbPromise.catch(() => { dbPromise = null; });
  }
  return dbPromise;
}

function tx(mode, work) {
  return open().then((db) => new Promise((resolve, reject) => {
    const t = db.transaction(STORE, mode);
    let result;
    t.oncomplete = () => resolve(result);
    t.onerror = () => reject(describe(t.error));
    t.onabort = () => reject(describe(t.error));
    try {
      const req = work(t.objectStore(STORE));
      if (req) req.onsuccess = () => { result = req.result; };
    } catch (err) {
      // put() throws at once for a value it cannot store (or when the quota is known to be full);
      // the transaction is dropped so nothing half-written remains.
      try { t.abort(); } catch (_) { /* already finished */ }
      reject(describe(err));
    }
  }));
}

function describe(err) {
  if (err && err.name === 'QuotaExceededError') {
    return new Error('the browser refused to store more data (QuotaExceededError: storage quota exceeded); download your data to keep it');
  }
  return err instanceof Error ? err : new Error(String(err && err.message || err));
}

export const storage = {
  get: (key) => tx('readonly', (s) => s.get(key)),
  put: (key, value) => tx('readwrite', (s) => s.put(value, key)),
  remove: (key) => tx('readwrite', (s) => s.delete(key)),
  keys: () => tx('readonly', (s) => s.getAllKeys()),
  clear: () => tx('readwrite', (s) => s.clear()),
  // Rough size of what is stored, for the status line.
  async estimate() {
    if (navigator.storage && navigator.storage.estimate) {
      const { usage, quota } = await navigator.storage.estimate();
      return { usage, quota };
    }
    return null;
  },
};
