//! The one shape shared by all the agents, and the pieces they share.
//!
//! Every agent is an [`Agent`]: it says once who it is ([`Agent::identity`]: its registry name,
//! hyperparameters and env; the rest of what the trait asks about it are default methods over
//! that), is built from a hyperparameter struct (declared one line per hyperparameter with
//! [`hyperparams::hyperparameters!`]: serde, documented defaults, bounds;
//! [`validate`](DqnConfig::validate) before anything is allocated), trained in bounded chunks by
//! [`Agent::train_for`] so a Web Worker can report, pause, resume and stop between chunks, queried
//! by [`Agent::act`] and [`Agent::policy_view`], and checkpointed to safetensors bytes.
//!
//! There is no clock in here: a chunk reports work done (env steps, updates); the caller divides
//! by its own clock for steps/s.
//!
//! Agents by name (the CLI's `--agent`, the page's menu) are the [`registry`]: `dqn`, `ddqn` (the
//! DQN agent with `double_q = true`: Double DQN is a flag of one algorithm, not a second file),
//! `ppo`, `bc`, `gail`, `gcsl`, `dagger`, each with its label, description, hyperparameter docs and bounds.
//! [`build_agent`] makes any of them from a name and a JSON config; [`load_agent`] rebuilds one
//! from a checkpoint alone, [`resume`] from a training-state file exactly where it stopped.
//!
//! What only some agents can do is a small capability trait the base trait hands out, so no
//! caller names an agent: [`Agent::goal_command`] ([`GoalCommand`]: a commandable goal, GCSL's)
//! and [`Agent::corrections`] ([`Corrections`]: rounds from a person's take-overs and a policy
//! expert, DAgger's). What a front end decides per agent (the score that picks the best
//! checkpoint, a round's length, an expert's set-up) is the agent's [`registry`] entry.
//!
//! # Checkpoint format
//! Safetensors bytes; tensor names are the networks' parameter names (e.g. `q.0.weight`,
//! `actor.2.bias`, see each agent). Header metadata, every value JSON:
//! - `format`: `"lunar-lab/1"`
//! - `agent`: the agent's name, e.g. `"ppo"`, `"ddqn"`
//! - `config`: the agent's hyperparameters (its config struct)
//! - `env`: the environment's `Config`
//! - `progress`: `{"env_steps": n, "updates": n}` at the time of saving
//!
//! [`Agent::save`] writes weights only: a loaded agent acts exactly as saved and can continue
//! training with a fresh optimiser. [`Agent::save_state`] adds the whole training state to the
//! same file (tensors under `state.` and header keys `state`, `state_digest`; see [`state`]), so
//! [`resume`] continues bit for bit, for every agent; such a file also loads as weights.
//!
//! # Shared pieces
//! [`Rollout`] and [`compute_gae`] (on-policy data, used by PPO and through it by GAIL),
//! [`Metrics`] (per-chunk loss averages), [`RecentReturns`], the validation helpers, and
//! `crate::eval` for evaluation ([`Agent::evaluate`] runs it; `crate::session` drives training).

pub mod bc;
pub mod dagger;
pub mod dqn;
pub mod gail;
pub mod gcsl;
pub mod hyperparams;
pub mod ppo;
pub mod rollout;
pub mod shard;
pub mod registry;
pub mod state;
pub mod sum_tree;
pub mod update_stats;

use std::collections::{BTreeMap, VecDeque};

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::env::{self, Action, EnvError, Obs, Outcome};
use crate::eval::{self, EvalPoint, Stats};
use crate::nn::NnError;
use crate::nn::ParamSet;
use crate::nn::checkpoint::{CheckpointError, Metadata, Reader, load_params, save_params};

pub use bc::{Bc, BcConfig};
pub use dagger::{Dagger, DaggerConfig};
pub use dqn::{Dqn, DqnConfig};
pub use gail::{Gail, GailConfig};
pub use gcsl::{Gcsl, GcslConfig};
pub use hyperparams::ConfigJson;
pub use ppo::{Ppo, PpoConfig};
pub use registry::{AGENT_NAMES, AgentInfo, REGISTRY};

/// Checkpoint format tag, bumped when tensor names or metadata change incompatibly.
pub const CHECKPOINT_FORMAT: &str = "lunar-lab/1";

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AgentKind {
    /// DQN and Double DQN (`DqnConfig::double_q`).
    Dqn,
    Ppo,
    Bc,
    Gail,
    Gcsl,
    Dagger,
}

