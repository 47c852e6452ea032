//! Hyperparameter search: the samplers and pruners of `tune` on synthetic objectives and hand-made
//! curves, the search spaces of `study` against the registry, the study file, and `lunar tune`.

use lunar_lab::agents::registry::{self, REGISTRY};
use lunar_lab::study::{self, Ended, Settings, Study};
use lunar_lab::tune::pruner::median;
use lunar_lab::tune::{self, Dimension, Dist, Intermediate, Params, Pruner, Sampler, Space, Trial, TrialState};
use serde_json::{Value, json};
use wasm_bindgen_test::wasm_bindgen_test;

fn synthetic_space() -> Space {
    vec![
        Dimension { name: "lr".into(), dist: Dist::Float { low: 1e-5, high: 1e-1, log: true } },
        Dimension { name: "x".into(), dist: Dist::Float { low: -5.0, high: 5.0, log: false } },
        Dimension { name: "n".into(), dist: Dist::Int { low: 1, high: 64, log: false } },
        Dimension { name: "width".into(), dist: Dist::Int { low: 4, high: 1024, log: true } },
        Dimension { name: "act".into(), dist: Dist::Categorical { values: vec![json!("a"), json!("b"), json!("c"), json!("d")] } },
    ]
}

/// Maximum 0 at lr = 1e-3, x = 1.3, n = 20, width = 128, act = "c".
fn synthetic_objective(p: &Params) -> f64 {
    let lr = p["lr"].as_f64().unwrap();
    let x = p["x"].as_f64().unwrap();
    let n = p["n"].as_i64().unwrap() as f64;
    let width = p["width"].as_i64().unwrap() as f64;
    let act = if p["act"] == json!("c") { 0.0 } else { 1.0 };
    -((lr.ln() - 1e-3f64.ln()).powi(2) / 4.0 + (x - 1.3).powi(2) + ((n - 20.0) / 10.0).powi(2) + (width / 128.0).ln().powi(2) + act)
}

/// Runs `trials` sequential trials of `sampler` on `objective`; returns them.
fn run(sampler: &Sampler, space: &Space, seed: u64, trials: usize, objective: &dyn Fn(&Params) -> f64) -> Vec<Trial> {
    let mut history: Vec<Trial> = Vec::new();
    for number in 0..trials {
        let params = sampler.sample(space, &history, &mut tune::trial_rng(seed, number));
        let value = objective(&params);
        history.push(Trial {
            number,
            state: TrialState::Complete,
            params,
            intermediate: vec![Intermediate { step: 1, value }],
            value: Some(value),
            error: None,
        });
    }
    history
}

fn best_value(trials: &[Trial]) -> f64 {
    trials.iter().filter_map(|t| t.value).fold(f64::NEG_INFINITY, f64::max)
}

/// The bar, set before the first run: over 11 sampler seeds and 60 trials each, TPE's median
/// best value is higher than random search's and TPE finds the better best on most seeds.
#[wasm_bindgen_test(unsupported = test)]
fn tpe_beats_random_search_on_a_synthetic_objective_with_a_known_optimum() {
    let space = synthetic_space();
    let seeds: Vec<u64> = (0..11).collect();
    let best = |sampler: &Sampler| -> Vec<f64> { seeds.iter().map(|&s| best_value(&run(sampler, &space, s, 60, &synthetic_objective))).collect() };
    let tpe = best(&Sampler::tpe());
    let random = best(&Sampler::Random);
    let wins = tpe.iter().zip(&random).filter(|(t, r)| t > r).count();
    let (tpe_median, random_median) = (median(tpe.clone()).unwrap(), median(random.clone()).unwrap());
    println!("best after 60 trials, median over {} seeds: TPE {tpe_median:.3}, random {random_median:.3}; TPE better on {wins}", seeds.len());
    assert!(tpe_median > random_median, "TPE {tpe:?} vs random {random:?}");
    assert!(wins > seeds.len() / 2, "TPE better on only {wins} of {} seeds: {tpe:?} vs {random:?}", seeds.len());
}

