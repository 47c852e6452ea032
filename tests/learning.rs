//! Learning tests that no seed choice can tune: every agent on the learning benchmark's own
//! configuration (tests/bench/learning.sh, docs/learning-benchmark.md), trained on three seeds the
//! benchmark never used (101, 102, 103, fixed here before these tests first ran), evaluated
//! exactly as the benchmark evaluates (the same `lunar experiment` plan: its evaluation schedule,
//! 100 greedy episodes from seed 1 000 000), for the benchmark's first few evaluations only.
//!
//! Each test is judged on the median of its three runs, against a bar taken from the benchmark's
//! distribution at that same evaluation (docs/learning-benchmark.json, seeds 1..5) and written
//! here, with its derivation, before the test's seeds were run. The derivation is the same for
//! every agent: the bar is the benchmark's worst run at that point less twice the standard error
//! of a 100-episode mean there (its spread over episodes / 10), so a fresh median of three falls
//! below it only if the learner got worse than every benchmark run, beyond evaluation noise; and
//! each bar sits well above what the untrained agent or a random policy scores, so the test fails
//! when nothing is learnt.
//!
//! The figures quoted below are those of the benchmark run on the env before it took Box2D's
//! contact rules (docs/fidelity.md; `git show f60a468:docs/learning-benchmark.json`). The bars
//! were not re-derived from the benchmark's later run on today's env: these seeds had been run
//! on today's env by then, and a bar chosen after its test's result is a tuned bar.
//!
//! Native only: the runs are the benchmark's, and wasm's last bits differ (its own learning is
//! checked by the wasm tests of the agents and by the page's tests).
#![cfg(not(target_arch = "wasm32"))]

mod cli_support;

use std::path::PathBuf;

use lunar_lab::env;
use lunar_lab::experiment::{self, Options, Plan, Record};

/// Training seeds of every test here: never used by the benchmark (1..5).
const SEEDS: [u64; 3] = [101, 102, 103];

/// The benchmark's plan for one of its rows (see tests/bench/learning.sh), for `SEEDS`.
fn plan(agent: &str, continuous: bool, config: serde_json::Value, steps: Option<u64>, eval_every: u64, demos: Option<&[u8]>) -> Plan {
    Plan {
        agent: agent.into(),
        config,
        env: env::Config { continuous, ..env::Config::default() },
        steps,
        eval_every,
        eval_episodes: 100,
        eval_first_seed: lunar_lab::session::DEFAULT_EVAL_FIRST_SEED,
        demos_digest: demos.map(experiment::digest),
        seeds: SEEDS.to_vec(),
    }
}

fn scratch(name: &str) -> PathBuf {
    cli_support::scratch("learning", name)
}

/// Trains `plan`'s runs (two at once) to their `evaluations`-th evaluation and returns the record.
fn run(name: &str, plan: Plan, demos: Option<Vec<u8>>, evaluations: usize) -> Record {
    let dir = scratch(name);
    let options = Options { plan, out_dir: dir.clone(), threads: 2, demos, stop_after_evaluations: Some(evaluations) };
    let record = experiment::run(&options, &|_| {}).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    record
}

/// The median of the runs' `k`-th evaluation (1-based) of `metric`, with every run's value.
fn median_at(record: &Record, k: usize, metric: impl Fn(&experiment::Evaluation) -> f32) -> (f32, Vec<f32>) {
    let mut values: Vec<f32> = record
        .runs
        .iter()
        .map(|r| metric(r.evaluations.get(k - 1).unwrap_or_else(|| panic!("seed {} has {} evaluations", r.seed, r.evaluations.len()))))
        .collect();
    let all = values.clone();
    values.sort_by(f32::total_cmp);
    (values[values.len() / 2], all)
}

