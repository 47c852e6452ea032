// TEMPORARY stand-in for the module's experiment statistics until the bindings land; deleted then.
const q = (xs, p) => { const v = [...xs].sort((a, b) => a - b); const h = p * (v.length - 1); const lo = Math.floor(h); const hi = Math.min(lo + 1, v.length - 1); return v[lo] + (h - lo) * (v[hi] - v[lo]); };
export const stubStats = {
  curve(runs) {
    const at = new Map();
    for (const r of runs) for (const e of r.evaluations) { if (!at.has(e.at)) at.set(e.at, []); at.get(e.at).push(e.mean); }
    return [...at].sort((a, b) => a[0] - b[0]).map(([x, m]) => ({ at: x, runs: m.length, median: q(m, 0.5), q25: q(m, 0.25), q75: q(m, 0.75) }));
  },
  summary(runs) {
    const f = runs.map((r) => r.evaluations[r.evaluations.length - 1].mean);
    const m = q(f, 0.5);
    const first = runs.map((r) => r.evaluations.find((e) => e.mean >= 200));
    const t = { runs: runs.length, reached: first.filter(Boolean).length, median: null };
    return { runs: runs.length, final_means: f, iqm: { estimate: m, lo: Math.min(...f), hi: Math.max(...f), confidence: 0.95 }, median: m, mean: m, solved_share: f.filter((x) => x >= 200).length / f.length, to_200: t, env_steps_to_200: t, cpu_seconds_to_200: null };
  },
};
