//! Uniform-random flights, counted: the one loop behind the throughput benchmark (native and wasm
//! run the very same code, so their figures compare) and the long soak runs.

use super::{Action, Config, EnvError, LunarLander, OBS_HIGH, OBS_LOW, random_action};
use crate::rng::Rng;

/// What a run of random actions met on its way.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct RandomRun {
    pub steps: u64,
    pub episodes: u64,
    /// Sum of rewards: it depends on every step, so no optimiser can skip the work.
    pub reward_sum: f64,
    /// Observations or rewards that were NaN or infinite (must stay 0).
    pub non_finite: u64,
    /// Finite observations outside the observation space's bounds. Gymnasium does not clip them
    /// either (spec §5), so these are counted, not errors: a lander flying off the top leaves y's
    /// bound before the time limit ends its episode.
    pub outside_bounds: u64,
}

/// Runs `steps` env steps with uniform random actions, episodes seeded from `seed` onwards.
pub fn random_run(config: &Config, steps: u64, seed: u64) -> Result<RandomRun, EnvError> {
    let mut env = LunarLander::new(config.clone())?;
    let mut actions = Rng::new(seed ^ 0x5eed_acd0);
    let mut run = RandomRun::default();
    env.reset(seed);
    while run.steps < steps {
        let action: Action = random_action(&mut actions, config.continuous);
        let step = env.step(action);
        run.steps += 1;
        run.reward_sum += f64::from(step.reward);
        if !step.reward.is_finite() || step.obs.iter().any(|v| !v.is_finite()) {
            run.non_finite += 1;
        } else if step.obs.iter().zip(OBS_LOW.iter().zip(&OBS_HIGH)).any(|(v, (lo, hi))| v < lo || v > hi) {
            run.outside_bounds += 1;
        }
        if step.terminated || step.truncated {
            run.episodes += 1;
            env.reset(seed.wrapping_add(run.episodes));
        }
    }
    Ok(run)
}