impl AgentKind {
    pub const ALL: [AgentKind; 6] =
        [AgentKind::Dqn, AgentKind::Ppo, AgentKind::Bc, AgentKind::Gail, AgentKind::Gcsl, AgentKind::Dagger];

    pub fn name(self) -> &'static str {
        match self {
            AgentKind::Dqn => "dqn",
            AgentKind::Ppo => "ppo",
            AgentKind::Bc => "bc",
            AgentKind::Gail => "gail",
            AgentKind::Gcsl => "gcsl",
            AgentKind::Dagger => "dagger",
        }
    }
}

/// Maps a user-facing name to its kind (`ddqn` is the DQN agent with `double_q` on).
pub fn kind_from_name(name: &str) -> Result<AgentKind, AgentError> {
    Ok(registry::info(name)?.kind)
}

// ---------------------------------------------------------------------------------------------
// Errors and validation

/// A hyperparameter that cannot work, named, with the reason.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("invalid {agent} hyperparameter `{field}`: {reason}")]
pub struct ConfigError {
    pub agent: &'static str,
    pub field: &'static str,
    pub reason: String,
}

#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("environment: {0}")]
    Env(#[from] EnvError),
    #[error("checkpoint: {0}")]
    Checkpoint(#[from] CheckpointError),
    #[error("network: {0}")]
    Nn(NnError),
    /// The NaN/inf guard fired: training is stopped for good and the weights are those after the
    /// last update that was entirely finite.
    #[error("training diverged at update {update}: {what}; training stopped, the last good weights are kept")]
    Diverged { update: u64, what: String },
    #[error("unknown agent `{0}` (expected one of {names})", names = AGENT_NAMES.join(", "))]
    UnknownAgent(String),
    #[error("config JSON: {0}")]
    ConfigJson(String),
    #[error("checkpoint is for agent `{found}`, not `{expected}`")]
    WrongAgent { expected: String, found: String },
    #[error("{0}")]
    Unsupported(String),
}

/// The NaN/inf guard's memory, shared by every agent: the first non-finite loss, gradient or
/// reward stops training for good, so later `train_for` calls keep failing and the weights stay
/// those of the last finite update.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct DivergenceGuard(Option<(u64, String)>);

impl DivergenceGuard {
    /// Fails if training has diverged before.
    pub fn check(&self) -> Result<(), AgentError> {
        match &self.0 {
            Some((update, what)) => Err(AgentError::Diverged { update: *update, what: what.clone() }),
            None => Ok(()),
        }
    }

    /// Records that `update` met a non-finite `what`, and returns the error to report.
    pub fn trip(&mut self, update: u64, what: String) -> AgentError {
        self.0 = Some((update, what.clone()));
        AgentError::Diverged { update, what }
    }

    /// Turns a network error met during `update` into the agent's error; a non-finite value trips the guard.
    pub fn network_error(&mut self, update: u64, e: NnError) -> AgentError {
        match e {
            NnError::NonFinite { what } => self.trip(update, what),
            other => AgentError::Nn(other),
        }
    }
}

impl From<NnError> for AgentError {
    fn from(e: NnError) -> Self {
        AgentError::Nn(e)
    }
}

impl From<candle_core::Error> for AgentError {
    fn from(e: candle_core::Error) -> Self {
        AgentError::Nn(NnError::from(e))
    }
}

/// Helpers for the checks a config writes by hand (rules between fields; the bounds of single
/// fields are checked from their declaration, see [`hyperparams`]): each names the agent and
/// field so the message says what to change.
pub mod check {
    use super::ConfigError;

    fn err(agent: &'static str, field: &'static str, reason: String) -> Result<(), ConfigError> {
        Err(ConfigError { agent, field, reason })
    }

    pub fn non_zero(agent: &'static str, field: &'static str, v: u64) -> Result<(), ConfigError> {
        if v == 0 {
            return err(agent, field, "must be at least 1, got 0".into());
        }
        Ok(())
    }

    /// A relation between two fields, e.g. a batch no larger than the buffer it is drawn from.
    pub fn that(agent: &'static str, field: &'static str, ok: bool, reason: impl FnOnce() -> String) -> Result<(), ConfigError> {
        if ok { Ok(()) } else { err(agent, field, reason()) }
    }
}

/// Reads hyperparameters from JSON over a base config: keys present in `json` replace the base's,
/// absent keys keep the base's value, unknown keys are an error (a typo must not pass silently).
pub fn config_from_json<T: Serialize + DeserializeOwned>(base: &T, json: &str) -> Result<T, AgentError> {
    let bad = |e: serde_json::Error| AgentError::ConfigJson(e.to_string());
    let mut merged = serde_json::to_value(base).map_err(bad)?;
    let overlay: serde_json::Value = serde_json::from_str(json).map_err(bad)?;
    let serde_json::Value::Object(fields) = overlay else {
        return Err(AgentError::ConfigJson("expected a JSON object of hyperparameters".into()));
    };
    let target = merged.as_object_mut().expect("config structs serialise to objects");
    for (k, v) in fields {
        target.insert(k, v);
    }
    serde_json::from_value(merged).map_err(bad)
}

// ---------------------------------------------------------------------------------------------
// The agent shape

/// What a chunk of work counts in.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WorkUnit {
    /// Environment steps (DQN, PPO, GAIL, GCSL).
    #[default]
    EnvSteps,
    /// Gradient updates (BC, which never touches the environment while training; DAgger, whose
    /// flights are between fits).
    Updates,
}

