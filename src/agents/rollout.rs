//! Where PPO's rollout comes from: its envs, stepped with the acting policy pi_old.
//!
//! [`RolloutSource::Plain`] is the plain vectorised loop: all `n_envs` envs stepped together, the
//! actions drawn from the learner's own RNG (the stream its minibatch order also comes from), each
//! step appended straight to the rollout.
//!
//! [`RolloutSource::Sharded`] lets one run use more than one core. The envs are split into K
//! contiguous shards; each shard owns its envs and the RNG its actions are drawn from, so given the
//! current weights a shard can step anywhere: on this thread, on other threads (natively), or in
//! another Web Worker (the page: [`ShardedRollout`] hands out the pieces, a [`RemoteShard`] steps
//! them, `agents::shard` holds the bytes in between). Each shard returns its part of the rollout (a
//! [`Segment`]), and the parts are put back together in shard order, env by env within each step.
//! Nothing in a shard depends on when the others run, so the rollout is the same for a given K
//! whatever the timing; it is another run than the plain loop's, whose one stream of actions
//! cannot be split.
//!
//! The acting policy, [`ActorCritic`], lives here too: it is what every shard reads, and what a
//! rollout worker builds from a shard's spec (a [`Shape`]) without knowing the learner's config.

use candle_core::{D, Tensor, Var};
use serde::{Deserialize, Serialize};

use super::shard::{Segment, SegmentEpisode, ShardState, shard_sizes};
use super::state::{StateReader, StateWriter};
use super::{AgentError, PolicyView, Rollout, flatten_obs};
use crate::env::{self, Action, CONT_ACTION_DIM, Obs, ReplayState, VecEnv};
use crate::nn::checkpoint::{self, CheckpointError, Metadata, Reader};
use crate::nn::{Activation, DEVICE, Mlp, ParamSet, categorical, gaussian};
use crate::rng::Rng;

/// The policy's decision for a batch of observations.
pub struct Decisions {
    pub actions: Vec<Action>,
    pub log_probs: Vec<f32>,
    pub values: Vec<f32>,
}

/// What an [`ActorCritic`] is built from, here or in a rollout worker.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Shape {
    /// Layer widths from the observation to the actor's outputs (logits, or action means).
    pub actor: Vec<usize>,
    /// Layer widths from the observation to the value.
    pub critic: Vec<usize>,
    pub activation: Activation,
    /// The initial log std of a Gaussian policy (continuous actions); `None`: categorical.
    pub log_std: Option<f64>,
}

/// The actor-critic a rollout is collected with (pi_old and V_old), read-only while it acts, so
/// every shard shares one copy: actor and critic MLPs, and for the continuous lander a diagonal
/// Gaussian with a learned state-independent log std (actions are stored unclipped and clipped to
/// [-1, 1] for the env). Its tensor names: `actor.{i}.weight|bias`, `critic.{i}.weight|bias`,
/// `actor.log_std`.
pub struct ActorCritic {
    pub actor: Mlp,
    pub critic: Mlp,
    /// Continuous lander only.
    pub log_std: Option<Var>,
}

impl ActorCritic {
    /// The networks of `shape`, initialised from `init_rng` (actor first), and their params.
    pub fn new(shape: &Shape, init_rng: &mut Rng) -> Result<(Self, ParamSet), AgentError> {
        // Gains as in SB3/CleanRL: 0.01 keeps the first policy near uniform (or near zero mean).
        let actor = Mlp::new("actor", &shape.actor, shape.activation, 0.01, init_rng)?;
        let critic = Mlp::new("critic", &shape.critic, shape.activation, 1.0, init_rng)?;
        let mut params = ParamSet::new();
        params.extend(actor.params());
        params.extend(critic.params());
        let log_std = match shape.log_std {
            Some(init) => {
                let v = Var::from_vec(vec![init as f32; CONT_ACTION_DIM], CONT_ACTION_DIM, &DEVICE)?;
                params.push("actor.log_std", v.clone());
                Some(v)
            }
            None => None,
        };
        Ok((Self { actor, critic, log_std }, params))
    }

    /// The critic's values of a batch of observations.
    pub fn values(&self, obs: &[Obs]) -> Result<Vec<f32>, AgentError> {
        Ok(self.critic.forward_rows(&flatten_obs(obs))?.into_iter().map(|row| row[0]).collect())
    }

    fn log_std_values(&self) -> Result<Option<Vec<f32>>, AgentError> {
        Ok(self.log_std.as_ref().map(|v| v.as_tensor().to_vec1::<f32>()).transpose()?)
    }

