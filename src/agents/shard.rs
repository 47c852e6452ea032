//! An on-policy rollout collected in shards, so that one run can use more than one core.
//!
//! The `n_envs` envs of a rollout are split into K contiguous shards; each shard owns its envs and
//! the RNG its actions are sampled from, so given the current weights a shard can step anywhere: on
//! this thread, on another thread (natively, [`collect_all`]) or in another Web Worker (the page,
//! through [`Segment::to_bytes`] and [`Segment::from_bytes`]). Each shard returns a [`Segment`],
//! its part of the rollout, and the segments are put back together in shard order, env by env
//! within each step. Nothing in a shard depends on when the others run, so the rollout is the same
//! for a given K whatever the timing; K = 1 is the unsharded rollout, its actions drawn from the
//! agent's own RNG as before.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::{AgentError, Rollout};
use crate::env::{self, Action, OBS_DIM, Obs, Outcome, ReplayState, VecEnv};
use crate::nn::checkpoint::{self, CheckpointError, Reader, TensorData};
use crate::rng::Rng;

/// The policy's decision for a batch of observations.
pub struct Decisions {
    pub actions: Vec<Action>,
    pub log_probs: Vec<f32>,
    pub values: Vec<f32>,
}

/// What a shard needs of the policy: read-only, so every shard shares one copy of the weights.
pub trait Acting: Sync {
    /// Actions for a batch of observations, sampled with `rng` (greedy when `None`), with their
    /// log probabilities and the critic's values.
    fn decide(&self, obs: &[Obs], rng: Option<&mut Rng>) -> Result<Decisions, AgentError>;
    /// The critic's values of a batch of observations.
    fn values(&self, obs: &[Obs]) -> Result<Vec<f32>, AgentError>;
}

/// What the env is given: Gaussian actions are stored unclipped and clipped to [-1, 1] here.
pub fn clip_action(a: Action) -> Action {
    match a {
        Action::Continuous([x, y]) => Action::Continuous([x.clamp(-1.0, 1.0), y.clamp(-1.0, 1.0)]),
        discrete => discrete,
    }
}

/// The sizes of K contiguous shards of `n` envs: the first `n % k` one env larger.
pub fn shard_sizes(n: usize, k: usize) -> Vec<usize> {
    (0..k).map(|i| n / k + usize::from(i < n % k)).collect()
}

/// An episode that ended in a segment: at step `t` of the segment, in env `env` of the shard.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SegmentEpisode {
    pub t: usize,
    pub env: usize,
    pub ret: f32,
    pub len: u32,
    pub outcome: Outcome,
}

/// Where a shard stood after its segment: what the learner keeps of a shard that ran elsewhere,
/// for training-state checkpoints and to hand the shard on.
#[derive(Clone, Debug, PartialEq)]
pub struct ShardState {
    pub rng: Rng,
    pub envs: ReplayState,
}

/// One shard's part of a rollout.
#[derive(Clone, Debug)]
pub struct Segment {
    /// `n_steps` steps of the shard's `n_envs` envs, step-major as the rollout stores them;
    /// `last_values` are those after its last step when it `finish`es the rollout.
    pub part: Rollout,
    pub finish: bool,
    /// The env's rewards, in the same order.
    pub rewards: Vec<f32>,
    pub episodes: Vec<SegmentEpisode>,
    /// The shard's state after the segment, when it ran away from the learner.
    pub end: Option<ShardState>,
}

/// Steps `envs` `steps` times with `policy`, sampling with `rng`; `finish`: the segment completes
/// the rollout, so the values of the next observations are computed too.
pub fn collect_segment(
    policy: &dyn Acting,
    envs: &mut VecEnv,
    rng: &mut Rng,
    steps: usize,
    finish: bool,
) -> Result<Segment, AgentError> {
    let n = envs.len();
    let mut seg = Segment { part: Rollout::new(n, steps), finish, rewards: Vec::with_capacity(n * steps), episodes: Vec::new(), end: None };
    let r = &mut seg.part;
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
            seg.rewards.push(s.step.reward);
            if let Some(end) = &s.episode {
                seg.episodes.push(SegmentEpisode { t, env: e, ret: end.ret, len: end.len, outcome: end.outcome });
            }
        }
    }
    if finish {
        r.last_values = policy.values(envs.obs())?;
    }
    Ok(seg)
}

