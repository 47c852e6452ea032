//! Imitation learners: GAIL's discriminator and its BC start, GCSL's relabelling (their learning
//! over several seeds: tests/learning.rs).

use lunar_lab::env::{Action, Config, random_action};
use lunar_lab::rng::Rng;
use wasm_bindgen_test::wasm_bindgen_test;

// Learning on each agent's default configuration, over several seeds: tests/learning.rs.

// ---------------------------------------------------------------------------------------------
// GAIL

/// Five heuristic episodes recorded with `lunar demos record --expert heuristic --episodes 5`.
const EXPERT_FIXTURE: &[u8] = include_bytes!("fixtures/il_expert5.safetensors");

/// Held-out figures of a discriminator trained to tell heuristic pairs from random ones, both flown
/// on the env that runs (a recorded fixture would go stale when the env's dynamics change).
struct Separation {
    /// The mean of the two recalls: 0.5 for a constant answer or an untrained net, whatever the
    /// classes' sizes (pooled accuracy would reward leaning to the larger class).
    balanced: f32,
    expert_recall: f32,
    random_recall: f32,
    /// The random recall on the pairs of each random flight's first 30 steps, near the spawn.
    random_recall_early: f32,
}

/// One measurement's seeds, all from `k`: the expert's flights (8, two held out), the random
/// flights (20, four held out) and their actions, the net's initialisation and its minibatches.
fn discriminator_separation(k: u64) -> Separation {
    use lunar_lab::agents::gail::Discriminator;
    use lunar_lab::demos::{ActionSpace, Source, record, record_heuristic};

    let expert_seeds: Vec<u64> = (10 * k..10 * k + 8).collect();
    let random_seeds: Vec<u64> = (1_000_000 + 20 * k..1_000_000 + 20 * k + 20).collect();
    let expert = record_heuristic(&Config::default(), &expert_seeds).unwrap();
    let mut rng = Rng::new(300 + k);
    let random = record(&Config::default(), &random_seeds, Source::Agent("random".into()), |_| random_action(&mut rng, false)).unwrap();
    let (e_train, e_test) = expert.episodes().split_at(6);
    let (r_train, r_test) = random.episodes().split_at(16);
    let pairs = |eps: &[lunar_lab::demos::Episode]| -> Vec<([f32; 8], Action, usize)> {
        eps.iter().flat_map(|e| e.obs.iter().copied().zip(e.actions.iter().copied()).enumerate().map(|(t, (o, a))| (o, a, t))).collect()
    };
    let (e_train, e_test, r_train, r_test) = (pairs(e_train), pairs(e_test), pairs(r_train), pairs(r_test));

    let mut init = Rng::new(100 + k);
    let mut d = Discriminator::new(ActionSpace::Discrete, &[64, 64], 1e-3, &mut init).unwrap();
    let mut pick = Rng::new(200 + k);
    for _ in 0..1500 {
        let eb: Vec<usize> = (0..128).map(|_| pick.below(e_train.len() as u64) as usize).collect();
        let rb: Vec<usize> = (0..128).map(|_| pick.below(r_train.len() as u64) as usize).collect();
        d.train_step(eb.iter().map(|&i| (&e_train[i].0, &e_train[i].1)), rb.iter().map(|&i| (&r_train[i].0, &r_train[i].1)))
            .unwrap();
    }
    let e = d.logits(e_test.iter().map(|(o, a, _)| (o, a))).unwrap();
    let r = d.logits(r_test.iter().map(|(o, a, _)| (o, a))).unwrap();
    let expert_recall = e.iter().filter(|&&l| l > 0.0).count() as f32 / e.len() as f32;
    let random_recall = r.iter().filter(|&&l| l <= 0.0).count() as f32 / r.len() as f32;
    let early: Vec<f32> = r_test.iter().zip(&r).filter(|((_, _, t), _)| *t < 30).map(|(_, &l)| l).collect();
    let random_recall_early = early.iter().filter(|&&l| l <= 0.0).count() as f32 / early.len() as f32;
    // The reward -log(1 - D) is higher on expert pairs.
    let mean = |v: Vec<f32>| v.iter().sum::<f32>() / v.len() as f32;
    let re = mean(d.rewards(e_test.iter().map(|(o, a, _)| (o, a))).unwrap());
    let rr = mean(d.rewards(r_test.iter().map(|(o, a, _)| (o, a))).unwrap());
    assert!(re > rr && rr >= 0.0, "k={k}: expert reward {re}, random reward {rr}");
    Separation { balanced: (expert_recall + random_recall) / 2.0, expert_recall, random_recall, random_recall_early }
}

