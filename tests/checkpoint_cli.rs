//! `lunar train` survives interruption (docs/checkpoints.md): killed with SIGKILL after a
//! checkpoint, `--resume` without `--steps` finishes the run it was started as, with the same
//! weights, bit for bit, as the run left alone; SIGINT and SIGTERM save and exit 130 and 143 with
//! a line saying where; a kill in the middle of a write never leaves a damaged file; and a run
//! that could not save its result refuses to start.
#![cfg(not(target_arch = "wasm32"))]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use lunar_lab::agents::{self, read_checkpoint_header};

mod cli_support;
use cli_support::lunar;

/// Starts `lunar` with its output going to `dir/log` (a file, so a chatty run never blocks on a
/// full pipe while the test waits).
fn spawn(dir: &Path, args: &[&str]) -> Child {
    let log = std::fs::File::create(dir.join("log")).unwrap();
    let err = log.try_clone().unwrap();
    Command::new(env!("CARGO_BIN_EXE_lunar")).args(args).current_dir(dir).stdout(Stdio::from(log)).stderr(Stdio::from(err)).spawn().unwrap()
}

fn scratch(name: &str) -> PathBuf {
    cli_support::scratch("checkpoint-cli", name)
}

/// Work done (the run's unit) and the planned total held by a state file, if it is there.
fn work_in(file: &Path) -> Option<(u64, u64)> {
    let bytes = std::fs::read(file).ok()?;
    let agent = agents::resume(&bytes, None, None).ok()?;
    let p = agent.progress();
    Some((p.done, p.total))
}

