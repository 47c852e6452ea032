//! The reward in its terms (`Step::terms`) and the reward-shaping weights (`Config::reward_weights`):
//! the terms sum to Gymnasium's reward and mean what their names say, the standard weights leave
//! the reward and the serialised config exactly as before, reshaped weights reshape the reward and
//! evaluation reports the standard return beside it, and bad weights are errors. Natively and in
//! wasm32 (`wasm-pack test --node -- --test reward_terms`); the CLI's `--reward-weights` natively.

use lunar_lab::env::{
    Action, Config, EnvError, LunarLander, Obs, Outcome, REWARD_TERMS, RewardTerms, RewardWeights, Step,
    heuristic, random_action,
};
use lunar_lab::eval;
use lunar_lab::rng::Rng;
use wasm_bindgen_test::wasm_bindgen_test;

const SEEDS: u64 = 100;

/// The steps of one episode of seed `seed`: the heuristic on even seeds, uniform random actions
/// (which crash) on odd ones.
fn episode(env: &mut LunarLander, seed: u64) -> Vec<(Obs, Action, Step)> {
    let continuous = env.config().continuous;
    let mut rng = Rng::new(seed);
    let mut obs = env.reset(seed);
    let mut out = Vec::new();
    loop {
        let action = if seed % 2 == 0 { heuristic(&obs, continuous) } else { random_action(&mut rng, continuous) };
        let step = env.step(action);
        out.push((obs, action, step));
        obs = step.obs;
        if step.terminated || step.truncated {
            return out;
        }
    }
}

fn distance(o: &Obs) -> f64 {
    ((o[0] as f64).powi(2) + (o[1] as f64).powi(2)).sqrt()
}

fn speed(o: &Obs) -> f64 {
    ((o[2] as f64).powi(2) + (o[3] as f64).powi(2)).sqrt()
}

/// The sum of the terms equals the f32 reward up to the reward's own rounding to f32 (half an
/// f32 ulp, 6e-8 relative) plus f64 rounding (1e-13): the env computes the reward with
/// Gymnasium's formula (difference of the potentials) and the terms as differences of the
/// potential's parts, which are the same sum in another order. 1e-6 relative leaves room for both
/// and would catch any term that is wrong by more than rounding.
fn close(sum: f64, reward: f32) -> bool {
    (sum - reward as f64).abs() <= 1e-6 * (reward as f64).abs().max(1.0)
}

#[wasm_bindgen_test(unsupported = test)]
fn terms_sum_to_the_reward_and_mean_what_they_say() {
    let mut outcomes = [0usize; 2];
    for continuous in [false, true] {
        let mut env = LunarLander::new(Config { continuous, ..Config::default() }).unwrap();
        for seed in 0..SEEDS {
            for (t, (before, action, step)) in episode(&mut env, seed).iter().enumerate() {
                let terms = step.terms;
                assert_eq!(step.reward.to_bits(), step.standard_reward.to_bits(), "standard weights: the reward is Gymnasium's");
                assert!(close(terms.sum(), step.standard_reward), "seed {seed} step {t}: terms {terms:?} sum to {}, reward {}", terms.sum(), step.reward);
                match step.outcome {
                    Some(Outcome::Landed) => {
                        assert_eq!(terms, RewardTerms { rest: 100.0, ..RewardTerms::default() });
                        assert_eq!(step.reward, 100.0);
                        outcomes[0] += 1;
                    }
                    Some(Outcome::Crashed | Outcome::OutOfBounds) => {
                        assert_eq!(terms, RewardTerms { crash: -100.0, ..RewardTerms::default() });
                        assert_eq!(step.reward, -100.0);
                        outcomes[1] += 1;
                    }
                    _ => {
                        assert_eq!((terms.crash, terms.rest), (0.0, 0.0));
                        let after = &step.obs;
                        // Each shaping term is its part of the potential's change, read off the
                        // observations (rounded to f32, hence the tolerance).
                        assert!((terms.distance - -100.0 * (distance(after) - distance(before))).abs() < 1e-4, "distance {terms:?}");
                        assert!((terms.speed - -100.0 * (speed(after) - speed(before))).abs() < 1e-4, "speed {terms:?}");
                        let angle = -100.0 * ((after[4] as f64).abs() - (before[4] as f64).abs());
                        assert!((terms.angle - angle).abs() < 1e-4, "angle {terms:?}");
                        let legs = 10.0 * ((after[6] + after[7]) as f64 - (before[6] + before[7]) as f64);
                        assert_eq!(terms.legs, legs);
                        let (main, side) = fuel(*action);
                        assert!((terms.main_engine + 0.30 * main).abs() < 1e-12 && (terms.side_engine + 0.03 * side).abs() < 1e-12, "{action:?} {terms:?}");
                        assert!(terms.main_engine <= 0.0 && terms.side_engine <= 0.0);
                    }
                }
            }
        }
    }
    assert!(outcomes[0] >= 50 && outcomes[1] >= 50, "landings and crashes both covered: {outcomes:?}");
}

