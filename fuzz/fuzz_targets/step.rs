//! `step` with arbitrary env configs and action streams: discrete actions of any byte, continuous
//! actions of any bit pattern (NaN, infinities, huge values). The input is decoded here; the checks
//! are in tests/fuzz_inputs (a crash is replayed there from its decoded JSON).

#![no_main]

#[path = "../../tests/fuzz_inputs/mod.rs"]
mod fuzz_inputs;

use arbitrary::{Result, Unstructured};
use fuzz_inputs::StepInput;
use libfuzzer_sys::fuzz_target;
use lunar_lab::env::{Action, Config};

/// Mostly in-range values (so that stepping is reached), sometimes any bit pattern.
fn number(u: &mut Unstructured, lo: f32, hi: f32) -> Result<f32> {
    if u.ratio(1, 8)? {
        Ok(f32::from_bits(u.arbitrary()?))
    } else {
        Ok(lo + (hi - lo) * (u.arbitrary::<u16>()? as f32 / u16::MAX as f32))
    }
}

fn decode(u: &mut Unstructured) -> Result<StepInput> {
    let config = Config {
        continuous: u.arbitrary()?,
        gravity: number(u, -12.0, 0.0)?,
        enable_wind: u.arbitrary()?,
        wind_power: number(u, 0.0, 20.0)?,
        turbulence_power: number(u, 0.0, 2.0)?,
        max_episode_steps: if u.ratio(1, 4)? { u.arbitrary()? } else { u.int_in_range(0..=300)? },
    };
    let seed = u.arbitrary()?;
    let mut actions = Vec::new();
    while !u.is_empty() && actions.len() < 4000 {
        actions.push(match u.int_in_range(0..=7u8)? {
            // Valid discrete and continuous actions most of the time, then anything.
            0..=2 => Action::Discrete(u.int_in_range(0..=3)?),
            3..=5 => Action::Continuous([number(u, -1.5, 1.5)?, number(u, -1.5, 1.5)?]),
            6 => Action::Discrete(u.arbitrary()?),
            _ => Action::Continuous([f32::from_bits(u.arbitrary()?), f32::from_bits(u.arbitrary()?)]),
        });
    }
    Ok(StepInput { config, seed, actions })
}

fuzz_target!(|data: &[u8]| {
    let Ok(input) = decode(&mut Unstructured::new(data)) else { return };
    if std::env::var_os("LUNAR_FUZZ_PRINT").is_some() {
        // Replaying a crash with this set prints the input for tests/fixtures/fuzz/.
        eprintln!("{}", serde_json::to_string(&input).unwrap());
    }
    fuzz_inputs::step(&input);
});
