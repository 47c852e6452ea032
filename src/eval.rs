//! Evaluation: run a policy for one episode per seed and summarise the returns.
//!
//! The same function serves the tests, the CLI, the benchmark and the page, so "mean return over
//! 100 episodes" means the same thing everywhere: episode `i` starts from `reset(seeds[i])`, runs
//! until termination or the env's time limit, and its return is the undiscounted sum of rewards.
//!
//! A leaf: it knows the env and policies as closures, not agents. Agents evaluate themselves
//! through `Agent::evaluate` (a default method over [`evaluate`]; GCSL commands its landing goal).

use serde::{Deserialize, Serialize};

use crate::env::{self, Action, EnvError, LunarLander, Obs, Outcome};

/// The score the task counts as solved (Gymnasium's `reward_threshold`).
pub const SOLVED_RETURN: f32 = 200.0;

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Stats {
    pub episodes: usize,
    pub mean: f32,
    /// Population standard deviation of the returns.
    pub std: f32,
    pub min: f32,
    pub max: f32,
    /// Share of episodes with a return >= 200.
    pub solved_share: f32,
    pub mean_length: f32,
    /// Share of episodes that ended with both legs resting on the ground (`Outcome::Landed`).
    pub landed_share: f32,
    pub returns: Vec<f32>,
    /// Goal-conditioned agents: the share of episodes that reached the commanded goal.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub goal_success: Option<f32>,
    /// On an env with reshaped rewards (non-standard `Config::reward_weights`), the same episodes
    /// scored with Gymnasium's reward, so a reshaped run is never compared on its own terms only.
    /// `None` on the standard reward, where it would repeat `mean` and `returns`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub standard: Option<StandardReturns>,
}

/// The standard (Gymnasium) returns of the episodes a [`Stats`] summarises.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StandardReturns {
    pub mean: f32,
    /// Population standard deviation.
    pub std: f32,
    /// Share of episodes with a standard return >= 200.
    pub solved_share: f32,
    #[serde(default)]
    pub min: f32,
    #[serde(default)]
    pub max: f32,
    pub returns: Vec<f32>,
}

impl StandardReturns {
    pub fn from_returns(returns: Vec<f32>) -> Self {
        let n = returns.len().max(1) as f64;
        let mean = returns.iter().map(|&r| r as f64).sum::<f64>() / n;
        let var = returns.iter().map(|&r| (r as f64 - mean).powi(2)).sum::<f64>() / n;
        StandardReturns {
            mean: mean as f32,
            std: var.sqrt() as f32,
            solved_share: returns.iter().filter(|&&r| r >= SOLVED_RETURN).count() as f32 / n as f32,
            min: returns.iter().cloned().fold(f32::INFINITY, f32::min),
            max: returns.iter().cloned().fold(f32::NEG_INFINITY, f32::max),
            returns,
        }
    }
}

/// One periodic evaluation during training (SB3's `EvalCallback`), as a run reports it.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EvalPoint {
    /// Work done when it ran, in the run's unit (env steps; BC: updates).
    pub at: u64,
    pub env_steps: u64,
    pub stats: Stats,
    /// The best score of the run so far (its weights are the ones kept).
    pub best: bool,
}

impl Stats {
    pub fn from_episodes(episodes: &[(f32, u32, Option<Outcome>)]) -> Self {
        let n = episodes.len();
        if n == 0 {
            return Self::default();
        }
        let returns: Vec<f32> = episodes.iter().map(|e| e.0).collect();
        let mean = returns.iter().map(|&r| r as f64).sum::<f64>() / n as f64;
        let var = returns.iter().map(|&r| (r as f64 - mean).powi(2)).sum::<f64>() / n as f64;
        Self {
            episodes: n,
            mean: mean as f32,
            std: var.sqrt() as f32,
            min: returns.iter().cloned().fold(f32::INFINITY, f32::min),
            max: returns.iter().cloned().fold(f32::NEG_INFINITY, f32::max),
            solved_share: returns.iter().filter(|&&r| r >= SOLVED_RETURN).count() as f32 / n as f32,
            mean_length: episodes.iter().map(|e| e.1 as f64).sum::<f64>() as f32 / n as f32,
            landed_share: episodes.iter().filter(|e| e.2 == Some(Outcome::Landed)).count() as f32 / n as f32,
            returns,
            goal_success: None,
            standard: None,
        }
    }
}

/// Seeds `first, first + 1, ...`: a fixed evaluation set that does not overlap training seeds as
/// long as training uses seeds derived by the VecEnv (which are hashed, not small integers).
pub fn seeds(first: u64, count: usize) -> Vec<u64> {
    (0..count as u64).map(|i| first + i).collect()
}

/// Runs `policy` for one episode per seed. On reshaped rewards the episodes' standard returns are
/// reported beside (`Stats::standard`).
pub fn evaluate<E>(
    policy: &mut dyn FnMut(&Obs) -> Result<Action, E>,
    config: &env::Config,
    seeds: &[u64],
) -> Result<Stats, E>
where
    E: From<EnvError>,
{
    let mut env = LunarLander::new(config.clone())?;
    let mut episodes = Vec::with_capacity(seeds.len());
    let mut standard_returns = Vec::with_capacity(seeds.len());
    for &seed in seeds {
        let mut obs = env.reset(seed);
        let mut ret = 0.0f64;
        let mut standard = 0.0f64;
        let mut len = 0u32;
        loop {
            let step = env.step(policy(&obs)?);
            ret += step.reward as f64;
            standard += step.standard_reward as f64;
            len += 1;
            obs = step.obs;
            if step.terminated || step.truncated {
                episodes.push((ret as f32, len, step.outcome));
                standard_returns.push(standard as f32);
                break;
            }
        }
    }
    let mut stats = Stats::from_episodes(&episodes);
    if !config.reward_weights.is_standard() {
        stats.standard = Some(StandardReturns::from_returns(standard_returns));
    }
    Ok(stats)
}
