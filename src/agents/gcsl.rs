//! Goal-Conditioned Supervised Learning (Ghosh et al. 2019, "Learning to Reach Goals via Iterated
//! Supervised Learning").
//!
//! ```text
//! buffer D <- {}
//! repeat:
//!     g <- the commanded goal (here: the landing goal)
//!     run one episode with a ~ uniform random    for the first `random_episodes` episodes,
//!                          a ~ pi(. | s_t, g, h_t) afterwards           (h_t = time left)
//!     D <- D + episode
//!     for updates_per_step * len(episode) gradient steps:
//!         sample an episode from D, t1 < t2 uniformly in it                (hindsight relabelling)
//!         (s, a, g', h) = (s_t1, a_t1, goal(s_t2), t2 - t1)
//!         maximise log pi(a | s, g', h)                                    (cross-entropy)
//! ```
//!
//! Every trajectory is an expert demonstration for reaching the states it did reach, so GCSL needs
//! no reward: the env's reward is only logged. The goal space is (x, y, angle, left leg, right leg)
//! by default; the landing goal is the pad centre, upright, both legs down. Horizon conditioning
//! (the `h` input, time left to reach the goal) is optional: without it the policy must reach g
//! "at some point", with it "in h steps".
//!
//! Success on the landing goal (the issue's definition): at the end of the episode |x| <
//! `success_x` and both legs touch the ground.
//!
//! Two choices differ from the paper's defaults, both measured (faithful env, seed 0, native
//! release, 100 greedy evaluation episodes on seeds 1,000,000..; "success" as above):
//! - Relabelling: half the goals are the episode's *final* state (`final_goal_share: 0.5`)
//!   rather than all uniform in (t1, len]. The landing goal is always a final state, and uniform
//!   t2 spends most examples on mid-air goals.
//! - No horizon input (`horizon_conditioning: false`): the evaluation commands one goal with no
//!   natural deadline, and `Agent::act` (the page's pilot) is not told where episodes start.
//!
//! | config (env steps)                           | success | env return | mean length |
//! |----------------------------------------------|---------|------------|-------------|
//! | paper-like: horizon, uniform t2 (300k) *     | 54%     | -177.9     |             |
//! | no horizon, uniform t2 (300k) *              | 74%     | -145.4     |             |
//! | no horizon, final share 0.5 (300k)           | 70%     | -81.0      | 90          |
//! | same, `goal_space: full` (300k)              | 63%     | -112.1     |             |
//! | defaults: no horizon, final share 0.5 (600k) | 86%     | -74.3      | 95          |
//! | horizon, final share 0.5 (600k)              | 46%     | -83.0      |             |
//!
//! (* an earlier measurement, over 50 evaluation episodes.)
//!
//! The defaults (600k env steps, about 4 min natively) pass the 80% bar, but the env return stays
//! low and no episode ends at rest (`Landed` 0%): the successes are fast touchdowns on the pad
//! that end in a hull contact. Hindsight goals of (x, y, angle, legs) carry no velocity, so
//! arriving fast is as good as arriving gently, and the random and early policy episodes hold
//! almost no gentle arrivals to relabel; adding the velocities to the goal (`full`) did not help
//! within 300k steps. Horizon conditioning is unstable rather than better: with it the run
//! went 83% / 72% / 53% / 46% at 150k / 300k / 450k / 600k, env return +43.1 / -67.6 / -95.4 /
//! -83.0 (without it: 23% / 70% / 74% / 86%, -166.5 / -81.0 / -58.4 / -74.3). Its 150k
//! checkpoint is the only one with a positive env return, but it does not last.
//!
//! Discrete actions only. Tensor names: `policy.{i}.weight|bias`.

use candle_core::Tensor;
use serde::{Deserialize, Serialize};

use super::{
    Agent, AgentError, AgentKind, ConfigError, EpisodeSummary, Metrics, PolicyView, Progress, WorkUnit, check,
};
use crate::demos::{Episode, EpisodeRecorder, Source};
use crate::env::{self, Action, LunarLander, N_DISCRETE_ACTIONS, OBS_DIM, Obs, Outcome, random_action};
use crate::eval::Stats;
use crate::nn::optim::{Adam, AdamConfig};
use crate::nn::{Activation, DEVICE, Mlp, categorical};
use super::state::{StateReader, StateWriter};
use crate::rng::Rng;

const AGENT: &str = "gcsl";

