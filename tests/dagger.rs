//! The person as the expert: BC and GAIL learn only from human and expert steps, DAgger improves
//! on its BC start by labelling its own states, and HG-DAgger's `aggregate` takes only the steps a
//! person flew. Short runs (seconds); the DAgger-vs-BC bars are measured by `lunar bench dagger`.

use lunar_lab::agents::bc::{Bc, BcConfig};
use lunar_lab::agents::dagger::{Dagger, DaggerConfig, ExpertKind};
use lunar_lab::agents::gail::{Gail, GailConfig};
use lunar_lab::agents::{Agent, AgentSetup, build_agent, load_agent};
use lunar_lab::demos::{ActionSpace, Actor, Demonstrations, Episode, record_heuristic};
use lunar_lab::env::{self, Action, Config, LunarLander};
use lunar_lab::eval;
use wasm_bindgen_test::wasm_bindgen_test;

/// Steps `from..to` of `ep` marked as a policy's, with actions the expert would not take.
fn with_wrong_policy_steps(mut ep: Episode, from: usize, to: usize) -> Episode {
    for t in from..to.min(ep.len()) {
        let Action::Discrete(a) = ep.actions[t] else { unreachable!() };
        ep.actions[t] = Action::Discrete(3 - a);
        ep.actors[t] = Actor::Policy;
        ep.policy_actions[t] = Some(ep.actions[t]);
    }
    ep
}

/// `ep` without steps `from..to` (the flight as if those steps were never recorded).
fn without_steps(mut ep: Episode, from: usize, to: usize) -> Episode {
    let to = to.min(ep.len());
    ep.obs.drain(from..to);
    ep.actions.drain(from..to);
    ep.rewards.drain(from..to);
    ep.actors.drain(from..to);
    ep.interventions.drain(from..to);
    ep.policy_actions.drain(from..to);
    ep
}

fn bc_weights(demos: &Demonstrations) -> Vec<u8> {
    let config = BcConfig { max_epochs: 4, ..BcConfig::default() };
    let mut bc = Bc::new(config, Config::default(), demos, 3).unwrap();
    bc.train_to_end().unwrap();
    bc.save().unwrap()
}

#[wasm_bindgen_test(unsupported = test)]
fn bc_fits_the_same_with_or_without_a_policys_wrong_steps() {
    let expert = record_heuristic(&Config::default(), &[0, 1, 2, 3, 4]).unwrap();
    let build = |edit: &dyn Fn(Episode) -> Episode| {
        let mut d = Demonstrations::new(ActionSpace::Discrete);
        for (i, ep) in expert.episodes().iter().enumerate() {
            d.push(if i % 2 == 1 { edit(ep.clone()) } else { ep.clone() }).unwrap();
        }
        d
    };
    let with_policy = build(&|ep| with_wrong_policy_steps(ep, 20, 120));
    let without = build(&|ep| without_steps(ep, 20, 120));
    assert!(with_policy.n_steps() > without.n_steps() + 150);
    assert_eq!(with_policy.learnable_steps(), without.n_steps());
    assert_eq!(bc_weights(&with_policy), bc_weights(&without), "the policy's steps changed the fit");

    // The same wrong actions marked as the expert's do change it: the comparison can fail.
    let mut trusted = with_policy.clone();
    trusted.set_actor(Actor::Expert);
    assert_ne!(bc_weights(&trusted), bc_weights(&without));
}

#[wasm_bindgen_test(unsupported = test)]
fn flights_without_a_human_or_expert_step_teach_nothing() {
    let mut only_policy = record_heuristic(&Config::default(), &[0, 1]).unwrap();
    only_policy.set_actor(Actor::Policy);
    assert_eq!(only_policy.learnable_steps(), 0);
    assert!(Bc::new(BcConfig::default(), Config::default(), &only_policy, 0).is_err());
    assert!(Gail::new(GailConfig::default(), Config::default(), &only_policy, 0).is_err());
    assert!(Dagger::new(DaggerConfig::default(), Config::default(), &only_policy, 0).is_err());
    // Excluded flights count as absent.
    let mut excluded = record_heuristic(&Config::default(), &[0]).unwrap();
    excluded.set_included(0, false).unwrap();
    assert!(Bc::new(BcConfig::default(), Config::default(), &excluded, 0).is_err());
}

/// Greedy flights of `agent` on `seeds`: the share of visited states where it picks the
/// heuristic's action (what DAgger fits), and the mean return.
fn on_policy_agreement(agent: &mut dyn Agent, seeds: &[u64]) -> (f32, f32) {
    let mut env = LunarLander::new(Config::default()).unwrap();
    let (mut agreed, mut steps, mut ret) = (0usize, 0usize, 0.0f64);
    for &seed in seeds {
        let mut obs = env.reset(seed);
        loop {
            let a = agent.act(&obs, true).unwrap();
            agreed += usize::from(a == env::heuristic(&obs, false));
            steps += 1;
            let s = env.step(a);
            ret += f64::from(s.reward);
            obs = s.obs;
            if s.terminated || s.truncated {
                break;
            }
        }
    }
    (agreed as f32 / steps as f32, (ret / seeds.len() as f64) as f32)
}

