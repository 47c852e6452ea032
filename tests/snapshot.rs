//! Exact snapshots of the env (`LunarLander::snapshot` / `restore`) and the flight timeline
//! (`Timeline`): a restored env steps on bit for bit like the original, natively and in wasm32
//! (`wasm-pack test --node -- --test snapshot`).
//!
//! Flights: the heuristic, uniform random actions and the pretrained PPO agents, discrete and
//! continuous, half of them with wind and turbulence. Each is flown once and its steps kept; then it
//! is flown again to snapshot 20 random steps, and each snapshot is restored into an env that has
//! been flying another episode and stepped on with the original actions to the end.

use lunar_lab::agents::{Agent, load_agent};
use lunar_lab::env::{Action, CHECKPOINT_EVERY, Config, EnvError, LunarLander, Obs, Step, Timeline, heuristic, random_action};
use lunar_lab::rng::Rng;
use wasm_bindgen_test::wasm_bindgen_test;

const PPO: &[u8] = include_bytes!("../pretrained/ppo.safetensors");
const PPO_CONTINUOUS: &[u8] = include_bytes!("../pretrained/ppo_continuous.safetensors");

const FLIGHTS: u64 = 50;
const SNAPSHOTS_PER_FLIGHT: usize = 20;

/// Every bit of a step: the observation, both rewards, each reward term, the end flags and outcome.
fn bits(step: &Step) -> Vec<u64> {
    let mut out: Vec<u64> = step.obs.iter().map(|v| u64::from(v.to_bits())).collect();
    out.push(u64::from(step.reward.to_bits()));
    out.push(u64::from(step.standard_reward.to_bits()));
    out.extend(step.terms.to_array().iter().map(|v| v.to_bits()));
    out.push(u64::from(step.terminated) | u64::from(step.truncated) << 1);
    out.push(step.outcome.map_or(0, |o| o as u64 + 1));
    out
}

#[derive(Clone, Copy, Debug)]
enum Pilot {
    Heuristic,
    Random,
    Ppo,
}

/// A flight: its config, seed, actions and what each step returned.
struct Flight {
    config: Config,
    seed: u64,
    actions: Vec<Action>,
    steps: Vec<Step>,
}

fn fly(pilot: Pilot, continuous: bool, wind: bool, seed: u64, agents: &mut [Box<dyn Agent>; 2]) -> Flight {
    let config = Config { continuous, enable_wind: wind, ..Config::default() };
    let mut env = LunarLander::new(config.clone()).unwrap();
    let mut obs: Obs = env.reset(seed);
    let mut rng = Rng::new(seed ^ 0xA5A5);
    let (mut actions, mut steps) = (Vec::new(), Vec::new());
    loop {
        let action = match pilot {
            Pilot::Heuristic => heuristic(&obs, continuous),
            Pilot::Random => random_action(&mut rng, continuous),
            Pilot::Ppo => agents[usize::from(continuous)].act(&obs, true).unwrap(),
        };
        let step = env.step(action);
        actions.push(action);
        steps.push(step);
        obs = step.obs;
        if step.terminated || step.truncated {
            return Flight { config, seed, actions, steps };
        }
    }
}

fn ppo_agents() -> [Box<dyn Agent>; 2] {
    let discrete = load_agent(PPO, None).unwrap();
    let continuous = load_agent(PPO_CONTINUOUS, None).unwrap();
    assert!(!discrete.env_config().continuous && continuous.env_config().continuous);
    [discrete, continuous]
}

/// The 50 flights: pilot, action kind and wind vary with the flight's index.
fn flights() -> Vec<Flight> {
    let mut agents = ppo_agents();
    (0..FLIGHTS)
        .map(|i| {
            let pilot = [Pilot::Heuristic, Pilot::Random, Pilot::Ppo][(i % 3) as usize];
            let continuous = (i / 3) % 2 == 1;
            let wind = (i / 6) % 2 == 1;
            fly(pilot, continuous, wind, 7_000 + i, &mut agents)
        })
        .collect()
}

