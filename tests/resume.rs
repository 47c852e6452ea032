//! Exact resume: N steps, save the training state, load it, M more steps give the same weights,
//! bit for bit, as N + M straight; and a state file that cannot be resumed is refused with a
//! clear error before anything changes.

use lunar_lab::agents::{self, Agent, AgentError, AgentSetup, build_agent};
use lunar_lab::env;
use wasm_bindgen_test::wasm_bindgen_test;

fn build(name: &str, config: &str, continuous: bool) -> Box<dyn Agent> {
    let env = env::Config { continuous, ..env::Config::default() };
    let demos = matches!(name, "bc" | "gail").then(|| lunar_lab::demos::record_heuristic(&env, &(0..10).collect::<Vec<u64>>()).unwrap().to_safetensors().unwrap());
    build_agent(&AgentSetup { config_json: Some(config.into()), demos, ..AgentSetup::new(name, env, 7) }).unwrap()
}

/// Trains in chunks of `chunk` until `at` units are done or training finishes.
fn train_until(agent: &mut dyn Agent, at: u64, chunk: u64) {
    while agent.progress().done < at && !agent.progress().finished {
        agent.train_for(chunk).unwrap();
    }
}

/// Straight to the end, and with a save + resume after `split` units: the same final bytes.
fn resumes_exactly(name: &str, config: &str, continuous: bool, split: u64, chunk: u64) {
    let mut straight = build(name, config, continuous);
    train_until(straight.as_mut(), u64::MAX, chunk);

    let mut first = build(name, config, continuous);
    train_until(first.as_mut(), split, chunk);
    assert!(!first.progress().finished, "{name}: the split must fall inside the run");
    let state = first.save_state().unwrap();
    let at_save = first.progress();
    drop(first);
    let demos = matches!(name, "bc" | "gail").then(|| {
        let env = env::Config { continuous, ..env::Config::default() };
        lunar_lab::demos::record_heuristic(&env, &(0..10).collect::<Vec<u64>>()).unwrap().to_safetensors().unwrap()
    });
    let mut resumed = agents::resume(&state, demos, None).unwrap();
    assert_eq!(resumed.progress(), at_save, "{name}: counters, ε and learning rate continue from the state");
    train_until(resumed.as_mut(), u64::MAX, chunk);

    assert_eq!(resumed.progress(), straight.progress(), "{name}: counters");
    assert!(resumed.save().unwrap() == straight.save().unwrap(), "{name}: the weights differ from the straight run's");
}

const DQN: &str = r#"{"total_steps": 3000, "hidden": [32], "batch_size": 32, "buffer_size": 2000, "learning_starts": 200, "target_update_interval": 100}"#;

#[wasm_bindgen_test(unsupported = test)]
fn dqn_resumes_exactly() {
    // The split falls mid-episode and after the buffer has wrapped.
    resumes_exactly("dqn", DQN, false, 2345, 500);
}

#[wasm_bindgen_test(unsupported = test)]
fn double_dqn_resumes_exactly() {
    resumes_exactly("ddqn", DQN, false, 1111, 300);
}

fn state_of(name: &str, config: &str, steps: u64) -> Vec<u8> {
    let mut agent = build(name, config, false);
    train_until(agent.as_mut(), steps, steps);
    agent.save_state().unwrap()
}

#[wasm_bindgen_test(unsupported = test)]
fn a_state_file_flies_like_weights() {
    let state = state_of("dqn", DQN, 500);
    let mut weights_only = build("dqn", DQN, false);
    train_until(weights_only.as_mut(), 500, 500);
    let flown = agents::load_agent(&state, None).unwrap();
    let obs = env::LunarLander::new(env::Config::default()).unwrap().reset(3);
    assert_eq!(flown.policy_view(&obs).unwrap(), weights_only.policy_view(&obs).unwrap());
}

#[wasm_bindgen_test(unsupported = test)]
fn files_that_cannot_be_resumed_are_refused() {
    let state = state_of("dqn", DQN, 500);
    let message = |r: Result<Box<dyn Agent>, AgentError>| r.err().map(|e| e.to_string()).unwrap_or_default();

    // Weights only.
    let weights = build("dqn", DQN, false).save().unwrap();
    assert!(message(agents::resume(&weights, None, None)).contains("weights only"), "{}", message(agents::resume(&weights, None, None)));

    // Truncated.
    assert!(agents::resume(&state[..state.len() - 100], None, None).is_err());

    // One byte of the replay buffer edited: the digest no longer matches.
    let mut edited = state.clone();
    let at = edited.len() - 10;
    edited[at] ^= 0x40;
    assert!(message(agents::resume(&edited, None, None)).contains("digest"), "{}", message(agents::resume(&edited, None, None)));

    // Into an agent of another kind, or with other hyperparameters or another env config: refused,
    // and the agent keeps its weights.
    let obs = env::LunarLander::new(env::Config::default()).unwrap().reset(3);
    let mut ppo = build("ppo", r#"{"n_envs": 2, "n_steps": 16, "batch_size": 16}"#, false);
    let before = ppo.policy_view(&obs).unwrap();
    assert!(matches!(ppo.restore_state(&state), Err(AgentError::WrongAgent { .. })));
    assert_eq!(ppo.policy_view(&obs).unwrap(), before);
    let mut other_config = build("dqn", r#"{"total_steps": 3000, "hidden": [32], "batch_size": 32, "buffer_size": 2000}"#, false);
    assert!(other_config.restore_state(&state).unwrap_err().to_string().contains("hyperparameters"));
    let windy = env::Config { enable_wind: true, ..env::Config::default() };
    let mut other_env = build_agent(&AgentSetup { config_json: Some(DQN.into()), ..AgentSetup::new("dqn", windy, 7) }).unwrap();
    assert!(other_env.restore_state(&state).unwrap_err().to_string().contains("environment"));
}

const PPO: &str = r#"{"total_steps": 1024, "n_envs": 2, "n_steps": 64, "batch_size": 32, "n_epochs": 2, "hidden": [16]}"#;

#[wasm_bindgen_test(unsupported = test)]
fn ppo_resumes_exactly_mid_rollout() {
    // 300 steps: two updates done, a third rollout a third collected.
    resumes_exactly("ppo", PPO, false, 300, 100);
}

#[wasm_bindgen_test(unsupported = test)]
fn continuous_ppo_resumes_exactly() {
    resumes_exactly("ppo", PPO, true, 522, 100);
}

#[wasm_bindgen_test(unsupported = test)]
fn gcsl_resumes_exactly() {
    // A small buffer so that it has dropped old episodes by the split.
    // Two expert demonstrations (kept for good, at rest) so that examples are drawn from resting
    // episodes too.
    let config = r#"{"total_steps": 4000, "hidden": [16], "batch_size": 32, "random_episodes": 3, "buffer_episodes": 8, "updates_per_step": 0.05, "demo_episodes": 2}"#;
    resumes_exactly("gcsl", config, false, 2100, 500);
}

#[wasm_bindgen_test(unsupported = test)]
fn bc_resumes_exactly_mid_epoch() {
    // Counted in updates; the split falls inside an epoch, after the best weights were first kept.
    let config = r#"{"hidden": [16], "batch_size": 64, "max_epochs": 12, "patience": 4}"#;
    resumes_exactly("bc", config, false, 37, 10);
}
