//! A rollout in shards (`rollout_shards`, see `agents::rollout`): one shard trains exactly as the
//! plain unsharded loop written out in this file; for K shards the run is the same whether they
//! are collected one after another, on threads, in chunks of any size, or elsewhere (the page's
//! Web Workers, here `RemoteShard`s) and handed in; a sharded run resumes exactly; a bad segment
//! is refused and changes nothing; and GAIL's generator shards the same way.

use lunar_lab::agents::rollout::{RemoteShard, clip_action};
use lunar_lab::agents::{self, Agent, AgentSetup, Ppo, PpoConfig, Rollout, build_agent};
use lunar_lab::env::{self, Action, VecEnv};
use lunar_lab::nn::{categorical, gaussian};
use lunar_lab::rng::Rng;
use wasm_bindgen_test::wasm_bindgen_test;

const SEED: u64 = 11;

fn config(shards: usize) -> PpoConfig {
    PpoConfig {
        total_steps: 1200,
        n_envs: 5,
        n_steps: 48,
        batch_size: 40,
        n_epochs: 2,
        hidden: vec![16],
        rollout_shards: shards,
        ..PpoConfig::default()
    }
}

fn ppo(shards: usize, continuous: bool) -> Ppo {
    Ppo::new(config(shards), env::Config { continuous, ..env::Config::default() }, SEED).unwrap()
}

/// The bits of every weight.
fn weight_bits(agent: &dyn Agent) -> Vec<u32> {
    agent.weights().flat_values().unwrap().into_iter().map(f32::to_bits).collect()
}

fn bits(xs: &[f32]) -> Vec<u32> {
    xs.iter().map(|x| x.to_bits()).collect()
}

/// The plain unsharded PPO loop, written out: the envs and the action stream seeded as `Ppo::new`
/// seeds them (init and acting RNGs split off the seed's stream, then the envs' seed drawn from
/// it; the rest of the stream samples the actions), every env stepped with an action sampled
/// from the policy's outputs, each full rollout handed to the learner's update, whose epochs then
/// draw their minibatch order from the same stream. Checks at every rollout that the learner's
/// own collection (one shard) saw the same steps; returns the learner at the end of the run.
fn unsharded_reference(continuous: bool) -> Ppo {
    let c = config(1);
    let mut agent = ppo(1, continuous);
    let mut rng = Rng::new(SEED);
    let (_init, _act) = (rng.split(), rng.split());
    let mut envs = VecEnv::new(env::Config { continuous, ..env::Config::default() }, c.n_envs, rng.next_u64()).unwrap();
    while agent.env_steps() < c.total_steps {
        let log_std: Vec<f32> =
            agent.params().iter().find(|p| p.name == "actor.log_std").map(|p| p.var.as_tensor().to_vec1().unwrap()).unwrap_or_default();
        let (mut expected, mut rewards) = (Rollout::new(c.n_envs, c.n_steps), Vec::new());
        for _ in 0..c.n_steps {
            let obs = envs.obs().to_vec();
            let (heads, values) = agent.heads_and_values(&obs).unwrap();
            let actions: Vec<Action> = heads
                .iter()
                .map(|h| match continuous {
                    true => Action::Continuous(gaussian::sample(h, &log_std, &mut rng).try_into().unwrap()),
                    false => Action::Discrete(categorical::sample(&categorical::probs(h), &mut rng) as u8),
                })
                .collect();
            let stepped = envs.try_step(&actions.iter().map(|&a| clip_action(a)).collect::<Vec<_>>()).unwrap();
            // An episode cut by the time limit bootstraps V(final observation) (one batch per step).
            let cut: Vec<usize> = (0..c.n_envs).filter(|&e| stepped[e].step.truncated && !stepped[e].step.terminated).collect();
            let mut timeout_values = vec![0.0; c.n_envs];
            if !cut.is_empty() {
                let finals: Vec<_> = cut.iter().map(|&e| stepped[e].step.obs).collect();
                for (&e, v) in cut.iter().zip(agent.heads_and_values(&finals).unwrap().1) {
                    timeout_values[e] = v;
                }
            }
            for (e, s) in stepped.iter().enumerate() {
                expected.obs.push(obs[e]);
                expected.actions.push(actions[e]);
                expected.values.push(values[e]);
                expected.dones.push(s.step.terminated || s.step.truncated);
                expected.timeout_values.push(timeout_values[e]);
                rewards.push(s.step.reward);
            }
        }
        expected.last_values = agent.heads_and_values(envs.obs()).unwrap().1;

        agent.collect(u64::MAX).unwrap();
        let (r, at) = (agent.rollout(), agent.env_steps());
        // Compared whole (a mismatch names the rollout, not its thousands of numbers).
        let obs_bits = |r: &Rollout| r.obs.iter().map(|o| bits(o)).collect::<Vec<_>>();
        assert!(obs_bits(r) == obs_bits(&expected), "observations of the rollout ending at {at}");
        assert!(r.actions == expected.actions, "actions of the rollout ending at {at}");
        assert!(bits(&r.values) == bits(&expected.values), "values of the rollout ending at {at}");
        assert!(r.dones == expected.dones, "dones of the rollout ending at {at}");
        assert!(bits(&r.timeout_values) == bits(&expected.timeout_values), "timeout values of the rollout ending at {at}");
        assert!(bits(&r.last_values) == bits(&expected.last_values), "last values of the rollout ending at {at}");
        let len = r.len();
        agent.update(&rewards).unwrap();
        for _ in 0..c.n_epochs {
            agents::permutation(len, &mut rng);
        }
    }
    agent
}

