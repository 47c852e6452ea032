//! Deep Q-Network (Mnih et al. 2015) with Double DQN (van Hasselt et al. 2016) as a flag.
//!
//! ```text
//! for every env step t:
//!     eps = linear schedule from eps_initial to eps_final over exploration_fraction * total_steps
//!     a   = random action with probability eps, else argmax_a Q(s, a)
//!     store (s, a, r, s', terminated) in the replay buffer          (a time limit is not terminal)
//!         n-step (n_step = n > 1): store (s_t, a_t, R, s_{t+m}, terminated) once it is known, with
//!         R = r_t + gamma r_{t+1} + ... + gamma^{m-1} r_{t+m-1}, m = n or fewer where the episode ends
//!     every train_freq steps: gradient_steps times:
//!         sample a batch (uniformly, or prioritized: P(i) = p_i^alpha / sum_k p_k^alpha)
//!         y = R + gamma^m * (1 - terminated) * Q_target(s', a*)       (m = 1 without n-step)
//!             a* = argmax_a Q_target(s', a)   (DQN)
//!             a* = argmax_a Q(s', a)          (Double DQN: the online net chooses, the target evaluates)
//!         minimise Huber(Q(s, a) - y) (prioritized: weighted by w_i = (N P(i))^-beta / max_j w_j),
//!         clip the gradient norm, Adam step
//!         prioritized: p_i <- |y_i - Q(s_i, a_i)| + per_eps for the sampled i
//!     every target_update_interval steps: Q_target <- tau * Q + (1 - tau) * Q_target
//! ```
//!
//! n-step returns: Sutton 1988, as used in Rainbow (Hessel et al. 2018). Prioritized replay:
//! Schaul et al. 2016, the proportional variant with a sum tree (`super::sum_tree`), stratified
//! sampling and beta annealed linearly from `per_beta0` to 1 over the run; a new transition gets
//! the largest priority seen so far. Both are off by default (n_step = 1, prioritized = false),
//! which is exactly the one-step uniform-replay DQN above.
//!
//! Defaults are rl-zoo's tuned LunarLander-v3 DQN. Tensor names: `q.{i}.weight`, `q.{i}.bias` (the
//! online network; the target network is not saved, it is a copy on load).

use std::collections::VecDeque;

use candle_core::{D, Tensor};
use serde::{Deserialize, Serialize};

use super::{
    Agent, AgentError, Identity, ConfigError, DivergenceGuard, EpisodeSummary, Metrics, PolicyView, Progress, check,
    flatten_obs,
};
use crate::env::{self, Action, N_DISCRETE_ACTIONS, OBS_DIM, Obs, VecEnv};
use super::hyperparams::hyperparameters;
use super::state::{Counters, StateReader, StateWriter};
use super::sum_tree::SumTree;
use crate::nn::optim::{Adam, AdamConfig};
use crate::nn::{Activation, DEVICE, Mlp, NnError, categorical};
use crate::rng::Rng;

const AGENT: &str = "dqn";

/// The replay buffer is allocated whole when the agent is built, at 80 bytes per transition (and 16
/// more for prioritized replay's sum tree): 2M transitions are 160 MB, twice SB3's default capacity.
pub const MAX_BUFFER_SIZE: usize = 2_000_000;

