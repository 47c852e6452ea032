//! Inputs that once crashed the library, replayed through the very checks the fuzz targets run
//! (tests/fuzz_inputs), plus the error each must now give. The inputs are the files in
//! tests/fixtures/fuzz/, in the fuzz targets' input format (`config`: one selector byte, then JSON).
//! Run natively and in wasm32 (`wasm-pack test --node -- --test regressions`).

mod fuzz_inputs;

use lunar_lab::agents::{AgentError, AgentSetup, build_agent};
use lunar_lab::env::Config;
use wasm_bindgen_test::wasm_bindgen_test;

/// The config error `build_agent` gives for a `config` fuzz input (selector byte + JSON).
fn config_error(input: &[u8]) -> AgentError {
    let (&selector, json) = input.split_first().unwrap();
    let name = lunar_lab::agents::AGENT_NAMES[selector as usize];
    let setup = AgentSetup {
        config_json: Some(String::from_utf8(json.to_vec()).unwrap()),
        demos: Some(fuzz_inputs::DEMOS.to_vec()),
        ..AgentSetup::new(name, Config::default(), 0)
    };
    match build_agent(&setup) {
        Ok(_) => panic!("{name} built from {}", String::from_utf8_lossy(json)),
        Err(e) => e,
    }
}

fn assert_config_field(e: AgentError, field: &str) {
    match e {
        AgentError::Config(c) => assert_eq!(c.field, field, "{c}"),
        // wasm32's usize is 32 bits: a count beyond it is already refused by the JSON parser.
        AgentError::ConfigJson(m) if cfg!(target_pointer_width = "32") && m.contains("expected usize") => {}
        other => panic!("expected a config error on `{field}`, got {other}"),
    }
}

/// A replay buffer of 2^62 transitions: `vec![0.0; capacity * 8]` overflowed ("capacity
/// overflow" panic) when the agent was built.
#[wasm_bindgen_test(unsupported = test)]
fn dqn_buffer_size_that_overflows_the_allocation_is_a_config_error() {
    const INPUT: &[u8] = include_bytes!("fixtures/fuzz/config-dqn-buffer-size-overflow");
    fuzz_inputs::config(INPUT);
    assert_config_field(config_error(INPUT), "buffer_size");
}

/// A replay buffer of 1e9 transitions (76 GB): the allocation failed and aborted the process
/// (in the page: the worker), with no error to show.
#[wasm_bindgen_test(unsupported = test)]
fn dqn_buffer_size_too_large_to_allocate_is_a_config_error() {
    const INPUT: &[u8] = include_bytes!("fixtures/fuzz/config-dqn-buffer-too-large");
    fuzz_inputs::config(INPUT);
    assert_config_field(config_error(INPUT), "buffer_size");
}

/// n_envs * n_steps overflowed in `PpoConfig::validate`: a panic in builds with overflow checks
/// (the wasm tests' profile), a wrapped rollout size otherwise.
#[wasm_bindgen_test(unsupported = test)]
fn ppo_rollout_size_that_overflows_is_a_config_error() {
    const INPUT: &[u8] = include_bytes!("fixtures/fuzz/config-ppo-rollout-overflow");
    fuzz_inputs::config(INPUT);
    assert_config_field(config_error(INPUT), "n_steps");
}

/// The same product overflowing 32 bits: n_envs 4 * n_steps 2^31, the wasm32 form of the bug.
#[wasm_bindgen_test(unsupported = test)]
fn ppo_rollout_size_that_overflows_32_bits_is_a_config_error() {
    const INPUT: &[u8] = include_bytes!("fixtures/fuzz/config-ppo-rollout-overflow-32bit");
    fuzz_inputs::config(INPUT);
    assert_config_field(config_error(INPUT), "n_steps");
}

/// Rewards each finite but summing past f32's range: the file loaded (its stored return compared
/// equal to an infinite sum), then saved an infinite `episode_return` that did not load again.
#[wasm_bindgen_test(unsupported = test)]
fn demo_rewards_that_sum_past_f32_are_refused_on_load() {
    const INPUT: &[u8] = include_bytes!("fixtures/fuzz/demos-return-overflows-f32");
    fuzz_inputs::demos(INPUT);
    match lunar_lab::demos::Demonstrations::from_safetensors(INPUT) {
        Err(e @ lunar_lab::demos::DemosError::ReturnMismatch { summed, .. }) => {
            assert!(summed.is_infinite(), "{e}");
            assert!(e.to_string().contains("`episode_return`"), "{e}");
        }
        Err(other) => panic!("expected a return mismatch, got {other}"),
        Ok(_) => panic!("loaded"),
    }
}