/// Main and side throttle of an action, from the spec (§5), independently of the env's code.
fn fuel(action: Action) -> (f64, f64) {
    match action {
        Action::Discrete(2) => (1.0, 0.0),
        Action::Discrete(1 | 3) => (0.0, 1.0),
        Action::Discrete(_) => (0.0, 0.0),
        Action::Continuous([m, s]) => {
            let (m, s) = (m.clamp(-1.0, 1.0) as f64, s.clamp(-1.0, 1.0) as f64);
            (if m > 0.0 { (m + 1.0) * 0.5 } else { 0.0 }, if s.abs() > 0.5 { s.abs() } else { 0.0 })
        }
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn the_standard_weights_change_neither_the_reward_nor_the_saved_config() {
    // A config written before the weights existed loads with the standard weights...
    let old = r#"{"continuous":true,"gravity":-10.0,"enable_wind":false,"wind_power":15.0,"turbulence_power":1.5,"max_episode_steps":1000}"#;
    let config: Config = serde_json::from_str(old).unwrap();
    assert!(config.reward_weights.is_standard());
    // ...and one with the standard weights is written as before (checkpoints' metadata unchanged).
    assert_eq!(serde_json::to_string(&config).unwrap(), old);
    let reshaped = Config { reward_weights: RewardWeights { crash: 2.0, ..RewardWeights::STANDARD }, ..config.clone() };
    let back: Config = serde_json::from_str(&serde_json::to_string(&reshaped).unwrap()).unwrap();
    assert_eq!(back, reshaped);
    for (info, weight) in REWARD_TERMS.iter().zip(RewardWeights::STANDARD.to_array()) {
        assert_eq!(weight, 1.0, "{}", info.name);
    }
    assert!(Config::default().validate().is_ok());
}

fn heuristic_eval(config: &Config, seeds: &[u64]) -> eval::Stats {
    let continuous = config.continuous;
    eval::evaluate(&mut |obs: &Obs| Ok::<_, EnvError>(heuristic(obs, continuous)), config, seeds).unwrap()
}

#[wasm_bindgen_test(unsupported = test)]
fn reshaped_weights_reshape_the_reward_and_evaluation_reports_both_returns() {
    let seeds = eval::seeds(0, 10);
    let standard = heuristic_eval(&Config::default(), &seeds);
    assert_eq!(standard.standard, None, "the standard reward has one return only");

    let no_fuel = Config { reward_weights: RewardWeights { main_engine: 0.0, side_engine: 0.0, ..RewardWeights::STANDARD }, ..Config::default() };
    let mut env = LunarLander::new(no_fuel.clone()).unwrap();
    let mut fuel_burnt = false;
    for seed in 0..10 {
        for (_, _, step) in episode(&mut env, seed) {
            let fuel = step.terms.main_engine + step.terms.side_engine;
            fuel_burnt |= fuel < 0.0;
            assert!(close(step.standard_reward as f64 - fuel, step.reward), "reshaped {} standard {} fuel {fuel}", step.reward, step.standard_reward);
        }
    }
    assert!(fuel_burnt);
    // The heuristic acts on observations only, so it flies the same flights: the standard return
    // reported beside the reshaped one is exactly the standard env's, and the reshaped one is higher.
    let reshaped = heuristic_eval(&no_fuel, &seeds);
    let beside = reshaped.standard.as_ref().expect("a reshaped env reports the standard return");
    assert_eq!(beside.returns, standard.returns);
    assert_eq!(beside.mean.to_bits(), standard.mean.to_bits());
    assert!(reshaped.mean > standard.mean + 5.0, "no fuel cost: {} vs {}", reshaped.mean, standard.mean);

    // The terminal terms are weighted too.
    let harsh = Config { reward_weights: RewardWeights { crash: 2.5, rest: 0.5, ..RewardWeights::STANDARD }, ..Config::default() };
    let mut env = LunarLander::new(harsh).unwrap();
    let mut ends = [false; 2];
    for seed in 0..10 {
        let last = episode(&mut env, seed).last().unwrap().2;
        let (end, expected) = match last.outcome {
            Some(Outcome::Landed) => (0, 50.0),
            Some(Outcome::Crashed | Outcome::OutOfBounds) => (1, -250.0),
            _ => continue,
        };
        assert_eq!((last.reward, last.standard_reward), (expected, if end == 0 { 100.0 } else { -100.0 }));
        ends[end] = true;
    }
    assert_eq!(ends, [true, true]);
}

#[wasm_bindgen_test(unsupported = test)]
fn bad_weights_are_errors_that_name_the_term() {
    for (i, info) in REWARD_TERMS.iter().enumerate() {
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 1.0e6, -101.0] {
            let mut w = RewardWeights::STANDARD.to_array();
            w[i] = bad;
            let weights = RewardWeights {
                distance: w[0],
                speed: w[1],
                angle: w[2],
                legs: w[3],
                main_engine: w[4],
                side_engine: w[5],
                crash: w[6],
                rest: w[7],
            };
            let config = Config { reward_weights: weights, ..Config::default() };
            let e = LunarLander::new(config).err().expect("bad weights are refused");
            assert!(e.to_string().contains(&format!("reward_weights.{}", info.name)), "{e}");
        }
    }
    assert!(RewardWeights::from_json(r#"{"main_engine": 0, "side_engine": 0.5}"#).is_ok());
    for bad in [r#"{"fuel": 0}"#, r#"{"crash": "a lot"}"#, r#"{"crash": 1e9}"#, "[1, 2]", "{"] {
        let e = RewardWeights::from_json(bad).err().unwrap_or_else(|| panic!("{bad} accepted"));
        assert!(!e.to_string().is_empty());
    }
    let unknown = RewardWeights::from_json(r#"{"fuel": 0}"#).unwrap_err().to_string();
    assert!(unknown.contains("fuel") && unknown.contains("main_engine"), "{unknown}");
    // In a whole config, too (as the page sends it).
    let text = r#"{"reward_weights": {"distance": 1e30}}"#;
    let config: Config = serde_json::from_str(text).unwrap();
    assert!(config.validate().is_err());
}

#[wasm_bindgen_test(unsupported = test)]
fn terms_are_plain_data_the_page_can_read() {
    let json = serde_json::to_value(RewardTerms { main_engine: -0.3, ..RewardTerms::default() }).unwrap();
    let names: Vec<&str> = REWARD_TERMS.iter().map(|t| t.name).collect();
    let keys: Vec<&str> = json.as_object().unwrap().keys().map(String::as_str).collect();
    let mut sorted = names.clone();
    sorted.sort_unstable();
    assert_eq!(keys, sorted, "every term is named in REWARD_TERMS");
    // An engine that did not fire costs +0, not -0.
    let mut env = LunarLander::new(Config::default()).unwrap();
    env.reset(1);
    let step = env.step(Action::Discrete(0));
    assert!(step.terms.main_engine.is_sign_positive() && step.terms.side_engine.is_sign_positive());
}

// ---- The CLI: `--reward-weights` --------------------------------------------------------------

#[cfg(not(target_arch = "wasm32"))]
mod cli_support;

#[cfg(not(target_arch = "wasm32"))]
mod cli {
    use super::cli_support::lunar;
    use std::path::PathBuf;

    use lunar_lab::agents::read_checkpoint_header;

    fn scratch(name: &str) -> PathBuf {
        let dir = super::cli_support::scratch("reward-weights", name);
        std::fs::write(dir.join("no_fuel.json"), r#"{"main_engine": 0, "side_engine": 0}"#).unwrap();
        std::fs::write(dir.join("c.json"), r#"{"hidden": [16], "batch_size": 32, "buffer_size": 2000, "learning_starts": 200}"#).unwrap();
        dir
    }

    fn mean_of(log: &str, prefix: &str) -> f32 {
        let line = log.lines().find(|l| l.contains(prefix)).unwrap_or_else(|| panic!("no `{prefix}` in {log}"));
        let after = &line[line.find(prefix).unwrap() + prefix.len()..];
        after.split_whitespace().next().unwrap().parse().unwrap()
    }

    #[test]
    fn a_run_without_fuel_cost_reports_both_returns() {
        let dir = scratch("run");
        let (ok, log) = lunar(&dir, &["train", "--agent", "dqn", "--config", "c.json", "--steps", "600", "--report-every", "600", "--reward-weights", "no_fuel.json", "--out", "a.safetensors"]);
        assert!(ok, "{log}");
        let header = read_checkpoint_header(&std::fs::read(dir.join("a.safetensors")).unwrap()).unwrap();
        assert_eq!((header.env.reward_weights.main_engine, header.env.reward_weights.side_engine, header.env.reward_weights.crash), (0.0, 0.0, 1.0));
        let (ok, log) = lunar(&dir, &["eval", "--weights", "a.safetensors", "--episodes", "3"]);
        assert!(ok && log.contains("standard (Gymnasium) return: mean"), "{log}");

        // A standard agent evaluated on the reshaped reward: its standard mean is the plain eval's.
        let ppo = concat!(env!("CARGO_MANIFEST_DIR"), "/pretrained/ppo.safetensors");
        let (ok, plain) = lunar(&dir, &["eval", "--weights", ppo, "--episodes", "5"]);
        assert!(ok && !plain.contains("standard (Gymnasium)"), "{plain}");
        let (ok, reshaped) = lunar(&dir, &["eval", "--weights", ppo, "--episodes", "5", "--reward-weights", "no_fuel.json"]);
        assert!(ok, "{reshaped}");
        assert_eq!(mean_of(&reshaped, "standard (Gymnasium) return: mean "), mean_of(&plain, "mean "));
        assert!(mean_of(&reshaped, "episodes  mean ") > mean_of(&plain, "episodes  mean "), "{reshaped}");
    }

    #[test]
    fn bad_weights_files_are_refused_with_the_reason() {
        let dir = scratch("bad");
        std::fs::write(dir.join("nan.json"), r#"{"crash": NaN}"#).unwrap();
        std::fs::write(dir.join("huge.json"), r#"{"rest": 1e12}"#).unwrap();
        std::fs::write(dir.join("typo.json"), r#"{"main": 0}"#).unwrap();
        for (file, says) in [("nan.json", "nan.json"), ("huge.json", "reward_weights.rest"), ("typo.json", "unknown field `main`"), ("missing.json", "cannot read")] {
            let (ok, log) = lunar(&dir, &["train", "--agent", "dqn", "--steps", "100", "--reward-weights", file, "--out", "x.safetensors"]);
            assert!(!ok && log.contains(says), "{file}: {log}");
            assert!(!dir.join("x.safetensors").exists());
            let (ok, log) = lunar(&dir, &["eval", "--weights", "x.safetensors", "--reward-weights", file]);
            assert!(!ok, "{log}");
        }
    }
}
