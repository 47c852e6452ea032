#!/usr/bin/env bash
# The learning benchmark, called by `./build.sh bench --learning` (docs/learning-benchmark.md).
#
# Every agent on its default hyperparameters (and Double DQN's fast preset) over the same five training seeds, 1..5, fixed here
# before any of these runs was made and not to be changed after looking at results: a seed
# re-picked until a figure looks good would make the table an anecdote again. Each row is one
# `lunar experiment` (resumable: rerun this script after a kill and it continues every run from
# its last evaluation), evaluated greedily on 100 episodes from seed 1 000 000 on, which training
# never uses. `lunar learning-report` then turns the records into docs/learning-benchmark.json,
# the table in README.md and docs/learning-benchmark.md, and the SVG figures in docs/.
#
# Budgets: every agent's own default (its total_steps; BC and DAgger their updates), except Double
# DQN's fast preset, with and without n-step returns and prioritized replay: 300k env steps, the
# budget in which SLM-Lab's DDQN with prioritized replay solves LunarLander.
#   tests/bench/learning.sh [--only dqn,ppo,...] [--out-dir target/learning-bench] [--threads N] [--no-build]
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
out_dir="$ROOT/target/learning-bench"
only=""
threads=5
build=1
while [ $# -gt 0 ]; do
    case "$1" in
        --only) only="$2"; shift 2 ;;
        --out-dir) out_dir="$2"; shift 2 ;;
        --threads) threads="$2"; shift 2 ;;
        --no-build) build=0; shift ;;
        *) echo "learning.sh: unknown option $1 (known: --only LIST --out-dir DIR --threads N --no-build)" >&2; exit 2 ;;
    esac
done
SEEDS=1..5
LUNAR="${LUNAR:-$ROOT/target/release/lunar}"
[ "$build" = 0 ] || (cd "$ROOT" && cargo build --quiet --release --bin lunar)
mkdir -p "$out_dir"

# The demonstrations the imitation learners start from: the heuristic expert on seeds 0..49 (BC,
# GAIL; the pretrained files' set) and 0..4 (DAgger's start, as `lunar train --agent dagger`'s
# default --expert-episodes 5). Recorded once; the record's digest ties each experiment to them.
[ -f "$out_dir/heuristic50.safetensors" ] ||
    "$LUNAR" demos record --expert heuristic --episodes 50 --first-seed 0 --out "$out_dir/heuristic50.safetensors" >/dev/null
[ -f "$out_dir/heuristic5.safetensors" ] ||
    "$LUNAR" demos record --expert heuristic --episodes 5 --first-seed 0 --out "$out_dir/heuristic5.safetensors" >/dev/null
printf '{"demo_episodes": 1000}' >"$out_dir/gcsl_demos.json"
# Double DQN's fast preset without its two sample-efficiency additions, for the comparison at the
# same budget (docs/dqn.md).
printf '{"n_step": 1, "prioritized": false}' >"$out_dir/one_step_uniform.json"

# name | lunar experiment arguments (besides --seeds, --out-dir, --threads)
# Cheapest first, so a short session still finishes most rows; the report keeps the table's order.
ROWS=(
    "ppo|--agent ppo --eval-every 50000"
    "ppo_continuous|--agent ppo --continuous --eval-every 50000"
    "bc|--agent bc --demos $out_dir/heuristic50.safetensors --eval-every 1000"
    "dagger|--agent dagger --demos $out_dir/heuristic5.safetensors --eval-every 2000"
    "gail|--agent gail --demos $out_dir/heuristic50.safetensors --eval-every 100000"
    "gcsl|--agent gcsl --eval-every 50000"
    "gcsl_demos|--agent gcsl --config $out_dir/gcsl_demos.json --eval-every 20000"
    "ddqn_fast|--agent ddqn --preset fast --steps 300000 --eval-every 25000"
    "ddqn_fast_plain|--agent ddqn --preset fast --config $out_dir/one_step_uniform.json --steps 300000 --eval-every 25000"
    "ddqn|--agent ddqn --eval-every 10000"
    "dqn|--agent dqn --eval-every 10000"
)
TABLE_ORDER=(dqn ddqn ddqn_fast ddqn_fast_plain ppo ppo_continuous bc gail gcsl gcsl_demos dagger)
for row in "${ROWS[@]}"; do
    name="${row%%|*}"
    args="${row#*|}"
    if [ -n "$only" ] && [[ ",$only," != *",$name,"* ]]; then continue; fi
    echo "==> $name: lunar experiment $args --seeds $SEEDS"
    # shellcheck disable=SC2086  # the row's arguments are words by design
    "$LUNAR" experiment $args --seeds "$SEEDS" --threads "$threads" --out-dir "$out_dir/$name" || {
        echo "learning.sh: the $name experiment failed" >&2
        exit 1
    }
done

# The report: every row's record into the JSON, the tables (README and docs) and the figures.
names=""
for name in "${TABLE_ORDER[@]}"; do
    if [ -n "$only" ] && [[ ",$only," != *",$name,"* ]]; then continue; fi
    [ -f "$out_dir/$name/experiment.json" ] && names="$names${names:+,}$name"
done
# With --only, the rows run join the committed report (each marked with this run's commit and
# machine); without, the report is made afresh from every row.
merge=()
[ -z "$only" ] || merge=(--merge-into "$ROOT/docs/learning-benchmark.json")
machine="$(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo 2>/dev/null | sed 's/.*: //' || uname -m)"
"$LUNAR" learning-report --dir "$out_dir" --rows "$names" "${merge[@]}" \
    --commit "$(git -C "$ROOT" rev-parse --short HEAD)$(git -C "$ROOT" diff --quiet HEAD -- src || echo ' (with uncommitted changes to src/)')" \
    --machine "$machine" --date "$(date -u +%Y-%m-%d)" \
    --json "$ROOT/docs/learning-benchmark.json" --figures "$ROOT/docs" \
    --readme "$ROOT/README.md" --doc "$ROOT/docs/learning-benchmark.md"