    /// Actions for a batch of observations, sampled with `rng` (greedy when `None`), with their
    /// log probabilities and the critic's values.
    pub fn decide(&self, obs: &[Obs], mut rng: Option<&mut Rng>) -> Result<Decisions, AgentError> {
        let heads = self.actor.forward_rows(&flatten_obs(obs))?;
        let values = self.values(obs)?;
        let log_std = self.log_std_values()?;
        let mut actions = Vec::with_capacity(obs.len());
        let mut log_probs = Vec::with_capacity(obs.len());
        for head in &heads {
            if let Some(log_std) = &log_std {
                let a = match rng.as_deref_mut() {
                    Some(r) => gaussian::sample(head, log_std, r),
                    None => head.clone(),
                };
                log_probs.push(gaussian_log_prob(head, log_std, &a));
                actions.push(Action::Continuous([a[0], a[1]]));
            } else {
                let a = match rng.as_deref_mut() {
                    Some(r) => categorical::sample(&categorical::probs(head), r),
                    None => categorical::argmax(head),
                };
                log_probs.push(categorical_log_prob(head, a));
                actions.push(Action::Discrete(a as u8));
            }
        }
        Ok(Decisions { actions, log_probs, values })
    }

    /// log pi(a|s) of `actions` at the observations `obs` (`[b, OBS_DIM]`) and the mean entropy,
    /// as tensors the loss differentiates.
    pub fn log_probs_and_entropy(&self, obs: &Tensor, actions: &[Action]) -> Result<(Tensor, Tensor), AgentError> {
        let (head, b) = (self.actor.forward(obs)?, actions.len());
        Ok(match &self.log_std {
            None => {
                let index = |a: &Action| match *a {
                    Action::Discrete(i) => u32::from(i),
                    Action::Continuous(_) => unreachable!("a discrete policy only stores discrete actions"),
                };
                let actions = Tensor::from_vec(actions.iter().map(index).collect::<Vec<_>>(), (b, 1), &DEVICE)?;
                let all = categorical::log_probs_all(&head)?;
                let entropy = (all.exp()? * &all)?.sum(D::Minus1)?.neg()?.mean_all()?;
                (all.gather(&actions, 1)?.squeeze(1)?, entropy)
            }
            Some(log_std) => {
                let values = |a: &Action| match *a {
                    Action::Continuous(v) => v,
                    Action::Discrete(_) => unreachable!("a continuous policy only stores continuous actions"),
                };
                let actions = Tensor::from_vec(actions.iter().flat_map(values).collect::<Vec<_>>(), (b, CONT_ACTION_DIM), &DEVICE)?;
                (gaussian::log_prob(&head, log_std.as_tensor(), &actions)?, gaussian::entropy(log_std.as_tensor())?)
            }
        })
    }