#[wasm_bindgen_test(unsupported = test)]
fn restored_snapshots_step_on_bit_for_bit() {
    let all = flights();
    let with_wind = all.iter().filter(|f| f.config.enable_wind).count();
    assert!(with_wind >= 20 && all.iter().filter(|f| f.config.continuous).count() >= 20);
    let mut landings_checked = 0;
    for (i, flight) in all.iter().enumerate() {
        let mut picker = Rng::new(i as u64);
        let mut at: Vec<usize> =
            (0..SNAPSHOTS_PER_FLIGHT).map(|_| picker.below(flight.actions.len() as u64) as usize).collect();
        at.sort_unstable();

        // Fly the flight again, snapshotting after `k` actions for each chosen k.
        let mut env = LunarLander::new(flight.config.clone()).unwrap();
        env.reset(flight.seed);
        let mut snapshots = Vec::new();
        for (t, action) in flight.actions.iter().enumerate() {
            while snapshots.len() < at.len() && at[snapshots.len()] == t {
                snapshots.push(env.snapshot());
            }
            env.step(*action);
        }

        // Restore each into an env in the middle of another episode, and step on.
        let mut other = LunarLander::new(flight.config.clone()).unwrap();
        other.reset(flight.seed + 1_000_000);
        for _ in 0..30 {
            other.step(flight.actions[0]);
        }
        for (snapshot, &k) in snapshots.iter().zip(&at) {
            other.restore(snapshot).unwrap();
            assert_eq!(other.episode_steps() as usize, k);
            for t in k..flight.actions.len() {
                let step = other.step(flight.actions[t]);
                assert_eq!(bits(&step), bits(&flight.steps[t]), "flight {i} (seed {}), restored at step {k}, differs at step {t}", flight.seed);
            }
            assert!(other.is_done());
        }
        landings_checked += usize::from(flight.steps.last().unwrap().outcome == Some(lunar_lab::env::Outcome::Landed));
    }
    // The continuations cover touchdown and rest, not only free flight.
    assert!(landings_checked >= 15, "{landings_checked} of the flights landed");
}

#[wasm_bindgen_test(unsupported = test)]
fn a_snapshot_restores_only_into_the_same_settings() {
    let env = LunarLander::new(Config::default()).unwrap();
    let snapshot = env.snapshot();
    let mut windy = LunarLander::new(Config { enable_wind: true, ..Config::default() }).unwrap();
    let before = windy.obs();
    assert!(matches!(windy.restore(&snapshot), Err(EnvError::Snapshot(_))));
    assert_eq!(windy.obs(), before, "a refused restore changes nothing");
}