/// One finished training episode.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeSummary {
    /// Environment return (always the env's reward, also for GAIL which trains on another).
    pub ret: f32,
    pub len: u32,
    pub outcome: Outcome,
    /// Env steps done by the agent when this episode ended (x axis of learning curves).
    pub at_env_step: u64,
}

/// The outcome of one `train_for` chunk.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Progress {
    /// Work done so far and planned, in `unit`.
    pub done: u64,
    pub total: u64,
    pub unit: WorkUnit,
    pub env_steps: u64,
    pub updates: u64,
    /// Episodes finished during this chunk.
    pub episodes: Vec<EpisodeSummary>,
    /// Means over this chunk's updates, by name (`loss`, `value_loss`, `policy_loss`, `entropy`,
    /// `approx_kl`, `clip_fraction`, `q_mean`, `grad_norm`, ...). Empty if no update ran.
    pub metrics: BTreeMap<String, f32>,
    /// Current exploration rate (epsilon-greedy agents).
    pub epsilon: Option<f32>,
    /// Mean policy entropy at the last update (stochastic-policy agents).
    pub entropy: Option<f32>,
    pub learning_rate: f64,
    /// `done >= total`: further calls do nothing.
    pub finished: bool,
    /// Set by a training session (`crate::session`), never by an agent: the periodic greedy
    /// evaluation that ran after this chunk, if one fell due.
    #[serde(default)]
    pub evaluation: Option<EvalPoint>,
    /// Set by a training session: seconds spent in `train_for` so far (evaluations and pauses
    /// excluded) and env steps per second over the last chunk.
    #[serde(default)]
    pub train_seconds: Option<f64>,
    #[serde(default)]
    pub steps_per_second: Option<f64>,
}

impl Progress {
    /// The counters of an agent whose work is env steps, the rest to be filled in.
    pub fn of_env_steps(env_steps: u64, total: u64, updates: u64) -> Self {
        Progress { done: env_steps, total, unit: WorkUnit::EnvSteps, env_steps, updates, ..Progress::default() }
    }

    /// The counters of an agent whose work is gradient updates (BC, DAgger).
    pub fn of_updates(updates: u64, total: u64, env_steps: u64) -> Self {
        Progress { done: updates, total, unit: WorkUnit::Updates, env_steps, updates, ..Progress::default() }
    }
}

/// What the page's overlay shows about the policy at one observation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyView {
    /// The greedy action.
    pub action: Action,
    pub q_values: Option<Vec<f32>>,
    pub action_probs: Option<Vec<f32>>,
    /// Continuous policies: mean and standard deviation of each action dimension.
    pub action_mean: Option<Vec<f32>>,
    pub action_std: Option<Vec<f32>>,
    /// State value estimate (for DQN: the largest Q-value).
    pub value: Option<f32>,
}

impl PolicyView {
    /// A discrete policy's view from its logits: the most likely action and the probabilities.
    pub fn of_logits(logits: &[f32], value: Option<f32>) -> Self {
        PolicyView {
            action: Action::Discrete(crate::nn::categorical::argmax(logits) as u8),
            q_values: None,
            action_probs: Some(crate::nn::categorical::probs(logits)),
            action_mean: None,
            action_std: None,
            value,
        }
    }
}