/// A shard's envs: here, or away (stepping elsewhere), as the state they were left in.
pub enum ShardEnvs {
    Here(VecEnv),
    Away(ReplayState),
}

/// One shard of a sharded rollout.
pub struct Shard {
    pub envs: ShardEnvs,
    /// The RNG its actions are drawn from; `None` for the one shard of K = 1, which draws from
    /// the agent's own RNG (the unsharded stream, shared with the minibatch order).
    pub rng: Option<Rng>,
}

impl Shard {
    pub fn len(&self) -> usize {
        match &self.envs {
            ShardEnvs::Here(v) => v.len(),
            ShardEnvs::Away(r) => r.episodes.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn replay_state(&self) -> ReplayState {
        match &self.envs {
            ShardEnvs::Here(v) => v.replay_state(),
            ShardEnvs::Away(r) => r.clone(),
        }
    }

    /// The shard's envs here, rebuilt from their replay state if they were away.
    pub fn here(&mut self, config: &env::Config) -> Result<&mut VecEnv, AgentError> {
        if let ShardEnvs::Away(replay) = &self.envs {
            self.envs = ShardEnvs::Here(VecEnv::from_replay(config.clone(), replay)?);
        }
        match &mut self.envs {
            ShardEnvs::Here(v) => Ok(v),
            ShardEnvs::Away(_) => unreachable!("brought here above"),
        }
    }

    /// Takes in a segment that ran elsewhere: from now on the shard is where that segment left it.
    pub fn moved_on(&mut self, end: ShardState) {
        self.envs = ShardEnvs::Away(end.envs);
        self.rng = Some(end.rng);
    }
}

/// Collects one segment of `steps` steps from every shard (K > 1: each shard with its own RNG),
/// on up to `threads` threads natively (contiguous groups of shards), in order in wasm.
pub fn collect_all(
    policy: &dyn Acting,
    shards: &mut [Shard],
    config: &env::Config,
    steps: usize,
    finish: bool,
    threads: usize,
) -> Result<Vec<Segment>, AgentError> {
    let one = |shard: &mut Shard| -> Result<Segment, AgentError> {
        let mut rng = shard.rng.take().expect("a shard of K > 1 owns its RNG");
        let seg = shard.here(config).and_then(|envs| collect_segment(policy, envs, &mut rng, steps, finish));
        shard.rng = Some(rng);
        seg
    };
    let threads = threads.clamp(1, shards.len().max(1));
    #[cfg(not(target_arch = "wasm32"))]
    if threads > 1 {
        let group = shards.len().div_ceil(threads);
        let results: Vec<Result<Vec<Segment>, AgentError>> = std::thread::scope(|scope| {
            let handles: Vec<_> = shards
                .chunks_mut(group)
                .map(|chunk| scope.spawn(move || chunk.iter_mut().map(one).collect::<Result<Vec<_>, _>>()))
                .collect();
            handles.into_iter().map(|h| h.join().expect("a rollout thread panicked")).collect()
        });
        let mut out = Vec::with_capacity(shards.len());
        for r in results {
            out.extend(r?);
        }
        return Ok(out);
    }
    let _ = threads;
    shards.iter_mut().map(one).collect()
}

fn bad(key: &str, reason: impl Into<String>) -> AgentError {
    AgentError::Checkpoint(CheckpointError::Metadata { key: key.into(), reason: reason.into() })
}

/// Actions as `[len, 2]` f32 rows, a discrete action in the first column.
pub fn action_rows(actions: &[Action]) -> TensorData {
    let rows: Vec<f32> = actions
        .iter()
        .flat_map(|a| match *a {
            Action::Discrete(d) => [f32::from(d), 0.0],
            Action::Continuous(c) => c,
        })
        .collect();
    TensorData::f32(&[actions.len(), 2], &rows)
}

/// The actions of rows written by [`action_rows`]; `name` is the tensor's, for errors.
pub fn actions_from_rows(name: &str, rows: &[f32], continuous: bool) -> Result<Vec<Action>, AgentError> {
    rows.chunks_exact(2)
        .map(|a| {
            if continuous {
                Ok(Action::Continuous([a[0], a[1]]))
            } else if a[0] >= 0.0 && (a[0] as usize) < env::N_DISCRETE_ACTIONS && a[0].fract() == 0.0 && a[1] == 0.0 {
                Ok(Action::Discrete(a[0] as u8))
            } else {
                Err(bad(name, format!("[{}, {}] is not a discrete action", a[0], a[1])))
            }
        })
        .collect()
}

fn read_actions(reader: &Reader, name: &str, len: usize, continuous: bool) -> Result<Vec<Action>, AgentError> {
    actions_from_rows(name, &reader.f32(name, &[len, 2])?, continuous)
}

#[derive(Serialize, Deserialize)]
struct SavedShard {
    rng: Rng,
    seed: u64,
    episodes: Vec<u64>,
    lengths: Vec<usize>,
}

/// Metadata key of a segment's JSON.
const SEGMENT_KEY: &str = "segment";
/// Metadata key of a shard's state.
const SHARD_KEY: &str = "shard";

#[derive(Serialize, Deserialize)]
struct SegmentHeader {
    n_envs: usize,
    steps: usize,
    finish: bool,
    episodes: Vec<SegmentEpisode>,
}

fn shard_tensors(state: &ShardState, metadata: &mut checkpoint::Metadata) -> (String, TensorData) {
    let lengths = state.envs.actions.iter().map(Vec::len).collect();
    let rows: Vec<Action> = state.envs.actions.iter().flatten().copied().collect();
    let saved = SavedShard { rng: state.rng.clone(), seed: state.envs.seed, episodes: state.envs.episodes.clone(), lengths };
    metadata.insert(SHARD_KEY.into(), serde_json::to_string(&saved).expect("plain data serialises"));
    ("shard.actions".into(), action_rows(&rows))
}

/// Caps what a reader allocates from lengths it was told: a shard has at most 256 envs, and an
/// episode in flight has fewer actions than the env's time limit.
const MAX_REPLAYED_ACTIONS: usize = 256 * 100_000;

fn read_shard(reader: &Reader, continuous: bool) -> Result<ShardState, AgentError> {
    let saved: SavedShard = reader.metadata_json(SHARD_KEY)?;
    if saved.lengths.len() != saved.episodes.len() {
        return Err(bad(SHARD_KEY, format!("{} lengths for {} envs", saved.lengths.len(), saved.episodes.len())));
    }
    let total = saved.lengths.iter().try_fold(0usize, |a, &l| a.checked_add(l)).filter(|&t| t <= MAX_REPLAYED_ACTIONS);
    let total = total.ok_or_else(|| bad(SHARD_KEY, "too many recorded actions"))?;
    let mut rows = read_actions(reader, "shard.actions", total, continuous)?.into_iter();
    let actions = saved.lengths.iter().map(|&l| rows.by_ref().take(l).collect()).collect();
    Ok(ShardState { rng: saved.rng, envs: ReplayState { seed: saved.seed, episodes: saved.episodes, actions } })
}

impl ShardState {
    /// Safetensors bytes: `shard.actions` `[len, 2]` (every env's actions since its reset, env
    /// after env) and the header key `shard` (RNG, env seed, episode indices, action counts).
    pub fn to_bytes(&self) -> Result<Vec<u8>, AgentError> {
        self.to_bytes_with(checkpoint::Metadata::new())
    }

    /// [`ShardState::to_bytes`] with more header keys.
    pub fn to_bytes_with(&self, mut metadata: checkpoint::Metadata) -> Result<Vec<u8>, AgentError> {
        let tensor = shard_tensors(self, &mut metadata);
        Ok(checkpoint::write(&[tensor], &metadata)?)
    }

    pub fn from_bytes(bytes: &[u8], continuous: bool) -> Result<Self, AgentError> {
        let reader = Reader::new(bytes)?;
        read_shard(&reader, continuous)
    }
}

impl Segment {
    /// Safetensors bytes: `obs` `[len, 8]`, `actions` `[len, 2]`, `log_probs`, `values`,
    /// `timeout_values`, `rewards`, `dones` (0 or 1) `[len]`, `last_values` `[n_envs]` when the
    /// segment finishes the rollout, the shard's state after it (see [`ShardState::to_bytes`]),
    /// and the header key `segment` (sizes and the episodes that ended).
    pub fn to_bytes(&self) -> Result<Vec<u8>, AgentError> {
        let r = &self.part;
        let len = r.len();
        let flat: Vec<f32> = r.obs.iter().flatten().copied().collect();
        let dones: Vec<f32> = r.dones.iter().map(|&d| f32::from(u8::from(d))).collect();
        let mut tensors = vec![
            ("obs".to_string(), TensorData::f32(&[len, OBS_DIM], &flat)),
            ("actions".to_string(), action_rows(&r.actions)),
            ("log_probs".to_string(), TensorData::f32(&[len], &r.log_probs)),
            ("values".to_string(), TensorData::f32(&[len], &r.values)),
            ("timeout_values".to_string(), TensorData::f32(&[len], &r.timeout_values)),
            ("rewards".to_string(), TensorData::f32(&[len], &self.rewards)),
            ("dones".to_string(), TensorData::f32(&[len], &dones)),
        ];
        if self.finish {
            tensors.push(("last_values".to_string(), TensorData::f32(&[r.n_envs], &r.last_values)));
        }
        let mut metadata = BTreeMap::new();
        let header = SegmentHeader { n_envs: r.n_envs, steps: r.n_steps, finish: self.finish, episodes: self.episodes.clone() };
        metadata.insert(SEGMENT_KEY.to_string(), serde_json::to_string(&header).expect("plain data serialises"));
        if let Some(end) = &self.end {
            tensors.push(shard_tensors(end, &mut metadata));
        }
        Ok(checkpoint::write(&tensors, &metadata)?)
    }

    /// Reads a segment of `n_envs` envs and `steps` steps back, refusing any other size.
    pub fn from_bytes(bytes: &[u8], n_envs: usize, steps: usize, continuous: bool) -> Result<Self, AgentError> {
        let reader = Reader::new(bytes)?;
        let header: SegmentHeader = reader.metadata_json(SEGMENT_KEY)?;
        if header.n_envs != n_envs || header.steps != steps {
            return Err(bad(
                SEGMENT_KEY,
                format!("{} envs x {} steps, expected {n_envs} x {steps}", header.n_envs, header.steps),
            ));
        }
        if let Some(e) = header.episodes.iter().find(|e| e.t >= steps || e.env >= n_envs) {
            return Err(bad(SEGMENT_KEY, format!("an episode ends at step {} of env {}, outside the segment", e.t, e.env)));
        }
        if header.episodes.windows(2).any(|w| (w[0].t, w[0].env) >= (w[1].t, w[1].env)) {
            return Err(bad(SEGMENT_KEY, "episodes are not in step and env order"));
        }
        let len = n_envs * steps;
        let obs = reader.f32("obs", &[len, OBS_DIM])?.chunks(OBS_DIM).map(|c| c.try_into().expect("OBS_DIM wide")).collect();
        let dones = reader.f32("dones", &[len])?;
        if let Some(i) = dones.iter().position(|&d| d != 0.0 && d != 1.0) {
            return Err(bad("dones", format!("entry {i} is {}, not 0 or 1", dones[i])));
        }
        let end = if reader.metadata().contains_key(SHARD_KEY) { Some(read_shard(&reader, continuous)?) } else { None };
        let part = Rollout {
            n_envs,
            n_steps: steps,
            obs,
            actions: read_actions(&reader, "actions", len, continuous)?,
            log_probs: reader.f32("log_probs", &[len])?,
            values: reader.f32("values", &[len])?,
            dones: dones.into_iter().map(|d| d == 1.0).collect(),
            timeout_values: reader.f32("timeout_values", &[len])?,
            last_values: if header.finish { reader.f32("last_values", &[n_envs])? } else { vec![0.0; n_envs] },
        };
        Ok(Segment { part, finish: header.finish, rewards: reader.f32("rewards", &[len])?, episodes: header.episodes, end })
    }
}
