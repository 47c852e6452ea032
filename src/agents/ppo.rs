//! Proximal Policy Optimization (Schulman et al. 2017), clipped surrogate, discrete and continuous.
//!
//! ```text
//! repeat:
//!     collect:  run pi_old in n_envs envs for n_steps steps; store s, a, log pi_old(a|s), V_old(s)
//!     rewards:  r_t from the env (PPO) or from elsewhere (GAIL's discriminator) -- passed to update
//!     GAE:      advantages A_t (gamma, lambda), returns R_t = A_t + V_old(s_t)
//!     for n_epochs, for each shuffled minibatch of batch_size:
//!         A     <- (A - mean A) / (std A + 1e-8)                         (normalize_advantage)
//!         ratio =  pi(a|s) / pi_old(a|s)
//!         L_pi  = -mean(min(ratio * A, clip(ratio, 1 - eps, 1 + eps) * A))
//!         V'    =  V(s), or V_old + clip(V(s) - V_old, -eps_v, eps_v)     (clip_range_vf)
//!         L_v   =  mean((R - V')^2)
//!         L     =  L_pi + vf_coef * L_v - ent_coef * mean(entropy)
//!         Adam step on L with the gradient clipped to max_grad_norm
//! ```
//!
//! The file reads in that order: [`Ppo::collect`] fills the rollout, [`Ppo::update`] runs GAE and
//! the epochs of minibatches, [`Ppo::minibatch_step`] the losses (an update reports their means,
//! an [`UpdateStats`] of `agents::update_stats`). Defaults are rl-zoo's tuned LunarLander-v3 PPO
//! with SB3's loss conventions. The networks are an [`ActorCritic`]: tensor names
//! `actor.{i}.weight|bias`, `critic.{i}.weight|bias`, and `actor.log_std` `[2]` for the
//! continuous lander.
//!
//! GAIL drives the loop split: [`Ppo::collect`] fills the rollout, [`Ppo::rollout`] exposes it
//! (without rewards), and [`Ppo::update`] takes the rewards to learn from as an argument.
//!
//! Collecting is the rollout source's (`agents::rollout`): with one shard (the default) it is the
//! plain vectorised loop, its actions drawn from the same RNG as the minibatch order; with
//! `rollout_shards` shards it is a run of its own, deterministic for its shard count, whose shards
//! step on threads natively or in the page's Web Workers ([`Agent::sharded_rollout`]).

use candle_core::Tensor;
use serde::{Deserialize, Serialize};

use super::hyperparams::hyperparameters;
use super::rollout::{ActorCritic, RolloutSource, Shape, ShardedRollout, clip_action, next_piece};
use super::state::{Counters, StateReader, StateWriter};
pub use super::update_stats::UpdateStats;
use super::{
    Agent, AgentError, ConfigError, DivergenceGuard, EpisodeSummary, Identity, Metrics, PolicyView, Progress, Rollout,
    check, compute_gae, flatten_obs, learning_rate_at, permutation,
};
use crate::env::{self, Action, CONT_ACTION_DIM, N_DISCRETE_ACTIONS, OBS_DIM, Obs};
use crate::nn::optim::{Adam, AdamConfig};
use crate::nn::{Activation, DEVICE, ParamSet};
use crate::rng::Rng;

const AGENT: &str = "ppo";

/// Transitions in one rollout (n_envs * n_steps), all held in memory and updated on together;
/// 64 times rl-zoo's 16 x 1024.
pub const MAX_ROLLOUT: usize = 1 << 20;

