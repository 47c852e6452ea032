//! Training natively and in wasm32 runs the same Rust code, but not always the same arithmetic: the
//! matrix products sum in an order that depends on the SIMD width the build has, so trained weights
//! may differ in their last bits, and an agent that acts on its own weights (DQN, PPO) then flies
//! other flights and grows apart. Bit equality of training across the two builds is therefore not a
//! promise; what is promised is that training there learns as well as here. This file compares that
//! statistically: short runs of three agents over six training seeds, scored by an evaluation
//! on seeds no training uses, natively (written once to `tests/fixtures/training_native.json` by the
//! ignored writer below) and in whichever build runs the test.
//!
//! Both builds get the same check, so that the native run is a second computation too and not a
//! digest the code printed about itself: per agent, the mean over the six seeds must lie within
//! three standard errors of the difference of the two means (Welch: SE = sqrt(s_f²/k + s_h²/k)
//! with the fixture's and this run's sample standard deviations s and k = 6 seeds per side). Under
//! the hypothesis that both runs draw from one distribution of results, a difference beyond 3 SE has
//! a chance of about 1 in 100 (t with ~10 degrees of freedom); a build that learns differently (a
//! broken kernel, a NaN turned into a number, another RNG stream) moves the mean by far more than
//! the seeds' spread. A floor of 5 on the SE keeps a run whose six seeds happen to agree closely
//! (both sides bit-identical, say) from turning the last bits into a failure. Natively the fixture
//! also goes stale in the same statistical sense only: a change to training that moves these short
//! runs' results beyond 3 SE fails here and asks for the writer to be rerun in the same commit.

use lunar_lab::agents::{self, Agent, AgentSetup};
use lunar_lab::env::Config;
use serde::{Deserialize, Serialize};
use wasm_bindgen_test::wasm_bindgen_test;

const FIXTURE: &str = include_str!("fixtures/training_native.json");
const EXPERT: &[u8] = include_bytes!("fixtures/il_expert5.safetensors");

const SEEDS: [u64; 6] = [1, 2, 3, 4, 5, 6];
/// Greedy evaluation episodes per trained run, from this seed on (no training uses these seeds).
const EVAL_FIRST_SEED: u64 = 5_000_000;
const EVAL_EPISODES: usize = 10;

