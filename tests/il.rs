//! Imitation learners: BC, GAIL's discriminator, GCSL's relabelling and learning.

use lunar_lab::agents::bc::{Bc, BcConfig};
use lunar_lab::demos::record_heuristic;
use lunar_lab::env::{Action, Config, random_action};
use lunar_lab::eval::{self, evaluate_agent};
use lunar_lab::rng::Rng;
use wasm_bindgen_test::wasm_bindgen_test;

/// Evaluation seeds, disjoint from the small seeds the demonstrations are recorded on.
fn eval_seeds() -> Vec<u64> {
    eval::seeds(10_000, 20)
}

fn random_mean(config: &Config) -> f32 {
    let mut rng = Rng::new(1);
    let mut policy = |_: &[f32; 8]| Ok::<Action, lunar_lab::env::EnvError>(random_action(&mut rng, config.continuous));
    eval::evaluate(&mut policy, config, &eval_seeds()).unwrap().mean
}

#[wasm_bindgen_test(unsupported = test)]
fn bc_on_20_heuristic_episodes_beats_random_by_150() {
    let config = Config::default();
    let demos = record_heuristic(&config, &(0..20).collect::<Vec<_>>()).unwrap();
    let mut bc = Bc::new(BcConfig::default(), config.clone(), &demos, 0).unwrap();
    let untrained = evaluate_agent(&mut bc, &eval_seeds(), true).unwrap().mean;
    let progress = bc.train_to_end().unwrap();
    assert!(progress.finished && progress.updates > 0);
    eprintln!("BC stopped after {} updates", progress.updates);
    let cloned = evaluate_agent(&mut bc, &eval_seeds(), true).unwrap().mean;
    let random = random_mean(&config);
    assert!(cloned >= random + 150.0, "BC {cloned:.1} vs random {random:.1} (untrained {untrained:.1})");
}
