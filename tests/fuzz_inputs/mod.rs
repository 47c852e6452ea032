//! What each fuzz target does with one input, shared by the fuzz targets (fuzz/fuzz_targets/) and
//! the regression tests (tests/regressions.rs), so a crash found by fuzzing is replayed by exactly
//! the code that found it. Every function panics on a broken invariant and returns normally on any
//! input the library handles (with a value or an error).

#![allow(dead_code)]

use lunar_lab::agents::{AGENT_NAMES, Agent, AgentSetup, build_agent, load_agent, read_checkpoint_header};
use lunar_lab::demos::Demonstrations;
use lunar_lab::env::{Action, Config, LunarLander, VecEnv};
use lunar_lab::nn::checkpoint::Reader;

/// Five heuristic episodes of the discrete lander, the imitation tests' fixture.
pub const DEMOS: &[u8] = include_bytes!("../fixtures/il_expert5.safetensors");

/// Small, quickly built configurations of every agent, as (name, JSON, continuous lander).
pub fn small_configs() -> Vec<(&'static str, &'static str, bool)> {
    vec![
        ("dqn", r#"{"hidden":[8],"buffer_size":64,"batch_size":8}"#, false),
        ("ddqn", r#"{"hidden":[8,8],"buffer_size":64,"batch_size":8,"activation":"tanh"}"#, false),
        ("ppo", r#"{"hidden":[8],"n_envs":1,"n_steps":16,"batch_size":8}"#, false),
        ("ppo", r#"{"hidden":[8],"n_envs":1,"n_steps":16,"batch_size":8}"#, true),
        ("bc", r#"{"hidden":[8]}"#, false),
        ("gail", r#"{"disc_hidden":[8],"ppo":{"hidden":[8],"n_envs":1,"n_steps":16,"batch_size":8}}"#, false),
        ("gcsl", r#"{"hidden":[8]}"#, false),
    ]
}

/// Agents in the small configurations.
pub fn small_agents() -> Vec<(String, Box<dyn Agent>)> {
    small_configs()
        .into_iter()
        .enumerate()
        .filter_map(|(i, (name, json, continuous))| {
            let setup = AgentSetup {
                name: name.into(),
                config_json: Some(json.into()),
                env: Config { continuous, ..Config::default() },
                seed: i as u64,
                demos: Some(DEMOS.to_vec()),
            };
            Some((format!("{i}-{name}"), build_agent(&setup).ok()?))
        })
        .collect()
}

// ---- checkpoint -----------------------------------------------------------------------------------

/// Weights files: the header reader, the nn checkpoint reader on its own, `load_agent`, and
/// `Agent::load` into live agents (a rejected file must leave their weights as they were).
pub fn checkpoint(data: &[u8], live: &mut [(String, Box<dyn Agent>)]) {
    let _ = read_checkpoint_header(data);
    if let Ok(reader) = Reader::new(data) {
        for name in reader.names() {
            if let Ok(shape) = reader.shape(&name) {
                let _ = reader.f32(&name, &shape);
                let _ = reader.i64(&name, &shape);
            }
        }
    }
    if let Ok(agent) = load_agent(data, Some(DEMOS.to_vec())) {
        let saved = agent.save().expect("a loaded agent saves");
        load_agent(&saved, Some(DEMOS.to_vec())).expect("what was saved loads again");
    }
    for (name, agent) in live.iter_mut() {
        let before = agent.save().expect("a live agent saves");
        if agent.load(data).is_err() {
            let after = agent.save().expect("saves");
            assert!(same_checkpoint(&before, &after), "a rejected file changed agent {name}");
        }
    }
}

/// Same tensors (bit for bit) and metadata. Not a byte comparison: the safetensors writer orders
/// the metadata map by hash, so two saves of one state may differ in their bytes.
pub fn same_checkpoint(a: &[u8], b: &[u8]) -> bool {
    let (Ok(a), Ok(b)) = (Reader::new(a), Reader::new(b)) else { return false };
    a.metadata() == b.metadata()
        && a.names() == b.names()
        && a.names().iter().all(|name| {
            let shape = a.shape(name).unwrap();
            let values = |r: &Reader| r.f32(name, &shape).map(|v| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>());
            values(&a) == values(&b)
        })
}

// ---- demos -----------------------------------------------------------------------------------------

/// Demonstration files: a dataset that parses survives a save/load round trip unchanged and can
/// be filtered and split.
pub fn demos(data: &[u8]) {
    let Ok(demos) = Demonstrations::from_safetensors(data) else { return };
    let bytes = demos.to_safetensors().expect("a dataset that loaded saves");
    let again = Demonstrations::from_safetensors(&bytes).expect("what was saved loads again");
    assert!(again.episodes() == demos.episodes(), "the round trip changed the dataset");
    let _ = demos.mean_return();
    let _ = demos.filter_by_return(0.0);
    let _ = demos.pairs().count();
    let fraction = data.last().map_or(0.5, |&b| b as f32 / 255.0);
    let _ = demos.split(fraction, data.len() as u64);
}

// ---- config ----------------------------------------------------------------------------------------

/// Index of the env `Config` parser in the `config` input's first byte (after the agent names).
pub const ENV_CONFIG: u8 = AGENT_NAMES.len() as u8;

/// The JSON config parsers. The first byte picks one (an agent name by its index in
/// `AGENT_NAMES`, or `ENV_CONFIG`), the rest is the JSON text. An agent that builds must build
/// again from its own `config_json`; an env that builds must reset to finite observations.
pub fn config(data: &[u8]) {
    let Some((&selector, json)) = data.split_first() else { return };
    let Ok(json) = std::str::from_utf8(json) else { return };
    let selector = selector as usize % (AGENT_NAMES.len() + 1);
    match AGENT_NAMES.get(selector) {
        Some(name) => {
            let setup = AgentSetup {
                name: name.to_string(),
                config_json: Some(json.to_string()),
                env: Config::default(),
                seed: 0,
                demos: Some(DEMOS.to_vec()),
            };
            if let Ok(agent) = build_agent(&setup) {
                let again = AgentSetup { config_json: Some(agent.config_json()), ..setup };
                build_agent(&again).expect("an agent's own config_json builds");
            }
        }
        None => {
            if let Ok(config) = serde_json::from_str::<Config>(json) {
                if let Ok(mut env) = LunarLander::new(config) {
                    let obs = env.reset(7);
                    assert!(obs.iter().all(|v| v.is_finite()), "reset observation {obs:?}");
                }
            }
        }
    }
}

// ---- step ------------------------------------------------------------------------------------------

/// One env config, a reset seed and an action stream.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct StepInput {
    pub config: Config,
    pub seed: u64,
    pub actions: Vec<Action>,
}

fn assert_finite(what: &str, obs: &[f32], reward: f32) {
    assert!(obs.iter().all(|v| v.is_finite()) && reward.is_finite(), "{what}: obs {obs:?}, reward {reward}");
}

/// `LunarLander::new` rejects a bad config with an error, `try_step` a bad action (changing
/// nothing), and every step of a valid one gives finite observations and rewards; the same for
/// the vectorised env with its auto-reset.
pub fn step(input: &StepInput) {
    let Ok(mut env) = LunarLander::new(input.config.clone()) else {
        assert!(input.config.validate().is_err(), "new failed on a config that validates");
        return;
    };
    let obs = env.reset(input.seed);
    assert_finite("reset", &obs, 0.0);
    for (i, &action) in input.actions.iter().enumerate() {
        let before = env.obs();
        match env.try_step(action) {
            Ok(step) => {
                assert_finite("step", &step.obs, step.reward);
                // Stepping on after the end is allowed; resetting every other time covers both.
                if (step.terminated || step.truncated) && i % 2 == 0 {
                    env.reset(input.seed.wrapping_add(i as u64));
                }
            }
            Err(_) => assert!(env.obs() == before, "a rejected action changed the state"),
        }
    }
    let Ok(mut vec_env) = VecEnv::new(input.config.clone(), 2, input.seed) else { return };
    for pair in input.actions.chunks_exact(2).take(500) {
        if let Ok(steps) = vec_env.try_step(pair) {
            for s in &steps {
                assert_finite("vec step", &s.step.obs, s.step.reward);
                assert!(s.next_obs.iter().all(|v| v.is_finite()));
            }
        }
    }
}

// ---- sb3 -------------------------------------------------------------------------------------------

/// An SB3 model, the fuzz target's base input for the modes that replace one part of it.
pub const SB3_DQN: &[u8] = include_bytes!("../fixtures/sb3/dqn.zip");

/// Stable-Baselines3 zips (src/sb3). The first byte picks what the rest is: 0 a whole zip, 1 the
/// pickle of a `policy.pth` inside the DQN fixture (the zips around it stay valid, so the bytes
/// reach the pickle reader), 2 the fixture's `data` JSON. A model that imports must load as an
/// agent and export back to the same weights.
pub fn sb3(data: &[u8]) {
    use lunar_lab::sb3::{self, Sb3Model, torch};
    let Some((&mode, rest)) = data.split_first() else { return };
    let zip = match mode % 3 {
        0 => rest.to_vec(),
        1 => {
            let _ = torch::scan(rest);
            let pth = replace_entry(&entry(SB3_DQN, "policy.pth"), "archive/data.pkl", rest.to_vec());
            replace_entry(SB3_DQN, "policy.pth", pth)
        }
        _ => replace_entry(SB3_DQN, "data", rest.to_vec()),
    };
    let Ok(checkpoint) = sb3::import(&zip) else { return };
    load_agent(&checkpoint, None).expect("an imported model loads");
    let model = Sb3Model::from_checkpoint(&checkpoint).expect("our checkpoint reads back");
    let again = Sb3Model::from_zip(&model.to_zip().expect("exports")).expect("the export imports");
    assert!(again.actor == model.actor && again.critic == model.critic, "the export changed the weights");
}

fn entries(zip: &[u8]) -> Vec<(String, Vec<u8>)> {
    let mut a = lunar_lab::sb3::archive::Archive::open(zip, "fixture").expect("the fixture opens");
    let names = a.names().to_vec();
    names.iter().map(|n| (n.clone(), a.read(n).unwrap().unwrap())).collect()
}

/// Entry `name` of a fixture zip.
pub fn entry(zip: &[u8], name: &str) -> Vec<u8> {
    entries(zip).into_iter().find(|(n, _)| n == name).expect("the fixture has it").1
}

/// The zip with entry `name` replaced by `bytes`, every other entry as it was.
pub fn replace_entry(zip: &[u8], name: &str, bytes: Vec<u8>) -> Vec<u8> {
    let mut all = entries(zip);
    all.iter_mut().find(|(n, _)| n == name).expect("the fixture has it").1 = bytes;
    lunar_lab::sb3::archive::write_stored(&all).expect("writes")
}