hyperparameters! {
    /// PPO's hyperparameters: rl-zoo's tuned LunarLander-v3 PPO by default (total_steps 1M, n_envs
    /// 16, n_steps 1024, batch_size 64, n_epochs 4, gamma 0.999, gae_lambda 0.98, ent_coef 0.01, a
    /// constant learning rate), SB3's defaults where rl-zoo sets none (clip_range 0.2, no
    /// clip_range_vf, normalised advantages, vf_coef 0.5, max_grad_norm 0.5 on the global norm,
    /// Adam at 3e-4, [64, 64] tanh layers, log_std_init 0). `critic_hidden` is SB3's
    /// `net_arch=dict(pi=[...], vf=[...])`, e.g. of an imported model.
    pub struct PpoConfig(agent = AGENT, budget = "total_steps") {
        total_steps: u64 = 1_000_000, "length of the whole run, in environment steps (all landers together)" .from(1.0);
        n_envs: usize = 16, "landers flown in parallel" .from(1.0).to(256.0);
        n_steps: usize = 1024, "steps per lander in each rollout" .from(1.0).tune_among(&["64", "128", "256", "512", "1024"]);
        batch_size: usize = 64, "samples per minibatch (at least 2 when advantages are normalised)" .from(2.0).tune_among(&["32", "64", "128", "256"]), by_hand = Self::check_batch_size;
        n_epochs: usize = 4, "passes over each rollout" .from(1.0).tune_int(1, 10);
        gamma: f64 = 0.999, "discount: how much future reward counts (0.999 ≈ a 1000-step horizon)" .from(0.0).to(1.0).tune_among(&["0.98", "0.99", "0.995", "0.999", "0.9999"]);
        gae_lambda: f64 = 0.98, "GAE λ: bias/variance trade-off of the advantage" .from(0.0).to(1.0).tune_among(&["0.9", "0.95", "0.98", "0.99"]);
        clip_range: f64 = 0.2, "how far one update may move the policy (ratio clip ε)" .above(0.0).tune_among(&["0.1", "0.2", "0.3"]);
        clip_range_vf: Option<f64> = None, "clip of the value change per update (empty: off)" .above(0.0);
        normalize_advantage: bool = true, "standardise advantages per minibatch";
        ent_coef: f64 = 0.01, "entropy bonus: rewards keeping options open" .from(0.0).tune_log(1e-8, 0.1);
        vf_coef: f64 = 0.5, "weight of the value loss" .from(0.0).tune(0.0, 1.0);
        max_grad_norm: f64 = 0.5, "gradient norm clip" .above(0.0).tune_log(0.3, 5.0);
        learning_rate: f64 = 3e-4, "size of each gradient step (too big diverges, too small crawls)" .above(0.0).tune_log(1e-5, 1e-2);
        anneal_lr: bool = false, "decay the learning rate linearly to 0 over the run";
        hidden: Vec<usize> = vec![64, 64], "hidden layer widths of actor and critic, e.g. 64, 64" .layers().tune_among(&["[64, 64]", "[256, 256]"]);
        #[serde(skip_serializing_if = "Option::is_none")]
        critic_hidden: Option<Vec<usize>> = None, "the critic's hidden layer widths where they differ from the actor's (empty: hidden)" .layers(), unlisted;
        activation: Activation = Activation::Tanh, "non-linearity between layers" .tune_among(&[]);
        log_std_init: f64 = 0.0, "initial log std of continuous actions" .from(-20.0).to(2.0);
        /// Each shard has its own envs and action RNG, so they can run in parallel (threads
        /// natively, Web Workers in the page). The result is deterministic for a given count; 1
        /// (the default) is the unsharded loop.
        #[serde(skip_serializing_if = "is_one")]
        rollout_shards: usize = 1, "shards the envs are split into to collect a rollout" .from(1.0), unlisted, then = Self::shards_fit_envs;
    }
}

fn is_one(n: &usize) -> bool {
    *n == 1
}

impl PpoConfig {
    /// At least 1 (2 to normalise advantages), and no larger than the rollout it is drawn from.
    fn check_batch_size(&self) -> Result<(), ConfigError> {
        let (n_envs, n_steps, batch_size) = (self.n_envs, self.n_steps, self.batch_size);
        check::non_zero(AGENT, "batch_size", batch_size as u64)?;
        // Checked before the product is formed: a huge n_steps must not overflow it.
        check::that(AGENT, "n_steps", n_steps <= MAX_ROLLOUT / n_envs, || {
            format!("n_envs * n_steps must be at most {MAX_ROLLOUT}, got {n_envs} * {n_steps}")
        })?;
        let rollout = n_envs * n_steps;
        check::that(AGENT, "batch_size", batch_size <= rollout, || {
            format!("a minibatch of {batch_size} is larger than the rollout buffer of n_envs * n_steps = {rollout}")
        })?;
        check::that(AGENT, "batch_size", !self.normalize_advantage || batch_size > 1, || {
            "must be at least 2 to normalise advantages per minibatch".into()
        })
    }

    fn shards_fit_envs(&self) -> Result<(), ConfigError> {
        let (n_envs, shards) = (self.n_envs, self.rollout_shards);
        check::that(AGENT, "rollout_shards", shards <= n_envs, || format!("at most n_envs = {n_envs} (one env per shard), got {shards}"))
    }
}

/// The actor and critic: separate MLPs, as in SB3's `MlpPolicy`.
fn shape(config: &PpoConfig, env_config: &env::Config) -> Shape {
    let action_dim = if env_config.continuous { CONT_ACTION_DIM } else { N_DISCRETE_ACTIONS };
    let sizes = |hidden: &[usize], out: usize| [&[OBS_DIM], hidden, &[out]].concat();
    Shape {
        actor: sizes(&config.hidden, action_dim),
        critic: sizes(config.critic_hidden.as_deref().unwrap_or(&config.hidden), 1),
        activation: config.activation,
        log_std: env_config.continuous.then_some(config.log_std_init),
    }
}

