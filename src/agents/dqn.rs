//! Deep Q-Network (Mnih et al. 2015) with Double DQN (van Hasselt et al. 2016) as a flag.
//!
//! ```text
//! for every env step t:
//!     eps = linear schedule from eps_initial to eps_final over exploration_fraction * total_steps
//!     a   = random action with probability eps, else argmax_a Q(s, a)
//!     store (s, a, r, s', terminated) in the replay buffer          (a time limit is not terminal)
//!     every train_freq steps: gradient_steps times:
//!         sample a batch; y = r + gamma * (1 - terminated) * Q_target(s', a*)
//!             a* = argmax_a Q_target(s', a)   (DQN)
//!             a* = argmax_a Q(s', a)          (Double DQN: the online net chooses, the target evaluates)
//!         minimise Huber(Q(s, a) - y), clip the gradient norm, Adam step
//!     every target_update_interval steps: Q_target <- tau * Q + (1 - tau) * Q_target
//! ```
//!
//! Defaults are rl-zoo's tuned LunarLander-v3 DQN. Tensor names: `q.{i}.weight`, `q.{i}.bias` (the
//! online network; the target network is not saved, it is a copy on load).

use candle_core::{D, Tensor};
use serde::{Deserialize, Serialize};

use super::{
    Agent, AgentError, Identity, ConfigError, EpisodeSummary, Metrics, PolicyView, Progress, check,
    flatten_obs,
};
use crate::env::{self, Action, N_DISCRETE_ACTIONS, OBS_DIM, Obs, VecEnv};
use super::state::{StateReader, StateWriter};
use crate::nn::optim::{Adam, AdamConfig};
use crate::nn::{Activation, DEVICE, Mlp, NnError, categorical};
use crate::rng::Rng;

const AGENT: &str = "dqn";

/// The replay buffer is allocated whole when the agent is built, at 76 bytes per transition:
/// 2M transitions are 150 MB, twice SB3's default capacity.
pub const MAX_BUFFER_SIZE: usize = 2_000_000;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DqnConfig {
    /// Env steps of the whole run. rl-zoo: 100k.
    pub total_steps: u64,
    /// Adam step size. rl-zoo: 6.3e-4.
    pub learning_rate: f64,
    /// Anneal the step size linearly from `learning_rate` to 0 over `total_steps` (SB3's `lin_`
    /// schedule). rl-zoo: off (constant).
    pub anneal_lr: bool,
    /// Transitions per gradient step. rl-zoo: 128.
    pub batch_size: usize,
    /// Replay buffer capacity; the oldest transitions are overwritten. rl-zoo: 50k.
    pub buffer_size: usize,
    /// Env steps before the first gradient step (actions are uniform random until then). rl-zoo: 0.
    pub learning_starts: u64,
    /// Discount. rl-zoo: 0.99.
    pub gamma: f64,
    /// Env steps between target-network updates. rl-zoo: 250.
    pub target_update_interval: u64,
    /// Target update weight: 1 = hard copy, < 1 = Polyak averaging. SB3 default: 1.
    pub tau: f64,
    /// Env steps between training phases. rl-zoo: 4.
    pub train_freq: u64,
    /// Gradient steps per training phase; -1 = as many as env steps since the last phase
    /// (`train_freq`). rl-zoo: -1.
    pub gradient_steps: i64,
    /// Share of `total_steps` over which epsilon decays linearly. rl-zoo: 0.12.
    pub exploration_fraction: f64,
    /// SB3 default: 1.0.
    pub exploration_initial_eps: f64,
    /// rl-zoo: 0.1.
    pub exploration_final_eps: f64,
    /// Hidden layer sizes. rl-zoo: [256, 256].
    pub hidden: Vec<usize>,
    /// SB3 default: ReLU.
    pub activation: Activation,
    /// Global gradient-norm clip. SB3 default: 10.
    pub max_grad_norm: f64,
    /// Double DQN target (the online net selects the next action). Off by default (rl-zoo runs
    /// plain DQN); the agent name `ddqn` turns it on.
    pub double_q: bool,
}

