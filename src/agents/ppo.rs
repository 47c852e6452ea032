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
//! Defaults are rl-zoo's tuned LunarLander-v3 PPO (SB3's loss conventions). Separate actor and
//! critic MLPs as in SB3's `MlpPolicy`. Continuous actions: a diagonal Gaussian with a learned
//! state-independent log std; actions are stored unclipped and clipped to [-1, 1] for the env.
//!
//! Tensor names: `actor.{i}.weight|bias`, `critic.{i}.weight|bias`, and `actor.log_std` `[2]` for
//! the continuous lander.
//!
//! For GAIL the loop is split: [`Ppo::collect`] fills the rollout, [`Ppo::rollout`] exposes it
//! (without rewards), and [`Ppo::update`] takes the rewards to learn from as an argument.
//!
//! The rollout can be collected in `rollout_shards` shards (see `agents::shard`): natively on
//! threads, in the page by several Web Workers ([`Ppo::supply_segments`], [`RemoteShard`]). One
//! shard (the default) is the plain loop above.

use candle_core::{D, Tensor, Var};
use serde::{Deserialize, Serialize};

use super::shard::{self, Acting, Decisions, Segment, Shard, ShardEnvs, ShardState, clip_action, collect_segment};
use super::{
    Agent, AgentError, Identity, ConfigError, EpisodeSummary, Metrics, PolicyView, Progress, Rollout, WorkUnit,
    check, compute_gae, flatten_obs, permutation,
};
use crate::env::{self, Action, CONT_ACTION_DIM, N_DISCRETE_ACTIONS, OBS_DIM, Obs, VecEnv};
use super::hyperparams::hyperparameters;
use super::state::{StateReader, StateWriter};
use crate::nn::checkpoint::{self, CheckpointError, Metadata, Reader};
use crate::nn::optim::{Adam, AdamConfig};
use crate::nn::{Activation, DEVICE, Mlp, NnError, ParamSet, categorical, gaussian};
use crate::rng::Rng;

const AGENT: &str = "ppo";

/// Transitions in one rollout (n_envs * n_steps), all held in memory and updated on together;
/// 64 times rl-zoo's 16 x 1024.
pub const MAX_ROLLOUT: usize = 1 << 20;

hyperparameters! {
    /// PPO's hyperparameters: rl-zoo's tuned LunarLander-v3 PPO by default, SB3's defaults where
    /// rl-zoo sets none (noted per field).
    pub struct PpoConfig(agent = AGENT, budget = "total_steps") {
        /// rl-zoo: 1M.
        total_steps: u64 = 1_000_000, "length of the whole run, in environment steps (all landers together)" .from(1.0);
        /// rl-zoo: 16.
        n_envs: usize = 16, "landers flown in parallel" .from(1.0).to(256.0);
        /// rl-zoo: 1024.
        n_steps: usize = 1024, "steps per lander in each rollout" .from(1.0).tune_among(&["64", "128", "256", "512", "1024"]);
        /// rl-zoo: 64.
        batch_size: usize = 64, "samples per minibatch (at least 2 when advantages are normalised)" .from(2.0).tune_among(&["32", "64", "128", "256"]), by_hand = Self::check_batch_size;
        /// rl-zoo: 4.
        n_epochs: usize = 4, "passes over each rollout" .from(1.0).tune_int(1, 10);
        /// rl-zoo: 0.999.
        gamma: f64 = 0.999, "discount: how much future reward counts (0.999 ≈ a 1000-step horizon)" .from(0.0).to(1.0).tune_among(&["0.98", "0.99", "0.995", "0.999", "0.9999"]);
        /// rl-zoo: 0.98.
        gae_lambda: f64 = 0.98, "GAE λ: bias/variance trade-off of the advantage" .from(0.0).to(1.0).tune_among(&["0.9", "0.95", "0.98", "0.99"]);
        /// The surrogate's ε. SB3 default: 0.2.
        clip_range: f64 = 0.2, "how far one update may move the policy (ratio clip ε)" .above(0.0).tune_among(&["0.1", "0.2", "0.3"]);
        /// Around the old value. SB3 default: None.
        clip_range_vf: Option<f64> = None, "clip of the value change per update (empty: off)" .above(0.0);
        /// SB3 default: true.
        normalize_advantage: bool = true, "standardise advantages per minibatch";
        /// rl-zoo: 0.01.
        ent_coef: f64 = 0.01, "entropy bonus: rewards keeping options open" .from(0.0).tune_log(1e-8, 0.1);
        /// SB3 default: 0.5.
        vf_coef: f64 = 0.5, "weight of the value loss" .from(0.0).tune(0.0, 1.0);
        /// Of the global gradient norm. SB3 default: 0.5.
        max_grad_norm: f64 = 0.5, "gradient norm clip" .above(0.0).tune_log(0.3, 5.0);
        /// Adam's step size. SB3 default: 3e-4.
        learning_rate: f64 = 3e-4, "size of each gradient step (too big diverges, too small crawls)" .above(0.0).tune_log(1e-5, 1e-2);
        /// rl-zoo: off (constant).
        anneal_lr: bool = false, "decay the learning rate linearly to 0 over the run";
        /// SB3 default: [64, 64].
        hidden: Vec<usize> = vec![64, 64], "hidden layer widths of actor and critic, e.g. 64, 64" .layers().tune_among(&["[64, 64]", "[256, 256]"]);
        /// SB3's `net_arch=dict(pi=[...], vf=[...])`, e.g. an imported model.
        #[serde(skip_serializing_if = "Option::is_none")]
        critic_hidden: Option<Vec<usize>> = None, "the critic's hidden layer widths where they differ from the actor's (empty: hidden)" .layers(), unlisted;
        /// SB3 default for PPO: tanh.
        activation: Activation = Activation::Tanh, "non-linearity between layers" .tune_among(&[]);
        /// Continuous actions only. SB3 default: 0.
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
        check::non_zero(AGENT, "batch_size", self.batch_size as u64)?;
        // Checked before the product is formed: a huge n_steps must not overflow it.
        check::that(AGENT, "n_steps", self.n_steps <= MAX_ROLLOUT / self.n_envs, || {
            format!("n_envs * n_steps must be at most {MAX_ROLLOUT}, got {} * {}", self.n_envs, self.n_steps)
        })?;
        let rollout = self.n_envs * self.n_steps;
        check::that(AGENT, "batch_size", self.batch_size <= rollout, || {
            format!(
                "a minibatch of {} is larger than the rollout buffer of n_envs * n_steps = {rollout}",
                self.batch_size
            )
        })?;
        check::that(AGENT, "batch_size", !self.normalize_advantage || self.batch_size > 1, || {
            "must be at least 2 to normalise advantages per minibatch".into()
        })
    }

    fn shards_fit_envs(&self) -> Result<(), ConfigError> {
        check::that(AGENT, "rollout_shards", self.rollout_shards <= self.n_envs, || {
            format!("at most n_envs = {} (one env per shard), got {}", self.n_envs, self.rollout_shards)
        })
    }
}