#[wasm_bindgen_test(unsupported = test)]
fn the_timeline_seeks_any_step_and_branches_from_it() {
    let mut agents = ppo_agents();
    for (pilot, continuous, wind) in [(Pilot::Heuristic, false, true), (Pilot::Ppo, true, false), (Pilot::Random, false, false)] {
        let flight = fly(pilot, continuous, wind, 31, &mut agents);
        let mut timeline = Timeline::record(flight.config.clone(), flight.seed, &flight.actions).unwrap();
        assert_eq!((timeline.len(), timeline.position()), (flight.actions.len(), flight.actions.len()));
        assert_eq!(timeline.steps().iter().map(bits).collect::<Vec<_>>(), flight.steps.iter().map(bits).collect::<Vec<_>>());
        let mut picker = Rng::new(5);
        // Back and forth across checkpoints, and to both ends.
        let mut targets: Vec<usize> = (0..12).map(|_| picker.below(flight.actions.len() as u64 + 1) as usize).collect();
        targets.extend([0, flight.actions.len(), CHECKPOINT_EVERY, CHECKPOINT_EVERY - 1]);
        for k in targets.into_iter().filter(|&k| k <= flight.actions.len()) {
            let reset_obs = timeline.reset_obs();
            let env = timeline.seek(k).unwrap();
            assert_eq!(env.episode_steps() as usize, k);
            let expected = if k == 0 { reset_obs } else { flight.steps[k - 1].obs };
            assert_eq!(env.obs().map(f32::to_bits), expected.map(f32::to_bits), "obs after seeking step {k}");
            let mut copy = env.clone();
            for t in k..flight.actions.len() {
                assert_eq!(bits(&copy.step(flight.actions[t])), bits(&flight.steps[t]), "step {t} after seeking {k}");
            }
        }
        assert!(timeline.seek(flight.actions.len() + 1).is_err());

        // A branch: fly on with no-ops from a third of the way; the rest of the flight is replaced.
        let branch_at = flight.actions.len() / 3;
        timeline.seek(branch_at).unwrap();
        let noop = if continuous { Action::Continuous([0.0, 0.0]) } else { Action::Discrete(0) };
        let mut branch_steps = Vec::new();
        for _ in 0..5 {
            branch_steps.push(timeline.step(noop).unwrap());
        }
        assert_eq!(timeline.len(), branch_at + 5);
        assert_eq!(&timeline.actions()[..branch_at], &flight.actions[..branch_at]);
        let replayed = Timeline::record(flight.config.clone(), flight.seed, timeline.actions()).unwrap();
        assert_eq!(replayed.steps()[branch_at..].iter().map(bits).collect::<Vec<_>>(), branch_steps.iter().map(bits).collect::<Vec<_>>());
        // Seeking back into the branch's prefix and forward again still gives the branch.
        timeline.seek(1).unwrap();
        assert_eq!(timeline.seek(branch_at + 5).unwrap().obs(), branch_steps[4].obs);
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn a_flight_that_does_not_replay_is_an_error() {
    let mut agents = ppo_agents();
    let flight = fly(Pilot::Random, false, false, 3, &mut agents);
    let mut too_long = flight.actions.clone();
    too_long.push(Action::Discrete(0));
    assert!(matches!(Timeline::record(flight.config.clone(), flight.seed, &too_long), Err(EnvError::Replay(_))));
    assert!(Timeline::record(flight.config.clone(), flight.seed, &[Action::Discrete(7)]).is_err());
    assert!(Timeline::record(flight.config.clone(), flight.seed, &[Action::Continuous([0.0, 0.0])]).is_err());
}

// ---- Restore time: replay against snapshots (docs/timeline.md) ----------------------------------

/// Counts the bytes allocated natively, for the size of a snapshot.
#[cfg(not(target_arch = "wasm32"))]
mod allocated {
    use std::alloc::{GlobalAlloc, Layout, System};
    use std::sync::atomic::{AtomicUsize, Ordering};

    pub static BYTES: AtomicUsize = AtomicUsize::new(0);

    struct Counting;

    unsafe impl GlobalAlloc for Counting {
        unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
            BYTES.fetch_add(layout.size(), Ordering::Relaxed);
            unsafe { System.alloc(layout) }
        }
        unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
            unsafe { System.dealloc(ptr, layout) }
        }
    }

    #[global_allocator]
    static COUNTING: Counting = Counting;
}

/// Bytes allocated while making a snapshot (natively; 0 in wasm, where it is not counted).
fn snapshot_bytes(env: &LunarLander) -> usize {
    #[cfg(not(target_arch = "wasm32"))]
    {
        use std::sync::atomic::Ordering;
        let before = allocated::BYTES.load(Ordering::Relaxed);
        let snapshot = env.snapshot();
        let bytes = allocated::BYTES.load(Ordering::Relaxed) - before;
        drop(snapshot);
        bytes
    }
    #[cfg(target_arch = "wasm32")]
    {
        let _ = env;
        0
    }
}

/// Milliseconds on a monotonic clock, natively and in wasm (Node's `performance.now`).
fn now_ms() -> f64 {
    #[cfg(target_arch = "wasm32")]
    {
        let performance = js_sys::Reflect::get(&js_sys::global(), &"performance".into()).unwrap();
        let now: js_sys::Function = js_sys::Reflect::get(&performance, &"now".into()).unwrap().into();
        now.call0(&performance).unwrap().as_f64().unwrap()
    }
    #[cfg(not(target_arch = "wasm32"))]
    {
        use std::sync::OnceLock;
        static START: OnceLock<std::time::Instant> = OnceLock::new();
        START.get_or_init(std::time::Instant::now).elapsed().as_secs_f64() * 1e3
    }
}

fn report(line: &str) {
    #[cfg(target_arch = "wasm32")]
    wasm_bindgen_test::console_log!("{line}");
    #[cfg(not(target_arch = "wasm32"))]
    println!("{line}");
}

