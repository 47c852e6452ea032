#!/usr/bin/env bash
# Double DQN presets side by side, natively: each run trains on each seed (fixed before the run)
# for the same budget of env steps, evaluated greedily on 20 episodes every EVAL_EVERY steps; one
# JSON line per run with each evaluation's [env steps, mean] and the training CPU time.
# A run is a preset, or PRESET:FILE for a preset with FILE's hyperparameters over it.
#
#   tests/bench/dqn_presets.sh LUNAR_BIN STEPS "RUNS" "SEEDS" [EVAL_EVERY]
#   e.g. tests/bench/dqn_presets.sh target/release/lunar 100000 "fast fast:plain.json" "1 2 3" 25000
set -euo pipefail
lunar="$1" steps="$2" runs="$3" seeds="$4" every="${5:-25000}"
out="$(mktemp -d)"
trap 'rm -rf "$out"' EXIT
for run in $runs; do
    preset="${run%%:*}" config=()
    [ "$run" != "$preset" ] && config=(--config "${run#*:}")
    for seed in $seeds; do
        log="$out/run.log"
        "$lunar" train --agent ddqn --preset "$preset" "${config[@]}" --seed "$seed" --steps "$steps" --eval-every "$every" \
            --eval-episodes 20 --report-every "$every" --out "$out/w.safetensors" >"$log" 2>&1
        # "eval at N steps, ...: K episodes  mean M  ..." lines, and the closing "cpu Xs" figure.
        evals="$(sed -nE 's/^eval at ([0-9]+) steps.* episodes +mean +(-?[0-9.]+) .*/[\1,\2]/p' "$log" | paste -sd, -)"
        cpu="$(sed -nE 's/^saved .*cpu ([0-9.]+)s.*/\1/p' "$log")"
        echo "{\"run\":\"$run\",\"seed\":$seed,\"steps\":$steps,\"train_cpu_s\":${cpu:-null},\"evals\":[$evals]}"
    done
done
