//! Experiments (`lunar_lab::experiment`, `lunar experiment`): an experiment stopped after a save
//! and run again with the same plan gives the same record (times aside) and the same state files,
//! byte for byte, as one run straight through, also when the stop fell between writing the record
//! and renaming the state file into place; bad seeds, plans and files are refused with a clear
//! message and nothing in the output directory changes.
#![cfg(not(target_arch = "wasm32"))]

use std::path::{Path, PathBuf};
use std::process::Command;

use lunar_lab::env;
use lunar_lab::experiment::{self, ExperimentError, Options, Plan, Record, state_path};

mod cli_support;
use cli_support::lunar;

const DQN: &str = r#"{"hidden": [32], "batch_size": 32, "buffer_size": 2000, "learning_starts": 200, "target_update_interval": 100}"#;
const PPO: &str = r#"{"n_envs": 2, "n_steps": 64, "batch_size": 32, "n_epochs": 2, "hidden": [16]}"#;

fn plan(agent: &str, config: &str, steps: u64, eval_every: u64, seeds: &[u64]) -> Plan {
    Plan {
        agent: agent.into(),
        config: serde_json::from_str(config).unwrap(),
        env: env::Config::default(),
        steps: Some(steps),
        eval_every,
        eval_episodes: 2,
        eval_first_seed: 1_000_000,
        demos_digest: None,
        seeds: seeds.to_vec(),
    }
}

fn scratch(name: &str) -> PathBuf {
    cli_support::scratch("experiment", name)
}

fn run(plan: &Plan, dir: &Path, threads: usize, stop_after: Option<usize>) -> Result<Record, ExperimentError> {
    let options = Options { plan: plan.clone(), out_dir: dir.into(), threads, demos: None, stop_after_evaluations: stop_after };
    experiment::run(&options, &|_| {})
}

/// The record's JSON without what depends on the clock.
fn timeless(dir: &Path) -> serde_json::Value {
    fn strip(v: &mut serde_json::Value) {
        match v {
            serde_json::Value::Object(map) => {
                for key in ["wall_seconds", "cpu_seconds", "train_wall_seconds", "train_cpu_seconds", "cpu_seconds_to_200", "digest"] {
                    map.remove(key);
                }
                map.values_mut().for_each(strip);
            }
            serde_json::Value::Array(items) => items.iter_mut().for_each(strip),
            _ => {}
        }
    }
    let mut value: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("experiment.json")).unwrap()).unwrap();
    strip(&mut value);
    value
}

/// Every file of `dir`, by name.
fn files(dir: &Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap())
        .map(|e| (e.file_name().to_string_lossy().into_owned(), std::fs::read(e.path()).unwrap()))
        .collect()
}

fn assert_same_experiment(straight: &Path, resumed: &Path, seeds: &[u64]) {
    assert_eq!(timeless(straight), timeless(resumed), "the records differ (times aside)");
    for &seed in seeds {
        let a = std::fs::read(state_path(straight, seed)).unwrap();
        let b = std::fs::read(state_path(resumed, seed)).unwrap();
        assert!(a == b, "seed {seed}: the state files differ");
    }
    let names = |d: &Path| files(d).into_keys().collect::<Vec<_>>();
    assert_eq!(names(straight), names(resumed), "no temporary file is left behind");
}

