//! Exact resume: N steps, save the training state, load it, M more steps give the same weights,
//! bit for bit, as N + M straight; and a state file that cannot be resumed is refused with a
//! clear error before anything changes.

use lunar_lab::agents::{self, Agent, AgentError, AgentSetup, build_agent};
use lunar_lab::env;
use wasm_bindgen_test::wasm_bindgen_test;

/// Ten heuristic flights, for the agents that learn from demonstrations.
fn demos_for(name: &str, env: &env::Config) -> Option<Vec<u8>> {
    agents::registry::info(name)
        .unwrap()
        .needs_demos
        .then(|| lunar_lab::demos::record_heuristic(env, &(0..10).collect::<Vec<u64>>()).unwrap().to_safetensors().unwrap())
}

fn build_on(name: &str, config: &str, env: env::Config) -> Box<dyn Agent> {
    let demos = demos_for(name, &env);
    build_agent(&AgentSetup { config_json: Some(config.into()), demos, ..AgentSetup::new(name, env, 7) }).unwrap()
}

fn build(name: &str, config: &str, continuous: bool) -> Box<dyn Agent> {
    build_on(name, config, env::Config { continuous, ..env::Config::default() })
}

/// Trains in chunks of `chunk` until `at` units are done or training finishes.
fn train_until(agent: &mut dyn Agent, at: u64, chunk: u64) {
    while agent.progress().done < at && !agent.progress().finished {
        agent.train_for(chunk).unwrap();
    }
}

/// Straight to the end, and with a save + resume after `split` units: the same final bytes.
fn resumes_exactly(name: &str, config: &str, continuous: bool, split: u64, chunk: u64) {
    resumes_exactly_after(name, config, continuous, chunk, &|agent, _| agent.progress().done >= split);
}

/// As [`resumes_exactly`], saving once `split(agent, chunks trained)` holds; without demonstrations
/// on resume, so a demonstration learner must carry in its state what it learns from.
fn resumes_exactly_after(name: &str, config: &str, continuous: bool, chunk: u64, split: &dyn Fn(&dyn Agent, usize) -> bool) {
    let mut straight = build(name, config, continuous);
    train_until(straight.as_mut(), u64::MAX, chunk);

    let mut first = build(name, config, continuous);
    let mut chunks = 0;
    while !split(first.as_ref(), chunks) && !first.progress().finished {
        first.train_for(chunk).unwrap();
        chunks += 1;
    }
    assert!(!first.progress().finished, "{name}: the split must fall inside the run");
    let state = first.save_state().unwrap();
    let at_save = first.progress();
    drop(first);
    let mut resumed = agents::resume(&state, None, None).unwrap();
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

/// GAIL over a short PPO, its BC start cut short.
const GAIL: &str = r#"{"ppo": {"total_steps": 512, "n_envs": 2, "n_steps": 64, "batch_size": 32, "n_epochs": 2, "hidden": [16]}, "disc_hidden": [16], "disc_batch_size": 32}"#;

#[wasm_bindgen_test(unsupported = test)]
fn gail_resumes_exactly_mid_rollout() {
    // 300 env steps after the BC start: two adversarial updates done, the third rollout under way.
    resumes_exactly("gail", GAIL, false, 300, 100);
}

#[wasm_bindgen_test(unsupported = test)]
fn continuous_gail_resumes_exactly_during_its_bc_start() {
    // Chunks of 40 BC updates: the third falls inside the BC start's first epochs.
    resumes_exactly_after("gail", GAIL, true, 40, &|_, chunks| chunks == 3);
}

const DAGGER: &str = r#"{"iterations": 3, "episodes_per_iteration": 2, "updates_per_iteration": 50, "hidden": [16], "batch_size": 64}"#;

#[wasm_bindgen_test(unsupported = test)]
fn dagger_resumes_exactly_mid_fit() {
    // 80 updates: round 1's flights flown and aggregated, its fit under way.
    resumes_exactly("dagger", DAGGER, false, 70, 30);
}

#[wasm_bindgen_test(unsupported = test)]
fn dagger_resumes_exactly_between_flights() {
    // After round 1's first flight, before its second.
    resumes_exactly_after("dagger", DAGGER, false, 30, &|agent, _| agent.progress().env_steps > 0);
}

/// `bytes` with one byte flipped inside the data of its first `state.` tensor.
fn with_state_tensor_edited(bytes: &[u8]) -> Vec<u8> {
    let header_len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + header_len]).unwrap();
    let (_, tensor) = header.as_object().unwrap().iter().find(|(k, _)| k.starts_with("state.")).unwrap();
    let start = tensor["data_offsets"][0].as_u64().unwrap() as usize;
    let mut edited = bytes.to_vec();
    edited[8 + header_len + start] ^= 0x40;
    edited
}

