//! DQN's sample-efficiency options: the sum tree under prioritized replay, the sampling
//! proportions and importance weights of prioritized replay (Schaul et al. 2016), n-step returns
//! against a hand-computed episode, exact resume with both on, state files from before them, and
//! bad hyperparameters.

use candle_core::Tensor;
use lunar_lab::agents::dqn::{NStepQueue, NStepTransition, Priorities, annealed_beta, importance_weights, n_step_td_target};
use lunar_lab::agents::sum_tree::SumTree;
use lunar_lab::agents::{self, Agent, AgentError, AgentSetup, Dqn, DqnConfig, build_agent, registry};
use lunar_lab::env::{self, OBS_DIM, Obs};
use lunar_lab::nn::DEVICE;
use lunar_lab::rng::Rng;
use wasm_bindgen_test::wasm_bindgen_test;

// ---- sum tree ------------------------------------------------------------------------------

#[wasm_bindgen_test(unsupported = test)]
fn the_sum_tree_total_is_the_sum_of_its_leaves_after_random_updates() {
    // 1000 leaves: not a power of two, so the padding leaves are exercised.
    let mut tree = SumTree::new(1000);
    let mut leaves = vec![0.0f64; 1000];
    let mut rng = Rng::new(3);
    for round in 0..20 {
        for _ in 0..250 {
            let i = rng.below(1000) as usize;
            // A quarter of the updates set a leaf to 0 (a slot not yet filled, or reset).
            let p = if rng.below(4) == 0 { 0.0 } else { rng.uniform_f64(0.0, 10.0) };
            tree.set(i, p);
            leaves[i] = p;
        }
        let naive: f64 = leaves.iter().sum();
        assert!((tree.total() - naive).abs() <= 1e-12 * naive, "round {round}: total {} != sum of leaves {naive}", tree.total());
        assert!(leaves.iter().enumerate().all(|(i, &p)| tree.get(i) == p), "round {round}: a leaf lost its value");
    }
    // Rebuilt from its leaves, it is the same tree, bit for bit (what a resumed run relies on).
    let mut rebuilt = SumTree::new(1000);
    rebuilt.rebuild(tree.leaves(1000));
    assert_eq!(rebuilt, tree);
}

/// The leaf whose interval [p_0 + ... + p_{i-1}, p_0 + ... + p_i) holds `prefix`, by a linear scan.
fn leaf_by_scan(leaves: &[f64], prefix: f64) -> usize {
    let mut sum = 0.0;
    for (i, &p) in leaves.iter().enumerate() {
        sum += p;
        if prefix < sum {
            return i;
        }
    }
    unreachable!("prefix {prefix} past the total {sum}")
}

#[wasm_bindgen_test(unsupported = test)]
fn a_prefix_sum_lands_in_the_leaf_whose_interval_holds_it() {
    // Integer priorities and half-integer prefixes: every sum is exact, so the tree and the scan
    // must agree exactly, boundaries included.
    let mut rng = Rng::new(11);
    for capacity in [1, 2, 7, 64, 300] {
        let mut tree = SumTree::new(capacity);
        let leaves: Vec<f64> = (0..capacity).map(|_| rng.below(5) as f64).collect();
        let mut leaves = leaves;
        leaves[capacity - 1] += 1.0; // at least one leaf with a priority
        for (i, &p) in leaves.iter().enumerate() {
            tree.set(i, p);
        }
        let total = tree.total();
        assert_eq!(total, leaves.iter().sum::<f64>());
        for k in 0..(2.0 * total) as u64 {
            let prefix = k as f64 / 2.0;
            let found = tree.find(prefix);
            assert_eq!(found, leaf_by_scan(&leaves, prefix), "capacity {capacity}, prefix {prefix}");
            assert!(leaves[found] > 0.0, "a leaf of priority 0 was found");
        }
        // At or past the total (rounding in a caller's arithmetic): the last leaf with a priority.
        let last = leaves.iter().rposition(|&p| p > 0.0).unwrap();
        assert_eq!(tree.find(total), last);
        assert_eq!(tree.find(total * 1.5), last);
    }
}

