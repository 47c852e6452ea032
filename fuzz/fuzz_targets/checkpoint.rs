//! Weights files: `load_agent`, `Agent::load` into live agents, the nn checkpoint reader.
//! The checks are in tests/fuzz_inputs (shared with the regression tests).

#![no_main]

#[path = "../../tests/fuzz_inputs/mod.rs"]
mod fuzz_inputs;
mod seeds;

use std::cell::RefCell;

use libfuzzer_sys::fuzz_target;
use lunar_lab::agents::Agent;

thread_local! {
    static LIVE: RefCell<Vec<(String, Box<dyn Agent>)>> = RefCell::new(fuzz_inputs::small_agents());
}

fuzz_target!(
    init: {
        seeds::write(|| {
            fuzz_inputs::small_agents()
                .into_iter()
                .map(|(name, agent)| (name, agent.save().expect("saves")))
                .collect()
        });
    },
    |data: &[u8]| LIVE.with_borrow_mut(|live| fuzz_inputs::checkpoint(data, live))
);
