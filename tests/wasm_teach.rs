//! The page's teaching calls (`src/wasm.rs`): `Env.step_by`, `Demos.push_flight` with a speed,
//! the per-flight counts, inclusion, `select`, `learnable_steps`, the DAgger agent with
//! `aggregate`, `Demos.record_expert` and `env_info`. The facade only exists on wasm32:
//! `wasm-pack test --node -- --test wasm_teach`.
#![cfg(target_arch = "wasm32")]

use lunar_lab::demos::{Actor, Demonstrations};
use lunar_lab::env::{self, Action};
use lunar_lab::wasm::{Agent, Demos, Env};
use wasm_bindgen::JsValue;
use wasm_bindgen_test::wasm_bindgen_test;

fn js<T: serde::Serialize>(value: &T) -> JsValue {
    serde_wasm_bindgen::to_value(value).unwrap()
}

fn field(obj: &JsValue, name: &str) -> JsValue {
    js_sys::Reflect::get(obj, &JsValue::from_str(name)).unwrap()
}

fn object(pairs: &[(&str, JsValue)]) -> JsValue {
    let o = js_sys::Object::new();
    for (k, v) in pairs {
        js_sys::Reflect::set(&o, &JsValue::from_str(k), v).unwrap();
    }
    o.into()
}

fn ended(step: &JsValue) -> bool {
    field(step, "terminated").as_bool().unwrap() || field(step, "truncated").as_bool().unwrap()
}

/// Flies the heuristic as "the policy" for `seed`; a person takes over for steps 10..30 with the
/// heuristic's own actions (the browser test's scripted take-over). Returns the steps flown.
fn fly_with_take_over(page: &mut Env, seed: u32) -> usize {
    let mut obs = page.reset(seed);
    let mut t = 0;
    loop {
        let policy: Action = serde_wasm_bindgen::from_value(page.heuristic(&obs).unwrap()).unwrap();
        let step = if (10..30).contains(&t) {
            page.step_by(js(&policy), "human", js(&policy)).unwrap()
        } else {
            page.step_by(js(&policy), "policy", JsValue::UNDEFINED).unwrap()
        };
        t += 1;
        if ended(&step) {
            return t;
        }
        obs = serde_wasm_bindgen::from_value(field(&step, "obs")).unwrap();
    }
}

#[wasm_bindgen_test]
fn step_by_records_who_acted_and_the_summary_counts_it() {
    let mut page = Env::new(JsValue::UNDEFINED).unwrap();
    let mut demos = Demos::new(false);
    let len = fly_with_take_over(&mut page, 3);
    demos.push_flight(&mut page, "agent:bc", Some(0.25)).unwrap();
    // A flight through the plain `step`: its actor is the pushed source's.
    page.reset(4);
    for _ in 0..40 {
        if ended(&page.step(js(&Action::Discrete(0))).unwrap()) {
            break;
        }
    }
    demos.push_flight(&mut page, "human", None).unwrap();

    let rows = demos.summaries().unwrap();
    let row = js_sys::Array::from(&rows).get(0);
    let num = |r: &JsValue, k: &str| field(r, k).as_f64().unwrap();
    assert_eq!(num(&row, "speed"), 0.25);
    assert_eq!(field(&row, "included").as_bool(), Some(true));
    assert_eq!((num(&row, "human_steps"), num(&row, "policy_steps"), num(&row, "expert_steps")), (20.0, (len - 20) as f64, 0.0));
    assert_eq!(num(&row, "interventions"), 1.0);
    let second = js_sys::Array::from(&rows).get(1);
    assert_eq!((num(&second, "speed"), num(&second, "human_steps"), num(&second, "interventions")), (1.0, 40.0, 0.0));

    let ep = &demos.dataset().episodes()[0];
    assert!(ep.interventions[10..30].iter().all(|&i| i) && !ep.interventions[30]);
    assert_eq!(ep.actors[9], Actor::Policy);
    assert_eq!(demos.learnable_steps(), 20 + 40);

    // Bad input is an error and records nothing odd.
    page.reset(5);
    assert!(page.step_by(js(&Action::Discrete(0)), "robot", JsValue::NULL).is_err());
    assert!(page.step_by(js(&Action::Discrete(0)), "human", js(&Action::Discrete(9))).is_err());
    assert!(page.step_by(js(&Action::Discrete(0)), "human", js(&Action::Continuous([0.0, 0.0]))).is_err());
    for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        assert!(demos.push_flight(&mut page, "human", Some(bad)).is_err(), "speed {bad}");
    }
    assert_eq!(demos.len(), 2);
}

