#!/usr/bin/env bash
# Rewrites the old-format training-state fixtures of tests/dqn_replay.rs and tests/resume.rs after
# a change to the env's dynamics. Each fixture must stay in the format its old code wrote (the tests
# check that such files still resume exactly), so each is written by the commit whose code wrote it
# first, with this checkout's src/env laid over it: old writer, today's physics.
#
#   tools/old-state-fixtures/write.sh            # writes into tests/fixtures/
#   tools/old-state-fixtures/write.sh --check    # writes them aside and compares with the committed ones
set -euo pipefail
repo=$(git rev-parse --show-toplevel)
cd "$repo"
mode=${1:-write}
work=$(mktemp -d)
trap 'for w in "$work"/wt-*; do [ -d "$w" ] && git worktree remove --force "$w"; done; rm -rf "$work"' EXIT
# Its own target folder: worktrees of one repository share cargo's artifact names, so a shared
# one could hand one commit's build to another.
export CARGO_TARGET_DIR="$work/target"

cat > "$work/write_fixture.rs" <<'RUST'
use lunar_lab::agents::{AgentSetup, build_agent};
use lunar_lab::env;

#[test]
#[ignore]
fn write_state_fixture() {
    let var = |k: &str| std::env::var(k).unwrap();
    let (name, config, out) = (var("FX_AGENT"), var("FX_CONFIG"), var("FX_OUT"));
    let [flights, split, chunk]: [u64; 3] = ["FX_FLIGHTS", "FX_SPLIT", "FX_CHUNK"].map(|k| var(k).parse().unwrap());
    let demos = (flights > 0).then(|| {
        let seeds: Vec<u64> = (0..flights).collect();
        lunar_lab::demos::record_heuristic(&env::Config::default(), &seeds).unwrap().to_safetensors().unwrap()
    });
    let setup = AgentSetup { config_json: Some(config), demos, ..AgentSetup::new(&name, env::Config::default(), 7) };
    let mut agent = build_agent(&setup).unwrap();
    while agent.progress().done < split && !agent.progress().finished {
        agent.train_for(chunk).unwrap();
    }
    assert!(!agent.progress().finished, "the split must fall inside the run");
    std::fs::write(&out, agent.save_state().unwrap()).unwrap();
}
RUST

# fixture | commit whose code wrote it | agent | config | heuristic flights | split | chunk
# (the configs, splits and chunks are those the tests resume them with)
fixtures=(
  'ddqn_state_before_n_step|8d0ff1c|ddqn|{"total_steps": 1200, "hidden": [16], "batch_size": 16, "buffer_size": 500, "learning_starts": 100, "target_update_interval": 50}|0|700|100'
  'gail_state_before_guard|3cac049|gail|{"ppo": {"total_steps": 512, "n_envs": 2, "n_steps": 64, "batch_size": 32, "n_epochs": 2, "hidden": [16]}, "disc_hidden": [16], "disc_batch_size": 32}|2|300|100'
  'gcsl_state_before_guard|08c3eb7|gcsl|{"total_steps": 4000, "hidden": [16], "batch_size": 32, "random_episodes": 3, "buffer_episodes": 8, "updates_per_step": 0.05, "demo_episodes": 2}|0|2100|500'
  'ppo_state_positional_counters|9638b8e|ppo|{"total_steps": 1024, "n_envs": 2, "n_steps": 64, "batch_size": 32, "n_epochs": 2, "hidden": [16]}|0|300|100'
  'bc_state_positional_counters|9638b8e|bc|{"hidden": [16], "batch_size": 64, "max_epochs": 12, "patience": 4}|2|37|10'
  'dagger_state_positional_counters|9638b8e|dagger|{"iterations": 3, "episodes_per_iteration": 2, "updates_per_iteration": 50, "hidden": [16], "batch_size": 64}|2|70|30'
)
status=0
for row in "${fixtures[@]}"; do
  IFS='|' read -r fixture commit agent config flights split chunk <<<"$row"
  wt="$work/wt-$commit"
  if [ ! -d "$wt" ]; then
    git worktree add --quiet --detach "$wt" "$commit"
    rm -rf "$wt/src/env" && cp -r "$repo/src/env" "$wt/src/env"
    cp "$work/write_fixture.rs" "$wt/tests/zz_write_fixture.rs"
  fi
  out="$work/$fixture.safetensors"
  echo "$fixture: written by $commit's code ..."
  (cd "$wt" && FX_AGENT=$agent FX_CONFIG=$config FX_FLIGHTS=$flights FX_SPLIT=$split FX_CHUNK=$chunk FX_OUT=$out \
    cargo test --quiet --test zz_write_fixture -- --ignored >/dev/null)
  if [ "$mode" = --check ]; then
    if cmp -s "$out" "tests/fixtures/$fixture.safetensors"; then echo "  same bytes"; else echo "  DIFFERS"; status=1; fi
  else
    cp "$out" "tests/fixtures/$fixture.safetensors"
    echo "  tests/fixtures/$fixture.safetensors"
  fi
done
exit $status
