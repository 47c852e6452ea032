//! GCSL's goals: where a lander can rest, the at-rest flag of hindsight goals, commanding a spot,
//! the goal-steered heuristic behind "GCSL + demonstrations", and files from before the goal
//! space had a rest flag.

use lunar_lab::agents::gcsl::{
    FOOT_REACH, GoalChoice, GoalError, GoalSpace, MAX_GOAL_SLOPE, flat_spans, goal_at, ground_height, heuristic_to,
    random_goal, relabel, relabel_with, world_x,
};
use lunar_lab::agents::{self, Agent, Gcsl, GcslConfig};
use lunar_lab::demos::{Episode, Source};
use lunar_lab::env::{Action, Config, LunarLander, Outcome};
use lunar_lab::rng::Rng;
use wasm_bindgen_test::wasm_bindgen_test;

/// The committed GCSL file from before this goal space (position, angle, legs; no rest flag).
const OLD_FILE: &[u8] = include_bytes!("fixtures/gcsl_before_goals.safetensors");

fn terrain(seed: u64) -> lunar_lab::env::Terrain {
    let mut env = LunarLander::new(Config::default()).unwrap();
    env.reset(seed);
    env.terrain().clone()
}

#[wasm_bindgen_test(unsupported = test)]
fn flat_spans_hold_the_pad_and_only_ground_flat_under_both_feet() {
    let mut off_pad = 0;
    for seed in 0..50 {
        let t = terrain(seed);
        let spans = flat_spans(&t);
        // The pad (x in -0.2..0.2, flat from 8 to 12 in world units) always fits a lander centred
        // within FOOT_REACH of its ends.
        let inner = 0.2 - (FOOT_REACH / 10.0) as f32;
        assert!(spans.iter().any(|&(a, b)| a <= -inner + 1e-4 && b >= inner - 1e-4), "seed {seed}: {spans:?}");
        off_pad += spans.iter().any(|&(a, b)| b < -0.25 || a > 0.25) as usize;
        // Every point of a span passes, and no point between the spans does.
        for i in 0..=360 {
            let x = -0.9 + 1.8 * i as f32 / 360.0;
            let inside = spans.iter().any(|&(a, b)| x >= a + 1e-4 && x <= b - 1e-4);
            let edge = spans.iter().any(|&(a, b)| (x - a).abs() < 1e-4 || (x - b).abs() < 1e-4);
            match goal_at(&t, x) {
                Ok((gx, gy)) => {
                    assert!(inside || edge, "seed {seed}: {x} passes but lies outside {spans:?}");
                    assert_eq!(gx, x);
                    // The goal's y follows the ground: 0 on the pad, higher on higher ground.
                    let rise = ground_height(&t, world_x(x)) - ground_height(&t, 10.0);
                    assert!((gy as f64 - rise / (400.0 / 30.0 / 2.0)).abs() < 1e-4);
                }
                Err(GoalError::TooSteep { slope, .. }) => {
                    assert!(!inside || edge, "seed {seed}: {x} fails inside {spans:?}");
                    assert!(slope.abs() as f64 > MAX_GOAL_SLOPE);
                }
                Err(e) => panic!("seed {seed}: {x}: {e}"),
            }
        }
    }
    // Flat ground off the pad is not rare, so random goals are not all on the pad.
    assert!(off_pad >= 10, "{off_pad} of 50 terrains have flat ground off the pad");
}

#[wasm_bindgen_test(unsupported = test)]
fn goals_off_the_terrain_or_not_finite_are_refused_with_the_reason() {
    let t = terrain(3);
    for x in [1.5f32, -0.95, f32::NAN, f32::INFINITY] {
        let err = goal_at(&t, x).unwrap_err();
        assert!(matches!(err, GoalError::OffTerrain(_)), "{x}: {err}");
        assert!(err.to_string().contains("off the terrain"));
    }
    let mut gcsl = Gcsl::new(GcslConfig { hidden: vec![8], ..GcslConfig::default() }, Config::default(), 0).unwrap();
    gcsl.set_goal(&t, 0.1).unwrap();
    // A steep spot exists on this terrain: a refused goal keeps the previous one.
    let steep = (0..=180).map(|i| -0.9 + i as f32 / 100.0).find(|&x| goal_at(&t, x).is_err()).expect("a steep spot");
    let err = gcsl.set_goal(&t, steep).unwrap_err();
    assert!(err.to_string().contains("too steep"), "{err}");
    assert_eq!(gcsl.goal().0, 0.1);
    gcsl.clear_goal();
    assert_eq!(gcsl.goal(), (0.0, 0.0));
}

