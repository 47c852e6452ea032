//! Demonstration files; the checks are in tests/fuzz_inputs (shared with the regression tests).

#![no_main]

#[path = "../../tests/fuzz_inputs/mod.rs"]
mod fuzz_inputs;
mod seeds;

use libfuzzer_sys::fuzz_target;
use lunar_lab::demos::record_heuristic;
use lunar_lab::env::Config;

fuzz_target!(
    init: {
        seeds::write(|| {
            let mut seeds = vec![("expert5".to_string(), fuzz_inputs::DEMOS.to_vec())];
            for continuous in [false, true] {
                let config = Config { continuous, max_episode_steps: 60, ..Config::default() };
                let demos = record_heuristic(&config, &[0, 1]).expect("the heuristic records");
                seeds.push((format!("short-{continuous}"), demos.to_safetensors().expect("saves")));
            }
            seeds
        });
    },
    |data: &[u8]| fuzz_inputs::demos(data)
);
