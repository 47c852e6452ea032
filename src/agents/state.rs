//! Training-state checkpoints: everything a run needs to go on exactly where it stopped, so that
//! training N steps, saving, loading and training M more gives the same weights, bit for bit, as
//! training N + M straight.
//!
//! # Format
//! One safetensors file: the agent's weights under their usual names (so the file flies and
//! evaluates like a weights-only checkpoint, and carries the same header keys, see
//! `crate::agents`), plus
//! - tensors under `state.` (`crate::nn::checkpoint::STATE_PREFIX`), named by each agent:
//!   `state.<net>.<param>` for other networks (DQN's target), `state.adam.<net>.m.<param>` and
//!   `.v.<param>` for optimiser moments, and agent buffers such as `state.replay.obs`;
//! - a header key `state`: JSON with the agent's record (a struct of named counters, RNG states,
//!   flags and the divergence guard, one key a field, see [`StateWriter::record`]), the metadata
//!   of its buffers, and the in-flight episodes of the vectorised envs (each env's episode index
//!   and the actions taken since its reset, replayed on load: the env is deterministic);
//! - a header key `state_digest`: an FNV-1a hash of every state tensor and of the text of
//!   `agent`, `config`, `env` and `state`, so an edited or truncated file is refused.
//!
//! Loading builds a fresh agent from the header (name, hyperparameters, env) and restores into
//! it; on any error nothing is kept, so the caller's agent is untouched.
//!
//! An agent declares its state in [`Agent::write_state`] and [`Agent::read_state`]: its record and
//! its named tensors. [`save`] and [`restore`] are the rest, once for all agents: the header, the
//! weights and the digest.
//!
//! Files written before the records had names hold some fields as JSON arrays of unnamed numbers
//! (`counters: [env_steps, updates]`, BC's `losses` and `flags`): a record's fields are declared in
//! that order, and serde reads a struct from an array by position, so those files load as before.

use std::rc::Rc;

use serde::Serialize;
use serde::de::DeserializeOwned;

use super::{Agent, AgentError, Rollout, checkpoint_metadata};
use crate::demos::{Episode, Source};
use crate::env::{Action, Config, Obs, ReplayState, VecEnv};
use crate::nn::checkpoint::{self, CheckpointError, Reader, STATE_PREFIX, TensorData};
use crate::nn::optim::Adam;
use crate::nn::{DEVICE, ParamSet};

/// Header key of the state JSON.
pub const STATE_KEY: &str = "state";
/// Header key of the digest over the state tensors and the text of the header keys that decide
/// what is rebuilt ([`DIGESTED`]).
pub const DIGEST_KEY: &str = "state_digest";
const DIGESTED: [&str; 4] = ["agent", "config", "env", STATE_KEY];

#[derive(Serialize, serde::Deserialize)]
struct SavedEnvs {
    seed: u64,
    episodes: Vec<u64>,
    lengths: Vec<usize>,
}

fn bad(key: &str, reason: impl Into<String>) -> AgentError {
    AgentError::Checkpoint(CheckpointError::Metadata { key: key.into(), reason: reason.into() })
}

/// FNV-1a, 64 bit: detects edits (not an adversary: the file is the user's own).
#[derive(Clone, Copy)]
struct Digest(u64);