/// Waits until `file` holds a checkpoint of at least `at` units of work; panics after a minute or
/// if the process ends first.
fn wait_for_checkpoint(child: &mut Child, file: &Path, at: u64) -> (u64, u64) {
    let started = Instant::now();
    loop {
        // Reading the header first is cheap; the full resume only once it has got far enough.
        let far_enough = std::fs::read(file).ok().and_then(|b| read_checkpoint_header(&b).ok()).is_some_and(|h| h.env_steps.max(h.updates) >= at);
        if far_enough && let Some(work) = work_in(file) {
            return work;
        }
        if let Some(status) = child.try_wait().unwrap() {
            panic!("the run ended ({status}) before a checkpoint of {at} units in {}", file.display());
        }
        assert!(started.elapsed() < Duration::from_secs(60), "no checkpoint of {at} units in {}", file.display());
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn signal(child: &Child, name: &str) {
    let ok = Command::new("kill").args([&format!("-{name}"), &child.id().to_string()]).status().unwrap().success();
    assert!(ok, "kill -{name} failed");
}

/// The weights of a file (what `save` writes: the networks and their header).
fn weights(file: &Path) -> Vec<u8> {
    agents::load_agent(&std::fs::read(file).unwrap(), None).unwrap().save().unwrap()
}

/// A run started with `run` and `--checkpoint-every every`, killed with SIGKILL once its
/// checkpoint holds `kill_at` units and resumed without `--steps`, against the same run left
/// alone (without checkpoints): the same weights and training state. `resume` are the resumed
/// run's options beside `--resume` (the session's, which the state file does not hold). Returns
/// the outputs of the run left alone and of the resumed run.
fn killed_and_resumed_equals_left_alone(dir: &Path, run: &[&str], every: &str, kill_at: u64, resume: &[&str]) -> (String, String) {
    let (ok, straight_log) = lunar(dir, &[run, &["--out", "straight.safetensors"]].concat());
    assert!(ok, "{straight_log}");

    let mut child = spawn(dir, &[run, &["--checkpoint-every", every, "--out", "a.safetensors"]].concat());
    let (done, total) = wait_for_checkpoint(&mut child, &dir.join("a.safetensors"), kill_at);
    child.kill().unwrap();
    child.wait().unwrap();
    let (done_after_kill, _) = work_in(&dir.join("a.safetensors")).expect("the checkpoint loads after the kill");
    assert!(done_after_kill < total, "killed after the run had finished ({done_after_kill}/{total}): give it a longer budget");
    assert!(done_after_kill >= done);

    let (ok, log) = lunar(dir, &[&["train", "--resume", "a.safetensors", "--out", "b.safetensors"], resume].concat());
    assert!(ok, "{log}");
    let resumed = log.lines().find(|l| l.starts_with("resumed `a.safetensors` at")).unwrap_or_else(|| panic!("{log}"));
    assert!(resumed.contains(&format!(" {done_after_kill} ")), "resumed at {done_after_kill}: {resumed}");
    assert!(!log.contains("re-laid"), "no --steps: the run's own total, nothing re-laid: {log}");
    assert_eq!(work_in(&dir.join("b.safetensors")), work_in(&dir.join("straight.safetensors")));
    assert!(weights(&dir.join("b.safetensors")) == weights(&dir.join("straight.safetensors")), "resumed at {done_after_kill}/{total}: the weights differ");
    // The whole training state too (buffers, optimiser moments, RNG states, counters).
    assert!(
        std::fs::read(dir.join("b.safetensors")).unwrap() == std::fs::read(dir.join("straight.safetensors")).unwrap(),
        "resumed at {done_after_kill}/{total}: the state files differ"
    );
    (straight_log, log)
}

const DQN: &str = r#"{"hidden": [32], "batch_size": 32, "buffer_size": 4000, "learning_starts": 200, "target_update_interval": 250}"#;

#[test]
fn double_dqn_killed_after_a_checkpoint_finishes_its_run_exactly() {
    let dir = scratch("ddqn");
    std::fs::write(dir.join("c.json"), DQN).unwrap();
    let run = ["train", "--agent", "ddqn", "--config", "c.json", "--steps", "12000", "--seed", "3", "--report-every", "1000", "--eval-every", "2000", "--eval-episodes", "2"];
    let (straight, resumed) = killed_and_resumed_equals_left_alone(&dir, &run, "1000", 3000, &run[9..]);
    // The resumed run evaluates where the run left alone does, on the multiples of 2000, with
    // the same figures (the line's text after its label, which holds the seconds).
    let evals = |log: &str| -> Vec<(u64, String)> {
        log.lines()
            .filter_map(|l| Some((l.strip_prefix("eval at ")?.split(' ').next()?.parse().ok()?, l.split_once(": ")?.1.to_string())))
            .collect()
    };
    let (straight, resumed) = (evals(&straight), evals(&resumed));
    assert_eq!(straight.iter().map(|e| e.0).collect::<Vec<_>>(), (1..=6).map(|k| 2000 * k).collect::<Vec<u64>>());
    assert!(!resumed.is_empty() && resumed.last().unwrap().0 == 12000, "{resumed:?}");
    assert_eq!(resumed[..], straight[straight.len() - resumed.len()..], "the resumed run's evaluations");
}

#[test]
fn ppo_killed_after_a_checkpoint_finishes_its_run_exactly() {
    let dir = scratch("ppo");
    std::fs::write(dir.join("c.json"), r#"{"n_envs": 4, "n_steps": 64, "batch_size": 64, "n_epochs": 2, "hidden": [16], "anneal_lr": true}"#).unwrap();
    // Checkpoints every 100 env steps fall inside rollouts of 256: the partial rollout is saved.
    let run = ["train", "--agent", "ppo", "--config", "c.json", "--steps", "8000", "--seed", "5"];
    killed_and_resumed_equals_left_alone(&dir, &run, "100", 1500, &[]);
}

#[test]
fn bc_killed_after_a_checkpoint_finishes_its_run_exactly() {
    let dir = scratch("bc");
    let (ok, log) = lunar(&dir, &["demos", "record", "--expert", "heuristic", "--episodes", "6", "--out", "d.safetensors"]);
    assert!(ok, "{log}");
    // Patience past the epoch limit: the run's length is max_epochs, not the validation loss.
    std::fs::write(dir.join("c.json"), r#"{"hidden": [64, 64], "batch_size": 32, "max_epochs": 300, "patience": 1000}"#).unwrap();
    let run = ["train", "--agent", "bc", "--demos", "d.safetensors", "--config", "c.json"];
    killed_and_resumed_equals_left_alone(&dir, &run, "500", 2000, &[]);
}

#[test]
fn sigint_and_sigterm_save_and_exit_130_and_143_and_the_run_goes_on_exactly() {
    let dir = scratch("signals");
    std::fs::write(dir.join("c.json"), DQN).unwrap();
    let run = ["train", "--agent", "ddqn", "--config", "c.json", "--steps", "12000", "--seed", "4", "--report-every", "500"];
    let (ok, log) = lunar(&dir, &[&run[..], &["--out", "straight.safetensors"]].concat());
    assert!(ok, "{log}");
    // Interrupted twice: SIGINT in the first process, SIGTERM in the resumed one, then finished.
    let mut from: Vec<String> = run.iter().map(|a| a.to_string()).collect();
    for (round, (name, code)) in [("INT", 130), ("TERM", 143)].into_iter().enumerate() {
        let out = format!("{round}.safetensors");
        let args: Vec<&str> = from.iter().map(String::as_str).chain(["--checkpoint-every", "1000", "--out", &out]).collect();
        let mut child = spawn(&dir, &args);
        let (done, _) = wait_for_checkpoint(&mut child, &dir.join(&out), 2000 + 3000 * round as u64);
        signal(&child, name);
        let status = child.wait().unwrap();
        let stdout = std::fs::read_to_string(dir.join("log")).unwrap();
        assert_eq!(status.code(), Some(code), "SIG{name}: {stdout}");
        let line = stdout.lines().find(|l| l.starts_with(&format!("interrupted by SIG{name}"))).unwrap_or_else(|| panic!("no line: {stdout}"));
        assert!(line.contains(&format!("saved to {out}")), "{line}");
        let (saved, total) = work_in(&dir.join(&out)).expect("the signal's checkpoint loads");
        assert!(saved >= done && saved < total, "{saved}/{total}");
        assert!(line.contains(&format!("at {saved}/{total}")), "{line}");
        from = ["train", "--resume", &out, "--report-every", "500"].map(String::from).to_vec();
    }
    let args: Vec<&str> = from.iter().map(String::as_str).chain(["--out", "end.safetensors"]).collect();
    let (ok, log) = lunar(&dir, &args);
    assert!(ok, "{log}");
    assert!(std::fs::read(dir.join("end.safetensors")).unwrap() == std::fs::read(dir.join("straight.safetensors")).unwrap(), "the state files differ");
}

#[test]
fn a_kill_in_the_middle_of_a_write_leaves_the_old_checkpoint_or_the_new_one_never_a_damaged_one() {
    let dir = scratch("kill-loop");
    // A replay buffer of up to 20k transitions makes each write a few MB, so many kills land
    // inside one; a checkpoint every 100 steps keeps the run writing most of the time.
    std::fs::write(dir.join("c.json"), r#"{"hidden": [16], "batch_size": 16, "buffer_size": 20000, "learning_starts": 100, "train_freq": 16}"#).unwrap();
    let mut last = 0;
    let mut delays_ms = [150u64, 230, 310, 170, 270, 350, 190, 290, 210, 330, 250, 370].into_iter();
    let (mut checked, mut mid_write) = (0, 0);
    for round in 0.. {
        let first = round == 0 || !dir.join("a.safetensors").exists();
        let args: Vec<&str> = if first {
            vec!["train", "--agent", "dqn", "--config", "c.json", "--steps", "60000", "--checkpoint-every", "100", "--out", "a.safetensors"]
        } else {
            vec!["train", "--resume", "a.safetensors", "--checkpoint-every", "100", "--out", "a.safetensors"]
        };
        // Left by the last kill, if it fell in a write; counted afresh for this one.
        let _ = std::fs::remove_file(dir.join("a.safetensors.partial"));
        let mut child = spawn(&dir, &args);
        let Some(delay) = delays_ms.next() else {
            child.kill().unwrap();
            child.wait().unwrap();
            break;
        };
        std::thread::sleep(Duration::from_millis(delay));
        child.kill().unwrap();
        child.wait().unwrap();
        // The partial file is there from the start of a write to its rename.
        mid_write += usize::from(dir.join("a.safetensors.partial").exists());
        if !dir.join("a.safetensors").exists() {
            continue;
        }
        let (done, total) = work_in(&dir.join("a.safetensors")).unwrap_or_else(|| panic!("round {round}: the checkpoint does not resume"));
        assert!(done >= last && done < total, "round {round}: {done}/{total} after {last}");
        last = done;
        checked += 1;
    }
    println!("{checked} kills left a checkpoint, {mid_write} of them in the middle of a write; the last at {last} steps");
    assert!(checked >= 8 && last > 0, "only {checked} kills left a checkpoint ({last} steps)");
}

#[test]
fn a_run_that_could_not_save_refuses_to_start() {
    let dir = scratch("bad");
    std::fs::write(dir.join("c.json"), DQN).unwrap();
    let base = ["train", "--agent", "dqn", "--config", "c.json", "--steps", "400"];
    let (ok, log) = lunar(&dir, &[&base[..], &["--checkpoint-every", "0", "--out", "a.safetensors"]].concat());
    assert!(!ok && log.contains("--checkpoint-every must be at least 1"), "{log}");
    let (ok, log) = lunar(&dir, &[&base[..], &["--out", "missing/a.safetensors"]].concat());
    assert!(!ok && log.contains("the folder `missing` does not exist"), "{log}");
    assert!(!log.contains("steps/s"), "it trained first: {log}");
    let (ok, log) = lunar(&dir, &[&base[..], &["--checkpoint", "missing/c.safetensors", "--out", "a.safetensors"]].concat());
    assert!(!ok && log.contains("--checkpoint `missing/c.safetensors`: the folder `missing` does not exist"), "{log}");
    assert!(!dir.join("a.safetensors").exists());

    std::fs::create_dir(dir.join("ro")).unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(dir.join("ro"), std::fs::Permissions::from_mode(0o555)).unwrap();
    if std::fs::write(dir.join("ro/probe"), b"").is_ok() {
        // The superuser writes into read-only folders: nothing to refuse here.
        println!("skipped the read-only folder: this user can write into it");
    } else {
        let (ok, log) = lunar(&dir, &[&base[..], &["--out", "ro/a.safetensors"]].concat());
        assert!(!ok && log.contains("cannot write in the folder `ro`"), "{log}");
        assert!(!log.contains("steps/s"), "it trained first: {log}");
    }
    std::fs::set_permissions(dir.join("ro"), std::fs::Permissions::from_mode(0o755)).unwrap();

    // Extending a finished run says what it does to the schedules.
    let (ok, log) = lunar(&dir, &[&base[..], &["--out", "a.safetensors"]].concat());
    assert!(ok, "{log}");
    let (ok, log) = lunar(&dir, &["train", "--resume", "a.safetensors", "--steps", "800", "--out", "b.safetensors"]);
    assert!(ok && log.contains("total changes from 400 to 800 env steps") && log.contains("differs from a straight 800-step run"), "{log}");
}

/// `--check-args` (what the documentation tests parse commands with) refuses what the command
/// itself would refuse before training: an unknown agent, a preset the agent does not have, a
/// checkpoint interval of 0; and it lets a valid command through without running it.
#[test]
fn check_args_refuses_what_the_command_would_refuse() {
    let dir = cli_support::scratch("checkpoint_cli", "check_args");
    for (args, expected) in [
        (&["train", "--agent", "nosuch", "--out", "a.safetensors"][..], "unknown agent `nosuch`"),
        (&["train", "--agent", "ppo", "--preset", "fastest", "--out", "a.safetensors"][..], "has no preset `fastest` (known: rl-zoo, fast)"),
        (&["train", "--agent", "ddqn", "--checkpoint-every", "0", "--out", "a.safetensors"][..], "--checkpoint-every must be at least 1"),
        (&["experiment", "--agent", "bc", "--preset", "fast", "--seeds", "1..2", "--eval-every", "10", "--out-dir", "e"][..], "`bc` has no presets"),
    ] {
        let (ok, out) = lunar(&dir, &[args, &["--check-args"]].concat());
        assert!(!ok && out.contains(expected), "lunar {}: {out}", args.join(" "));
    }
    let (ok, out) = lunar(&dir, &["train", "--agent", "ppo", "--preset", "fast", "--out", "a.safetensors", "--check-args"]);
    assert!(ok && out.contains("nothing was run"), "{out}");
    assert!(!dir.join("a.safetensors").exists(), "--check-args trained nothing");
}