    /// What the page's overlay shows at `obs`: the greedy action, the action probabilities or
    /// the Gaussian's mean and std, and the value.
    pub fn view(&self, obs: &Obs) -> Result<PolicyView, AgentError> {
        let head = self.actor.forward_rows(obs)?.remove(0);
        let value = Some(self.values(std::slice::from_ref(obs))?[0]);
        let Some(log_std) = self.log_std_values()? else { return Ok(PolicyView::of_logits(&head, value)) };
        Ok(PolicyView {
            action: clip_action(Action::Continuous([head[0], head[1]])),
            q_values: None,
            action_probs: None,
            action_mean: Some(head),
            action_std: Some(log_std.iter().map(|l| l.exp()).collect()),
            value,
        })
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

/// What the env is given: Gaussian actions are stored unclipped and clipped to [-1, 1] here.
pub fn clip_action(a: Action) -> Action {
    match a {
        Action::Continuous([x, y]) => Action::Continuous([x.clamp(-1.0, 1.0), y.clamp(-1.0, 1.0)]),
        discrete => discrete,
    }
}

/// The plain loop: steps `envs` `steps` times with `policy`, sampling with `rng`, and appends each
/// step to `r` and its env rewards to `rewards`; `finish`: the steps complete `r`, so the values of
/// the next observations are computed too. Returns the episodes that ended.
pub fn step_envs(
    policy: &ActorCritic,
    envs: &mut VecEnv,
    rng: &mut Rng,
    (steps, finish): (usize, bool),
    r: &mut Rollout,
    rewards: &mut Vec<f32>,
) -> Result<Vec<SegmentEpisode>, AgentError> {
    let n = envs.len();
    let mut episodes = Vec::new();
    for t in 0..steps {
        let obs: Vec<Obs> = envs.obs().to_vec();
        let decided = policy.decide(&obs, Some(rng))?;
        let env_actions: Vec<Action> = decided.actions.iter().map(|a| clip_action(*a)).collect();
        let stepped = envs.try_step(&env_actions).map_err(AgentError::from)?;

        // Time-limit cuts: bootstrap V(final observation), which needs one more critic pass.
        let cut: Vec<usize> = (0..n).filter(|&e| stepped[e].step.truncated && !stepped[e].step.terminated).collect();
        let mut timeout_values = vec![0.0f32; n];
        if !cut.is_empty() {
            let final_obs: Vec<Obs> = cut.iter().map(|&e| stepped[e].step.obs).collect();
            for (&e, v) in cut.iter().zip(policy.values(&final_obs)?) {
                timeout_values[e] = v;
            }
        }
        for (e, s) in stepped.iter().enumerate() {
            r.obs.push(obs[e]);
            r.actions.push(decided.actions[e]);
            r.log_probs.push(decided.log_probs[e]);
            r.values.push(decided.values[e]);
            r.dones.push(s.step.terminated || s.step.truncated);
            r.timeout_values.push(timeout_values[e]);
            rewards.push(s.step.reward);
            if let Some(end) = &s.episode {
                episodes.push(SegmentEpisode { t, env: e, ret: end.ret, len: end.len, outcome: end.outcome });
            }
        }
    }
    if finish {
        r.last_values = policy.values(envs.obs())?;
    }
    Ok(episodes)
}

/// The steps per env of the next piece of `r` for about `max_env_steps` env steps (at least one),
/// and whether they complete it; `None` when `r` is full.
pub fn next_piece(r: &Rollout, max_env_steps: u64) -> Option<(usize, bool)> {
    let left = (r.n_steps - r.len() / r.n_envs) as u64;
    if left == 0 {
        return None;
    }
    let steps = max_env_steps.div_ceil(r.n_envs as u64).clamp(1, left);
    Some((steps as usize, steps == left))
}

/// The envs a rollout is collected from (see the module docs).
pub enum RolloutSource {
    Plain(VecEnv),
    Sharded(Shards),
}

impl RolloutSource {
    /// The envs of rollout `r`. One shard: the plain loop over all of them, seeded with
    /// `env_seed`. More: that many shards, each with an RNG split off `rng` and its envs seeded
    /// from that RNG, collected with networks of `shape` (what a shard's spec tells a rollout
    /// worker to build).
    pub fn new(r: &Rollout, shards: usize, env: &env::Config, env_seed: u64, rng: &mut Rng, shape: &Shape) -> Result<Self, AgentError> {
        let n_envs = r.n_envs;
        if shards == 1 {
            return Ok(Self::Plain(VecEnv::new(env.clone(), n_envs, env_seed)?));
        }
        let mut all = Vec::with_capacity(shards);
        for m in shard_sizes(n_envs, shards) {
            let mut rng = rng.split();
            let seed = rng.next_u64();
            all.push(Shard { envs: ShardEnvs::Here(VecEnv::new(env.clone(), m, seed)?), rng });
        }
        let threads = default_threads(all.len());
        let mut spec = Metadata::new();
        spec.insert(SPEC_SHAPE.into(), serde_json::to_string(shape).expect("plain data serialises"));
        spec.insert(SPEC_N_STEPS.into(), r.n_steps.to_string());
        spec.insert(SPEC_ENV.into(), serde_json::to_string(env).expect("plain data serialises"));
        Ok(Self::Sharded(Shards { shards: all, threads, supplied: None, env: env.clone(), spec }))
    }

    /// The piece `(steps, finish)` of every env with `policy`, appended to `r` and its env rewards
    /// to `rewards`; the plain loop draws its actions from `rng`. Segments supplied from elsewhere
    /// are taken in instead of stepping here. Returns the episodes that ended, with their step in
    /// the piece and their env in the rollout.
    pub fn collect(
        &mut self,
        policy: &ActorCritic,
        rng: &mut Rng,
        piece: (usize, bool),
        r: &mut Rollout,
        rewards: &mut Vec<f32>,
    ) -> Result<Vec<SegmentEpisode>, AgentError> {
        match self {
            Self::Plain(envs) => step_envs(policy, envs, rng, piece, r, rewards),
            Self::Sharded(shards) => {
                let segments = match shards.supplied.take() {
                    Some(segments) => segments,
                    None => shards.collect_all(policy, piece)?,
                };
                Ok(shards.absorb(segments, r, rewards))
            }
        }
    }

    /// The envs' state (and with shards their RNGs): JSON `envs`, or `shard_rngs` and
    /// `shards.{k}.envs` (see [`StateWriter::replay`]).
    pub fn write_state(&self, w: &mut StateWriter) {
        match self {
            Self::Plain(envs) => w.envs("envs", envs),
            Self::Sharded(s) => {
                w.value("shard_rngs", &s.shards.iter().map(|s| Some(&s.rng)).collect::<Vec<_>>());
                for (k, shard) in s.shards.iter().enumerate() {
                    w.replay(&format!("shards.{k}.envs"), &shard.replay_state());
                }
            }
        }
    }

    /// What [`write_state`](Self::write_state) wrote, into a source of the same shard count.
    pub fn read_state(&mut self, r: &StateReader, env: &env::Config) -> Result<(), AgentError> {
        let s = match self {
            Self::Plain(envs) => {
                *envs = r.envs("envs", env)?;
                return Ok(());
            }
            Self::Sharded(s) => s,
        };
        let rngs: Vec<Option<Rng>> = r.value("shard_rngs")?;
        if rngs.len() != s.shards.len() || rngs.iter().any(Option::is_none) {
            let reason = format!("{} RNGs for {} shards", rngs.iter().flatten().count(), s.shards.len());
            return Err(bad("state.shard_rngs", reason));
        }
        let sizes: Vec<usize> = s.shards.iter().map(Shard::len).collect();
        let mut shards = Vec::with_capacity(sizes.len());
        for (k, (rng, m)) in rngs.into_iter().flatten().zip(sizes).enumerate() {
            let key = format!("shards.{k}.envs");
            let envs = r.envs(&key, env)?;
            if envs.len() != m {
                return Err(bad(&format!("state.{key}"), format!("{} envs, shard {k} has {m}", envs.len())));
            }
            shards.push(Shard { envs: ShardEnvs::Here(envs), rng });
        }
        s.shards = shards;
        s.supplied = None;
        Ok(())
    }
}

fn bad(key: &str, reason: impl Into<String>) -> AgentError {
    AgentError::Checkpoint(CheckpointError::Metadata { key: key.into(), reason: reason.into() })
}

/// One thread per shard, at most one per core (natively).
fn default_threads(shards: usize) -> usize {
    #[cfg(not(target_arch = "wasm32"))]
    return shards.min(std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1));
    #[cfg(target_arch = "wasm32")]
    return shards.min(1);
}

/// The shards of a sharded rollout, in env order.
pub struct Shards {
    shards: Vec<Shard>,
    /// Threads the shards are collected on (natively; 1 in wasm).
    threads: usize,
    /// Segments collected elsewhere for the next collection, one per shard.
    supplied: Option<Vec<Segment>>,
    env: env::Config,
    /// The header keys of every shard's spec.
    spec: Metadata,
}

/// One shard: its envs and the RNG its actions are drawn from.
struct Shard {
    envs: ShardEnvs,
    rng: Rng,
}

/// A shard's envs: here, or away (stepping elsewhere), as the state they were left in.
enum ShardEnvs {
    Here(VecEnv),
    Away(ReplayState),
}

impl Shard {
    fn len(&self) -> usize {
        match &self.envs {
            ShardEnvs::Here(v) => v.len(),
            ShardEnvs::Away(r) => r.episodes.len(),
        }
    }