pub struct Ppo {
    config: PpoConfig,
    env_config: env::Config,
    /// pi and V: the acting policy pi_old while a rollout is collected.
    policy: ActorCritic,
    params: ParamSet,
    optimizer: Adam,
    /// The envs, stepped as one plain loop or in shards.
    source: RolloutSource,
    /// The minibatch order's stream, and the plain loop's actions.
    rng: Rng,
    act_rng: Rng,
    rollout: Rollout,
    /// The env's rewards of the rollout being collected: private, used only by `train_for`.
    env_rewards: Vec<f32>,
    env_steps: u64,
    updates: u64,
    last_stats: Option<UpdateStats>,
    diverged: DivergenceGuard,
}

impl Ppo {
    pub fn new(config: PpoConfig, env_config: env::Config, seed: u64) -> Result<Self, AgentError> {
        config.validate()?;
        let mut rng = Rng::new(seed);
        let mut init_rng = rng.split();
        let act_rng = rng.split();
        let env_seed = rng.next_u64();
        let (shape, rollout) = (shape(&config, &env_config), Rollout::new(config.n_envs, config.n_steps));
        let (policy, params) = ActorCritic::new(&shape, &mut init_rng)?;
        let optimizer = Adam::new(
            params.clone(),
            // SB3 builds PPO's Adam with eps = 1e-5.
            AdamConfig { lr: config.learning_rate, eps: 1e-5, max_grad_norm: Some(config.max_grad_norm), ..AdamConfig::default() },
        );
        let source = RolloutSource::new(&rollout, config.rollout_shards, &env_config, env_seed, &mut rng, &shape)?;
        Ok(Self {
            env_rewards: Vec::with_capacity(rollout.n_envs * rollout.n_steps),
            rollout, config, env_config, policy, params, optimizer, source, rng, act_rng,
            env_steps: 0, updates: 0, last_stats: None, diverged: DivergenceGuard::default(),
        })
    }

    pub fn params(&self) -> &ParamSet {
        &self.params
    }

    pub fn env_steps(&self) -> u64 {
        self.env_steps
    }

    /// The rollout collected so far (no rewards: see [`Rollout`]).
    pub fn rollout(&self) -> &Rollout {
        &self.rollout
    }

    /// The actor's raw outputs (logits, or action means) and the critic's values for a batch:
    /// what an imported policy is compared on against the network it came from.
    pub fn heads_and_values(&self, obs: &[Obs]) -> Result<(Vec<Vec<f32>>, Vec<f32>), AgentError> {
        Ok((self.policy.actor.forward_rows(&flatten_obs(obs))?, self.policy.values(obs)?))
    }

    /// Steps all envs with pi_old until the rollout is full or about `max_env_steps` env steps
    /// were taken (at least one step of every env). Returns the episodes that ended.
    pub fn collect(&mut self, max_env_steps: u64) -> Result<Vec<EpisodeSummary>, AgentError> {
        self.diverged.check()?;
        let Some(piece) = next_piece(&self.rollout, max_env_steps) else { return Ok(Vec::new()) };
        let (start, before, n) = (self.env_steps, self.rollout.len(), self.config.n_envs as u64);
        let ended = self.source.collect(&self.policy, &mut self.rng, piece, &mut self.rollout, &mut self.env_rewards)?;
        self.env_steps += (self.rollout.len() - before) as u64;
        let at = |t: usize| start + (t as u64 + 1) * n;
        Ok(ended.iter().map(|e| EpisodeSummary { ret: e.ret, len: e.len, outcome: e.outcome, at_env_step: at(e.t) }).collect())
    }