/// Averages over one update's minibatches.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct UpdateStats {
    pub loss: f32,
    pub policy_loss: f32,
    pub value_loss: f32,
    pub entropy: f32,
    /// Estimate of KL(pi_old || pi): mean of (ratio - 1) - ln ratio.
    pub approx_kl: f32,
    /// Share of samples whose ratio left [1 - eps, 1 + eps].
    pub clip_fraction: f32,
    /// 1 - Var(returns - V_old) / Var(returns) over the rollout: how much of the return the
    /// critic explained before this update (1 perfect, 0 no better than a constant, below 0 worse).
    pub explained_variance: f32,
    pub grad_norm: f32,
    pub learning_rate: f64,
    pub minibatches: u32,
}

/// The networks that act: what every shard of a rollout reads, and a remote one is sent.
struct Policy {
    actor: Mlp,
    critic: Mlp,
    /// Continuous lander only.
    log_std: Option<Var>,
}

impl Policy {
    /// The actor, critic and (continuous) log std, initialised from `init_rng`, and their params.
    fn new(config: &PpoConfig, env_config: &env::Config, init_rng: &mut Rng) -> Result<(Self, ParamSet), AgentError> {
        let action_dim = if env_config.continuous { CONT_ACTION_DIM } else { N_DISCRETE_ACTIONS };
        let sizes = |hidden: &[usize], out: usize| {
            let mut s = vec![OBS_DIM];
            s.extend(hidden);
            s.push(out);
            s
        };
        let critic_hidden = config.critic_hidden.as_deref().unwrap_or(&config.hidden);
        // Gains as in SB3/CleanRL: 0.01 keeps the first policy near uniform (or near zero mean).
        let actor = Mlp::new("actor", &sizes(&config.hidden, action_dim), config.activation, 0.01, init_rng)?;
        let critic = Mlp::new("critic", &sizes(critic_hidden, 1), config.activation, 1.0, init_rng)?;
        let mut params = ParamSet::new();
        params.extend(actor.params());
        params.extend(critic.params());
        let log_std = if env_config.continuous {
            let v = Var::from_vec(vec![config.log_std_init as f32; CONT_ACTION_DIM], CONT_ACTION_DIM, &DEVICE)?;
            params.push("actor.log_std", v.clone());
            Some(v)
        } else {
            None
        };
        Ok((Self { actor, critic, log_std }, params))
    }

    fn log_std_values(&self) -> Result<Vec<f32>, AgentError> {
        match &self.log_std {
            Some(v) => Ok(v.as_tensor().to_vec1::<f32>()?),
            None => Ok(Vec::new()),
        }
    }
}

