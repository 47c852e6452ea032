#!/usr/bin/env bash
# The Double DQN study of docs/tuning.md ("A study: Double DQN at 100k env steps"), natively.
#
# 1. `lunar tune` over docs/studies/ddqn-100k/space.json: 40 trials of 100k env steps, TPE,
#    evaluated every 20k on 10 episodes, objective the mean of the last 3; once with the median
#    pruner and once without, side by side (one thread each, so each study is reproducible trial
#    for trial), to count the env steps the pruner saves and compare the best values.
# 2. The pruned study's best configuration trained again on three training seeds no trial used
#    (201..203, fixed here before the study ran), evaluated as the learning benchmark evaluates
#    (100 greedy episodes from seed 1 000 000 every 20k), to set against the defaults' row `ddqn`
#    of the learning benchmark (seeds 1..5, same budget and evaluation).
#
#   tests/bench/ddqn_study.sh [--out-dir target/ddqn-study] [--no-build]
# Everything is resumable: rerun after a kill and each step goes on from its files.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
out_dir="$ROOT/target/ddqn-study"
build=1
while [ $# -gt 0 ]; do
    case "$1" in
        --out-dir) out_dir="$2"; shift 2 ;;
        --no-build) build=0; shift ;;
        *) echo "ddqn_study.sh: unknown option $1 (known: --out-dir DIR --no-build)" >&2; exit 2 ;;
    esac
done
LUNAR="${LUNAR:-$ROOT/target/release/lunar}"
[ "$build" = 0 ] || (cd "$ROOT" && cargo build --quiet --release --bin lunar)
mkdir -p "$out_dir"
space="$ROOT/docs/studies/ddqn-100k/space.json"
study() { # pruner
    "$LUNAR" tune --agent ddqn --trials 40 --steps 100000 --eval-every 20000 --eval-episodes 10 \
        --sampler tpe --pruner "$1" --threads 1 --seed 0 --space "$space" --out-dir "$out_dir/$1"
}
echo "==> two studies side by side: median pruner, no pruner"
study median >"$out_dir/median.log" 2>&1 & median=$!
study none >"$out_dir/none.log" 2>&1 & none=$!
wait "$median" || { echo "ddqn_study.sh: the median study failed (see $out_dir/median.log)" >&2; exit 1; }
wait "$none" || { echo "ddqn_study.sh: the unpruned study failed (see $out_dir/none.log)" >&2; exit 1; }
tail -n 3 "$out_dir/median.log" "$out_dir/none.log"
echo "==> the median study's best configuration on seeds 201..203"
"$LUNAR" experiment --agent ddqn --config "$out_dir/median/best.json" --seeds 201..203 --steps 100000 \
    --eval-every 20000 --eval-episodes 100 --threads 2 --out-dir "$out_dir/best"