#[wasm_bindgen_test(unsupported = test)]
fn discriminator_separates_expert_from_random_pairs() {
    // Bars from `discriminator_separation_benchmark` (seeds k = 1..15, run before these k =
    // 100..104), each its minimum over the fifteen rounded down: balanced 0.837-0.978, expert
    // recall 0.781-1.000, random recall 0.727-1.000 on the env with Box2D's contact rules. If the
    // test's five runs come from the same distribution, their median falls below the fifteen's
    // minimum only when the three lowest of all twenty are test runs:
    // C(5,3)/C(20,3) < 1 % per figure. A constant answer or an untrained net scores 0.5 balanced.
    const BALANCED_BAR: f32 = 0.83;
    const EXPERT_RECALL_BAR: f32 = 0.78;
    const RANDOM_RECALL_BAR: f32 = 0.72;
    let runs: Vec<Separation> = (100..105).map(discriminator_separation).collect();
    let median = |f: fn(&Separation) -> f32| lunar_lab::stats::median(&runs.iter().map(|s| f(s) as f64).collect::<Vec<_>>()).unwrap() as f32;
    let figure = |f: fn(&Separation) -> f32| (median(f), runs.iter().map(|s| format!("{:.3}", f(s))).collect::<Vec<_>>().join(" "));
    let (balanced, all_balanced) = figure(|s| s.balanced);
    let (expert_recall, all_expert) = figure(|s| s.expert_recall);
    let (random_recall, all_random) = figure(|s| s.random_recall);
    println!("balanced {all_balanced}, expert recall {all_expert}, random recall {all_random}");
    assert!(
        balanced >= BALANCED_BAR && expert_recall >= EXPERT_RECALL_BAR && random_recall >= RANDOM_RECALL_BAR,
        "medians of five: balanced accuracy {balanced:.3} ({all_balanced}), expert recall {expert_recall:.3} ({all_expert}), random recall {random_recall:.3} ({all_random})"
    );
}

/// The benchmark the bars above come from: fifteen measurements on seeds disjoint from the test's.
/// `cargo test --test il -- --ignored discriminator_separation_benchmark --nocapture`
#[test]
#[ignore]
fn discriminator_separation_benchmark() {
    for k in 1..=15 {
        let s = discriminator_separation(k);
        println!(
            "k={k}: balanced {:.3} expert recall {:.3} random recall {:.3} (first 30 steps {:.3})",
            s.balanced, s.expert_recall, s.random_recall, s.random_recall_early
        );
    }
}

/// A discriminator step that would leave it non-finite trips GAIL's divergence guard: training
/// stops for good with an error that says so, and the weights stay those from before that step,
/// also in the file saved after it.
#[wasm_bindgen_test(unsupported = test)]
fn a_diverging_discriminator_stops_gail_for_good_and_keeps_the_last_good_weights() {
    use lunar_lab::agents::{self, AgentError, AgentSetup, build_agent};
    // A step size of 1e38 sends the first discriminator step's new values to infinity.
    let config = r#"{"ppo": {"total_steps": 512, "n_envs": 2, "n_steps": 32, "batch_size": 32, "n_epochs": 1, "hidden": [8]},
                     "disc_hidden": [8], "disc_batch_size": 32, "disc_learning_rate": 1e38, "bc_init": false}"#;
    let setup = AgentSetup { config_json: Some(config.into()), demos: Some(EXPERT_FIXTURE.to_vec()), ..AgentSetup::new("gail", Config::default(), 0) };
    let mut gail = build_agent(&setup).unwrap();
    let before = gail.weights().flat_values().unwrap();
    let err = gail.train_for(64).unwrap_err();
    assert!(matches!(err, AgentError::Diverged { .. }), "{err}");
    let message = err.to_string();
    assert!(message.contains("the discriminator's") && message.contains("the last good weights are kept"), "{message}");
    assert!(gail.weights().flat_values().unwrap() == before, "the weights are those from before the failed step");
    assert!(matches!(gail.train_for(64), Err(AgentError::Diverged { .. })), "training stays stopped");
    let obs = lunar_lab::env::LunarLander::new(Config::default()).unwrap().reset(0);
    assert!(gail.act(&obs, true).is_ok() && gail.save().is_ok(), "the last good weights still fly and save");
    // What `lunar train` saves on the error holds those weights.
    let saved = agents::load_agent(&gail.save_state().unwrap(), None).unwrap();
    assert!(saved.weights().flat_values().unwrap() == before);
}