impl Digest {
    fn new() -> Self {
        Digest(0xcbf2_9ce4_8422_2325)
    }
    fn feed(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
}

fn param_values(params: &ParamSet) -> Result<Vec<(String, Vec<usize>, Vec<f32>)>, AgentError> {
    params
        .iter()
        .map(|p| Ok((p.name.clone(), p.var.dims().to_vec(), p.var.as_tensor().flatten_all()?.to_vec1::<f32>()?)))
        .collect()
}

/// Weights and the whole training state of `agent` in one file ([`Agent::save_state`]).
pub fn save<A: Agent + ?Sized>(agent: &A) -> Result<Vec<u8>, AgentError> {
    let mut w = StateWriter::new();
    agent.write_state(&mut w)?;
    w.write(agent, agent.weights())
}

/// A [`save`]d file into `agent` ([`Agent::restore_state`]): checked whole first, then the weights
/// and the rest of the state.
pub fn restore<A: Agent + ?Sized>(agent: &mut A, bytes: &[u8]) -> Result<(), AgentError> {
    let r = StateReader::new(bytes, agent)?;
    r.weights(agent.weights())?;
    agent.read_state(&r)
}

/// The counters of an agent that counts env steps and updates (PPO, DQN).
#[derive(Clone, Copy, Debug, Serialize, serde::Deserialize)]
pub struct Counters {
    pub env_steps: u64,
    pub updates: u64,
}

/// Collects an agent's state, then writes it with its weights.
pub struct StateWriter {
    tensors: Vec<(String, TensorData)>,
    json: serde_json::Map<String, serde_json::Value>,
    /// Put before every name written (see [`nested`](Self::nested)).
    prefix: String,
}

impl Default for StateWriter {
    fn default() -> Self {
        Self::new()
    }
}

impl StateWriter {
    pub fn new() -> Self {
        Self { tensors: Vec::new(), json: serde_json::Map::new(), prefix: String::new() }
    }

    /// Writes what `f` writes under `<scope>.`: the state of a learner inside another (GAIL's
    /// generator and BC start), whose own names would clash with the outer agent's.
    pub fn nested<T>(&mut self, scope: &str, f: impl FnOnce(&mut Self) -> T) -> T {
        let inner = format!("{}{scope}.", self.prefix);
        let outer = std::mem::replace(&mut self.prefix, inner);
        let out = f(self);
        self.prefix = outer;
        out
    }

    /// An agent's record: a struct of named counters, RNG states, flags and its divergence guard,
    /// each field a key of the state JSON (read back whole by [`StateReader::record`]).
    pub fn record<T: Serialize>(&mut self, record: &T) {
        let serde_json::Value::Object(fields) = serde_json::to_value(record).expect("plain data serialises to JSON") else {
            panic!("a state record is a struct with named fields");
        };
        for (key, value) in fields {
            self.json.insert(format!("{}{key}", self.prefix), value);
        }
    }

    /// A value of the state JSON.
    pub fn value<T: Serialize + ?Sized>(&mut self, key: &str, value: &T) {
        self.json.insert(format!("{}{key}", self.prefix), serde_json::to_value(value).expect("plain data serialises to JSON"));
    }

    pub fn floats(&mut self, name: &str, shape: &[usize], values: &[f32]) {
        self.tensors.push((format!("{STATE_PREFIX}{}{name}", self.prefix), TensorData::f32(shape, values)));
    }

    pub fn ints(&mut self, name: &str, values: &[i64]) {
        self.tensors.push((format!("{STATE_PREFIX}{}{name}", self.prefix), TensorData::i64(&[values.len()], values)));
    }

    /// Raw bytes (a checkpoint inside the state, DAgger's policy expert) as `state.<name>`, i64
    /// words of 8 little-endian bytes, and their length as JSON `<name>.len`.
    pub fn bytes(&mut self, name: &str, bytes: &[u8]) {
        let words: Vec<i64> = bytes
            .chunks(8)
            .map(|c| {
                let mut w = [0u8; 8];
                w[..c.len()].copy_from_slice(c);
                i64::from_le_bytes(w)
            })
            .collect();
        self.ints(name, &words);
        self.value(&format!("{name}.len"), &bytes.len());
    }

    /// Another network's parameters (DQN's target net), as `state.<group>.<param>`.
    pub fn params(&mut self, group: &str, params: &ParamSet) -> Result<(), AgentError> {
        for (name, shape, values) in param_values(params)? {
            self.floats(&format!("{group}.{name}"), &shape, &values);
        }
        Ok(())
    }

    /// An optimiser's moments and step count, for the parameters it updates.
    pub fn adam(&mut self, group: &str, adam: &Adam, params: &ParamSet) {
        let (m, v) = adam.moments();
        for ((p, m), v) in params.iter().zip(m).zip(v) {
            self.floats(&format!("adam.{group}.m.{}", p.name), &[m.len()], m);
            self.floats(&format!("adam.{group}.v.{}", p.name), &[v.len()], v);
        }
        self.value(&format!("adam.{group}.steps"), &adam.steps());
    }