/// A 1000-step flight that never ends early: the heuristic told it is 0.15 lower than it is, so it
/// hovers just above the pad (within reach of the ground, so every step runs the full solver).
fn hovering_flight(hover_offset: f32) -> Flight {
    let config = Config::default();
    let mut env = LunarLander::new(config.clone()).unwrap();
    let mut obs = env.reset(2);
    let (mut actions, mut steps) = (Vec::new(), Vec::new());
    loop {
        let mut seen = obs;
        seen[1] -= hover_offset;
        let action = heuristic(&seen, false);
        let step = env.step(action);
        actions.push(action);
        steps.push(step);
        obs = step.obs;
        if step.terminated || step.truncated {
            return Flight { config, seed: 2, actions, steps };
        }
    }
}

fn median_and_worst(mut times: Vec<f64>) -> (f64, f64) {
    times.sort_by(f64::total_cmp);
    (times[times.len() / 2], *times.last().unwrap())
}

/// `cargo test --release --test snapshot -- --ignored --nocapture restore_time` and
/// `wasm-pack test --node --release -- --test snapshot -- --include-ignored restore_time`.
#[wasm_bindgen_test(unsupported = test)]
#[ignore]
fn restore_time_of_step_900() {
    const K: usize = 900;
    const RUNS: usize = 20;
    for (label, offset) in [("near the ground", 0.15f32), ("high", 0.6)] {
        let flight = hovering_flight(offset);
        assert_eq!(flight.actions.len(), 1000, "the hovering flight ends after {} steps", flight.actions.len());
        let target = flight.steps[K - 1].obs;

        let mut env = LunarLander::new(flight.config.clone()).unwrap();
        let replay: Vec<f64> = (0..RUNS)
            .map(|_| {
                let start = now_ms();
                env.reset(flight.seed);
                for a in &flight.actions[..K] {
                    env.step(*a);
                }
                let took = now_ms() - start;
                assert_eq!(env.obs(), target);
                took
            })
            .collect();

        let snapshot = {
            let mut e = LunarLander::new(flight.config.clone()).unwrap();
            e.reset(flight.seed);
            for a in &flight.actions[..K] {
                e.step(*a);
            }
            e.snapshot()
        };
        let restore: Vec<f64> = (0..RUNS)
            .map(|_| {
                env.reset(flight.seed);
                let start = now_ms();
                env.restore(&snapshot).unwrap();
                let took = now_ms() - start;
                assert_eq!(env.obs(), target);
                took
            })
            .collect();
        let snapshot_cost: Vec<f64> = (0..RUNS)
            .map(|_| {
                let start = now_ms();
                let s = env.snapshot();
                let took = now_ms() - start;
                drop(s);
                took
            })
            .collect();

        let bytes = snapshot_bytes(&env);
        let mut timeline = Timeline::record(flight.config.clone(), flight.seed, &flight.actions).unwrap();
        let seek: Vec<f64> = (0..RUNS)
            .map(|i| {
                timeline.seek(if i % 2 == 0 { 0 } else { 1000 }).unwrap();
                let start = now_ms();
                let obs = timeline.seek(K).unwrap().obs();
                let took = now_ms() - start;
                assert_eq!(obs, target);
                took
            })
            .collect();
        let worst_seek: Vec<f64> = (0..RUNS)
            .map(|_| {
                timeline.seek(0).unwrap();
                let start = now_ms();
                // The step just before a checkpoint: the longest replay a seek does.
                timeline.seek(18 * CHECKPOINT_EVERY - 1).unwrap();
                now_ms() - start
            })
            .collect();
        let record_start = now_ms();
        let _ = Timeline::record(flight.config.clone(), flight.seed, &flight.actions).unwrap();
        let record = now_ms() - record_start;

        let (rm, rw) = median_and_worst(replay);
        let (sm, sw) = median_and_worst(restore);
        let (cm, cw) = median_and_worst(snapshot_cost);
        let (tm, tw) = median_and_worst(seek);
        let (wm, ww) = median_and_worst(worst_seek);
        report(&format!(
            "1000-step flight hovering {label}: replay to step {K} median {rm:.2} ms worst {rw:.2}; restore snapshot median {sm:.3} ms worst {sw:.3}; \
             take snapshot median {cm:.3} ms worst {cw:.3} ({bytes} bytes allocated natively); timeline seek {K} median {tm:.2} ms worst {tw:.2}; \
             timeline seek {} (longest replay) median {wm:.2} ms worst {ww:.2}; recording the 1000-step timeline {record:.1} ms",
            18 * CHECKPOINT_EVERY - 1
        ));
    }
}

