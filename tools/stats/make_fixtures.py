#!/usr/bin/env python3
"""Writes tests/fixtures/stats.json: inputs and the figures NumPy and SciPy compute for them, so
tests/stats.rs checks src/stats.rs against an independent implementation (the test suite never
runs Python; rerun this script only when a case is added, and commit its output).

Run from anywhere:

    python3 tools/stats/make_fixtures.py

On first use it makes a virtual environment under ~/.cache/lunar-lab/venv-stats, installs the
pinned tools/stats/requirements.txt into it and re-runs itself there; later runs reuse it.

What is computed (the definitions src/stats.rs documents):
- mean (numpy.mean), median (numpy.median), quantiles (numpy.quantile, default linear method),
  IQM (scipy.stats.trim_mean(x, 0.25), which is what rliable calls), trim_mean at 0.1, the share
  of values >= a threshold;
- stratified percentile bootstrap intervals of mean, median, IQM and share >= 200 on resamples
  whose indices NumPy draws (numpy.random.default_rng) and the fixture stores, so Rust resamples
  the very same index sets;
- performance profiles (share of values > tau) with bootstrap bands, on stored index sets too;
- the median of steps to a threshold with the unreached runs counted as +inf (numpy.median);
- the ideal bootstrap distribution (every index tuple enumerated, each equally likely) of small
  cases, as atoms with their cumulative probabilities: Rust's seeded bootstrap must match it within
  the Dvoretzky-Kiefer-Wolfowitz bound for its resample count.
"""

import itertools
import json
import math
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
VENV = Path.home() / ".cache" / "lunar-lab" / "venv-stats"
OUT = ROOT / "tests" / "fixtures" / "stats.json"


def ensure_venv():
    python = VENV / "bin" / "python"
    if Path(sys.prefix).resolve() == VENV.resolve():
        return
    if not python.exists():
        subprocess.run([sys.executable, "-m", "venv", str(VENV)], check=True)
        subprocess.run([str(python), "-m", "pip", "install", "-q", "-r", str(HERE / "requirements.txt")], check=True)
    os.execv(str(python), [str(python), str(Path(__file__).resolve())] + sys.argv[1:])


ensure_venv()

import numpy as np  # noqa: E402
import scipy  # noqa: E402
from scipy import stats  # noqa: E402

QUANTILES = [0.0, 0.1, 0.25, 0.5, 0.75, 0.9, 1.0]
SOLVED = 200.0


def f(x):
    return float(x)


def sample_case(name, values):
    x = np.asarray(values, dtype=np.float64)
    return {
        "name": name,
        "values": [f(v) for v in x],
        "mean": f(np.mean(x)),
        "median": f(np.median(x)),
        "iqm": f(stats.trim_mean(x, 0.25)),
        "trim_mean_0_1": f(stats.trim_mean(x, 0.1)),
        "quantiles": [[q, f(np.quantile(x, q))] for q in QUANTILES],
        "share_at_least_200": f(np.mean(x >= SOLVED)),
    }


STATISTICS = {
    "mean": np.mean,
    "median": np.median,
    "iqm": lambda x: stats.trim_mean(x, 0.25),
    "share_at_least_200": lambda x: np.mean(x >= SOLVED),
}


def draw_indices(rng, strata, resamples):
    # [replicate][stratum][draw]
    per_stratum = [rng.integers(0, len(s), size=(resamples, len(s))) for s in strata]
    return [[per_stratum[s][b].tolist() for s in range(len(strata))] for b in range(resamples)]


def pooled(strata, replicate):
    return np.concatenate([np.asarray(s, dtype=np.float64)[idx] for s, idx in zip(strata, replicate)])


def interval(estimate, replicates, confidence):
    tail = (1.0 - confidence) / 2.0
    return {"estimate": f(estimate), "lo": f(np.quantile(replicates, tail)), "hi": f(np.quantile(replicates, 1.0 - tail))}


def bootstrap_case(name, strata, resamples, confidence, seed):
    rng = np.random.default_rng(seed)
    indices = draw_indices(rng, strata, resamples)
    everything = np.concatenate([np.asarray(s, dtype=np.float64) for s in strata])
    expected = {}
    for stat, fn in STATISTICS.items():
        replicates = np.array([fn(pooled(strata, r)) for r in indices])
        expected[stat] = interval(fn(everything), replicates, confidence)
    return {"name": name, "strata": strata, "confidence": confidence, "indices": indices, "intervals": expected}


def profile_case(name, strata, taus, resamples, confidence, seed):
    rng = np.random.default_rng(seed)
    indices = draw_indices(rng, strata, resamples)
    everything = np.concatenate([np.asarray(s, dtype=np.float64) for s in strata])
    samples = [pooled(strata, r) for r in indices]
    points = []
    for tau in taus:
        replicates = np.array([np.mean(x > tau) for x in samples])
        points.append({"tau": f(tau), **interval(np.mean(everything > tau), replicates, confidence)})
    return {"name": name, "strata": strata, "confidence": confidence, "indices": indices, "points": points}


def threshold_case(values):
    x = np.array([np.inf if v is None else v for v in values], dtype=np.float64)
    median = np.median(x)
    return {
        "values": values,
        "runs": len(values),
        "reached": sum(v is not None for v in values),
        "median": None if math.isinf(median) else f(median),
    }


