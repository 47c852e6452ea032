//! The wasm half of `./build.sh soak`: one million random-action steps through the same loop as
//! the native `lunar soak` (`env::random_run`), every observation checked finite and counted
//! against the observation space. Ignored by default (about a minute under Node); run with
//! `wasm-pack test --node -- --test soak -- --include-ignored --nocapture`.

use lunar_lab::env::{Config, RandomRun, random_run};
use wasm_bindgen_test::wasm_bindgen_test;

const STEPS: u64 = 1_000_000;

/// `println!` natively, the console under Node (wasm32's stdout goes nowhere).
macro_rules! report {
    ($($arg:tt)*) => {{
        #[cfg(target_arch = "wasm32")]
        wasm_bindgen_test::console_log!($($arg)*);
        #[cfg(not(target_arch = "wasm32"))]
        println!($($arg)*);
    }};
}

fn soak(steps: u64) -> RandomRun {
    let variants = [(false, false), (true, false), (false, true), (true, true)];
    let mut total = RandomRun::default();
    for (i, (continuous, enable_wind)) in variants.into_iter().enumerate() {
        let config = Config { continuous, enable_wind, ..Config::default() };
        let run = random_run(&config, steps / 4, i as u64 * 1_000_003).unwrap();
        report!(
            "continuous {continuous}, wind {enable_wind}: {} steps, {} episodes, {} non-finite, {} outside (by component {:?}); min {:?} max {:?}",
            run.steps, run.episodes, run.non_finite, run.outside_bounds, run.outside_by_component, run.min, run.max
        );
        total.steps += run.steps;
        total.episodes += run.episodes;
        total.non_finite += run.non_finite;
        total.outside_bounds += run.outside_bounds;
        for c in 0..total.min.len() {
            total.outside_by_component[c] += run.outside_by_component[c];
            total.min[c] = total.min[c].min(run.min[c]);
            total.max[c] = total.max[c].max(run.max[c]);
        }
    }
    total
}

#[wasm_bindgen_test(unsupported = test)]
#[ignore]
fn soak_1m_random_steps() {
    let run = soak(STEPS);
    report!(
        "all: {} steps, {} episodes, {} non-finite, {} outside the observation space, by component {:?}",
        run.steps, run.episodes, run.non_finite, run.outside_bounds, run.outside_by_component
    );
    assert_eq!(run.steps, STEPS);
    assert_eq!(run.non_finite, 0);
    // The legs' flags are 0 or 1 and the angle of a random flight never comes near 2 pi before the
    // episode ends: those bounds always hold. (x, y and the velocities may leave theirs; see
    // docs/reliability.md.)
    assert_eq!(run.outside_by_component[6] + run.outside_by_component[7], 0);
}

/// A short run of the same loop in the ordinary suite, so the soak's code path stays tested.
#[wasm_bindgen_test(unsupported = test)]
fn soak_loop_counts_every_step() {
    let run = soak(4_000);
    assert_eq!(run.steps, 4_000);
    assert!(run.episodes > 0);
    assert_eq!(run.non_finite, 0);
    assert!(run.min.iter().zip(&run.max).all(|(lo, hi)| lo <= hi));
}
