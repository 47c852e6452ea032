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
# 3. With --seeds-per-trial K (K > 1): instead of 1 and 2, studies whose trials train K seeds each
#    (their mean is the trial's value), two threads each, one after the other: the median-pruned
#    one, its best on 201..203, the unpruned one (skipped with --median-only), and the defaults on
#    201..203 as well, so that tuned and default runs share their training seeds.
#
# 4. With --third: the third study of docs/tuning.md, against the winner's curse: the space
#    docs/studies/ddqn-100k/space-with-defaults-anneal.json, the defaults enqueued as trial 0, the
#    objective the last evaluation on 20 episodes, 3 seeds per trial, median pruner, two threads, no
#    trial started after --stop-at (default 16:05 UTC, the plan's); its 3 best trained on seeds
#    301..303, the best of them there (highest mean final evaluation) on seeds 201..203.
#
# --space FILE searches another space (default docs/studies/ddqn-100k/space.json; the second study
# of docs/tuning.md: docs/studies/ddqn-100k/space-with-defaults.json).
#
#   tests/bench/ddqn_study.sh [--out-dir target/ddqn-study] [--no-build] [--seeds-per-trial K] [--median-only] [--space FILE]
#                             [--third [--stop-at HH:MM]]
# Everything is resumable: rerun after a kill and each step goes on from its files.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
out_dir="$ROOT/target/ddqn-study"
build=1
per_trial=1
median_only=0
third=0
stop_at="16:05"
space="$ROOT/docs/studies/ddqn-100k/space.json"
while [ $# -gt 0 ]; do
    case "$1" in
        --out-dir) out_dir="$2"; shift 2 ;;
        --no-build) build=0; shift ;;
        --seeds-per-trial) per_trial="$2"; shift 2 ;;
        --median-only) median_only=1; shift ;;
        --space) space="$2"; shift 2 ;;
        --third) third=1; shift ;;
        --stop-at) stop_at="$2"; shift 2 ;;
        *) echo "ddqn_study.sh: unknown option $1 (known: --out-dir DIR --no-build --seeds-per-trial K --median-only --space FILE --third --stop-at HH:MM)" >&2; exit 2 ;;
    esac
done
LUNAR="${LUNAR:-$ROOT/target/release/lunar}"
[ "$build" = 0 ] || (cd "$ROOT" && cargo build --quiet --release --bin lunar)
mkdir -p "$out_dir"
study() { # pruner out-dir threads seeds-per-trial
    "$LUNAR" tune --agent ddqn --trials 40 --steps 100000 --eval-every 20000 --eval-episodes 10 \
        --sampler tpe --pruner "$1" --threads "$3" --seeds-per-trial "$4" --seed 0 --space "$space" --out-dir "$2"
}
on_seeds() { # seeds out-dir [--config FILE]: trained and evaluated as the learning benchmark's row
    "$LUNAR" experiment --agent ddqn "${@:3}" --seeds "$1" --steps 100000 \
        --eval-every 20000 --eval-episodes 100 --threads 2 --out-dir "$2"
}
on_fresh_seeds() { # out-dir [--config FILE]
    on_seeds 201..203 "$@"
}
best_on_fresh_seeds() { # study-dir out-dir
    echo "==> $1's best configuration on seeds 201..203"
    on_fresh_seeds "$2" --config "$1/best.json"
}
if [ "$third" = 1 ]; then
    # Seconds from now to the plan's stopping time today (UTC); a resumed run gets what is left.
    timeout=$(( $(date -u -d "$stop_at" +%s) - $(date -u +%s) ))
    [ "$timeout" -gt 0 ] || timeout=0
    echo "==> the third study (no trial starts after $stop_at UTC, in ${timeout}s)"
    "$LUNAR" tune --agent ddqn --trials 40 --steps 100000 --eval-every 20000 --eval-episodes 20 --last-k 1 \
        --enqueue-defaults --write-top 3 --timeout "$timeout" --sampler tpe --pruner median --threads 2 \
        --seeds-per-trial 3 --seed 0 --space "$ROOT/docs/studies/ddqn-100k/space-with-defaults-anneal.json" \
        --out-dir "$out_dir/study" >"$out_dir/study.log" 2>&1 ||
        { echo "ddqn_study.sh: the study failed (see $out_dir/study.log)" >&2; exit 1; }
    tail -n 8 "$out_dir/study.log"
    best_mean=""
    chosen=""
    for rank in 1 2 3; do
        config="$out_dir/study/top-$rank.json"
        [ -f "$config" ] || continue
        echo "==> validation: top $rank on seeds 301..303"
        on_seeds 301..303 "$out_dir/validate-top-$rank" --config "$config" |
            tee "$out_dir/validate-top-$rank.log" | tail -n 4
        mean=$(sed -n 's/^IQM of the final means .*  mean \(-\{0,1\}[0-9.]*\)  share.*/\1/p' "$out_dir/validate-top-$rank.log")
        [ -n "$mean" ] || { echo "ddqn_study.sh: no mean in $out_dir/validate-top-$rank.log" >&2; exit 1; }
        echo "top $rank: mean final evaluation on seeds 301..303 = $mean"
        # Strictly higher, so that of equals the better-ranked (lower) one stays chosen.
        if [ -z "$best_mean" ] || awk -v a="$mean" -v b="$best_mean" 'BEGIN { exit !(a > b) }'; then
            best_mean="$mean"; chosen="$rank"
        fi
    done
    [ -n "$chosen" ] || { echo "ddqn_study.sh: no complete trial to validate" >&2; exit 1; }
    echo "==> chosen: top $chosen ($best_mean on seeds 301..303); on seeds 201..203"
    cp "$out_dir/study/top-$chosen.json" "$out_dir/tuned.json"
    on_fresh_seeds "$out_dir/tuned" --config "$out_dir/tuned.json"
    exit 0
fi
if [ "$per_trial" != 1 ]; then
    k_study() { # pruner
        echo "==> a study of $per_trial seeds per trial, pruner $1"
        study "$1" "$out_dir/$1-k$per_trial" 2 "$per_trial" >"$out_dir/$1-k$per_trial.log" 2>&1 ||
            { echo "ddqn_study.sh: the study failed (see $out_dir/$1-k$per_trial.log)" >&2; exit 1; }
        tail -n 3 "$out_dir/$1-k$per_trial.log"
    }
    k_study median
    best_on_fresh_seeds "$out_dir/median-k$per_trial" "$out_dir/best-k$per_trial"
    [ "$median_only" = 1 ] && exit 0
    k_study none
    echo "==> the defaults on seeds 201..203"
    on_fresh_seeds "$out_dir/defaults"
    exit 0
fi
echo "==> two studies side by side: median pruner, no pruner"
study median "$out_dir/median" 1 1 >"$out_dir/median.log" 2>&1 & median=$!
study none "$out_dir/none" 1 1 >"$out_dir/none.log" 2>&1 & none=$!
wait "$median" || { echo "ddqn_study.sh: the median study failed (see $out_dir/median.log)" >&2; exit 1; }
wait "$none" || { echo "ddqn_study.sh: the unpruned study failed (see $out_dir/none.log)" >&2; exit 1; }
tail -n 3 "$out_dir/median.log" "$out_dir/none.log"
best_on_fresh_seeds "$out_dir/median" "$out_dir/best"