#[wasm_bindgen_test]
fn inclusion_survives_the_file_and_select_filters_included_flights() {
    let mut demos = Demos::new(false);
    demos.record_heuristic(JsValue::from(js_sys::Object::new()), 3, 0).unwrap();
    let mut page = Env::new(JsValue::UNDEFINED).unwrap();
    page.reset(9);
    while !ended(&page.step(js(&Action::Discrete(0))).unwrap()) {}
    demos.push_flight(&mut page, "human", Some(0.5)).unwrap();
    let all = demos.learnable_steps();
    demos.set_included(1, false).unwrap();
    assert!(demos.set_included(7, false).is_err());
    let excluded_len = demos.dataset().episodes()[1].len();
    assert_eq!(demos.learnable_steps(), all - excluded_len);

    let back = Demos::from_bytes(&demos.to_bytes().unwrap()).unwrap();
    let row = js_sys::Array::from(&back.summaries().unwrap()).get(1);
    assert_eq!(field(&row, "included").as_bool(), Some(false), "inclusion is in the file");

    let every = back.select(JsValue::UNDEFINED).unwrap();
    assert_eq!(every.len(), 3, "the excluded flight is left out");
    let landed = back.select(object(&[("landed_only", JsValue::TRUE)])).unwrap();
    assert!(landed.dataset().episodes().iter().all(|e| e.outcome == Some(env::Outcome::Landed)));
    let mine = back.select(object(&[("source", "human".into()), ("min_return", JsValue::NULL)])).unwrap();
    assert_eq!(mine.len(), 1);
    assert_eq!(mine.learnable_steps(), mine.dataset().n_steps());
    let heuristic = back.select(object(&[("source", "heuristic".into()), ("min_return", JsValue::from_f64(1e9))])).unwrap();
    assert_eq!(heuristic.len(), 0);
    assert!(back.select(object(&[("landed", JsValue::TRUE)])).is_err(), "a misspelt filter is an error");
}

#[wasm_bindgen_test]
fn a_dagger_agent_aggregates_human_steps_and_retrains() {
    let mut demos = Demos::new(false);
    demos.record_heuristic(JsValue::from(js_sys::Object::new()), 2, 0).unwrap();
    let config = object(&[
        ("expert", "human".into()),
        ("updates_per_iteration", JsValue::from_f64(100.0)),
    ]);
    assert!(Agent::validate("dagger", config.clone()).unwrap().is_null());
    assert!(js_sys::Array::from(&Agent::names().unwrap()).includes(&"dagger".into(), 0));
    let mut agent = Agent::new("dagger", config, JsValue::UNDEFINED, 0, Some(demos.to_bytes().unwrap())).unwrap();
    while !field(&agent.train_for(1000).unwrap(), "finished").as_bool().unwrap() {}

    let mut page = Env::new(JsValue::UNDEFINED).unwrap();
    let mut flight = Demos::new(false);
    fly_with_take_over(&mut page, 11);
    flight.push_flight(&mut page, "agent:dagger", None).unwrap();
    assert_eq!(agent.aggregate(&flight.to_bytes().unwrap()).unwrap(), 20, "only the 20 human steps");
    let p = agent.progress().unwrap();
    assert_eq!((field(&p, "finished").as_bool(), field(&p, "total").as_f64()), (Some(false), Some(200.0)));
    while !field(&agent.train_for(1000).unwrap(), "finished").as_bool().unwrap() {}
    assert_eq!(field(&agent.progress().unwrap(), "updates").as_f64(), Some(200.0));
    assert!(agent.aggregate(b"not a file").is_err());

    // The checkpoint comes back as a DAgger agent that still aggregates; other agents refuse.
    let saved = agent.save().unwrap();
    let mut copy = Agent::from_checkpoint(&saved, None).unwrap();
    assert_eq!(copy.name(), "dagger");
    assert_eq!(copy.aggregate(&flight.to_bytes().unwrap()).unwrap(), 20);
    // So does one resumed from its training state (a page reloaded mid-run): HG-DAgger goes on.
    let mut resumed = Agent::resume(&agent.save_state().unwrap(), None).unwrap();
    assert_eq!(resumed.name(), "dagger");
    assert_eq!(resumed.aggregate(&flight.to_bytes().unwrap()).unwrap(), 20);
    let mut bc = Agent::new("bc", JsValue::UNDEFINED, JsValue::UNDEFINED, 0, Some(demos.to_bytes().unwrap())).unwrap();
    assert!(bc.aggregate(&flight.to_bytes().unwrap()).is_err());
    // A loaded policy can become the expert.
    bc.train_for(50).unwrap();
    copy.set_expert(&bc.save().unwrap()).unwrap();
    assert!(copy.set_expert(b"junk").is_err());
    let _ = Demonstrations::from_safetensors(&flight.to_bytes().unwrap()).unwrap();
}