// ---- The page's play env (`src/wasm.rs`: Env.seek, flight_steps, load_demo, fly_agent) ---------

#[cfg(target_arch = "wasm32")]
mod page {
    use lunar_lab::env::{Action, Config, LunarLander, heuristic};
    use lunar_lab::wasm::{Agent, Demos, Env, env_info};
    use wasm_bindgen::{JsCast, JsValue};
    use wasm_bindgen_test::wasm_bindgen_test;

    fn js<T: serde::Serialize>(value: &T) -> JsValue {
        serde_wasm_bindgen::to_value(value).unwrap()
    }

    fn field(obj: &JsValue, name: &str) -> JsValue {
        js_sys::Reflect::get(obj, &JsValue::from_str(name)).unwrap()
    }

    fn obs_of(value: &JsValue) -> Vec<f32> {
        serde_wasm_bindgen::from_value(field(value, "obs")).unwrap()
    }

    /// Flies the heuristic as the expert from `reset(seed)` to the end; the observations after each step.
    fn fly(page: &mut Env, seed: u32) -> Vec<Vec<f32>> {
        let mut obs = page.reset(seed);
        let mut seen = Vec::new();
        loop {
            let action = heuristic(&obs.clone().try_into().unwrap(), false);
            let step = page.step_by(js(&action), "expert", JsValue::NULL).unwrap();
            obs = obs_of(&step);
            seen.push(obs.clone());
            if field(&step, "terminated").as_bool().unwrap() || field(&step, "truncated").as_bool().unwrap() {
                return seen;
            }
        }
    }

    #[wasm_bindgen_test]
    fn seek_puts_the_play_env_back_and_flying_on_branches() {
        let mut page = Env::new(JsValue::UNDEFINED).unwrap();
        let seen = fly(&mut page, 3);
        let len = seen.len() as u32;
        assert_eq!((page.flight_len(), page.position(), page.flight_seed()), (len, len, 3.0));

        let steps = js_sys::Array::from(&page.flight_steps().unwrap());
        assert_eq!(steps.length(), len);
        let first = steps.get(0);
        assert_eq!(field(&first, "actor").as_string().as_deref(), Some("expert"));
        let terms = field(&first, "terms");
        let info = env_info().unwrap();
        let names = js_sys::Array::from(&field(&info, "reward_terms"));
        assert_eq!(names.length(), 8);
        let sum: f64 = names.iter().map(|t| field(&terms, &field(&t, "name").as_string().unwrap()).as_f64().unwrap()).sum();
        let reward = field(&first, "standard_reward").as_f64().unwrap();
        assert!((sum - reward).abs() <= 1e-6 * reward.abs().max(1.0), "terms sum {sum}, reward {reward}");
        assert_eq!(field(&field(&info, "standard_reward_weights"), "crash").as_f64(), Some(1.0));

        // Back to step 40: the same state, and the same actions fly the same flight on.
        assert_eq!(page.seek(40).unwrap(), seen[39]);
        assert_eq!(page.position(), 40);
        assert_eq!(page.seek(0).unwrap(), LunarLander::new(Config::default()).unwrap().reset(3).to_vec());
        assert_eq!(page.seek(len).unwrap(), seen[len as usize - 1]);
        assert!(page.seek(len + 1).is_err(), "past the end");
        assert_eq!(page.position(), len, "a refused seek stays where it was");

        // Retry from step 40 with no-ops: a new branch of 40 + 5 steps, the expert's 40 kept.
        page.seek(40).unwrap();
        for _ in 0..5 {
            page.step_by(js(&Action::Discrete(0)), "human", JsValue::NULL).unwrap();
        }
        assert_eq!((page.flight_len(), page.position()), (45, 45));
        let mut library = LunarLander::new(Config::default()).unwrap();
        let mut obs = library.reset(3);
        for _ in 0..40 {
            obs = library.step(heuristic(&obs, false)).obs;
        }
        for _ in 0..5 {
            obs = library.step(Action::Discrete(0)).obs;
        }
        let steps = js_sys::Array::from(&page.flight_steps().unwrap());
        assert_eq!(obs_of(&steps.get(44)), obs.to_vec());
        assert_eq!(field(&steps.get(39), "actor").as_string().as_deref(), Some("expert"));
        assert_eq!(field(&steps.get(40), "actor").as_string().as_deref(), Some("human"));

        // The branch is what a push records.
        let mut demos = Demos::new(false);
        demos.push_flight(&mut page, "human", None).unwrap();
        let episode = &demos.dataset().episodes()[0];
        assert_eq!((episode.seed, episode.len()), (3, 45));
        assert_eq!(episode.final_obs.to_vec(), obs.to_vec());
    }

