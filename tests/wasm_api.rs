//! The page's facade (`src/wasm.rs`): what crosses into JS matches what the library computes, and
//! input the page might send by mistake comes back as an error, never a trap. The facade only
//! exists on wasm32, so these tests run under `wasm-pack test --node`.
#![cfg(target_arch = "wasm32")]

use lunar_lab::env::{self, Action, Config, LunarLander};
use lunar_lab::wasm::Env;
use wasm_bindgen::{JsCast, JsValue};
use wasm_bindgen_test::wasm_bindgen_test;

fn js<T: serde::Serialize>(value: &T) -> JsValue {
    serde_wasm_bindgen::to_value(value).unwrap()
}

fn field(obj: &JsValue, name: &str) -> JsValue {
    js_sys::Reflect::get(obj, &JsValue::from_str(name)).unwrap()
}

fn obs_of(step: &JsValue) -> Vec<f32> {
    serde_wasm_bindgen::from_value(field(step, "obs")).unwrap()
}

#[wasm_bindgen_test]
fn facade_steps_match_the_library_bit_for_bit() {
    let mut page = Env::new(JsValue::UNDEFINED).unwrap();
    let mut lib = LunarLander::new(Config::default()).unwrap();
    assert_eq!(page.reset(11), lib.reset(11).to_vec());
    for t in 0..120u32 {
        let action = Action::Discrete((t % 4) as u8);
        let step = page.step(js(&action)).unwrap();
        let expected = lib.step(action);
        assert_eq!(obs_of(&step), expected.obs.to_vec(), "step {t}");
        assert_eq!(field(&step, "reward").as_f64().unwrap() as f32, expected.reward);
        assert_eq!(field(&step, "terminated").as_bool().unwrap(), expected.terminated);
        if expected.terminated || expected.truncated {
            assert!(!field(&step, "outcome").is_undefined() && !field(&step, "outcome").is_null());
            break;
        }
    }
}

#[wasm_bindgen_test]
fn a_partial_config_takes_defaults_and_a_bad_one_is_an_error() {
    let cfg = js_sys::Object::new();
    js_sys::Reflect::set(&cfg, &"continuous".into(), &JsValue::TRUE).unwrap();
    let page = Env::new(cfg.into()).unwrap();
    let seen: Config = serde_wasm_bindgen::from_value(page.config().unwrap()).unwrap();
    assert_eq!(seen, Config { continuous: true, ..Config::default() });

    let bad = js_sys::Object::new();
    js_sys::Reflect::set(&bad, &"gravity".into(), &JsValue::from_f64(5.0)).unwrap();
    assert!(Env::new(bad.into()).is_err(), "gravity must be in (-12, 0)");

    let unknown = js_sys::Object::new();
    js_sys::Reflect::set(&unknown, &"gravty".into(), &JsValue::from_f64(-10.0)).unwrap();
    assert!(Env::new(unknown.into()).is_err(), "a misspelt setting must not pass silently");
}

#[wasm_bindgen_test]
fn wrong_actions_are_errors_not_traps() {
    let mut page = Env::new(JsValue::UNDEFINED).unwrap();
    page.reset(0);
    assert!(page.step(js(&Action::Discrete(4))).is_err());
    assert!(page.step(js(&Action::Continuous([1.0, 0.0]))).is_err());
    assert!(page.step(JsValue::from_str("up")).is_err());
    // The env is still usable afterwards.
    assert!(page.step(js(&Action::Discrete(2))).is_ok());

    let mut cont = Env::new(js(&Config { continuous: true, ..Config::default() })).unwrap();
    cont.reset(0);
    assert!(cont.step(js(&Action::Discrete(0))).is_err());
    assert!(cont.step(js(&Action::Continuous([f32::NAN, 0.0]))).is_err());
    assert!(cont.step(js(&Action::Continuous([0.5, -0.7]))).is_ok());
}

#[wasm_bindgen_test]
fn heuristic_and_render_state_cross_as_plain_objects() {
    let mut page = Env::new(JsValue::UNDEFINED).unwrap();
    let obs = page.reset(5);
    let action: Action = serde_wasm_bindgen::from_value(page.heuristic(&obs).unwrap()).unwrap();
    assert_eq!(action, env::heuristic(&obs.clone().try_into().unwrap(), false));
    assert!(page.heuristic(&obs[..7]).is_err(), "a short observation is an error");

    let state = page.render_state().unwrap();
    assert!(state.is_object() && !state.has_type::<js_sys::Map>(), "the page reads fields, not Map entries");
}

