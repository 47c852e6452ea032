//! The agent registry: every hyperparameter of every agent is described, validation changes its
//! answer exactly at the bounds the table shows, and building goes through it.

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

/// The fields a config serialises only when they are not at their default, and which forms do
/// not show (`critic_hidden`: an imported model's; `rollout_shards`: what `--threads` sets).
const UNLISTED: [&str; 2] = ["critic_hidden", "rollout_shards"];

#[wasm_bindgen_test(unsupported = test)]
fn the_table_lists_every_field_a_form_sets_with_a_doc() {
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
            assert!(!UNLISTED.contains(&p.name.rsplit('.').next().unwrap()), "{}.{} is listed", agent.name, p.name);
            let value = p.name.split('.').fold(&view.defaults, |v, k| &v[k]);
            if p.param.ty == ParamType::Choice {
                assert!(value.as_str().is_some_and(|s| p.param.choices.contains(&s)), "{}.{}: the default {value} is not offered", agent.name, p.name);
            }
        }
    }
    // The unlisted fields are still checked.
    let ppo = registry::info("ppo").unwrap();
    assert!(message((ppo.validate)(r#"{"rollout_shards": 0}"#)).contains("`rollout_shards`: must be at least 1, got 0"));
    assert!(message((ppo.validate)(r#"{"critic_hidden": [64, 5000]}"#)).contains("`critic_hidden`: layer sizes must be in 1..=4096, got 5000"));
}

fn message(result: Result<(), AgentError>) -> String {
    result.err().map(|e| e.to_string()).unwrap_or_default()
}

#[wasm_bindgen_test(unsupported = test)]
fn a_value_out_of_bounds_is_refused_with_the_message_of_its_bound() {
    // One case per kind of bound; the texts are those the hand-written checks gave
    // (`agents::check`), which the page and the CLI show.
    let cases = [
        ("dqn", r#"{"total_steps": 0}"#, "invalid dqn hyperparameter `total_steps`: must be at least 1, got 0"),
        ("dqn", r#"{"buffer_size": 2000001}"#, "invalid dqn hyperparameter `buffer_size`: at most 2000000, got 2000001"),
        ("dqn", r#"{"learning_rate": 0}"#, "invalid dqn hyperparameter `learning_rate`: must be > 0, got 0"),
        ("dqn", r#"{"gamma": 1.5}"#, "invalid dqn hyperparameter `gamma`: must be in [0, 1], got 1.5"),
        ("dqn", r#"{"tau": 0}"#, "invalid dqn hyperparameter `tau`: must be in (0, 1], got 0"),
        ("dqn", r#"{"hidden": [64, 0]}"#, "invalid dqn hyperparameter `hidden`: layer sizes must be in 1..=4096, got 0"),
        ("dqn", r#"{"gradient_steps": 0}"#, "invalid dqn hyperparameter `gradient_steps`: must be -1 (as many as env steps) or at least 1, got 0"),
        ("ppo", r#"{"ent_coef": -1}"#, "invalid ppo hyperparameter `ent_coef`: must be a finite number >= 0, got -1"),
        ("ppo", r#"{"clip_range_vf": 0}"#, "invalid ppo hyperparameter `clip_range_vf`: must be > 0, got 0"),
        ("ppo", r#"{"n_envs": 257}"#, "invalid ppo hyperparameter `n_envs`: at most 256, got 257"),
        ("ppo", r#"{"log_std_init": -21}"#, "invalid ppo hyperparameter `log_std_init`: must be in [-20, 2], got -21"),
        ("ppo", r#"{"batch_size": 1}"#, "invalid ppo hyperparameter `batch_size`: must be at least 2 to normalise advantages per minibatch"),
        ("gail", r#"{"ppo": {"n_epochs": 0}}"#, "invalid ppo hyperparameter `n_epochs`: must be at least 1, got 0"),
        ("gail", r#"{"disc_epochs": 0}"#, "invalid gail hyperparameter `disc_epochs`: must be at least 1, got 0"),
        ("gcsl", r#"{"demo_episodes": 5001}"#, "invalid gcsl hyperparameter `demo_episodes`: at most 5000, got 5001"),
        ("dagger", r#"{"iterations": 10001}"#, "invalid dagger hyperparameter `iterations`: at most 10000, got 10001"),
        ("bc", r#"{"validation_fraction": 0.96}"#, "invalid bc hyperparameter `validation_fraction`: must be in [0, 0.95], got 0.96"),
    ];
    for (name, json, expected) in cases {
        assert_eq!(message((registry::info(name).unwrap().validate)(json)), expected, "{name} {json}");
    }
    // A value within its bounds that breaks a rule between fields: the hand-written check.
    assert_eq!(
        message((registry::info("dqn").unwrap().validate)(r#"{"batch_size": 64, "buffer_size": 32}"#)),
        "invalid dqn hyperparameter `batch_size`: a batch of 64 cannot be drawn from a buffer of 32"
    );
    // PPO's batch of 1 is refused only while advantages are normalised (the table shows 2).
    assert_eq!(message((registry::info("ppo").unwrap().validate)(r#"{"batch_size": 1, "normalize_advantage": false}"#)), "");
}

// A config as an agent declares it, with one hyperparameter more than DQN's first few: adding it
// is the one line `new_knob`.
lunar_lab::hyperparameters! {
    /// The first hyperparameters of DQN, and one it does not have.
    pub struct DqnWithKnob(agent = "dqn", budget = "total_steps") {
        total_steps: u64 = 100_000, "length of the whole run, in environment steps" .from(1.0);
        learning_rate: f64 = 6.3e-4, "size of each gradient step (too big diverges, too small crawls)" .above(0.0).tune_log(1e-5, 1e-2);
        batch_size: usize = 128, "transitions per gradient step" .from(1.0).tune_among(&["32", "64", "128", "256"]);
        buffer_size: usize = 50_000, "replay buffer capacity (the oldest steps are forgotten)" .from(1.0).to(2_000_000.0), then = Self::batch_fits_buffer;
        new_knob: f64 = 0.25, "a made-up share, to show what one line brings" .from(0.0).to(1.0).tune(0.0, 0.5);
    }
}

impl DqnWithKnob {
    fn batch_fits_buffer(&self) -> Result<(), lunar_lab::agents::ConfigError> {
        lunar_lab::agents::check::that("dqn", "batch_size", self.batch_size <= self.buffer_size, || "larger than the buffer".into())
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn one_line_declares_a_hyperparameter_everywhere() {
    use lunar_lab::agents::hyperparams::Hyperparameters;
    // The table: shown last, with its doc, type, bounds and search range.
    let knob = DqnWithKnob::PARAMS.last().unwrap();
    assert_eq!((knob.name, knob.doc, knob.ty), ("new_knob", "a made-up share, to show what one line brings", ParamType::Float));
    assert_eq!((knob.min, knob.min_exclusive, knob.max), (Some(0.0), false, Some(1.0)));
    assert_eq!(knob.search, Some(registry::SearchRange::Float { low: 0.0, high: 0.5, log: false }));
    let names: Vec<&str> = DqnWithKnob::PARAMS.iter().map(|p| p.name).collect();
    assert_eq!(names, ["total_steps", "learning_rate", "batch_size", "buffer_size", "new_knob"]);
    assert!(DqnWithKnob::NESTED.is_empty());
    assert_eq!(DqnWithKnob::BUDGET, Some("total_steps"));
    // The default, also for JSON written before the knob existed; an unknown key is refused.
    assert_eq!(DqnWithKnob::default().new_knob, 0.25);
    let old = registry::parse(DqnWithKnob::default(), r#"{"total_steps": 5000}"#).unwrap();
    assert_eq!((old.total_steps, old.new_knob), (5000, 0.25));
    assert_eq!(registry::parse(DqnWithKnob::default(), r#"{"new_knob": 0.5}"#).unwrap().new_knob, 0.5);
    assert!(matches!(registry::parse(DqnWithKnob::default(), r#"{"new_knbo": 0.5}"#), Err(AgentError::ConfigJson(_))));
    // The bound check, with the message of its kind of bound; then the hand-written relation.
    let refused = |json: &str| registry::parse(DqnWithKnob::default(), json).err().map(|e| e.to_string()).unwrap_or_default();
    assert_eq!(refused(r#"{"new_knob": 1.5}"#), "invalid dqn hyperparameter `new_knob`: must be in [0, 1], got 1.5");
    assert_eq!(refused(r#"{"new_knob": 1.0}"#), "");
    assert_eq!(refused(r#"{"batch_size": 64, "buffer_size": 32}"#), "invalid dqn hyperparameter `batch_size`: larger than the buffer");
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

#[wasm_bindgen_test(unsupported = test)]
fn the_registry_decides_what_picks_the_best_evaluation() {
    use lunar_lab::eval::Stats;
    use lunar_lab::session::{Score, SessionConfig};
    for agent in REGISTRY {
        let expected = if agent.name == "gcsl" { Score::GoalSuccess } else { Score::MeanReturn };
        assert_eq!(agent.score, expected, "{}", agent.name);
        // The page's table says so too.
        let view = serde_json::to_value(agent.view()).unwrap();
        assert_eq!(view["score"], if agent.name == "gcsl" { "goal_success" } else { "mean_return" }, "{}", agent.name);
    }
    // A session over a built agent is scored as its entry says.
    let gcsl = build_agent(&AgentSetup { config_json: Some(r#"{"hidden": [8]}"#.into()), ..AgentSetup::new("gcsl", env::Config::default(), 0) }).unwrap();
    assert_eq!(SessionConfig::for_agent(gcsl.as_ref()).score, Score::GoalSuccess);
    let ppo = build_agent(&AgentSetup::new("ppo", env::Config::default(), 0)).unwrap();
    assert_eq!(SessionConfig::for_agent(ppo.as_ref()).score, Score::MeanReturn);
    let stats = Stats { mean: -50.0, goal_success: Some(0.75), ..Stats::default() };
    assert_eq!((Score::MeanReturn.of(&stats), Score::GoalSuccess.of(&stats)), (-50.0, 0.75));
}

#[wasm_bindgen_test(unsupported = test)]
fn only_dagger_has_rounds_and_an_expert_to_set_up() {
    let dagger = registry::info("dagger").unwrap();
    assert_eq!((dagger.round_length)("{}"), Some(2000), "DAgger's default updates per round");
    assert_eq!((dagger.round_length)(r#"{"updates_per_iteration": 300}"#), Some(300));
    assert_eq!((dagger.round_length)(r#"{"updates_per_iteration": 0}"#), None, "hyperparameters that do not validate");
    let mut config = serde_json::json!({"beta": 0.5});
    dagger.set_expert(&mut config, Some(3), true).unwrap();
    assert_eq!(config, serde_json::json!({"beta": 0.5, "iterations": 3, "expert": "policy"}));
    assert!((dagger.validate)(&config.to_string()).is_ok(), "what set_expert writes is DAgger's own hyperparameters");
    let mut config = serde_json::json!({});
    dagger.set_expert(&mut config, None, false).unwrap();
    assert_eq!(config, serde_json::json!({}), "the heuristic is the default expert");
    for agent in REGISTRY.iter().filter(|a| a.name != "dagger") {
        assert!(agent.expert.is_none() && (agent.round_length)("{}").is_none(), "{}", agent.name);
        let err = agent.set_expert(&mut serde_json::json!({}), Some(1), false).unwrap_err();
        assert!(err.to_string().contains("is not taught by an expert"), "{}: {err}", agent.name);
    }
}

/// The words of `source`, lower case: split at every character that is not a letter or a digit
/// and where a lower-case letter or digit is followed by an upper-case one (`DaggerArgs`,
/// `as_dagger_mut` and `"--agent dagger"` all hold the word `dagger`).
fn words(source: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut word = String::new();
    let mut previous = ' ';
    for c in source.chars() {
        let boundary = !c.is_ascii_alphanumeric() || (c.is_ascii_uppercase() && (previous.is_ascii_lowercase() || previous.is_ascii_digit()));
        if boundary && !word.is_empty() {
            out.push(std::mem::take(&mut word).to_lowercase());
        }
        if c.is_ascii_alphanumeric() {
            word.push(c);
        }
        previous = c;
    }
    if !word.is_empty() {
        out.push(word.to_lowercase());
    }
    out
}

/// The agents' names among the words of `source`.
fn agents_named(source: &str) -> Vec<String> {
    words(source).into_iter().filter(|w| AGENT_NAMES.contains(&w.as_str())).collect()
}

#[wasm_bindgen_test(unsupported = test)]
fn lunar_train_names_no_agent() {
    // `lunar train` is the session and a printer: what differs between agents (the score that picks
    // the best weights, when to evaluate, how an expert teaches) comes from the registry and the
    // agents' capabilities, so its source names none of them, in code, messages or comments.
    let cli = include_str!("../src/bin/lunar.rs");
    // An item of lunar.rs: from the line that starts with `head` to the next closing brace at the
    // start of a line.
    let item = |head: &str| {
        let start = cli.find(&format!("\n{head}")).unwrap_or_else(|| panic!("lunar.rs has no `{head}`"));
        let end = start + cli[start..].find("\n}\n").expect("the item ends");
        &cli[start..end]
    };
    let train = item("fn train(");
    assert!(train.contains("Session::new") && train.lines().count() > 100, "not the train command:\n{train}");
    let expert = item("impl ExpertArgs");
    assert!(expert.contains("fn build("), "not the expert options:\n{expert}");
    for (what, source) in [("`lunar train`", train), ("its expert options", expert)] {
        let named = agents_named(source);
        assert!(named.is_empty(), "{what} names {named:?}: ask the registry or a capability instead");
    }
    // The check sees the ways a name can be spelt.
    assert_eq!(
        agents_named(r#"if name == "dagger" { DaggerArgs::take() } else if agent.as_gcsl_mut().is_some() { AgentKind::Gcsl } // DQN"#),
        ["dagger", "dagger", "gcsl", "gcsl", "dqn"]
    );
    assert!(agents_named("abc_debug rollout_shards GoalSuccess expert_labelled_steps").is_empty());
}
