//! The committed pretrained files (`pretrained/*.safetensors`, made by `lunar pretrain`): each one
//! loads, natively and in wasm, and its greedy policy still scores what its header records, so a
//! stale file (the agent code changed under it) or a broken one fails here.
//!
//! The files are embedded with `include_bytes!`, so a missing file is a compile error of this test,
//! never a skip.
//!
//! The check: the first [`CHECK_EPISODES`] seeds of the file's recorded evaluation are played again,
//! and their mean return is compared with the recorded mean *of those same episodes* (the header
//! keeps every episode's return), which removes the luck of drawing 20 of 100 seeds. The mean must
//! reach 90% of the recorded one; for a recorded mean below the solved score of 200 (and so for a
//! negative one, where 90% would ask for more than was recorded) the allowed drop is instead a fixed
//! 20 points, 10% of the solved score. For GCSL the landing-goal success rate must also reach 90%
//! of the recorded rate on the same seeds.

use lunar_lab::eval::SOLVED_RETURN;
use lunar_lab::pretrain::{self, Bar, PLANS};
use wasm_bindgen_test::wasm_bindgen_test;

/// Episodes replayed per file: 6 files of 20 greedy episodes stay well under a minute in wasm.
const CHECK_EPISODES: usize = 20;

/// Every file the page offers (`www/train.js`, `PRETRAINED`), and continuous PPO, with the agent
/// each must hold.
const FILES: [(&str, &str, &[u8]); 6] = [
    ("ppo", "ppo", include_bytes!("../pretrained/ppo.safetensors")),
    ("dqn", "ddqn", include_bytes!("../pretrained/dqn.safetensors")),
    ("bc", "bc", include_bytes!("../pretrained/bc.safetensors")),
    ("gail", "gail", include_bytes!("../pretrained/gail.safetensors")),
    ("gcsl", "gcsl", include_bytes!("../pretrained/gcsl.safetensors")),
    ("ppo_continuous", "ppo", include_bytes!("../pretrained/ppo_continuous.safetensors")),
];

/// The lowest acceptable mean for a recorded mean (see the module docs).
fn return_floor(recorded: f32) -> f32 {
    if recorded >= SOLVED_RETURN { 0.9 * recorded } else { recorded - 0.1 * SOLVED_RETURN }
}

fn mean(values: impl Iterator<Item = f32>) -> f32 {
    let (sum, n) = values.fold((0.0f64, 0usize), |(s, n), v| (s + v as f64, n + 1));
    (sum / n.max(1) as f64) as f32
}

fn check_file(file: &str) {
    let (_, agent, bytes) = FILES.iter().find(|(f, _, _)| *f == file).expect("a listed file");
    let info = pretrain::read_info(bytes).unwrap_or_else(|e| panic!("{file}: header: {e}"));
    assert_eq!(info.header.agent, *agent, "{file}: holds the wrong agent");

    let recorded = &info.evaluation;
    assert_eq!(recorded.returns.len(), recorded.episodes, "{file}: one recorded return per episode");
    assert!(recorded.episodes >= CHECK_EPISODES, "{file}: only {} recorded episodes", recorded.episodes);
    let recorded_mean_all = mean(recorded.returns.iter().copied());
    assert!((recorded_mean_all - recorded.mean).abs() < 1e-2, "{file}: recorded mean disagrees with its returns");

    let measured = pretrain::evaluate_bytes(bytes, recorded.first_seed, CHECK_EPISODES)
        .unwrap_or_else(|e| panic!("{file}: evaluation: {e}"));
    let reference = mean(recorded.returns[..CHECK_EPISODES].iter().copied());
    let floor = return_floor(reference);
    eprintln!(
        "{file}: mean {:.1} over seeds {}..+{CHECK_EPISODES} (recorded {reference:.1} on them, {:.1} over {}; floor {floor:.1})",
        measured.mean, recorded.first_seed, recorded.mean, recorded.episodes
    );
    assert!(
        measured.mean >= floor,
        "{file}: mean {:.1} over {CHECK_EPISODES} episodes is below {floor:.1} (recorded {reference:.1} on the same seeds): \
         the file is stale or broken; regenerate it with `lunar pretrain --only {file}`",
        measured.mean
    );

    if let Some(Bar::LandingSuccess(_)) = pretrain::plan(file).map(|p| p.bar) {
        let recorded_successes = recorded.successes.as_ref().unwrap_or_else(|| panic!("{file}: no recorded successes"));
        let reference = mean(recorded_successes[..CHECK_EPISODES].iter().map(|&s| s as u8 as f32));
        let rate = measured.landing_success.expect("GCSL's evaluation has a success rate");
        eprintln!("{file}: landing-goal success {:.0}% (recorded {:.0}% on the same seeds)", 100.0 * rate, 100.0 * reference);
        assert!(
            rate >= 0.9 * reference,
            "{file}: landing-goal success {:.0}% is below 90% of the recorded {:.0}%",
            100.0 * rate,
            100.0 * reference
        );
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn every_planned_agent_has_a_checked_file() {
    for plan in &PLANS {
        assert!(FILES.iter().any(|(f, a, _)| *f == plan.file && *a == plan.agent), "{} is not checked here", plan.file);
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn pretrained_ppo_scores_as_recorded() {
    check_file("ppo");
}

#[wasm_bindgen_test(unsupported = test)]
fn pretrained_dqn_scores_as_recorded() {
    check_file("dqn");
}

#[wasm_bindgen_test(unsupported = test)]
fn pretrained_bc_scores_as_recorded() {
    check_file("bc");
}

#[wasm_bindgen_test(unsupported = test)]
fn pretrained_gail_scores_as_recorded() {
    check_file("gail");
}

#[wasm_bindgen_test(unsupported = test)]
fn pretrained_gcsl_scores_as_recorded() {
    check_file("gcsl");
}

#[wasm_bindgen_test(unsupported = test)]
fn pretrained_ppo_continuous_scores_as_recorded() {
    check_file("ppo_continuous");
}

/// A file added to pretrained/ must be added to [`FILES`] too, or it would go unchecked.
#[cfg(not(target_arch = "wasm32"))]
#[test]
fn no_file_in_pretrained_goes_unchecked() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("pretrained");
    for entry in std::fs::read_dir(&dir).expect("pretrained/ exists") {
        let name = entry.unwrap().file_name().into_string().unwrap();
        if let Some(stem) = name.strip_suffix(".safetensors") {
            assert!(FILES.iter().any(|(f, _, _)| *f == stem), "pretrained/{name} is not checked by this test");
        }
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn the_tolerance_rule_handles_negative_and_small_means() {
    assert_eq!(return_floor(250.0), 225.0);
    assert_eq!(return_floor(100.0), 80.0);
    // 90% of a negative mean would demand an improvement; the drop allowed stays 20 points.
    assert_eq!(return_floor(-150.0), -170.0);
}

/// `lunar eval` flies every pretrained file, BC and GAIL included: their checkpoints hold no
/// demonstrations, and the CLI once refused them for that.
#[cfg(not(target_arch = "wasm32"))]
#[test]
fn the_cli_evaluates_every_pretrained_file() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    for (file, agent, _) in FILES {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_lunar"))
            .args(["eval", "--episodes", "2", "--agent", agent, "--weights"])
            .arg(root.join("pretrained").join(format!("{file}.safetensors")))
            .output()
            .expect("the lunar binary runs");
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "lunar eval {file}: {}{}", stdout, String::from_utf8_lossy(&out.stderr));
        assert!(stdout.contains(&format!("{agent} greedy: 2 episodes")), "lunar eval {file} printed: {stdout}");
    }
}