hyperparameters! {
    /// DQN's hyperparameters: rl-zoo's tuned LunarLander-v3 DQN by default, SB3's defaults where
    /// rl-zoo sets none (noted per field).
    pub struct DqnConfig(agent = AGENT, budget = "total_steps") {
        /// rl-zoo: 100k.
        total_steps: u64 = 100_000, "length of the whole run, in environment steps" .from(1.0);
        /// Adam's step size. rl-zoo: 6.3e-4.
        learning_rate: f64 = 6.3e-4, "size of each gradient step (too big diverges, too small crawls)" .above(0.0).tune_log(1e-5, 1e-2);
        /// SB3's `lin_` schedule. rl-zoo: off (constant).
        anneal_lr: bool = false, "decay the learning rate linearly to 0 over the run";
        /// rl-zoo: 128.
        batch_size: usize = 128, "transitions per gradient step" .from(1.0).tune_among(&["32", "64", "128", "256"]);
        /// rl-zoo: 50k.
        buffer_size: usize = 50_000, "replay buffer capacity (the oldest steps are forgotten)" .from(1.0).to(MAX_BUFFER_SIZE as f64).tune_among(&["10000", "50000", "100000", "1000000"]), then = Self::batch_fits_buffer;
        /// Actions are uniform random until then. rl-zoo: 0.
        learning_starts: u64 = 0, "random steps before learning begins" .from(0.0).tune_among(&["0", "1000", "10000"]);
        /// rl-zoo: 0.99.
        gamma: f64 = 0.99, "discount: how much future reward counts (0.99 ≈ a 100-step horizon)" .from(0.0).to(1.0).tune_among(&["0.95", "0.98", "0.99", "0.995", "0.999"]);
        /// rl-zoo: 250.
        target_update_interval: u64 = 250, "env steps between updates of the target network" .from(1.0).tune_among(&["1", "250", "1000", "5000"]);
        /// SB3 default: 1.
        tau: f64 = 1.0, "target update weight: 1 copies, below 1 averages (Polyak)" .above(0.0).to(1.0);
        /// rl-zoo: 4.
        train_freq: u64 = 4, "env steps between training phases" .from(1.0).tune_among(&["1", "4", "8", "16"]);
        /// -1 is `train_freq` steps a phase. rl-zoo: -1.
        gradient_steps: i64 = -1, "gradient steps per phase (-1: one per env step since the last)" .from(-1.0), by_hand = Self::check_gradient_steps;
        /// rl-zoo: 0.12.
        exploration_fraction: f64 = 0.12, "share of the run over which ε falls to its final value" .from(0.0).to(1.0).tune(0.0, 0.5);
        /// SB3 default: 1.0.
        exploration_initial_eps: f64 = 1.0, "ε at the start: the chance of a random action" .from(0.0).to(1.0);
        /// rl-zoo: 0.1.
        exploration_final_eps: f64 = 0.1, "ε at the end of its decay" .from(0.0).to(1.0).tune(0.0, 0.2);
        /// rl-zoo: [256, 256].
        hidden: Vec<usize> = vec![256, 256], "hidden layer widths of the Q-network, e.g. 64, 64" .layers().tune_among(&["[64, 64]", "[256, 256]"]);
        /// SB3 default: ReLU.
        activation: Activation = Activation::Relu, "non-linearity between layers" .tune_among(&[]);
        /// Of the global gradient norm. SB3 default: 10.
        max_grad_norm: f64 = 10.0, "gradient norm clip" .above(0.0);
        /// Off by default (rl-zoo runs plain DQN); the agent name `ddqn` turns it on.
        double_q: bool = false, "Double DQN target: the online network picks the next action, the target network values it";
        /// y = r_t + gamma r_{t+1} + ... + gamma^{n-1} r_{t+n-1} + gamma^n Q_target(s_{t+n}, a*),
        /// fewer where the episode ends first. rl-zoo: 1 (one-step DQN).
        n_step: usize = 1, "rewards summed before the target bootstraps (n-step return; 1: one-step DQN); at most buffer_size" .from(1.0), then = Self::n_step_fits_buffer;
        /// Schaul et al. 2016, proportional, with importance weights against the bias. rl-zoo: off.
        prioritized: bool = false, "prioritized replay: replay surprising transitions (large TD error) more often";
        /// 1 is proportional to |TD error|. Schaul et al.: 0.6.
        per_alpha: f64 = 0.6, "prioritized replay: how strongly priorities skew sampling (0: uniform)" .from(0.0).to(1.0);
        /// Annealed linearly to 1 (full correction) over `total_steps`. Schaul et al.: 0.4.
        per_beta0: f64 = 0.4, "prioritized replay: importance-weight correction at the start, annealed to 1" .from(0.0).to(1.0);
        per_eps: f64 = 1e-6, "prioritized replay: added to every |TD error| so no priority is 0" .above(0.0);
    }
}

impl DqnConfig {
    fn batch_fits_buffer(&self) -> Result<(), ConfigError> {
        check::that(AGENT, "batch_size", self.batch_size <= self.buffer_size, || {
            format!("a batch of {} cannot be drawn from a buffer of {}", self.batch_size, self.buffer_size)
        })
    }

