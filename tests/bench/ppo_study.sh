#!/usr/bin/env bash
# The PPO study behind the `fast` preset (docs/tuning.md, "A study: PPO that lands while you
# watch"), natively.
#
# 1. `lunar tune` over docs/studies/ppo-fast/space.json: 30 trials of 300k env steps, two training
#    seeds per trial, TPE, median pruner, evaluated every 50k on 10 episodes, the objective the
#    mean of the last 3, study seed 0, one thread (reproducible trial for trial).
# 2. The preset (the study's best, with its budget of 600k env steps) on the learning benchmark's
#    seeds 1..5, evaluated as the benchmark evaluates (100 greedy episodes from seed 1 000 000),
#    every 25k.
#
#   tests/bench/ppo_study.sh [--out-dir target/ppo-study] [--no-build]
# Both steps are resumable: rerun after a kill and each goes on from its files.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
out_dir="$ROOT/target/ppo-study"
build=1
while [ $# -gt 0 ]; do
    case "$1" in
        --out-dir) out_dir="$2"; shift 2 ;;
        --no-build) build=0; shift ;;
        *) echo "ppo_study.sh: unknown option $1 (known: --out-dir DIR --no-build)" >&2; exit 2 ;;
    esac
done
LUNAR="${LUNAR:-$ROOT/target/release/lunar}"
[ "$build" = 0 ] || (cd "$ROOT" && cargo build --quiet --release --bin lunar)
mkdir -p "$out_dir"
echo "==> the study (docs/studies/ppo-fast/study.json is the committed one)"
"$LUNAR" tune --agent ppo --space "$ROOT/docs/studies/ppo-fast/space.json" --trials 30 --steps 300000 \
    --eval-every 50000 --eval-episodes 10 --sampler tpe --pruner median --threads 1 --seeds-per-trial 2 --seed 0 \
    --out-dir "$out_dir/study"
echo "==> the fast preset on seeds 1..5"
"$LUNAR" experiment --agent ppo --preset fast --seeds 1..5 --eval-every 25000 --threads 2 --out-dir "$out_dir/fast"
