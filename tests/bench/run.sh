#!/usr/bin/env bash
# Performance figures for Lunar Lab, called by `./build.sh bench [--peers] [--learning]`.
#   env throughput (random actions, one thread): native release, wasm under Node, and — with
#   --peers — Gymnasium's LunarLander in a venv, all measured in this run, medians of 5.
#   --learning: wall time and env steps for PPO and DQN to reach a mean >= 200 over 100
#   evaluation episodes (minutes each; the training progress lines say when).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
TOOLS="${LUNAR_TOOLS:-$HOME/.cache/lunar-lab}"
peers=0
learning=0
for arg in "$@"; do
    case "$arg" in
        --peers) peers=1 ;;
        --learning) learning=1 ;;
        *) echo "bench: unknown option $arg (known: --peers --learning)" >&2; exit 2 ;;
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

if [ "$peers" = 1 ]; then
    echo "==> Gymnasium env throughput (venv in $TOOLS/venv)"
    if [ ! -x "$TOOLS/venv/bin/python" ] || ! "$TOOLS/venv/bin/python" -c 'import gymnasium, Box2D' 2>/dev/null; then
        python3 -m venv "$TOOLS/venv"
        "$TOOLS/venv/bin/pip" install --quiet "gymnasium[box2d]==1.4.0"
    fi
    "$TOOLS/venv/bin/python" "$ROOT/tests/bench/gymnasium_env.py" | tee -a "$results"
fi

if [ "$learning" = 1 ]; then
    for agent in ppo ddqn; do
        echo "==> learning: $agent until an evaluation mean >= 200 over 100 episodes"
        started=$SECONDS
        cargo run --quiet --release --bin lunar -- train --agent "$agent" --seed 1 --steps 2000000 \
            --eval-every 50000 --eval-episodes 100 --stop-at 200 --out "$ROOT/target/bench-$agent.safetensors"
        echo "{\"learning\": \"$agent\", \"wall_s\": $((SECONDS - started))}" | tee -a "$results"
    done
fi

echo
node "$ROOT/tests/bench/summary.mjs" "$results"