#[wasm_bindgen_test(unsupported = test)]
fn samples_respect_the_space_its_scales_and_types() {
    let space = synthetic_space();
    for sampler in [Sampler::Random, Sampler::tpe()] {
        // 300 trials: TPE samples from its model after the first 10.
        let trials = run(&sampler, &space, 5, 300, &synthetic_objective);
        for t in &trials {
            assert_eq!(t.params.len(), space.len());
            for d in &space {
                let v = &t.params[&d.name];
                assert!(d.dist.contains(v), "{}: {} = {v} outside {:?}", sampler.name(), d.name, d.dist);
                if let Dist::Int { .. } = d.dist {
                    assert!(v.is_i64(), "{} = {v} is not an integer", d.name);
                }
            }
        }
        if sampler == Sampler::Random {
            // Log-uniform: half the draws below the geometric midpoint 1e-3 of [1e-5, 1e-1].
            let below = trials.iter().filter(|t| t.params["lr"].as_f64().unwrap() < 1e-3).count() as f64 / trials.len() as f64;
            assert!((0.4..0.6).contains(&below), "share of lr below 1e-3: {below}");
            // Log integers: P(width <= 64) = ln(64.5 / 3.5) / ln(1024.5 / 3.5) ≈ 0.51 (uniform: 0.06).
            let small = trials.iter().filter(|t| t.params["width"].as_i64().unwrap() <= 64).count() as f64 / trials.len() as f64;
            assert!((0.4..0.62).contains(&small), "share of width <= 64: {small}");
            for value in ["a", "b", "c", "d"] {
                assert!(trials.iter().any(|t| t.params["act"] == json!(value)), "category {value} never drawn");
            }
            for n in [1, 64] {
                assert!(trials.iter().any(|t| t.params["n"] == json!(n)), "integer bound {n} never drawn");
            }
        } else {
            // After the random start the model concentrates near the optimum.
            let late: Vec<&Trial> = trials[200..].iter().collect();
            let near = late.iter().filter(|t| (t.params["x"].as_f64().unwrap() - 1.3).abs() < 1.0).count();
            assert!(near > late.len() / 2, "only {near} of the last 100 TPE trials within 1 of x = 1.3");
        }
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn the_same_seed_gives_the_same_trials() {
    let space = synthetic_space();
    for sampler in [Sampler::Random, Sampler::tpe()] {
        let a = run(&sampler, &space, 42, 30, &synthetic_objective);
        let b = run(&sampler, &space, 42, 30, &synthetic_objective);
        let c = run(&sampler, &space, 43, 30, &synthetic_objective);
        assert_eq!(a, b, "{}", sampler.name());
        assert_ne!(a, c, "{}", sampler.name());
        // The trials after TPE's random start differ from random search's with the same seed.
        if let Sampler::Tpe(_) = sampler {
            let random = run(&Sampler::Random, &space, 42, 30, &synthetic_objective);
            assert_eq!(a[..10], random[..10]);
            assert_ne!(a[10..], random[10..]);
        }
    }
}

fn curve(number: usize, state: TrialState, values: &[f64]) -> Trial {
    Trial {
        number,
        state,
        params: Params::new(),
        intermediate: values.iter().enumerate().map(|(i, &value)| Intermediate { step: (i as u64 + 1) * 100, value }).collect(),
        value: (state == TrialState::Complete).then(|| values.iter().sum::<f64>() / values.len() as f64),
        error: None,
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn the_median_pruner_stops_trials_below_the_median_of_complete_trials_at_the_same_step() {
    let mut others = vec![
        curve(0, TrialState::Complete, &[10.0, 20.0, 30.0]),
        curve(1, TrialState::Complete, &[0.0, 10.0, 20.0]),
        curve(2, TrialState::Complete, &[-10.0, 0.0, 10.0]),
        // Neither pruned nor running trials count towards the median.
        curve(3, TrialState::Pruned, &[-100.0]),
        curve(4, TrialState::Running, &[-100.0, -100.0]),
    ];
    let pruner = Pruner::Median { n_startup_trials: 3, n_warmup_steps: 0 };
    let decide = |p: &Pruner, values: &[f64], others: &[Trial]| p.should_prune(&curve(9, TrialState::Running, values), others);
    // Medians: 0 at step 100, 10 at step 200, 20 at step 300.
    assert!(decide(&pruner, &[-1.0], &others));
    assert!(!decide(&pruner, &[0.0], &others), "at the median goes on");
    assert!(!decide(&pruner, &[1.0], &others));
    assert!(decide(&pruner, &[5.0, 9.0], &others));
    assert!(!decide(&pruner, &[-5.0, 15.0], &others));
    // Optuna's rule: the trial's best value so far is what is compared.
    assert!(!decide(&pruner, &[25.0, 5.0], &others), "a best of 25 is above the median 10");
    // No pruning before n_startup_trials complete trials, nor before the warm-up.
    assert!(!decide(&Pruner::Median { n_startup_trials: 4, n_warmup_steps: 0 }, &[-50.0], &others));
    assert!(!decide(&Pruner::Median { n_startup_trials: 3, n_warmup_steps: 200 }, &[-50.0], &others));
    assert!(decide(&Pruner::Median { n_startup_trials: 3, n_warmup_steps: 200 }, &[-50.0, -50.0], &others));
    assert!(!decide(&Pruner::None, &[-50.0], &others));
    // A step no complete trial reported decides nothing.
    others.truncate(3);
    let long = [50.0, 50.0, 50.0, -1000.0];
    assert!(!decide(&pruner, &long, &others));
    // An even count: the mean of the middle two.
    others.push(curve(3, TrialState::Complete, &[-20.0]));
    assert_eq!(median(vec![10.0, 0.0, -10.0, -20.0]), Some(-5.0));
    assert!(decide(&pruner, &[-6.0], &others));
    assert!(!decide(&pruner, &[-4.0], &others));
}

#[wasm_bindgen_test(unsupported = test)]
fn asha_keeps_the_top_third_at_each_rung() {
    // Rungs at 100, 300 and 900 steps.
    let pruner = Pruner::Asha { min_resource: 100, reduction_factor: 3 };
    let at = |values: &[(u64, f64)], number: usize, state: TrialState| Trial {
        number,
        state,
        params: Params::new(),
        intermediate: values.iter().map(|&(step, value)| Intermediate { step, value }).collect(),
        value: None,
        error: None,
    };
    let one = |v: f64, number: usize| at(&[(100, v)], number, TrialState::Pruned);
    // The first trial to reach a rung goes on; the second only if it is the better one.
    assert!(!pruner.should_prune(&one(0.0, 0), &[]));
    assert!(pruner.should_prune(&one(-1.0, 1), &[one(0.0, 0)]));
    assert!(!pruner.should_prune(&one(1.0, 1), &[one(0.0, 0)]));
    // Five trials at rung 100 (any state counts); with the new one, 6 values keep the top 2.
    let others: Vec<Trial> = [5.0, 4.0, 3.0, 2.0, 1.0].iter().enumerate().map(|(i, &v)| one(v, i)).collect();
    assert!(!pruner.should_prune(&one(4.0, 9), &others), "ties with the second best go on");
    assert!(pruner.should_prune(&one(3.5, 9), &others));
    // Between rungs nothing is decided, even for a poor value.
    let between = at(&[(100, 6.0), (200, -100.0)], 9, TrialState::Running);
    assert!(!pruner.should_prune(&between, &others));
    // Rung 300: compared only with the trials that reached it.
    let mut further = others.clone();
    further.push(at(&[(100, 6.0), (300, 50.0)], 6, TrialState::Complete));
    assert!(pruner.should_prune(&at(&[(100, 6.0), (200, 0.0), (300, 40.0)], 9, TrialState::Running), &further));
    assert!(!pruner.should_prune(&at(&[(100, 6.0), (200, 0.0), (300, 60.0)], 9, TrialState::Running), &further));
    // A report past several rungs decides each: good enough at 300 but not at 100.
    let skipped = at(&[(400, 0.5)], 9, TrialState::Running);
    assert!(pruner.should_prune(&skipped, &further));
}

fn space_of(agent: &str, file: &str) -> Result<(Space, Params), String> {
    study::resolve_space(registry::info(agent).unwrap(), Some(file)).map_err(|e| e.to_string())
}

#[wasm_bindgen_test(unsupported = test)]
fn every_default_search_range_lies_within_the_registry_bounds_and_trains() {
    for info in REGISTRY {
        let (space, fixed) = study::resolve_space(info, None).unwrap_or_else(|e| panic!("{}: {e}", info.name));
        assert!(fixed.is_empty());
        assert!(!space.is_empty(), "{} has nothing to tune", info.name);
        // Every corner value is a configuration the agent accepts.
        for pick_last in [false, true] {
            let mut config = json!({});
            for (prefix, _) in info.nested {
                config[*prefix] = (info.defaults)()[*prefix].clone();
            }
            for d in &space {
                let v = match &d.dist {
                    Dist::Float { low, high, .. } => json!(if pick_last { *high } else { *low }),
                    Dist::Int { low, high, .. } => json!(if pick_last { *high } else { *low }),
                    Dist::Categorical { values } => if pick_last { values.last() } else { values.first() }.unwrap().clone(),
                };
                registry::set_path(&mut config, &d.name, v).unwrap();
            }
            (info.validate)(&config.to_string()).unwrap_or_else(|e| panic!("{}: {config}: {e}", info.name));
        }
    }
    let ppo = study::default_space(registry::info("ppo").unwrap());
    let lr = ppo.iter().find(|d| d.name == "learning_rate").unwrap();
    assert!(matches!(lr.dist, Dist::Float { log: true, .. }));
    let act = ppo.iter().find(|d| d.name == "activation").unwrap();
    assert_eq!(act.dist, Dist::Categorical { values: vec![json!("relu"), json!("tanh")] });
    // GAIL searches its nested PPO too.
    let gail = study::default_space(registry::info("gail").unwrap());
    assert!(gail.iter().any(|d| d.name == "ppo.learning_rate"));
}

#[wasm_bindgen_test(unsupported = test)]
fn a_space_file_narrows_widens_and_fixes_and_bad_ones_name_the_parameter() {
    let (space, fixed) = space_of(
        "ppo",
        r#"{"learning_rate": {"low": 1e-4, "high": 1e-3}, "batch_size": {"values": [64, 128]}, "gamma": 0.99,
            "n_envs": {"low": 4, "high": 32, "log": true}, "ent_coef": {"low": 0, "high": 0.05, "log": false}}"#,
    )
    .unwrap();
    let get = |name: &str| space.iter().find(|d| d.name == name).map(|d| d.dist.clone());
    assert_eq!(get("learning_rate"), Some(Dist::Float { low: 1e-4, high: 1e-3, log: true }), "the default's log scale is kept");
    assert_eq!(get("batch_size"), Some(Dist::Categorical { values: vec![json!(64), json!(128)] }));
    assert_eq!(get("n_envs"), Some(Dist::Int { low: 4, high: 32, log: true }), "a parameter without a default range can be searched");
    assert_eq!(get("ent_coef"), Some(Dist::Float { low: 0.0, high: 0.05, log: false }));
    assert_eq!(get("gamma"), None);
    assert_eq!(fixed.get("gamma"), Some(&json!(0.99)));

    for (file, words) in [
        (r#"{"learning_rate": {"low": 1e-3, "high": 1e-4}}"#, &["learning_rate", "inverted"][..]),
        (r#"{"learning_rate": {"low": 1e-3, "high": 1e-3}}"#, &["learning_rate", "empty"]),
        (r#"{"ent_coef": {"low": 0, "high": 0.1, "log": true}}"#, &["ent_coef", "log range", "above 0"]),
        (r#"{"batch_size": {"values": []}}"#, &["batch_size", "at least one value"]),
        (r#"{"bogus": 1}"#, &["bogus", "unknown parameter", "learning_rate"]),
        (r#"{"gamma": {"low": 0.9, "high": 1.5}}"#, &["gamma", "at most 1"]),
        (r#"{"learning_rate": {"low": 0, "high": 1e-3, "log": false}}"#, &["learning_rate", "above 0"]),
        (r#"{"n_epochs": {"low": 1.5, "high": 3}}"#, &["n_epochs", "integer"]),
        (r#"{"activation": "sigmoid"}"#, &["activation", "relu"]),
        (r#"{"hidden": {"values": [[64, 64], [0]]}}"#, &["hidden", "at least 1"]),
        (r#"{"hidden": {"low": 1, "high": 3}}"#, &["hidden", "values"]),
        (r#"{"total_steps": 1000}"#, &["total_steps", "--steps"]),
        (r#"{"learning_rate": {"low": 1e-4}}"#, &["learning_rate", "high"]),
        (r#"{"learning_rate": {"min": 1e-4, "high": 1e-3}}"#, &["learning_rate", "min"]),
        (r#"{"gamma": {"values": [0.9, 0.9]}}"#, &["gamma", "twice"]),
        ("[1, 2]", &["JSON object"]),
        ("{\"gamma\": ", &["not JSON"]),
    ] {
        let e = space_of("ppo", file).expect_err(file);
        for w in words {
            assert!(e.contains(w), "{file}: `{e}` does not say `{w}`");
        }
    }
}

fn tiny_settings(agent: &str, sampler: Sampler) -> Settings {
    Settings { agent: agent.into(), steps: 400, eval_every: 200, eval_episodes: 1, last_k: 3, seed: 7, sampler, pruner: Pruner::median(), seeds_per_trial: 1 }
}

const TINY_DQN: &str = r#"{"hidden": [16], "buffer_size": 1000, "learning_starts": {"values": [0, 100]}, "batch_size": 32,
    "train_freq": {"values": [4, 8]}, "target_update_interval": 100, "activation": "relu"}"#;

#[wasm_bindgen_test(unsupported = test)]
fn a_study_file_round_trips_and_resumes_its_interrupted_trials() {
    let mut study = Study::new(tiny_settings("ppo", Sampler::Random), None).unwrap();
    let a = study.ask(10).unwrap().unwrap();
    let b = study.ask(10).unwrap().unwrap();
    let c = study.ask(10).unwrap().unwrap();
    assert_eq!((a.number, b.number, c.number), (0, 1, 2));
    assert_eq!(a.config["total_steps"], json!(400));
    assert_eq!((a.seed, b.seed), (7, 8));
    assert!(!study.report(0, 200, 10.0));
    assert!(!study.report(0, 400, 20.0));
    study.finish(0, Ok(Ended::Complete));
    study.report(1, 200, -5.0);
    study.finish(1, Ok(Ended::Pruned));
    // An f32 mean as the session gives it, with more digits than a JSON reader may parse exactly.
    study.report(2, 200, -192.70743f32 as f64);
    assert_eq!(study.trials[0].value, Some(15.0), "the mean of the last (up to 3) evaluations");

    let text = study.to_json();
    let mut back = Study::from_json(&text, "ppo").unwrap();
    assert_eq!(back.to_json(), text);
    assert_eq!(back.trials, study.trials, "the values read back are the ones written");
    assert_eq!(back.trials[1].state, TrialState::Pruned);
    // The interrupted trial runs again first, same number and parameters, curve cleared.
    assert_eq!(back.pending_reruns(), 1);
    let again = back.ask(10).unwrap().unwrap();
    assert_eq!((again.number, &again.params), (2, &c.params));
    assert!(back.trials[2].intermediate.is_empty());
    assert_eq!(back.ask(10).unwrap().unwrap().number, 3);
    assert_eq!(back.ask(4).unwrap(), None, "4 trials handed out");
    assert_eq!(back.best().map(|t| t.number), Some(0));
    let best = back.best_config().unwrap().unwrap();
    for (k, v) in &a.params {
        assert_eq!(&best[k.as_str()], v);
    }

    // Resuming under other settings is refused, naming the setting.
    let mut other = tiny_settings("ppo", Sampler::Random);
    other.steps = 800;
    assert!(back.check_same(&other, None).unwrap_err().to_string().contains("steps"));
    assert!(back.check_same(&tiny_settings("ppo", Sampler::tpe()), None).unwrap_err().to_string().contains("sampler"));
    assert!(back.check_same(&tiny_settings("ppo", Sampler::Random), Some(r#"{"gamma": 0.9}"#)).unwrap_err().to_string().contains("space"));
    back.check_same(&tiny_settings("ppo", Sampler::Random), None).unwrap();
}

#[wasm_bindgen_test(unsupported = test)]
fn a_study_file_of_another_agent_or_edited_into_nonsense_is_refused() {
    let mut study = Study::new(tiny_settings("ppo", Sampler::Random), None).unwrap();
    study.ask(5).unwrap();
    study.report(0, 200, 1.0);
    study.finish(0, Ok(Ended::Complete));
    let text = study.to_json();
    let e = Study::from_json(&text, "dqn").unwrap_err().to_string();
    assert!(e.contains("`ppo`") && e.contains("`dqn`"), "{e}");

    let edit = |f: &dyn Fn(&mut Value)| -> String {
        let mut v: Value = serde_json::from_str(&text).unwrap();
        f(&mut v);
        match Study::from_json(&v.to_string(), "ppo") {
            Ok(_) => panic!("accepted an edited study: {v}"),
            Err(e) => e.to_string(),
        }
    };
    type Edit<'a> = &'a dyn Fn(&mut Value);
    let cases: Vec<(Edit, &str)> = vec![
        (&|v| v["trials"][0]["params"]["learning_rate"] = json!(5.0), "outside the space"),
        (&|v| v["trials"][0]["params"]["gamma"] = json!("high"), "outside the space"),
        (&|v| v["trials"][0]["state"] = json!("finished"), "does not read"),
        (&|v| v["trials"][0]["value"] = Value::Null, "value"),
        (&|v| v["trials"][0]["number"] = json!(3), "numbered 3"),
        (&|v| v["trials"][0]["intermediate"][0]["step"] = json!(10_000), "past the trial's steps"),
        (&|v| v["space"][0]["low"] = json!(-1.0), "n_steps"),
        (&|v| v["space"][0] = json!({"name": "warp", "kind": "float", "low": 0, "high": 1, "log": false}), "unknown parameter"),
        (&|v| v["settings"]["eval_every"] = json!(0), "eval_every"),
        (&|v| v["settings"]["agent"] = json!("nobody"), "`nobody`"),
        (&|v| v["version"] = json!(2), "version"),
        (&|v| v["format"] = json!("something"), "not a study file"),
        (&|v| v["extra"] = json!(1), "does not read"),
    ];
    for (change, words) in cases {
        let e = edit(change);
        assert!(e.contains(words), "`{e}` does not say `{words}`");
    }
    assert!(Study::from_json(&text[..text.len() / 2], "ppo").unwrap_err().to_string().contains("not JSON"));
}

#[wasm_bindgen_test(unsupported = test)]
fn a_tiny_study_trains_its_trials_and_its_best_config_builds() {
    let mut study = Study::new(tiny_settings("dqn", Sampler::Random), Some(TINY_DQN)).unwrap();
    assert_eq!(study.space.len(), 6, "{:?}", study.space.iter().map(|d| &d.name).collect::<Vec<_>>());
    while let Some(ask) = study.ask(3).unwrap() {
        let mut steps = Vec::new();
        let result = {
            let study = &mut study;
            let mut report = |step: u64, value: f64| {
                steps.push(step);
                study.report(ask.number, step, value)
            };
            study::run_trial(&tiny_settings("dqn", Sampler::Random), &ask.config, ask.seed, None, Box::new(|| 0.0), &mut report)
        };
        assert_eq!(steps, [200, 400]);
        study.finish(ask.number, result);
    }
    assert_eq!(study.counts(), (3, 0, 0, 0));
    let best = study.best_config().unwrap().unwrap();
    assert_eq!((best["total_steps"].clone(), best["hidden"].clone()), (json!(400), json!([16])));
    (registry::info("dqn").unwrap().validate)(&best.to_string()).unwrap();
    // A configuration the agent refuses fails its trial with the agent's reason.
    let mut refused = Study::new(tiny_settings("dqn", Sampler::Random), Some(r#"{"batch_size": 32, "buffer_size": 16}"#)).unwrap();
    let ask = refused.ask(1).unwrap().unwrap();
    let result = study::run_trial(&refused.settings.clone(), &ask.config, ask.seed, None, Box::new(|| 0.0), &mut |_, _| false);
    refused.finish(0, result);
    assert_eq!(refused.trials[0].state, TrialState::Failed);
}

/// The evaluation seeds (from the session's first one) are none of a trial's training episodes'.
#[wasm_bindgen_test(unsupported = test)]
fn evaluation_seeds_are_disjoint_from_the_trials_training_seeds() {
    let first = lunar_lab::session::DEFAULT_EVAL_FIRST_SEED;
    let eval = first..first + 10_000;
    for trial_seed in 0..40u64 {
        for env in 0..16 {
            for episode in 0..200 {
                let s = lunar_lab::env::episode_seed(trial_seed, env, episode);
                assert!(!eval.contains(&s), "trial seed {trial_seed}, env {env}, episode {episode} trains on eval seed {s}");
            }
        }
    }
}

#[cfg(not(target_arch = "wasm32"))]
mod cli_support;

#[cfg(not(target_arch = "wasm32"))]
mod cli {
    use super::cli_support::lunar;
    use std::path::{Path, PathBuf};

    use super::TINY_DQN;

    fn scratch(name: &str) -> PathBuf {
        let dir = super::cli_support::scratch("tune-cli", name);
        std::fs::write(dir.join("space.json"), TINY_DQN).unwrap();
        dir
    }

    fn tune(dir: &Path, agent: &str, trials: &str) -> (bool, String) {
        lunar(
            dir,
            &[
                "tune", "--agent", agent, "--trials", trials, "--steps", "400", "--eval-every", "200", "--eval-episodes", "1", "--threads", "2",
                "--space", "space.json", "--pruner", "none", "--out-dir", "study",
            ],
        )
    }

    #[test]
    fn lunar_tune_runs_resumes_and_writes_a_config_lunar_train_takes() {
        let dir = scratch("ok");
        let (ok, log) = tune(&dir, "dqn", "2");
        assert!(ok, "{log}");
        assert_eq!(log.matches("complete  value").count(), 2, "{log}");
        assert!(log.contains("importance: needs 3 complete trials (2 so far)"), "{log}");
        let first: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("study/study.json")).unwrap()).unwrap();
        assert_eq!(first["trials"].as_array().unwrap().len(), 2);

        // Interrupt trial 1 by hand (as a killed run leaves it): it runs again with the same
        // parameters and seed, so to the same value; trial 0 is kept; a third one is added.
        let mut edited = first.clone();
        edited["trials"][1]["state"] = "running".into();
        edited["trials"][1]["value"] = serde_json::Value::Null;
        std::fs::write(dir.join("study/study.json"), edited.to_string()).unwrap();
        let (ok, log) = tune(&dir, "dqn", "3");
        assert!(ok, "{log}");
        assert!(log.contains("resuming") && log.contains("1 interrupted"), "{log}");
        assert_eq!(log.matches("complete  value").count(), 2, "trial 1 again and trial 2: {log}");
        assert!(log.contains("importance over 3 complete trials") && log.contains("learning_starts"), "each dimension's figure: {log}");
        let after: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("study/study.json")).unwrap()).unwrap();
        assert_eq!(after["trials"].as_array().unwrap().len(), 3);
        assert_eq!(after["trials"][0], first["trials"][0]);
        assert_eq!(after["trials"][1], first["trials"][1], "a single-threaded trial is deterministic for its seed");

        let (ok, log) = lunar(&dir, &["train", "--agent", "dqn", "--config", "study/best.json", "--steps", "300", "--out", "w.safetensors"]);
        assert!(ok, "{log}");
        assert!(log.contains("\"hidden\":[16]"), "{log}");
    }

    #[test]
    fn lunar_tune_enqueues_the_defaults_writes_its_top_trials_and_stops_at_its_timeout() {
        let dir = scratch("enqueue");
        let run = |extra: &[&str]| {
            let mut a = vec![
                "tune", "--agent", "dqn", "--trials", "2", "--steps", "400", "--eval-every", "200", "--eval-episodes", "1", "--threads", "1",
                "--space", "space.json", "--pruner", "none", "--out-dir", "study", "--last-k", "1",
            ];
            a.extend_from_slice(extra);
            lunar(&dir, &a)
        };
        let (ok, log) = run(&["--enqueue-defaults", "--write-top", "3"]);
        assert!(ok, "{log}");
        let study: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("study/study.json")).unwrap()).unwrap();
        assert_eq!(study["enqueued"].as_array().map(Vec::len), Some(1));
        assert_eq!(study["trials"][0]["params"], study["enqueued"][0]);
        assert_eq!(study["settings"]["last_k"], 1);
        let values: Vec<f64> = (0..2).map(|i| study["trials"][i]["value"].as_f64().unwrap()).collect();
        let top = if values[1] > values[0] { 1 } else { 0 };
        let best = std::fs::read(dir.join("study/best.json")).unwrap();
        assert_eq!(best, std::fs::read(dir.join("study/top-1.json")).unwrap(), "top 1 is the best");
        assert!(dir.join("study/top-2.json").exists() && !dir.join("study/top-3.json").exists(), "two complete trials, two files: {log}");
        assert!(log.contains(&format!("top 1: trial {top} ")), "{log}");

        // Resumed without the queue it was run with: refused, the file kept.
        let before = std::fs::read(dir.join("study/study.json")).unwrap();
        let (ok, log) = run(&[]);
        assert!(!ok && log.contains("enqueued") && log.contains("left as it is"), "{log}");
        assert_eq!(std::fs::read(dir.join("study/study.json")).unwrap(), before);

        // --timeout 0: no trial starts; a bad enqueue file names its parameter and writes nothing.
        let fresh = scratch("timeout");
        let (ok, log) = lunar(
            &fresh,
            &["tune", "--agent", "dqn", "--trials", "2", "--steps", "400", "--eval-every", "200", "--space", "space.json", "--timeout", "0", "--out-dir", "study"],
        );
        assert!(ok && log.contains("0 complete, 0 pruned, 0 failed, 0 running"), "{log}");
        std::fs::write(fresh.join("trials.json"), r#"[{"train_freq": 8}, {"warp": 1}]"#).unwrap();
        let (ok, log) = lunar(
            &fresh,
            &["tune", "--agent", "dqn", "--steps", "400", "--eval-every", "200", "--space", "space.json", "--enqueue", "trials.json", "--out-dir", "other"],
        );
        assert!(!ok && log.contains("trials.json") && log.contains("trial 1") && log.contains("warp"), "{log}");
        assert!(!fresh.join("other").exists());
        for bad in [["--timeout", "-1"], ["--write-top", "0"]] {
            let (ok, log) = lunar(&fresh, &["tune", "--agent", "dqn", "--steps", "400", "--eval-every", "200", bad[0], bad[1], "--out-dir", "x"]);
            assert!(!ok && log.contains(bad[0]), "{log}");
        }
    }

    #[test]
    fn a_study_file_of_another_agent_or_broken_is_refused_and_kept() {
        let dir = scratch("bad");
        let (ok, log) = tune(&dir, "dqn", "1");
        assert!(ok, "{log}");
        let path = dir.join("study/study.json");
        let before = std::fs::read(&path).unwrap();
        let (ok, log) = tune(&dir, "ddqn", "1");
        assert!(!ok && log.contains("a study of `dqn`, not `ddqn`") && log.contains("left as it is"), "{log}");
        assert_eq!(std::fs::read(&path).unwrap(), before);
        let broken = &before[..before.len() - 20];
        std::fs::write(&path, broken).unwrap();
        let (ok, log) = tune(&dir, "dqn", "2");
        assert!(!ok && log.contains("not JSON"), "{log}");
        assert_eq!(std::fs::read(&path).unwrap(), broken);
        // A bad space file names its parameter and writes nothing.
        let fresh = scratch("badspace");
        std::fs::write(fresh.join("space.json"), r#"{"learning_rate": {"low": 0, "high": 1e-3, "log": true}}"#).unwrap();
        let (ok, log) = tune(&fresh, "dqn", "1");
        assert!(!ok && log.contains("learning_rate") && log.contains("log range"), "{log}");
        assert!(!fresh.join("study").exists());
    }
}

fn tiny_ppo_settings() -> Settings {
    Settings { agent: "ppo".into(), steps: 600, eval_every: 200, eval_episodes: 1, last_k: 3, seed: 3, sampler: Sampler::Random, pruner: Pruner::None, seeds_per_trial: 1 }
}

const TINY_PPO: &str = r#"{"n_envs": 2, "n_steps": 32, "batch_size": 32, "n_epochs": 1, "hidden": [8]}"#;

/// The page's workers train a trial in pieces sized by their clock; the evaluations must fall at
/// the same env steps and give the same values as `lunar tune`'s `run_trial`.
#[wasm_bindgen_test(unsupported = test)]
fn a_trial_trained_in_small_pieces_evaluates_where_and_as_run_trial_does() {
    let settings = tiny_ppo_settings();
    let mut study = Study::new(settings.clone(), Some(TINY_PPO)).unwrap();
    let ask = study.ask(1).unwrap().unwrap();
    let mut whole = Vec::new();
    let ended = study::run_trial(&settings, &ask.config, ask.seed, None, Box::new(|| 0.0), &mut |step, value| {
        whole.push(Intermediate { step, value });
        false
    });
    assert_eq!(ended, Ok(Ended::Complete));
    // Rollouts of 64 steps end the budget at 640, where the session evaluates once more; that is
    // no new nominal step, so it is not reported (a pruner's verdict there would judge the trial
    // against trials that completed since its report at 600).
    assert_eq!(whole.iter().map(|i| i.step).collect::<Vec<_>>(), [200, 400, 600]);
    for piece in [7u64, 64, 10_000] {
        let mut run = study::TrialRun::new(&settings, &ask.config, ask.seed, None, Box::new(|| 0.0)).unwrap();
        let mut pieces = Vec::new();
        let mut calls = 0;
        loop {
            let a = run.advance(piece).unwrap();
            calls += 1;
            assert!(a.env_steps <= a.total + 64, "a piece of {piece} ran far past the budget: {a:?}");
            pieces.extend(a.evaluation);
            if a.finished {
                break;
            }
        }
        assert_eq!(pieces, whole, "pieces of {piece} steps");
        if piece == 7 {
            assert!(calls > 20, "small pieces stay small ({calls} calls)");
        }
    }
    // A configuration the agent refuses is an error before anything trains.
    let bad = json!({"n_envs": 0});
    assert!(study::TrialRun::new(&settings, &bad, 0, None, Box::new(|| 0.0)).is_err());
}

#[wasm_bindgen_test(unsupported = test)]
fn interrupted_trials_are_handed_out_again_first_from_scratch() {
    let mut study = Study::new(tiny_settings("ppo", Sampler::Random), None).unwrap();
    let a = study.ask(5).unwrap().unwrap();
    let b = study.ask(5).unwrap().unwrap();
    study.report(0, 200, 3.0);
    study.report(1, 200, 4.0);
    study.finish(1, Ok(Ended::Complete));
    study.interrupt();
    study.interrupt();
    assert_eq!(study.pending_reruns(), 1, "trial 0 once, the complete trial 1 not at all");
    let again = study.ask(5).unwrap().unwrap();
    assert_eq!((again.number, &again.params, again.seed), (0, &a.params, a.seed));
    assert!(study.trials[0].intermediate.is_empty(), "its curve starts again");
    assert_eq!(study.ask(5).unwrap().unwrap().number, 2);
    assert_ne!(b.params, a.params);
}

/// Trials given before the sampler's (Optuna's `enqueue_trial`) run first, in order, and the
/// sampler's trials after them are the ones it would have drawn anyway.
#[wasm_bindgen_test(unsupported = test)]
fn enqueued_trials_run_first_survive_the_study_file_and_bad_ones_are_refused() {
    let defaults = (registry::info("dqn").unwrap().defaults)();
    let mut study = Study::new(tiny_settings("dqn", Sampler::Random), Some(TINY_DQN)).unwrap();
    let plain_text = study.to_json();
    assert!(!plain_text.contains("enqueued"), "a study without enqueued trials writes the format of before");
    study.enqueue(&json!({})).unwrap();
    study.enqueue(&json!({"train_freq": 8})).unwrap();
    let mut plain = Study::new(tiny_settings("dqn", Sampler::Random), Some(TINY_DQN)).unwrap();

    let first = study.ask(5).unwrap().unwrap();
    for d in &study.space {
        assert_eq!(first.params[&d.name], defaults[d.name.as_str()], "trial 0 is the defaults: {}", d.name);
        assert_eq!(first.config[d.name.as_str()], defaults[d.name.as_str()]);
    }
    let second = study.ask(5).unwrap().unwrap();
    assert_eq!(second.params["train_freq"], json!(8));
    assert_eq!(second.params["learning_starts"], defaults["learning_starts"], "left out: the default");
    let third = study.ask(5).unwrap().unwrap();
    let plain_draws: Vec<Params> = (0..3).map(|_| plain.ask(5).unwrap().unwrap().params).collect();
    assert_eq!(third.params, plain_draws[2], "the sampler's trial 2 is the one it draws without a queue");
    assert_eq!((first.seed, second.seed, third.seed), (7, 8, 9));

    // The study file keeps the queue, and a trial edited away from its enqueued values is refused.
    study.report(0, 200, 1.0);
    study.finish(0, Ok(Ended::Complete));
    let text = study.to_json();
    let back = Study::from_json(&text, "dqn").unwrap();
    assert_eq!((back.enqueued.clone(), back.to_json()), (study.enqueued.clone(), text.clone()));
    let refused = |f: &dyn Fn(&mut Value)| {
        let mut v: Value = serde_json::from_str(&text).unwrap();
        f(&mut v);
        Study::from_json(&v.to_string(), "dqn").unwrap_err().to_string()
    };
    let e = refused(&|v| v["trials"][1]["params"]["train_freq"] = json!(4));
    assert!(e.contains("trial 1") && e.contains("enqueued for it"), "{e}");
    let e = refused(&|v| v["enqueued"][0]["train_freq"] = json!(3));
    assert!(e.contains("enqueued trial 0") && e.contains("outside the space"), "{e}");
    let e = refused(&|v| v["enqueued"][1] = json!({"train_freq": 8}));
    assert!(e.contains("enqueued trial 1") && e.contains("not the space's"), "{e}");

    // Bad trials are refused with the parameter named, and the queue is left as it was.
    let mut fresh = Study::new(tiny_settings("dqn", Sampler::Random), Some(TINY_DQN)).unwrap();
    let cases: Vec<(Value, &[&str])> = vec![
        (json!({"warp": 1}), &["warp", "unknown parameter"]),
        (json!({"hidden": [32]}), &["hidden", "fixed"]),
        (json!({"train_freq": 3}), &["train_freq", "outside the space"]),
        (json!({"learning_starts": "soon"}), &["learning_starts", "outside the space"]),
        (json!([1, 2]), &["JSON object"]),
    ];
    for (values, words) in cases {
        let e = fresh.enqueue(&values).unwrap_err().to_string();
        for w in words {
            assert!(e.contains(w), "{values}: `{e}` does not say `{w}`");
        }
    }
    assert!(fresh.enqueued.is_empty());
    // A space that leaves a default out cannot enqueue the defaults without a value for it.
    let mut narrowed = Study::new(tiny_settings("dqn", Sampler::Random), Some(r#"{"learning_starts": {"values": [100, 200]}}"#)).unwrap();
    let e = narrowed.enqueue(&json!({})).unwrap_err().to_string();
    assert!(e.contains("learning_starts") && e.contains("its default 0"), "{e}");
    narrowed.enqueue(&json!({"learning_starts": 200})).unwrap();
    // Once the sampler has drawn, the queue is closed.
    fresh.ask(5).unwrap();
    assert!(fresh.enqueue(&json!({})).unwrap_err().to_string().contains("before the sampler's first"));
}

#[wasm_bindgen_test(unsupported = test)]
fn complete_trials_rank_by_objective_and_equals_by_number() {
    let mut study = Study::new(tiny_settings("ppo", Sampler::Random), None).unwrap();
    for (number, value) in [(0, 5.0), (1, 9.0), (2, -1.0), (3, 9.0), (4, 2.0)] {
        study.ask(5).unwrap();
        study.report(number, 200, value);
        study.finish(number, Ok(if number == 4 { Ended::Pruned } else { Ended::Complete }));
    }
    let order: Vec<usize> = study.ranked().iter().map(|t| t.number).collect();
    assert_eq!(order, [1, 3, 0, 2], "the pruned trial 4 is not ranked");
    assert_eq!(study.best().map(|t| t.number), Some(1));
}

fn complete(number: usize, params: Value, value: f64) -> Trial {
    let params: Params = serde_json::from_value(params).unwrap();
    Trial { number, state: TrialState::Complete, params, intermediate: vec![Intermediate { step: 1, value }], value: Some(value), error: None }
}

#[wasm_bindgen_test(unsupported = test)]
fn importance_is_the_rank_correlation_of_each_parameter_with_the_objective() {
    use tune::importance::{Measure, importance, ranks};
    let space: Space = serde_json::from_value(json!([
        {"name": "lr", "kind": "float", "low": 1e-5, "high": 1e-2, "log": true},
        {"name": "epochs", "kind": "int", "low": 1, "high": 10, "log": false},
        {"name": "batch", "kind": "categorical", "values": [32, 64]},
        {"name": "act", "kind": "categorical", "values": ["tanh", "relu"]},
    ]))
    .unwrap();
    // lr rises with the objective, epochs falls with it; a log scale ranks as its values do.
    let trials = vec![
        complete(0, json!({"lr": 1e-5, "epochs": 9, "batch": 32, "act": "tanh"}), -300.0),
        complete(1, json!({"lr": 1e-4, "epochs": 7, "batch": 32, "act": "tanh"}), -200.0),
        complete(2, json!({"lr": 1e-3, "epochs": 3, "batch": 64, "act": "relu"}), -100.0),
        complete(3, json!({"lr": 5e-3, "epochs": 2, "batch": 64, "act": "relu"}), 2000.0),
        // Pruned trials have no objective: whatever their curve, they do not count.
        Trial { state: TrialState::Pruned, value: None, ..complete(4, json!({"lr": 1e-2, "epochs": 1, "batch": 32, "act": "relu"}), -5000.0) },
    ];
    let figures = importance(&space, &trials);
    let by = |name: &str| figures.iter().find(|f| f.name == name).unwrap().clone();
    assert_eq!((by("lr").measure, by("lr").value, by("lr").trials), (Measure::Spearman, Some(1.0), 4));
    assert_eq!(by("epochs").value, Some(-1.0));
    // Numbers in a categorical are ordered: ρ, ties at their mean rank.
    assert_eq!(by("batch").measure, Measure::Spearman);
    // Unordered: η of the objective's ranks by value; for two values it is |ρ| of a 0/1 coding.
    assert_eq!(by("act").measure, Measure::CorrelationRatio);
    let eta = by("act").value.unwrap();
    let rho_batch = by("batch").value.unwrap();
    assert!((eta - rho_batch.abs()).abs() < 1e-12, "η {eta} vs |ρ| {rho_batch} of the same split");
    assert!((eta - (0.8f64).sqrt()).abs() < 1e-12, "ranks 1 2 | 3 4: between 4 of total 5, η = √0.8, got {eta}");
    assert_eq!(ranks(&[3.0, 1.0, 3.0, 2.0]), [3.5, 1.0, 3.5, 2.0]);

    // Too few complete trials, or a parameter that took one value only: no figure.
    assert!(importance(&space, &trials[..2]).iter().all(|f| f.value.is_none()));
    let same_act: Vec<Trial> = (0..4).map(|i| complete(i, json!({"lr": 1e-4 * (i + 1) as f64, "epochs": 1 + i, "batch": 32, "act": "tanh"}), i as f64)).collect();
    let figures = importance(&space, &same_act);
    assert_eq!(figures.iter().map(|f| f.value.is_some()).collect::<Vec<_>>(), [true, true, false, false]);
}

/// A trial of three seeds is the mean of three one-seed trials with those seeds, at every
/// nominal step, however its pieces are sized; trials' seeds do not overlap.
#[wasm_bindgen_test(unsupported = test)]
fn a_trial_of_several_seeds_reports_the_mean_of_its_seeds_runs() {
    let one = tiny_ppo_settings();
    let three = Settings { seeds_per_trial: 3, ..tiny_ppo_settings() };
    let mut study = Study::new(three.clone(), Some(TINY_PPO)).unwrap();
    let ask = study.ask(2).unwrap().unwrap();
    assert_eq!(study.ask(2).unwrap().unwrap().seed, ask.seed + 3, "trial 1's seeds follow trial 0's three");
    let curve = |settings: &Settings, seed: u64| {
        let mut points = Vec::new();
        study::run_trial(settings, &ask.config, seed, None, Box::new(|| 0.0), &mut |step, value| {
            points.push(Intermediate { step, value });
            false
        })
        .unwrap();
        points
    };
    let singles: Vec<Vec<Intermediate>> = (0..3).map(|k| curve(&one, ask.seed + k)).collect();
    let together = curve(&three, ask.seed);
    assert_eq!(together.iter().map(|i| i.step).collect::<Vec<_>>(), [200, 400, 600]);
    for (i, point) in together.iter().enumerate() {
        let mean = singles.iter().map(|c| c[i].value).sum::<f64>() / 3.0;
        assert!((point.value - mean).abs() < 1e-9, "at {}: {} against the seeds' mean {mean}", point.step, point.value);
    }
    assert!(singles[0] != singles[1], "the seeds train differently, so the mean is not one run's value");
    for piece in [7u64, 10_000] {
        let mut run = study::TrialRun::new(&three, &ask.config, ask.seed, None, Box::new(|| 0.0)).unwrap();
        let mut points = Vec::new();
        loop {
            let a = run.advance(piece).unwrap();
            assert!(a.total >= 3 * 600, "the budget counts every seed's steps: {a:?}");
            points.extend(a.evaluation);
            if a.finished {
                break;
            }
        }
        assert_eq!(points, together, "pieces of {piece} steps");
    }
    // Bad counts are refused, and a study file from before the setting reads as one seed.
    for bad in [0, study::MAX_SEEDS_PER_TRIAL + 1] {
        let e = Study::new(Settings { seeds_per_trial: bad, ..tiny_ppo_settings() }, None).unwrap_err().to_string();
        assert!(e.contains("seeds_per_trial"), "{bad}: {e}");
    }
    let old: Value = {
        let mut v: Value = serde_json::from_str(&Study::new(one.clone(), None).unwrap().to_json()).unwrap();
        v["settings"].as_object_mut().unwrap().remove("seeds_per_trial");
        v
    };
    let back = Study::from_json(&old.to_string(), "ppo").unwrap();
    assert_eq!(back.settings.seeds_per_trial, 1);
    assert!(back.check_same(&three, None).unwrap_err().to_string().contains("seeds_per_trial"));
}