#[wasm_bindgen_test]
fn a_trained_policy_records_flights_as_the_expert() {
    // The page's path: an SB3 zip converted, flown by the module, every step the expert's.
    let checkpoint = lunar_lab::wasm::sb3_import(include_bytes!("fixtures/sb3/ppo_trained.zip")).unwrap();
    let mut expert = Agent::from_checkpoint(&checkpoint, None).unwrap();
    let mut demos = Demos::new(false);
    demos.record_expert(&mut expert, JsValue::from(js_sys::Object::new()), 2, 1).unwrap();
    let set = demos.dataset();
    assert_eq!(set.len(), 2);
    for (e, seed) in set.episodes().iter().zip([1, 2]) {
        assert_eq!((e.source.to_string(), e.seed), ("agent:ppo".to_string(), seed));
        assert_eq!(e.steps_by(Actor::Expert), e.len(), "every step the expert's");
    }
    assert_eq!(demos.learnable_steps(), set.n_steps());
    // Another action kind is refused, and nothing is added.
    let continuous = object(&[("continuous", JsValue::TRUE)]);
    let mut other = Demos::new(true);
    assert!(other.record_expert(&mut expert, continuous, 1, 0).is_err());
    assert_eq!(other.len(), 0);
}

#[wasm_bindgen_test]
fn env_info_gives_the_env_constants_and_labels_its_sizes() {
    let info = lunar_lab::wasm::env_info().unwrap();
    assert_eq!(field(&info, "fps").as_f64(), Some(env::FPS));
    assert_eq!(field(&info, "scale").as_f64(), Some(env::SCALE));
    assert_eq!(js_sys::Array::from(&field(&info, "obs_labels")).length() as usize, env::OBS_DIM);
    assert_eq!(js_sys::Array::from(&field(&info, "discrete_action_labels")).length() as usize, env::N_DISCRETE_ACTIONS);
    assert_eq!(js_sys::Array::from(&field(&info, "lander_poly")).length() as usize, env::LANDER_POLY.len());
    assert_eq!(u64::from(lunar_lab::wasm::eval_first_seed()), lunar_lab::session::DEFAULT_EVAL_FIRST_SEED);
    // The entries the HUD shows as contact / – are exactly those a landing flight only ever sets
    // to 0 or 1, and sets to 1.
    let flags = js_sys::Array::from(&field(&info, "obs_is_contact"));
    let is_contact: Vec<bool> = flags.iter().map(|v| v.as_bool().unwrap()).collect();
    let mut lander = env::LunarLander::new(env::Config::default()).unwrap();
    let mut obs = lander.reset(3);
    let (mut binary, mut set) = ([true; env::OBS_DIM], [false; env::OBS_DIM]);
    loop {
        for (i, v) in obs.iter().enumerate() {
            binary[i] &= *v == 0.0 || *v == 1.0;
            set[i] |= *v == 1.0;
        }
        let step = lander.step(env::heuristic(&obs, false));
        obs = step.obs;
        if step.terminated || step.truncated {
            break;
        }
    }
    let flagged: Vec<bool> = (0..env::OBS_DIM).map(|i| binary[i] && set[i]).collect();
    assert_eq!(is_contact, flagged);
}

/// What the page's settings form, outcome banner and goal distance take from `env_info`: the
/// default settings are the env's, every outcome a flight can end in is named (a landing as the
/// success), and the position entries are where a flight's position is (the lander starts high
/// above the pad and comes to rest on it).
#[wasm_bindgen_test]
fn env_info_gives_the_default_settings_the_outcomes_and_where_the_position_sits() {
    let info = lunar_lab::wasm::env_info().unwrap();
    let defaults: env::Config = serde_wasm_bindgen::from_value(field(&info, "default_config")).unwrap();
    assert_eq!(defaults, env::Config::default());

    let outcomes = js_sys::Array::from(&field(&info, "outcomes"));
    let kind_of = |name: &str| {
        outcomes.iter().find(|o| field(o, "name").as_string().as_deref() == Some(name)).map(|o| field(&o, "kind").as_string().unwrap())
    };
    let mut lander = env::LunarLander::new(env::Config::default()).unwrap();
    let mut obs = lander.reset(3);
    let index = field(&info, "obs_index");
    let (x, y) = (field(&index, "x").as_f64().unwrap() as usize, field(&index, "y").as_f64().unwrap() as usize);
    assert!(obs[y] > 1.0 && obs[x].abs() < 0.1, "at the reset the lander is high above the pad: {obs:?}");
    let outcome = loop {
        let step = lander.step(env::heuristic(&obs, false));
        obs = step.obs;
        if step.terminated || step.truncated {
            break step.outcome.expect("an episode that ends says how");
        }
    };
    assert_eq!(outcome, env::Outcome::Landed);
    assert!(obs[y].abs() < 0.05 && obs[x].abs() < 0.2, "at rest on the pad: {obs:?}");
    let name = serde_json::to_value(outcome).unwrap();
    assert_eq!(kind_of(name.as_str().unwrap()).as_deref(), Some("success"));
    for other in [env::Outcome::Crashed, env::Outcome::OutOfBounds, env::Outcome::TimeLimit] {
        let name = serde_json::to_value(other).unwrap();
        assert!(kind_of(name.as_str().unwrap()).is_some_and(|k| k != "success"), "{other:?}");
    }
}