#[test]
fn a_stopped_dqn_experiment_resumes_to_the_straight_one() {
    let plan = plan("dqn", DQN, 3000, 1000, &[1, 2, 3]);
    let straight = scratch("dqn-straight");
    let record = run(&plan, &straight, 2, None).unwrap();
    assert_eq!(record.runs.len(), 3);
    for r in &record.runs {
        assert!(r.done);
        assert_eq!(r.evaluations.iter().map(|e| e.at).collect::<Vec<_>>(), [1000, 2000, 3000], "seed {}", r.seed);
        assert_eq!(r.final_mean, Some(r.evaluations[2].mean));
    }
    let summary = record.summary.as_ref().expect("a finished experiment has its summary");
    assert_eq!(summary.final_means, record.runs.iter().map(|r| f64::from(r.final_mean.unwrap())).collect::<Vec<_>>());
    assert!(summary.iqm.lo <= summary.iqm.estimate && summary.iqm.estimate <= summary.iqm.hi);
    // The seeds are different runs.
    assert_ne!(record.runs[0].evaluations, record.runs[1].evaluations);

    let resumed = scratch("dqn-resumed");
    // Stopped after the first evaluation of each run (one thread, then two).
    let first = run(&plan, &resumed, 1, Some(1)).unwrap();
    assert!(first.runs.iter().all(|r| !r.done && r.evaluations.len() == 1) && first.summary.is_none());
    let seed_1_at_1000 = std::fs::read(state_path(&resumed, 1)).unwrap();
    run(&plan, &resumed, 2, Some(1)).unwrap();
    // As if killed after the record named the new state of seed 1 but before its rename.
    let path = state_path(&resumed, 1);
    std::fs::rename(&path, path.with_file_name("seed-1.safetensors.tmp")).unwrap();
    std::fs::write(&path, &seed_1_at_1000).unwrap();
    let last = run(&plan, &resumed, 3, None).unwrap();
    assert!(last.runs.iter().all(|r| r.done));
    assert_same_experiment(&straight, &resumed, &plan.seeds);

    // Run again when finished: nothing changes but the summary's recomputation, identical.
    let before = files(&resumed);
    run(&plan, &resumed, 2, None).unwrap();
    assert_eq!(timeless(&resumed), timeless(&straight));
    assert_eq!(files(&resumed).keys().collect::<Vec<_>>(), before.keys().collect::<Vec<_>>());
}

#[test]
fn a_stopped_ppo_experiment_resumes_to_the_straight_one() {
    // 1024 steps in rollouts of 128: the evaluation points fall mid-rollout.
    let plan = plan("ppo", PPO, 1024, 300, &[4, 9]);
    let straight = scratch("ppo-straight");
    let record = run(&plan, &straight, 2, None).unwrap();
    assert!(record.runs.iter().all(|r| r.evaluations.len() == 4), "{:?}", record.runs[0].evaluations.iter().map(|e| e.at).collect::<Vec<_>>());
    let resumed = scratch("ppo-resumed");
    for _ in 0..3 {
        run(&plan, &resumed, 1, Some(1)).unwrap();
    }
    run(&plan, &resumed, 2, None).unwrap();
    assert_same_experiment(&straight, &resumed, &plan.seeds);
}

fn message(result: Result<impl std::fmt::Debug, ExperimentError>) -> String {
    result.expect_err("must be refused").to_string()
}

#[test]
fn bad_seed_lists_are_refused() {
    assert_eq!(experiment::parse_seeds("1..5").unwrap(), [1, 2, 3, 4, 5]);
    assert_eq!(experiment::parse_seeds("1,3,7").unwrap(), [1, 3, 7]);
    assert_eq!(experiment::parse_seeds("3").unwrap(), [1, 2, 3]);
    assert_eq!(experiment::parse_seeds("7..7").unwrap(), [7]);
    assert!(message(experiment::parse_seeds("5..1")).contains("empty range"));
    assert!(message(experiment::parse_seeds("0")).contains("no runs"));
    assert!(message(experiment::parse_seeds("")).contains("not a seed"));
    assert!(message(experiment::parse_seeds("1,,2")).contains("not a seed"));
    assert!(message(experiment::parse_seeds("1,3,1")).contains("twice"));
    assert!(message(experiment::parse_seeds("-1..4")).contains("not a seed"));
    assert!(message(experiment::parse_seeds("1..100000000000")).contains("at most"));
    assert!(message(experiment::parse_seeds("100000")).contains("at most"));
}

