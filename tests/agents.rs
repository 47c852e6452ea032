//! Agents: the shared pieces (GAE, replay buffer, schedules, targets), validation, the NaN guard,
//! checkpoints (their learning over several seeds: tests/learning.rs).

use candle_core::Tensor;
use lunar_lab::agents::dqn::{ReplayBuffer, huber, linear_epsilon, td_target};
use lunar_lab::agents::{
    self, Agent, AgentError, AgentSetup, ConfigError, Dqn, DqnConfig, Ppo, PpoConfig, compute_gae, config_from_json,
};
use lunar_lab::env::{self, Obs};
use lunar_lab::nn::DEVICE;
use lunar_lab::nn::checkpoint::CheckpointError;
use lunar_lab::rng::Rng;
use wasm_bindgen_test::wasm_bindgen_test;

fn discrete() -> env::Config {
    env::Config::default()
}

fn close(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-5)
}

// ---------------------------------------------------------------------------------------------
// Shared pieces

#[wasm_bindgen_test(unsupported = test)]
fn gae_matches_a_hand_computed_three_step_example() {
    // gamma 0.9, lambda 0.8 (gamma * lambda = 0.72); the episode ends at the last step, so the
    // bootstrap value 9 must be ignored.
    //   t=2: delta = 2 - 0.3 = 1.7                     A = 1.7
    //   t=1: delta = 0 + 0.9*0.3 - 0.4 = -0.13         A = -0.13 + 0.72*1.7   = 1.094
    //   t=0: delta = 1 + 0.9*0.4 - 0.5 = 0.86          A = 0.86  + 0.72*1.094 = 1.64768
    let (adv, ret) = compute_gae(&[1.0, 0.0, 2.0], &[0.5, 0.4, 0.3], &[false, false, true], &[9.0], 0.9, 0.8);
    assert!(close(&adv, &[1.64768, 1.094, 1.7]), "{adv:?}");
    assert!(close(&ret, &[2.14768, 1.494, 2.0]), "{ret:?}");

    // Same numbers with the episode ending at t=0 instead: t=0 stands alone, the last step
    // bootstraps from the last value 1.0.
    //   t=2: delta = 2 + 0.9*1.0 - 0.3 = 2.6           A = 2.6
    //   t=1: delta = -0.13                              A = -0.13 + 0.72*2.6 = 1.742
    //   t=0: delta = 1 - 0.5 = 0.5                      A = 0.5
    let (adv, _) = compute_gae(&[1.0, 0.0, 2.0], &[0.5, 0.4, 0.3], &[true, false, false], &[1.0], 0.9, 0.8);
    assert!(close(&adv, &[0.5, 1.742, 2.6]), "{adv:?}");
}

#[wasm_bindgen_test(unsupported = test)]
fn gae_keeps_envs_apart_in_time_major_order() {
    // Two envs interleaved: env 0 gets reward 1 at each step, env 1 nothing; lambda = 1, gamma = 1,
    // zero values, no dones, zero bootstrap: advantages are reward-to-go per env.
    let (adv, _) = compute_gae(&[1.0, 0.0, 1.0, 0.0], &[0.0; 4], &[false; 4], &[0.0, 0.0], 1.0, 1.0);
    assert!(close(&adv, &[2.0, 0.0, 1.0, 0.0]), "{adv:?}");
}