/// Which coordinates of a state make its goal.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GoalSpace {
    /// (x, y).
    Position,
    /// (x, y, angle, left leg contact, right leg contact).
    PositionAngleLegs,
    /// The whole observation.
    Full,
}

impl GoalSpace {
    const COMPONENTS: [&'static [usize]; 3] = [&[0, 1], &[0, 1, 4, 6, 7], &[0, 1, 2, 3, 4, 5, 6, 7]];

    fn components(self) -> &'static [usize] {
        match self {
            GoalSpace::Position => Self::COMPONENTS[0],
            GoalSpace::PositionAngleLegs => Self::COMPONENTS[1],
            GoalSpace::Full => Self::COMPONENTS[2],
        }
    }

    pub fn dim(self) -> usize {
        self.components().len()
    }

    /// The goal a state achieves.
    pub fn goal_of(self, obs: &Obs) -> Vec<f32> {
        self.components().iter().map(|&i| obs[i]).collect()
    }

    /// The landing goal: pad centre, upright, at rest on both legs.
    pub fn landing_goal(self) -> Vec<f32> {
        // The resting lander's observation: legs extended put the hull origin at y ~ 0.
        self.goal_of(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0])
    }
}

/// One relabelled training example.
#[derive(Clone, Debug, PartialEq)]
pub struct Relabelled {
    pub state: Obs,
    pub action: Action,
    pub goal: Vec<f32>,
    pub horizon: usize,
}

/// Hindsight relabelling of one (t1, t2) pair: the state at `t2` becomes the goal of the action
/// taken at `t1`, reached `t2 - t1` steps later. Requires `t1 < t2 <= episode.len()` (state
/// `len()` is the episode's final observation).
pub fn relabel(episode: &Episode, t1: usize, t2: usize, goals: GoalSpace) -> Relabelled {
    assert!(t1 < t2 && t2 <= episode.len(), "relabel needs t1 < t2 <= len, got {t1}, {t2}, {}", episode.len());
    Relabelled { state: episode.obs[t1], action: episode.actions[t1], goal: goals.goal_of(episode.state(t2)), horizon: t2 - t1 }
}

/// Draws t1 uniformly from the episode's steps, then t2 uniformly from the states after it.
pub fn sample_relabelled(episode: &Episode, goals: GoalSpace, rng: &mut Rng) -> Relabelled {
    let t1 = rng.below(episode.len() as u64) as usize;
    let t2 = t1 + 1 + rng.below((episode.len() - t1) as u64) as usize;
    relabel(episode, t1, t2, goals)
}

/// Like [`sample_relabelled`], but with probability `final_share` the goal is the episode's final
/// state (t2 = len). The landing goal is always a final state (touching down ends the episode one
/// way or another), so these examples are the ones that teach where an episode *ends*.
pub fn sample_relabelled_mixed(episode: &Episode, goals: GoalSpace, final_share: f64, rng: &mut Rng) -> Relabelled {
    if final_share > 0.0 && rng.unit_f64() < final_share {
        let t1 = rng.below(episode.len() as u64) as usize;
        relabel(episode, t1, episode.len(), goals)
    } else {
        sample_relabelled(episode, goals, rng)
    }
}