#[test]
fn bad_plans_are_refused_before_anything_is_written() {
    let dir = scratch("bad-plans");
    let good = plan("dqn", DQN, 3000, 1000, &[1, 2]);
    let cases: Vec<(Plan, &str)> = vec![
        (Plan { eval_every: 0, ..good.clone() }, "--eval-every"),
        (Plan { eval_episodes: 0, ..good.clone() }, "--eval-episodes"),
        (Plan { eval_episodes: 1 << 40, ..good.clone() }, "--eval-episodes"),
        (Plan { steps: Some(0), ..good.clone() }, "--steps"),
        (Plan { steps: Some(100_000), eval_every: 1, ..good.clone() }, "evaluations per run"),
        (Plan { seeds: vec![], ..good.clone() }, "no seeds"),
        (Plan { agent: "sac".into(), ..good.clone() }, "unknown agent"),
        (Plan { config: serde_json::json!({"learning_rate": -1.0}), ..good.clone() }, "learning_rate"),
        (Plan { config: serde_json::json!({"lerning_rate": 0.001}), ..good.clone() }, "lerning_rate"),
        (Plan { config: serde_json::json!([1]), ..good.clone() }, "JSON object"),
        (Plan { agent: "bc".into(), steps: None, ..good.clone() }, "--demos"),
    ];
    for (bad, expected) in cases {
        let got = message(run(&bad, &dir, 1, None));
        assert!(got.contains(expected), "expected `{expected}` in: {got}");
    }
    assert!(message(run(&good, &dir, 0, None)).contains("--threads"));
    assert!(files(&dir).is_empty(), "nothing written: {:?}", files(&dir).keys());
}

#[test]
fn foreign_or_edited_files_are_refused_and_left_as_they_are() {
    let plan = plan("dqn", DQN, 2000, 1000, &[1, 2]);
    let dir = scratch("foreign");
    run(&plan, &dir, 2, Some(1)).unwrap();
    let record_path = dir.join("experiment.json");
    let good = std::fs::read_to_string(&record_path).unwrap();
    let refused = |expected: &str| {
        let before = files(&dir);
        let got = message(run(&plan, &dir, 2, None));
        assert!(got.contains(expected), "expected `{expected}` in: {got}");
        assert!(files(&dir) == before, "a refused run changed the directory");
    };

    // Another experiment's plan in the same directory.
    let other = Plan { agent: "ddqn".into(), ..plan.clone() };
    let before = files(&dir);
    let got = message(run(&other, &dir, 1, None));
    assert!(got.contains("another experiment") && got.contains("agent"), "{got}");
    let more_seeds = Plan { seeds: vec![1, 2, 3], ..plan.clone() };
    assert!(message(run(&more_seeds, &dir, 1, None)).contains("seeds"));
    let other_config = Plan { config: serde_json::json!({"hidden": [64]}), ..plan.clone() };
    assert!(message(run(&other_config, &dir, 1, None)).contains("hyperparameters"));
    assert!(files(&dir) == before);

    // Another format version.
    std::fs::write(&record_path, good.replace(experiment::FORMAT, "lunar-lab-experiment/0")).unwrap();
    refused("lunar-lab-experiment/0");
    // Edited by hand: a mean changed, the JSON still valid.
    let record: serde_json::Value = serde_json::from_str(&good).unwrap();
    let mut edited = record.clone();
    edited["runs"][0]["evaluations"][0]["mean"] = serde_json::json!(250.0);
    std::fs::write(&record_path, serde_json::to_string_pretty(&edited).unwrap()).unwrap();
    refused("edited by hand");
    std::fs::write(&record_path, &good[..good.len() / 2]).unwrap();
    refused("not JSON");
    std::fs::write(&record_path, "{\"format\": 3}").unwrap();
    refused("format");

    // The record is fine, a state file is not the one it names.
    std::fs::write(&record_path, &good).unwrap();
    let seed_2 = std::fs::read(state_path(&dir, 2)).unwrap();
    std::fs::copy(state_path(&dir, 1), state_path(&dir, 2)).unwrap();
    refused("not the training state");
    std::fs::remove_file(state_path(&dir, 2)).unwrap();
    refused("not the training state");
    std::fs::write(state_path(&dir, 2), &seed_2).unwrap();

    // A state file where no experiment record is.
    let fresh = scratch("foreign-fresh");
    std::fs::write(state_path(&fresh, 1), &seed_2).unwrap();
    let got = message(run(&plan, &fresh, 1, None));
    assert!(got.contains("another experiment"), "{got}");
    assert_eq!(files(&fresh).into_keys().collect::<Vec<_>>(), ["seed-1.safetensors"]);

    // And the untouched experiment still finishes.
    assert!(run(&plan, &dir, 2, None).unwrap().summary.is_some());
}