impl Acting for Policy {
    fn values(&self, obs: &[Obs]) -> Result<Vec<f32>, AgentError> {
        Ok(self.critic.forward_rows(&flatten_obs(obs))?.into_iter().map(|row| row[0]).collect())
    }

    /// Actions for a batch of observations: sampled with `rng`, or greedy when `rng` is `None`.
    fn decide(&self, obs: &[Obs], rng: Option<&mut Rng>) -> Result<Decisions, AgentError> {
        let heads = self.actor.forward_rows(&flatten_obs(obs))?;
        let values = self.values(obs)?;
        let mut actions = Vec::with_capacity(obs.len());
        let mut log_probs = Vec::with_capacity(obs.len());
        let mut rng = rng;
        if self.log_std.is_some() {
            let log_std = self.log_std_values()?;
            for mean in &heads {
                let a = match rng.as_deref_mut() {
                    Some(r) => gaussian::sample(mean, &log_std, r),
                    None => mean.clone(),
                };
                log_probs.push(gaussian_log_prob(mean, &log_std, &a));
                actions.push(Action::Continuous([a[0], a[1]]));
            }
        } else {
            for logits in &heads {
                let probs = categorical::probs(logits);
                let a = match rng.as_deref_mut() {
                    Some(r) => categorical::sample(&probs, r),
                    None => categorical::argmax(logits),
                };
                log_probs.push(categorical_log_prob(logits, a));
                actions.push(Action::Discrete(a as u8));
            }
        }
        Ok(Decisions { actions, log_probs, values })
    }
}

/// The next piece of a rollout to collect elsewhere: `steps` steps of every shard's envs, the
/// last of the rollout when `finish`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct RolloutJob {
    pub steps: usize,
    pub finish: bool,
    pub shards: usize,
}

pub struct Ppo {
    config: PpoConfig,
    env_config: env::Config,
    policy: Policy,
    params: ParamSet,
    optimizer: Adam,
    /// `rollout_shards` shards of the envs, in env order.
    shards: Vec<Shard>,
    /// Threads the shards are collected on (natively; 1 in wasm).
    threads: usize,
    /// Segments collected elsewhere for the next [`Ppo::collect`], one per shard.
    supplied: Option<Vec<Segment>>,
    rng: Rng,
    act_rng: Rng,
    rollout: Rollout,
    /// The env's rewards of the rollout being collected: private, used only by `train_for`.
    env_rewards: Vec<f32>,
    env_steps: u64,
    updates: u64,
    last_stats: Option<UpdateStats>,
    diverged: super::DivergenceGuard,
}

impl Ppo {
    pub fn new(config: PpoConfig, env_config: env::Config, seed: u64) -> Result<Self, AgentError> {
        config.validate()?;
        let mut rng = Rng::new(seed);
        let mut init_rng = rng.split();
        let act_rng = rng.split();
        let env_seed = rng.next_u64();
        let (policy, params) = Policy::new(&config, &env_config, &mut init_rng)?;
        let optimizer = Adam::new(
            params.clone(),
            // SB3 builds PPO's Adam with eps = 1e-5.
            AdamConfig { lr: config.learning_rate, eps: 1e-5, max_grad_norm: Some(config.max_grad_norm), ..AdamConfig::default() },
        );
        let shards = if config.rollout_shards == 1 {
            vec![Shard { envs: ShardEnvs::Here(VecEnv::new(env_config.clone(), config.n_envs, env_seed)?), rng: None }]
        } else {
            let mut shards = Vec::with_capacity(config.rollout_shards);
            for m in shard::shard_sizes(config.n_envs, config.rollout_shards) {
                let mut shard_rng = rng.split();
                let seed = shard_rng.next_u64();
                shards.push(Shard { envs: ShardEnvs::Here(VecEnv::new(env_config.clone(), m, seed)?), rng: Some(shard_rng) });
            }
            shards
        };
        Ok(Self {
            rollout: Rollout::new(config.n_envs, config.n_steps),
            env_rewards: Vec::with_capacity(config.n_envs * config.n_steps),
            config,
            env_config,
            policy,
            params,
            optimizer,
            threads: default_threads(shards.len()),
            shards,
            supplied: None,
            rng,
            act_rng,
            env_steps: 0,
            updates: 0,
            last_stats: None,
            diverged: super::DivergenceGuard::default(),
        })
    }

    pub fn config(&self) -> &PpoConfig {
        &self.config
    }

    pub fn params(&self) -> &ParamSet {
        &self.params
    }

    pub fn env_steps(&self) -> u64 {
        self.env_steps
    }

    pub fn updates(&self) -> u64 {
        self.updates
    }

