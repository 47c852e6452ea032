//! N environments stepped together with automatic reset, for the on-policy learners (PPO, GAIL).
//!
//! Episode seeds come from `(seed, env index, episode index)` through [`episode_seed`], so a run
//! is reproducible from its one seed and no two environments replay the same terrain.

use serde::{Deserialize, Serialize};

use super::{Action, Config, EnvError, LunarLander, Obs, Outcome, Step};

/// One environment's result of a [`VecEnv`] step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VecStep {
    /// The step as the environment returned it (its `obs` is the final one if the episode ended).
    pub step: Step,
    /// The observation to act on next: the reset observation when the episode ended, else
    /// `step.obs`.
    pub next_obs: Obs,
    /// Set when this step ended an episode.
    pub episode: Option<EpisodeEnd>,
}

/// Summary of a finished episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeEnd {
    /// Undiscounted return (the reset's own step not included, as in Gymnasium).
    pub ret: f32,
    /// Number of steps.
    pub len: u32,
    pub outcome: Outcome,
}

/// The seed of episode `episode` of environment `env_index` in a [`VecEnv`] seeded with `seed`.
pub fn episode_seed(seed: u64, env_index: usize, episode: u64) -> u64 {
    // Two rounds of a SplitMix64-style finaliser make neighbouring (i, episode) unrelated.
    let mix = |mut z: u64| {
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    let a = mix(seed.wrapping_add(0x9E37_79B9_7F4A_7C15));
    let b = mix(a ^ (env_index as u64).wrapping_mul(0xD1B5_4A32_D192_ED03));
    mix(b ^ episode.wrapping_mul(0x8CB9_2BA7_2F3D_8DD7))
}

/// A batch of environments with automatic reset.
pub struct VecEnv {
    seed: u64,
    envs: Vec<LunarLander>,
    obs: Vec<Obs>,
    episodes: Vec<u64>,
    returns: Vec<f64>,
    /// Each env's actions since its last reset: with the episode index, what rebuilds the env
    /// exactly (it is deterministic), for training-state checkpoints.
    actions: Vec<Vec<Action>>,
}

/// What rebuilds a [`VecEnv`] mid-episode: the seed, each env's episode index and its actions
/// since that episode's reset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReplayState {
    pub seed: u64,
    pub episodes: Vec<u64>,
    pub actions: Vec<Vec<Action>>,
}

impl VecEnv {
    /// `n` environments with the same config, each reset with its first episode seed.
    pub fn new(config: Config, n: usize, seed: u64) -> Result<Self, EnvError> {
        if n == 0 {
            return Err(EnvError::NoEnvironments);
        }
        config.validate()?;
        let mut envs = Vec::with_capacity(n);
        let mut obs = Vec::with_capacity(n);
        for i in 0..n {
            let mut env = LunarLander::new(config.clone())?;
            obs.push(env.reset(episode_seed(seed, i, 0)));
            envs.push(env);
        }
        Ok(VecEnv {
            seed,
            envs,
            obs,
            episodes: vec![0; n],
            returns: vec![0.0; n],
            actions: vec![Vec::new(); n],
        })
    }

    pub fn replay_state(&self) -> ReplayState {
        ReplayState { seed: self.seed, episodes: self.episodes.clone(), actions: self.actions.clone() }
    }

    /// The envs of `state`, each reset to its episode and stepped through its recorded actions,
    /// so observations, returns and the physics are exactly those of the saved envs.
    pub fn from_replay(config: Config, state: &ReplayState) -> Result<Self, EnvError> {
        let n = state.episodes.len();
        if state.actions.len() != n {
            return Err(EnvError::ActionCount { expected: n, got: state.actions.len() });
        }
        let mut envs = VecEnv::new(config, n, state.seed)?;
        for (i, (&episode, actions)) in state.episodes.iter().zip(&state.actions).enumerate() {
            let env = &mut envs.envs[i];
            envs.obs[i] = env.reset(episode_seed(state.seed, i, episode));
            envs.episodes[i] = episode;
            for (t, action) in actions.iter().enumerate() {
                let step = env.try_step(*action)?;
                // A saved episode is always in flight: one that ended was reset and its actions cleared.
                if step.terminated || step.truncated {
                    return Err(EnvError::Replay(format!("env {i}: the episode ends after {} of its {} recorded actions", t + 1, actions.len())));
                }
                envs.returns[i] += step.reward as f64;
                envs.obs[i] = step.obs;
            }
            envs.actions[i] = actions.clone();
        }
        Ok(envs)
    }

    pub fn len(&self) -> usize {
        self.envs.len()
    }

    /// Never true (a `VecEnv` has at least one environment); present for API symmetry.
    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    pub fn config(&self) -> &Config {
        self.envs[0].config()
    }

    /// The observation each environment is waiting to be acted on.
    pub fn obs(&self) -> &[Obs] {
        &self.obs
    }

    /// The environments themselves (for rendering one of them).
    pub fn envs(&self) -> &[LunarLander] {
        &self.envs
    }

    /// Steps every environment with its action. Panics on a wrong number or kind of actions; see
    /// [`VecEnv::try_step`].
    pub fn step(&mut self, actions: &[Action]) -> Vec<VecStep> {
        let mut out = Vec::with_capacity(self.envs.len());
        if let Err(e) = self.step_into(actions, &mut out) {
            panic!("VecEnv::step: {e}");
        }
        out
    }

    /// Like [`VecEnv::step`], with an error instead of a panic.
    pub fn try_step(&mut self, actions: &[Action]) -> Result<Vec<VecStep>, EnvError> {
        let mut out = Vec::with_capacity(self.envs.len());
        self.step_into(actions, &mut out)?;
        Ok(out)
    }

    /// Like [`VecEnv::try_step`], writing into a caller-owned buffer (cleared first) so a
    /// training loop allocates nothing per step. Validates every action before stepping any
    /// environment, so an error leaves all of them untouched.
    pub fn step_into(&mut self, actions: &[Action], out: &mut Vec<VecStep>) -> Result<(), EnvError> {
        if actions.len() != self.envs.len() {
            return Err(EnvError::ActionCount {
                expected: self.envs.len(),
                got: actions.len(),
            });
        }
        let continuous = self.config().continuous;
        for action in actions {
            super::decode_action(*action, continuous)?;
        }
        out.clear();
        for (i, (env, action)) in self.envs.iter_mut().zip(actions).enumerate() {
            let step = env.try_step(*action)?;
            self.returns[i] += step.reward as f64;
            self.actions[i].push(*action);
            let mut next_obs = step.obs;
            let mut episode = None;
            if step.terminated || step.truncated {
                episode = Some(EpisodeEnd {
                    ret: self.returns[i] as f32,
                    len: env.episode_steps(),
                    outcome: step.outcome.unwrap_or(Outcome::TimeLimit),
                });
                self.episodes[i] += 1;
                self.returns[i] = 0.0;
                self.actions[i].clear();
                next_obs = env.reset(episode_seed(self.seed, i, self.episodes[i]));
            }
            self.obs[i] = next_obs;
            out.push(VecStep {
                step,
                next_obs,
                episode,
            });
        }
        Ok(())
    }
}
