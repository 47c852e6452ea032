//! The agent registry: every hyperparameter of every agent is described, the bounds it shows agree
//! with the agent's own validation, and building goes through it.

use lunar_lab::agents::registry::{self, ParamType, REGISTRY};
use lunar_lab::agents::{AGENT_NAMES, AgentError, AgentSetup, build_agent};
use lunar_lab::env;
use wasm_bindgen_test::wasm_bindgen_test;

/// Dotted names of the leaves of a config object.
fn leaves(value: &serde_json::Value, prefix: &str, out: &mut Vec<String>) {
    for (k, v) in value.as_object().expect("configs are objects") {
        let name = format!("{prefix}{k}");
        if v.is_object() {
            leaves(v, &format!("{name}."), out);
        } else {
            out.push(name);
        }
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn every_hyperparameter_has_exactly_one_description_and_its_type() {
    assert_eq!(AGENT_NAMES.len(), REGISTRY.len());
    for agent in REGISTRY {
        let view = agent.view();
        let mut keys = Vec::new();
        leaves(&view.defaults, "", &mut keys);
        let mut described: Vec<String> = view.params.iter().map(|p| p.name.clone()).collect();
        keys.sort();
        described.sort();
        assert_eq!(keys, described, "{}: the config's fields and the registry's params differ", agent.name);
        for p in &view.params {
            assert!(!p.param.doc.is_empty(), "{}.{} has no doc", agent.name, p.name);
            let value = p.name.split('.').fold(&view.defaults, |v, k| &v[k]);
            let fits = match p.param.ty {
                ParamType::Int => value.is_i64() || value.is_u64(),
                ParamType::Float => value.is_number(),
                ParamType::Bool => value.is_boolean(),
                ParamType::Layers => value.as_array().is_some_and(|a| a.iter().all(|x| x.is_u64())),
                ParamType::OptionalFloat => value.is_null() || value.is_number(),
                ParamType::Choice => value.as_str().is_some_and(|s| p.param.choices.contains(&s)),
            };
            assert!(fits, "{}.{}: default {value} is not a {:?}", agent.name, p.name, p.param.ty);
        }
    }
}

/// `{"a": {"b": v}}` for `a.b`, as a JSON object over the defaults.
fn set(name: &str, v: serde_json::Value) -> String {
    let mut value = v;
    for key in name.rsplit('.') {
        value = serde_json::json!({ key: value });
    }
    value.to_string()
}

/// A value at a bound must not be refused for this field (another field may object to it, as
/// `batch_size` does to a one-step rollout).
fn accepted(agent: &registry::AgentInfo, name: &str, v: serde_json::Value) -> Result<(), String> {
    let leaf = name.rsplit('.').next().unwrap();
    match (agent.validate)(&set(name, v.clone())) {
        Err(AgentError::Config(e)) if e.field == leaf => Err(format!("{}: {name} = {v} is within the registry's bounds but refused: {e}", agent.name)),
        Err(AgentError::ConfigJson(e)) => Err(format!("{}: {name} = {v} is within the registry's bounds but unreadable: {e}", agent.name)),
        _ => Ok(()),
    }
}

/// A value past a bound must be refused, and where the agent names a field, that field.
fn refused(agent: &registry::AgentInfo, name: &str, v: serde_json::Value) -> Result<(), String> {
    let leaf = name.rsplit('.').next().unwrap();
    match (agent.validate)(&set(name, v.clone())) {
        Ok(()) => Err(format!("{}: {name} = {v} passed validation but is outside the registry's bounds", agent.name)),
        Err(AgentError::Config(e)) if e.field != leaf => Err(format!("{}: {name} = {v} blamed `{}`", agent.name, e.field)),
        Err(_) => Ok(()),
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn the_shown_bounds_are_the_validated_ones() {
    let mut failures = Vec::new();
    for agent in REGISTRY {
        for p in agent.view().params {
            let q = p.param;
            let wrap = |x: f64| match q.ty {
                ParamType::Layers => serde_json::json!([x as i64]),
                ParamType::Int => serde_json::json!(x as i64),
                _ => serde_json::json!(x),
            };
            let step = if matches!(q.ty, ParamType::Int | ParamType::Layers) { 1.0 } else { 1e-6 };
            let inside = [q.min.map(|m| if q.min_exclusive { m + step } else { m }), q.max];
            for v in inside.into_iter().flatten() {
                if let Err(e) = accepted(agent, &p.name, wrap(v)) {
                    failures.push(e);
                }
            }
            if let Some(min) = q.min {
                // Below 0 an unsigned field is refused by its type already; the check is still made.
                let outside = if q.min_exclusive { min } else { min - step };
                if let Err(e) = refused(agent, &p.name, wrap(outside)) {
                    failures.push(e);
                }
            }
            if let Some(max) = q.max
                && let Err(e) = refused(agent, &p.name, wrap(max + step))
            {
                failures.push(e);
            }
            if q.ty == ParamType::Choice {
                if let Err(e) = refused(agent, &p.name, serde_json::json!("no_such_choice")) {
                    failures.push(e);
                }
                for choice in q.choices {
                    if let Err(e) = (agent.validate)(&set(&p.name, serde_json::json!(choice))) {
                        failures.push(format!("{}: {} = {choice} is offered but refused: {e}", agent.name, p.name));
                    }
                }
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[wasm_bindgen_test(unsupported = test)]
fn the_exported_table_names_nested_settings_with_their_prefix() {
    let view = serde_json::to_value(registry::info("gail").unwrap().view()).unwrap();
    let names: Vec<&str> = view["params"].as_array().unwrap().iter().map(|p| p["name"].as_str().unwrap()).collect();
    assert!(names.contains(&"ppo.learning_rate") && names.contains(&"disc_learning_rate"), "{names:?}");
    assert!(!names.contains(&"learning_rate"), "{names:?}");
}

#[wasm_bindgen_test(unsupported = test)]
fn names_build_through_the_table() {
    let ddqn = build_agent(&AgentSetup::new("ddqn", env::Config::default(), 0)).unwrap();
    assert_eq!(ddqn.name(), "ddqn", "ddqn is DQN with double_q on");
    let dqn = build_agent(&AgentSetup::new("dqn", env::Config::default(), 0)).unwrap();
    assert_eq!(dqn.name(), "dqn");
    assert!(matches!(build_agent(&AgentSetup::new("sarsa", env::Config::default(), 0)), Err(AgentError::UnknownAgent(_))));
    let bc = build_agent(&AgentSetup::new("bc", env::Config::default(), 0));
    assert!(bc.is_err(), "BC without demonstrations");
    assert!(registry::info("bc").unwrap().needs_demos && registry::info("gail").unwrap().needs_demos);
    assert!(!registry::info("ppo").unwrap().needs_demos);
    // Validation does not allocate: a 2M-transition buffer is checked, not built.
    assert!((registry::info("dqn").unwrap().validate)(r#"{"buffer_size": 2000000}"#).is_ok());
}

#[wasm_bindgen_test(unsupported = test)]
fn each_warm_up_setting_updates_within_its_first_thousand_steps_and_runs_on() {
    // The page's warm-up (www/train.js) trains each of these for about a second and a half: the
    // point is the update code, so an update must come at once and the run must not end.
    let warmed: Vec<&str> = REGISTRY.iter().filter(|a| a.warm_up.is_some()).map(|a| a.name).collect();
    assert_eq!(warmed, ["dqn", "ppo", "gcsl"], "one agent per training code, none that needs demonstrations");
    for agent in REGISTRY.iter().filter(|a| a.warm_up.is_some()) {
        let config = agent.warm_up.unwrap();
        let mut built = build_agent(&AgentSetup { config_json: Some(config.into()), ..AgentSetup::new(agent.name, env::Config::default(), 0) })
            .unwrap_or_else(|e| panic!("{}: {e}", agent.name));
        let mut progress = built.train_for(1000).unwrap();
        while progress.done < 1000 && !progress.finished {
            progress = built.train_for(1000 - progress.done).unwrap();
        }
        assert!(progress.updates > 0, "{}: no update in {} steps", agent.name, progress.done);
        assert!(!progress.finished, "{}", agent.name);
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn only_dagger_with_a_human_expert_learns_from_corrections() {
    let learns = |name: &str, json: &str| (registry::info(name).unwrap().learns_from_corrections)(json);
    assert!(learns("dagger", r#"{"expert": "human"}"#));
    assert!(!learns("dagger", r#"{"expert": "heuristic"}"#) && !learns("dagger", r#"{"expert": "policy"}"#));
    assert!(!learns("dagger", "{}"), "DAgger's default expert is the heuristic");
    assert!(!learns("dagger", r#"{"expert": "nobody"}"#), "hyperparameters that do not parse");
    for agent in REGISTRY.iter().filter(|a| a.name != "dagger") {
        assert!(!(agent.learns_from_corrections)("{}"), "{}", agent.name);
    }
}