    #[wasm_bindgen_test]
    fn a_demonstration_loads_as_the_flight_to_scrub_or_refuses_clearly() {
        let mut demos = Demos::new(false);
        demos.record_heuristic(js(&Config::default()), 2, 8).unwrap();
        let recorded = demos.dataset().episodes()[1].clone();
        let mut page = Env::new(JsValue::UNDEFINED).unwrap();
        let end = page.load_demo(&demos, 1).unwrap();
        assert_eq!(end, recorded.final_obs.to_vec());
        assert_eq!((page.flight_len() as usize, page.flight_seed()), (recorded.len(), 9.0));
        assert_eq!(page.seek(10).unwrap(), recorded.obs[10].to_vec());
        assert!(page.load_demo(&demos, 2).is_err(), "no such flight");

        let mut windy = Env::new(js(&Config { enable_wind: true, ..Config::default() })).unwrap();
        windy.reset(1);
        assert!(windy.load_demo(&demos, 0).is_err(), "flown without wind: it does not replay with wind");
        assert_eq!(windy.flight_len(), 0, "the env keeps its own flight");
    }

    #[wasm_bindgen_test]
    fn an_agents_flight_is_the_episode_its_evaluation_scores_or_refuses_clearly() {
        let config = Config::default();
        let mut agent = Agent::new("dqn", JsValue::UNDEFINED, js(&config), 4, None).unwrap();
        let mut page = Env::new(js(&config)).unwrap();
        page.reset(2);
        let end = page.fly_agent(&mut agent, 1_000_003, true).unwrap();
        let steps = js_sys::Array::from(&page.flight_steps().unwrap());
        let rewards: Vec<f32> = steps.iter().map(|s| field(&s, "reward").as_f64().unwrap() as f32).collect();
        assert_eq!((page.flight_seed(), page.flight_len() as usize, page.position() as usize), (1_000_003.0, rewards.len(), rewards.len()));
        assert!(steps.iter().all(|s| field(&s, "actor").as_string().as_deref() == Some("policy")));
        assert_eq!(obs_of(&steps.get(steps.length() - 1)), end);
        let stats = agent.evaluate(1_000_003, 1, true).unwrap();
        let scored: Vec<f32> = serde_wasm_bindgen::from_value(field(&stats, "returns")).unwrap();
        let flown = rewards.iter().map(|&r| r as f64).sum::<f64>() as f32;
        assert_eq!(flown.to_bits(), scored[0].to_bits(), "the evaluation's return, bit for bit");
        assert_eq!(field(&stats, "mean_length").as_f64(), Some(rewards.len() as f64));

        // A policy's flight is pushed like any (a retry keeps it as its parent).
        let mut demos = Demos::new(false);
        demos.push_flight(&mut page, "agent:dqn", None).unwrap();
        assert_eq!(demos.dataset().episodes()[0].len(), rewards.len());

        // Other env settings than the agent's: an error saying so, the env's flight kept.
        let mut windy = Env::new(js(&Config { enable_wind: true, ..Config::default() })).unwrap();
        windy.reset(1);
        windy.step(js(&Action::Discrete(0))).unwrap();
        let refused: js_sys::Error = JsValue::from(windy.fly_agent(&mut agent, 1_000_003, true).unwrap_err()).unchecked_into();
        let message = refused.message().as_string().unwrap();
        assert!(message.contains("other environment settings"), "{message}");
        assert_eq!((windy.flight_len(), windy.flight_seed()), (1, 1.0), "the env keeps its own flight");
    }
}