#[wasm_bindgen_test]
fn a_flown_episode_becomes_a_demonstration_that_round_trips() {
    use lunar_lab::wasm::Demos;
    let mut page = Env::new(JsValue::UNDEFINED).unwrap();
    let mut demos = Demos::new(false);
    assert!(demos.push_flight(&mut page, "human", None).is_err(), "nothing flown yet");
    page.reset(4);
    let mut ret = 0.0f32;
    let mut steps = 0;
    loop {
        let step = page.step(js(&Action::Discrete(0))).unwrap();
        ret += field(&step, "reward").as_f64().unwrap() as f32;
        steps += 1;
        if field(&step, "terminated").as_bool().unwrap() || field(&step, "truncated").as_bool().unwrap() {
            break;
        }
    }
    demos.push_flight(&mut page, "human", None).unwrap();
    assert!(demos.push_flight(&mut page, "human", None).is_err(), "a flight is taken once");
    assert_eq!(demos.len(), 1);
    let episode = &demos.dataset().episodes()[0];
    assert_eq!((episode.seed, episode.len()), (4, steps));
    assert!((episode.ret() - ret).abs() < 1e-3);

    let bytes = demos.to_bytes().unwrap();
    let back = Demos::from_bytes(&bytes).unwrap();
    assert_eq!(back.dataset(), demos.dataset());
    assert!(Demos::from_bytes(&bytes[..bytes.len() / 2]).is_err());
    assert!(demos.remove(1).is_err());
    demos.remove(0).unwrap();
    assert_eq!(demos.len(), 0);
}

#[wasm_bindgen_test]
fn agents_validate_train_checkpoint_and_refuse_bad_weights() {
    use lunar_lab::wasm::Agent;
    let defaults = Agent::default_config("ppo").unwrap();
    assert!(js_sys::Reflect::has(&defaults, &"learning_rate".into()).unwrap());
    assert!(Agent::validate("ppo", defaults.clone()).unwrap().is_null());

    let bad = js_sys::Object::new();
    js_sys::Reflect::set(&bad, &"learning_rate".into(), &JsValue::from_f64(-1.0)).unwrap();
    let verdict = Agent::validate("ppo", bad.clone().into()).unwrap();
    assert_eq!(field(&verdict, "field").as_string().as_deref(), Some("learning_rate"));
    assert!(Agent::new("ppo", bad.into(), JsValue::UNDEFINED, 0, None).is_err());
    assert!(Agent::new("sarsa", JsValue::UNDEFINED, JsValue::UNDEFINED, 0, None).is_err());

    let small = js_sys::Object::new();
    js_sys::Reflect::set(&small, &"n_envs".into(), &JsValue::from_f64(2.0)).unwrap();
    js_sys::Reflect::set(&small, &"n_steps".into(), &JsValue::from_f64(32.0)).unwrap();
    js_sys::Reflect::set(&small, &"batch_size".into(), &JsValue::from_f64(32.0)).unwrap();
    let mut agent = Agent::new("ppo", small.into(), JsValue::UNDEFINED, 1, None).unwrap();
    let progress = agent.train_for(128).unwrap();
    assert!(field(&progress, "done").as_f64().unwrap() >= 64.0);

    let obs = Env::new(JsValue::UNDEFINED).unwrap().reset(0);
    let before: Action = serde_wasm_bindgen::from_value(agent.act(&obs, true).unwrap()).unwrap();
    let saved = agent.save().unwrap();
    let info = Agent::checkpoint_info(&saved).unwrap();
    assert_eq!(field(&info, "agent").as_string().as_deref(), Some("ppo"));

    assert!(agent.load(b"definitely not safetensors").is_err());
    let after: Action = serde_wasm_bindgen::from_value(agent.act(&obs, true).unwrap()).unwrap();
    assert_eq!(before, after, "a refused file leaves the weights as they were");

    let mut copy = Agent::from_checkpoint(&saved, None).unwrap();
    let copied: Action = serde_wasm_bindgen::from_value(copy.act(&obs, true).unwrap()).unwrap();
    assert_eq!(copied, before);
    let view = copy.policy_view(&obs).unwrap();
    let probs: Vec<f32> = serde_wasm_bindgen::from_value(field(&view, "action_probs")).unwrap();
    assert!((probs.iter().sum::<f32>() - 1.0).abs() < 1e-4);
}