/// The landing-goal success test (see the module docs). The outcome is reported separately
/// (`Stats::landed_share`), so a touchdown on the pad that ends in a hull contact still counts.
pub fn landed_on_pad(final_obs: &Obs, success_x: f32) -> bool {
    final_obs[0].abs() < success_x && final_obs[6] > 0.5 && final_obs[7] > 0.5
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GcslConfig {
    /// Env steps of the whole run.
    pub total_steps: u64,
    pub hidden: Vec<usize>,
    pub activation: Activation,
    pub learning_rate: f64,
    pub batch_size: usize,
    /// Gradient steps per env step collected (done after each episode).
    pub updates_per_step: f64,
    /// Episodes with uniformly random actions before the policy takes over (GCSL's exploration).
    pub random_episodes: usize,
    /// The most recent episodes kept for relabelling.
    pub buffer_episodes: usize,
    /// Share of relabelled examples whose goal is the episode's final state instead of a uniform
    /// later state (0 = the paper's uniform t2).
    pub final_goal_share: f64,
    pub goal_space: GoalSpace,
    /// Feed the time left to reach the goal to the policy. Default off (see the module docs).
    pub horizon_conditioning: bool,
    /// Time allowed for the landing goal when commanding it; the policy sees max(this - t, 1).
    pub command_horizon: usize,
    /// |x| below which a landing counts as on the pad.
    pub success_x: f64,
}

impl Default for GcslConfig {
    fn default() -> Self {
        Self {
            total_steps: 600_000,
            hidden: vec![128, 128],
            activation: Activation::Relu,
            learning_rate: 5e-4,
            batch_size: 256,
            updates_per_step: 0.1,
            random_episodes: 100,
            buffer_episodes: 2000,
            final_goal_share: 0.5,
            goal_space: GoalSpace::PositionAngleLegs,
            horizon_conditioning: false,
            command_horizon: 250,
            success_x: 0.2,
        }
    }
}

impl GcslConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check::non_zero(AGENT, "total_steps", self.total_steps)?;
        check::hidden(AGENT, "hidden", &self.hidden)?;
        check::positive(AGENT, "learning_rate", self.learning_rate)?;
        check::non_zero(AGENT, "batch_size", self.batch_size as u64)?;
        check::non_negative(AGENT, "updates_per_step", self.updates_per_step)?;
        check::non_zero(AGENT, "buffer_episodes", self.buffer_episodes as u64)?;
        check::in_range(AGENT, "final_goal_share", self.final_goal_share, 0.0, 1.0)?;
        check::non_zero(AGENT, "command_horizon", self.command_horizon as u64)?;
        check::in_range(AGENT, "success_x", self.success_x, 0.0, 1.0)?;
        Ok(())
    }
}

/// Landing-goal evaluation: env statistics and the share of episodes that reached the goal.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LandingStats {
    pub success_rate: f32,
    pub env: Stats,
}

pub struct Gcsl {
    config: GcslConfig,
    env_config: env::Config,
    policy: Mlp,
    optimizer: Adam,
    env: LunarLander,
    buffer: std::collections::VecDeque<Episode>,
    rng: Rng,
    act_rng: Rng,
    env_steps: u64,
    updates: u64,
    episodes_done: u64,
    /// Step index inside the episode `act` is being called for (see [`Agent::act`]).
    act_clock: usize,
}

impl Gcsl {
    pub fn new(config: GcslConfig, env_config: env::Config, seed: u64) -> Result<Self, AgentError> {
        config.validate()?;
        if env_config.continuous {
            return Err(AgentError::Unsupported("GCSL here is written for the discrete lander".into()));
        }
        let mut rng = Rng::new(seed);
        let mut init_rng = rng.split();
        let act_rng = rng.split();
        let mut sizes = vec![OBS_DIM + config.goal_space.dim() + config.horizon_conditioning as usize];
        sizes.extend(&config.hidden);
        sizes.push(N_DISCRETE_ACTIONS);
        let policy = Mlp::new("policy", &sizes, config.activation, 0.01, &mut init_rng)?;
        let optimizer = Adam::new(policy.params().clone(), AdamConfig { lr: config.learning_rate, ..AdamConfig::default() });
        let env = LunarLander::new(env_config.clone())?;
        Ok(Self {
            config,
            env_config,
            policy,
            optimizer,
            env,
            buffer: Default::default(),
            rng,
            act_rng,
            env_steps: 0,
            updates: 0,
            episodes_done: 0,
            act_clock: 0,
        })
    }

    pub fn config(&self) -> &GcslConfig {
        &self.config
    }

    /// The policy's input row for (state, goal, horizon).
    fn input(&self, obs: &Obs, goal: &[f32], horizon: usize, row: &mut Vec<f32>) {
        row.extend_from_slice(obs);
        row.extend_from_slice(goal);
        if self.config.horizon_conditioning {
            row.push(horizon as f32 / self.env_config.max_episode_steps as f32);
        }
    }

    fn logits(&self, obs: &Obs, goal: &[f32], horizon: usize) -> Result<Vec<f32>, AgentError> {
        let mut row = Vec::with_capacity(self.policy.input_dim());
        self.input(obs, goal, horizon, &mut row);
        Ok(self.policy.forward_rows(&row)?.remove(0))
    }

    /// Time left when commanding the landing goal at step `t`.
    fn command_horizon_at(&self, t: usize) -> usize {
        self.config.command_horizon.saturating_sub(t).max(1)
    }

