#!/usr/bin/env bash
# Performance figures for Lunar Lab, called by `./build.sh bench [--peers] [--learning]`.
#   env throughput (random actions, one thread): native release, wasm under Node, and — with
#   --peers — Gymnasium's LunarLander in a venv, all measured in this run, medians of 5.
#   update time: one PPO minibatch step (batch 64, 64x64 actor + critic) and one Double DQN
#   gradient step (batch 64, 64x64), native and wasm, wall and CPU time, medians; and a whole
#   Double DQN env step once learning, per preset (rl-zoo, fast), in wasm.
#   --learning [--only ROWS ...]: the learning benchmark, every agent over five seeds
#   (tests/bench/learning.sh and its options, docs/learning-benchmark.md); only that.
#   --learning-time: env steps and training time (wall and CPU, evaluations excluded and reported
#   apart) for PPO (zoo settings) and Double DQN (DDQN_CONFIG below) to first reach a greedy mean
#   >= 200 over 100 evaluation episodes, evaluated every 50k steps, seed 1, native and wasm
#   (Node, one thread, the same Rust code through the wasm facade). Tens of minutes.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
TOOLS="${LUNAR_TOOLS:-$HOME/.cache/lunar-lab}"
# The learning benchmark takes its own options (--only ROWS, --threads N, ...): see learning.sh.
if [ "${1:-}" = --learning ]; then
    shift
    exec bash "$ROOT/tests/bench/learning.sh" "$@"
fi
peers=0
learning=0
for arg in "$@"; do
    case "$arg" in
        --peers) peers=1 ;;
        --learning) echo "bench: --learning comes first (./build.sh bench --learning [--only ROWS ...])" >&2; exit 2 ;;
        --learning-time) learning=1 ;;
        *) echo "bench: unknown option $arg (known: --peers --learning --learning-time)" >&2; exit 2 ;;
    esac
done
results="$(mktemp)"
trap 'rm -f "$results"' EXIT

echo "==> native env throughput (release)"
cargo run --quiet --release --bin lunar -- bench env --json | tee -a "$results"

echo "==> wasm env throughput (Node, release build)"
wasm-pack --quiet build "$ROOT" --target nodejs --release --out-dir target/bench-pkg --no-typescript >/dev/null
node "$ROOT/tests/bench/wasm_env.mjs" "$ROOT/target/bench-pkg" | tee -a "$results"

# --- imitation: BC training time in wasm (issue bar: >= 90% of the expert in <= 10 s) ---
echo "==> BC in wasm (Node): train on 50 heuristic episodes, 100 greedy evaluation episodes"
node "$ROOT/tests/bench/bc_wasm.mjs" "$ROOT/target/bench-pkg" 50 100 | tee -a "$results"
# --- end of the BC block ---
echo "==> update time, native (release)"
cargo run --quiet --release --bin lunar -- update-time --rollouts 2 --json | tee -a "$results"
echo "==> update time, wasm (Node)"
node "$ROOT/tests/bench/wasm_learning.mjs" "$ROOT/target/bench-pkg" update | tee -a "$results"
echo "==> Double DQN env step once learning, wasm (Node): presets rl-zoo and fast (lunar bench dqn natively)"
node "$ROOT/tests/bench/wasm_learning.mjs" "$ROOT/target/bench-pkg" step ddqn rl-zoo,fast | tee -a "$results"

if [ "$peers" = 1 ]; then
    echo "==> Gymnasium env throughput (venv in $TOOLS/venv)"
    if [ ! -x "$TOOLS/venv/bin/python" ] || ! "$TOOLS/venv/bin/python" -c 'import gymnasium, Box2D' 2>/dev/null; then
        python3 -m venv "$TOOLS/venv"
        "$TOOLS/venv/bin/pip" install --quiet "gymnasium[box2d]==1.4.0"
    fi
    "$TOOLS/venv/bin/python" "$ROOT/tests/bench/gymnasium_env.py" | tee -a "$results"
fi

# Double DQN as the pretrained file trains it (src/pretrain.rs): rl-zoo's settings with a 128x128
# net, 300k env steps (epsilon still decaying over the first 12k) and the learning rate annealed.
# Its greedy policy swings between hovering and landing from one evaluation to the next, so it is
# evaluated every 20k steps; PPO runs the zoo defaults, evaluated every 50k, within 2M steps.
DDQN_CONFIG='{"total_steps":300000,"exploration_fraction":0.04,"hidden":[128,128],"anneal_lr":true}'
if [ "$learning" = 1 ]; then
    for agent in ppo ddqn; do
        config='{}' max_steps=2000000 every=50000
        [ "$agent" = ddqn ] && config="$DDQN_CONFIG" max_steps=300000 every=20000
        echo "==> learning, native: $agent until an evaluation mean >= 200 over 100 episodes"
        printf '%s' "$config" >"$ROOT/target/bench-$agent.json"
        cargo run --quiet --release --bin lunar -- train --agent "$agent" --config "$ROOT/target/bench-$agent.json" \
            --seed 1 --steps "$max_steps" --report-every "$every" --eval-every "$every" --eval-episodes 100 --stop-at 200 \
            --json --out "$ROOT/target/bench-$agent.safetensors" | tee "$ROOT/target/bench-$agent.log" | grep -E '^(eval|reached|\{)' \
            | while IFS= read -r line; do
                # Not `tee /dev/stderr`: where stderr is a file, that reopens and truncates it.
                printf '%s\n' "$line" >&2
                case "$line" in '{'*) printf '%s\n' "$line" >>"$results" ;; esac
            done || true
        echo "==> learning, wasm (Node): $agent"
        node "$ROOT/tests/bench/wasm_learning.mjs" "$ROOT/target/bench-pkg" learn "$agent" 1 "$config" "$max_steps" "$every" \
            | tee -a "$results"
    done
fi

echo
node "$ROOT/tests/bench/summary.mjs" "$results"
