//! The bytes a rollout's shards travel in (see `agents::rollout`): a shard's state
//! ([`ShardState`], what builds it elsewhere), and its part of the rollout ([`Segment`], what it
//! sends back), both as safetensors; and the `[len, 2]` action rows that the training state
//! files use too.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::{AgentError, Rollout};
use crate::env::{self, Action, OBS_DIM, Outcome, ReplayState};
use crate::nn::checkpoint::{self, CheckpointError, Reader, TensorData};
use crate::rng::Rng;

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

impl Segment {
    /// An empty segment of `steps` steps of `n_envs` envs, to be stepped into.
    pub fn new(n_envs: usize, steps: usize, finish: bool) -> Self {
        Segment { part: Rollout::new(n_envs, steps), finish, rewards: Vec::with_capacity(n_envs * steps), episodes: Vec::new(), end: None }
    }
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