    /// One exploration episode, as in the paper: uniform random actions first, then actions
    /// sampled from the policy commanded to land.
    fn explore_episode(&mut self) -> Result<Episode, AgentError> {
        let seed = self.rng.next_u64();
        let goal = self.config.goal_space.landing_goal();
        let random = self.episodes_done < self.config.random_episodes as u64;
        let mut recorder = EpisodeRecorder::new(Source::Agent(AGENT.into()), seed, self.env.reset(seed));
        let mut obs = self.env.obs();
        while !recorder.is_done() {
            let action = if random {
                random_action(&mut self.rng, false)
            } else {
                let logits = self.logits(&obs, &goal, self.command_horizon_at(recorder.len()))?;
                Action::Discrete(categorical::sample(&categorical::probs(&logits), &mut self.rng) as u8)
            };
            let step = self.env.step(action);
            recorder.record(action, &step).map_err(|e| AgentError::Unsupported(e.to_string()))?;
            obs = step.obs;
        }
        self.episodes_done += 1;
        recorder.finish().map_err(|e| AgentError::Unsupported(e.to_string()))
    }

    /// One cross-entropy step on a batch of relabelled examples from the buffer.
    fn gradient_step(&mut self) -> Result<f32, AgentError> {
        let mut rows = Vec::with_capacity(self.config.batch_size * self.policy.input_dim());
        let mut actions = Vec::with_capacity(self.config.batch_size);
        for _ in 0..self.config.batch_size {
            let e = self.rng.below(self.buffer.len() as u64) as usize;
            let example =
                sample_relabelled_mixed(&self.buffer[e], self.config.goal_space, self.config.final_goal_share, &mut self.rng);
            self.input(&example.state, &example.goal, example.horizon, &mut rows);
            actions.push(match example.action {
                Action::Discrete(a) => a as u32,
                Action::Continuous(_) => unreachable!("GCSL only records discrete episodes"),
            });
        }
        let x = Tensor::from_vec(rows, (actions.len(), self.policy.input_dim()), &DEVICE)?;
        let y = Tensor::from_vec(actions, self.config.batch_size, &DEVICE)?;
        let loss = candle_nn::loss::cross_entropy(&self.policy.forward(&x)?, &y)?;
        let value = loss.to_scalar::<f32>()?;
        self.optimizer.backward_step(&loss)?;
        self.updates += 1;
        Ok(value)
    }

    /// Greedy episodes commanded to land, one per seed.
    pub fn evaluate_landing(&self, seeds: &[u64]) -> Result<LandingStats, AgentError> {
        let goal = self.config.goal_space.landing_goal();
        let mut env = LunarLander::new(self.env_config.clone())?;
        let mut episodes = Vec::with_capacity(seeds.len());
        let mut successes = 0usize;
        for &seed in seeds {
            let mut obs = env.reset(seed);
            let (mut ret, mut t) = (0.0f64, 0usize);
            loop {
                let logits = self.logits(&obs, &goal, self.command_horizon_at(t))?;
                let step = env.step(Action::Discrete(categorical::argmax(&logits) as u8));
                ret += step.reward as f64;
                t += 1;
                obs = step.obs;
                if step.terminated || step.truncated {
                    successes += landed_on_pad(&obs, self.config.success_x as f32) as usize;
                    episodes.push((ret as f32, t as u32, step.outcome));
                    break;
                }
            }
        }
        Ok(LandingStats { success_rate: successes as f32 / seeds.len().max(1) as f32, env: Stats::from_episodes(&episodes) })
    }

    fn finished(&self) -> bool {
        self.env_steps >= self.config.total_steps
    }
}

impl Agent for Gcsl {
    fn kind(&self) -> AgentKind {
        AgentKind::Gcsl
    }

