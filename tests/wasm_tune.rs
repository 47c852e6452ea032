//! The page's study calls (`src/wasm.rs`: `TuneStudy`, `TuneTrial`, `tune_space`,
//! `tune_defaults`): what crosses into JS is what the library computes, and bad settings or
//! ranges come back as errors with the library's message. The facade only exists on wasm32:
//! `wasm-pack test --node -- --test wasm_tune`.
#![cfg(target_arch = "wasm32")]

use lunar_lab::study::{self, Settings, Study};
use lunar_lab::tune::{Intermediate, Pruner, Sampler, Space};
use lunar_lab::wasm::{TuneStudy, TuneTrial, tune_defaults, tune_space};
use serde_json::{Value, json};
use wasm_bindgen::JsValue;
use wasm_bindgen_test::wasm_bindgen_test;

fn js(value: &Value) -> JsValue {
    js_sys::JSON::parse(&value.to_string()).unwrap()
}

fn back(value: &JsValue) -> Value {
    serde_json::from_str(&js_sys::JSON::stringify(value).unwrap().as_string().unwrap()).unwrap()
}

fn message(e: wasm_bindgen::JsError) -> String {
    let v: JsValue = e.into();
    js_sys::Reflect::get(&v, &"message".into()).unwrap().as_string().unwrap()
}

fn settings() -> Settings {
    Settings { agent: "ppo".into(), steps: 400, eval_every: 200, eval_episodes: 1, last_k: 3, seed: 5, sampler: Sampler::Random, pruner: Pruner::median(), seeds_per_trial: 1 }
}

const TINY: &str = r#"{"n_envs": 2, "n_steps": 32, "batch_size": 32, "n_epochs": 1, "hidden": [8]}"#;

#[wasm_bindgen_test]
fn the_page_gets_the_registry_space_and_the_study_defaults() {
    let space: Space = serde_json::from_value(back(&tune_space("ppo").unwrap())).unwrap();
    assert_eq!(space, study::default_space(lunar_lab::agents::registry::info("ppo").unwrap()));
    let defaults = back(&tune_defaults(2000.0).unwrap());
    assert!(defaults["agents"].as_array().unwrap().contains(&json!("ppo")));
    assert_eq!(defaults["pruners"]["asha"]["min_resource"], json!(2000), "ASHA's first rung is the first evaluation");
    assert_eq!(serde_json::from_value::<Sampler>(defaults["samplers"]["tpe"].clone()).unwrap(), Sampler::tpe());
    assert_eq!(defaults["last_k"], json!(lunar_lab::tune::DEFAULT_LAST_K));
}

#[wasm_bindgen_test]
fn a_study_asks_reports_and_finishes_as_the_library_does_and_refuses_bad_input() {
    let settings_js = js(&serde_json::to_value(settings()).unwrap());
    let mut page = TuneStudy::new(settings_js.clone(), Some(TINY.into())).unwrap();
    let mut lib = Study::new(settings(), Some(TINY)).unwrap();
    let ask = back(&page.ask(3).unwrap());
    let lib_ask = lib.ask(3).unwrap().unwrap();
    assert_eq!(ask["params"], serde_json::to_value(&lib_ask.params).unwrap());
    assert_eq!((ask["config"].clone(), ask["seed"].clone()), (lib_ask.config.clone(), json!(5)));

    // The trial trains in the facade's TuneTrial exactly as run_trial trains it here.
    let mut trial = TuneTrial::new(settings_js.clone(), js(&ask["config"]), 5, None).unwrap();
    let mut page_curve = Vec::new();
    loop {
        let a = back(&trial.advance(50).unwrap());
        if !a["evaluation"].is_null() {
            page_curve.push(serde_json::from_value::<Intermediate>(a["evaluation"].clone()).unwrap());
        }
        if a["finished"] == json!(true) {
            break;
        }
    }
    let mut lib_curve = Vec::new();
    study::run_trial(&settings(), &lib_ask.config, 5, None, Box::new(|| 0.0), &mut |step, value| {
        lib_curve.push(Intermediate { step, value });
        false
    })
    .unwrap();
    assert_eq!(page_curve, lib_curve);
    for p in &page_curve {
        assert!(!page.report(0, p.step as f64, p.value), "no complete trials yet: nothing to prune against");
    }
    page.finish(0, "complete", None).unwrap();
    assert!(page.finish(0, "done", None).is_err());
    let view = back(&page.view().unwrap());
    assert_eq!((view["complete"].clone(), view["best"].clone()), (json!(1), json!(0)));
    assert_eq!(view["importance"].as_array().unwrap().len(), view["space"].as_array().unwrap().len());
    assert_eq!(back(&page.best_config().unwrap()), lib_ask.config);

    // Stopped while trial 1 runs: it is handed out again first, and a study read back agrees.
    let one = back(&page.ask(3).unwrap());
    page.interrupt();
    assert_eq!(back(&page.ask(3).unwrap())["number"], one["number"]);
    let text = page.to_json();
    let again = TuneStudy::from_json(&text, "ppo").unwrap();
    assert_eq!(again.to_json(), text);
    assert!(message(TuneStudy::from_json(&text, "dqn").err().unwrap()).contains("a study of `ppo`, not `dqn`"));

    // Bad settings and ranges: the library's message, naming the fault.
    let mut misspelt = serde_json::to_value(settings()).unwrap();
    misspelt["eval_evry"] = json!(100);
    assert!(message(TuneStudy::new(js(&misspelt), None).err().unwrap()).contains("eval_evry"));
    for (space, words) in [
        (r#"{"learning_rate": {"low": 0.01, "high": 0.001}}"#, "inverted range"),
        (r#"{"ent_coef": {"low": 0, "high": 0.1, "log": true}}"#, "log range must lie above 0"),
        (r#"{"batch_size": {"values": []}}"#, "at least one value"),
        (r#"{"warp": 1}"#, "unknown parameter"),
    ] {
        let e = message(TuneStudy::new(settings_js.clone(), Some(space.into())).err().unwrap());
        assert!(e.contains(words), "{space}: `{e}` does not say `{words}`");
    }
}