    /// In-flight episodes of a vectorised env: JSON `<key>` (seed, episode indices, how many
    /// actions each env took since its reset) and the actions as `state.<key>.actions` rows (f32
    /// bits are kept exactly, which a JSON round trip does not promise).
    pub fn envs(&mut self, key: &str, envs: &VecEnv) {
        self.replay(key, &envs.replay_state());
    }

    /// Like [`StateWriter::envs`], from the envs' replay state (envs that are stepping elsewhere).
    pub fn replay(&mut self, key: &str, replay: &ReplayState) {
        let replay = replay.clone();
        let lengths: Vec<usize> = replay.actions.iter().map(Vec::len).collect();
        let rows: Vec<Action> = replay.actions.into_iter().flatten().collect();
        self.actions(&format!("{key}.actions"), &rows);
        self.value(key, &SavedEnvs { seed: replay.seed, episodes: replay.episodes, lengths });
    }

    /// Actions as `[len, 2]` f32 rows, a discrete action in the first column.
    pub fn action_rows(&mut self, name: &str, actions: &[Action]) {
        self.actions(name, actions);
    }

    fn actions(&mut self, name: &str, actions: &[Action]) {
        self.tensors.push((format!("{STATE_PREFIX}{}{name}", self.prefix), super::shard::action_rows(actions)));
    }

    /// The file: `agent`'s weights (`weights`) and header, and the state.
    pub fn write<A: Agent + ?Sized>(mut self, agent: &A, weights: &ParamSet) -> Result<Vec<u8>, AgentError> {
        let mut tensors: Vec<(String, TensorData)> = Vec::new();
        for (name, shape, values) in param_values(weights)? {
            tensors.push((name, TensorData::f32(&shape, &values)));
        }
        self.tensors.sort_by(|a, b| a.0.cmp(&b.0));
        let mut digest = Digest::new();
        for (name, t) in &self.tensors {
            digest.feed(name.as_bytes());
            digest.feed(&t.bytes);
        }
        let mut metadata = checkpoint_metadata(agent);
        metadata.insert(STATE_KEY.into(), serde_json::Value::Object(self.json).to_string());
        for key in DIGESTED {
            digest.feed(metadata[key].as_bytes());
        }
        tensors.append(&mut self.tensors);
        metadata.insert(DIGEST_KEY.into(), format!("\"{:016x}\"", digest.0));
        Ok(checkpoint::write(&tensors, &metadata)?)
    }
}

/// Reads a state file back, for the agent built from its header.
pub struct StateReader<'a> {
    /// Shared with the readers [`nested`](Self::nested) makes.
    reader: Rc<Reader<'a>>,
    json: Rc<serde_json::Map<String, serde_json::Value>>,
    /// Put before every name read (see [`nested`](Self::nested)).
    prefix: String,
}

impl<'a> StateReader<'a> {
    /// Checks that `bytes` is a state file for `agent` (same name, hyperparameters and env) whose
    /// digest matches, before anything is read.
    pub fn new<A: Agent + ?Sized>(bytes: &'a [u8], agent: &A) -> Result<Self, AgentError> {
        let header = super::check_checkpoint_agent(agent, bytes)?;
        if header.agent != agent.name() {
            return Err(AgentError::WrongAgent { expected: agent.name().into(), found: header.agent });
        }
        let reader = Reader::new(bytes)?;
        if !reader.metadata().contains_key(STATE_KEY) {
            return Err(AgentError::Unsupported(
                "this file holds weights only, no training state: it can be flown, evaluated or loaded as weights, not resumed".into(),
            ));
        }
        // The budget may change on resume (`--steps TOTAL`); every other hyperparameter must not.
        // Both sides are read over the defaults: a hyperparameter added since the file was saved
        // is missing from its header and at its default in the agent rebuilt from it.
        let same_config = agent.identity().config.same_but_budget(&header.config_json);
        if !same_config {
            return Err(bad("config", "the state was saved with other hyperparameters"));
        }
        if &header.env != agent.env_config() {
            return Err(bad("env", "the state was saved for another environment configuration"));
        }
        let recorded: Option<String> = reader.metadata_json(DIGEST_KEY).ok();
        let mut digest = Digest::new();
        for name in reader.names().into_iter().filter(|n| n.starts_with(STATE_PREFIX)) {
            digest.feed(name.as_bytes());
            digest.feed(reader.raw(&name)?);
        }
        for key in DIGESTED {
            digest.feed(reader.metadata().get(key).map(String::as_bytes).unwrap_or_default());
        }
        if recorded.as_deref() != Some(format!("{:016x}", digest.0).as_str()) {
            return Err(bad(STATE_KEY, "the training state does not match its digest: the file was edited or damaged"));
        }
        let json: serde_json::Map<String, serde_json::Value> = reader.metadata_json(STATE_KEY)?;
        Ok(Self { reader: Rc::new(reader), json: Rc::new(json), prefix: String::new() })
    }

