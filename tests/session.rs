//! The training session: chunks, periodic greedy evaluation on seeds disjoint from training, the
//! best weights kept, the target score, and time counted from the injected clock only.

use std::cell::Cell;
use std::rc::Rc;

use lunar_lab::agents::{Agent, AgentSetup, build_agent};
use lunar_lab::env;
use lunar_lab::eval;
use lunar_lab::session::{Score, Session, SessionConfig};
use wasm_bindgen_test::wasm_bindgen_test;

fn small_dqn(total: u64) -> Box<dyn Agent> {
    let config = format!(r#"{{"total_steps": {total}, "hidden": [16], "batch_size": 16, "buffer_size": 1000, "learning_starts": 100}}"#);
    build_agent(&AgentSetup { config_json: Some(config), ..AgentSetup::new("dqn", env::Config::default(), 3) }).unwrap()
}

/// A clock that advances one second per reading.
fn ticking() -> (Box<dyn FnMut() -> f64>, Rc<Cell<f64>>) {
    let t = Rc::new(Cell::new(0.0));
    let c = t.clone();
    (Box::new(move || { c.set(c.get() + 1.0); c.get() }), t)
}

#[wasm_bindgen_test(unsupported = test)]
fn evaluates_every_interval_and_at_the_end_and_keeps_the_best() {
    let mut agent = small_dqn(1000);
    let config = SessionConfig { eval_every: Some(300), eval_episodes: 2, keep_best: true, ..SessionConfig::default() };
    let (clock, _) = ticking();
    let mut session = Session::new(agent.as_ref(), config, clock);
    let mut evals = Vec::new();
    let mut reports = 0;
    session
        .run(agent.as_mut(), 100, &mut |p| {
            reports += 1;
            assert!(p.train_seconds.is_some());
            evals.extend(p.evaluation.clone());
        })
        .unwrap();
    assert_eq!(reports, 10);
    let at: Vec<u64> = evals.iter().map(|e| e.at).collect();
    assert_eq!(at, vec![300, 600, 900, 1000], "every 300 steps and when training finishes");
    // The evaluation is the agent's greedy policy on the session's seeds, done again here.
    let seeds = eval::seeds(SessionConfig::default().eval_first_seed, 2);
    let again = agent.evaluate(&seeds, true).unwrap();
    assert_eq!(again.returns, evals.last().unwrap().stats.returns);
    // The best flag marks each new maximum, and the kept weights are those of the best one.
    let mut best = f32::NEG_INFINITY;
    for e in &evals {
        assert_eq!(e.best, e.stats.mean > best, "{e:?}");
        best = best.max(e.stats.mean);
    }
    let kept = session.best().expect("kept");
    assert_eq!(kept.score, best);
    let mut reloaded = lunar_lab::agents::load_agent(&kept.weights, None).unwrap();
    assert_eq!(reloaded.evaluate(&seeds, true).unwrap().mean, best);
    assert!(session.done(agent.as_ref()));
}

#[wasm_bindgen_test(unsupported = test)]
fn time_is_the_clock_inside_train_for_only() {
    let mut agent = small_dqn(400);
    let (clock, _) = ticking();
    let mut session = Session::new(agent.as_ref(), SessionConfig { eval_every: Some(200), eval_episodes: 1, ..SessionConfig::default() }, clock);
    let p = session.step(agent.as_mut(), 100).unwrap();
    // One tick between the two readings around train_for: one second for 100 steps.
    assert_eq!(p.train_seconds, Some(1.0));
    assert_eq!(p.steps_per_second, Some(100.0));
    let p = session.step(agent.as_mut(), 100).unwrap();
    assert!(p.evaluation.is_some());
    assert_eq!(p.train_seconds, Some(2.0), "the evaluation's time is not training time");
    assert_eq!(session.eval_seconds(), 1.0);
}

#[wasm_bindgen_test(unsupported = test)]
fn a_reached_target_ends_the_run_unless_keeping_the_best() {
    for keep_best in [false, true] {
        let mut agent = small_dqn(1000);
        // Any return clears -1e9: the first evaluation reaches the target.
        let config = SessionConfig { eval_every: Some(200), eval_episodes: 1, stop_at: Some(-1e9), keep_best, ..SessionConfig::default() };
        let (clock, _) = ticking();
        let mut session = Session::new(agent.as_ref(), config, clock);
        session.run(agent.as_mut(), 100, &mut |_| {}).unwrap();
        let reached = session.reached().expect("reached");
        assert_eq!(reached.env_steps, 200);
        let steps = agent.progress().env_steps;
        assert_eq!(steps, if keep_best { 1000 } else { 200 }, "keep_best {keep_best}");
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn gcsl_is_scored_by_its_landing_goal() {
    let config = r#"{"total_steps": 600, "hidden": [16], "random_episodes": 1, "batch_size": 16}"#;
    let mut agent = build_agent(&AgentSetup { config_json: Some(config.into()), ..AgentSetup::new("gcsl", env::Config::default(), 1) }).unwrap();
    let session_config = SessionConfig { eval_every: Some(10_000), eval_episodes: 2, score: Score::GoalSuccess, keep_best: true, ..SessionConfig::default() };
    let (clock, _) = ticking();
    let mut session = Session::new(agent.as_ref(), session_config, clock);
    let mut last = None;
    session.run(agent.as_mut(), 10_000, &mut |p| last = p.evaluation.clone()).unwrap();
    let e = last.expect("an evaluation when training finished");
    let success = e.stats.goal_success.expect("GCSL reports its goal success");
    assert_eq!(session.best().unwrap().score, success);
}