fn small_dagger(expert: ExpertKind, iterations: usize) -> DaggerConfig {
    DaggerConfig { expert, iterations, episodes_per_iteration: 2, updates_per_iteration: 400, ..DaggerConfig::default() }
}

/// One small DAgger run (3 rounds of 2 flights and 400 updates, BC start on the heuristic's
/// flights 0 and 1) from training seed `seed`: its on-policy agreement with the expert before the
/// rounds and after them. Checks the bookkeeping on the way.
fn agreement_before_and_after_the_rounds(seed: u64) -> (f32, f32) {
    let demos = record_heuristic(&Config::default(), &[0, 1]).unwrap();
    let mut dagger = Dagger::new(small_dagger(ExpertKind::Heuristic, 3), Config::default(), &demos, seed).unwrap();
    let seeds = eval::seeds(1_000_000, 8);
    while !dagger.fitted() {
        dagger.train_for(10_000).unwrap();
    }
    assert_eq!(dagger.round(), 0);
    let (start, _) = on_policy_agreement(&mut dagger, &seeds);
    let progress = loop {
        let p = dagger.train_for(10_000).unwrap();
        if p.finished {
            break p;
        }
    };
    let (after, _) = on_policy_agreement(&mut dagger, &seeds);
    assert_eq!((dagger.round(), progress.updates, progress.done, progress.total), (3, 1600, 1600, 1600));
    assert!(progress.env_steps > 0 && dagger.labelled_steps() == progress.env_steps, "every flown state labelled");
    assert_eq!(dagger.aggregate_len() as u64, demos.n_steps() as u64 + progress.env_steps);
    (start, after)
}

/// The benchmark the test below takes its bar from: the same run on training seeds 1..5
/// (`cargo test --test dagger -- --ignored --nocapture agreement_benchmark`).
#[test]
#[ignore = "a benchmark: prints the figures the bar below was derived from"]
fn agreement_benchmark() {
    for seed in 1..=5 {
        let (start, after) = agreement_before_and_after_the_rounds(seed);
        println!("seed {seed}: agreement {start:.3} -> {after:.3}, rise {:.3}", after - start);
    }
}

/// DAgger's rounds label the states its own policy visits, so its agreement with the expert on
/// them rises above its BC start's. Judged on the median rise over training seeds 101..103 (never
/// used by the benchmark) against a bar set from `agreement_benchmark` before these seeds ran.
///
/// Benchmark (seeds 1..5): agreement 0.314 → 0.662, 0.260 → 0.414, 0.363 → 0.673, 0.200 → 0.529,
/// 0.303 → 0.558; rises 0.348, 0.155, 0.310, 0.329, 0.256. Bar: half the smallest rise, 0.077:
/// the rounds must add at least half of what they added on the benchmark's worst seed (no rise at
/// all, what a DAgger that only re-fits its start would show, is 0). The seed-to-seed spread
/// (sd 0.078) is too wide for a "worst − 2 sd" rule to demand any rise from three seeds.
const BAR: f32 = 0.077;
#[wasm_bindgen_test(unsupported = test)]
fn dagger_agrees_with_its_expert_on_its_own_states_more_than_its_bc_start() {
    let mut rises: Vec<f32> = [101, 102, 103]
        .into_iter()
        .map(|seed| {
            let (start, after) = agreement_before_and_after_the_rounds(seed);
            eprintln!("seed {seed}: agreement {start:.3} -> {after:.3}");
            after - start
        })
        .collect();
    rises.sort_by(f32::total_cmp);
    assert!(rises[1] >= BAR, "median rise of on-policy agreement {:.3} (rises {rises:?}) is below the bar {BAR}", rises[1]);
}

/// A flight by a policy with a take-over in the middle and a stretch the heuristic flew.
fn taken_over_flight(seed: u64) -> Demonstrations {
    let mut demos = record_heuristic(&Config::default(), &[seed]).unwrap();
    demos.set_actor(Actor::Policy);
    let mut ep = demos.episodes()[0].clone();
    for t in 10..25 {
        ep.actors[t] = Actor::Human;
        ep.interventions[t] = true;
    }
    for t in 30..33 {
        ep.actors[t] = Actor::Expert;
        ep.policy_actions[t] = None;
    }
    let mut flight = Demonstrations::new(ActionSpace::Discrete);
    flight.push(ep).unwrap();
    flight
}