def ideal_case(name, strata, statistic, resamples, confidence):
    """Every stratified resample enumerated: the bootstrap distribution a seeded bootstrap
    approaches as its resample count grows."""
    fn = STATISTICS[statistic]
    arrays = [np.asarray(s, dtype=np.float64) for s in strata]
    per_stratum = [list(itertools.product(range(len(s)), repeat=len(s))) for s in strata]
    values = np.array([fn(np.concatenate([a[list(i)] for a, i in zip(arrays, combo)])) for combo in itertools.product(*per_stratum)])
    # Atoms within 1e-9 of one another are one value (summation order moves the last bits).
    rounded = np.round(values, 9)
    atoms, counts = np.unique(rounded, return_counts=True)
    cdf = np.cumsum(counts) / len(values)
    # P(sup |F_B - F| > eps) <= 2 exp(-2 B eps^2) (Dvoretzky-Kiefer-Wolfowitz, Massart's constant):
    # eps for a one-in-a-billion chance that a correct bootstrap falls outside.
    eps = math.sqrt(math.log(2.0 / 1e-9) / (2.0 * resamples))
    tail = (1.0 - confidence) / 2.0

    def inverse(p):
        p = min(max(p, 0.0), 1.0)
        k = int(np.searchsorted(cdf, p, side="left"))
        return f(atoms[min(k, len(atoms) - 1)])

    return {
        "name": name,
        "strata": strata,
        "statistic": statistic,
        "resamples": resamples,
        "confidence": confidence,
        "enumerated": int(len(values)),
        "atoms": [[f(a), f(c)] for a, c in zip(atoms, cdf)],
        "eps": eps,
        # The interval ends must lie within the quantiles at tail -/+ eps.
        "lo_within": [inverse(tail - eps), inverse(tail + eps)],
        "hi_within": [inverse(1.0 - tail - eps), inverse(1.0 - tail + eps)],
    }


def main():
    rng = np.random.default_rng(20211208)
    returns = lambda n, lo=-300.0, hi=300.0: [round(f(v), 3) for v in rng.uniform(lo, hi, size=n)]
    samples = [
        sample_case("one run", [123.25]),
        sample_case("two runs", [-50.5, 250.0]),
        sample_case("four runs", returns(4)),
        sample_case("five runs", returns(5)),
        sample_case("six runs", returns(6)),
        sample_case("seven runs", returns(7)),
        sample_case("ten runs with ties", [200.0, 200.0, -100.0, 35.5, 35.5, 260.25, 199.999, 0.0, 200.0, -310.0]),
        sample_case("seventeen runs", returns(17)),
        sample_case("hundred episodes", returns(100, -600.0, 320.0)),
    ]
    five = returns(5, -150.0, 290.0)
    bootstrap = [
        bootstrap_case("five seeds", [five], 400, 0.95, 1),
        bootstrap_case("two tasks, 3 and 4 seeds", [returns(3), returns(4)], 300, 0.95, 2),
        bootstrap_case("three tasks, 90 %", [returns(5), returns(2), returns(6)], 250, 0.9, 3),
        bootstrap_case("one run", [[42.0]], 20, 0.95, 4),
        bootstrap_case("ten seeds with ties", [[200.0, 200.0, -100.0, 35.5, 35.5, 260.25, 199.999, 0.0, 200.0, -310.0]], 300, 0.95, 5),
    ]
    taus = [f(t) for t in np.linspace(-200.0, 300.0, 11)]
    profiles = [
        profile_case("five seeds", [five], taus, 300, 0.95, 6),
        profile_case("two tasks", [returns(4), returns(6)], taus, 200, 0.95, 7),
    ]
    thresholds = [
        threshold_case([300000.0, 150000.0, None, 450000.0, 200000.0]),
        threshold_case([300000.0, None, None, 450000.0, None]),
        threshold_case([None, None]),
        threshold_case([100.0, None]),
        threshold_case([100.0, 300.0]),
        threshold_case([12.5]),
        threshold_case([None, 50.0, 20.0, None]),
    ]
    ideal = [
        ideal_case("five seeds, IQM", [five], "iqm", 50000, 0.95),
        ideal_case("five seeds, mean", [five], "mean", 50000, 0.95),
        ideal_case("two tasks of 3 and 4 seeds, IQM", [returns(3), returns(4)], "iqm", 50000, 0.95),
        ideal_case("six seeds, median", [returns(6)], "median", 50000, 0.95),
    ]
    fixture = {
        "about": "Generated by tools/stats/make_fixtures.py; checked by tests/stats.rs. Do not edit by hand.",
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "tolerance": 1e-6,
        "samples": samples,
        "bootstrap": bootstrap,
        "profiles": profiles,
        "to_threshold": thresholds,
        "ideal_bootstrap": ideal,
    }
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(fixture, separators=(",", ":")) + "\n")
    print(f"wrote {OUT.relative_to(ROOT)} ({OUT.stat().st_size} bytes): {len(samples)} samples, {len(bootstrap)} bootstrap cases, "
          f"{len(profiles)} profiles, {len(thresholds)} threshold cases, {len(ideal)} ideal bootstraps")


if __name__ == "__main__":
    main()