/// Who an agent is: what [`Agent::name`], [`Agent::kind`], [`Agent::config_json`] and
/// [`Agent::env_config`] answer, given once by each agent.
pub struct Identity<'a> {
    /// The name it is built and saved under, a [`registry`] entry (`dqn`, `ddqn`, `ppo`, ...).
    pub name: &'static str,
    /// Its hyperparameters (its config struct).
    pub config: &'a dyn ConfigJson,
    pub env: &'a env::Config,
}


pub trait Agent {
    /// Its name, hyperparameters and environment (see [`Identity`]).
    fn identity(&self) -> Identity<'_>;

    /// The name this agent is built and saved under (`dqn`, `ddqn`, `ppo`, ...).
    fn name(&self) -> &'static str {
        self.identity().name
    }

    fn kind(&self) -> AgentKind {
        registry::info(self.name()).map(|info| info.kind).expect("every agent is built under a registry name")
    }

    /// The hyperparameters as JSON (what `build_agent` accepts back).
    fn config_json(&self) -> String {
        self.identity().config.to_json()
    }

    fn env_config(&self) -> &env::Config {
        self.identity().env
    }

    /// Does at most about `budget` units of work (see [`Progress::unit`]; an agent may round up to
    /// its natural step, e.g. one step of all its envs, and an update that falls due runs whole),
    /// then returns. After divergence every call returns [`AgentError::Diverged`].
    fn train_for(&mut self, budget: u64) -> Result<Progress, AgentError>;

    /// Progress so far, without doing work (episodes and metrics empty).
    fn progress(&self) -> Progress;

    /// The action for `obs`: greedy, or sampled from the policy (epsilon-greedy for DQN with the
    /// current epsilon). Sampling uses the agent's own acting RNG, so calling it does not change
    /// what training does next.
    fn act(&mut self, obs: &Obs, greedy: bool) -> Result<Action, AgentError>;

    fn policy_view(&self, obs: &Obs) -> Result<PolicyView, AgentError>;

    /// One episode per seed on the agent's env configuration (see `crate::eval`), acting greedily
    /// or by sampling. Goal-conditioned agents override it to command their goal and report its
    /// success. Greedy evaluation leaves training's course unchanged.
    fn evaluate(&mut self, seeds: &[u64], greedy: bool) -> Result<Stats, AgentError> {
        let config = self.env_config().clone();
        eval::evaluate(&mut |obs: &Obs| self.act(obs, greedy), &config, seeds)
    }

    /// The parameters a checkpoint holds, under their tensor names (what `save` writes and `load`
    /// replaces).
    fn weights(&self) -> &ParamSet;

    /// Weights and metadata as safetensors bytes (see the module docs for the format).
    fn save(&self) -> Result<Vec<u8>, AgentError> {
        Ok(save_params(self.weights(), &checkpoint_metadata(self))?)
    }

    /// Replaces the weights by a checkpoint's. The checkpoint must be for the same agent and
    /// network shapes; on any error the current weights are kept.
    fn load(&mut self, bytes: &[u8]) -> Result<(), AgentError> {
        check_checkpoint_agent(self, bytes)?;
        load_params(self.weights(), bytes)?;
        self.loaded()
    }

    /// Runs after `load` replaced the weights, for what derives from them (DQN's target net).
    fn loaded(&mut self) -> Result<(), AgentError> {
        Ok(())
    }

    /// The rollout this agent collects in shards (see [`rollout`]), for shards stepped elsewhere
    /// and the threads they run on: PPO's and GAIL's generator's with `rollout_shards` > 1, `None`
    /// for the others.
    fn sharded_rollout(&mut self) -> Option<rollout::ShardedRollout<'_>> {
        None
    }

    /// Its training state but the weights, declared once (see [`state`]): its record of named
    /// counters, RNG states, flags and guard ([`state::StateWriter::record`]) and its named tensors.
    fn write_state(&self, w: &mut state::StateWriter) -> Result<(), AgentError>;

    /// What [`write_state`](Agent::write_state) wrote, back into this agent (its weights are read
    /// already).
    fn read_state(&mut self, r: &state::StateReader) -> Result<(), AgentError>;

    /// Weights and the whole training state in one file (see [`state`]), for an exact resume.
    fn save_state(&self) -> Result<Vec<u8>, AgentError> {
        state::save(self)
    }

    /// Restores a [`save_state`](Agent::save_state) file into this agent, freshly built from the
    /// file's header. On an error the agent may be half restored: use [`resume`], which builds
    /// the agent, restores it and hands it over only when all went well.
    fn restore_state(&mut self, bytes: &[u8]) -> Result<(), AgentError> {
        state::restore(self, bytes)
    }

    /// Its commandable goal, if it takes one (see [`GoalCommand`]).
    fn goal_command(&mut self) -> Option<&mut dyn GoalCommand> {
        None
    }

    /// Its learning from an expert's and a person's corrections, if it learns so (see
    /// [`Corrections`]), also after [`resume`].
    fn corrections(&mut self) -> Option<&mut dyn Corrections> {
        None
    }
}