#[wasm_bindgen_test(unsupported = test)]
fn aggregate_adds_only_the_human_steps_and_retrains() {
    let demos = record_heuristic(&Config::default(), &[0, 1]).unwrap();
    let mut dagger = Dagger::new(small_dagger(ExpertKind::Human, 5), Config::default(), &demos, 0).unwrap();
    while !dagger.train_for(1000).unwrap().finished {}
    let trained = dagger.progress();
    assert_eq!((trained.updates, trained.env_steps), (400, 0), "a human expert flies nothing by itself");
    let before = dagger.aggregate_len();

    let flight = taken_over_flight(7);
    assert_eq!(dagger.aggregate(&flight).unwrap(), 15);
    assert_eq!(dagger.aggregate_len(), before + 15);
    let p = dagger.progress();
    assert!(!p.finished && p.total == 800, "one more round to train: {p:?}");
    while !dagger.train_for(1000).unwrap().finished {}
    assert_eq!((dagger.progress().updates, dagger.round()), (800, 1));

    // Excluded flights and flights without a person's steps add nothing and start no round.
    let mut excluded = taken_over_flight(8);
    excluded.set_included(0, false).unwrap();
    let mut no_human = record_heuristic(&Config::default(), &[9]).unwrap();
    no_human.set_actor(Actor::Policy);
    for set in [excluded, no_human] {
        assert_eq!(dagger.aggregate(&set).unwrap(), 0);
        assert!(dagger.progress().finished && dagger.aggregate_len() == before + 15);
    }
    let continuous = Demonstrations::new(ActionSpace::Continuous);
    assert!(dagger.aggregate(&continuous).is_err(), "another action kind is refused");
}

#[wasm_bindgen_test(unsupported = test)]
fn dagger_builds_by_name_checkpoints_and_takes_a_policy_as_expert() {
    let demos = record_heuristic(&Config::default(), &[0]).unwrap();
    let setup = AgentSetup {
        config_json: Some(r#"{"updates_per_iteration": 50, "iterations": 1, "episodes_per_iteration": 1}"#.into()),
        demos: Some(demos.to_safetensors().unwrap()),
        ..AgentSetup::new("dagger", Config::default(), 1)
    };
    let mut agent = build_agent(&setup).unwrap();
    while !agent.train_for(1000).unwrap().finished {}
    assert_eq!(agent.progress().updates, 100);
    let bytes = agent.save().unwrap();
    let mut copy = load_agent(&bytes, None).unwrap();
    let obs = LunarLander::new(Config::default()).unwrap().reset(3);
    assert_eq!(copy.name(), "dagger");
    assert_eq!(copy.act(&obs, true).unwrap(), agent.act(&obs, true).unwrap());
    assert!(build_agent(&AgentSetup { demos: None, ..setup.clone() }).is_err(), "dagger needs demonstrations");
    let bc_file = {
        let mut bc = Bc::new(BcConfig { max_epochs: 2, ..BcConfig::default() }, Config::default(), &demos, 0).unwrap();
        bc.train_to_end().unwrap();
        bc.save().unwrap()
    };
    assert!(copy.load(&bc_file).is_err(), "a BC file is not a DAgger file");

    // A policy expert: missing until set, then it labels (and flies nothing wrong).
    let mut dagger = Dagger::new(small_dagger(ExpertKind::Policy, 1), Config::default(), &demos, 0).unwrap();
    while !dagger.fitted() {
        dagger.train_for(1000).unwrap();
    }
    let err = dagger.train_for(1000).unwrap_err().to_string();
    assert!(err.contains("none is loaded"), "{err}");
    dagger.set_expert_checkpoint(&bc_file).unwrap();
    while !dagger.train_for(1000).unwrap().finished {}
    assert!(dagger.labelled_steps() > 0 && dagger.round() == 1);
    assert!(dagger.set_expert_checkpoint(b"not a checkpoint").is_err());
    assert!(Dagger::new(DaggerConfig { beta: 1.5, ..DaggerConfig::default() }, Config::default(), &demos, 0).is_err());
}

#[wasm_bindgen_test(unsupported = test)]
fn a_diverging_dagger_stops_for_good_and_keeps_flying() {
    let demos = record_heuristic(&Config::default(), &[0]).unwrap();
    let config = DaggerConfig { learning_rate: 1e38, ..small_dagger(ExpertKind::Heuristic, 2) };
    let mut dagger = Dagger::new(config, Config::default(), &demos, 0).unwrap();
    let err = loop {
        match dagger.train_for(50) {
            Ok(p) => assert!(!p.finished, "a learning rate of 1e38 should diverge"),
            Err(e) => break e,
        }
    };
    assert!(matches!(err, lunar_lab::agents::AgentError::Diverged { .. }), "{err}");
    assert!(matches!(dagger.train_for(50), Err(lunar_lab::agents::AgentError::Diverged { .. })), "stopped for good");
    let obs = LunarLander::new(Config::default()).unwrap().reset(0);
    assert!(dagger.act(&obs, true).is_ok() && dagger.save().is_ok(), "the last good weights still fly and save");
}