#[wasm_bindgen_test(unsupported = test)]
fn replay_buffer_wraps_around_and_overwrites_the_oldest() {
    let mut buf = ReplayBuffer::new(3);
    let obs = |i: usize| -> Obs { [i as f32; 8] };
    for i in 0..5 {
        buf.push(&obs(i), i as u32 % 4, i as f32, &obs(i + 1), i == 4);
    }
    assert_eq!(buf.len(), 3);
    // Slots after 5 pushes into 3: [3, 4, 2].
    let rewards: Vec<f32> = (0..3).map(|s| buf.get(s).unwrap().2).collect();
    assert_eq!(rewards, vec![3.0, 4.0, 2.0]);
    let (o, a, _, next, term) = buf.get(1).unwrap();
    assert_eq!((o, a, next, term), (obs(4), 0, obs(5), true));
    assert!(buf.get(3).is_none());
    // Samples only ever contain what is stored.
    let batch = buf.sample(64, &mut Rng::new(1));
    assert!(batch.rewards.iter().all(|r| [2.0, 3.0, 4.0].contains(r)));
    assert_eq!(batch.obs.len(), 64 * 8);
}

#[wasm_bindgen_test(unsupported = test)]
fn epsilon_decays_linearly_then_stays() {
    let eps = |step| linear_epsilon(step, 1000, 0.1, 1.0, 0.1);
    assert!((eps(0) - 1.0).abs() < 1e-12);
    assert!((eps(50) - 0.55).abs() < 1e-12);
    assert!((eps(100) - 0.1).abs() < 1e-12);
    assert!((eps(999) - 0.1).abs() < 1e-12);
    assert!((linear_epsilon(0, 1000, 0.0, 1.0, 0.05) - 0.05).abs() < 1e-12);
}

#[wasm_bindgen_test(unsupported = test)]
fn dqn_learning_rate_anneals_to_zero_only_when_asked() {
    let config = |anneal_lr| DqnConfig { total_steps: 400, hidden: vec![8], batch_size: 8, buffer_size: 400, anneal_lr, ..DqnConfig::default() };
    let mut annealed = Dqn::new(config(true), discrete(), 0).unwrap();
    let mut constant = Dqn::new(config(false), discrete(), 0).unwrap();
    assert_eq!(annealed.learning_rate_now(), 6.3e-4);
    annealed.train_for(100).unwrap();
    constant.train_for(100).unwrap();
    assert!((annealed.learning_rate_now() - 0.75 * 6.3e-4).abs() < 1e-12, "{}", annealed.learning_rate_now());
    assert_eq!(annealed.progress().learning_rate, annealed.learning_rate_now());
    assert_eq!(constant.learning_rate_now(), 6.3e-4);
    annealed.train_for(300).unwrap();
    assert_eq!(annealed.learning_rate_now(), 0.0);
}

#[wasm_bindgen_test(unsupported = test)]
fn double_dqn_target_differs_from_dqn_target_when_the_nets_disagree() {
    // Row 0: the online net prefers action 1 (Q 5), the target net action 0 (Q 4).
    // DQN:        y = 1 + 0.5 * max(4, 2)       = 3
    // Double DQN: y = 1 + 0.5 * Q_target(s', 1) = 2
    // Row 1 is terminal: y = r for both.
    let online = Tensor::new(&[[1.0f32, 5.0], [0.0, 1.0]], &DEVICE).unwrap();
    let target = Tensor::new(&[[4.0f32, 2.0], [7.0, 3.0]], &DEVICE).unwrap();
    let rewards = Tensor::new(&[1.0f32, -1.0], &DEVICE).unwrap();
    let terminated = Tensor::new(&[0.0f32, 1.0], &DEVICE).unwrap();
    let dqn = td_target(&online, &target, &rewards, &terminated, 0.5, false).unwrap().to_vec1::<f32>().unwrap();
    let ddqn = td_target(&online, &target, &rewards, &terminated, 0.5, true).unwrap().to_vec1::<f32>().unwrap();
    assert_eq!(dqn, vec![3.0, -1.0]);
    assert_eq!(ddqn, vec![2.0, -1.0]);
}

#[wasm_bindgen_test(unsupported = test)]
fn huber_is_quadratic_near_zero_and_linear_beyond_one() {
    let pred = Tensor::new(&[0.5f32, 3.0, -2.0], &DEVICE).unwrap();
    let target = Tensor::new(&[0.0f32, 0.0, 0.0], &DEVICE).unwrap();
    let loss = huber(&pred, &target).unwrap().to_scalar::<f32>().unwrap();
    let expected = (0.125 + 2.5 + 1.5) / 3.0;
    assert!((loss - expected).abs() < 1e-6, "{loss}");
}