// ---------------------------------------------------------------------------------------------
// Capabilities: what only some agents can do, asked for through the base trait
// ([`Agent::goal_command`], [`Agent::corrections`]) so a caller never names the agent.

/// A goal the agent can be commanded to reach instead of the pad (the page's click on the
/// terrain), and the evaluation of how well it reaches goals.
pub trait GoalCommand {
    /// Commands a landing at observation x of `terrain` for `act` and `policy_view`; returns the
    /// goal (x, resting y). An unsuitable spot keeps the previous goal.
    fn set_goal(&mut self, terrain: &env::Terrain, x: f32) -> Result<(f32, f32), gcsl::GoalError>;

    /// Back to the pad.
    fn clear_goal(&mut self);

    /// The goal `act` commands: (x, y) in observation coordinates.
    fn goal(&self) -> (f32, f32);

    /// Greedy episodes commanded to `choice`'s goals, one per seed from `first_seed` until
    /// `episodes` had a goal.
    fn evaluate_goals(&self, choice: gcsl::GoalChoice, first_seed: u64, episodes: usize) -> Result<gcsl::GoalStats, AgentError>;

    /// The distance (observation x) from a goal within which an arrival counts as on it.
    fn goal_tolerance(&self) -> f64;
}

/// Learning from labels given after the start: an expert labelling the states the agent visits,
/// or a person's take-overs, one round each.
pub trait Corrections {
    /// A round from a person's flights: adds the steps the person flew in `flights` to what the
    /// agent learns from, and retrains on it in the next `train_for` calls. Returns the number of
    /// steps added (0: nothing changes).
    fn aggregate(&mut self, flights: &crate::demos::Demonstrations) -> Result<usize, AgentError>;

    /// Makes a trained policy checkpoint (any agent, acting greedily) the expert that labels.
    fn set_expert_checkpoint(&mut self, bytes: &[u8]) -> Result<(), AgentError>;
}

// ---------------------------------------------------------------------------------------------
// Building agents by name

/// Everything needed to build an agent by name.
#[derive(Clone, Debug)]
pub struct AgentSetup {
    /// One of [`AGENT_NAMES`].
    pub name: String,
    /// Hyperparameters as a JSON object over the agent's defaults (`None`: defaults).
    pub config_json: Option<String>,
    pub env: env::Config,
    pub seed: u64,
    /// Demonstrations (safetensors bytes of `crate::demos`), for the imitation agents.
    pub demos: Option<Vec<u8>>,
}

impl AgentSetup {
    pub fn new(name: &str, env: env::Config, seed: u64) -> Self {
        Self { name: name.to_string(), config_json: None, env, seed, demos: None }
    }
}

/// Builds any agent by name with a JSON config (see [`registry`]).
pub fn build_agent(setup: &AgentSetup) -> Result<Box<dyn Agent>, AgentError> {
    (registry::info(&setup.name)?.build)(setup.config_json.as_deref().unwrap_or("{}"), setup)
}

impl AgentSetup {
    /// The demonstrations an imitation agent is built from.
    pub fn demonstrations(&self) -> Result<crate::demos::Demonstrations, AgentError> {
        let bytes = self
            .demos
            .as_deref()
            .ok_or_else(|| AgentError::Unsupported(format!("agent `{}` needs demonstrations", self.name)))?;
        crate::demos::Demonstrations::from_safetensors(bytes).map_err(|e| AgentError::Unsupported(format!("demonstrations: {e}")))
    }
}