    pub fn last_stats(&self) -> Option<UpdateStats> {
        self.last_stats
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

    /// Steps all envs with the current policy until the rollout is full or about `max_env_steps`
    /// env steps were taken (at least one step of every env). Returns the episodes that ended.
    /// Segments given by [`Ppo::supply_segments`] are taken in instead of stepping here.
    pub fn collect(&mut self, max_env_steps: u64) -> Result<Vec<EpisodeSummary>, AgentError> {
        self.diverged.check()?;
        let segments = match self.supplied.take() {
            Some(segments) => segments,
            None => {
                let Some(job) = self.next_job(max_env_steps) else { return Ok(Vec::new()) };
                self.collect_here(job)?
            }
        };
        Ok(self.absorb(segments))
    }

    /// The steps per env the next collection takes for about `max_env_steps` env steps; `None`
    /// when the rollout is full.
    fn next_job(&self, max_env_steps: u64) -> Option<RolloutJob> {
        let n = self.config.n_envs as u64;
        let left = (self.config.n_steps - self.rollout.len() / self.config.n_envs) as u64;
        if left == 0 {
            return None;
        }
        let steps = max_env_steps.div_ceil(n).clamp(1, left);
        Some(RolloutJob { steps: steps as usize, finish: steps == left, shards: self.shards.len() })
    }

    fn collect_here(&mut self, job: RolloutJob) -> Result<Vec<Segment>, AgentError> {
        let RolloutJob { steps, finish, .. } = job;
        if let [Shard { rng: None, .. }] = self.shards.as_slice() {
            let envs = self.shards[0].here(&self.env_config)?;
            return Ok(vec![collect_segment(&self.policy, envs, &mut self.rng, steps, finish)?]);
        }
        shard::collect_all(&self.policy, &mut self.shards, &self.env_config, steps, finish, self.threads)
    }

    /// Appends one segment per shard to the rollout: step by step, the shards' envs in order.
    fn absorb(&mut self, segments: Vec<Segment>) -> Vec<EpisodeSummary> {
        let n = self.config.n_envs as u64;
        let steps = segments[0].part.n_steps;
        let start = self.env_steps;
        let mut episodes = Vec::new();
        let mut ended = vec![0usize; segments.len()];
        let r = &mut self.rollout;
        for t in 0..steps {
            for seg in &segments {
                let (p, m) = (&seg.part, seg.part.n_envs);
                let at = t * m..(t + 1) * m;
                r.obs.extend_from_slice(&p.obs[at.clone()]);
                r.actions.extend_from_slice(&p.actions[at.clone()]);
                r.log_probs.extend_from_slice(&p.log_probs[at.clone()]);
                r.values.extend_from_slice(&p.values[at.clone()]);
                r.dones.extend_from_slice(&p.dones[at.clone()]);
                r.timeout_values.extend_from_slice(&p.timeout_values[at.clone()]);
                self.env_rewards.extend_from_slice(&seg.rewards[at]);
            }
            let at_env_step = start + (t as u64 + 1) * n;
            for (seg, next) in segments.iter().zip(&mut ended) {
                while let Some(e) = seg.episodes.get(*next).filter(|e| e.t == t) {
                    episodes.push(EpisodeSummary { ret: e.ret, len: e.len, outcome: e.outcome, at_env_step });
                    *next += 1;
                }
            }
        }
        if segments[0].finish {
            r.last_values = segments.iter().flat_map(|s| s.part.last_values.iter().copied()).collect();
        }
        self.env_steps += steps as u64 * n;
        for (shard, seg) in self.shards.iter_mut().zip(segments) {
            if let Some(end) = seg.end {
                shard.moved_on(end);
            }
        }
        episodes
    }

    /// Sets the threads the shards are collected on natively (default: one per shard, at most
    /// one per core); the rollout does not depend on it. Ignored in wasm.
    pub fn set_threads(&mut self, threads: usize) {
        self.threads = threads.max(1);
    }

    pub fn shard_count(&self) -> usize {
        self.shards.len()
    }

    /// The next piece of the rollout for shards collected elsewhere (for about `max_env_steps`
    /// env steps): `None` with a single shard, which is collected here, or a full rollout.
    pub fn rollout_job(&self, max_env_steps: u64) -> Option<RolloutJob> {
        if self.shards.len() < 2 || self.supplied.is_some() || self.finished() {
            return None;
        }
        self.next_job(max_env_steps)
    }

    /// The acting weights for a [`RemoteShard`] (safetensors, the checkpoint's tensor names).
    pub fn policy_bytes(&self) -> Result<Vec<u8>, AgentError> {
        Ok(checkpoint::save_params(&self.params, &Metadata::new())?)
    }

    /// What builds shard `k` elsewhere ([`RemoteShard::new`]): its state ([`ShardState::to_bytes`])
    /// with the header keys `ppo` (hyperparameters) and `env` (env config).
    pub fn shard_spec(&self, k: usize) -> Result<Vec<u8>, AgentError> {
        let shard = self.shards.get(k).ok_or_else(|| AgentError::Unsupported(format!("no shard {k} of {}", self.shards.len())))?;
        let rng = shard.rng.clone().ok_or_else(|| AgentError::Unsupported("a single shard is collected by the learner".into()))?;
        let mut meta = Metadata::new();
        meta.insert("ppo".into(), serde_json::to_string(&self.config).expect("config serialises"));
        meta.insert("env".into(), serde_json::to_string(&self.env_config).expect("config serialises"));
        ShardState { rng, envs: shard.replay_state() }.to_bytes_with(meta)
    }

    /// Hands in one segment per shard, collected elsewhere for `steps` steps (the `steps` of
    /// [`Ppo::rollout_job`]); the next [`Ppo::collect`] appends them. All are checked first: on
    /// any error nothing is kept.
    pub fn supply_segments(&mut self, steps: usize, segments: &[&[u8]]) -> Result<(), AgentError> {
        let job = self.next_job(steps as u64 * self.config.n_envs as u64);
        let job = job.filter(|j| j.steps == steps && self.shards.len() > 1).ok_or_else(|| {
            AgentError::Unsupported(format!("no rollout piece of {steps} steps to take in"))
        })?;
        if segments.len() != self.shards.len() {
            return Err(AgentError::Unsupported(format!("{} segments for {} shards", segments.len(), self.shards.len())));
        }
        let mut parsed = Vec::with_capacity(segments.len());
        for (k, (bytes, shard)) in segments.iter().zip(&self.shards).enumerate() {
            let seg = Segment::from_bytes(bytes, shard.len(), steps, self.env_config.continuous)
                .map_err(|e| AgentError::Unsupported(format!("segment of shard {k}: {e}")))?;
            if seg.finish != job.finish || seg.end.is_none() {
                return Err(AgentError::Unsupported(format!("segment of shard {k} does not end where the rollout does")));
            }
            parsed.push(seg);
        }
        self.supplied = Some(parsed);
        Ok(())
    }

    /// Learns from the full rollout with the given per-step rewards (same order as the rollout),
    /// then clears the rollout. PPO passes the env's rewards; GAIL its discriminator's.
    pub fn update(&mut self, rewards: &[f32]) -> Result<UpdateStats, AgentError> {
        self.diverged.check()?;
        let r = &self.rollout;
        if !r.is_full() {
            return Err(AgentError::Unsupported(format!(
                "PPO update needs a full rollout ({} of {} steps collected)",
                r.len(),
                r.n_envs * r.n_steps
            )));
        }
        if rewards.len() != r.len() {
            return Err(AgentError::Unsupported(format!(
                "PPO update got {} rewards for a rollout of {} steps",
                rewards.len(),
                r.len()
            )));
        }
        if let Some(i) = rewards.iter().position(|x| !x.is_finite()) {
            let update = self.updates + 1;
            let what = format!("reward {i} of the rollout is {}", rewards[i]);
            return Err(self.diverged.trip(update, what));
        }
        let c = self.config.clone();
        let gamma = c.gamma as f32;
        let rewards: Vec<f32> = rewards.iter().zip(&r.timeout_values).map(|(rw, tv)| rw + gamma * tv).collect();
        let (advantages, returns) = compute_gae(&rewards, &r.values, &r.dones, &r.last_values, gamma, c.gae_lambda as f32);

        let lr = super::learning_rate_at(c.learning_rate, c.anneal_lr, self.env_steps, c.total_steps);
        self.optimizer.set_lr(lr);

        let explained_variance = explained_variance(&r.values, &returns);
        let mut metrics = Metrics::default();
        let len = r.len();
        for _ in 0..c.n_epochs {
            let order = permutation(len, &mut self.rng);
            for chunk in order.chunks(c.batch_size) {
                let m = self.minibatch_step(chunk, &advantages, &returns)?;
                for (name, value) in m {
                    metrics.add(name, value);
                }
            }
        }
        self.rollout.clear();
        self.env_rewards.clear();
        let mean = |k: &str| metrics.mean(k).unwrap_or(0.0);
        let stats = UpdateStats {
            loss: mean("loss"),
            policy_loss: mean("policy_loss"),
            value_loss: mean("value_loss"),
            entropy: mean("entropy"),
            approx_kl: mean("approx_kl"),
            clip_fraction: mean("clip_fraction"),
            explained_variance,
            grad_norm: mean("grad_norm"),
            learning_rate: lr,
            minibatches: (c.n_epochs * len.div_ceil(c.batch_size)) as u32,
        };
        self.last_stats = Some(stats);
        Ok(stats)
    }

    /// One gradient step on the rollout entries `idx`.
    fn minibatch_step(
        &mut self,
        idx: &[usize],
        advantages: &[f32],
        returns: &[f32],
    ) -> Result<[(&'static str, f32); 7], AgentError> {
        let c = &self.config;
        let r = &self.rollout;
        let b = idx.len();
        let obs = Tensor::from_vec(flatten_obs(idx.iter().map(|&i| &r.obs[i])), (b, OBS_DIM), &DEVICE)?;
        let old_log_probs = Tensor::from_vec(idx.iter().map(|&i| r.log_probs[i]).collect::<Vec<_>>(), b, &DEVICE)?;
        let mut adv: Vec<f32> = idx.iter().map(|&i| advantages[i]).collect();
        if c.normalize_advantage && b > 1 {
            normalize(&mut adv);
        }
        let adv = Tensor::from_vec(adv, b, &DEVICE)?;
        let returns = Tensor::from_vec(idx.iter().map(|&i| returns[i]).collect::<Vec<_>>(), b, &DEVICE)?;

        // log pi(a|s) and entropy under the current policy.
        let head = self.policy.actor.forward(&obs)?;
        let (log_probs, entropy) = match &self.policy.log_std {
            None => {
                let actions: Vec<u32> = idx.iter().map(|&i| discrete_index(r.actions[i])).collect();
                let actions = Tensor::from_vec(actions, (b, 1), &DEVICE)?;
                let all = categorical::log_probs_all(&head)?;
                let lp = all.gather(&actions, 1)?.squeeze(1)?;
                let ent = (all.exp()? * &all)?.sum(D::Minus1)?.neg()?.mean_all()?;
                (lp, ent)
            }
            Some(log_std) => {
                let actions: Vec<f32> = idx.iter().flat_map(|&i| continuous_values(r.actions[i])).collect();
                let actions = Tensor::from_vec(actions, (b, CONT_ACTION_DIM), &DEVICE)?;
                let lp = gaussian::log_prob(&head, log_std.as_tensor(), &actions)?;
                (lp, gaussian::entropy(log_std.as_tensor())?)
            }
        };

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
            Some(clip) => {
                let old = Tensor::from_vec(idx.iter().map(|&i| r.values[i]).collect::<Vec<_>>(), b, &DEVICE)?;
                (&old + (values - &old)?.clamp(-clip as f32, clip as f32)?)?
            }
        };
        let value_loss = (returns - values)?.sqr()?.mean_all()?;

        let loss = ((&policy_loss + (&value_loss * c.vf_coef)?)? - (&entropy * c.ent_coef)?)?;
        let step = match self.optimizer.backward_step(&loss) {
            Ok(step) => step,
            Err(e) => return Err(self.diverge(e)),
        };
        self.updates += 1;

        let ratios = ratio.to_vec1::<f32>()?;
        let log_ratios = log_ratio.to_vec1::<f32>()?;
        let clip = self.config.clip_range as f32;
        let approx_kl = ratios.iter().zip(&log_ratios).map(|(r, lr)| (r - 1.0) - lr).sum::<f32>() / b as f32;
        let clip_fraction = ratios.iter().filter(|r| (*r - 1.0).abs() > clip).count() as f32 / b as f32;
        Ok([
            ("loss", loss.to_scalar::<f32>()?),
            ("policy_loss", policy_loss.to_scalar::<f32>()?),
            ("value_loss", value_loss.to_scalar::<f32>()?),
            ("entropy", entropy.to_scalar::<f32>()?),
            ("approx_kl", approx_kl),
            ("clip_fraction", clip_fraction),
            ("grad_norm", step.grad_norm),
        ])
    }

    fn diverge(&mut self, e: NnError) -> AgentError {
        self.diverged.network_error(self.updates + 1, e)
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
        let mut episodes = Vec::new();
        let mut metrics = Metrics::default();
        let start = self.env_steps;
        while !self.finished() && (self.env_steps == start || self.env_steps - start < budget) {
            let left = budget.saturating_sub(self.env_steps - start);
            episodes.extend(self.collect(left)?);
            if self.rollout.is_full() {
                let rewards = std::mem::take(&mut self.env_rewards);
                let stats = self.update(&rewards)?;
                self.env_rewards = rewards;
                self.env_rewards.clear();
                for (name, value) in [
                    ("loss", stats.loss),
                    ("policy_loss", stats.policy_loss),
                    ("value_loss", stats.value_loss),
                    ("entropy", stats.entropy),
                    ("approx_kl", stats.approx_kl),
                    ("clip_fraction", stats.clip_fraction),
                    ("explained_variance", stats.explained_variance),
                    ("grad_norm", stats.grad_norm),
                ] {
                    metrics.add(name, value);
                }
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
            episodes: Vec::new(),
            metrics: Default::default(),
            epsilon: None,
            entropy: self.last_stats.map(|s| s.entropy),
            learning_rate: self.last_stats.map(|s| s.learning_rate).unwrap_or(self.config.learning_rate),
            finished: self.finished(),
            ..Progress::default()
        }
    }

    fn act(&mut self, obs: &Obs, greedy: bool) -> Result<Action, AgentError> {
        let mut rng = std::mem::replace(&mut self.act_rng, Rng::new(0));
        let decided = self.policy.decide(std::slice::from_ref(obs), if greedy { None } else { Some(&mut rng) });
        self.act_rng = rng;
        Ok(clip_action(decided?.actions[0]))
    }

    fn policy_view(&self, obs: &Obs) -> Result<PolicyView, AgentError> {
        let head = self.policy.actor.forward_rows(obs)?.remove(0);
        let value = self.policy.values(std::slice::from_ref(obs))?[0];
        if self.env_config.continuous {
            let std: Vec<f32> = self.policy.log_std_values()?.iter().map(|l| l.exp()).collect();
            Ok(PolicyView {
                action: clip_action(Action::Continuous([head[0], head[1]])),
                q_values: None,
                action_probs: None,
                action_mean: Some(head),
                action_std: Some(std),
                value: Some(value),
            })
        } else {
            Ok(PolicyView {
                action: Action::Discrete(categorical::argmax(&head) as u8),
                q_values: None,
                action_probs: Some(categorical::probs(&head)),
                action_mean: None,
                action_std: None,
                value: Some(value),
            })
        }
    }

    fn weights(&self) -> &crate::nn::ParamSet {
        &self.params
    }

    fn rollout_ppo(&mut self) -> Option<&mut Ppo> {
        Some(self)
    }

    /// State tensors: `state.adam.policy.{m,v}.*` and the rollout being collected,
    /// `state.rollout.*` with its env rewards `state.env_rewards`; JSON: `rng`, `act_rng`,
    /// `counters`, `last_stats`, `diverged`, `envs`; with several shards `shard_rngs` and
    /// `shards.{k}.envs` instead of `envs`.
    fn save_state(&self) -> Result<Vec<u8>, AgentError> {
        let mut w = StateWriter::new();
        self.write_state(&mut w);
        w.write(self, &self.params)
    }

    fn restore_state(&mut self, bytes: &[u8]) -> Result<(), AgentError> {
        let r = StateReader::new(bytes, self)?;
        r.weights(&self.params)?;
        self.read_state(&r)
    }
}

impl Ppo {
    /// Everything of [`Agent::save_state`] but the weights, for an agent that drives a PPO (GAIL).
    pub(crate) fn write_state(&self, w: &mut StateWriter) {
        w.adam("policy", &self.optimizer, &self.params);
        w.rollout("rollout", &self.rollout);
        w.floats("env_rewards", &[self.env_rewards.len()], &self.env_rewards);
        w.value("rng", &self.rng);
        w.value("act_rng", &self.act_rng);
        w.value("counters", &[self.env_steps, self.updates]);
        w.value("last_stats", &self.last_stats);
        w.value("diverged", &self.diverged);
        if let [shard] = self.shards.as_slice() {
            w.replay("envs", &shard.replay_state());
        } else {
            let rngs: Vec<Option<Rng>> = self.shards.iter().map(|s| s.rng.clone()).collect();
            w.value("shard_rngs", &rngs);
            for (k, shard) in self.shards.iter().enumerate() {
                w.replay(&format!("shards.{k}.envs"), &shard.replay_state());
            }
        }
    }

    /// What [`write_state`](Self::write_state) wrote, into this PPO (its weights apart).
    pub(crate) fn read_state(&mut self, r: &StateReader) -> Result<(), AgentError> {
        r.adam("policy", &mut self.optimizer, &self.params)?;
        r.rollout("rollout", &mut self.rollout, self.env_config.continuous)?;
        self.env_rewards = r.floats("env_rewards", &[self.rollout.len()])?;
        self.rng = r.value("rng")?;
        self.act_rng = r.value("act_rng")?;
        [self.env_steps, self.updates] = r.value("counters")?;
        self.last_stats = r.value("last_stats")?;
        self.diverged = r.value("diverged")?;
        if self.shards.len() == 1 {
            self.shards[0].envs = ShardEnvs::Here(r.envs("envs", &self.env_config)?);
        } else {
            let rngs: Vec<Option<Rng>> = r.value("shard_rngs")?;
            if rngs.len() != self.shards.len() || rngs.iter().any(Option::is_none) {
                return Err(AgentError::Checkpoint(CheckpointError::Metadata {
                    key: "state.shard_rngs".into(),
                    reason: format!("{} RNGs for {} shards", rngs.iter().flatten().count(), self.shards.len()),
                }));
            }
            let sizes = shard::shard_sizes(self.config.n_envs, self.shards.len());
            let mut shards = Vec::with_capacity(sizes.len());
            for (k, (rng, m)) in rngs.into_iter().zip(sizes).enumerate() {
                let key = format!("shards.{k}.envs");
                let envs = r.envs(&key, &self.env_config)?;
                if envs.len() != m {
                    return Err(AgentError::Checkpoint(CheckpointError::Metadata {
                        key: format!("state.{key}"),
                        reason: format!("{} envs, shard {k} has {m}", envs.len()),
                    }));
                }
                shards.push(Shard { envs: ShardEnvs::Here(envs), rng });
            }
            self.shards = shards;
        }
        self.supplied = None;
        Ok(())

    }
}

fn discrete_index(a: Action) -> u32 {
    match a {
        Action::Discrete(i) => i as u32,
        Action::Continuous(_) => unreachable!("a discrete PPO only stores discrete actions"),
    }
}

fn continuous_values(a: Action) -> [f32; CONT_ACTION_DIM] {
    match a {
        Action::Continuous(v) => v,
        Action::Discrete(_) => unreachable!("a continuous PPO only stores continuous actions"),
    }
}

/// log softmax(logits)[a], in f64 like the sampling probabilities.
fn categorical_log_prob(logits: &[f32], a: usize) -> f32 {
    let max = logits.iter().cloned().fold(f32::NEG_INFINITY, f32::max) as f64;
    let log_sum = logits.iter().map(|&l| (l as f64 - max).exp()).sum::<f64>().ln();
    (logits[a] as f64 - max - log_sum) as f32
}

fn gaussian_log_prob(mean: &[f32], log_std: &[f32], a: &[f32]) -> f32 {
    const HALF_LN_2PI: f64 = 0.918_938_533_204_672_8;
    let mut sum = 0.0f64;
    for ((&m, &ls), &x) in mean.iter().zip(log_std).zip(a) {
        let z = (x as f64 - m as f64) / (ls as f64).exp();
        sum += -0.5 * z * z - ls as f64 - HALF_LN_2PI;
    }
    sum as f32
}

/// 1 - Var(y - pred) / Var(y), NaN when the returns do not vary (as CleanRL reports it).
fn explained_variance(pred: &[f32], y: &[f32]) -> f32 {
    let var = |xs: &mut dyn Iterator<Item = f64>| {
        let v: Vec<f64> = xs.collect();
        let mean = v.iter().sum::<f64>() / v.len().max(1) as f64;
        v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len().max(1) as f64
    };
    let var_y = var(&mut y.iter().map(|&x| x as f64));
    if var_y == 0.0 {
        return f32::NAN;
    }
    let var_residual = var(&mut y.iter().zip(pred).map(|(&a, &b)| a as f64 - b as f64));
    (1.0 - var_residual / var_y) as f32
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

/// One thread per shard, at most one per core (natively).
fn default_threads(shards: usize) -> usize {
    #[cfg(not(target_arch = "wasm32"))]
    return shards.min(std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1));
    #[cfg(target_arch = "wasm32")]
    return shards.min(1);
}

/// One shard of a PPO rollout collected away from its learner (a Web Worker in the page): built
/// from [`Ppo::shard_spec`], it is sent the current weights ([`Ppo::policy_bytes`]) each time and
/// returns its segment, which [`Ppo::supply_segments`] takes in.
pub struct RemoteShard {
    policy: Policy,
    params: ParamSet,
    envs: VecEnv,
    rng: Rng,
    n_steps: usize,
    continuous: bool,
}

impl RemoteShard {
    pub fn new(spec: &[u8]) -> Result<Self, AgentError> {
        let reader = Reader::new(spec)?;
        let config: PpoConfig = reader.metadata_json("ppo")?;
        config.validate()?;
        let env_config: env::Config = reader.metadata_json("env")?;
        env_config.validate()?;
        let state = ShardState::from_bytes(spec, env_config.continuous)?;
        let envs = VecEnv::from_replay(env_config.clone(), &state.envs)?;
        // The weights come with every segment; these initial ones are never acted on.
        let (policy, params) = Policy::new(&config, &env_config, &mut Rng::new(0))?;
        Ok(Self { policy, params, envs, rng: state.rng, n_steps: config.n_steps, continuous: env_config.continuous })
    }

    pub fn continuous(&self) -> bool {
        self.continuous
    }

    /// `steps` steps of the shard's envs with `weights` (see [`Ppo::policy_bytes`]), as the bytes
    /// of its segment ([`Segment::to_bytes`]) with the shard's state after it.
    pub fn collect(&mut self, weights: &[u8], steps: usize, finish: bool) -> Result<Vec<u8>, AgentError> {
        if steps == 0 || steps > self.n_steps {
            return Err(AgentError::Unsupported(format!("a segment has 1 to n_steps = {} steps, asked for {steps}", self.n_steps)));
        }
        checkpoint::load_params(&self.params, weights)?;
        let mut seg = collect_segment(&self.policy, &mut self.envs, &mut self.rng, steps, finish)?;
        seg.end = Some(ShardState { rng: self.rng.clone(), envs: self.envs.replay_state() });
        seg.to_bytes()
    }
}