impl Default for DqnConfig {
    fn default() -> Self {
        Self {
            total_steps: 100_000,
            learning_rate: 6.3e-4,
            anneal_lr: false,
            batch_size: 128,
            buffer_size: 50_000,
            learning_starts: 0,
            gamma: 0.99,
            target_update_interval: 250,
            tau: 1.0,
            train_freq: 4,
            gradient_steps: -1,
            exploration_fraction: 0.12,
            exploration_initial_eps: 1.0,
            exploration_final_eps: 0.1,
            hidden: vec![256, 256],
            activation: Activation::Relu,
            max_grad_norm: 10.0,
            double_q: false,
        }
    }
}

impl DqnConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check::non_zero(AGENT, "total_steps", self.total_steps)?;
        check::positive(AGENT, "learning_rate", self.learning_rate)?;
        check::non_zero(AGENT, "batch_size", self.batch_size as u64)?;
        check::non_zero(AGENT, "buffer_size", self.buffer_size as u64)?;
        check::at_most(AGENT, "buffer_size", self.buffer_size as u64, MAX_BUFFER_SIZE as u64)?;
        check::that(AGENT, "batch_size", self.batch_size <= self.buffer_size, || {
            format!("a batch of {} cannot be drawn from a buffer of {}", self.batch_size, self.buffer_size)
        })?;
        check::in_range(AGENT, "gamma", self.gamma, 0.0, 1.0)?;
        check::non_zero(AGENT, "target_update_interval", self.target_update_interval)?;
        check::that(AGENT, "tau", self.tau.is_finite() && self.tau > 0.0 && self.tau <= 1.0, || {
            format!("must be in (0, 1], got {}", self.tau)
        })?;
        check::non_zero(AGENT, "train_freq", self.train_freq)?;
        check::that(AGENT, "gradient_steps", self.gradient_steps == -1 || self.gradient_steps > 0, || {
            format!("must be -1 (as many as env steps) or at least 1, got {}", self.gradient_steps)
        })?;
        check::in_range(AGENT, "exploration_fraction", self.exploration_fraction, 0.0, 1.0)?;
        check::in_range(AGENT, "exploration_initial_eps", self.exploration_initial_eps, 0.0, 1.0)?;
        check::in_range(AGENT, "exploration_final_eps", self.exploration_final_eps, 0.0, 1.0)?;
        check::hidden(AGENT, "hidden", &self.hidden)?;
        check::positive(AGENT, "max_grad_norm", self.max_grad_norm)?;
        Ok(())
    }

    fn gradient_steps_per_phase(&self) -> u64 {
        if self.gradient_steps < 0 { self.train_freq } else { self.gradient_steps as u64 }
    }
}

/// The Double DQN of the update-time benchmark (native and wasm time the same thing): batch 64,
/// 64x64 ReLU net, everything else at the defaults.
pub fn update_bench_config() -> DqnConfig {
    DqnConfig { hidden: vec![64, 64], batch_size: 64, double_q: true, ..DqnConfig::default() }
}

/// A DQN ready for timing gradient steps (`lunar update-time` and the wasm `UpdateBench` time the
/// same thing): its buffer filled with 2,000 uniform-random transitions, learning not yet started.
pub fn update_bench_agent(config: DqnConfig) -> Result<Dqn, AgentError> {
    let config = DqnConfig { learning_starts: 2_000, total_steps: 1_000_000, ..config };
    let mut dqn = Dqn::new(config, env::Config::default(), 0)?;
    dqn.train_for(2_000)?;
    Ok(dqn)
}

/// Epsilon after `step` env steps: linear from `initial` to `final_eps` over the first
/// `fraction * total` steps, constant afterwards (SB3's `get_linear_fn`).
pub fn linear_epsilon(step: u64, total: u64, fraction: f64, initial: f64, final_eps: f64) -> f64 {
    let horizon = fraction * total as f64;
    let progress = if horizon <= 0.0 { 1.0 } else { (step as f64 / horizon).min(1.0) };
    initial + progress * (final_eps - initial)
}

// ---------------------------------------------------------------------------------------------
// Replay buffer

/// A ring buffer of transitions with a fixed capacity; once full, each push overwrites the oldest.
#[derive(Clone, Debug)]
pub struct ReplayBuffer {
    capacity: usize,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    actions: Vec<u32>,
    rewards: Vec<f32>,
    terminated: Vec<f32>,
    /// Where the next push writes.
    cursor: usize,
    len: usize,
}

