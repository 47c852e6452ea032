// Measures how late this machine wakes a thread that asks to sleep for 1 ms (run by harness.js,
// one copy per CPU). On a virtual machine a vCPU can be frozen by its host for tens of
// milliseconds while the guest is idle, freezing whatever thread runs there, a browser's main
// thread included; this records each such stall as a JSON line [start (epoch ms), length (ms)].

const MIN_STALL_MS = 5;
const deadline = performance.now() + Number(process.argv[2] || 600) * 1000;   // never outlive a forgotten parent
const cell = new Int32Array(new SharedArrayBuffer(4));
let last = performance.now();
while (last < deadline) {
  Atomics.wait(cell, 0, 0, 1);
  const now = performance.now();
  const late = now - last - 1;
  if (late > MIN_STALL_MS) process.stdout.write(`${JSON.stringify([performance.timeOrigin + last + 1, late])}\n`);
  last = now;
}