    fn replay_state(&self) -> ReplayState {
        match &self.envs {
            ShardEnvs::Here(v) => v.replay_state(),
            ShardEnvs::Away(r) => r.clone(),
        }
    }

    /// One segment of the shard's envs, stepped here (rebuilt from their replay state if they
    /// were away).
    fn collect(&mut self, policy: &ActorCritic, env: &env::Config, (steps, finish): (usize, bool)) -> Result<Segment, AgentError> {
        if let ShardEnvs::Away(replay) = &self.envs {
            self.envs = ShardEnvs::Here(VecEnv::from_replay(env.clone(), replay)?);
        }
        let ShardEnvs::Here(envs) = &mut self.envs else { unreachable!("brought here above") };
        let mut seg = Segment::new(envs.len(), steps, finish);
        seg.episodes = step_envs(policy, envs, &mut self.rng, (steps, finish), &mut seg.part, &mut seg.rewards)?;
        Ok(seg)
    }
}

impl Shards {
    /// One segment from every shard, on up to `threads` threads natively (contiguous groups of
    /// shards), in order in wasm.
    fn collect_all(&mut self, policy: &ActorCritic, piece: (usize, bool)) -> Result<Vec<Segment>, AgentError> {
        let env = &self.env;
        let one = |shard: &mut Shard| shard.collect(policy, env, piece);
        let threads = self.threads.clamp(1, self.shards.len().max(1));
        #[cfg(not(target_arch = "wasm32"))]
        if threads > 1 {
            let group = self.shards.len().div_ceil(threads);
            let results: Vec<Result<Vec<Segment>, AgentError>> = std::thread::scope(|scope| {
                let handles: Vec<_> = self
                    .shards
                    .chunks_mut(group)
                    .map(|chunk| scope.spawn(move || chunk.iter_mut().map(one).collect::<Result<Vec<_>, _>>()))
                    .collect();
                handles.into_iter().map(|h| h.join().expect("a rollout thread panicked")).collect()
            });
            let mut out = Vec::with_capacity(self.shards.len());
            for r in results {
                out.extend(r?);
            }
            return Ok(out);
        }
        let _ = threads;
        self.shards.iter_mut().map(one).collect()
    }

