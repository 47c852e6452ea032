//! Cross-platform determinism with a trained agent: the greedy episode returns of seeds 0..99,
//! and the raw network outputs along the way, computed in wasm32 must equal the native ones bit for
//! bit. The native build writes the fixture (`write_agent_returns_fixture`, ignored); both builds
//! compare against it. The heuristic's counterpart is in tests/env.rs.
//!
//! The agent is the pretrained discrete PPO (`pretrained/ppo.safetensors`, made by
//! `./build.sh pretrain`): a policy that lands, so its episodes are short and the wasm run takes
//! seconds. After the file is regenerated, rerun the writer; a stale fixture fails the test.

use lunar_lab::agents::{Agent, load_agent};
use lunar_lab::env::{LunarLander, Obs};
use wasm_bindgen_test::wasm_bindgen_test;

mod common;
use common::FixtureEpisode;

const CHECKPOINT: &[u8] = include_bytes!("../pretrained/ppo.safetensors");
const CHECKPOINT_NAME: &str = "pretrained/ppo.safetensors";
const FIXTURE: &str = include_str!("fixtures/agent_returns.json");
const SEEDS: std::ops::Range<u64> = 0..100;
/// Observations of the first episode whose network outputs are compared one by one.
const PROBED_STEPS: usize = 64;

#[derive(serde::Serialize, serde::Deserialize, Debug, PartialEq)]
struct Fixture {
    about: String,
    checkpoint: String,
    episodes: Vec<FixtureEpisode>,
    /// Per probed observation: the bits of the policy head's outputs and the value estimate.
    outputs: Vec<Vec<u32>>,
}

fn bits(values: &[f32]) -> Vec<u32> {
    values.iter().map(|v| v.to_bits()).collect()
}

/// Greedy episodes of the checkpoint's agent on its own env config; returns summed in f64 as
/// `eval::evaluate` does, then rounded to f32.
fn agent_fixture() -> Fixture {
    let mut agent = load_agent(CHECKPOINT, None).expect("the checkpoint loads");
    let mut env = LunarLander::new(agent.env_config().clone()).unwrap();
    let mut outputs = Vec::new();
    let mut episodes = Vec::new();
    for seed in SEEDS {
        let mut obs: Obs = env.reset(seed);
        let (mut ret, mut len) = (0.0f64, 0u32);
        loop {
            if outputs.len() < PROBED_STEPS {
                outputs.push(network_outputs(agent.as_ref(), &obs));
            }
            let step = env.step(agent.act(&obs, true).unwrap());
            ret += step.reward as f64;
            len += 1;
            obs = step.obs;
            if step.terminated || step.truncated {
                break;
            }
        }
        episodes.push(FixtureEpisode::new(seed, ret, len));
    }
    Fixture {
        about: "Greedy returns of seeds 0..99 and network outputs of the first steps, written by the \
                native build; the wasm build must reproduce the bits exactly."
            .into(),
        checkpoint: CHECKPOINT_NAME.into(),
        episodes,
        outputs,
    }
}

fn network_outputs(agent: &dyn Agent, obs: &Obs) -> Vec<u32> {
    let view = agent.policy_view(obs).unwrap();
    let head = view.q_values.or(view.action_probs).or(view.action_mean).expect("a policy head");
    let mut out = bits(&head);
    out.extend(bits(&[view.value.unwrap_or(0.0)]));
    out
}

#[wasm_bindgen_test(unsupported = test)]
fn agent_returns_match_the_native_fixture_bit_for_bit() {
    let expected: Fixture = serde_json::from_str(FIXTURE).expect("fixture parses");
    assert_eq!(expected.checkpoint, CHECKPOINT_NAME, "the fixture was written for another checkpoint");
    let got = agent_fixture();
    let first_output_difference = got.outputs.iter().zip(&expected.outputs).position(|(a, b)| a != b);
    assert_eq!(first_output_difference, None, "network outputs differ from the native build's at that step");
    for (g, e) in got.episodes.iter().zip(&expected.episodes) {
        assert_eq!(g, e, "episode of seed {} differs from the native build's", e.seed);
    }
    assert_eq!(got.episodes.len(), expected.episodes.len());
}

/// The guarded agent flies as a trained lander, not a fresh network, so the episodes compared
/// cover engines, leg contact and landing: its greedy mean on these seeds is well above the solved
/// score (uniform random actions score -191 +- 107 on 100 seeds, spec §8).
#[wasm_bindgen_test(unsupported = test)]
fn fixture_agent_lands() {
    let expected: Fixture = serde_json::from_str(FIXTURE).expect("fixture parses");
    let mean = expected.episodes.iter().map(|e| e.ret as f64).sum::<f64>() / expected.episodes.len() as f64;
    assert!(mean > 200.0, "mean greedy return {mean:.1}");
}

/// Regenerates the fixture: `cargo test --test determinism -- --ignored write_agent_returns_fixture`.
#[cfg(not(target_arch = "wasm32"))]
#[test]
#[ignore]
fn write_agent_returns_fixture() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/agent_returns.json");
    let json = serde_json::to_string_pretty(&agent_fixture()).unwrap();
    std::fs::write(path, json + "\n").unwrap();
}