/// Trains to the end in chunks of `chunk` env steps; returns every episode's (return bits, end step).
fn run(agent: &mut dyn Agent, chunk: u64) -> Vec<(u32, u64)> {
    let mut episodes = Vec::new();
    loop {
        let p = agent.train_for(chunk).unwrap();
        episodes.extend(p.episodes.iter().map(|e| (e.ret.to_bits(), e.at_env_step)));
        if p.finished {
            return episodes;
        }
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn one_shard_trains_bit_for_bit_as_the_unsharded_loop() {
    // Both computations run in the same build: native and wasm32 each compare with themselves
    // (their weights differ in the last bits: candle's matmul sums in another order natively).
    for continuous in [false, true] {
        let reference = unsharded_reference(continuous);
        let mut one_shard = ppo(1, continuous);
        let episodes = run(&mut one_shard, 70);
        assert!(!episodes.is_empty(), "continuous {continuous}: the run saw episodes end");
        assert_eq!(one_shard.progress(), reference.progress(), "continuous {continuous}: counters");
        assert_eq!(weight_bits(&one_shard), weight_bits(&reference), "continuous {continuous}: weights");
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn shards_on_threads_train_as_shards_in_turn() {
    for (shards, continuous) in [(2, false), (3, true)] {
        let mut in_turn = ppo(shards, continuous);
        in_turn.sharded_rollout().unwrap().set_threads(1);
        let a = run(&mut in_turn, 70);
        let mut threaded = ppo(shards, continuous);
        threaded.sharded_rollout().unwrap().set_threads(shards);
        let b = run(&mut threaded, 70);
        assert_eq!(a, b, "{shards} shards: episodes");
        assert_eq!(weight_bits(&in_turn), weight_bits(&threaded), "{shards} shards: weights");
        // One chunk per call or the whole run at once: the same rollouts.
        let mut whole = ppo(shards, continuous);
        let c = run(&mut whole, u64::MAX);
        assert_eq!(a, c, "{shards} shards, one call: episodes");
        assert_eq!(weight_bits(&in_turn), weight_bits(&whole), "{shards} shards, one call: weights");
        // And a sharded run is a run of its own, not the unsharded one.
        assert_ne!(weight_bits(&in_turn), weight_bits(&ppo_run(1, continuous)), "{shards} shards vs 1");
    }
}

fn ppo_run(shards: usize, continuous: bool) -> Ppo {
    let mut agent = ppo(shards, continuous);
    run(&mut agent, 1000);
    agent
}

/// One chunk of about `chunk` env steps with the shards collected by `remotes` (as by the page's
/// rollout workers: built from the shards' specs when empty, then kept), or here when there is
/// no piece for them.
fn run_piece_remote(agent: &mut dyn Agent, remotes: &mut Vec<RemoteShard>, chunk: u64) -> Vec<(u32, u64)> {
    let job = agent.sharded_rollout().and_then(|s| s.job(chunk));
    let finishes = job.as_ref().is_some_and(|j| j.finish);
    let budget = match job {
        Some(job) => {
            let mut shards = agent.sharded_rollout().unwrap();
            if remotes.is_empty() {
                *remotes = (0..job.shards).map(|k| RemoteShard::new(&shards.shard_spec(k).unwrap()).unwrap()).collect();
            }
            let weights = shards.policy_bytes().unwrap();
            let segments: Vec<Vec<u8>> = remotes.iter_mut().map(|r| r.collect(&weights, job.steps, job.finish).unwrap()).collect();
            let refs: Vec<&[u8]> = segments.iter().map(Vec::as_slice).collect();
            shards.supply_segments(job.steps, &refs).unwrap();
            (job.steps * shards.n_envs()) as u64
        }
        None => chunk,
    };
    let p = agent.train_for(budget).unwrap();
    // A piece that completes the rollout is followed by the update, which the card shows.
    if finishes {
        assert!(p.updates > 0 && p.metrics.contains_key("policy_loss"), "metrics after the update: {:?}", p.metrics);
    }
    p.episodes.iter().map(|e| (e.ret.to_bits(), e.at_env_step)).collect()
}

/// Trains `agent` to the end with its shards collected elsewhere, in chunks of `chunk` env steps.
fn run_remote(agent: &mut dyn Agent, chunk: u64) -> Vec<(u32, u64)> {
    let (mut episodes, mut remotes) = (Vec::new(), Vec::new());
    while !agent.progress().finished {
        episodes.extend(run_piece_remote(agent, &mut remotes, chunk));
    }
    episodes
}

#[wasm_bindgen_test(unsupported = test)]
fn shards_collected_elsewhere_train_as_shards_here() {
    for continuous in [false, true] {
        let mut here = ppo(2, continuous);
        let a = run(&mut here, 70);
        let mut away = ppo(2, continuous);
        let b = run_remote(&mut away, 70);
        assert_eq!(a, b, "continuous {continuous}: episodes");
        assert_eq!(weight_bits(&here), weight_bits(&away), "continuous {continuous}: weights");
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn a_sharded_run_resumes_exactly_also_after_its_shards_ran_elsewhere() {
    let straight = ppo_run(2, false);
    for remote_first in [false, true] {
        let (mut first, mut remotes) = (ppo(2, false), Vec::new());
        // 400 steps: one update done, the second rollout partly collected.
        while first.env_steps() < 400 {
            if remote_first {
                run_piece_remote(&mut first, &mut remotes, 70);
            } else {
                first.train_for(70).unwrap();
            }
        }
        let state = first.save_state().unwrap();
        let mut resumed = agents::resume(&state, None, None).unwrap();
        run(resumed.as_mut(), 1000);
        assert_eq!(resumed.progress(), straight.progress(), "remote first {remote_first}: counters");
        assert!(resumed.save().unwrap() == straight.save().unwrap(), "remote first {remote_first}: weights");
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn a_bad_segment_is_refused_and_nothing_is_taken_in() {
    let mut agent = ppo(2, false);
    let mut shards = agent.sharded_rollout().unwrap();
    let job = shards.job(70).unwrap();
    let weights = shards.policy_bytes().unwrap();
    let mut remotes: Vec<RemoteShard> = (0..2).map(|k| RemoteShard::new(&shards.shard_spec(k).unwrap()).unwrap()).collect();
    let good: Vec<Vec<u8>> = remotes.iter_mut().map(|r| r.collect(&weights, job.steps, job.finish).unwrap()).collect();
    let short = remotes[1].collect(&weights, job.steps - 1, false).unwrap();
    let cases: [(&str, Vec<&[u8]>); 4] = [
        ("1 segments for 2 shards", vec![&good[0]]),
        ("segment of shard 1", vec![&good[0], &short]),
        ("segment of shard 0", vec![&good[0][..good[0].len() / 2], &good[1]]),
        ("segment of shard 0", vec![&good[1], &good[0]]),
    ];
    for (what, segments) in cases {
        let err = shards.supply_segments(job.steps, &segments).unwrap_err().to_string();
        assert!(err.contains(what), "expected `{what}` in: {err}");
        assert_eq!(shards.job(70), Some(job), "nothing was taken in");
    }
    assert!(RemoteShard::new(b"not a shard").is_err());
    assert!(remotes[0].collect(b"no weights", 3, false).is_err());
    assert!(remotes[0].collect(&weights, 0, false).is_err());
}

#[wasm_bindgen_test(unsupported = test)]
fn gail_generator_collects_in_shards_too() {
    let env = env::Config::default();
    let demos = lunar_lab::demos::record_heuristic(&env, &(0..4).collect::<Vec<u64>>()).unwrap().to_safetensors().unwrap();
    let json = r#"{"bc_init": false, "ppo": {"total_steps": 600, "n_envs": 4, "n_steps": 48, "batch_size": 48, "n_epochs": 1, "hidden": [16], "rollout_shards": 2}}"#;
    let build = || build_agent(&AgentSetup { config_json: Some(json.into()), demos: Some(demos.clone()), ..AgentSetup::new("gail", env.clone(), 3) }).unwrap();
    let mut here = build();
    assert_eq!(here.sharded_rollout().unwrap().shard_count(), 2);
    let a = run(here.as_mut(), 70);
    let mut away = build();
    let b = run_remote(away.as_mut(), 70);
    assert_eq!(a, b, "episodes");
    assert_eq!(weight_bits(here.as_ref()), weight_bits(away.as_ref()), "weights");
    // Saved mid-rollout with its shards away, resumed, and trained on here: the same run.
    let (mut first, mut remotes) = (build(), Vec::new());
    while first.progress().done < 250 {
        run_piece_remote(first.as_mut(), &mut remotes, 70);
    }
    let mut resumed = agents::resume(&first.save_state().unwrap(), Some(demos.clone()), None).unwrap();
    run(resumed.as_mut(), 70);
    assert_eq!(weight_bits(resumed.as_ref()), weight_bits(here.as_ref()), "resumed weights");
}