/// The heuristic's flights from seeds 0..episodes, as `lunar demos record` and the pretrained
/// plans record them.
fn heuristic_demos(episodes: usize) -> Vec<u8> {
    lunar_lab::pretrain::heuristic_demos(&env::Config::default(), 0, episodes).unwrap().to_safetensors().unwrap()
}

/// One learning test: the benchmark row's plan on `SEEDS`, to its `k`-th evaluation, judged on
/// the median of `metric` against `bar`.
fn check(name: &str, plan: Plan, demos: Option<Vec<u8>>, k: usize, bar: f32, metric: impl Fn(&experiment::Evaluation) -> f32) {
    let record = run(name, plan, demos, k);
    let (median, all) = median_at(&record, k, metric);
    let at = record.runs[0].evaluations[k - 1].at;
    println!("{name}: at {at} the runs of seeds {SEEDS:?} scored {all:?}; median {median:.3} against the bar {bar:.3}");
    assert!(median >= bar, "{name}: the median {median:.3} of {all:?} (seeds {SEEDS:?}, at {at}) is below the bar {bar:.3}");
}

fn greedy_mean(e: &experiment::Evaluation) -> f32 {
    e.mean
}

fn goal_success(e: &experiment::Evaluation) -> f32 {
    e.goal_success.expect("GCSL's evaluations report goal_success")
}

// Each test below: the benchmark row it runs, the evaluation it stops at, and its bar with the
// benchmark's figures at that evaluation (seeds 1..5, 100 episodes each; `worst` is the lowest
// run, `sd` its spread over episodes). Rule: bar = worst − 2 sd/√100, taken at the earliest
// evaluation where that bar is at least random + 100 (random ≈ −180 on these episodes, so ≥ −80)
// and at least 25 above the benchmark's median at its first evaluation (so the learner must have
// moved from where it started), or for GCSL at least a 0.2 at-rest rate (the untrained and
// pure-GCSL rate is 0).

/// Row `ppo` (rl-zoo's PPO, 1M env steps), evaluation 12 (600k). Benchmark at 600k: −55.8, −64.5,
/// −53.0, 44.1, −47.2; worst −64.5, sd 15.3, so the bar is −64.5 − 2 × 1.53 = −67.6 (the first
/// evaluation where the rule's bar reaches −80: at 550k it was −97.6).
#[test]
fn ppo_learns_on_its_default_configuration() {
    check("ppo", plan("ppo", false, serde_json::json!({}), None, 50_000, None), None, 12, -67.6, greedy_mean);
}

/// Row `ppo_continuous` (rl-zoo's PPO on LunarLanderContinuous, 1M env steps), evaluation 6
/// (300k). Benchmark at 300k: 102.6, 97.2, 9.1, −1.3, −29.8; worst −29.8, sd 132.4, so the bar is
/// −29.8 − 2 × 13.24 = −56.3. At 250k the rule's bar was −79.7, within 25 of the first
/// evaluation's median (−87.0 at 50k), so it does not count.
#[test]
fn continuous_ppo_learns_on_its_default_configuration() {
    check("ppo_continuous", plan("ppo", true, serde_json::json!({}), None, 50_000, None), None, 6, -56.3, greedy_mean);
}

/// Row `ddqn` (rl-zoo's DQN settings with Double DQN's target, 100k env steps), evaluation 4
/// (40k). Benchmark at 40k: −18.7, 42.6, 26.1, 104.7, 93.3; worst −18.7, sd 30.9, so the bar is
/// −18.7 − 2 × 3.09 = −24.8 (at 30k the rule's bar was −137.7; the first evaluation's median,
/// at 10k, −124.4).
#[test]
fn double_dqn_learns_on_its_default_configuration() {
    check("ddqn", plan("ddqn", false, serde_json::json!({}), None, 10_000, None), None, 4, -24.8, greedy_mean);
}

