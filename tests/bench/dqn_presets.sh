#!/usr/bin/env bash
# Double DQN presets side by side, natively: each preset trains on each seed (fixed before the
# run) for the same budget of env steps, evaluated greedily every EVAL_EVERY steps on 20 episodes;
# one JSON line per run with the last evaluation, the best, and the training CPU time.
#
#   tests/bench/dqn_presets.sh LUNAR_BIN STEPS "PRESETS" "SEEDS" [EVAL_EVERY]
#   e.g. tests/bench/dqn_presets.sh target/release/lunar 100000 "fast rl-zoo" "1 2 3" 25000
set -euo pipefail
lunar="$1" steps="$2" presets="$3" seeds="$4" every="${5:-25000}"
out="$(mktemp -d)"
trap 'rm -rf "$out"' EXIT
for preset in $presets; do
    for seed in $seeds; do
        log="$out/$preset-$seed.log"
        "$lunar" train --agent ddqn --preset "$preset" --seed "$seed" --steps "$steps" --eval-every "$every" \
            --eval-episodes 20 --report-every "$steps" --out "$out/w.safetensors" >"$log" 2>&1
        # "eval at N steps, T s of training ...: K episodes  mean M" lines, and the closing "cpu" figure.
        evals="$(grep -o 'eval at [0-9]* steps.*mean *-\?[0-9.]*' "$log" | sed -E 's/eval at ([0-9]+) steps.* mean +(-?[0-9.]+)/[\1,\2]/' | paste -sd, -)"
        cpu="$(grep -o 'cpu *[0-9.]*s' "$log" | tail -1 | grep -o '[0-9.]*')"
        echo "{\"preset\":\"$preset\",\"seed\":$seed,\"steps\":$steps,\"train_cpu_s\":${cpu:-null},\"evals\":[$evals]}"
    done
done