#[wasm_bindgen_test(unsupported = test)]
fn gail_generator_starts_from_the_bc_clone_before_any_env_step() {
    use lunar_lab::agents::Agent;
    use lunar_lab::agents::gail::{Gail, GailConfig};
    use lunar_lab::demos::Demonstrations;

    let expert = Demonstrations::from_safetensors(EXPERT_FIXTURE).unwrap();
    let agreement = |gail: &mut Gail| {
        let pairs: Vec<_> = expert.pairs().map(|(o, a)| (*o, *a)).collect();
        let same = pairs.iter().filter(|(o, a)| gail.act(o, true).unwrap() == *a).count();
        same as f32 / pairs.len() as f32
    };
    let mut gail = Gail::new(GailConfig::default(), Config::default(), &expert, 0).unwrap();
    let before = agreement(&mut gail);
    let mut calls = 0;
    // Budget 1: one BC chunk per call while cloning, then a single vector step of the envs.
    while gail.train_for(1).unwrap().env_steps == 0 {
        calls += 1;
        assert!(calls < 1000, "the BC pre-training never finished");
    }
    let after = agreement(&mut gail);
    eprintln!("GAIL actor agreement with the expert: {before:.3} untrained, {after:.3} after the BC start");
    // Measured: 0.267 untrained (a near-uniform policy's argmax), 0.880 after the clone.
    assert!(after >= 0.8 && after > before + 0.3, "agreement with the expert {before:.2} -> {after:.2}");

    // Without bc_init the first call already steps the envs and the actor stays untrained.
    let mut plain = Gail::new(GailConfig { bc_init: false, ..GailConfig::default() }, Config::default(), &expert, 0).unwrap();
    assert!(plain.train_for(1).unwrap().env_steps > 0);
    let plain_agreement = agreement(&mut plain);
    eprintln!("without bc_init: {plain_agreement:.3}");
    assert!(plain_agreement < 0.6);
}

// ---------------------------------------------------------------------------------------------
// GCSL

#[wasm_bindgen_test(unsupported = test)]
fn relabelling_uses_the_later_state_as_goal_and_the_gap_as_horizon() {
    use lunar_lab::agents::gcsl::{GoalSpace, relabel, sample_relabelled};
    use lunar_lab::demos::{Episode, Source};

    // States whose components encode the step index, so every relabelled field is checkable.
    let state = |t: usize| -> [f32; 8] {
        let t = t as f32;
        [t, 10.0 + t, 20.0 + t, 30.0 + t, 40.0 + t, 50.0 + t, (t >= 4.0) as u8 as f32, (t >= 5.0) as u8 as f32]
    };
    let episode = Episode::from_source(
        Source::Human,
        0,
        (0..5).map(state).collect(),
        (0..5).map(|t| Action::Discrete((t % 4) as u8)).collect(),
        vec![0.0; 5],
        state(5),
        true,
        false,
        None,
    );
    let r = relabel(&episode, 1, 4, GoalSpace::PositionAngleLegs);
    assert_eq!(r.state, state(1));
    assert_eq!(r.action, Action::Discrete(1));
    assert_eq!(r.goal, vec![4.0, 14.0, 44.0, 1.0, 0.0], "(x, y, angle, legs) of s_4");
    assert_eq!(r.horizon, 3);
    let last = relabel(&episode, 4, 5, GoalSpace::Position);
    assert_eq!((last.goal, last.horizon), (vec![5.0, 15.0], 1), "t2 = len is the final observation");
    assert_eq!(relabel(&episode, 0, 2, GoalSpace::Full).goal, state(2).to_vec());

    let mut rng = Rng::new(5);
    let mut seen_final = false;
    for _ in 0..500 {
        let r = sample_relabelled(&episode, GoalSpace::Position, &mut rng);
        let t1 = r.state[0] as usize;
        let t2 = r.goal[0] as usize;
        assert!(t1 < t2 && t2 <= 5 && r.horizon == t2 - t1);
        assert_eq!(r.action, episode.actions[t1]);
        seen_final |= t2 == 5;
    }
    assert!(seen_final);

    // final_goal_share 1: every goal is the final state, reached len - t1 steps later.
    use lunar_lab::agents::gcsl::sample_relabelled_mixed;
    let mut uniform_seen_inner = false;
    for _ in 0..200 {
        let r = sample_relabelled_mixed(&episode, GoalSpace::Position, 1.0, &mut rng);
        let t1 = r.state[0] as usize;
        assert_eq!((r.goal[0], r.horizon), (5.0, 5 - t1));
        uniform_seen_inner |= sample_relabelled_mixed(&episode, GoalSpace::Position, 0.0, &mut rng).goal[0] < 5.0;
    }
    assert!(uniform_seen_inner, "share 0 keeps the paper's uniform t2");
}