/// Checks that `demos` can teach an imitation learner (`who`, e.g. "BC") on `env`: the same kind of
/// actions, and at least one human or expert step in an included flight (a policy's own steps
/// are never imitated).
pub fn check_demonstrations(who: &str, env: &env::Config, demos: &crate::demos::Demonstrations) -> Result<(), AgentError> {
    let space = crate::demos::ActionSpace::of(env);
    if space != demos.action_space() {
        return Err(AgentError::Unsupported(format!("the demonstrations are {:?} but the environment is {space:?}", demos.action_space())));
    }
    if demos.learnable_steps() == 0 {
        return Err(AgentError::Unsupported(format!("{who} needs demonstrations with at least one human or expert step in an included flight")));
    }
    Ok(())
}

/// The header of an agent checkpoint.
#[derive(Clone, Debug)]
pub struct CheckpointHeader {
    pub agent: String,
    pub config_json: String,
    pub env: env::Config,
    pub env_steps: u64,
    pub updates: u64,
}

#[derive(Serialize, Deserialize)]
struct SavedProgress {
    env_steps: u64,
    updates: u64,
}

/// The metadata every agent checkpoint carries.
pub fn checkpoint_metadata<A: Agent + ?Sized>(agent: &A) -> Metadata {
    let progress = agent.progress();
    let mut m = Metadata::new();
    m.insert("format".into(), json(&CHECKPOINT_FORMAT));
    m.insert("agent".into(), json(&agent.name()));
    m.insert("config".into(), agent.config_json());
    m.insert("env".into(), json(agent.env_config()));
    m.insert(
        "progress".into(),
        json(&SavedProgress { env_steps: progress.env_steps, updates: progress.updates }),
    );
    m
}

fn json<T: Serialize + ?Sized>(value: &T) -> String {
    serde_json::to_string(value).expect("plain data serialises to JSON")
}

/// Reads and checks the metadata of an agent checkpoint.
pub fn read_checkpoint_header(bytes: &[u8]) -> Result<CheckpointHeader, AgentError> {
    let reader = Reader::new(bytes)?;
    let format: String = reader.metadata_json("format")?;
    if format != CHECKPOINT_FORMAT {
        return Err(CheckpointError::Metadata {
            key: "format".into(),
            reason: format!("`{format}` is not `{CHECKPOINT_FORMAT}`"),
        }
        .into());
    }
    let agent: String = reader.metadata_json("agent")?;
    let config: serde_json::Value = reader.metadata_json("config")?;
    let env: env::Config = reader.metadata_json("env")?;
    let progress: SavedProgress = reader.metadata_json("progress")?;
    Ok(CheckpointHeader {
        agent,
        config_json: config.to_string(),
        env,
        env_steps: progress.env_steps,
        updates: progress.updates,
    })
}

/// Checks that a checkpoint belongs to `agent` before its weights are read.
pub fn check_checkpoint_agent<A: Agent + ?Sized>(agent: &A, bytes: &[u8]) -> Result<CheckpointHeader, AgentError> {
    let header = read_checkpoint_header(bytes)?;
    let same_family = kind_from_name(&header.agent).ok() == Some(agent.kind());
    if !same_family {
        return Err(AgentError::WrongAgent { expected: agent.name().into(), found: header.agent });
    }
    Ok(header)
}

/// Rebuilds an agent exactly as it was when [`Agent::save_state`] wrote `bytes`: same weights,
/// optimiser moments, counters, RNG states, buffers and in-flight episodes, so training on gives
/// what training straight through would have. `demos` as for [`load_agent`]. `budget`: a new
/// total of env steps for the run (schedules that follow the budget, ε and learning-rate
/// annealing, follow the new total from here on).
pub fn resume(bytes: &[u8], demos: Option<Vec<u8>>, budget: Option<u64>) -> Result<Box<dyn Agent>, AgentError> {
    let mut header = read_checkpoint_header(bytes)?;
    if let Some(total) = budget {
        let mut config: serde_json::Value =
            serde_json::from_str(&header.config_json).map_err(|e| AgentError::ConfigJson(e.to_string()))?;
        registry::info(&header.agent)?.set_budget(&mut config, total)?;
        header.config_json = config.to_string();
    }
    let reader = Reader::new(bytes)?;
    if !reader.metadata().contains_key(state::STATE_KEY) {
        return Err(AgentError::Unsupported(format!(
            "this `{}` file holds weights only, no training state: it can be flown, evaluated or loaded as weights, not resumed",
            header.agent
        )));
    }
    let mut agent = build_from_header(&header, demos)?;
    agent.restore_state(bytes)?;
    Ok(agent)
}

