//! Behaviour of the LunarLander environment against the specification of Gymnasium's
//! LunarLander-v3: formulas, termination rules, determinism across builds, and the fidelity bar.
//! Every test runs natively and in wasm32 (`wasm-pack test --node -- --test env`).

use lunar_lab::env::{
    Action, Config, EnvError, FPS, H, LunarLander, OBS_DIM, Obs, Outcome, VecEnv, W,
    episode_seed, fuel_cost, heuristic, random_action, shaping, wind_profile,
};
use lunar_lab::rng::Rng;
use wasm_bindgen_test::wasm_bindgen_test;

/// Where the pad surface is and where the observation's y = 0 lies.
const PAD_SURFACE_Y: f32 = 3.3;
const OBS_Y_ORIGIN: f64 = H / 4.0 + 18.0 / 30.0;

fn discrete() -> Config {
    Config::default()
}

fn continuous() -> Config {
    Config {
        continuous: true,
        ..Config::default()
    }
}

struct Episode {
    ret: f64,
    len: u32,
    outcome: Outcome,
}

fn run_episode(env: &mut LunarLander, seed: u64, mut policy: impl FnMut(&Obs) -> Action) -> Episode {
    let mut obs = env.reset(seed);
    let mut ret = 0.0f64;
    loop {
        let step = env.step(policy(&obs));
        ret += step.reward as f64;
        obs = step.obs;
        assert!(obs.iter().all(|v| v.is_finite()), "non-finite observation {obs:?}");
        if step.terminated || step.truncated {
            return Episode {
                ret,
                len: env.episode_steps(),
                outcome: step.outcome.expect("an ended episode has an outcome"),
            };
        }
    }
}

fn heuristic_episode(env: &mut LunarLander, seed: u64) -> Episode {
    let continuous = env.config().continuous;
    run_episode(env, seed, |obs| heuristic(obs, continuous))
}

fn shaping_of(obs: &Obs) -> f64 {
    let state: [f64; OBS_DIM] = core::array::from_fn(|i| obs[i] as f64);
    shaping(&state)
}

/// Puts the lander well above the terrain, at rest, so a step's reward is pure shaping + fuel.
fn hover(env: &mut LunarLander) -> Obs {
    env.set_hull_state_for_test([10.0, 11.0], 0.0, [0.0, 0.0], 0.0)
}

// ---- Reward and observation formulas -------------------------------------------------------------

#[wasm_bindgen_test(unsupported = test)]
fn shaping_terms_match_the_spec_formula() {
    let base = [0.0f64; OBS_DIM];
    assert_eq!(shaping(&base), 0.0);
    let mut s = base;
    s[0] = 0.3;
    s[1] = -0.4; // distance 0.5
    assert!((shaping(&s) - -50.0).abs() < 1e-12);
    let mut s = base;
    s[2] = -0.6;
    s[3] = 0.8; // speed 1.0
    assert!((shaping(&s) - -100.0).abs() < 1e-12);
    let mut s = base;
    s[4] = -0.25;
    assert!((shaping(&s) - -25.0).abs() < 1e-12);
    let mut s = base;
    s[6] = 1.0;
    assert_eq!(shaping(&s), 10.0);
    s[7] = 1.0;
    assert_eq!(shaping(&s), 20.0);
    assert!((fuel_cost(1.0, 0.0) - 0.30).abs() < 1e-15);
    assert!((fuel_cost(0.0, 1.0) - 0.03).abs() < 1e-15);
    assert!((fuel_cost(0.75, 0.6) - (0.225 + 0.018)).abs() < 1e-15);
}