    /// Reads under `<scope>.` what [`StateWriter::nested`] wrote there.
    pub fn nested<T>(&self, scope: &str, f: impl FnOnce(&Self) -> T) -> T {
        let prefix = format!("{}{scope}.", self.prefix);
        f(&Self { reader: Rc::clone(&self.reader), json: Rc::clone(&self.json), prefix })
    }

    /// The full name of a state tensor.
    fn tensor(&self, name: &str) -> String {
        format!("{STATE_PREFIX}{}{name}", self.prefix)
    }

    pub fn value<T: DeserializeOwned>(&self, key: &str) -> Result<T, AgentError> {
        let key = format!("{}{key}", self.prefix);
        let v = self.json.get(&key).ok_or_else(|| bad(STATE_KEY, format!("`{key}` is missing")))?;
        serde_json::from_value(v.clone()).map_err(|e| bad(STATE_KEY, format!("`{key}`: {e}")))
    }

    /// The record [`StateWriter::record`] wrote. A field that files saved before it existed lack
    /// reads as its default where the record says `#[serde(default)]`.
    pub fn record<T: DeserializeOwned>(&self) -> Result<T, AgentError> {
        let fields = self.json.iter().filter_map(|(key, value)| Some((key.strip_prefix(&self.prefix)?.to_string(), value.clone())));
        serde_json::from_value(serde_json::Value::Object(fields.collect()))
            .map_err(|e| bad(STATE_KEY, format!("the record `{}`: {e}", self.prefix.trim_end_matches('.'))))
    }

    pub fn floats(&self, name: &str, shape: &[usize]) -> Result<Vec<f32>, AgentError> {
        Ok(self.reader.f32(&self.tensor(name), shape)?)
    }

    /// The length of a 1-d state tensor (to size a buffer before reading it).
    pub fn len(&self, name: &str) -> Result<usize, AgentError> {
        let shape = self.reader.shape(&self.tensor(name))?;
        shape.first().copied().ok_or_else(|| bad(name, "expected a 1-d tensor"))
    }

    pub fn ints(&self, name: &str, len: usize) -> Result<Vec<i64>, AgentError> {
        Ok(self.reader.i64(&self.tensor(name), &[len])?)
    }

    /// The bytes saved by [`StateWriter::bytes`].
    pub fn bytes(&self, name: &str) -> Result<Vec<u8>, AgentError> {
        let len: usize = self.value(&format!("{name}.len"))?;
        let words = self.ints(name, len.div_ceil(8))?;
        let mut bytes: Vec<u8> = words.into_iter().flat_map(i64::to_le_bytes).collect();
        bytes.truncate(len);
        Ok(bytes)
    }

    /// The weights (the file's main tensors) into `params`.
    pub fn weights(&self, params: &ParamSet) -> Result<(), AgentError> {
        self.set(params, |name| name.to_string())
    }

    /// Another network's parameters saved by [`StateWriter::params`].
    pub fn params(&self, group: &str, params: &ParamSet) -> Result<(), AgentError> {
        self.set(params, |name| self.tensor(&format!("{group}.{name}")))
    }