    fn check_gradient_steps(&self) -> Result<(), ConfigError> {
        check::that(AGENT, "gradient_steps", self.gradient_steps == -1 || self.gradient_steps > 0, || {
            format!("must be -1 (as many as env steps) or at least 1, got {}", self.gradient_steps)
        })
    }

    fn n_step_fits_buffer(&self) -> Result<(), ConfigError> {
        check::that(AGENT, "n_step", self.n_step <= self.buffer_size, || {
            format!("an {}-step return is longer than the replay buffer of {}", self.n_step, self.buffer_size)
        })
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
    /// The (n-step) return stored with each transition.
    rewards: Vec<f32>,
    terminated: Vec<f32>,
    /// How many rewards each return sums (m in gamma^m of its bootstrap): 1 for one-step DQN.
    steps: Vec<u32>,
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
    pub steps: Vec<u32>,
    /// The buffer slots the rows came from.
    pub slots: Vec<usize>,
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
            steps: vec![1; capacity],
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

    /// Stores a one-step transition.
    pub fn push(&mut self, obs: &Obs, action: u32, reward: f32, next_obs: &Obs, terminated: bool) {
        self.push_n(obs, action, reward, next_obs, terminated, 1);
    }

    /// Stores a transition whose return `ret` sums `steps` rewards; returns the slot written.
    pub fn push_n(&mut self, obs: &Obs, action: u32, ret: f32, next_obs: &Obs, terminated: bool, steps: u32) -> usize {
        let i = self.cursor;
        self.obs[i * OBS_DIM..(i + 1) * OBS_DIM].copy_from_slice(obs);
        self.next_obs[i * OBS_DIM..(i + 1) * OBS_DIM].copy_from_slice(next_obs);
        self.actions[i] = action;
        self.rewards[i] = ret;
        self.terminated[i] = if terminated { 1.0 } else { 0.0 };
        self.steps[i] = steps;
        self.cursor = (self.cursor + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
        i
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

    /// How many rewards the return at slot `i` sums.
    pub fn steps(&self, i: usize) -> Option<u32> {
        (i < self.len).then(|| self.steps[i])
    }

    /// The slot the next push writes.
    pub fn cursor(&self) -> usize {
        self.cursor
    }

    /// `n_step`: whether the returns' step counts are saved (they are all 1 without n-step returns,
    /// and state files from before n-step returns do not have them).
    fn save(&self, w: &mut StateWriter, n_step: bool) {
        let n = self.len;
        w.floats("replay.obs", &[n, OBS_DIM], &self.obs[..n * OBS_DIM]);
        w.floats("replay.next_obs", &[n, OBS_DIM], &self.next_obs[..n * OBS_DIM]);
        w.floats("replay.rewards", &[n], &self.rewards[..n]);
        w.floats("replay.terminated", &[n], &self.terminated[..n]);
        w.ints("replay.actions", &self.actions[..n].iter().map(|&a| i64::from(a)).collect::<Vec<_>>());
        if n_step {
            w.ints("replay.steps", &self.steps[..n].iter().map(|&s| i64::from(s)).collect::<Vec<_>>());
        }
        w.value("replay", &[self.cursor, self.len]);
    }

    /// The slots saved by `save`, into a buffer of the configured capacity; `max_steps`: the
    /// run's n_step (1: no step counts were saved).
    fn restore(&mut self, r: &StateReader, max_steps: usize) -> Result<(), AgentError> {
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
        let steps = if max_steps > 1 { r.ints("replay.steps", len)? } else { vec![1; len] };
        if let Some(bad) = steps.iter().find(|&&s| !(1..=max_steps as i64).contains(&s)) {
            return Err(AgentError::Unsupported(format!("the saved replay buffer holds a {bad}-step return (n_step is {max_steps})")));
        }
        self.obs[..len * OBS_DIM].copy_from_slice(&obs);
        self.next_obs[..len * OBS_DIM].copy_from_slice(&next_obs);
        self.rewards[..len].copy_from_slice(&rewards);
        self.terminated[..len].copy_from_slice(&terminated);
        for (slot, a) in self.actions.iter_mut().zip(actions) {
            *slot = a as u32;
        }
        for (slot, s) in self.steps.iter_mut().zip(steps) {
            *slot = s as u32;
        }
        self.cursor = cursor;
        self.len = len;
        Ok(())
    }

    /// `batch_size` transitions drawn uniformly with replacement (as SB3 does).
    pub fn sample(&self, batch_size: usize, rng: &mut Rng) -> Batch {
        let slots: Vec<usize> = (0..batch_size).map(|_| rng.below(self.len as u64) as usize).collect();
        self.gather(slots)
    }

    /// The transitions at `slots`, in order.
    pub fn gather(&self, slots: Vec<usize>) -> Batch {
        let b = slots.len();
        let mut batch = Batch {
            obs: Vec::with_capacity(b * OBS_DIM),
            next_obs: Vec::with_capacity(b * OBS_DIM),
            actions: Vec::with_capacity(b),
            rewards: Vec::with_capacity(b),
            terminated: Vec::with_capacity(b),
            steps: Vec::with_capacity(b),
            slots: Vec::new(),
        };
        for &i in &slots {
            batch.obs.extend_from_slice(&self.obs[i * OBS_DIM..(i + 1) * OBS_DIM]);
            batch.next_obs.extend_from_slice(&self.next_obs[i * OBS_DIM..(i + 1) * OBS_DIM]);
            batch.actions.push(self.actions[i]);
            batch.rewards.push(self.rewards[i]);
            batch.terminated.push(self.terminated[i]);
            batch.steps.push(self.steps[i]);
        }
        batch.slots = slots;
        batch
    }
}

// ---------------------------------------------------------------------------------------------
// n-step returns

/// A transition whose n-step return is complete: `ret` sums `steps` discounted rewards from `obs`
/// on, and the target bootstraps from `next_obs` (unless `terminated`) with gamma^steps.
#[derive(Clone, Debug, PartialEq)]
pub struct NStepTransition {
    pub obs: Obs,
    pub action: u32,
    pub ret: f32,
    pub next_obs: Obs,
    pub terminated: bool,
    pub steps: u32,
}

/// The current episode's last steps whose n-step return is not complete yet (at most n - 1
/// between env steps).
#[derive(Clone, Debug)]
pub struct NStepQueue {
    n: usize,
    gamma: f64,
    /// (s, a, r) of the oldest incomplete step first.
    pending: VecDeque<(Obs, u32, f32)>,
}

impl NStepQueue {
    pub fn new(n: usize, gamma: f64) -> Self {
        Self { n: n.max(1), gamma, pending: VecDeque::new() }
    }

    pub fn pending(&self) -> usize {
        self.pending.len()
    }

    /// Records the env step (s, a, r, s') and hands to `store` every transition it completes: the
    /// oldest pending one once n rewards follow it; all of them when the episode ends (terminated,
    /// or truncated by the time limit, which bootstraps from the final observation like any
    /// other step). With n = 1 that is exactly (s, a, r, s', terminated), every step.
    pub fn push(
        &mut self,
        obs: &Obs,
        action: u32,
        reward: f32,
        next_obs: &Obs,
        terminated: bool,
        truncated: bool,
        mut store: impl FnMut(NStepTransition),
    ) {
        self.pending.push_back((*obs, action, reward));
        if terminated || truncated {
            while !self.pending.is_empty() {
                store(self.complete_front(next_obs, terminated));
            }
        } else if self.pending.len() == self.n {
            store(self.complete_front(next_obs, false));
        }
    }

    /// Pops the oldest pending step with its return over all pending rewards.
    fn complete_front(&mut self, next_obs: &Obs, terminated: bool) -> NStepTransition {
        let (mut ret, mut discount) = (0.0f64, 1.0f64);
        for &(_, _, r) in &self.pending {
            ret += discount * f64::from(r);
            discount *= self.gamma;
        }
        let steps = self.pending.len() as u32;
        let (obs, action, _) = self.pending.pop_front().expect("called with a pending step");
        NStepTransition { obs, action, ret: ret as f32, next_obs: *next_obs, terminated, steps }
    }

    /// State tensors `nstep.obs` (f32 [k, 8]), `nstep.rewards` (f32 [k]), `nstep.actions` (i64);
    /// JSON `nstep` (k).
    fn save(&self, w: &mut StateWriter) {
        let obs: Vec<f32> = self.pending.iter().flat_map(|(o, _, _)| *o).collect();
        let k = self.pending.len();
        w.floats("nstep.obs", &[k, OBS_DIM], &obs);
        w.floats("nstep.rewards", &[k], &self.pending.iter().map(|p| p.2).collect::<Vec<_>>());
        w.ints("nstep.actions", &self.pending.iter().map(|p| i64::from(p.1)).collect::<Vec<_>>());
        w.value("nstep", &k);
    }

    fn restore(&mut self, r: &StateReader) -> Result<(), AgentError> {
        let k: usize = r.value("nstep")?;
        if k >= self.n {
            return Err(AgentError::Unsupported(format!("the saved n-step queue holds {k} steps, more than n_step = {} allows", self.n)));
        }
        let obs = r.floats("nstep.obs", &[k, OBS_DIM])?;
        let rewards = r.floats("nstep.rewards", &[k])?;
        let actions = r.ints("nstep.actions", k)?;
        if let Some(bad) = actions.iter().find(|&&a| !(0..N_DISCRETE_ACTIONS as i64).contains(&a)) {
            return Err(AgentError::Unsupported(format!("the saved n-step queue holds action {bad}")));
        }
        self.pending = (0..k)
            .map(|i| {
                let mut o = [0.0; OBS_DIM];
                o.copy_from_slice(&obs[i * OBS_DIM..(i + 1) * OBS_DIM]);
                (o, actions[i] as u32, rewards[i])
            })
            .collect();
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------
// Prioritized replay

/// Proportional priorities of the buffer's slots (Schaul et al. 2016): slot i holds
/// p_i^alpha, p_i = |TD error| + eps from its last replay, in a sum tree.
#[derive(Clone, Debug)]
pub struct Priorities {
    tree: SumTree,
    alpha: f64,
    eps: f64,
    /// The largest p seen: a new transition gets it, so each is replayed soon after it is stored.
    max_priority: f64,
}

impl Priorities {
    pub fn new(capacity: usize, alpha: f64, eps: f64) -> Self {
        Self { tree: SumTree::new(capacity), alpha, eps, max_priority: 1.0 }
    }

    pub fn tree(&self) -> &SumTree {
        &self.tree
    }

    /// A transition was just stored at `slot`.
    pub fn stored(&mut self, slot: usize) {
        self.tree.set(slot, self.max_priority.powf(self.alpha));
    }

    /// P(slot) = p_slot^alpha / sum_k p_k^alpha.
    pub fn probability(&self, slot: usize) -> f64 {
        self.tree.get(slot) / self.tree.total()
    }

    /// `batch_size` slots, one from each of as many equal parts of [0, total) (the paper's
    /// stratified sampling: the batch covers the whole distribution). The tree must not be empty.
    pub fn sample(&self, batch_size: usize, rng: &mut Rng) -> Vec<usize> {
        let part = self.tree.total() / batch_size as f64;
        (0..batch_size).map(|j| self.tree.find(rng.uniform_f64(j as f64 * part, (j + 1) as f64 * part))).collect()
    }

    /// The TD errors of a replay of `slots`; false (nothing changed after the first non-finite
    /// error) if one is not finite.
    pub fn update(&mut self, slots: &[usize], td_errors: &[f32]) -> bool {
        for (&slot, &delta) in slots.iter().zip(td_errors) {
            let p = f64::from(delta).abs() + self.eps;
            let leaf = p.powf(self.alpha);
            if !leaf.is_finite() {
                return false;
            }
            self.max_priority = self.max_priority.max(p);
            self.tree.set(slot, leaf);
        }
        true
    }

    /// State tensor `per.priorities` (the f64 bits of the leaves of the buffer's filled slots, as
    /// i64); JSON `per` (the bits of the largest priority).
    fn save(&self, w: &mut StateWriter, len: usize) {
        w.ints("per.priorities", &self.tree.leaves(len).iter().map(|p| p.to_bits() as i64).collect::<Vec<_>>());
        w.value("per", &self.max_priority.to_bits());
    }

    fn restore(&mut self, r: &StateReader, len: usize) -> Result<(), AgentError> {
        let max_priority = f64::from_bits(r.value::<u64>("per")?);
        let leaves: Vec<f64> = r.ints("per.priorities", len)?.into_iter().map(|b| f64::from_bits(b as u64)).collect();
        let fine = |p: f64| p.is_finite() && p > 0.0;
        if !fine(max_priority) || !leaves.iter().all(|&p| fine(p)) {
            return Err(AgentError::Unsupported("the saved replay priorities are not all finite and positive".into()));
        }
        self.tree.rebuild(&leaves);
        self.max_priority = max_priority;
        Ok(())
    }
}

/// Importance-sampling weights of a batch drawn with `probabilities` from `len` transitions:
/// w_i = (len * P(i))^-beta, divided by the batch's largest so that they only scale the loss
/// down (Schaul et al. 2016, section 3.4).
pub fn importance_weights(probabilities: &[f64], len: usize, beta: f64) -> Vec<f32> {
    let raw: Vec<f64> = probabilities.iter().map(|&p| (len as f64 * p).powf(-beta)).collect();
    let max = raw.iter().copied().fold(f64::MIN_POSITIVE, f64::max);
    raw.iter().map(|&w| (w / max) as f32).collect()
}

/// beta after `step` env steps: linear from `beta0` to 1 over `total` steps, then 1.
pub fn annealed_beta(step: u64, total: u64, beta0: f64) -> f64 {
    let progress = if total == 0 { 1.0 } else { (step as f64 / total as f64).min(1.0) };
    beta0 + progress * (1.0 - beta0)
}

// ---------------------------------------------------------------------------------------------
// TD target

/// max_a Q_target(s', a) (DQN), or Q_target(s', argmax_a Q(s', a)) (Double DQN); `[batch]`.
fn next_state_value(q_online_next: &Tensor, q_target_next: &Tensor, double_q: bool) -> candle_core::Result<Tensor> {
    if double_q {
        let best = q_online_next.argmax_keepdim(D::Minus1)?;
        q_target_next.gather(&best, 1)?.squeeze(1)
    } else {
        q_target_next.max(D::Minus1)
    }
}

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
    let next_value = next_state_value(q_online_next, q_target_next, double_q)?;
    let not_done = terminated.affine(-1.0, 1.0)?;
    rewards + (next_value * not_done)?.affine(gamma, 0.0)?
}

/// The n-step target y = R + gamma^m * (1 - terminated) * Q_target(s', a*): as [`td_target`]
/// with each row's own discount gamma^m (`discounts`, `[batch]`).
pub fn n_step_td_target(
    q_online_next: &Tensor,
    q_target_next: &Tensor,
    returns: &Tensor,
    terminated: &Tensor,
    discounts: &Tensor,
    double_q: bool,
) -> candle_core::Result<Tensor> {
    let next_value = next_state_value(q_online_next, q_target_next, double_q)?;
    let not_done = terminated.affine(-1.0, 1.0)?;
    returns + ((next_value * not_done)? * discounts)?
}

/// Huber loss with delta = 1 (PyTorch's `smooth_l1_loss`), per element:
/// 0.5 d^2 where |d| <= 1, |d| - 0.5 elsewhere; written as 0.5 m^2 + (|d| - m) with m = min(|d|, 1).
fn huber_terms(pred: &Tensor, target: &Tensor) -> candle_core::Result<Tensor> {
    let abs = (pred - target)?.abs()?;
    let quad = abs.clamp(0.0f32, 1.0f32)?;
    (quad.sqr()? * 0.5)? + (abs - &quad)?
}

/// The Huber loss, mean over the batch.
pub fn huber(pred: &Tensor, target: &Tensor) -> candle_core::Result<Tensor> {
    huber_terms(pred, target)?.mean_all()
}

/// The Huber loss weighted per row (`weights`, `[batch]`), mean over the batch.
pub fn weighted_huber(pred: &Tensor, target: &Tensor, weights: &Tensor) -> candle_core::Result<Tensor> {
    (huber_terms(pred, target)? * weights)?.mean_all()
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
    /// The current episode's steps whose n-step return is incomplete (empty with n_step = 1).
    n_step: NStepQueue,
    /// Prioritized replay's priorities of the buffer's slots (`None`: uniform replay).
    priorities: Option<Priorities>,
    envs: VecEnv,
    rng: Rng,
    act_rng: Rng,
    env_steps: u64,
    updates: u64,
    diverged: DivergenceGuard,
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
        let n_step = NStepQueue::new(config.n_step, config.gamma);
        let priorities = config.prioritized.then(|| Priorities::new(config.buffer_size, config.per_alpha, config.per_eps));
        Ok(Self {
            config,
            env_config,
            q,
            target,
            optimizer,
            buffer,
            n_step,
            priorities,
            envs,
            rng,
            act_rng,
            env_steps: 0,
            updates: 0,
            diverged: DivergenceGuard::default(),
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

    pub fn priorities(&self) -> Option<&Priorities> {
        self.priorities.as_ref()
    }

    /// Prioritized replay's importance-weight exponent for the next gradient step.
    pub fn beta(&self) -> f64 {
        annealed_beta(self.env_steps, self.config.total_steps, self.config.per_beta0)
    }


    fn q_values(&self, obs: &Obs) -> Result<Vec<f32>, AgentError> {
        Ok(self.q.forward_rows(obs)?.remove(0))
    }

    /// A batch for the next gradient step: uniform, or by priority with its importance weights.
    /// The buffer must not be empty.
    pub fn sample_batch(&mut self) -> (Batch, Option<Vec<f32>>) {
        let b = self.config.batch_size;
        match &self.priorities {
            None => (self.buffer.sample(b, &mut self.rng), None),
            Some(priorities) => {
                let slots = priorities.sample(b, &mut self.rng);
                let probabilities: Vec<f64> = slots.iter().map(|&i| priorities.probability(i)).collect();
                let weights = importance_weights(&probabilities, self.buffer.len(), self.beta());
                (self.buffer.gather(slots), Some(weights))
            }
        }
    }

    /// The TD targets y of a batch, `[batch]`, without gradient.
    pub fn td_targets(&self, batch: &Batch) -> Result<Tensor, AgentError> {
        let b = batch.actions.len();
        let next_obs = Tensor::from_slice(&batch.next_obs, (b, OBS_DIM), &DEVICE)?;
        let rewards = Tensor::from_slice(&batch.rewards, b, &DEVICE)?;
        let terminated = Tensor::from_slice(&batch.terminated, b, &DEVICE)?;
        let q_target_next = self.target.forward(&next_obs)?.detach();
        let q_online_next = if self.config.double_q { self.q.forward(&next_obs)?.detach() } else { q_target_next.clone() };
        let (gamma, double_q) = (self.config.gamma, self.config.double_q);
        let y = if self.config.n_step == 1 {
            td_target(&q_online_next, &q_target_next, &rewards, &terminated, gamma, double_q)?
        } else {
            let discounts: Vec<f32> = batch.steps.iter().map(|&m| gamma.powi(m as i32) as f32).collect();
            let discounts = Tensor::from_vec(discounts, b, &DEVICE)?;
            n_step_td_target(&q_online_next, &q_target_next, &rewards, &terminated, &discounts, double_q)?
        };
        Ok(y.detach())
    }

    /// One gradient step on a batch sampled from the replay buffer (which must hold at least one
    /// transition); returns (loss, mean Q(s, a), grad norm). `train_for` calls it on its schedule;
    /// it is public for the update-time benchmark.
    pub fn gradient_step(&mut self) -> Result<(f32, f32, f32), AgentError> {
        if self.buffer.is_empty() {
            return Err(AgentError::Unsupported("a DQN gradient step needs a non-empty replay buffer".into()));
        }
        let (batch, weights) = self.sample_batch();
        let y = self.td_targets(&batch)?;
        let b = batch.actions.len();
        let obs = Tensor::from_vec(batch.obs, (b, OBS_DIM), &DEVICE)?;
        let actions = Tensor::from_vec(batch.actions, (b, 1), &DEVICE)?;

        let q_taken = self.q.forward(&obs)?.gather(&actions, 1)?.squeeze(1)?;
        let loss = match &weights {
            None => huber(&q_taken, &y)?,
            Some(w) => weighted_huber(&q_taken, &y, &Tensor::from_slice(w, b, &DEVICE)?)?,
        };
        self.optimizer.set_lr(self.learning_rate_now());
        let step = match self.optimizer.backward_step(&loss) {
            Ok(step) => step,
            Err(e) => return Err(self.diverge(e)),
        };
        if let Some(priorities) = &mut self.priorities {
            let td_errors = (&y - q_taken.detach())?.to_vec1::<f32>()?;
            if !priorities.update(&batch.slots, &td_errors) {
                return Err(self.diverged.trip(self.updates + 1, "TD error".into()));
            }
        }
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
            let (step, buffer, priorities) = (&out.step, &mut self.buffer, &mut self.priorities);
            self.n_step.push(&obs, action, step.reward, &step.obs, step.terminated, step.truncated, |t| {
                let slot = buffer.push_n(&t.obs, t.action, t.ret, &t.next_obs, t.terminated, t.steps);
                if let Some(priorities) = priorities {
                    priorities.stored(slot);
                }
            });
            if let Some(end) = out.episode {
                episodes.push(EpisodeSummary { ret: end.ret, len: end.len, outcome: end.outcome, at_env_step: self.env_steps });
            }

            // With n-step returns the buffer's first transition comes n − 1 steps after the first
            // env step, so a phase due before it (learning_starts < n_step) has nothing to learn.
            if self.env_steps % self.config.train_freq == 0 && self.env_steps > self.config.learning_starts && !self.buffer.is_empty() {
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
    /// `state.replay.actions` (i64); JSON: `replay` (cursor, len), its `Record`, `envs`. With
    /// n_step > 1 also `state.replay.steps` (i64) and the incomplete
    /// steps `state.nstep.*` ([`NStepQueue`]); with prioritized replay `state.per.priorities`
    /// ([`Priorities`]). Files without them (n_step = 1, uniform replay) are as before both existed.
    fn write_state(&self, w: &mut StateWriter) -> Result<(), AgentError> {
        w.params("target", self.target.params())?;
        w.adam("q", &self.optimizer, self.q.params());
        self.buffer.save(w, self.config.n_step > 1);
        if self.config.n_step > 1 {
            self.n_step.save(w);
        }
        if let Some(priorities) = &self.priorities {
            priorities.save(w, self.buffer.len());
        }
        let counters = Counters { env_steps: self.env_steps, updates: self.updates };
        w.record(&Record { rng: self.rng.clone(), act_rng: self.act_rng.clone(), counters, diverged: self.diverged.clone() });
        w.envs("envs", &self.envs);
        Ok(())
    }

    fn read_state(&mut self, r: &StateReader) -> Result<(), AgentError> {
        r.params("target", self.target.params())?;
        r.adam("q", &mut self.optimizer, self.q.params())?;
        self.buffer.restore(r, self.config.n_step)?;
        if self.config.n_step > 1 {
            self.n_step.restore(r)?;
        }
        if let Some(priorities) = &mut self.priorities {
            priorities.restore(r, self.buffer.len())?;
        }
        let Record { rng, act_rng, counters, diverged } = r.record()?;
        (self.rng, self.act_rng, self.diverged) = (rng, act_rng, diverged);
        (self.env_steps, self.updates) = (counters.env_steps, counters.updates);
        self.envs = r.envs("envs", &self.env_config)?;
        Ok(())
    }
}

/// What DQN's training state holds beside its tensors, by name.
#[derive(Serialize, Deserialize)]
struct Record {
    rng: Rng,
    act_rng: Rng,
    counters: Counters,
    diverged: DivergenceGuard,
}

/// Q-values of a batch of observations (for tests and tools).
pub fn q_values_batch(agent: &Dqn, obs: &[Obs]) -> Result<Vec<Vec<f32>>, AgentError> {
    Ok(agent.q.forward_rows(&flatten_obs(obs))?)
}
