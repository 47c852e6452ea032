//! Stable-Baselines3 zips and the PyTorch pickles inside them (src/sb3). The checks are in
//! tests/fuzz_inputs (shared with the regression tests); the first input byte picks the part fuzzed.

#![no_main]

#[path = "../../tests/fuzz_inputs/mod.rs"]
mod fuzz_inputs;
mod seeds;

use libfuzzer_sys::fuzz_target;

fuzz_target!(
    init: {
        seeds::write(|| {
            let fixtures: [(&str, &[u8]); 3] = [
                ("dqn", fuzz_inputs::SB3_DQN),
                ("ppo", include_bytes!("../../tests/fixtures/sb3/ppo_untrained.zip")),
                ("ppo_continuous", include_bytes!("../../tests/fixtures/sb3/ppo_continuous.zip")),
            ];
            let mut out = Vec::new();
            for (name, zip) in fixtures {
                let pkl = fuzz_inputs::entry(&fuzz_inputs::entry(zip, "policy.pth"), "archive/data.pkl");
                out.push((format!("{name}-zip"), [&[0u8][..], zip].concat()));
                out.push((format!("{name}-pickle"), [&[1u8][..], &pkl].concat()));
                out.push((format!("{name}-data"), [&[2u8][..], &fuzz_inputs::entry(zip, "data")].concat()));
            }
            // Deflated entries (a model re-zipped by hand), so mutations reach the inflater.
            let rezipped = include_bytes!("../../tests/fixtures/sb3/ppo_untrained_rezipped.zip");
            out.push(("ppo-rezipped-zip".into(), [&[0u8][..], rezipped].concat()));
            out
        });
    },
    |data: &[u8]| fuzz_inputs::sb3(data)
);