/// Rebuilds an agent from a checkpoint alone: name, hyperparameters and env config come from the
/// metadata, the weights from the tensors. BC, GAIL and DAgger are built from a demonstrations set even to
/// act, though their weights do not depend on it: without `demos`, two heuristic-expert episodes in
/// the checkpoint's env stand in.
pub fn load_agent(bytes: &[u8], demos: Option<Vec<u8>>) -> Result<Box<dyn Agent>, AgentError> {
    let mut agent = build_agent(&checkpoint_setup(bytes, demos)?)?;
    agent.load(bytes)?;
    Ok(agent)
}

/// The agent a checkpoint header describes, freshly initialised.
fn build_from_header(header: &CheckpointHeader, demos: Option<Vec<u8>>) -> Result<Box<dyn Agent>, AgentError> {
    build_agent(&header_setup(header, demos)?)
}

/// What [`load_agent`] builds a checkpoint's agent from, before loading its weights.
pub fn checkpoint_setup(bytes: &[u8], demos: Option<Vec<u8>>) -> Result<AgentSetup, AgentError> {
    header_setup(&read_checkpoint_header(bytes)?, demos)
}

fn header_setup(header: &CheckpointHeader, demos: Option<Vec<u8>>) -> Result<AgentSetup, AgentError> {
    let demos = match demos {
        None if registry::info(&header.agent)?.needs_demos => {
            let stand_in = crate::demos::record_heuristic(&header.env, &[0, 1])
                .and_then(|d| d.to_safetensors())
                .map_err(|e| AgentError::Unsupported(format!("stand-in demonstrations: {e}")))?;
            Some(stand_in)
        }
        given => given,
    };
    Ok(AgentSetup { name: header.agent.clone(), config_json: Some(header.config_json.clone()), env: header.env.clone(), seed: 0, demos })
}

// ---------------------------------------------------------------------------------------------
// Shared training pieces

/// Means of named scalars over the updates of one chunk.
#[derive(Clone, Debug, Default)]
pub struct Metrics {
    sums: BTreeMap<&'static str, (f64, u32)>,
}

impl Metrics {
    pub fn add(&mut self, name: &'static str, value: f32) {
        let entry = self.sums.entry(name).or_insert((0.0, 0));
        entry.0 += value as f64;
        entry.1 += 1;
    }

    pub fn means(&self) -> BTreeMap<String, f32> {
        self.sums.iter().map(|(k, (s, n))| (k.to_string(), (*s / *n as f64) as f32)).collect()
    }

    pub fn mean(&self, name: &str) -> Option<f32> {
        self.sums.get(name).map(|(s, n)| (*s / *n as f64) as f32)
    }

    pub fn clear(&mut self) {
        self.sums.clear();
    }
}

/// The last `capacity` training returns (for progress lines: "recent mean return").
#[derive(Clone, Debug)]
pub struct RecentReturns {
    returns: VecDeque<f32>,
    capacity: usize,
}

impl RecentReturns {
    pub fn new(capacity: usize) -> Self {
        Self { returns: VecDeque::with_capacity(capacity), capacity: capacity.max(1) }
    }

    pub fn push(&mut self, ret: f32) {
        if self.returns.len() == self.capacity {
            self.returns.pop_front();
        }
        self.returns.push_back(ret);
    }

    pub fn mean(&self) -> Option<f32> {
        if self.returns.is_empty() {
            return None;
        }
        Some(self.returns.iter().sum::<f32>() / self.returns.len() as f32)
    }

    pub fn len(&self) -> usize {
        self.returns.len()
    }

    pub fn is_empty(&self) -> bool {
        self.returns.is_empty()
    }
}

