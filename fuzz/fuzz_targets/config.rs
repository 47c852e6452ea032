//! Every JSON config parser: each agent's hyperparameters through `build_agent` (name + JSON, as
//! the CLI's --config and the page's forms send them) and the env `Config`. Input: one selector
//! byte, then the JSON text; the checks are in tests/fuzz_inputs.

#![no_main]

#[path = "../../tests/fuzz_inputs/mod.rs"]
mod fuzz_inputs;
mod seeds;

use libfuzzer_sys::fuzz_target;
use lunar_lab::agents::{AGENT_NAMES, AgentSetup, build_agent};
use lunar_lab::env::Config;

fn with_selector(selector: u8, json: &str) -> Vec<u8> {
    [&[selector][..], json.as_bytes()].concat()
}

fuzz_target!(
    init: {
        seeds::write(|| {
            let mut seeds = Vec::new();
            for (i, name) in AGENT_NAMES.iter().enumerate() {
                // Each default config in full, as the page's forms send it.
                let setup = AgentSetup { demos: Some(fuzz_inputs::DEMOS.to_vec()), ..AgentSetup::new(name, Config::default(), 0) };
                if let Ok(agent) = build_agent(&setup) {
                    seeds.push((format!("{name}-default"), with_selector(i as u8, &agent.config_json())));
                }
            }
            for (i, (name, json, _)) in fuzz_inputs::small_configs().into_iter().enumerate() {
                let index = AGENT_NAMES.iter().position(|n| *n == name).unwrap() as u8;
                seeds.push((format!("{name}-small-{i}"), with_selector(index, json)));
            }
            let env = Config { enable_wind: true, continuous: true, ..Config::default() };
            seeds.push(("env".into(), with_selector(fuzz_inputs::ENV_CONFIG, &serde_json::to_string(&env).unwrap())));
            seeds
        });
    },
    |data: &[u8]| fuzz_inputs::config(data)
);