    /// Learns from the full rollout with the given per-step rewards (same order as the rollout),
    /// then clears the rollout. PPO passes the env's rewards; GAIL its discriminator's.
    pub fn update(&mut self, rewards: &[f32]) -> Result<UpdateStats, AgentError> {
        self.diverged.check()?;
        let (r, c) = (&self.rollout, self.config.clone());
        if !r.is_full() || rewards.len() != r.len() {
            let (full, got) = (r.n_envs * r.n_steps, rewards.len());
            let what = format!("PPO update needs a full rollout and a reward per step: {} of {full} steps, {got} rewards", r.len());
            return Err(AgentError::Unsupported(what));
        }
        if let Some(i) = rewards.iter().position(|x| !x.is_finite()) {
            return Err(self.diverged.trip(self.updates + 1, format!("reward {i} of the rollout is {}", rewards[i])));
        }
        // A time limit is no terminal state: V(final observation) is bootstrapped into its reward.
        let gamma = c.gamma as f32;
        let rewards: Vec<f32> = rewards.iter().zip(&r.timeout_values).map(|(rw, tv)| rw + gamma * tv).collect();
        let (advantages, returns) = compute_gae(&rewards, &r.values, &r.dones, &r.last_values, gamma, c.gae_lambda as f32);

        let lr = learning_rate_at(c.learning_rate, c.anneal_lr, self.env_steps, c.total_steps);
        self.optimizer.set_lr(lr);
        let (len, mut steps) = (r.len(), Vec::new());
        for _ in 0..c.n_epochs {
            for minibatch in permutation(len, &mut self.rng).chunks(c.batch_size) {
                steps.push(self.minibatch_step(minibatch, &advantages, &returns)?);
            }
        }
        let stats = UpdateStats::of_update(&steps, &self.rollout.values, &returns, lr);
        self.rollout.clear();
        self.env_rewards.clear();
        self.last_stats = Some(stats);
        Ok(stats)
    }

    /// One gradient step on the rollout entries `idx`; returns its losses.
    fn minibatch_step(&mut self, idx: &[usize], advantages: &[f32], returns: &[f32]) -> Result<UpdateStats, AgentError> {
        let (c, r, b) = (&self.config, &self.rollout, idx.len());
        let rows = |of: &[f32]| Tensor::from_vec(idx.iter().map(|&i| of[i]).collect::<Vec<_>>(), b, &DEVICE);
        let obs = Tensor::from_vec(flatten_obs(idx.iter().map(|&i| &r.obs[i])), (b, OBS_DIM), &DEVICE)?;
        let (old_log_probs, old_values) = (rows(&r.log_probs)?, rows(&r.values)?);
        let mut adv: Vec<f32> = idx.iter().map(|&i| advantages[i]).collect();
        if c.normalize_advantage && b > 1 {
            normalize(&mut adv);
        }
        let adv = Tensor::from_vec(adv, b, &DEVICE)?;
        let returns = rows(returns)?;

        // log pi(a|s) and entropy under the current policy.
        let actions: Vec<Action> = idx.iter().map(|&i| r.actions[i]).collect();
        let (log_probs, entropy) = self.policy.log_probs_and_entropy(&obs, &actions)?;

        // Clipped surrogate.
        let log_ratio = (&log_probs - &old_log_probs)?;
        let ratio = log_ratio.exp()?;
        let surrogate = (&ratio * &adv)?;
        let clipped = (ratio.clamp(1.0 - c.clip_range as f32, 1.0 + c.clip_range as f32)? * &adv)?;
        let policy_loss = surrogate.minimum(&clipped)?.mean_all()?.neg()?;

        // Value loss, optionally clipped around the value at collection time.
        let values = self.policy.critic.forward(&obs)?.squeeze(1)?;
        let values = match c.clip_range_vf {
            None => values,
            Some(clip) => (&old_values + (values - &old_values)?.clamp(-clip as f32, clip as f32)?)?,
        };
        let value_loss = (returns - values)?.sqr()?.mean_all()?;

        let loss = ((&policy_loss + (&value_loss * c.vf_coef)?)? - (&entropy * c.ent_coef)?)?;
        let clip = c.clip_range as f32;
        let step = match self.optimizer.backward_step(&loss) {
            Ok(step) => step,
            Err(e) => return Err(self.diverged.network_error(self.updates + 1, e)),
        };
        self.updates += 1;

        let (ratios, log_ratios) = (ratio.to_vec1::<f32>()?, log_ratio.to_vec1::<f32>()?);
        Ok(UpdateStats {
            loss: loss.to_scalar::<f32>()?,
            policy_loss: policy_loss.to_scalar::<f32>()?,
            value_loss: value_loss.to_scalar::<f32>()?,
            entropy: entropy.to_scalar::<f32>()?,
            approx_kl: ratios.iter().zip(&log_ratios).map(|(r, lr)| (r - 1.0) - lr).sum::<f32>() / b as f32,
            clip_fraction: ratios.iter().filter(|r| (*r - 1.0).abs() > clip).count() as f32 / b as f32,
            grad_norm: step.grad_norm,
            ..UpdateStats::default()
        })
    }

    fn finished(&self) -> bool {
        // Like SB3, the rollout under way is completed even if it passes `total_steps`.
        self.env_steps >= self.config.total_steps && self.rollout.is_empty()
    }
}