/// Row `bc` (Behavioural Cloning's defaults on the heuristic's flights from seeds 0..49),
/// evaluation 2 (2000 updates). Benchmark at 2000 updates: 182.9, 179.9, 223.8, 197.8, 203.4;
/// worst 179.9, sd 127.4, so the bar is 179.9 − 2 × 12.74 = 154.4 (the first evaluation's median,
/// at 1000 updates, 99.1).
#[test]
fn bc_learns_on_its_default_configuration() {
    let demos = heuristic_demos(50);
    check("bc", plan("bc", false, serde_json::json!({}), None, 1_000, Some(&demos)), Some(demos), 2, 154.4, greedy_mean);
}

/// Row `dagger` (DAgger's defaults, the heuristic as expert, its Behavioural Cloning start on the
/// heuristic's flights from seeds 0..4), evaluation 9 (18000 updates). Benchmark at 18000
/// updates: 237.8, 230.3, 236.3, 241.4, 226.3; worst 226.3, sd 102.4, so the bar is 226.3 − 2 ×
/// 10.24 = 205.8, the first evaluation whose bar is 25 above the first evaluation's median (178.8
/// at 2000 updates: the start is already a clone of the expert, so the rounds must add to it).
#[test]
fn dagger_learns_on_its_default_configuration() {
    let demos = heuristic_demos(5);
    check("dagger", plan("dagger", false, serde_json::json!({}), None, 2_000, Some(&demos)), Some(demos), 9, 205.8, greedy_mean);
}

/// Row `gcsl_demos` (GCSL's defaults with 1000 heuristic flights in its buffer, the pretrained
/// file's variant), judged on the product's figure for GCSL: the share of flights commanded the
/// landing goal that come to rest on the pad. Evaluation 3 (about 60k env steps). Benchmark there:
/// 0.39, 0.51, 0.38, 0.41, 0.67; worst 0.38, whose standard error over 100 flights is
/// √(0.38 × 0.62 / 100) = 0.0485, so the bar is 0.38 − 2 × 0.0485 = 0.283 (at 40k the rule's bar
/// was 0.087; pure GCSL's rate stayed 0 on every seed of its row).
#[test]
fn gcsl_with_demonstrations_learns_to_come_to_rest_on_the_pad() {
    let config = serde_json::json!({"demo_episodes": 1000});
    check("gcsl_demos", plan("gcsl", false, config, None, 20_000, None), None, 3, 0.283, goal_success);
}

/// Row `gail` (GAIL's defaults on the heuristic's flights from seeds 0..49), evaluation 1 (100k
/// env steps). Benchmark at 100k: 193.0, 217.1, 176.8, 195.4, 208.3; worst 176.8, sd 137.1, so the
/// bar is 176.8 − 2 × 13.71 = 149.4. GAIL's generator starts from a Behavioural Cloning fit of the
/// same flights, so its first evaluation already flies near the expert, and over the benchmark's
/// next three evaluations (to 400k) no run rose 25 above that; the rule's "moved from where it
/// started" cannot apply, and this test holds GAIL to the level the benchmark reached, through
/// 100k env steps of adversarial training, not to a rise.
#[test]
fn gail_keeps_the_benchmarks_level_on_its_default_configuration() {
    let demos = heuristic_demos(50);
    check("gail", plan("gail", false, serde_json::json!({}), None, 100_000, Some(&demos)), Some(demos), 1, 149.4, greedy_mean);
}

/// Row `dqn` (rl-zoo's DQN settings, 100k env steps), evaluation 5 (50k). Benchmark at 50k:
/// −36.3, 81.2, −3.0, 40.9, 109.0; worst −36.3, sd 49.8, so the bar is −36.3 − 2 × 4.98 = −46.2
/// (at 40k the rule's bar was −85.7; the first evaluation's median, at 10k, −97.0).
#[test]
fn dqn_learns_on_its_default_configuration() {
    check("dqn", plan("dqn", false, serde_json::json!({}), None, 10_000, None), None, 5, -46.2, greedy_mean);
}