/// A demonstration learner's state cannot be resumed from a weights-only, truncated or edited
/// file, nor restored into another agent, another env configuration or other hyperparameters;
/// an agent that refuses keeps its weights.
fn refuses_bad_state_files(name: &str, config: &str, other_config: &str, chunks: usize) {
    let mut agent = build(name, config, false);
    for _ in 0..chunks {
        agent.train_for(100).unwrap();
    }
    let state = agent.save_state().unwrap();
    let message = |r: Result<Box<dyn Agent>, AgentError>| r.err().map(|e| e.to_string()).unwrap_or_default();
    assert!(agents::resume(&state, None, None).is_ok(), "{name}: the good file resumes");

    let weights = agent.save().unwrap();
    assert!(message(agents::resume(&weights, None, None)).contains("weights only"), "{name}: {}", message(agents::resume(&weights, None, None)));
    assert!(message(agents::resume(&state[..state.len() - 100], None, None)).contains("checkpoint"), "{name}: truncated");
    let edited = with_state_tensor_edited(&state);
    assert!(message(agents::resume(&edited, None, None)).contains("digest"), "{name}: {}", message(agents::resume(&edited, None, None)));

    let obs = env::LunarLander::new(env::Config::default()).unwrap().reset(3);
    let refuse = |target: &mut dyn Agent, bytes: &[u8], expected: &str| {
        let before = target.save().unwrap();
        let err = target.restore_state(bytes).unwrap_err().to_string();
        assert!(err.contains(expected), "{name}: expected `{expected}`, got: {err}");
        assert!(target.save().unwrap() == before, "{name}: a refused state changed the weights");
        target.policy_view(&obs).unwrap();
    };
    let ppo_state = state_of("ppo", r#"{"total_steps": 512, "n_envs": 2, "n_steps": 16, "batch_size": 16}"#, 100);
    refuse(build(name, config, false).as_mut(), &ppo_state, "checkpoint is for agent `ppo`");
    refuse(build("ppo", r#"{"n_envs": 2, "n_steps": 16, "batch_size": 16}"#, false).as_mut(), &state, &format!("checkpoint is for agent `{name}`"));
    refuse(build(name, other_config, false).as_mut(), &state, "hyperparameters");
    let windy = env::Config { enable_wind: true, ..env::Config::default() };
    refuse(build_on(name, config, windy).as_mut(), &state, "environment");
    refuse(build(name, config, false).as_mut(), &edited, "digest");
}

#[wasm_bindgen_test(unsupported = test)]
fn gail_refuses_bad_state_files() {
    let other = GAIL.replace(r#""disc_batch_size": 32"#, r#""disc_batch_size": 16"#);
    refuses_bad_state_files("gail", GAIL, &other, 3);
}

#[wasm_bindgen_test(unsupported = test)]
fn dagger_refuses_bad_state_files() {
    let other = DAGGER.replace(r#""batch_size": 64"#, r#""batch_size": 32"#);
    refuses_bad_state_files("dagger", DAGGER, &other, 2);
}

#[wasm_bindgen_test(unsupported = test)]
fn dagger_with_a_policy_expert_resumes_exactly_without_the_experts_file() {
    // The expert is another agent's checkpoint (an untrained DQN: any fixed policy labels); the
    // state carries it, so the resumed run labels as the straight one does.
    let expert = build("dqn", DQN, false).save().unwrap();
    let config = DAGGER.replace('{', r#"{"expert": "policy", "#);
    let start = || {
        let mut agent = build("dagger", &config, false);
        agent.corrections().expect("DAgger learns from an expert").set_expert_checkpoint(&expert).unwrap();
        agent
    };
    let mut straight = start();
    train_until(straight.as_mut(), u64::MAX, 30);
    let mut first = start();
    train_until(first.as_mut(), 70, 30);
    let mut resumed = agents::resume(&first.save_state().unwrap(), None, None).unwrap();
    train_until(resumed.as_mut(), u64::MAX, 30);
    assert_eq!(resumed.progress(), straight.progress());
    assert!(resumed.save().unwrap() == straight.save().unwrap(), "the weights differ from the straight run's");
    // Without the expert in the state, the resumed run could not label at all.
    let mut unlabelled = build("dagger", &config, false);
    assert!(unlabelled.train_for(10_000).and_then(|_| unlabelled.train_for(10_000)).is_err());
}

/// Training-state files saved before GCSL and GAIL had a divergence guard of their own (no
/// `diverged` key in the state): GCSL's as `gcsl_resumes_exactly` saves it, GAIL's as
/// `gail_resumes_exactly_mid_rollout` does but on two heuristic flights.
const GCSL_BEFORE_GUARD: &[u8] = include_bytes!("fixtures/gcsl_state_before_guard.safetensors");
const GAIL_BEFORE_GUARD: &[u8] = include_bytes!("fixtures/gail_state_before_guard.safetensors");

#[wasm_bindgen_test(unsupported = test)]
fn state_files_from_before_the_guard_resume_exactly() {
    let gcsl = r#"{"total_steps": 4000, "hidden": [16], "batch_size": 32, "random_episodes": 3, "buffer_episodes": 8, "updates_per_step": 0.05, "demo_episodes": 2}"#;
    let two_flights = lunar_lab::demos::record_heuristic(&env::Config::default(), &[0, 1]).unwrap().to_safetensors().unwrap();
    for (name, config, demos, file, chunk) in
        [("gcsl", gcsl, None, GCSL_BEFORE_GUARD, 500), ("gail", GAIL, Some(two_flights), GAIL_BEFORE_GUARD, 100)]
    {
        let setup = AgentSetup { config_json: Some(config.into()), demos, ..AgentSetup::new(name, env::Config::default(), 7) };
        let mut straight = build_agent(&setup).unwrap();
        train_until(straight.as_mut(), u64::MAX, chunk);
        let mut resumed = agents::resume(file, None, None).unwrap_or_else(|e| panic!("{name}: {e}"));
        train_until(resumed.as_mut(), u64::MAX, chunk);
        assert_eq!(resumed.progress(), straight.progress(), "{name}: counters");
        // The files were trained natively: training is bit for bit the same within a platform, while
        // across platforms only acting is (tests/determinism.rs), so wasm checks that they load and run on.
        if cfg!(not(target_arch = "wasm32")) {
            assert!(resumed.save().unwrap() == straight.save().unwrap(), "{name}: the weights differ from the straight run's");
        }
    }
}

/// Training-state files saved while every agent wrote its counters as a JSON array of unnamed
/// numbers (`counters: [env_steps, updates]` and the like), one per agent that had no older file
/// above or in tests/dqn_replay.rs: PPO as `ppo_resumes_exactly_mid_rollout` saves it (300 steps),
/// BC as `bc_resumes_exactly_mid_epoch` (37 updates) and DAgger as `dagger_resumes_exactly_mid_fit`
/// (70 updates), the two on two heuristic flights.
const POSITIONAL_COUNTERS: [(&str, &[u8]); 3] = [
    ("ppo", include_bytes!("fixtures/ppo_state_positional_counters.safetensors")),
    ("bc", include_bytes!("fixtures/bc_state_positional_counters.safetensors")),
    ("dagger", include_bytes!("fixtures/dagger_state_positional_counters.safetensors")),
];

#[wasm_bindgen_test(unsupported = test)]
fn state_files_with_positional_counters_resume_exactly() {
    let two_flights = lunar_lab::demos::record_heuristic(&env::Config::default(), &[0, 1]).unwrap().to_safetensors().unwrap();
    let bc = r#"{"hidden": [16], "batch_size": 64, "max_epochs": 12, "patience": 4}"#;
    for ((name, file), (config, demos, chunk, at)) in POSITIONAL_COUNTERS.into_iter().zip([
        (PPO, None, 100, 300),
        (bc, Some(two_flights.clone()), 10, 37),
        (DAGGER, Some(two_flights), 30, 70),
    ]) {
        let setup = AgentSetup { config_json: Some(config.into()), demos, ..AgentSetup::new(name, env::Config::default(), 7) };
        let mut straight = build_agent(&setup).unwrap();
        train_until(straight.as_mut(), u64::MAX, chunk);
        let mut resumed = agents::resume(file, None, None).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(resumed.progress().done >= at && !resumed.progress().finished, "{name}: the file was saved mid-run");
        train_until(resumed.as_mut(), u64::MAX, chunk);
        assert_eq!(resumed.progress(), straight.progress(), "{name}: counters");
        // Saved natively: see `state_files_from_before_the_guard_resume_exactly`.
        if cfg!(not(target_arch = "wasm32")) {
            assert!(resumed.save().unwrap() == straight.save().unwrap(), "{name}: the weights differ from the straight run's");
        }
    }
}