impl Agent for Ppo {
    fn identity(&self) -> Identity<'_> {
        Identity { name: AGENT, config: &self.config, env: &self.env_config }
    }

    fn train_for(&mut self, budget: u64) -> Result<Progress, AgentError> {
        self.diverged.check()?;
        let (mut episodes, mut metrics, start) = (Vec::new(), Metrics::default(), self.env_steps);
        while !self.finished() && (self.env_steps == start || self.env_steps - start < budget) {
            episodes.extend(self.collect(budget.saturating_sub(self.env_steps - start))?);
            if self.rollout.is_full() {
                let rewards = std::mem::take(&mut self.env_rewards);
                let stats = self.update(&rewards)?;
                self.env_rewards = rewards;
                self.env_rewards.clear();
                for (name, value) in stats.metrics() {
                    metrics.add(name, value);
                }
            }
        }
        Ok(Progress { episodes, metrics: metrics.means(), ..self.progress() })
    }

    fn progress(&self) -> Progress {
        Progress {
            entropy: self.last_stats.map(|s| s.entropy),
            learning_rate: self.last_stats.map(|s| s.learning_rate).unwrap_or(self.config.learning_rate),
            finished: self.finished(),
            ..Progress::of_env_steps(self.env_steps, self.config.total_steps, self.updates)
        }
    }

    fn act(&mut self, obs: &Obs, greedy: bool) -> Result<Action, AgentError> {
        let rng = if greedy { None } else { Some(&mut self.act_rng) };
        Ok(clip_action(self.policy.decide(std::slice::from_ref(obs), rng)?.actions[0]))
    }

    fn policy_view(&self, obs: &Obs) -> Result<PolicyView, AgentError> {
        self.policy.view(obs)
    }

    fn weights(&self) -> &crate::nn::ParamSet {
        &self.params
    }

    fn sharded_rollout(&mut self) -> Option<ShardedRollout<'_>> {
        let finished = self.finished();
        let RolloutSource::Sharded(shards) = &mut self.source else { return None };
        Some(ShardedRollout { shards, params: &self.params, rollout: &self.rollout, finished })
    }

    /// State tensors: `state.adam.policy.{m,v}.*` and the rollout being collected,
    /// `state.rollout.*` with its env rewards `state.env_rewards`; JSON: its `Record` and
    /// `envs`, or with several shards `shard_rngs` and `shards.{k}.envs`. GAIL writes its
    /// generator's state so, under `generator.`.
    fn write_state(&self, w: &mut StateWriter) -> Result<(), AgentError> {
        w.adam("policy", &self.optimizer, &self.params);
        w.rollout("rollout", &self.rollout);
        w.floats("env_rewards", &[self.env_rewards.len()], &self.env_rewards);
        let counters = Counters { env_steps: self.env_steps, updates: self.updates };
        let (rng, act_rng, diverged) = (self.rng.clone(), self.act_rng.clone(), self.diverged.clone());
        w.record(&Record { rng, act_rng, counters, last_stats: self.last_stats, diverged });
        self.source.write_state(w);
        Ok(())
    }

    fn read_state(&mut self, r: &StateReader) -> Result<(), AgentError> {
        r.adam("policy", &mut self.optimizer, &self.params)?;
        r.rollout("rollout", &mut self.rollout, self.env_config.continuous)?;
        self.env_rewards = r.floats("env_rewards", &[self.rollout.len()])?;
        let Record { rng, act_rng, counters, last_stats, diverged } = r.record()?;
        (self.rng, self.act_rng, self.last_stats, self.diverged) = (rng, act_rng, last_stats, diverged);
        (self.env_steps, self.updates) = (counters.env_steps, counters.updates);
        self.source.read_state(r, &self.env_config)
    }
}

/// What PPO's training state holds beside its tensors, by name.
#[derive(Serialize, Deserialize)]
struct Record {
    rng: Rng,
    act_rng: Rng,
    counters: Counters,
    last_stats: Option<UpdateStats>,
    diverged: DivergenceGuard,
}

/// (x - mean) / (std + 1e-8) with the sample standard deviation (n - 1), as torch's `std()`
/// computes it in SB3.
fn normalize(values: &mut [f32]) {
    let n = values.len() as f64;
    let mean = values.iter().map(|&v| v as f64).sum::<f64>() / n;
    let var = values.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / (n - 1.0);
    let std = var.sqrt();
    for v in values.iter_mut() {
        *v = ((*v as f64 - mean) / (std + 1e-8)) as f32;
    }
}