// ---- prioritized sampling ------------------------------------------------------------------

#[wasm_bindgen_test(unsupported = test)]
fn prioritized_sampling_follows_the_priorities_within_statistical_bounds() {
    // Ten slots with TD errors 1..10, alpha 0.6: P(i) = (|d_i| + eps)^0.6 / sum_k (|d_k| + eps)^0.6.
    let (alpha, eps) = (0.6, 1e-6);
    let mut priorities = Priorities::new(16, alpha, eps);
    let slots: Vec<usize> = (0..10).collect();
    for &s in &slots {
        priorities.stored(s);
    }
    let errors: Vec<f32> = (1..=10).map(|d| if d % 2 == 0 { d as f32 } else { -(d as f32) }).collect();
    assert!(priorities.update(&slots, &errors));
    let weight = |d: f64| (d + eps).powf(alpha);
    let norm: f64 = (1..=10).map(|d| weight(d as f64)).sum();
    for (s, d) in (1..=10).enumerate() {
        let expected = weight(d as f64) / norm;
        assert!((priorities.probability(s) - expected).abs() < 1e-12, "slot {s}: P = {} vs {expected}", priorities.probability(s));
    }

    // Bound: over N draws, drawn independently, slot i's count is Binomial(N, P_i) with standard
    // deviation sd_i = sqrt(N P_i (1 - P_i)). Stratified sampling (one draw from each of B equal
    // parts of the total) only lowers that variance: within a batch, slot i's count is a sum of B
    // Bernoulli(q_j) with mean (1/B) sum q_j = P_i, and sum q_j (1 - q_j) <= B P_i (1 - P_i) by
    // concavity. So |count_i - N P_i| <= 5 sd_i fails by chance with probability < 6e-7 per slot
    // (normal approximation, N P_i > 10^4 here); the seed is fixed, so the test is deterministic.
    // A uniform sampler misses slot 9's share (0.16 vs 0.1) by ~ 100 sd and fails it.
    let (batch, batches) = (32, 4000);
    let n = (batch * batches) as f64;
    let mut counts = [0u64; 16];
    let mut rng = Rng::new(5);
    for _ in 0..batches {
        for slot in priorities.sample(batch, &mut rng) {
            counts[slot] += 1;
        }
    }
    assert!(counts[10..].iter().all(|&c| c == 0), "an empty slot was drawn: {counts:?}");
    for s in 0..10 {
        let p = priorities.probability(s);
        let sd = (n * p * (1.0 - p)).sqrt();
        let off = (counts[s] as f64 - n * p).abs();
        assert!(off <= 5.0 * sd, "slot {s}: drawn {} times, expected {:.0} ± {:.0} (5 sd)", counts[s], n * p, 5.0 * sd);
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn a_new_transition_gets_the_largest_priority_seen() {
    let mut priorities = Priorities::new(4, 0.5, 0.5);
    priorities.stored(0);
    assert_eq!(priorities.tree().get(0), 1.0, "before any replay the largest priority is 1");
    assert!(priorities.update(&[0], &[-8.5]));
    priorities.stored(1);
    assert_eq!(priorities.tree().get(1), 3.0, "(|-8.5| + 0.5)^0.5");
    // A smaller error later does not lower the largest priority.
    assert!(priorities.update(&[0], &[1.5]));
    assert_eq!(priorities.tree().get(0), 2f64.sqrt());
    priorities.stored(2);
    assert_eq!(priorities.tree().get(2), 3.0);
    assert!(!priorities.update(&[2], &[f32::NAN]), "a non-finite TD error is refused");
}

#[wasm_bindgen_test(unsupported = test)]
fn importance_weights_are_normalised_by_their_maximum_and_beta_anneals_to_one() {
    // w_i = (N P_i)^-beta / max_j w_j, N = 10: (1, 2, 4)^-0.5 = 1, 0.7071, 0.5.
    let w = importance_weights(&[0.1, 0.2, 0.4], 10, 0.5);
    let expected = [1.0, 1.0 / 2f32.sqrt(), 0.5];
    for (a, b) in w.iter().zip(expected) {
        assert!((a - b).abs() < 1e-6, "{w:?} vs {expected:?}");
    }
    // Rarer draws weigh more; the largest is exactly 1 whatever the batch.
    let w = importance_weights(&[0.3, 0.05, 0.3], 7, 0.8);
    assert_eq!(w[1], 1.0);
    assert!((w[0] / w[1] - (0.05f32 / 0.3).powf(0.8)).abs() < 1e-6, "{w:?}");
    // beta = 0: no correction.
    assert!(importance_weights(&[0.5, 0.01], 3, 0.0).iter().all(|&x| x == 1.0));

    assert_eq!(annealed_beta(0, 1000, 0.4), 0.4);
    assert!((annealed_beta(500, 1000, 0.4) - 0.7).abs() < 1e-12);
    assert_eq!(annealed_beta(1000, 1000, 0.4), 1.0);
    assert_eq!(annealed_beta(5000, 1000, 0.4), 1.0, "beta stays 1 past the budget");

    // The agent's beta follows its env steps.
    let config = DqnConfig { prioritized: true, per_beta0: 0.2, total_steps: 400, hidden: vec![8], batch_size: 8, buffer_size: 100, ..DqnConfig::default() };
    let mut dqn = Dqn::new(config, env::Config::default(), 1).unwrap();
    assert_eq!(dqn.beta(), 0.2);
    dqn.train_for(100).unwrap();
    assert!((dqn.beta() - 0.4).abs() < 1e-12, "after 100 of 400 steps beta is 0.2 + 0.25 * 0.8, got {}", dqn.beta());
}

// ---- n-step returns ------------------------------------------------------------------------

fn state(k: usize) -> Obs {
    [k as f32; OBS_DIM]
}

/// A five-step episode s0 .. s5 with rewards 1 .. 5, ended at the fifth step by `terminated` or
/// `truncated`, through a queue of n = 3, gamma = 0.5; what it stores, in order.
fn five_step_episode(terminated: bool) -> (Vec<NStepTransition>, Vec<usize>) {
    let mut queue = NStepQueue::new(3, 0.5);
    let mut stored = Vec::new();
    let mut pending = Vec::new();
    for t in 0..5 {
        let last = t == 4;
        queue.push(&state(t), t as u32 % 4, (t + 1) as f32, &state(t + 1), last && terminated, last && !terminated, |tr| stored.push(tr));
        pending.push(queue.pending());
    }
    (stored, pending)
}

#[wasm_bindgen_test(unsupported = test)]
fn n_step_returns_match_a_hand_computed_episode() {
    let t = |s: usize, ret: f32, next: usize, terminated: bool, steps: u32| NStepTransition {
        obs: state(s),
        action: s as u32 % 4,
        ret,
        next_obs: state(next),
        terminated,
        steps,
    };
    // n = 3, gamma = 0.5, rewards 1 2 3 4 5:
    //   s0: 1 + 0.5*2 + 0.25*3 = 2.75 -> s3      s1: 2 + 0.5*3 + 0.25*4 = 4.5 -> s4
    // the episode ends at s5 inside the window of s2, s3 and s4:
    //   s2: 3 + 0.5*4 + 0.25*5 = 6.25 (3 steps)  s3: 4 + 0.5*5 = 6.5 (2)  s4: 5 (1)
    let (stored, pending) = five_step_episode(true);
    assert_eq!(
        stored,
        [t(0, 2.75, 3, false, 3), t(1, 4.5, 4, false, 3), t(2, 6.25, 5, true, 3), t(3, 6.5, 5, true, 2), t(4, 5.0, 5, true, 1)]
    );
    assert_eq!(pending, [1, 2, 2, 2, 0], "n - 1 steps wait mid-episode, none after its end");
    // Truncated by the time limit instead: the same returns, but the last three bootstrap from s5.
    let (stored, _) = five_step_episode(false);
    assert_eq!(
        stored,
        [t(0, 2.75, 3, false, 3), t(1, 4.5, 4, false, 3), t(2, 6.25, 5, false, 3), t(3, 6.5, 5, false, 2), t(4, 5.0, 5, false, 1)]
    );

    // The targets of those truncated transitions: y = R + gamma^m * max_a Q_target(s', a).
    let q_next = Tensor::from_vec(vec![1.0f32, 4.0, 2.0, 0.0, 8.0, 3.0, 0.0, 0.0, -2.0, 2.0, 1.0, 0.0], (3, 4), &DEVICE).unwrap();
    let returns = Tensor::from_vec(vec![6.25f32, 6.5, 5.0], 3, &DEVICE).unwrap();
    let not_terminal = Tensor::from_vec(vec![0.0f32, 0.0, 0.0], 3, &DEVICE).unwrap();
    let discounts = Tensor::from_vec(vec![0.125f32, 0.25, 0.5], 3, &DEVICE).unwrap();
    let y = n_step_td_target(&q_next, &q_next, &returns, &not_terminal, &discounts, false).unwrap().to_vec1::<f32>().unwrap();
    assert_eq!(y, [6.25 + 0.125 * 4.0, 6.5 + 0.25 * 8.0, 5.0 + 0.5 * 2.0]);
    // Terminated: no bootstrap at all.
    let terminal = Tensor::from_vec(vec![1.0f32, 1.0, 1.0], 3, &DEVICE).unwrap();
    let y = n_step_td_target(&q_next, &q_next, &returns, &terminal, &discounts, true).unwrap().to_vec1::<f32>().unwrap();
    assert_eq!(y, [6.25, 6.5, 5.0]);
}

#[wasm_bindgen_test(unsupported = test)]
fn a_one_step_queue_stores_every_step_as_it_is() {
    let mut queue = NStepQueue::new(1, 0.99);
    for t in 0..4 {
        let mut stored = Vec::new();
        queue.push(&state(t), 2, 0.1 * t as f32, &state(t + 1), t == 3, false, |tr| stored.push(tr));
        let expected = NStepTransition { obs: state(t), action: 2, ret: 0.1 * t as f32, next_obs: state(t + 1), terminated: t == 3, steps: 1 };
        assert_eq!(stored, [expected]);
        assert_eq!(queue.pending(), 0);
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn the_agents_buffer_holds_n_step_returns() {
    let config = DqnConfig { n_step: 3, total_steps: 600, hidden: vec![8], batch_size: 8, buffer_size: 1000, learning_starts: 100, ..DqnConfig::default() };
    let mut dqn = Dqn::new(config, env::Config::default(), 2).unwrap();
    let progress = dqn.train_for(600).unwrap();
    let ends = progress.episodes.len();
    assert!(ends >= 2, "the test needs finished episodes, got {ends}");
    let buffer = dqn.buffer();
    let steps: Vec<u32> = (0..buffer.len()).map(|i| buffer.steps(i).unwrap()).collect();
    // Every episode end leaves one 2-step and one 1-step return (episodes are longer than 3
    // steps); all others sum 3 rewards; the up to 2 steps of the running episode wait.
    assert_eq!(steps.iter().filter(|&&s| s == 1).count(), ends);
    assert_eq!(steps.iter().filter(|&&s| s == 2).count(), ends);
    assert!(steps.iter().all(|&s| (1..=3).contains(&s)));
    assert!((598..=600).contains(&buffer.len()), "{} stored of 600 steps", buffer.len());
    // Transitions are stored in the order of their first step. A 3-step return from s_t ends
    // at s_(t+3), the first state of the transition 3 slots later, unless the episode ended at
    // step t+2 (then s_(t+2)'s return would sum 1 reward).
    let mut checked = 0;
    for i in 0..buffer.len().saturating_sub(3) {
        if steps[i] == 3 && steps[i + 2] >= 2 {
            let (_, _, _, next, _) = buffer.get(i).unwrap();
            let (later, _, _, _, _) = buffer.get(i + 3).unwrap();
            assert_eq!(next, later, "slot {i}: s_(t+3) is where slot {}'s step starts", i + 3);
            checked += 1;
        }
    }
    assert!(checked > 500, "only {checked} transitions checked");
}

// ---- resume --------------------------------------------------------------------------------

const SAMPLE_EFFICIENT: &str = r#"{"total_steps": 3000, "hidden": [32], "batch_size": 32, "buffer_size": 2000, "learning_starts": 200,
    "target_update_interval": 100, "n_step": 3, "prioritized": true, "per_alpha": 0.6, "per_beta0": 0.4}"#;

fn build(name: &str, config: &str) -> Box<dyn Agent> {
    build_agent(&AgentSetup { config_json: Some(config.into()), ..AgentSetup::new(name, env::Config::default(), 7) }).unwrap()
}

fn train_until(agent: &mut dyn Agent, at: u64, chunk: u64) {
    while agent.progress().done < at && !agent.progress().finished {
        agent.train_for(chunk).unwrap();
    }
}

/// N steps, save, resume, M more == N + M straight, the weights bit for bit.
fn resumes_exactly(name: &str, config: &str, split: u64, chunk: u64) {
    let mut straight = build(name, config);
    train_until(straight.as_mut(), u64::MAX, chunk);

    let mut first = build(name, config);
    train_until(first.as_mut(), split, chunk);
    let state = first.save_state().unwrap();
    drop(first);
    let mut resumed = agents::resume(&state, None, None).unwrap();
    train_until(resumed.as_mut(), u64::MAX, chunk);
    assert_eq!(resumed.progress(), straight.progress());
    assert!(resumed.save().unwrap() == straight.save().unwrap(), "{name}: the weights differ from the straight run's");
}

#[wasm_bindgen_test(unsupported = test)]
fn double_dqn_with_prioritized_replay_and_n_step_returns_resumes_exactly() {
    // The split falls mid-episode (n-step steps pending) and after the buffer has wrapped.
    resumes_exactly("ddqn", SAMPLE_EFFICIENT, 2345, 500);
}

#[wasm_bindgen_test(unsupported = test)]
fn dqn_with_n_step_returns_only_resumes_exactly() {
    resumes_exactly("dqn", &SAMPLE_EFFICIENT.replace(r#""prioritized": true"#, r#""prioritized": false"#), 1111, 300);
}

#[wasm_bindgen_test(unsupported = test)]
fn the_state_holds_the_pending_steps_and_the_priorities() {
    let mut dqn = Dqn::new(registry::parse(DqnConfig::default(), SAMPLE_EFFICIENT).unwrap(), env::Config::default(), 7).unwrap();
    dqn.train_for(1234).unwrap();
    let state = dqn.save_state().unwrap();
    let reader = lunar_lab::nn::checkpoint::Reader::new(&state).unwrap();
    let names = reader.names();
    for name in ["state.nstep.obs", "state.nstep.rewards", "state.nstep.actions", "state.replay.steps", "state.per.priorities"] {
        assert!(names.iter().any(|n| n == name), "{name} missing from {names:?}");
    }
    // Without the options, the state is what it was before they existed.
    let mut plain = Dqn::new(DqnConfig { hidden: vec![8], total_steps: 500, buffer_size: 300, batch_size: 8, ..DqnConfig::default() }, env::Config::default(), 7).unwrap();
    plain.train_for(200).unwrap();
    let state = plain.save_state().unwrap();
    let names = lunar_lab::nn::checkpoint::Reader::new(&state).unwrap().names();
    assert!(!names.iter().any(|n| n.contains("nstep") || n.contains("per.") || n.contains("replay.steps")), "{names:?}");
}

/// A Double DQN state saved before n-step returns and prioritized replay existed (hidden [16],
/// batch 16, buffer 500, learning from step 100, target every 50, 1200 steps, seed 7; saved after
/// 700 steps, the buffer wrapped).
const STATE_BEFORE_N_STEP: &[u8] = include_bytes!("fixtures/ddqn_state_before_n_step.safetensors");
const FIXTURE_CONFIG: &str =
    r#"{"total_steps": 1200, "hidden": [16], "batch_size": 16, "buffer_size": 500, "learning_starts": 100, "target_update_interval": 50}"#;

/// Native only: the fixture was saved by a native run, and wasm training sums in another order, so
/// in wasm its first 700 steps and a straight wasm run's already differ in their last bits. The
/// wasm half of this check is the next test: the old file loads and trains on to its end.
#[test]
fn a_state_file_from_before_n_step_returns_resumes_exactly() {
    let mut resumed = agents::resume(STATE_BEFORE_N_STEP, None, None).unwrap();
    assert_eq!(resumed.progress().done, 700);
    train_until(resumed.as_mut(), u64::MAX, 100);
    let mut straight = build("ddqn", FIXTURE_CONFIG);
    train_until(straight.as_mut(), u64::MAX, 100);
    assert_eq!(resumed.progress(), straight.progress());
    assert!(resumed.save().unwrap() == straight.save().unwrap(), "the old state resumed to other weights than a straight run");
}

#[wasm_bindgen_test(unsupported = test)]
fn a_state_file_from_before_n_step_returns_loads_and_trains_to_its_end() {
    let mut resumed = agents::resume(STATE_BEFORE_N_STEP, None, None).unwrap();
    assert_eq!(resumed.progress().done, 700);
    train_until(resumed.as_mut(), u64::MAX, 100);
    let straight = build("ddqn", FIXTURE_CONFIG);
    assert_eq!(resumed.progress().done, 1200);
    assert_eq!(resumed.progress().total, straight.progress().total);
}

// ---- bad input -----------------------------------------------------------------------------

#[wasm_bindgen_test(unsupported = test)]
fn bad_prioritized_replay_and_n_step_settings_are_refused_clearly() {
    let dqn = registry::info("ddqn").unwrap();
    let cases = [
        (r#"{"per_alpha": -0.1}"#, "per_alpha"),
        (r#"{"per_alpha": 1.5}"#, "per_alpha"),
        (r#"{"per_beta0": -1}"#, "per_beta0"),
        (r#"{"per_beta0": 1.01}"#, "per_beta0"),
        (r#"{"per_eps": 0}"#, "per_eps"),
        (r#"{"n_step": 0}"#, "n_step"),
        (r#"{"n_step": 101, "buffer_size": 100, "batch_size": 8}"#, "n_step"),
    ];
    for (json, field) in cases {
        match (dqn.validate)(json) {
            Err(AgentError::Config(e)) => {
                assert_eq!(e.field, field, "{json}");
                let message = e.to_string();
                assert!(message.contains(field), "{json}: the message does not name the field: {message}");
            }
            other => panic!("{json}: expected a config error on {field}, got {other:?}"),
        }
    }
    // NaN cannot be written in JSON; through the struct it is refused as well.
    for config in [DqnConfig { per_alpha: f64::NAN, ..DqnConfig::default() }, DqnConfig { per_beta0: f64::NAN, ..DqnConfig::default() }] {
        assert!(matches!(Dqn::new(config, env::Config::default(), 0), Err(AgentError::Config(_))));
    }
    // The edges are accepted.
    for json in [r#"{"per_alpha": 0, "per_beta0": 1}"#, r#"{"per_alpha": 1, "per_beta0": 0}"#, r#"{"n_step": 100, "buffer_size": 100, "batch_size": 8}"#] {
        assert!((dqn.validate)(json).is_ok(), "{json}");
    }
}

// ---- presets -------------------------------------------------------------------------------

#[wasm_bindgen_test(unsupported = test)]
fn the_rl_zoo_preset_is_the_defaults_and_fast_is_a_valid_other_recipe() {
    for name in ["dqn", "ddqn"] {
        let info = registry::info(name).unwrap();
        assert_eq!(info.presets.first().map(|p| p.name), Some("rl-zoo"), "{name}: the defaults' preset comes first");
        assert_eq!(info.preset("rl-zoo").unwrap(), (info.defaults)(), "{name}: rl-zoo must be exactly the defaults");
        let fast = info.preset("fast").unwrap();
        let config: DqnConfig = registry::parse(DqnConfig::default(), &fast.to_string()).unwrap();
        assert_eq!(config.double_q, name == "ddqn", "{name}: a preset keeps the agent's own double_q");
        assert!(config.n_step > 1 && config.prioritized && config.hidden != DqnConfig::default().hidden);
        let message = info.preset("fastest").unwrap_err().to_string();
        assert!(message.contains("rl-zoo") && message.contains("fast"), "the error lists the presets: {message}");
        // The exported table carries them in full.
        let view = serde_json::to_value(info.view()).unwrap();
        assert_eq!(view["presets"][1]["name"], "fast");
        assert_eq!(view["presets"][1]["config"], fast);
        assert_eq!((view["presets"][0]["page_default"].as_bool(), view["presets"][1]["page_default"].as_bool()), (Some(false), Some(true)), "{name}: the page starts from fast");
    }
    let ppo = registry::info("ppo").unwrap();
    assert_eq!(ppo.preset("rl-zoo").unwrap(), (ppo.defaults)(), "PPO's rl-zoo preset must be exactly its defaults");
    assert!(ppo.presets.iter().any(|p| p.name == "fast" && p.page_default), "the page starts PPO from fast");
    assert!(registry::info("bc").unwrap().preset("fast").is_err(), "an agent without presets has none");
    for agent in registry::REGISTRY {
        assert!(agent.presets.iter().filter(|p| p.page_default).count() <= 1, "{}: one preset at most is the page's default", agent.name);
    }
}

/// Learning from the first step with n-step returns: the buffer's first transition comes only
/// after n − 1 env steps, and the phases due before it have nothing to learn from (a study's
/// trials with `learning_starts` 0 and `n_step` 5 failed here with "needs a non-empty replay
/// buffer"). They are skipped, and gradient steps start with the first stored transition.
#[wasm_bindgen_test(unsupported = test)]
fn n_step_returns_learn_from_the_first_stored_transition_when_learning_starts_at_zero() {
    for (n_step, prioritized) in [(5, false), (3, true)] {
        let config = format!(
            r#"{{"total_steps": 200, "hidden": [16], "batch_size": 8, "buffer_size": 500, "learning_starts": 0, "train_freq": 1,
                "gradient_steps": 1, "n_step": {n_step}, "prioritized": {prioritized}}}"#
        );
        let mut agent = build("ddqn", &config);
        let first = agent.train_for(n_step as u64 - 1).unwrap();
        assert_eq!(first.updates, 0, "n_step {n_step}: no transition stored yet, so no gradient step");
        let more = agent.train_for(1).unwrap();
        assert_eq!(more.updates, 1, "n_step {n_step}: the first stored transition is learnt from at once");
        train_until(agent.as_mut(), u64::MAX, 50);
        assert_eq!(agent.progress().updates, 200 - (n_step as u64 - 1), "n_step {n_step}: one gradient step per env step from then on");
    }
}
