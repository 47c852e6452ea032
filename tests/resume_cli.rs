//! `lunar train --resume`: the file any `--out` wrote continues training; a file that cannot be
//! resumed is refused with a clear error and nothing is written.
#![cfg(not(target_arch = "wasm32"))]

use std::path::PathBuf;

use lunar_lab::agents::read_checkpoint_header;

mod cli_support;
use cli_support::lunar;

fn scratch(name: &str) -> PathBuf {
    let dir = cli_support::scratch("resume-cli", name);
    std::fs::write(dir.join("c.json"), r#"{"hidden": [32], "batch_size": 32, "buffer_size": 2000, "learning_starts": 200}"#).unwrap();
    dir
}

#[test]
fn a_train_out_file_resumes_to_the_new_total() {
    let dir = scratch("ok");
    let (ok, log) = lunar(&dir, &["train", "--agent", "dqn", "--config", "c.json", "--steps", "1500", "--report-every", "500", "--out", "a.safetensors"]);
    assert!(ok, "{log}");
    let (ok, log) = lunar(&dir, &["train", "--resume", "a.safetensors", "--steps", "3000", "--report-every", "500", "--out", "b.safetensors"]);
    assert!(ok, "{log}");
    assert!(log.contains("resumed `a.safetensors` at 1500 env steps"), "{log}");
    assert!(log.contains("steps     2000/3000"), "training went on from 1500: {log}");
    let header = read_checkpoint_header(&std::fs::read(dir.join("b.safetensors")).unwrap()).unwrap();
    assert_eq!((header.agent.as_str(), header.env_steps), ("dqn", 3000));
    // The state file flies and evaluates like weights.
    let (ok, log) = lunar(&dir, &["eval", "--weights", "b.safetensors", "--episodes", "2"]);
    assert!(ok && log.contains("dqn greedy: 2 episodes"), "{log}");
}

#[test]
fn files_that_cannot_be_resumed_are_refused_and_nothing_is_written() {
    let dir = scratch("bad");
    let (ok, log) = lunar(&dir, &["train", "--agent", "dqn", "--config", "c.json", "--steps", "600", "--out", "a.safetensors"]);
    assert!(ok, "{log}");
    let state = std::fs::read(dir.join("a.safetensors")).unwrap();
    // A weights-only file: what `save` writes (pretrained files, the page's weight downloads).
    let agent = lunar_lab::agents::load_agent(&state, None).unwrap();
    std::fs::write(dir.join("weights.safetensors"), agent.save().unwrap()).unwrap();
    std::fs::write(dir.join("truncated.safetensors"), &state[..state.len() / 2]).unwrap();
    let mut edited = state.clone();
    let at = edited.len() - 7;
    edited[at] ^= 1;
    std::fs::write(dir.join("edited.safetensors"), &edited).unwrap();

    let cases: [(&[&str], &str); 6] = [
        (&["--resume", "weights.safetensors"], "weights only"),
        (&["--resume", "a.safetensors", "--agent", "ppo"], "holds a `dqn` run, not `ppo`"),
        (&["--resume", "a.safetensors", "--continuous"], "discrete lander"),
        (&["--resume", "truncated.safetensors"], "not a readable safetensors"),
        (&["--resume", "edited.safetensors"], "digest"),
        (&["--resume", "a.safetensors", "--steps", "100"], "less than the 600 env steps"),
    ];
    for (args, expected) in cases {
        let mut all = vec!["train"];
        all.extend_from_slice(args);
        all.extend_from_slice(&["--out", "x.safetensors"]);
        let (ok, log) = lunar(&dir, &all);
        assert!(!ok && log.contains(expected), "{args:?}: expected an error with `{expected}`, got: {log}");
        assert!(!dir.join("x.safetensors").exists(), "{args:?} wrote its --out");
    }
    // Refused onto an existing --out: it is left as it was.
    let (ok, _) = lunar(&dir, &["train", "--resume", "edited.safetensors", "--out", "a.safetensors"]);
    assert!(!ok);
    assert_eq!(std::fs::read(dir.join("a.safetensors")).unwrap(), state);
}

#[test]
fn dagger_trains_in_the_session_evaluated_after_every_round_and_its_file_resumes() {
    let dir = scratch("dagger");
    std::fs::write(dir.join("d.json"), r#"{"updates_per_iteration": 100, "episodes_per_iteration": 2, "hidden": [16]}"#).unwrap();
    let (ok, log) = lunar(
        &dir,
        &["train", "--agent", "dagger", "--expert", "heuristic", "--expert-episodes", "2", "--iterations", "2", "--config", "d.json", "--eval-episodes", "3", "--out", "d.safetensors"],
    );
    assert!(ok, "{log}");
    assert!(log.contains("starting from 2 flights"), "{log}");
    for round in 0..=2 {
        assert!(log.contains(&format!("round  {round} (")), "no evaluation after round {round}: {log}");
    }
    assert!(!log.contains("round  3 ("), "{log}");
    let header = read_checkpoint_header(&std::fs::read(dir.join("d.safetensors")).unwrap()).unwrap();
    assert_eq!((header.agent.as_str(), header.updates), ("dagger", 300));
    let (ok, log) = lunar(&dir, &["train", "--resume", "d.safetensors", "--out", "e.safetensors"]);
    assert!(ok && log.contains("resumed `d.safetensors` at"), "{log}");
    // DAgger's own options belong to a new DAgger run.
    let (ok, log) = lunar(&dir, &["train", "--agent", "ppo", "--iterations", "3", "--out", "x.safetensors"]);
    assert!(!ok && log.contains("configure a new `--agent dagger` run") && !dir.join("x.safetensors").exists(), "{log}");
}