// ---------------------------------------------------------------------------------------------
// Validation

fn config_error(result: Result<impl Sized, AgentError>) -> ConfigError {
    match result {
        Err(AgentError::Config(e)) => e,
        Err(other) => panic!("expected a config error, got {other}"),
        Ok(_) => panic!("expected a config error, got an agent"),
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn bad_hyperparameters_are_clear_errors() {
    let e = config_error(Ppo::new(PpoConfig { learning_rate: f64::NAN, ..PpoConfig::default() }, discrete(), 0));
    assert_eq!(e.to_string(), "invalid ppo hyperparameter `learning_rate`: must be a finite number, got NaN");
    let e = config_error(Dqn::new(DqnConfig { learning_rate: -1e-3, ..DqnConfig::default() }, discrete(), 0));
    assert_eq!(e.to_string(), "invalid dqn hyperparameter `learning_rate`: must be > 0, got -0.001");
    let e = config_error(Dqn::new(DqnConfig { batch_size: 256, buffer_size: 100, ..DqnConfig::default() }, discrete(), 0));
    assert_eq!((e.field, e.reason.as_str()), ("batch_size", "a batch of 256 cannot be drawn from a buffer of 100"));
    let e = config_error(Ppo::new(PpoConfig { n_envs: 0, ..PpoConfig::default() }, discrete(), 0));
    assert_eq!(e.field, "n_envs");
    let e = config_error(Ppo::new(PpoConfig { n_envs: 2, n_steps: 16, batch_size: 64, ..PpoConfig::default() }, discrete(), 0));
    assert_eq!(e.field, "batch_size");
    assert!(e.reason.contains("n_envs * n_steps = 32"), "{}", e.reason);
    let e = config_error(Ppo::new(PpoConfig { gamma: 1.5, ..PpoConfig::default() }, discrete(), 0));
    assert_eq!(e.field, "gamma");
    let e = config_error(Dqn::new(DqnConfig { gradient_steps: 0, ..DqnConfig::default() }, discrete(), 0));
    assert_eq!(e.field, "gradient_steps");
}

#[wasm_bindgen_test(unsupported = test)]
fn json_configs_overlay_defaults_and_reject_typos() {
    let c: PpoConfig = config_from_json(&PpoConfig::default(), r#"{"n_envs": 4, "anneal_lr": true}"#).unwrap();
    assert_eq!((c.n_envs, c.anneal_lr, c.n_steps), (4, true, 1024));
    let err = config_from_json(&PpoConfig::default(), r#"{"n_env": 4}"#).unwrap_err();
    assert!(matches!(err, AgentError::ConfigJson(ref m) if m.contains("n_env")), "{err}");
    let err = config_from_json(&PpoConfig::default(), "[1, 2]").unwrap_err();
    assert!(matches!(err, AgentError::ConfigJson(_)));
    // `ddqn` is the DQN agent with the Double-DQN target on.
    let agent = agents::build_agent(&AgentSetup::new("ddqn", discrete(), 0)).unwrap();
    assert_eq!(agent.name(), "ddqn");
    assert!(agent.config_json().contains("\"double_q\":true"));
    assert!(matches!(agents::build_agent(&AgentSetup::new("sac", discrete(), 0)), Err(AgentError::UnknownAgent(_))));
    // DQN needs discrete actions.
    let continuous = env::Config { continuous: true, ..env::Config::default() };
    assert!(matches!(Dqn::new(DqnConfig::default(), continuous, 0), Err(AgentError::Unsupported(_))));
}

// ---------------------------------------------------------------------------------------------
// Training mechanics, NaN guard, checkpoints

fn small_ppo(continuous: bool, seed: u64) -> Ppo {
    let config = PpoConfig { n_envs: 2, n_steps: 32, batch_size: 16, n_epochs: 2, total_steps: 10_000, ..PpoConfig::default() };
    Ppo::new(config, env::Config { continuous, ..env::Config::default() }, seed).unwrap()
}

#[wasm_bindgen_test(unsupported = test)]
fn dqn_counts_gradient_steps_from_train_freq_and_learning_starts() {
    let config = DqnConfig {
        total_steps: 400,
        learning_starts: 100,
        batch_size: 8,
        buffer_size: 1000,
        hidden: vec![16],
        ..DqnConfig::default()
    };
    let mut dqn = Dqn::new(config, discrete(), 0).unwrap();
    let p = dqn.train_for(10_000).unwrap();
    // Phases at steps 104, 108, ..., 400 = 75 phases, 4 gradient steps each (gradient_steps = -1).
    assert_eq!((p.env_steps, p.updates, p.finished), (400, 300, true));
    assert_eq!(dqn.buffer().len(), 400);
    assert!((p.epsilon.unwrap() - 0.1).abs() < 1e-6);
    // A finished agent does no more work.
    assert_eq!(dqn.train_for(100).unwrap().env_steps, 400);
}

#[wasm_bindgen_test(unsupported = test)]
fn ppo_trains_in_chunks_that_respect_the_budget() {
    let mut ppo = small_ppo(false, 0);
    let p = ppo.train_for(1).unwrap(); // rounds up to one step of both envs
    assert_eq!((p.env_steps, p.updates), (2, 0));
    let p = ppo.train_for(62).unwrap(); // completes the 64-step rollout: 2 epochs x 4 minibatches
    assert_eq!((p.env_steps, p.updates), (64, 8));
    assert!(p.metrics.contains_key("value_loss") && p.entropy.is_some());
    assert!(ppo.rollout().is_empty());
}

#[wasm_bindgen_test(unsupported = test)]
fn same_seed_same_training() {
    let run = |seed| {
        let mut ppo = small_ppo(false, seed);
        ppo.train_for(128).unwrap();
        ppo.params().flat_values().unwrap()
    };
    assert!(run(3) == run(3), "same seed, different weights");
    assert!(run(3) != run(4), "different seeds, same weights");
}

#[wasm_bindgen_test(unsupported = test)]
fn nan_guard_stops_training_and_keeps_the_last_good_weights() {
    let mut ppo = small_ppo(false, 1);
    ppo.train_for(64).unwrap(); // one good update
    let good = ppo.params().flat_values().unwrap();
    ppo.collect(u64::MAX).unwrap();
    // Finite but enormous rewards overflow the returns to infinity inside the loss.
    let rewards = vec![3.0e38f32; ppo.rollout().len()];
    let err = ppo.update(&rewards).unwrap_err();
    assert!(matches!(err, AgentError::Diverged { .. }), "{err}");
    assert!(err.to_string().contains("last good weights are kept"), "{err}");
    assert!(ppo.params().flat_values().unwrap() == good, "weights must be those of the last good update");
    assert!(matches!(ppo.train_for(64), Err(AgentError::Diverged { .. })), "training stays stopped");
    // NaN rewards are refused before any computation.
    let mut ppo = small_ppo(false, 1);
    ppo.collect(u64::MAX).unwrap();
    let before = ppo.params().flat_values().unwrap();
    let mut rewards = vec![0.0f32; ppo.rollout().len()];
    rewards[5] = f32::NAN;
    assert!(matches!(ppo.update(&rewards), Err(AgentError::Diverged { .. })));
    assert!(ppo.params().flat_values().unwrap() == before);
}

#[wasm_bindgen_test(unsupported = test)]
fn ppo_update_takes_injected_rewards() {
    // Two identical agents, identical rollouts, different rewards -> different weights.
    let (mut a, mut b) = (small_ppo(false, 2), small_ppo(false, 2));
    a.collect(u64::MAX).unwrap();
    b.collect(u64::MAX).unwrap();
    let n = a.rollout().len();
    a.update(&vec![1.0; n]).unwrap();
    b.update(&(0..n).map(|i| if i % 2 == 0 { 1.0 } else { -1.0 }).collect::<Vec<_>>()).unwrap();
    assert!(a.params().flat_values().unwrap() != b.params().flat_values().unwrap());
    // A partial rollout or a wrong reward count is refused.
    let mut c = small_ppo(false, 2);
    c.collect(4).unwrap();
    assert!(matches!(c.update(&[0.0; 4]), Err(AgentError::Unsupported(_))));
}

#[wasm_bindgen_test(unsupported = test)]
fn checkpoints_round_trip_through_bytes_and_by_name() {
    let obs: Obs = [0.1, 0.9, -0.2, -0.3, 0.05, 0.0, 0.0, 0.0];
    for continuous in [false, true] {
        let mut trained = small_ppo(continuous, 5);
        trained.train_for(64).unwrap();
        let bytes = trained.save().unwrap();
        let mut fresh = small_ppo(continuous, 6);
        assert_ne!(fresh.policy_view(&obs).unwrap(), trained.policy_view(&obs).unwrap());
        fresh.load(&bytes).unwrap();
        assert_eq!(fresh.policy_view(&obs).unwrap(), trained.policy_view(&obs).unwrap());
        let mut rebuilt = agents::load_agent(&bytes, None).unwrap();
        assert_eq!(rebuilt.policy_view(&obs).unwrap(), trained.policy_view(&obs).unwrap());
        assert_eq!(rebuilt.act(&obs, true).unwrap(), trained.act(&obs, true).unwrap());
        let header = agents::read_checkpoint_header(&bytes).unwrap();
        assert_eq!((header.agent.as_str(), header.env_steps, header.env.continuous), ("ppo", 64, continuous));
    }
    let dqn = Dqn::new(DqnConfig { hidden: vec![8], ..DqnConfig::default() }, discrete(), 0).unwrap();
    let view = dqn.policy_view(&obs).unwrap();
    assert_eq!(view.q_values.as_ref().map(|q| q.len()), Some(4));
    let rebuilt = agents::load_agent(&dqn.save().unwrap(), None).unwrap();
    assert_eq!(rebuilt.policy_view(&obs).unwrap(), view);
}

#[wasm_bindgen_test(unsupported = test)]
fn loading_a_foreign_or_misshapen_checkpoint_fails_and_keeps_the_weights() {
    let obs: Obs = [0.0; 8];
    let mut ppo = small_ppo(false, 0);
    let before = ppo.policy_view(&obs).unwrap();
    let dqn = Dqn::new(DqnConfig { hidden: vec![8], ..DqnConfig::default() }, discrete(), 0).unwrap();
    let err = ppo.load(&dqn.save().unwrap()).unwrap_err();
    assert!(matches!(err, AgentError::WrongAgent { ref found, .. } if found == "dqn"), "{err}");
    let wide = Ppo::new(PpoConfig { hidden: vec![32, 64], n_envs: 2, n_steps: 32, batch_size: 16, ..PpoConfig::default() }, discrete(), 0).unwrap();
    let err = ppo.load(&wide.save().unwrap()).unwrap_err();
    assert!(
        matches!(err, AgentError::Checkpoint(CheckpointError::Shape { ref name, .. }) if name == "actor.0.weight"),
        "{err}"
    );
    let err = ppo.load(&[1, 2, 3]).unwrap_err();
    assert!(matches!(err, AgentError::Checkpoint(CheckpointError::Malformed { .. })), "{err}");
    assert_eq!(ppo.policy_view(&obs).unwrap(), before);
}

// Learning on each agent's default configuration, over several seeds: tests/learning.rs.