/// A sampled batch, as rows ready for tensors.
#[derive(Clone, Debug, PartialEq)]
pub struct Batch {
    pub obs: Vec<f32>,
    pub next_obs: Vec<f32>,
    pub actions: Vec<u32>,
    pub rewards: Vec<f32>,
    pub terminated: Vec<f32>,
}

impl ReplayBuffer {
    pub fn new(capacity: usize) -> Self {
        Self {
            capacity,
            obs: vec![0.0; capacity * OBS_DIM],
            next_obs: vec![0.0; capacity * OBS_DIM],
            actions: vec![0; capacity],
            rewards: vec![0.0; capacity],
            terminated: vec![0.0; capacity],
            cursor: 0,
            len: 0,
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    pub fn push(&mut self, obs: &Obs, action: u32, reward: f32, next_obs: &Obs, terminated: bool) {
        let i = self.cursor;
        self.obs[i * OBS_DIM..(i + 1) * OBS_DIM].copy_from_slice(obs);
        self.next_obs[i * OBS_DIM..(i + 1) * OBS_DIM].copy_from_slice(next_obs);
        self.actions[i] = action;
        self.rewards[i] = reward;
        self.terminated[i] = if terminated { 1.0 } else { 0.0 };
        self.cursor = (self.cursor + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    /// The stored transition at slot `i` (0..len), as (obs, action, reward, next_obs, terminated).
    pub fn get(&self, i: usize) -> Option<(Obs, u32, f32, Obs, bool)> {
        if i >= self.len {
            return None;
        }
        let mut obs = [0.0; OBS_DIM];
        let mut next = [0.0; OBS_DIM];
        obs.copy_from_slice(&self.obs[i * OBS_DIM..(i + 1) * OBS_DIM]);
        next.copy_from_slice(&self.next_obs[i * OBS_DIM..(i + 1) * OBS_DIM]);
        Some((obs, self.actions[i], self.rewards[i], next, self.terminated[i] > 0.5))
    }

    fn save(&self, w: &mut StateWriter) {
        let n = self.len;
        w.floats("replay.obs", &[n, OBS_DIM], &self.obs[..n * OBS_DIM]);
        w.floats("replay.next_obs", &[n, OBS_DIM], &self.next_obs[..n * OBS_DIM]);
        w.floats("replay.rewards", &[n], &self.rewards[..n]);
        w.floats("replay.terminated", &[n], &self.terminated[..n]);
        w.ints("replay.actions", &self.actions[..n].iter().map(|&a| i64::from(a)).collect::<Vec<_>>());
        w.value("replay", &[self.cursor, self.len]);
    }

    /// The slots saved by `save`, into a buffer of the configured capacity.
    fn restore(&mut self, r: &StateReader) -> Result<(), AgentError> {
        let [cursor, len]: [usize; 2] = r.value("replay")?;
        let consistent = len <= self.capacity && cursor < self.capacity && (len == self.capacity || cursor == len);
        if !consistent {
            return Err(AgentError::Unsupported(format!(
                "the saved replay buffer (cursor {cursor}, {len} transitions) does not fit a capacity of {}",
                self.capacity
            )));
        }
        let obs = r.floats("replay.obs", &[len, OBS_DIM])?;
        let next_obs = r.floats("replay.next_obs", &[len, OBS_DIM])?;
        let rewards = r.floats("replay.rewards", &[len])?;
        let terminated = r.floats("replay.terminated", &[len])?;
        let actions = r.ints("replay.actions", len)?;
        if let Some(bad) = actions.iter().find(|&&a| !(0..N_DISCRETE_ACTIONS as i64).contains(&a)) {
            return Err(AgentError::Unsupported(format!("the saved replay buffer holds action {bad}")));
        }
        self.obs[..len * OBS_DIM].copy_from_slice(&obs);
        self.next_obs[..len * OBS_DIM].copy_from_slice(&next_obs);
        self.rewards[..len].copy_from_slice(&rewards);
        self.terminated[..len].copy_from_slice(&terminated);
        for (slot, a) in self.actions.iter_mut().zip(actions) {
            *slot = a as u32;
        }
        self.cursor = cursor;
        self.len = len;
        Ok(())
    }

    /// `batch_size` transitions drawn uniformly with replacement (as SB3 does).
    pub fn sample(&self, batch_size: usize, rng: &mut Rng) -> Batch {
        let mut batch = Batch {
            obs: Vec::with_capacity(batch_size * OBS_DIM),
            next_obs: Vec::with_capacity(batch_size * OBS_DIM),
            actions: Vec::with_capacity(batch_size),
            rewards: Vec::with_capacity(batch_size),
            terminated: Vec::with_capacity(batch_size),
        };
        for _ in 0..batch_size {
            let i = rng.below(self.len as u64) as usize;
            batch.obs.extend_from_slice(&self.obs[i * OBS_DIM..(i + 1) * OBS_DIM]);
            batch.next_obs.extend_from_slice(&self.next_obs[i * OBS_DIM..(i + 1) * OBS_DIM]);
            batch.actions.push(self.actions[i]);
            batch.rewards.push(self.rewards[i]);
            batch.terminated.push(self.terminated[i]);
        }
        batch
    }
}

// ---------------------------------------------------------------------------------------------
// TD target

/// y = r + gamma * (1 - terminated) * Q_target(s', a*), a* chosen by the online network's
/// `q_online_next` (Double DQN) or by the target network itself (DQN). All `[batch, actions]`
/// except `rewards`, `terminated` `[batch]`.
pub fn td_target(
    q_online_next: &Tensor,
    q_target_next: &Tensor,
    rewards: &Tensor,
    terminated: &Tensor,
    gamma: f64,
    double_q: bool,
) -> candle_core::Result<Tensor> {
    let next_value = if double_q {
        let best = q_online_next.argmax_keepdim(D::Minus1)?;
        q_target_next.gather(&best, 1)?.squeeze(1)?
    } else {
        q_target_next.max(D::Minus1)?
    };
    let not_done = terminated.affine(-1.0, 1.0)?;
    rewards + (next_value * not_done)?.affine(gamma, 0.0)?
}

/// Huber loss with delta = 1 (PyTorch's `smooth_l1_loss`), mean over the batch:
/// 0.5 d^2 where |d| <= 1, |d| - 0.5 elsewhere; written as 0.5 m^2 + (|d| - m) with m = min(|d|, 1).
pub fn huber(pred: &Tensor, target: &Tensor) -> candle_core::Result<Tensor> {
    let abs = (pred - target)?.abs()?;
    let quad = abs.clamp(0.0f32, 1.0f32)?;
    ((quad.sqr()? * 0.5)? + (abs - &quad)?)?.mean_all()
}

// ---------------------------------------------------------------------------------------------
// The agent

pub struct Dqn {
    config: DqnConfig,
    env_config: env::Config,
    q: Mlp,
    target: Mlp,
    optimizer: Adam,
    buffer: ReplayBuffer,
    envs: VecEnv,
    rng: Rng,
    act_rng: Rng,
    env_steps: u64,
    updates: u64,
    diverged: super::DivergenceGuard,
}

impl Dqn {
    pub fn new(config: DqnConfig, env_config: env::Config, seed: u64) -> Result<Self, AgentError> {
        config.validate()?;
        if env_config.continuous {
            return Err(AgentError::Unsupported(
                "DQN needs discrete actions; use the discrete lander (continuous = false) or PPO".into(),
            ));
        }
        let mut rng = Rng::new(seed);
        let mut init_rng = rng.split();
        let act_rng = rng.split();
        let env_seed = rng.next_u64();
        let mut sizes = vec![OBS_DIM];
        sizes.extend(&config.hidden);
        sizes.push(N_DISCRETE_ACTIONS);
        let q = Mlp::new("q", &sizes, config.activation, 1.0, &mut init_rng)?;
        let target = Mlp::new("q", &sizes, config.activation, 1.0, &mut init_rng)?;
        target.params().update_from(q.params(), 1.0)?;
        let optimizer = Adam::new(
            q.params().clone(),
            AdamConfig { lr: config.learning_rate, max_grad_norm: Some(config.max_grad_norm), ..AdamConfig::default() },
        );
        let envs = VecEnv::new(env_config.clone(), 1, env_seed)?;
        let buffer = ReplayBuffer::new(config.buffer_size);
        Ok(Self {
            config,
            env_config,
            q,
            target,
            optimizer,
            buffer,
            envs,
            rng,
            act_rng,
            env_steps: 0,
            updates: 0,
            diverged: super::DivergenceGuard::default(),
        })
    }

    pub fn config(&self) -> &DqnConfig {
        &self.config
    }

    /// The step size for the next gradient step.
    pub fn learning_rate_now(&self) -> f64 {
        let c = &self.config;
        super::learning_rate_at(c.learning_rate, c.anneal_lr, self.env_steps, c.total_steps)
    }

    pub fn epsilon(&self) -> f64 {
        let c = &self.config;
        linear_epsilon(self.env_steps, c.total_steps, c.exploration_fraction, c.exploration_initial_eps, c.exploration_final_eps)
    }

    pub fn buffer(&self) -> &ReplayBuffer {
        &self.buffer
    }

    fn q_values(&self, obs: &Obs) -> Result<Vec<f32>, AgentError> {
        Ok(self.q.forward_rows(obs)?.remove(0))
    }

    /// One gradient step on a batch sampled from the replay buffer (which must hold at least one
    /// transition); returns (loss, mean Q(s, a), grad norm). `train_for` calls it on its schedule;
    /// it is public for the update-time benchmark.
    pub fn gradient_step(&mut self) -> Result<(f32, f32, f32), AgentError> {
        if self.buffer.is_empty() {
            return Err(AgentError::Unsupported("a DQN gradient step needs a non-empty replay buffer".into()));
        }
        let b = self.config.batch_size;
        let batch = self.buffer.sample(b, &mut self.rng);
        let obs = Tensor::from_vec(batch.obs, (b, OBS_DIM), &DEVICE)?;
        let next_obs = Tensor::from_vec(batch.next_obs, (b, OBS_DIM), &DEVICE)?;
        let actions = Tensor::from_vec(batch.actions, (b, 1), &DEVICE)?;
        let rewards = Tensor::from_vec(batch.rewards, b, &DEVICE)?;
        let terminated = Tensor::from_vec(batch.terminated, b, &DEVICE)?;

        let q_target_next = self.target.forward(&next_obs)?.detach();
        let q_online_next = if self.config.double_q { self.q.forward(&next_obs)?.detach() } else { q_target_next.clone() };
        let y = td_target(&q_online_next, &q_target_next, &rewards, &terminated, self.config.gamma, self.config.double_q)?.detach();

        let q_taken = self.q.forward(&obs)?.gather(&actions, 1)?.squeeze(1)?;
        let loss = huber(&q_taken, &y)?;
        self.optimizer.set_lr(self.learning_rate_now());
        let step = match self.optimizer.backward_step(&loss) {
            Ok(step) => step,
            Err(e) => return Err(self.diverge(e)),
        };
        self.updates += 1;
        Ok((loss.to_scalar::<f32>()?, q_taken.mean_all()?.to_scalar::<f32>()?, step.grad_norm))
    }

    fn diverge(&mut self, e: NnError) -> AgentError {
        self.diverged.network_error(self.updates + 1, e)
    }

    fn finished(&self) -> bool {
        self.env_steps >= self.config.total_steps
    }
}

impl Agent for Dqn {
    fn identity(&self) -> Identity<'_> {
        Identity { name: if self.config.double_q { "ddqn" } else { "dqn" }, config: &self.config, env: &self.env_config }
    }

    fn train_for(&mut self, budget: u64) -> Result<Progress, AgentError> {
        self.diverged.check()?;
        let mut episodes = Vec::new();
        let mut metrics = Metrics::default();
        let end = (self.env_steps + budget.max(1)).min(self.config.total_steps);
        while self.env_steps < end {
            // Act: epsilon-greedy (uniform random before learning starts).
            let obs = self.envs.obs()[0];
            let epsilon = if self.env_steps < self.config.learning_starts { 1.0 } else { self.epsilon() };
            let action = if (self.rng.uniform_f64(0.0, 1.0)) < epsilon {
                self.rng.below(N_DISCRETE_ACTIONS as u64) as u32
            } else {
                categorical::argmax(&self.q_values(&obs)?) as u32
            };
            let out = self.envs.step(&[Action::Discrete(action as u8)]).remove(0);
            self.env_steps += 1;
            // The terminal observation (not the reset one) is the next state; a time limit is
            // bootstrapped like any other step because it is not a true end of the task.
            self.buffer.push(&obs, action, out.step.reward, &out.step.obs, out.step.terminated);
            if let Some(end) = out.episode {
                episodes.push(EpisodeSummary { ret: end.ret, len: end.len, outcome: end.outcome, at_env_step: self.env_steps });
            }

            if self.env_steps % self.config.train_freq == 0 && self.env_steps > self.config.learning_starts {
                for _ in 0..self.config.gradient_steps_per_phase() {
                    let (loss, q_mean, grad_norm) = self.gradient_step()?;
                    metrics.add("loss", loss);
                    metrics.add("q_mean", q_mean);
                    metrics.add("grad_norm", grad_norm);
                }
            }
            if self.env_steps % self.config.target_update_interval == 0 {
                self.target.params().update_from(self.q.params(), self.config.tau)?;
            }
        }
        Ok(Progress { episodes, metrics: metrics.means(), ..self.progress() })
    }

    fn progress(&self) -> Progress {
        Progress {
            epsilon: Some(self.epsilon() as f32),
            learning_rate: self.learning_rate_now(),
            finished: self.finished(),
            ..Progress::of_env_steps(self.env_steps, self.config.total_steps, self.updates)
        }
    }

    fn act(&mut self, obs: &Obs, greedy: bool) -> Result<Action, AgentError> {
        if !greedy && (self.act_rng.uniform_f64(0.0, 1.0)) < self.epsilon() {
            return Ok(Action::Discrete(self.act_rng.below(N_DISCRETE_ACTIONS as u64) as u8));
        }
        Ok(Action::Discrete(categorical::argmax(&self.q_values(obs)?) as u8))
    }

    fn policy_view(&self, obs: &Obs) -> Result<PolicyView, AgentError> {
        let q = self.q_values(obs)?;
        let best = categorical::argmax(&q);
        Ok(PolicyView {
            action: Action::Discrete(best as u8),
            value: Some(q[best]),
            q_values: Some(q),
            action_probs: None,
            action_mean: None,
            action_std: None,
        })
    }

    fn weights(&self) -> &crate::nn::ParamSet {
        self.q.params()
    }

    fn loaded(&mut self) -> Result<(), AgentError> {
        self.target.params().update_from(self.q.params(), 1.0)?;
        Ok(())
    }

    /// State tensors: `state.target.q.*`, `state.adam.q.{m,v}.q.*`, and the replay buffer's
    /// filled slots `state.replay.{obs,next_obs,rewards,terminated}` (f32) and
    /// `state.replay.actions` (i64); JSON: `replay` (cursor, len), `rng`, `act_rng`, `counters`,
    /// `diverged`, `envs`.
    fn save_state(&self) -> Result<Vec<u8>, AgentError> {
        let mut w = StateWriter::new();
        w.params("target", self.target.params())?;
        w.adam("q", &self.optimizer, self.q.params());
        self.buffer.save(&mut w);
        w.value("rng", &self.rng);
        w.value("act_rng", &self.act_rng);
        w.value("counters", &[self.env_steps, self.updates]);
        w.value("diverged", &self.diverged);
        w.envs("envs", &self.envs);
        w.write(self, self.q.params())
    }

    fn restore_state(&mut self, bytes: &[u8]) -> Result<(), AgentError> {
        let r = StateReader::new(bytes, self)?;
        r.weights(self.q.params())?;
        r.params("target", self.target.params())?;
        r.adam("q", &mut self.optimizer, self.q.params())?;
        self.buffer.restore(&r)?;
        self.rng = r.value("rng")?;
        self.act_rng = r.value("act_rng")?;
        [self.env_steps, self.updates] = r.value("counters")?;
        self.diverged = r.value("diverged")?;
        self.envs = r.envs("envs", &self.env_config)?;
        Ok(())
    }
}

/// Q-values of a batch of observations (for tests and tools).
pub fn q_values_batch(agent: &Dqn, obs: &[Obs]) -> Result<Vec<Vec<f32>>, AgentError> {
    Ok(agent.q.forward_rows(&flatten_obs(obs))?)
}