#[wasm_bindgen_test(unsupported = test)]
fn observation_is_normalised_as_in_the_spec() {
    let mut env = LunarLander::new(discrete()).unwrap();
    env.reset(3);
    let (x, y) = (15.0f32, 7.0f32);
    let obs = env.set_hull_state_for_test([x, y], 0.3, [1.5, -2.0], 0.5);
    let expected = [
        (x as f64 - W / 2.0) / (W / 2.0),
        (y as f64 - OBS_Y_ORIGIN) / (H / 2.0),
        1.5 * (W / 2.0) / FPS,
        -2.0 * (H / 2.0) / FPS,
        0.3,
        20.0 * 0.5 / FPS,
        0.0,
        0.0,
    ];
    for (i, (&got, want)) in obs.iter().zip(expected).enumerate() {
        assert!((got as f64 - want).abs() < 1e-5, "obs[{i}] = {got}, expected {want}");
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn step_reward_is_shaping_difference_minus_fuel() {
    for (config, action, fuel) in [
        (discrete(), Action::Discrete(0), 0.0),
        (discrete(), Action::Discrete(2), 0.30),
        (discrete(), Action::Discrete(1), 0.03),
        (discrete(), Action::Discrete(3), 0.03),
        (continuous(), Action::Continuous([0.5, 0.0]), 0.30 * 0.75),
        (continuous(), Action::Continuous([-0.5, -0.8]), 0.03 * 0.8),
        (continuous(), Action::Continuous([3.0, 0.4]), 0.30), // clipped to 1; lateral dead zone
    ] {
        let mut env = LunarLander::new(config).unwrap();
        env.reset(11);
        let before = hover(&mut env);
        let step = env.step(action);
        let expected = shaping_of(&step.obs) - shaping_of(&before) - fuel;
        // The env shapes on un-rounded values; the f32 observation bounds the difference.
        assert!(
            (step.reward as f64 - expected).abs() < 1e-3,
            "{action:?}: reward {} vs formula {expected}",
            step.reward
        );
        assert!(!step.terminated && !step.truncated);
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn engines_push_the_way_the_spec_says() {
    // Upright, the main engine lifts, action 1 pushes left and turns counter-clockwise, action 3
    // the opposite (spec §4.3, measured effects).
    let mut env = LunarLander::new(discrete()).unwrap();
    let mut after = |action: u8| {
        env.reset(5);
        hover(&mut env);
        env.step(Action::Discrete(action)).obs
    };
    let noop = after(0);
    let main = after(2);
    let left = after(1);
    let right = after(3);
    assert!(main[3] > noop[3] + 0.03, "main engine lifts: {} vs {}", main[3], noop[3]);
    assert!(left[2] < noop[2] && left[5] > noop[5], "action 1 pushes left and turns CCW");
    assert!(right[2] > noop[2] && right[5] < noop[5], "action 3 pushes right and turns CW");
}

/// The mean velocity change of each engine in free flight equals the spec's impulse over the
/// lander's mass (a delayed or partial impulse would show here).
#[wasm_bindgen_test(unsupported = test)]
fn engine_impulses_have_the_spec_magnitudes() {
    let mut env = LunarLander::new(discrete()).unwrap();
    let total_mass: f32 = env.body_masses().iter().sum();
    let mut mean_delta = |action: u8| {
        let (mut dvx, mut dvy, mut dw) = (0.0f64, 0.0f64, 0.0f64);
        let n = 100;
        for seed in 0..n {
            env.reset(seed);
            for _ in 0..30 {
                env.step(Action::Discrete(0)); // legs settle against their limits
            }
            let before = env.obs();
            let after = env.step(Action::Discrete(action)).obs;
            dvx += (after[2] - before[2]) as f64 / (W / 2.0 / FPS);
            dvy += (after[3] - before[3]) as f64 / (H / 2.0 / FPS);
            dw += (after[5] - before[5]) as f64 / (20.0 / FPS);
        }
        (dvx / n as f64, dvy / n as f64, dw / n as f64)
    };
    let gravity_dv = -10.0 / FPS;
    let (_, noop_dvy, _) = mean_delta(0);
    assert!((noop_dvy - gravity_dv).abs() < 1e-3, "free fall {noop_dvy}");
    // Main engine, upright: mean vertical impulse 13 × 4/30 on the whole lander.
    let (_, main_dvy, _) = mean_delta(2);
    let expected = 13.0 * 4.0 / 30.0 / total_mass as f64;
    assert!(
        ((main_dvy - gravity_dv) - expected).abs() < 0.03 * expected,
        "main engine Δv {} vs {expected}",
        main_dvy - gravity_dv
    );
    // Side engines: lateral impulse 0.6 × 12/30, and the spec's measured turn rate (~0.1 rad/s).
    let side = 0.6 * 12.0 / 30.0 / total_mass as f64;
    let (left_dvx, _, left_dw) = mean_delta(1);
    let (right_dvx, _, right_dw) = mean_delta(3);
    assert!((left_dvx + side).abs() < 0.05 * side, "left Δvx {left_dvx} vs {}", -side);
    assert!((right_dvx - side).abs() < 0.05 * side, "right Δvx {right_dvx} vs {side}");
    assert!((0.08..0.12).contains(&left_dw) && (-0.12..-0.08).contains(&right_dw));
}

#[wasm_bindgen_test(unsupported = test)]
fn bodies_have_the_measured_masses() {
    let env = LunarLander::new(discrete()).unwrap();
    let [hull, leg0, leg1] = env.body_masses();
    assert!((hull - 4.8167).abs() < 1e-3, "hull mass {hull}");
    assert!((leg0 - 0.0711).abs() < 1e-3 && (leg1 - 0.0711).abs() < 1e-3);
}

#[wasm_bindgen_test(unsupported = test)]
fn reset_observations_lie_in_the_measured_ranges() {
    let mut env = LunarLander::new(discrete()).unwrap();
    for seed in 0..50 {
        let obs = env.reset(seed);
        assert!(obs[0].abs() < 0.012, "seed {seed}: x {}", obs[0]);
        assert!((1.39..1.43).contains(&obs[1]), "seed {seed}: y {}", obs[1]);
        assert!(obs[2].abs() < 0.85 && obs[3].abs() < 0.6, "seed {seed}: v {obs:?}");
        assert!(obs[4].abs() < 0.02 && obs[5].abs() < 0.25, "seed {seed}: angle {obs:?}");
        assert_eq!((obs[6], obs[7]), (0.0, 0.0));
        let [a0, a1] = env.leg_joint_angles();
        assert!((0.39..=0.91).contains(&a0) && (-0.91..=-0.39).contains(&a1), "{a0} {a1}");
    }
}

// ---- Termination and truncation ------------------------------------------------------------------

#[wasm_bindgen_test(unsupported = test)]
fn hull_touching_the_ground_is_a_crash() {
    let mut env = LunarLander::new(discrete()).unwrap();
    env.reset(2);
    // Upside down over the pad, falling: the hull hits first.
    env.set_hull_state_for_test([10.0, PAD_SURFACE_Y + 0.8], core::f32::consts::PI, [0.0, -4.0], 0.0);
    for _ in 0..50 {
        let step = env.step(Action::Discrete(0));
        if step.terminated {
            assert_eq!(step.reward, -100.0);
            assert_eq!(step.outcome, Some(Outcome::Crashed));
            return;
        }
    }
    panic!("the hull never touched the ground");
}

#[wasm_bindgen_test(unsupported = test)]
fn leaving_the_screen_sideways_ends_the_episode() {
    for (x, vx) in [(19.7f32, 6.0f32), (0.3, -6.0)] {
        let mut env = LunarLander::new(discrete()).unwrap();
        env.reset(4);
        env.set_hull_state_for_test([x, 11.0], 0.0, [vx, 0.0], 0.0);
        let mut ended = None;
        for _ in 0..20 {
            let step = env.step(Action::Discrete(0));
            if step.terminated {
                ended = Some(step);
                break;
            }
            assert!(step.obs[0].abs() < 1.0);
        }
        let step = ended.expect("the lander left the screen");
        assert!(step.obs[0].abs() >= 1.0);
        assert_eq!(step.reward, -100.0);
        assert_eq!(step.outcome, Some(Outcome::OutOfBounds));
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn coming_to_rest_on_the_pad_gives_plus_100() {
    let mut env = LunarLander::new(discrete()).unwrap();
    env.reset(6);
    // Just above the pad, upright and still: it settles on its legs and falls asleep.
    env.set_hull_state_for_test([10.0, PAD_SURFACE_Y + 0.65], 0.0, [0.0, 0.0], 0.0);
    for _ in 0..300 {
        let step = env.step(Action::Discrete(0));
        if step.terminated {
            assert_eq!(step.reward, 100.0);
            assert_eq!(step.outcome, Some(Outcome::Landed));
            assert_eq!((step.obs[6], step.obs[7]), (1.0, 1.0), "both legs on the pad");
            assert!(step.obs[0].abs() < 0.05 && step.obs[1].abs() < 0.05);
            return;
        }
    }
    panic!("the lander never came to rest");
}

#[wasm_bindgen_test(unsupported = test)]
fn episodes_are_truncated_at_max_episode_steps() {
    let mut env = LunarLander::new(discrete()).unwrap();
    assert_eq!(env.config().max_episode_steps, 1000);
    env.reset(8);
    for i in 1..=1000u32 {
        // Keep it hovering mid-air so nothing but the time limit can end the episode.
        hover(&mut env);
        let step = env.step(Action::Discrete(0));
        assert!(!step.terminated, "step {i} terminated");
        assert_eq!(step.truncated, i == 1000, "step {i}");
        if i == 1000 {
            assert_eq!(step.outcome, Some(Outcome::TimeLimit));
        }
    }
    let short = Config {
        max_episode_steps: 7,
        ..discrete()
    };
    let mut env = LunarLander::new(short).unwrap();
    let ep = run_episode(&mut env, 1, |_| Action::Discrete(0));
    assert!(ep.len <= 7);
}

// ---- Contacts and wind ---------------------------------------------------------------------------

#[wasm_bindgen_test(unsupported = test)]
fn leg_contact_flags_turn_on_when_a_leg_touches() {
    let mut env = LunarLander::new(discrete()).unwrap();
    let mut obs = env.reset(0);
    assert_eq!((obs[6], obs[7]), (0.0, 0.0));
    let mut first_contact = None;
    for t in 0..1000 {
        let step = env.step(heuristic(&obs, false));
        obs = step.obs;
        assert_eq!(env.render_state().leg_contact, [obs[6] == 1.0, obs[7] == 1.0]);
        if first_contact.is_none() && (obs[6] == 1.0 || obs[7] == 1.0) {
            first_contact = Some(t);
            // A leg can only touch near the ground: y is the hull's height above rest.
            assert!(obs[1] < 0.1, "contact reported at height {}", obs[1]);
        }
        if step.terminated || step.truncated {
            break;
        }
    }
    assert!(first_contact.is_some(), "the legs never touched");
    assert_eq!((obs[6], obs[7]), (1.0, 1.0), "both legs down at the end of a landing");
}

#[wasm_bindgen_test(unsupported = test)]
fn wind_blows_only_while_no_leg_touches() {
    let config = Config {
        enable_wind: true,
        ..discrete()
    };
    let mut env = LunarLander::new(config).unwrap();
    let mut saw_wind = false;
    let mut saw_calm = false;
    for seed in 0..5 {
        let mut obs = env.reset(seed);
        loop {
            let legs_down = obs[6] == 1.0 || obs[7] == 1.0;
            let step = env.step(heuristic(&obs, false));
            match env.last_wind() {
                Some([force, torque]) => {
                    assert!(!legs_down, "wind applied while a leg touched");
                    assert!(force.abs() <= 15.0 && torque.abs() <= 1.5);
                    saw_wind = true;
                }
                None => {
                    assert!(legs_down, "no wind although airborne");
                    saw_calm = true;
                }
            }
            obs = step.obs;
            if step.terminated || step.truncated {
                break;
            }
        }
    }
    assert!(saw_wind && saw_calm);
    // Without wind the same episodes see none.
    let mut calm = LunarLander::new(discrete()).unwrap();
    calm.reset(0);
    calm.step(Action::Discrete(0));
    assert_eq!(calm.last_wind(), None);
    assert!(wind_profile(0) == 0.0 && wind_profile(50).abs() < 1.0);
}

// ---- Config validation and bad input ---------------------------------------------------------------

#[wasm_bindgen_test(unsupported = test)]
fn invalid_configs_are_rejected_with_clear_errors() {
    assert!(Config::default().validate().is_ok());
    let bad = [
        ("gravity", Config { gravity: -12.0, ..Config::default() }),
        ("gravity", Config { gravity: 0.0, ..Config::default() }),
        ("gravity", Config { gravity: f32::NAN, ..Config::default() }),
        ("wind_power", Config { wind_power: 25.0, ..Config::default() }),
        ("wind_power", Config { wind_power: f32::INFINITY, ..Config::default() }),
        ("turbulence_power", Config { turbulence_power: -0.1, ..Config::default() }),
        ("max_episode_steps", Config { max_episode_steps: 0, ..Config::default() }),
    ];
    for (field, config) in bad {
        let err = LunarLander::new(config.clone()).err().expect("rejected");
        match &err {
            EnvError::InvalidConfig { field: f, .. } => assert_eq!(*f, field),
            other => panic!("unexpected error {other:?}"),
        }
        assert!(err.to_string().contains(field), "{err}");
        assert!(VecEnv::new(config, 2, 0).is_err());
    }
    // serde: defaults fill in, unknown fields are an error rather than silently ignored.
    let parsed: Config = serde_json::from_str(r#"{"continuous": true, "gravity": -5}"#).unwrap();
    assert!(parsed.continuous && parsed.gravity == -5.0 && parsed.max_episode_steps == 1000);
    assert!(serde_json::from_str::<Config>(r#"{"gravty": -5}"#).is_err());
}

#[wasm_bindgen_test(unsupported = test)]
fn wrong_actions_are_errors_and_change_nothing() {
    let mut env = LunarLander::new(discrete()).unwrap();
    let obs = env.reset(1);
    assert!(matches!(
        env.try_step(Action::Continuous([1.0, 0.0])),
        Err(EnvError::WrongActionKind { .. })
    ));
    assert_eq!(env.try_step(Action::Discrete(4)), Err(EnvError::ActionOutOfRange(4)));
    assert_eq!(env.obs(), obs);
    assert_eq!(env.episode_steps(), 0);
    let mut cont = LunarLander::new(continuous()).unwrap();
    cont.reset(1);
    assert!(cont.try_step(Action::Discrete(0)).is_err());
    // NaN throttles fire nothing, like numpy's comparisons: no panic, a finite step.
    let step = cont.try_step(Action::Continuous([f32::NAN, f32::NAN])).unwrap();
    assert!(step.obs.iter().all(|v| v.is_finite()) && step.reward.is_finite());

    let mut vec_env = VecEnv::new(discrete(), 3, 0).unwrap();
    let before = vec_env.obs().to_vec();
    assert_eq!(
        vec_env.try_step(&[Action::Discrete(0)]).err(),
        Some(EnvError::ActionCount { expected: 3, got: 1 })
    );
    assert!(vec_env
        .try_step(&[Action::Discrete(0), Action::Discrete(9), Action::Discrete(0)])
        .is_err());
    assert_eq!(vec_env.obs(), &before[..], "a rejected batch steps no environment");
    assert_eq!(VecEnv::new(discrete(), 0, 0).err(), Some(EnvError::NoEnvironments));
}

// ---- Determinism ---------------------------------------------------------------------------------

#[wasm_bindgen_test(unsupported = test)]
fn same_seed_and_actions_give_bit_identical_observations() {
    for config in [discrete(), continuous()] {
        let trajectory = |env: &mut LunarLander| {
            let mut rng = Rng::new(99);
            let mut obs = vec![env.reset(42)];
            for _ in 0..300 {
                let step = env.step(random_action(&mut rng, config.continuous));
                obs.push(step.obs);
                if step.terminated || step.truncated {
                    break;
                }
            }
            obs.iter().flatten().map(|v| v.to_bits()).collect::<Vec<u32>>()
        };
        let mut fresh = LunarLander::new(config.clone()).unwrap();
        let a = trajectory(&mut fresh);
        // An environment with a history must replay the episode exactly too.
        let mut used = LunarLander::new(config.clone()).unwrap();
        for seed in 0..3 {
            heuristic_episode(&mut used, seed);
        }
        let b = trajectory(&mut used);
        assert_eq!(a, b);
        let mut other = LunarLander::new(config).unwrap();
        other.reset(43);
        assert_ne!(other.obs().map(f32::to_bits), fresh.reset(42).map(f32::to_bits));
    }
}

/// Far from the ground a step runs one solver substep instead of eight (see
/// `physics::World::flight_step`); replaying the heuristic's actions on both paths, the
/// observations while the lander is high up agree to well within what a policy could notice
/// (one substep without the path's corrections is off by 0.02 in vy and 0.5 in vx at reset).
#[wasm_bindgen_test(unsupported = test)]
fn free_flight_steps_follow_the_full_solver() {
    for config in [discrete(), continuous()] {
        let mut largest = [0.0f32; OBS_DIM];
        for seed in 0..10 {
            let mut full = LunarLander::new(config.clone()).unwrap();
            full.set_flight_steps_for_test(false);
            let mut fast = LunarLander::new(config.clone()).unwrap();
            let (mut a, mut b) = (full.reset(seed), fast.reset(seed));
            // High up: more than 0.3 (2 world units) above the pad, where no contact is possible.
            while a[1] > 0.3 {
                for i in 0..OBS_DIM {
                    largest[i] = largest[i].max((a[i] - b[i]).abs());
                }
                let action = heuristic(&a, config.continuous);
                a = full.step(action).obs;
                b = fast.step(action).obs;
            }
        }
        assert!(
            largest.iter().all(|&d| d < 0.006),
            "largest observation differences in flight: {largest:?}"
        );
    }
}

/// Heuristic returns of seeds 0..19 as f32 bit patterns, written by the native build
/// (`write_env_returns_fixture`) and compared bit for bit by both builds.
const FIXTURE: &str = include_str!("fixtures/env_returns.json");

mod common;
use common::FixtureEpisode;

#[derive(serde::Serialize, serde::Deserialize, Debug, PartialEq)]
struct Fixture {
    about: String,
    discrete: Vec<FixtureEpisode>,
    continuous: Vec<FixtureEpisode>,
}

fn heuristic_returns_fixture() -> Fixture {
    let episodes = |config: Config| {
        let mut env = LunarLander::new(config).unwrap();
        (0..20)
            .map(|seed| {
                let ep = heuristic_episode(&mut env, seed);
                FixtureEpisode::new(seed, ep.ret, ep.len)
            })
            .collect()
    };
    Fixture {
        about: "Heuristic returns of seeds 0..19, written by the native build; the wasm build \
                must reproduce return_bits exactly."
            .into(),
        discrete: episodes(discrete()),
        continuous: episodes(continuous()),
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn heuristic_returns_match_the_native_fixture_bit_for_bit() {
    let expected: Fixture = serde_json::from_str(FIXTURE).expect("fixture parses");
    let got = heuristic_returns_fixture();
    assert_eq!(got.discrete, expected.discrete);
    assert_eq!(got.continuous, expected.continuous);
}

/// Regenerates the fixture: `cargo test --test env -- --ignored write_env_returns_fixture`.
#[cfg(not(target_arch = "wasm32"))]
#[test]
#[ignore]
fn write_env_returns_fixture() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/env_returns.json");
    let json = serde_json::to_string_pretty(&heuristic_returns_fixture()).unwrap();
    std::fs::write(path, json + "\n").unwrap();
}

// ---- Vectorised environments -----------------------------------------------------------------------

#[wasm_bindgen_test(unsupported = test)]
fn vec_env_auto_resets_with_derived_seeds() {
    let n = 4;
    let mut vec_env = VecEnv::new(discrete(), n, 7).unwrap();
    assert_eq!(vec_env.len(), n);
    let mut single = LunarLander::new(discrete()).unwrap();
    for i in 0..n {
        assert_eq!(vec_env.obs()[i], single.reset(episode_seed(7, i, 0)));
    }
    let mut rng = Rng::new(3);
    let mut returns = vec![0.0f64; n];
    let mut lengths = vec![0u32; n];
    let mut finished = 0;
    for _ in 0..400 {
        let actions: Vec<Action> = (0..n).map(|_| random_action(&mut rng, false)).collect();
        let steps = vec_env.step(&actions);
        assert_eq!(steps.len(), n);
        for (i, s) in steps.iter().enumerate() {
            returns[i] += s.step.reward as f64;
            lengths[i] += 1;
            assert_eq!(vec_env.obs()[i], s.next_obs);
            match s.episode {
                Some(end) => {
                    assert!(s.step.terminated || s.step.truncated);
                    assert_eq!(end.len, lengths[i]);
                    assert!((end.ret as f64 - returns[i]).abs() < 1e-2);
                    assert_eq!(Some(end.outcome), s.step.outcome);
                    assert_ne!(s.next_obs, s.step.obs, "next_obs is the new episode's start");
                    assert!(s.next_obs[1] > 1.3, "a fresh episode starts high up");
                    returns[i] = 0.0;
                    lengths[i] = 0;
                    finished += 1;
                }
                None => assert_eq!(s.next_obs, s.step.obs),
            }
        }
    }
    assert!(finished >= n, "random episodes end within 400 steps ({finished})");
    assert_ne!(episode_seed(7, 0, 1), episode_seed(7, 1, 0));
    assert_ne!(episode_seed(7, 0, 0), episode_seed(8, 0, 0));
}

// ---- Soak and fidelity -----------------------------------------------------------------------------

#[wasm_bindgen_test(unsupported = test)]
fn soak_200k_random_steps_without_nan_or_panic() {
    let mut rng = Rng::new(2024);
    let mut steps = 0u32;
    for config in [discrete(), continuous()] {
        let mut vec_env = VecEnv::new(config.clone(), 8, 1).unwrap();
        let mut actions = vec![Action::Discrete(0); 8];
        let mut out = Vec::with_capacity(8);
        while steps < 200_000 {
            for a in actions.iter_mut() {
                *a = random_action(&mut rng, config.continuous);
            }
            vec_env.step_into(&actions, &mut out).unwrap();
            for s in &out {
                assert!(s.step.reward.is_finite(), "reward {}", s.step.reward);
                assert!(s.next_obs.iter().chain(&s.step.obs).all(|v| v.is_finite()));
            }
            steps += 8;
            if steps % 100_000 == 0 {
                break;
            }
        }
    }
    assert_eq!(steps, 200_000);
}

struct Figures {
    n: f64,
    mean: f64,
    std: f64,
    share_200: f64,
    mean_len: f64,
    len_std: f64,
    outcomes: [u32; 3],
}

fn figures(episodes: &[Episode]) -> Figures {
    let n = episodes.len() as f64;
    let mean_sd = |xs: &dyn Fn(&Episode) -> f64| {
        let mean = episodes.iter().map(xs).sum::<f64>() / n;
        let var = episodes.iter().map(|e| (xs(e) - mean).powi(2)).sum::<f64>() / n;
        (mean, var.sqrt())
    };
    let (mean, std) = mean_sd(&|e| e.ret);
    let (mean_len, len_std) = mean_sd(&|e| e.len as f64);
    let mut outcomes = [0; 3];
    for e in episodes {
        outcomes[match e.outcome {
            Outcome::Landed => 0,
            Outcome::Crashed | Outcome::OutOfBounds => 1,
            Outcome::TimeLimit => 2,
        }] += 1;
    }
    Figures { n, mean, std, share_200: episodes.iter().filter(|e| e.ret >= 200.0).count() as f64 / n, mean_len, len_std, outcomes }
}

fn report(label: &str, f: &Figures) {
    let line = format!(
        "{label}: mean {:.1} ± {:.1}, ≥200: {:.0}%, outcomes (rest/crash-or-out/truncated) {:?}, mean length {:.1} ± {:.1}",
        f.mean,
        f.std,
        f.share_200 * 100.0,
        f.outcomes,
        f.mean_len,
        f.len_std
    );
    #[cfg(target_arch = "wasm32")]
    wasm_bindgen_test::console_log!("{line}");
    #[cfg(not(target_arch = "wasm32"))]
    println!("{line}");
}

/// Gymnasium's own figures (tests/fixtures/gymnasium_lunar.json, written by
/// tools/fidelity/make_fixtures.py with Gymnasium pinned): 1000 episodes per policy.
const GYMNASIUM: &str = include_str!("fixtures/gymnasium_lunar.json");

#[derive(serde::Deserialize)]
struct GymOutcomes {
    landed: u32,
    crashed_or_out: u32,
    time_limit: u32,
}

#[derive(serde::Deserialize)]
struct GymFigures {
    episodes: u32,
    return_mean: f64,
    return_std: f64,
    length_mean: f64,
    length_std: f64,
    outcomes: GymOutcomes,
}

fn gymnasium(policy: &str) -> GymFigures {
    let all: serde_json::Value = serde_json::from_str(GYMNASIUM).unwrap();
    serde_json::from_value(all[policy].clone()).unwrap_or_else(|e| panic!("{policy}: {e}"))
}

// How the bars are sized. Here and in Gymnasium the same seed numbers start different flights
// (each engine draws its own terrain and push), so the two sets of episodes are independent
// samples of the two envs. For a mean over n₁ episodes here (sd s₁) and n₂ there (sd s₂), the
// difference of the means has the standard error SE = sqrt(s₁²/n₁ + s₂²/n₂); for a share (rest,
// crash, time limit) with the pooled share p, SE = sqrt(p (1 - p) (1/n₁ + 1/n₂)). With n ≥ 100
// the differences are close to normal, so if the envs fly alike |difference| ≤ 3 SE holds with
// probability 99.7 % per comparison; a failure says the envs differ. The standard deviations are
// the samples' own (population formula, as the fixture's); the episode counts here (200 discrete
// heuristic, 100 continuous, 300 random) make every bar tighter than the fixed one it replaced
// (random return within 20 % of Gymnasium's, random length within 25 %, heuristic within 10 %).
const SE_BAR: f64 = 3.0;

fn mean_bar(label: &str, here: (f64, f64, f64), there: (f64, f64, f64)) {
    let ((m1, s1, n1), (m2, s2, n2)) = (here, there);
    let se = (s1 * s1 / n1 + s2 * s2 / n2).sqrt();
    let line = format!("{label}: {m1:.1} here vs {m2:.1} in Gymnasium, difference {:.1}, bar ±{:.1} (3 SE)", m1 - m2, SE_BAR * se);
    #[cfg(not(target_arch = "wasm32"))]
    println!("{line}");
    assert!((m1 - m2).abs() <= SE_BAR * se, "{line}");
}

fn share_bars(label: &str, here: &Figures, there: &GymFigures) {
    let (n1, n2) = (here.n, there.episodes as f64);
    let theirs = [there.outcomes.landed, there.outcomes.crashed_or_out, there.outcomes.time_limit];
    for (k, name) in ["came to rest", "crashed or left", "cut at the time limit"].into_iter().enumerate() {
        let (p1, p2) = (here.outcomes[k] as f64 / n1, theirs[k] as f64 / n2);
        let pooled = (here.outcomes[k] + theirs[k]) as f64 / (n1 + n2);
        let se = (pooled * (1.0 - pooled) * (1.0 / n1 + 1.0 / n2)).sqrt();
        let line = format!("{label}, {name}: {:.1}% here vs {:.1}% in Gymnasium, bar ±{:.1} points (3 SE)", 100.0 * p1, 100.0 * p2, 100.0 * SE_BAR * se);
        #[cfg(not(target_arch = "wasm32"))]
        println!("{line}");
        assert!((p1 - p2).abs() <= SE_BAR * se + 1e-12, "{line}");
    }
}

/// The heuristic on seeds 0..n: 200 episodes of the discrete lander (sd ≈ 91: 3 SE ≈ 21) and
/// 100 of the continuous one (sd ≈ 25: 3 SE ≈ 5); with Gymnasium's figures.
fn heuristic_figures(name: &str) -> (Figures, GymFigures) {
    let (config, n) = match name {
        "heuristic_discrete" => (discrete(), 200),
        _ => (continuous(), 100),
    };
    let mut env = LunarLander::new(config).unwrap();
    let episodes: Vec<Episode> = (0..n).map(|s| heuristic_episode(&mut env, s)).collect();
    let f = figures(&episodes);
    report(name, &f);
    (f, gymnasium(name))
}

const HEURISTICS: [&str; 2] = ["heuristic_discrete", "heuristic_continuous"];

/// Uniform random discrete actions on seeds 0..300 (sd ≈ 109: 3 SE ≈ 21, inside the old 20 % of 191).
fn random_figures() -> Figures {
    let mut env = LunarLander::new(discrete()).unwrap();
    let mut rng = Rng::new(12345);
    let episodes: Vec<Episode> = (0..300).map(|s| run_episode(&mut env, s, |_| random_action(&mut rng, false))).collect();
    let f = figures(&episodes);
    report("random discrete", &f);
    f
}

fn return_bar(name: &str, f: &Figures, gym: &GymFigures) {
    mean_bar(&format!("{name} return"), (f.mean, f.std, f.n), (gym.return_mean, gym.return_std, gym.episodes as f64));
}

#[wasm_bindgen_test(unsupported = test)]
fn fidelity_heuristic_and_random_returns_match_gymnasium() {
    let (discrete, gym) = heuristic_figures("heuristic_discrete");
    return_bar("heuristic_discrete", &discrete, &gym);
    // The bars from before they were sized from standard errors (within 10 % of Gymnasium's means
    // over its seeds 0..99), kept: the continuous heuristic's 3 SE bar is a known gap (below).
    let (continuous, _) = heuristic_figures("heuristic_continuous");
    for (name, f, reference) in [("heuristic_discrete", &discrete, 252.8), ("heuristic_continuous", &continuous, 280.3)] {
        assert!((f.mean - reference).abs() <= 0.1 * reference, "{name}: mean {:.1} not within 10% of {reference}", f.mean);
        assert!(f.share_200 >= 0.85, "{name}: only {:.0}% of episodes ≥ 200", f.share_200 * 100.0);
    }
    return_bar("random_discrete", &random_figures(), &gymnasium("random_discrete"));
}

/// Before the Box2D-order step: 276.1 ± 13.8 here (100 episodes) against Gymnasium's 282.8 ± 25.0
/// (1000), a difference of −6.7 for a bar of ±4.8; with it 283.9 (bar ±5.3).
#[wasm_bindgen_test(unsupported = test)]
fn fidelity_continuous_heuristic_return_matches_gymnasium() {
    let (f, gym) = heuristic_figures("heuristic_continuous");
    return_bar("heuristic_continuous", &f, &gym);
}

#[wasm_bindgen_test(unsupported = test)]
fn fidelity_heuristic_and_random_episode_lengths_match_gymnasium() {
    for name in HEURISTICS {
        let (f, gym) = heuristic_figures(name);
        mean_bar(&format!("{name} length"), (f.mean_len, f.len_std, f.n), (gym.length_mean, gym.length_std, gym.episodes as f64));
    }
    let f = random_figures();
    let gym = gymnasium("random_discrete");
    mean_bar("random length", (f.mean_len, f.len_std, f.n), (gym.length_mean, gym.length_std, gym.episodes as f64));
}

#[wasm_bindgen_test(unsupported = test)]
fn fidelity_heuristic_and_random_outcome_shares_match_gymnasium() {
    for name in HEURISTICS {
        let (f, gym) = heuristic_figures(name);
        share_bars(name, &f, &gym);
    }
    share_bars("random_discrete", &random_figures(), &gymnasium("random_discrete"));
}

#[wasm_bindgen_test(unsupported = test)]
fn heuristic_follows_the_spec_controller() {
    // Upright, centred, falling fast: fire the main engine.
    let falling = [0.0, 0.5, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0];
    assert_eq!(heuristic(&falling, false), Action::Discrete(2));
    // Drifting right and tilted the wrong way: turn with the right engine (action 3).
    let tilted = [0.0, 1.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0];
    assert_eq!(heuristic(&tilted, false), Action::Discrete(3));
    assert_eq!(heuristic(&[0.0, 1.0, 0.0, 0.0, -0.3, 0.0, 0.0, 0.0], false), Action::Discrete(1));
    // Legs down and still: do nothing.
    assert_eq!(heuristic(&[0.0, 0.0, 0.0, 0.0, 0.2, 0.0, 1.0, 1.0], false), Action::Discrete(0));
    // Continuous: clip([20 h - 1, -20 a]).
    match heuristic(&falling, true) {
        Action::Continuous([m, l]) => {
            let hover_todo = (0.0f32 - 0.5) * 0.5 - (-1.0) * 0.5;
            assert_eq!(m, (hover_todo * 20.0 - 1.0).clamp(-1.0, 1.0));
            assert_eq!(l, 0.0);
        }
        other => panic!("{other:?}"),
    }
}

/// The page's keys go through `Action::from_thrusters`: each held engine is the one that fires,
/// in both kinds of env, and nothing held fires nothing.
#[wasm_bindgen_test(unsupported = test)]
fn the_thrusters_a_pilot_holds_are_the_engines_that_fire() {
    for continuous in [false, true] {
        let config = Config { continuous, ..Config::default() };
        for (main, left, right) in [(false, false, false), (true, false, false), (false, true, false), (false, false, true)] {
            let mut env = LunarLander::new(config.clone()).unwrap();
            env.reset(3);
            env.step(Action::from_thrusters(main, left, right, continuous));
            let fired = env.render_state().engines;
            let got = (fired.main.is_some(), fired.left.is_some(), fired.right.is_some());
            assert_eq!(got, (main, left, right), "continuous {continuous}: held main {main}, left {left}, right {right}");
        }
    }
    // Discrete: one engine per step, the main engine first.
    assert_eq!(Action::from_thrusters(true, true, false, false), Action::Discrete(2));
    // Continuous: both side engines held cancel out.
    assert_eq!(Action::from_thrusters(false, true, true, true), Action::Continuous([-1.0, 0.0]));
}

/// The published bounds are the ones `validate` applies: just inside is taken, just outside (and
/// an excluded end) refused.
#[wasm_bindgen_test(unsupported = test)]
fn the_config_bounds_are_what_validation_checks() {
    use lunar_lab::env::{Bounds, GRAVITY_BOUNDS, TURBULENCE_POWER_BOUNDS, WIND_POWER_BOUNDS};
    let cases: [(Bounds, fn(&mut Config, f32)); 3] = [
        (GRAVITY_BOUNDS, |c, v| c.gravity = v),
        (WIND_POWER_BOUNDS, |c, v| c.wind_power = v),
        (TURBULENCE_POWER_BOUNDS, |c, v| c.turbulence_power = v),
    ];
    for (bounds, set) in cases {
        let valid = |v: f32| {
            let mut c = Config::default();
            set(&mut c, v);
            c.validate().is_ok()
        };
        assert!(valid(bounds.min + 0.01) && valid(bounds.max - 0.01), "{bounds:?}: inside refused");
        assert!(!valid(bounds.min - 0.01) && !valid(bounds.max + 0.01), "{bounds:?}: outside taken");
        assert_eq!(valid(bounds.min), !bounds.exclusive, "{bounds:?}: the lower end");
        assert_eq!(valid(bounds.max), !bounds.exclusive, "{bounds:?}: the upper end");
        let mut c = Config::default();
        set(&mut c, bounds.max + 1.0);
        assert!(c.validate().unwrap_err().to_string().contains(bounds.expected));
    }
}

/// Centre of mass of hull and legs from the rendered polygons (uniform densities: each body's
/// centre is its polygon's area centroid), weighted by the bodies' masses.
fn lander_centre_of_mass(env: &LunarLander) -> [f64; 2] {
    fn centroid(points: &[[f32; 2]]) -> ([f64; 2], f64) {
        let (mut area, mut cx, mut cy) = (0.0f64, 0.0f64, 0.0f64);
        for (i, p) in points.iter().enumerate() {
            let q = points[(i + 1) % points.len()];
            let cross = p[0] as f64 * q[1] as f64 - q[0] as f64 * p[1] as f64;
            area += cross / 2.0;
            cx += (p[0] as f64 + q[0] as f64) * cross / 6.0;
            cy += (p[1] as f64 + q[1] as f64) * cross / 6.0;
        }
        ([cx / area, cy / area], area)
    }
    let render = env.render_state();
    let masses = env.body_masses();
    let bodies = [centroid(&render.hull).0, centroid(&render.legs[0]).0, centroid(&render.legs[1]).0];
    let total: f64 = masses.iter().map(|&m| m as f64).sum();
    let mut c = [0.0f64; 2];
    for (body, &m) in bodies.iter().zip(&masses) {
        c[0] += body[0] * m as f64 / total;
        c[1] += body[1] * m as f64 / total;
    }
    c
}

/// With the engines off, only gravity acts on the lander from outside, so however it spins its
/// centre of mass falls on a parabola: constant horizontal velocity, and g dt² more downward per
/// step (Box2D's integrator: v += g dt, then c += v dt). A physics engine that moves a spinning hull's
/// body origin, rather than its centre, with the velocity its dynamics hold for the centre's swings
/// the centre around the origin: by about c ω² dt² ≈ 0.1 × 25 × 0.0004 = 1e-3 per step at 5 rad/s,
/// ten times the tolerance (f32 positions near 10 are exact to 1e-6; second differences to ~4e-6;
/// the legs' joints are internal forces).
#[wasm_bindgen_test(unsupported = test)]
fn a_spinning_lander_in_free_flight_moves_its_centre_of_mass_on_a_parabola() {
    let mut env = LunarLander::new(discrete()).unwrap();
    env.reset(0);
    env.set_hull_state_for_test([10.0, 11.0], 0.3, [1.5, 0.5], 5.0);
    let dt = 1.0 / 50.0;
    let g = env.config().gravity as f64;
    let mut centres = vec![lander_centre_of_mass(&env)];
    for _ in 0..25 {
        env.step(Action::Discrete(0));
        centres.push(lander_centre_of_mass(&env));
    }
    for (k, w) in centres.windows(3).enumerate() {
        let second = [w[2][0] - 2.0 * w[1][0] + w[0][0], w[2][1] - 2.0 * w[1][1] + w[0][1]];
        assert!(second[0].abs() < 1e-4, "step {k}: the centre's horizontal velocity changed by {:.2e} units/step", second[0]);
        assert!((second[1] - g * dt * dt).abs() < 1e-4, "step {k}: the centre fell {:.3e} more per step, gravity says {:.3e}", second[1], g * dt * dt);
    }
}