    /// Appends one segment per shard to `r`: step by step, the shards' envs in order. A segment
    /// that ran elsewhere leaves its shard where it ended.
    fn absorb(&mut self, segments: Vec<Segment>, r: &mut Rollout, rewards: &mut Vec<f32>) -> Vec<SegmentEpisode> {
        let steps = segments[0].part.n_steps;
        let mut episodes = Vec::new();
        let mut ended = vec![0usize; segments.len()];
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
                rewards.extend_from_slice(&seg.rewards[at]);
            }
            let mut first_env = 0;
            for (seg, next) in segments.iter().zip(&mut ended) {
                while let Some(e) = seg.episodes.get(*next).filter(|e| e.t == t) {
                    episodes.push(SegmentEpisode { env: first_env + e.env, ..*e });
                    *next += 1;
                }
                first_env += seg.part.n_envs;
            }
        }
        if segments[0].finish {
            r.last_values = segments.iter().flat_map(|s| s.part.last_values.iter().copied()).collect();
        }
        for (shard, seg) in self.shards.iter_mut().zip(segments) {
            if let Some(end) = seg.end {
                shard.envs = ShardEnvs::Away(end.envs);
                shard.rng = end.rng;
            }
        }
        episodes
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

/// A rollout collected in shards, as an agent hands it out (`Agent::sharded_rollout`): to the
/// page's rollout workers, which step its shards, and to the CLI, which sets its threads.
pub struct ShardedRollout<'a> {
    pub(crate) shards: &'a mut Shards,
    /// The acting weights.
    pub(crate) params: &'a ParamSet,
    /// The rollout being collected.
    pub(crate) rollout: &'a Rollout,
    /// The run is over: no piece is handed out.
    pub(crate) finished: bool,
}