    fn set(&self, params: &ParamSet, name_of: impl Fn(&str) -> String) -> Result<(), AgentError> {
        for p in params.iter() {
            let values = self.reader.f32(&name_of(&p.name), p.var.dims())?;
            p.var.set(&candle_core::Tensor::from_vec(values, p.var.dims(), &DEVICE)?)?;
        }
        Ok(())
    }

    pub fn adam(&self, group: &str, adam: &mut Adam, params: &ParamSet) -> Result<(), AgentError> {
        let mut first = Vec::new();
        let mut second = Vec::new();
        for p in params.iter() {
            let n = p.var.elem_count();
            first.push(self.floats(&format!("adam.{group}.m.{}", p.name), &[n])?);
            second.push(self.floats(&format!("adam.{group}.v.{}", p.name), &[n])?);
        }
        adam.restore(first, second, self.value(&format!("adam.{group}.steps"))?)?;
        Ok(())
    }

    /// A vectorised env with its in-flight episodes replayed.
    pub fn envs(&self, key: &str, config: &Config) -> Result<VecEnv, AgentError> {
        let saved: SavedEnvs = self.value(key)?;
        let total = saved.lengths.iter().try_fold(0usize, |a, &n| a.checked_add(n)).ok_or_else(|| bad(key, "action counts overflow"))?;
        let mut rows = self.actions(&format!("{key}.actions"), total, config.continuous)?.into_iter();
        let actions = saved.lengths.iter().map(|&n| rows.by_ref().take(n).collect()).collect();
        Ok(VecEnv::from_replay(config.clone(), &ReplayState { seed: saved.seed, episodes: saved.episodes, actions })?)
    }

    /// The rows saved by [`StateWriter::action_rows`].
    pub fn action_rows(&self, name: &str, continuous: bool) -> Result<Vec<Action>, AgentError> {
        let shape = self.reader.shape(&self.tensor(name))?;
        self.actions(name, shape.first().copied().unwrap_or(0), continuous)
    }

    fn actions(&self, name: &str, len: usize, continuous: bool) -> Result<Vec<Action>, AgentError> {
        super::shard::actions_from_rows(name, &self.floats(name, &[len, 2])?, continuous)
    }
}

impl StateWriter {
    /// A partly collected on-policy rollout, as `state.<key>.{obs,actions,log_probs,values,
    /// timeout_values,last_values}` (f32; actions as `[len, 2]` rows, a discrete action in the
    /// first column) and `state.<key>.dones` (i64).
    pub fn rollout(&mut self, key: &str, r: &Rollout) {
        let n = r.len();
        self.floats(&format!("{key}.obs"), &[n, crate::env::OBS_DIM], &obs_rows(&r.obs));
        self.actions(&format!("{key}.actions"), &r.actions);
        self.floats(&format!("{key}.log_probs"), &[n], &r.log_probs);
        self.floats(&format!("{key}.values"), &[n], &r.values);
        self.floats(&format!("{key}.timeout_values"), &[n], &r.timeout_values);
        self.floats(&format!("{key}.last_values"), &[r.last_values.len()], &r.last_values);
        self.ints(&format!("{key}.dones"), &r.dones.iter().map(|&d| i64::from(d)).collect::<Vec<_>>());
    }
}

impl StateReader<'_> {
    /// The rollout saved by [`StateWriter::rollout`], into `r` (empty, of the configured size).
    pub fn rollout(&self, key: &str, r: &mut Rollout, continuous: bool) -> Result<(), AgentError> {
        let n = self.len(&format!("{key}.log_probs"))?;
        if n >= r.n_envs * r.n_steps || n % r.n_envs != 0 {
            return Err(bad(key, format!("a partial rollout of {n} steps does not fit {} envs x {} steps", r.n_envs, r.n_steps)));
        }
        r.clear();
        r.obs = rows_obs(&self.floats(&format!("{key}.obs"), &[n, crate::env::OBS_DIM])?);
        r.actions = self.actions(&format!("{key}.actions"), n, continuous)?;
        r.log_probs = self.floats(&format!("{key}.log_probs"), &[n])?;
        r.values = self.floats(&format!("{key}.values"), &[n])?;
        r.timeout_values = self.floats(&format!("{key}.timeout_values"), &[n])?;
        r.last_values = self.floats(&format!("{key}.last_values"), &[r.n_envs])?;
        r.dones = self.ints(&format!("{key}.dones"), n)?.into_iter().map(|d| d != 0).collect();
        Ok(())
    }
}