#[wasm_bindgen_test(unsupported = test)]
fn only_the_final_state_of_an_episode_that_came_to_rest_is_an_at_rest_goal() {
    let state = |t: usize| [t as f32, 10.0 + t as f32, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0];
    let episode = |outcome| {
        let obs = (0..4).map(state).collect();
        Episode::from_source(Source::Heuristic, 0, obs, vec![Action::Discrete(0); 4], vec![0.0; 4], state(4), true, false, Some(outcome))
    };
    let landed = episode(Outcome::Landed);
    assert_eq!(relabel(&landed, 0, 4, GoalSpace::PositionRest).goal, vec![4.0, 14.0, 1.0]);
    assert_eq!(relabel(&landed, 0, 3, GoalSpace::PositionRest).goal, vec![3.0, 13.0, 0.0], "mid-episode: moving");
    assert_eq!(relabel(&episode(Outcome::Crashed), 1, 4, GoalSpace::PositionRest).goal, vec![4.0, 14.0, 0.0]);
    // With a rest speed, a slow state on both legs counts too (these states have speed 0), but
    // not one in the air or a fast one.
    assert_eq!(relabel_with(&episode(Outcome::Crashed), 0, 3, GoalSpace::PositionRest, 0.05).goal[2], 1.0);
    let mut flying = episode(Outcome::Crashed);
    flying.obs[3][6] = 0.0;
    flying.obs[2][2] = 0.5;
    assert_eq!(relabel_with(&flying, 0, 3, GoalSpace::PositionRest, 0.05).goal[2], 0.0, "one leg up");
    assert_eq!(relabel_with(&flying, 0, 2, GoalSpace::PositionRest, 0.05).goal[2], 0.0, "too fast");
    assert_eq!(relabel_with(&flying, 0, 2, GoalSpace::PositionRest, 1.0).goal[2], 1.0);
    // The commanded goal asks for rest (or, without the flag, upright on both legs).
    assert_eq!(GoalSpace::PositionRest.command(0.3, 0.1), vec![0.3, 0.1, 1.0]);
    assert_eq!(GoalSpace::PositionAngleLegs.command(0.3, 0.1), vec![0.3, 0.1, 0.0, 1.0, 1.0]);
}

/// Flies the goal-steered heuristic to `choice`'s goals on seeds from `first`; returns the share
/// that came to rest within 0.2 of the goal.
fn steered_heuristic_rest_share(choice: GoalChoice, first: u64, n: usize) -> f32 {
    let mut env = LunarLander::new(Config::default()).unwrap();
    let (mut hits, mut flown, mut seed) = (0, 0, first);
    while flown < n {
        let mut obs = env.reset(seed);
        if let Some(goal) = lunar_lab::agents::gcsl::evaluation_goal(env.terrain(), choice, seed) {
            flown += 1;
            loop {
                let step = env.step(heuristic_to(&obs, goal));
                obs = step.obs;
                if step.terminated || step.truncated {
                    hits += lunar_lab::agents::gcsl::at_rest_on(&obs, step.outcome, goal.0, 0.2) as usize;
                    break;
                }
            }
        }
        seed += 1;
    }
    hits as f32 / n as f32
}

#[wasm_bindgen_test(unsupported = test)]
fn the_steered_heuristic_comes_to_rest_on_its_goal() {
    // The demonstrator of "GCSL + demonstrations": it must land where it is sent, or the seeded
    // data would teach the wrong arrivals.
    let pad = steered_heuristic_rest_share(GoalChoice::Pad, 500, 20);
    let off = steered_heuristic_rest_share(GoalChoice::OffPad, 500, 20);
    assert!(pad >= 0.8 && off >= 0.5, "at rest on the goal: pad {pad:.2}, off the pad {off:.2}");
}