impl ShardedRollout<'_> {
    pub fn shard_count(&self) -> usize {
        self.shards.shards.len()
    }

    /// Envs of all shards together.
    pub fn n_envs(&self) -> usize {
        self.rollout.n_envs
    }

    /// Sets the threads the shards are collected on natively (default: one per shard, at most
    /// one per core); the rollout does not depend on it. Ignored in wasm.
    pub fn set_threads(&mut self, threads: usize) {
        self.shards.threads = threads.max(1);
    }

    /// The next piece of the rollout for shards collected elsewhere (for about `max_env_steps`
    /// env steps); `None` when the run is over, the rollout full or a piece is waiting to be used.
    pub fn job(&self, max_env_steps: u64) -> Option<RolloutJob> {
        if self.shards.supplied.is_some() || self.finished {
            return None;
        }
        let (steps, finish) = next_piece(self.rollout, max_env_steps)?;
        Some(RolloutJob { steps, finish, shards: self.shard_count() })
    }

    /// The acting weights for a [`RemoteShard`] (safetensors, the checkpoint's tensor names).
    pub fn policy_bytes(&self) -> Result<Vec<u8>, AgentError> {
        Ok(checkpoint::save_params(self.params, &Metadata::new())?)
    }

    /// What builds shard `k` elsewhere ([`RemoteShard::new`]): its state
    /// ([`ShardState::to_bytes`]) with the header keys `shape` (its networks, a [`Shape`]),
    /// `n_steps` (the rollout's steps per env) and `env` (env config).
    pub fn shard_spec(&self, k: usize) -> Result<Vec<u8>, AgentError> {
        let shards = &self.shards.shards;
        let shard = shards.get(k).ok_or_else(|| AgentError::Unsupported(format!("no shard {k} of {}", shards.len())))?;
        ShardState { rng: shard.rng.clone(), envs: shard.replay_state() }.to_bytes_with(self.shards.spec.clone())
    }

    /// Hands in one segment per shard, collected elsewhere for `steps` steps (the `steps` of
    /// [`job`](Self::job)); the next collection appends them. All are checked first: on any error
    /// nothing is kept.
    pub fn supply_segments(&mut self, steps: usize, segments: &[&[u8]]) -> Result<(), AgentError> {
        let piece = next_piece(self.rollout, steps as u64 * self.n_envs() as u64).filter(|&(s, _)| s == steps);
        let (_, finish) = piece.ok_or_else(|| AgentError::Unsupported(format!("no rollout piece of {steps} steps to take in")))?;
        let shards = &self.shards.shards;
        if segments.len() != shards.len() {
            return Err(AgentError::Unsupported(format!("{} segments for {} shards", segments.len(), shards.len())));
        }
        let mut parsed = Vec::with_capacity(segments.len());
        for (k, (bytes, shard)) in segments.iter().zip(shards).enumerate() {
            let seg = Segment::from_bytes(bytes, shard.len(), steps, self.shards.env.continuous)
                .map_err(|e| AgentError::Unsupported(format!("segment of shard {k}: {e}")))?;
            if seg.finish != finish || seg.end.is_none() {
                return Err(AgentError::Unsupported(format!("segment of shard {k} does not end where the rollout does")));
            }
            parsed.push(seg);
        }
        self.shards.supplied = Some(parsed);
        Ok(())
    }
}

/// Header keys of a shard's spec (see [`ShardedRollout::shard_spec`]).
const SPEC_SHAPE: &str = "shape";
const SPEC_N_STEPS: &str = "n_steps";
const SPEC_ENV: &str = "env";

/// One shard of a rollout collected away from its learner (a Web Worker in the page): built from
/// [`ShardedRollout::shard_spec`], it is sent the current weights
/// ([`ShardedRollout::policy_bytes`]) each time and returns its segment, which
/// [`ShardedRollout::supply_segments`] takes in.
pub struct RemoteShard {
    policy: ActorCritic,
    params: ParamSet,
    envs: VecEnv,
    rng: Rng,
    n_steps: usize,
    continuous: bool,
}

impl RemoteShard {
    pub fn new(spec: &[u8]) -> Result<Self, AgentError> {
        let reader = Reader::new(spec)?;
        let shape: Shape = reader.metadata_json(SPEC_SHAPE)?;
        let n_steps: usize = reader.metadata_json(SPEC_N_STEPS)?;
        let env_config: env::Config = reader.metadata_json(SPEC_ENV)?;
        env_config.validate()?;
        if shape.log_std.is_some() != env_config.continuous {
            return Err(bad(SPEC_SHAPE, "the policy's action space is not the env's"));
        }
        let state = ShardState::from_bytes(spec, env_config.continuous)?;
        let envs = VecEnv::from_replay(env_config.clone(), &state.envs)?;
        // The weights come with every segment; these initial ones are never acted on.
        let (policy, params) = ActorCritic::new(&shape, &mut Rng::new(0))?;
        Ok(Self { policy, params, envs, rng: state.rng, n_steps, continuous: env_config.continuous })
    }

    pub fn continuous(&self) -> bool {
        self.continuous
    }

    /// `steps` steps of the shard's envs with `weights` (see [`ShardedRollout::policy_bytes`]), as
    /// the bytes of its segment ([`Segment::to_bytes`]) with the shard's state after it.
    pub fn collect(&mut self, weights: &[u8], steps: usize, finish: bool) -> Result<Vec<u8>, AgentError> {
        if steps == 0 || steps > self.n_steps {
            return Err(AgentError::Unsupported(format!("a segment has 1 to n_steps = {} steps, asked for {steps}", self.n_steps)));
        }
        checkpoint::load_params(&self.params, weights)?;
        let mut seg = Segment::new(self.envs.len(), steps, finish);
        seg.episodes = step_envs(&self.policy, &mut self.envs, &mut self.rng, (steps, finish), &mut seg.part, &mut seg.rewards)?;
        seg.end = Some(ShardState { rng: self.rng.clone(), envs: self.envs.replay_state() });
        seg.to_bytes()
    }
}