    fn name(&self) -> &'static str {
        AGENT
    }

    fn config_json(&self) -> String {
        serde_json::to_string(&self.config).expect("config serialises")
    }

    fn env_config(&self) -> &env::Config {
        &self.env_config
    }

    /// `budget` counts env steps, rounded up to whole episodes.
    fn train_for(&mut self, budget: u64) -> Result<Progress, AgentError> {
        let mut episodes = Vec::new();
        let mut metrics = Metrics::default();
        let start = self.env_steps;
        while !self.finished() && (self.env_steps == start || self.env_steps - start < budget) {
            let episode = self.explore_episode()?;
            self.env_steps += episode.len() as u64;
            episodes.push(EpisodeSummary {
                ret: episode.ret(),
                len: episode.len() as u32,
                outcome: episode.outcome.unwrap_or(Outcome::TimeLimit),
                at_env_step: self.env_steps,
            });
            metrics.add(
                "landing_success",
                landed_on_pad(&episode.final_obs, self.config.success_x as f32) as u8 as f32,
            );
            let n_updates = (episode.len() as f64 * self.config.updates_per_step).round() as usize;
            if self.buffer.len() == self.config.buffer_episodes {
                self.buffer.pop_front();
            }
            self.buffer.push_back(episode);
            for _ in 0..n_updates {
                let loss = self.gradient_step()?;
                metrics.add("loss", loss);
            }
        }
        Ok(Progress { episodes, metrics: metrics.means(), ..self.progress() })
    }

    fn progress(&self) -> Progress {
        Progress {
            done: self.env_steps,
            total: self.config.total_steps,
            unit: WorkUnit::EnvSteps,
            env_steps: self.env_steps,
            updates: self.updates,
            learning_rate: self.config.learning_rate,
            finished: self.finished(),
            ..Progress::default()
        }
    }

    /// Commands the landing goal. Without horizon conditioning (the default) the input has no
    /// clock, so this is exactly [`Gcsl::evaluate_landing`]'s policy. With it, `act` is not told
    /// where episodes start, so the time left comes from a clock advanced by every call and
    /// wrapped at `command_horizon`; `evaluate_landing` uses the exact episode time instead.
    fn act(&mut self, obs: &Obs, greedy: bool) -> Result<Action, AgentError> {
        let goal = self.config.goal_space.landing_goal();
        let logits = self.logits(obs, &goal, self.command_horizon_at(self.act_clock))?;
        self.act_clock = (self.act_clock + 1) % self.config.command_horizon;
        let a = if greedy {
            categorical::argmax(&logits)
        } else {
            categorical::sample(&categorical::probs(&logits), &mut self.act_rng)
        };
        Ok(Action::Discrete(a as u8))
    }

    /// Greedy: commanded to land with the exact time left in each episode, the landing success
    /// reported as `goal_success`.
    fn evaluate(&mut self, seeds: &[u64], greedy: bool) -> Result<Stats, AgentError> {
        if !greedy {
            let config = self.env_config.clone();
            return crate::eval::evaluate(&mut |obs: &Obs| self.act(obs, false), &config, seeds);
        }
        let landing = self.evaluate_landing(seeds)?;
        Ok(Stats { goal_success: Some(landing.success_rate), ..landing.env })
    }

    fn policy_view(&self, obs: &Obs) -> Result<PolicyView, AgentError> {
        let goal = self.config.goal_space.landing_goal();
        let logits = self.logits(obs, &goal, self.config.command_horizon)?;
        Ok(PolicyView {
            action: Action::Discrete(categorical::argmax(&logits) as u8),
            q_values: None,
            action_probs: Some(categorical::probs(&logits)),
            action_mean: None,
            action_std: None,
            value: None,
        })
    }

    fn weights(&self) -> &crate::nn::ParamSet {
        self.policy.params()
    }

    /// State tensors: `state.adam.policy.{m,v}.*` and the relabelling buffer `state.buffer.*`;
    /// JSON: `buffer`, `rng`, `act_rng`, `counters` (env steps, updates, episodes, act clock).
    /// Training stops between episodes, so no episode is in flight.
    fn save_state(&self) -> Result<Vec<u8>, AgentError> {
        let mut w = StateWriter::new();
        w.adam("policy", &self.optimizer, self.policy.params());
        w.episodes("buffer", &self.buffer, &Source::Agent(AGENT.into()));
        w.value("rng", &self.rng);
        w.value("act_rng", &self.act_rng);
        w.value("counters", &[self.env_steps, self.updates, self.episodes_done, self.act_clock as u64]);
        w.write(self, self.policy.params())
    }

    fn restore_state(&mut self, bytes: &[u8]) -> Result<(), AgentError> {
        let r = StateReader::new(bytes, self)?;
        r.weights(self.policy.params())?;
        r.adam("policy", &mut self.optimizer, self.policy.params())?;
        let source = Source::Agent(AGENT.into());
        self.buffer = r.episodes("buffer", &source, false, self.config.buffer_episodes)?.into();
        self.rng = r.value("rng")?;
        self.act_rng = r.value("act_rng")?;
        let [env_steps, updates, episodes, clock]: [u64; 4] = r.value("counters")?;
        (self.env_steps, self.updates, self.episodes_done) = (env_steps, updates, episodes);
        self.act_clock = (clock as usize) % self.config.command_horizon;
        Ok(())
    }
}