/// On-policy experience from `n_envs` environments over `n_steps` steps, stored time-major:
/// entry `t * n_envs + e` is env `e` at step `t`.
///
/// Rewards are deliberately NOT stored here: whoever updates from a rollout passes the rewards
/// explicitly (PPO the environment's, GAIL its discriminator's), so an algorithm that must not see
/// the environment's reward cannot reach it through the rollout.
#[derive(Clone, Debug)]
pub struct Rollout {
    pub n_envs: usize,
    pub n_steps: usize,
    pub obs: Vec<Obs>,
    pub actions: Vec<Action>,
    /// log pi_old(a | s) at collection time.
    pub log_probs: Vec<f32>,
    /// V_old(s) at collection time.
    pub values: Vec<f32>,
    /// The episode ended at this step (terminated or truncated); the next entry of this env is the
    /// first step of a new episode.
    pub dones: Vec<bool>,
    /// V(final observation) where the episode was cut by the time limit, else 0. A time limit is
    /// not a terminal state, so its value is bootstrapped into that step's reward (as SB3 does).
    pub timeout_values: Vec<f32>,
    /// V(s) of each env's observation after the last step, to bootstrap the last advantages.
    pub last_values: Vec<f32>,
}

impl Rollout {
    pub fn new(n_envs: usize, n_steps: usize) -> Self {
        let cap = n_envs * n_steps;
        Self {
            n_envs,
            n_steps,
            obs: Vec::with_capacity(cap),
            actions: Vec::with_capacity(cap),
            log_probs: Vec::with_capacity(cap),
            values: Vec::with_capacity(cap),
            dones: Vec::with_capacity(cap),
            timeout_values: Vec::with_capacity(cap),
            last_values: vec![0.0; n_envs],
        }
    }

    /// Number of transitions stored (all envs together).
    pub fn len(&self) -> usize {
        self.obs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.obs.is_empty()
    }

    pub fn is_full(&self) -> bool {
        self.obs.len() >= self.n_envs * self.n_steps
    }

    pub fn clear(&mut self) {
        self.obs.clear();
        self.actions.clear();
        self.log_probs.clear();
        self.values.clear();
        self.dones.clear();
        self.timeout_values.clear();
    }
}

/// The step size after `done` of `total` env steps: `initial` when not annealing, else linear from
/// `initial` down to 0 at `total` (SB3's `lin_` schedule), shared by DQN and PPO.
pub fn learning_rate_at(initial: f64, anneal: bool, done: u64, total: u64) -> f64 {
    if anneal { initial * (1.0 - done as f64 / total as f64).max(0.0) } else { initial }
}

/// Generalised advantage estimation (Schulman et al. 2016), time-major over `n_envs` envs:
///
/// delta_t = r_t + gamma * V(s_{t+1}) * (1 - done_t) - V(s_t)
/// A_t     = delta_t + gamma * lambda * (1 - done_t) * A_{t+1}
///
/// with V(s_T) = `last_values`. Returns (advantages, returns = advantages + values).
pub fn compute_gae(
    rewards: &[f32],
    values: &[f32],
    dones: &[bool],
    last_values: &[f32],
    gamma: f32,
    lambda: f32,
) -> (Vec<f32>, Vec<f32>) {
    let n_envs = last_values.len();
    let len = rewards.len();
    debug_assert!(values.len() == len && dones.len() == len && n_envs > 0 && len % n_envs == 0);
    let mut advantages = vec![0.0f32; len];
    let mut next_advantage = vec![0.0f32; n_envs];
    let mut next_value = last_values.to_vec();
    for i in (0..len).rev() {
        let e = i % n_envs;
        let not_done = if dones[i] { 0.0 } else { 1.0 };
        let delta = rewards[i] + gamma * next_value[e] * not_done - values[i];
        next_advantage[e] = delta + gamma * lambda * not_done * next_advantage[e];
        advantages[i] = next_advantage[e];
        next_value[e] = values[i];
    }
    let returns = advantages.iter().zip(values).map(|(a, v)| a + v).collect();
    (advantages, returns)
}

/// A uniformly random permutation of `0..n` (Fisher-Yates) from the crate's RNG.
pub fn permutation(n: usize, rng: &mut crate::rng::Rng) -> Vec<usize> {
    let mut p: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        let j = rng.below(i as u64 + 1) as usize;
        p.swap(i, j);
    }
    p
}

/// Observations as one row-major `[rows, OBS_DIM]` float buffer.
pub fn flatten_obs<'a>(obs: impl IntoIterator<Item = &'a Obs>) -> Vec<f32> {
    obs.into_iter().flat_map(|o| o.iter().copied()).collect()
}