#[wasm_bindgen_test(unsupported = test)]
fn random_goals_lie_on_flat_ground() {
    let mut rng = Rng::new(9);
    for seed in 0..20 {
        let t = terrain(seed);
        for _ in 0..20 {
            let (x, y) = random_goal(&t, None, &mut rng).unwrap();
            assert_eq!(goal_at(&t, x).unwrap(), (x, y));
            if let Some((x, _)) = random_goal(&t, Some(0.25), &mut rng) {
                assert!(x.abs() > 0.25 && goal_at(&t, x).is_ok());
            }
        }
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn a_file_from_before_the_rest_flag_loads_flies_and_takes_goals() {
    let mut agent = agents::load_agent(OLD_FILE, None).unwrap();
    let header = agents::read_checkpoint_header(OLD_FILE).unwrap();
    assert!(header.config_json.contains("position_angle_legs"), "{}", header.config_json);
    let obs = LunarLander::new(Config::default()).unwrap().obs();
    let before = agent.act(&obs, true).unwrap();
    let config: GcslConfig = serde_json::from_str(&agent.config_json()).unwrap();
    assert_eq!(config.goal_space, GoalSpace::PositionAngleLegs);
    let goals = agent.goal_command().expect("a GCSL agent takes goals");
    goals.set_goal(&terrain(0), 0.05).unwrap();
    let pad = goals.evaluate_goals(GoalChoice::Pad, 2_000_000, 3).unwrap();
    assert_eq!(pad.env.episodes, 3);
    goals.clear_goal();
    assert_eq!(agent.act(&obs, true).unwrap(), before, "the pad goal is the old landing goal");
    // Saving and loading again keeps it an old-space agent.
    let again = agents::load_agent(&agent.save().unwrap(), None).unwrap();
    assert_eq!(again.config_json(), agent.config_json());
}

#[wasm_bindgen_test(unsupported = test)]
fn the_demonstrations_switch_seeds_the_buffer_and_counts_no_steps() {
    let config = |demo_episodes| GcslConfig {
        total_steps: 2_000,
        hidden: vec![16],
        random_episodes: 5,
        demo_episodes,
        ..GcslConfig::default()
    };
    let mut pure = Gcsl::new(config(0), Config::default(), 0).unwrap();
    let mut seeded = Gcsl::new(config(10), Config::default(), 0).unwrap();
    let p = pure.train_for(500).unwrap();
    let s = seeded.train_for(500).unwrap();
    // The demonstrations' steps are not env steps of the run, so both runs count the same kind.
    assert!(p.env_steps >= 500 && s.env_steps >= 500 && s.env_steps < 500 + 1000);
    assert!(s.metrics.contains_key("goal_success") && p.metrics.contains_key("goal_success"));
    // Different data, different weights.
    assert_ne!(pure.save().unwrap(), seeded.save().unwrap());
    let bad = agents::config_from_json(&GcslConfig::default(), r#"{"demo_episodes": 1000000}"#).unwrap();
    assert!(bad.validate().unwrap_err().to_string().contains("demo_episodes"));
}

/// An update that would leave the policy non-finite trips GCSL's divergence guard: training stops
/// for good with an error that says so, and the weights stay those of the last finite update,
/// also in the training state saved after it.
#[wasm_bindgen_test(unsupported = test)]
fn a_diverging_update_stops_gcsl_for_good_and_keeps_the_last_good_weights() {
    // A step size of 1e38 sends the first update's new values to infinity.
    let config = GcslConfig { hidden: vec![8], batch_size: 16, random_episodes: 1, learning_rate: 1e38, total_steps: 5000, ..GcslConfig::default() };
    let mut gcsl = Gcsl::new(config, Config::default(), 0).unwrap();
    let before = gcsl.weights().flat_values().unwrap();
    let err = gcsl.train_for(1).unwrap_err();
    assert!(matches!(err, agents::AgentError::Diverged { .. }), "{err}");
    assert!(err.to_string().contains("the last good weights are kept"), "{err}");
    assert!(gcsl.weights().flat_values().unwrap() == before, "the weights are those from before the failed update");
    assert!(matches!(gcsl.train_for(1), Err(agents::AgentError::Diverged { .. })), "training stays stopped");
    let obs = LunarLander::new(Config::default()).unwrap().reset(0);
    assert!(gcsl.act(&obs, true).is_ok() && gcsl.save().is_ok(), "the last good weights still fly and save");
    let mut resumed = agents::resume(&gcsl.save_state().unwrap(), None, None).unwrap();
    assert!(matches!(resumed.train_for(1), Err(agents::AgentError::Diverged { .. })), "a resumed diverged run stays stopped");
    assert!(resumed.weights().flat_values().unwrap() == before);
}
