//! Uniform-random flights, counted: the one loop behind the throughput benchmark (native and wasm
//! run the very same code, so their figures compare) and the long soak runs.

use super::{Action, Config, EnvError, LunarLander, OBS_DIM, OBS_HIGH, OBS_LOW, Obs, random_action};
use crate::rng::Rng;

/// What a run of random actions met on its way.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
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
    /// `outside_bounds` by observation component (x, y, vx, vy, angle, angular velocity, legs):
    /// which of Gymnasium's bounds random flight does not respect.
    pub outside_by_component: [u64; OBS_DIM],
    /// The smallest and largest finite value seen of each component.
    pub min: Obs,
    pub max: Obs,
}

impl Default for RandomRun {
    fn default() -> Self {
        RandomRun {
            steps: 0,
            episodes: 0,
            reward_sum: 0.0,
            non_finite: 0,
            outside_bounds: 0,
            outside_by_component: [0; OBS_DIM],
            min: [f32::INFINITY; OBS_DIM],
            max: [f32::NEG_INFINITY; OBS_DIM],
        }
    }
}

impl RandomRun {
    /// Counts one step's observation and reward.
    pub fn record(&mut self, obs: &Obs, reward: f32) {
        self.steps += 1;
        self.reward_sum += f64::from(reward);
        if !reward.is_finite() || obs.iter().any(|v| !v.is_finite()) {
            self.non_finite += 1;
            return;
        }
        let mut outside = false;
        for (i, &v) in obs.iter().enumerate() {
            self.min[i] = self.min[i].min(v);
            self.max[i] = self.max[i].max(v);
            if v < OBS_LOW[i] || v > OBS_HIGH[i] {
                self.outside_by_component[i] += 1;
                outside = true;
            }
        }
        self.outside_bounds += u64::from(outside);
    }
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
        run.record(&step.obs, step.reward);
        if step.terminated || step.truncated {
            run.episodes += 1;
            env.reset(seed.wrapping_add(run.episodes));
        }
    }
    Ok(run)
}