#[test]
fn the_cli_runs_reports_and_refuses() {
    let dir = scratch("cli");
    std::fs::write(dir.join("c.json"), DQN).unwrap();
    let base = ["experiment", "--agent", "dqn", "--config", "c.json", "--steps", "1000", "--eval-every", "500", "--eval-episodes", "2", "--out-dir", "runs"];
    let with = |extra: &[&'static str]| base.iter().copied().chain(extra.iter().copied()).collect::<Vec<&str>>();
    for (seeds, expected) in [("5..1", "empty range"), ("0", "no runs"), ("1,x", "not a seed")] {
        let (ok, log) = lunar(&dir, &with(&["--seeds", seeds]));
        assert!(!ok && log.contains(expected), "--seeds {seeds}: {log}");
    }
    assert!(!dir.join("runs").exists());
    let (ok, log) = lunar(&dir, &with(&["--seeds", "1,2", "--threads", "2"]));
    assert!(ok, "{log}");
    assert!(log.contains("seed    1: final mean") && log.contains("seed    2: final mean"), "{log}");
    assert!(log.contains("IQM of the final means") && log.contains("95% stratified bootstrap"), "{log}");
    assert!(log.contains("median env steps to a mean >= 200"), "{log}");
    let record = std::fs::read(dir.join("runs/experiment.json")).unwrap();
    // The same command again: the finished experiment is reported, not retrained.
    let (ok, again) = lunar(&dir, &with(&["--seeds", "1,2"]));
    assert!(ok, "{again}");
    let finals = |log: &str| log.lines().filter(|l| l.contains("final mean") || l.starts_with("IQM")).map(String::from).collect::<Vec<_>>();
    assert_eq!(finals(&log), finals(&again));
    assert!(!again.lines().any(|l| l.contains("/1000  mean")), "no evaluation ran again: {again}");
    // Another agent into the same directory.
    let (ok, log) = lunar(&dir, &["experiment", "--agent", "ppo", "--seeds", "1,2", "--steps", "1000", "--eval-every", "500", "--out-dir", "runs"]);
    assert!(!ok && log.contains("another experiment"), "{log}");
    assert!(std::fs::read(dir.join("runs/experiment.json")).unwrap() == record, "the record is untouched");
}

fn evaluation(at: u64, mean: f32, cpu: Option<f64>) -> experiment::Evaluation {
    experiment::Evaluation {
        at,
        env_steps: at,
        mean,
        std: 0.0,
        min: mean,
        max: mean,
        solved_share: 0.0,
        landed_share: 0.0,
        mean_length: 100.0,
        goal_success: None,
        train_wall_seconds: at as f64 / 1000.0,
        train_cpu_seconds: cpu,
    }
}

fn run_of(seed: u64, curve: &[(u64, f32)]) -> experiment::RunRecord {
    let mut r: experiment::RunRecord = serde_json::from_value(serde_json::json!({"seed": seed, "evaluations": []})).unwrap();
    r.evaluations = curve.iter().map(|&(at, mean)| evaluation(at, mean, Some(at as f64 / 500.0))).collect();
    r
}

#[test]
fn the_summary_counts_the_runs_that_never_reached_200() {
    // Final means 250, 210, 100, -50: the IQM drops one run at each end, (100 + 210) / 2.
    let runs = [
        run_of(1, &[(100, 50.0), (300, 201.0), (400, 250.0)]),
        run_of(2, &[(100, 10.0), (500, 220.0), (600, 210.0)]),
        run_of(3, &[(100, -20.0), (400, 199.9), (600, 100.0)]),
        run_of(4, &[(100, -80.0), (600, -50.0)]),
    ];
    let s = experiment::summarize(&runs).unwrap();
    assert_eq!(s.final_means, [250.0, 210.0, 100.0, -50.0]);
    assert_eq!(s.iqm.estimate, 155.0);
    assert!(s.iqm.lo >= -50.0 && s.iqm.hi <= 250.0 && s.iqm.lo < s.iqm.hi);
    assert_eq!(s.median, 155.0);
    assert_eq!(s.solved_share, 0.5);
    // Reached at 300 and 500, two runs never: the median of [300, 500, inf, inf] is not reached.
    assert_eq!((s.to_200.reached, s.to_200.runs, s.to_200.median), (2, 4, None));
    // A third run reaching it at 700 makes the median (500 + 700) / 2.
    let mut three = runs.clone();
    three[3].evaluations.push(evaluation(700, 230.0, Some(1.4)));
    let s = experiment::summarize(&three).unwrap();
    assert_eq!((s.to_200.reached, s.to_200.median), (3, Some(600.0)));
    assert_eq!(s.cpu_seconds_to_200.unwrap().median, Some((1.0 + 1.4) / 2.0));
    // An unknown CPU time makes the CPU figure unknown, not a run that never reached it.
    three[0].evaluations[1].train_cpu_seconds = None;
    assert_eq!(experiment::summarize(&three).unwrap().cpu_seconds_to_200, None);
    // A run without an evaluation cannot be summarised.
    assert!(message(experiment::summarize(&[run_of(5, &[])])).contains("no evaluation"));
    assert!(experiment::summarize(&[]).is_err());
}

/// The bar itself, end to end: `lunar experiment` killed (SIGKILL) once its first evaluation is
/// on disk, then run again with the same command, ends with the same record (times aside) and
/// the same state files as the same command run straight through.
#[test]
fn a_killed_cli_experiment_rerun_gives_the_straight_result() {
    let dir = scratch("cli-kill");
    std::fs::write(dir.join("c.json"), DQN).unwrap();
    let args = |out: &str| {
        ["experiment", "--agent", "dqn", "--config", "c.json", "--steps", "6000", "--eval-every", "1000", "--eval-episodes", "2", "--seeds", "1..2", "--threads", "1", "--out-dir"]
            .iter()
            .map(|s| s.to_string())
            .chain([out.to_string()])
            .collect::<Vec<_>>()
    };
    let (ok, log) = lunar(&dir, &args("straight").iter().map(String::as_str).collect::<Vec<_>>());
    assert!(ok, "{log}");

    let mut child = Command::new(env!("CARGO_BIN_EXE_lunar"))
        .args(args("killed"))
        .current_dir(&dir)
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let record = dir.join("killed/experiment.json");
    let evaluated = || {
        std::fs::read(&record)
            .ok()
            .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
            .is_some_and(|v| v["runs"].as_array().unwrap().iter().any(|r| !r["evaluations"].as_array().unwrap().is_empty()))
    };
    let started = std::time::Instant::now();
    while !evaluated() && child.try_wait().unwrap().is_none() && started.elapsed().as_secs() < 120 {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let at_kill: serde_json::Value = serde_json::from_slice(&std::fs::read(&record).unwrap()).unwrap();
    assert!(at_kill["summary"].is_null(), "the kill came after the experiment had finished: nothing was tested");

    let (ok, log) = lunar(&dir, &args("killed").iter().map(String::as_str).collect::<Vec<_>>());
    assert!(ok, "{log}");
    assert_same_experiment(&dir.join("straight"), &dir.join("killed"), &[1, 2]);
}

#[test]
fn the_curve_is_the_median_and_quartiles_of_the_runs_kth_evaluations() {
    // Four runs evaluated a chunk apart from the schedule; the last point only two runs reached.
    let runs = [
        run_of(1, &[(1000, 10.0), (2010, 100.0), (3000, 150.0)]),
        run_of(2, &[(1010, 20.0), (2000, 110.0)]),
        run_of(3, &[(1020, 30.0), (2020, 130.0), (3020, 250.0)]),
        run_of(4, &[(1030, 40.0), (2030, 120.0)]),
    ];
    let curve = experiment::curve(&runs).unwrap();
    assert_eq!(curve.len(), 3);
    // Linear interpolation between order statistics (NumPy's default): [10, 20, 30, 40] has its
    // quartiles at 17.5 and 32.5; the steps' median is (1010 + 1020) / 2.
    let first = &curve[0];
    assert_eq!((first.at, first.runs, first.median, first.q25, first.q75), (1015.0, 4, 25.0, 17.5, 32.5));
    assert_eq!((curve[1].median, curve[1].q25, curve[1].q75), (115.0, 107.5, 122.5));
    assert_eq!((curve[2].at, curve[2].runs, curve[2].median, curve[2].q25, curve[2].q75), (3010.0, 2, 200.0, 175.0, 225.0));
    assert!(experiment::curve(&[]).unwrap().is_empty());
}

/// A run on reshaped rewards is scored on Gymnasium's return: its record's evaluation equals the
/// standard return of the same greedy episodes, not the reshaped one the agent trains on.
#[test]
fn a_reshaped_experiment_is_scored_on_gymnasiums_return() {
    let dir = scratch("reshaped");
    let mut p = plan("dqn", DQN, 600, 600, &[1]);
    p.env.reward_weights = env::RewardWeights { main_engine: 0.0, side_engine: 0.0, ..env::RewardWeights::default() };
    let record = run(&p, &dir, 1, None).unwrap();
    let final_eval = record.runs[0].evaluations.last().unwrap().clone();
    let state = std::fs::read(state_path(&dir, 1)).unwrap();
    let mut agent = lunar_lab::agents::load_agent(&state, None).unwrap();
    let stats = agent.evaluate(&lunar_lab::eval::seeds(1_000_000, 2), true).unwrap();
    let standard = stats.standard.expect("a reshaped env reports the standard returns");
    // Fuel only costs, so without it the reshaped return is higher: the two can be told apart.
    assert!(stats.mean > standard.mean, "reshaped {} vs standard {}", stats.mean, standard.mean);
    assert_eq!(final_eval.mean, standard.mean);
    assert_eq!((final_eval.min, final_eval.max), (standard.min, standard.max));
    let _ = std::fs::remove_dir_all(&dir);
}

/// DAgger ends its last round with a fit, so the evaluation after that fit is of its final
/// weights, and only the next call learns that no round is left. The experiment must take that
/// evaluation as the run's last one and finish (it once looped for ever there).
#[test]
fn a_dagger_experiment_finishes_after_its_last_round() {
    let demos = lunar_lab::demos::record_heuristic(&env::Config::default(), &[0, 1]).unwrap().to_safetensors().unwrap();
    let config = r#"{"iterations": 1, "episodes_per_iteration": 1, "updates_per_iteration": 50, "hidden": [16]}"#;
    let mut plan = plan("dagger", config, 0, 50, &[1, 2]);
    plan.steps = None;
    plan.demos_digest = Some(experiment::digest(&demos));
    let dir = scratch("dagger_finishes");
    let options = Options { plan, out_dir: dir.clone(), threads: 2, demos: Some(demos), stop_after_evaluations: None };
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || tx.send(experiment::run(&options, &|_| {})).unwrap());
    let record = rx.recv_timeout(std::time::Duration::from_secs(300)).expect("the experiment did not finish within 300 s").unwrap();
    for run in &record.runs {
        assert!(run.done, "seed {} not done: {:?}", run.seed, run.evaluations.iter().map(|e| e.at).collect::<Vec<_>>());
        assert_eq!(run.evaluations.iter().map(|e| e.at).collect::<Vec<_>>(), [50, 100], "one evaluation per fitted round");
        assert_eq!(run.final_mean, run.evaluations.last().map(|e| e.mean));
    }
    assert!(record.summary.is_some());
    let _ = std::fs::remove_dir_all(&dir);
}

/// Rows run on their own join the committed report: a new name goes after its agent's rows, a
/// known one is replaced in place, each marked with where it ran; the rest stays as it was.
#[test]
fn rows_merged_into_a_report_join_it_in_place_and_say_where_they_ran() {
    use lunar_lab::learning_report::{self as report, Provenance, Report};
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/learning-benchmark.json")).unwrap();
    let mut base: Report = serde_json::from_str(&text).unwrap();
    // A row of the report's own run (no provenance of its own): the committed data has none once
    // every row has been re-run and merged, so the test makes one.
    let own = base.rows.iter().position(|r| r.name != "ppo").unwrap();
    base.rows[own].provenance = None;
    let own = base.rows[own].name.clone();
    let at = |r: &Report, name: &str| r.rows.iter().position(|x| x.name == name).unwrap_or_else(|| panic!("no row {name}"));
    let elsewhere = Provenance { commit: "abc1234".into(), machine: "8 cores".into(), date: "2026-12-24".into() };
    let mut added = Report { provenance: elsewhere.clone(), rows: Vec::new(), profiles: Vec::new(), ..base.clone() };
    let mut fresh = base.rows[at(&base, "ddqn")].clone();
    fresh.name = "ddqn_other".into();
    fresh.summary.median = 1234.0;
    let mut again = base.rows[at(&base, "ppo")].clone();
    again.summary.median = -1.0;
    for row in [fresh, again] {
        added.profiles.push(base.profiles[at(&base, if row.agent == "ppo" { "ppo" } else { "ddqn" })].clone());
        added.rows.push(row);
    }
    let merged = report::merge(base.clone(), added);
    assert_eq!(merged.rows.len(), base.rows.len() + 1);
    assert_eq!(merged.profiles.len(), merged.rows.len(), "one profile per row");
    let last_ddqn = base.rows.iter().rposition(|r| r.agent == "ddqn").unwrap();
    assert_eq!(at(&merged, "ddqn_other"), last_ddqn + 1, "a new row goes after its agent's rows");
    assert_eq!(at(&merged, "ppo"), at(&base, "ppo") + 1, "the replaced row keeps its place (shifted by the insert before it)");
    assert_eq!(merged.rows[at(&merged, "ppo")].summary.median, -1.0, "replaced");
    for row in &base.rows {
        if row.name != "ppo" {
            assert_eq!(&merged.rows[at(&merged, &row.name)], row, "{} is as it was", row.name);
        }
    }
    assert_eq!(merged.provenance, base.provenance, "the report's own run is still the one named first");
    assert_eq!(merged.rows[at(&merged, "ddqn_other")].provenance, Some(elsewhere));
    let line = report::source_line(&merged);
    assert!(line.contains("Row `ddqn_other`") && line.contains("Row `ppo`") && line.contains("abc1234"), "{line}");
    assert!(!line.contains(&format!("Row `{own}`")), "rows of the report's own run are not listed apart: {line}");
    // A merged report reads back as it was written.
    let back: Report = serde_json::from_str(&serde_json::to_string(&merged).unwrap()).unwrap();
    assert_eq!(back.rows, merged.rows);
}

/// The table's "work to 200" column: round medians as 80k or 3k updates, a median between two
/// runs' first steps at 200 (not round) to a tenth of a thousand, never as a bare count.
#[test]
fn the_table_writes_work_to_200_in_thousands() {
    use lunar_lab::learning_report::{self as report, Report};
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/learning-benchmark.json")).unwrap();
    let mut base: Report = serde_json::from_str(&text).unwrap();
    let at = |r: &Report, name: &str| r.rows.iter().position(|x| x.name == name).unwrap();
    let (ddqn, bc) = (at(&base, "ddqn"), at(&base, "bc"));
    base.rows.retain(|r| r.name == "ddqn" || r.name == "bc");
    let (ddqn, bc) = if ddqn < bc { (0, 1) } else { (1, 0) };
    let cases = [(ddqn, 120_777.0, "120.8k ("), (ddqn, 80_000.0, "80k ("), (bc, 3_000.0, "3k updates ("), (ddqn, 1_500_000.0, "1.5M (")];
    for (row, median, cell) in cases {
        let mut r = base.clone();
        r.rows[row].summary.to_200.median = Some(median);
        let table = report::markdown(&r);
        let line = table.lines().find(|l| l.starts_with(if row == bc { "| BC" } else { "| Double DQN" })).unwrap();
        assert!(line.contains(cell), "{median}: `{line}` has no `{cell}`");
    }
}