/// What an episode of a buffer keeps beside its steps.
#[derive(Serialize, serde::Deserialize)]
struct SavedEpisode {
    source: String,
    seed: u64,
    len: usize,
    terminated: bool,
    truncated: bool,
    outcome: Option<crate::env::Outcome>,
}

impl StateWriter {
    /// A buffer of recorded episodes (GCSL's), as `state.<key>.{obs,rewards,final_obs}` (f32),
    /// `state.<key>.actions` rows, and JSON `<key>` (per episode: seed, length, how it ended).
    pub fn episodes<'e>(&mut self, key: &str, episodes: impl IntoIterator<Item = &'e Episode>) {
        let mut meta = Vec::new();
        let (mut obs, mut rewards, mut finals, mut actions) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for e in episodes {
            meta.push(SavedEpisode { source: e.source.to_string(), seed: e.seed, len: e.len(), terminated: e.terminated, truncated: e.truncated, outcome: e.outcome });
            obs.extend(obs_rows(&e.obs));
            rewards.extend_from_slice(&e.rewards);
            finals.extend_from_slice(&e.final_obs);
            actions.extend_from_slice(&e.actions);
        }
        let steps = rewards.len();
        self.floats(&format!("{key}.obs"), &[steps, crate::env::OBS_DIM], &obs);
        self.floats(&format!("{key}.rewards"), &[steps], &rewards);
        self.floats(&format!("{key}.final_obs"), &[meta.len(), crate::env::OBS_DIM], &finals);
        self.actions(&format!("{key}.actions"), &actions);
        self.value(key, &meta);
    }
}

impl StateReader<'_> {
    /// The episodes saved by [`StateWriter::episodes`], at most `max` of them.
    pub fn episodes(&self, key: &str, continuous: bool, max: usize) -> Result<Vec<Episode>, AgentError> {
        let meta: Vec<SavedEpisode> = self.value(key)?;
        if meta.len() > max {
            return Err(bad(key, format!("{} episodes, more than the buffer's {max}", meta.len())));
        }
        let steps = meta.iter().try_fold(0usize, |a, m| a.checked_add(m.len)).ok_or_else(|| bad(key, "episode lengths overflow"))?;
        let obs = self.floats(&format!("{key}.obs"), &[steps, crate::env::OBS_DIM])?;
        let rewards = self.floats(&format!("{key}.rewards"), &[steps])?;
        let finals = self.floats(&format!("{key}.final_obs"), &[meta.len(), crate::env::OBS_DIM])?;
        let actions = self.actions(&format!("{key}.actions"), steps, continuous)?;
        let mut at = 0;
        let mut out = Vec::with_capacity(meta.len());
        for (i, m) in meta.into_iter().enumerate() {
            let end = at + m.len;
            let source: Source = m.source.parse().map_err(|e: String| bad(key, e))?;
            out.push(Episode::from_source(
                source,
                m.seed,
                rows_obs(&obs[at * crate::env::OBS_DIM..end * crate::env::OBS_DIM]),
                actions[at..end].to_vec(),
                rewards[at..end].to_vec(),
                rows_obs(&finals[i * crate::env::OBS_DIM..(i + 1) * crate::env::OBS_DIM])[0],
                m.terminated,
                m.truncated,
                m.outcome,
            ));
            at = end;
        }
        Ok(out)
    }
}

/// Observations as rows for a state tensor, and back.
pub fn obs_rows(obs: &[Obs]) -> Vec<f32> {
    obs.iter().flat_map(|o| o.iter().copied()).collect()
}

pub fn rows_obs(values: &[f32]) -> Vec<Obs> {
    values.chunks_exact(crate::env::OBS_DIM).map(|c| c.try_into().expect("chunks of OBS_DIM")).collect()
}