/// Each agent's short run (name, hyperparameters, env steps per `train_for`, greedy evaluation):
/// small enough for the wasm build under Node, long enough that the score moves away from an
/// untrained network's. PPO is scored on its sampled actions: after so short a run its greedy
/// policy often hovers until the 1000-step limit (per-seed means down to −1460, a spread of 636
/// over the six seeds, which no bar could use), its sampled one does not (a spread of 15).
const RUNS: [(&str, &str, u64, bool); 3] = [
    ("bc", r#"{"max_epochs": 30, "hidden": [32, 32]}"#, 0, true),
    ("ddqn", r#"{"total_steps": 6000, "hidden": [32, 32], "learning_starts": 500, "batch_size": 32, "exploration_fraction": 0.5, "target_update_interval": 250}"#, 6000, true),
    ("ppo", r#"{"total_steps": 8192, "n_envs": 4, "n_steps": 256, "batch_size": 64, "n_epochs": 4, "hidden": [32, 32]}"#, 8192, false),
];

#[derive(Serialize, Deserialize, Debug, PartialEq)]
struct AgentFigures {
    agent: String,
    config: String,
    greedy: bool,
    /// Evaluation mean return of each seed's trained agent, in the order of `SEEDS`.
    means: Vec<f32>,
    /// The trained weights' FNV-1a digest per seed: how many seeds train bit-identically in both
    /// builds is reported, not asserted.
    weight_digests: Vec<String>,
}

#[derive(Serialize, Deserialize, Debug)]
struct Fixture {
    about: String,
    seeds: Vec<u64>,
    eval_first_seed: u64,
    eval_episodes: usize,
    agents: Vec<AgentFigures>,
}

fn train(name: &str, config: &str, seed: u64, budget: u64) -> Box<dyn Agent> {
    let mut setup = AgentSetup::new(name, Config::default(), seed);
    setup.config_json = Some(config.to_string());
    if name == "bc" {
        setup.demos = Some(EXPERT.to_vec());
    }
    let mut agent = agents::build_agent(&setup).unwrap_or_else(|e| panic!("{name}: {e}"));
    let chunk = if budget == 0 { 1_000 } else { budget };
    while !agent.progress().finished {
        agent.train_for(chunk).unwrap_or_else(|e| panic!("{name} seed {seed}: {e}"));
    }
    agent
}

fn figures() -> Vec<AgentFigures> {
    let eval_seeds = lunar_lab::eval::seeds(EVAL_FIRST_SEED, EVAL_EPISODES);
    RUNS.iter()
        .map(|&(name, config, budget, greedy)| {
            let (mut means, mut weight_digests) = (Vec::new(), Vec::new());
            for &seed in &SEEDS {
                let mut agent = train(name, config, seed, budget);
                means.push(agent.evaluate(&eval_seeds, greedy).unwrap().mean);
                weight_digests.push(lunar_lab::experiment::digest(&agent.save().unwrap()));
            }
            AgentFigures { agent: name.into(), config: config.into(), greedy, means, weight_digests }
        })
        .collect()
}

fn mean_and_sd(xs: &[f32]) -> (f64, f64) {
    let n = xs.len() as f64;
    let mean = xs.iter().map(|&x| x as f64).sum::<f64>() / n;
    let var = xs.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, var.sqrt())
}

#[wasm_bindgen_test(unsupported = test)]
fn training_here_learns_as_training_natively_did() {
    let fixture: Fixture = serde_json::from_str(FIXTURE).expect("the fixture parses");
    assert_eq!((fixture.seeds.as_slice(), fixture.eval_first_seed, fixture.eval_episodes), (&SEEDS[..], EVAL_FIRST_SEED, EVAL_EPISODES));
    let here = figures();
    for (native, got) in fixture.agents.iter().zip(&here) {
        assert_eq!((&native.agent, &native.config, native.greedy), (&got.agent, &got.config, got.greedy), "the fixture was written for other runs: rerun the writer");
        let ((m_n, s_n), (m_w, s_w)) = (mean_and_sd(&native.means), mean_and_sd(&got.means));
        let k = SEEDS.len() as f64;
        let se = (s_n * s_n / k + s_w * s_w / k).sqrt().max(5.0);
        let identical = native.weight_digests.iter().zip(&got.weight_digests).filter(|(a, b)| a == b).count();
        let line = format!(
            "{}: fixture (native) {m_n:.1} ± {s_n:.1}, here ({}) {m_w:.1} ± {s_w:.1} (means over {k} seeds ± sd); difference {:.1}, bar 3 SE = {:.1}; {identical} of {k} seeds bit-identical",
            got.agent,
            if cfg!(target_arch = "wasm32") { "wasm32" } else { std::env::consts::ARCH },
            m_w - m_n,
            3.0 * se
        );
        #[cfg(target_arch = "wasm32")]
        wasm_bindgen_test::console_log!("{line}");
        #[cfg(not(target_arch = "wasm32"))]
        println!("{line}");
        assert!(got.means.iter().all(|m| m.is_finite()), "{}: a non-finite evaluation {:?}", got.agent, got.means);
        assert!((m_w - m_n).abs() <= 3.0 * se, "{}: this build's mean {m_w:.1} is more than 3 SE ({:.1}) from the native fixture's {m_n:.1}; natively, rerun the writer if training changed on purpose", got.agent, 3.0 * se);
    }
}

/// Writes the fixture: `cargo test --test platforms -- --ignored write_training_fixture`.
#[cfg(not(target_arch = "wasm32"))]
#[test]
#[ignore]
fn write_training_fixture() {
    let fixture = Fixture {
        about: "Greedy means of short training runs over seeds 1..6, written by the native build; tests/platforms.rs compares the wasm build's with them statistically".into(),
        seeds: SEEDS.to_vec(),
        eval_first_seed: EVAL_FIRST_SEED,
        eval_episodes: EVAL_EPISODES,
        agents: figures(),
    };
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/training_native.json");
    std::fs::write(path, serde_json::to_string_pretty(&fixture).unwrap() + "\n").unwrap();
}
