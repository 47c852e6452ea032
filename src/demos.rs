//! Demonstrations: recorded episodes of a policy (a human at the keyboard, the built-in heuristic,
//! or a trained agent), the data that Behavioural Cloning, GAIL and GCSL learn from.
//!
//! # File format
//!
//! A dataset is saved as safetensors bytes, so the page (IndexedDB, downloads), the CLI and a
//! Python user (`safetensors.numpy.load(open(f, "rb").read())`) all read the same thing. With `N`
//! steps over `E` episodes, stored episode after episode:
//!
//! | tensor           | dtype | shape              | meaning                                                  |
//! |------------------|-------|--------------------|----------------------------------------------------------|
//! | `obs`            | F32   | `[N, 8]`           | observation the action was chosen from                   |
//! | `action`         | I64   | `[N]`              | discrete action 0..=3 (discrete datasets)                |
//! | `action`         | F32   | `[N, 2]`           | continuous action in [-1, 1] (continuous datasets)       |
//! | `reward`         | F32   | `[N]`              | environment reward of that step                          |
//! | `terminated`     | U8    | `[N]`              | 1 on the last step of an episode the env ended           |
//! | `truncated`      | U8    | `[N]`              | 1 on the last step of an episode cut by the time limit   |
//! | `episode_start`  | I64   | `[E]`              | index of the episode's first step in the step tensors    |
//! | `episode_length` | I64   | `[E]`              | number of steps                                          |
//! | `episode_seed`   | U64   | `[E]`              | the seed its env was reset with                          |
//! | `episode_return` | F32   | `[E]`              | sum of its rewards                                       |
//! | `final_obs`      | F32   | `[E, 8]`           | observation after its last action (GCSL's last goal)     |
//! | `actor`          | U8    | `[N]`              | who chose the action: 0 expert, 1 human, 2 policy        |
//! | `intervention`   | U8    | `[N]`              | 1 on the steps of a take-over (see below), else 0        |
//! | `policy_action`  | like `action` | like `action` | the flying policy's action at that state        |
//! | `has_policy_action` | U8 | `[N]`              | 1 where `policy_action` holds one, 0 where none flew     |
//!
//! Who acted, per step: `expert` is an automatic teacher (the built-in heuristic, or a trained
//! policy recorded *as* the expert with `lunar demos record --expert w.safetensors`), `human` a
//! person at the keys, `policy` the learner being taught flying on its own. Behavioural Cloning,
//! GAIL and DAgger learn from `expert` and `human` steps only ([`Demonstrations::learnable_pairs`]):
//! a policy's own actions are what is being corrected, not something to imitate.
//!
//! A take-over is a person flying while a policy is in charge of the flight (HG-DAgger's
//! intervention): its steps have actor 1 (human), `intervention` 1 and `has_policy_action` 1,
//! `policy_action` being what the policy would have done there, i.e. what the person corrected.
//! `intervention` is 1 only on human steps. Where `has_policy_action` is 0 (a person or the
//! heuristic flying alone) `policy_action` holds 0 (discrete) or `[0, 0]` (continuous), a finite
//! placeholder that readers ignore; every value must still be finite and, where present, in range.
//!
//! # Branches and left-out steps (version 3)
//!
//! A flight can be a *branch* of another: flown on from step `branch_step` of its parent (a retry
//! from a rewound moment). Its first `branch_step` steps are the parent's, with their original
//! actors; the steps after are the new actor's, so a person's branch from a policy flight is a
//! take-over from exactly that step. Each flight has an `id` unique in its dataset, and a
//! branch names its `parent` by id. A branch's prefix is trained on once, through its parent: it
//! counts for the branch only where the parent is not in the set or is excluded. A subset of the
//! flights (a selection, a split, one flight on its own) detaches the branches whose parent it
//! left out, so every file stands alone.
//!
//! `leave_out` lists step ranges `[start, end)` of a flight that no learner trains on (the rest
//! of the flight is kept): retroactive curation of a stretch that went wrong.
//!
//! These live in the per-episode metadata (`id`, `parent`, `branch_step`, `leave_out`); files of
//! versions 1 and 2 have none of them and load with ids 1, 2, ... in file order. Loading rejects a
//! parent missing from the file, parent links that form a cycle, a branch point past the parent's
//! end or a prefix that differs from the parent's, and leave-out ranges that are inverted or out
//! of bounds.
//!
//! Loading checks every tensor's dtype and shape, that values are finite, actions in range, episode
//! boundaries consistent and the stored returns equal to the rewards' sums; the error names the
//! first bad field. Loading is a pure function of the bytes, so a bad file cannot damage a dataset
//! already in memory ([`Demonstrations::replace_from_safetensors`] makes that explicit).

use std::borrow::Cow;
use std::collections::HashMap;
use std::fmt;
use std::str::FromStr;

use safetensors::{Dtype, SafeTensors, View};
use serde::{Deserialize, Serialize};

use crate::env::{
    Action, CONT_ACTION_DIM, Config, EnvError, LunarLander, N_DISCRETE_ACTIONS, OBS_DIM, Obs,
    Outcome, Step,
};
use crate::rng::Rng;

const FORMAT: &str = "lunar-lab-demos";
const VERSION: &str = "3";
/// The version before branches and left-out steps, still read.
const VERSION_2: &str = "2";
/// The fastest playback a flight can be recorded at (the page offers up to 4x).
pub const MAX_SPEED: f32 = 64.0;
/// The first version, still read (see the module docs).
const VERSION_1: &str = "1";

/// Whether a dataset's actions are `Action::Discrete` or `Action::Continuous`; one dataset never
/// mixes the two, since no learner could use such a mix.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ActionSpace {
    Discrete,
    Continuous,
}

impl ActionSpace {
    pub fn of(config: &Config) -> Self {
        if config.continuous { Self::Continuous } else { Self::Discrete }
    }

    pub fn is_continuous(self) -> bool {
        self == Self::Continuous
    }

    fn name(self) -> &'static str {
        match self {
            Self::Discrete => "discrete",
            Self::Continuous => "continuous",
        }
    }
}

/// Who produced an episode. Written as `human`, `heuristic` or `agent:<name>` in files.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub enum Source {
    Human,
    Heuristic,
    Agent(String),
}

impl fmt::Display for Source {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Human => f.write_str("human"),
            Self::Heuristic => f.write_str("heuristic"),
            Self::Agent(name) => write!(f, "agent:{name}"),
        }
    }
}

impl FromStr for Source {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "human" => Ok(Self::Human),
            "heuristic" => Ok(Self::Heuristic),
            _ => match s.strip_prefix("agent:") {
                Some(name) if !name.is_empty() => Ok(Self::Agent(name.to_string())),
                _ => Err(format!("unknown source `{s}` (expected human, heuristic or agent:<name>)")),
            },
        }
    }
}

impl Serialize for Source {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for Source {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        String::deserialize(d)?.parse().map_err(serde::de::Error::custom)
    }
}

/// Who chose one step's action; stored as the `actor` codes 0, 1, 2 (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Actor {
    /// An automatic teacher: the heuristic, or a trained policy recorded as the expert.
    Expert,
    /// A person at the keys.
    Human,
    /// The learner flying on its own: never imitated.
    Policy,
}

impl Actor {
    pub const ALL: [Actor; 3] = [Actor::Expert, Actor::Human, Actor::Policy];

    /// The file's code: 0 expert, 1 human, 2 policy.
    pub fn code(self) -> u8 {
        match self {
            Actor::Expert => 0,
            Actor::Human => 1,
            Actor::Policy => 2,
        }
    }

    pub fn from_code(code: u8) -> Option<Self> {
        Self::ALL.into_iter().find(|a| a.code() == code)
    }

    /// Whether imitation learners train on this actor's steps.
    pub fn is_learnable(self) -> bool {
        self != Actor::Policy
    }

    /// The actor of a step recorded without one (and of every step of a version 1 file).
    pub fn of_source(source: &Source) -> Self {
        match source {
            Source::Human => Actor::Human,
            Source::Heuristic => Actor::Expert,
            Source::Agent(_) => Actor::Policy,
        }
    }
}

impl FromStr for Actor {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "expert" => Ok(Actor::Expert),
            "human" => Ok(Actor::Human),
            "policy" => Ok(Actor::Policy),
            _ => Err(format!("unknown actor `{s}` (expected expert, human or policy)")),
        }
    }
}

/// Which flights [`Demonstrations::select`] keeps (every criterion must hold; excluded flights
/// never pass).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Selection {
    /// Only flights that ended in a landing.
    pub landed_only: bool,
    /// `human`: flights a person flew or took over (any human step); `heuristic`: the heuristic's.
    pub source: Option<SourceFilter>,
    /// Only flights whose return is at least this.
    pub min_return: Option<f32>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SourceFilter {
    Human,
    Heuristic,
}

/// Where a branch leaves its parent: it was flown on from state `step` of the flight with id
/// `parent`, whose steps `0..step` it shares.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Branch {
    pub parent: u64,
    pub step: usize,
}

/// Steps `start..end` of a flight.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(from = "[usize; 2]", into = "[usize; 2]")]
pub struct StepRange {
    pub start: usize,
    pub end: usize,
}

impl From<[usize; 2]> for StepRange {
    fn from([start, end]: [usize; 2]) -> Self {
        Self { start, end }
    }
}

impl From<StepRange> for [usize; 2] {
    fn from(r: StepRange) -> Self {
        [r.start, r.end]
    }
}

impl StepRange {
    pub fn contains(&self, t: usize) -> bool {
        (self.start..self.end).contains(&t)
    }
}

/// One recorded episode. `obs[t]` is what the policy saw when it chose `actions[t]`, which earned
/// `rewards[t]`; `final_obs` is the state the last action led to.
#[derive(Clone, Debug, PartialEq)]
pub struct Episode {
    pub source: Source,
    pub seed: u64,
    pub obs: Vec<Obs>,
    pub actions: Vec<Action>,
    pub rewards: Vec<f32>,
    pub final_obs: Obs,
    /// The env ended the episode (landed, crashed, flew off).
    pub terminated: bool,
    /// The time limit ended it (or a human stopped recording mid-flight).
    pub truncated: bool,
    pub outcome: Option<Outcome>,
    /// Who chose each action: `actors[t]` chose `actions[t]`.
    pub actors: Vec<Actor>,
    /// True on the steps of a take-over: a person flying while a policy was in charge.
    pub interventions: Vec<bool>,
    /// What the flying policy would have done at `obs[t]`, where a policy was flying (for a
    /// take-over: the action the person corrected).
    pub policy_actions: Vec<Option<Action>>,
    /// The slow-motion factor it was flown at (wall-clock pacing only; 1 = real time).
    pub speed: f32,
    /// Chosen for training (an excluded flight is kept in the list, but nothing learns from it).
    pub included: bool,
    /// Unique in its dataset; 0 until [`Demonstrations::push`] gives it one.
    pub id: u64,
    /// The flight this one was flown on from, if it is a retry from a rewound moment.
    pub branch: Option<Branch>,
    /// Steps no learner trains on.
    pub leave_out: Vec<StepRange>,
}

impl Episode {
    /// An episode whose steps were all chosen by its source (see [`Actor::of_source`]), flown at
    /// real time, included, without take-overs: what a recording without per-step actors is.
    #[allow(clippy::too_many_arguments)]
    pub fn from_source(
        source: Source,
        seed: u64,
        obs: Vec<Obs>,
        actions: Vec<Action>,
        rewards: Vec<f32>,
        final_obs: Obs,
        terminated: bool,
        truncated: bool,
        outcome: Option<Outcome>,
    ) -> Self {
        let n = actions.len();
        let actor = Actor::of_source(&source);
        let policy_actions = if actor == Actor::Policy { actions.iter().copied().map(Some).collect() } else { vec![None; n] };
        Self {
            source,
            seed,
            obs,
            actions,
            rewards,
            final_obs,
            terminated,
            truncated,
            outcome,
            actors: vec![actor; n],
            interventions: vec![false; n],
            policy_actions,
            speed: 1.0,
            included: true,
            id: 0,
            branch: None,
            leave_out: Vec::new(),
        }
    }

    /// Marks every step as chosen by `actor` (e.g. a trained policy recorded as the expert).
    pub fn set_actor(&mut self, actor: Actor) {
        self.actors = vec![actor; self.len()];
        self.interventions = vec![false; self.len()];
        if actor == Actor::Policy {
            self.policy_actions = self.actions.iter().copied().map(Some).collect();
        }
    }

    /// Number of steps chosen by `actor`.
    pub fn steps_by(&self, actor: Actor) -> usize {
        self.actors.iter().filter(|&&a| a == actor).count()
    }

    /// Number of take-overs: maximal runs of intervention steps.
    pub fn intervention_segments(&self) -> usize {
        let mut previous = false;
        let mut segments = 0;
        for &i in &self.interventions {
            segments += usize::from(i && !previous);
            previous = i;
        }
        segments
    }

    /// The (observation, action) pairs a human or the expert chose, in step order, without the
    /// left-out steps (a branch's prefix included: see [`Demonstrations::learnable_pairs`]).
    pub fn learnable_pairs(&self) -> impl Iterator<Item = (&Obs, &Action)> + '_ {
        self.pairs_from(0, Actor::is_learnable)
    }

    /// Whether step `t` is in a leave-out range.
    pub fn is_left_out(&self, t: usize) -> bool {
        self.leave_out.iter().any(|r| r.contains(t))
    }

    /// The pairs of steps `first..` whose actor passes `keep`, without the left-out steps.
    fn pairs_from(&self, first: usize, keep: fn(Actor) -> bool) -> impl Iterator<Item = (&Obs, &Action)> + '_ {
        (first..self.len()).filter(move |&t| keep(self.actors[t]) && !self.is_left_out(t)).map(|t| (&self.obs[t], &self.actions[t]))
    }

    pub fn len(&self) -> usize {
        self.actions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    /// Undiscounted return, summed in f64 so that long episodes do not drift.
    pub fn ret(&self) -> f32 {
        self.rewards.iter().map(|&r| r as f64).sum::<f64>() as f32
    }

    /// State `t` of the episode for `t` in `0..=len()`: `obs[t]`, or `final_obs` at `t == len()`.
    pub fn state(&self, t: usize) -> &Obs {
        if t == self.obs.len() { &self.final_obs } else { &self.obs[t] }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum DemosError {
    #[error("not a readable safetensors file: {0}")]
    Malformed(String),
    #[error("metadata `{key}`: {reason}")]
    BadMetadata { key: &'static str, reason: String },
    #[error("missing tensor `{0}`")]
    MissingTensor(&'static str),
    #[error("tensor `{name}` has dtype {found}, expected {expected}")]
    WrongDtype { name: &'static str, expected: &'static str, found: String },
    #[error("tensor `{name}` has shape {found:?}, expected {expected}")]
    WrongShape { name: &'static str, expected: String, found: Vec<usize> },
    #[error("`{field}` is not finite at row {row}")]
    NonFinite { field: &'static str, row: usize },
    #[error("`action` at row {row} is {value}, outside the {space} action range")]
    ActionOutOfRange { row: usize, value: String, space: &'static str },
    #[error("`action` at row {row} is {found:?}, but the dataset is {expected:?}")]
    WrongActionKind { row: usize, expected: ActionSpace, found: Action },
    #[error("`{field}`: {reason}")]
    BadEpisodeIndex { field: &'static str, reason: String },
    #[error("`{field}` is set at row {row}, which is not the last step of its episode")]
    FlagMidEpisode { field: &'static str, row: usize },
    #[error("`{field}` of episode {episode} is set together with the other end flag")]
    BothEndFlags { field: &'static str, episode: usize },
    #[error("`episode_return` of episode {episode} is {stored}, but its rewards sum to {summed}")]
    ReturnMismatch { episode: usize, stored: f32, summed: f32 },
    /// A per-step or per-episode field with a bad value (unknown actor code, an intervention on a
    /// step no person chose, a slow-motion factor that is not a positive number, ...).
    #[error("demonstrations field `{field}`: {reason}")]
    BadField { field: &'static str, reason: String },
    /// A parent link or a leave-out range that does not fit the flights (`episode`: its index).
    #[error("flight {episode}: {reason}")]
    BadLink { episode: usize, field: &'static str, reason: String },
    #[error("there is no episode {0}")]
    NoSuchEpisode(usize),
    #[error("episode {0} has no steps")]
    EmptyEpisode(usize),
    #[error("episode {episode}: `{field}` has {found} entries, expected {expected}")]
    LengthMismatch { episode: usize, field: &'static str, expected: usize, found: usize },
    #[error("cannot combine a {0:?} dataset with a {1:?} one")]
    ActionSpaceMismatch(ActionSpace, ActionSpace),
    #[error("validation fraction {0} must be in [0, 1)")]
    BadFraction(f32),
    #[error("the episode has already ended")]
    EpisodeOver,
    #[error(transparent)]
    Env(#[from] EnvError),
}

impl DemosError {
    /// The tensor or metadata key the error is about, when there is one (for UIs and tests).
    pub fn field(&self) -> Option<&'static str> {
        match self {
            Self::BadMetadata { key, .. } => Some(key),
            Self::MissingTensor(name)
            | Self::WrongDtype { name, .. }
            | Self::WrongShape { name, .. } => Some(name),
            Self::NonFinite { field, .. }
            | Self::BadEpisodeIndex { field, .. }
            | Self::FlagMidEpisode { field, .. }
            | Self::BothEndFlags { field, .. }
            | Self::LengthMismatch { field, .. }
            | Self::BadField { field, .. }
            | Self::BadLink { field, .. } => Some(field),
            Self::ActionOutOfRange { .. } | Self::WrongActionKind { .. } => Some("action"),
            Self::ReturnMismatch { .. } => Some("episode_return"),
            _ => None,
        }
    }
}

/// A set of episodes sharing one action space.
#[derive(Clone, Debug, PartialEq)]
pub struct Demonstrations {
    action_space: ActionSpace,
    episodes: Vec<Episode>,
}

impl Demonstrations {
    pub fn new(action_space: ActionSpace) -> Self {
        Self { action_space, episodes: Vec::new() }
    }

    pub fn action_space(&self) -> ActionSpace {
        self.action_space
    }

    pub fn episodes(&self) -> &[Episode] {
        &self.episodes
    }

    /// Number of episodes.
    pub fn len(&self) -> usize {
        self.episodes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.episodes.is_empty()
    }

    pub fn n_steps(&self) -> usize {
        self.episodes.iter().map(Episode::len).sum()
    }

    pub fn mean_return(&self) -> Option<f32> {
        if self.episodes.is_empty() {
            return None;
        }
        let total: f64 = self.episodes.iter().map(|e| e.ret() as f64).sum();
        Some((total / self.episodes.len() as f64) as f32)
    }

    /// Every (observation, action) pair, episode after episode: what a supervised learner needs.
    pub fn pairs(&self) -> impl Iterator<Item = (&Obs, &Action)> + '_ {
        self.episodes.iter().flat_map(|e| e.obs.iter().zip(&e.actions))
    }

    /// The pairs imitation learners train on: the human and expert steps of the included episodes
    /// (never a policy's own steps, nor anything from an excluded flight, nor left-out steps),
    /// a branch's prefix only where its parent does not count it (see the module docs).
    pub fn learnable_pairs(&self) -> impl Iterator<Item = (&Obs, &Action)> + '_ {
        self.trained_pairs(Actor::is_learnable)
    }

    /// Number of [`Demonstrations::learnable_pairs`].
    pub fn learnable_steps(&self) -> usize {
        self.learnable_pairs().count()
    }

    /// The person's steps among [`Demonstrations::learnable_pairs`]: what an HG-DAgger round
    /// adds to its aggregate.
    pub fn human_pairs(&self) -> impl Iterator<Item = (&Obs, &Action)> + '_ {
        self.trained_pairs(|a| a == Actor::Human)
    }

    fn trained_pairs(&self, keep: fn(Actor) -> bool) -> impl Iterator<Item = (&Obs, &Action)> + '_ {
        let included: std::collections::HashSet<u64> = self.episodes.iter().filter(|e| e.included).map(|e| e.id).collect();
        self.episodes.iter().filter(|e| e.included).flat_map(move |e| {
            let first = match e.branch {
                Some(b) if included.contains(&b.parent) => b.step,
                _ => 0,
            };
            e.pairs_from(first, keep)
        })
    }

    /// Index of the flight with id `id`.
    pub fn index_of(&self, id: u64) -> Option<usize> {
        self.episodes.iter().position(|e| e.id == id)
    }

    /// Marks every step of every episode as chosen by `actor` (a trained policy recorded as the
    /// expert is `Actor::Expert`, though its episodes' source stays `agent:<name>`).
    pub fn set_actor(&mut self, actor: Actor) {
        self.episodes.iter_mut().for_each(|e| e.set_actor(actor));
    }

    /// Includes or excludes episode `index` from training.
    pub fn set_included(&mut self, index: usize, included: bool) -> Result<(), DemosError> {
        self.episodes.get_mut(index).ok_or(DemosError::NoSuchEpisode(index))?.included = included;
        Ok(())
    }

    /// Leaves steps `start..end` of episode `index` out of training (joined with the ranges it
    /// already has); an inverted, empty or out-of-bounds range changes nothing.
    pub fn leave_out(&mut self, index: usize, start: usize, end: usize) -> Result<(), DemosError> {
        let ep = self.episodes.get(index).ok_or(DemosError::NoSuchEpisode(index))?;
        let mut ranges = ep.leave_out.clone();
        ranges.push(StepRange { start, end });
        validate_leave_out(&ranges, ep.len(), index)?;
        self.episodes[index].leave_out = normalised(ranges);
        Ok(())
    }

    /// Puts the left-out steps of episode `index` that overlap `start..end` back into training.
    pub fn keep_steps(&mut self, index: usize, start: usize, end: usize) -> Result<(), DemosError> {
        let ep = self.episodes.get_mut(index).ok_or(DemosError::NoSuchEpisode(index))?;
        let mut kept = Vec::new();
        for r in ep.leave_out.drain(..) {
            if r.start < start.min(r.end) {
                kept.push(StepRange { start: r.start, end: r.end.min(start) });
            }
            if r.end > end.max(r.start) {
                kept.push(StepRange { start: r.start.max(end), end: r.end });
            }
        }
        ep.leave_out = normalised(kept);
        Ok(())
    }

    /// Makes episode `index` a branch of the flight with id `parent`, flown on from its state
    /// `step`. The two must share the seed and the first `step` actions, and the branch must have
    /// steps of its own; nothing changes on error.
    pub fn set_branch(&mut self, index: usize, parent: u64, step: usize) -> Result<(), DemosError> {
        if index >= self.episodes.len() {
            return Err(DemosError::NoSuchEpisode(index));
        }
        let mut episodes = self.episodes.clone();
        episodes[index].branch = Some(Branch { parent, step });
        validate_links(&episodes)?;
        self.episodes = episodes;
        Ok(())
    }

    /// Drops episode `index`. Its branches become flights of their own (their prefix counts for
    /// them from now on), so that nothing else is lost.
    pub fn remove(&mut self, index: usize) -> Result<Episode, DemosError> {
        if index >= self.episodes.len() {
            return Err(DemosError::NoSuchEpisode(index));
        }
        let removed = self.episodes.remove(index);
        for e in &mut self.episodes {
            if e.branch.is_some_and(|b| b.parent == removed.id) {
                e.branch = None;
            }
        }
        Ok(removed)
    }

    /// The episodes at `indices` as a new dataset, the branches whose parent is not among them
    /// detached (see the module docs).
    fn subset(&self, indices: impl IntoIterator<Item = usize>) -> Demonstrations {
        let mut episodes: Vec<Episode> = indices.into_iter().map(|i| self.episodes[i].clone()).collect();
        let ids: std::collections::HashSet<u64> = episodes.iter().map(|e| e.id).collect();
        for e in &mut episodes {
            if e.branch.is_some_and(|b| !ids.contains(&b.parent)) {
                e.branch = None;
            }
        }
        Demonstrations { action_space: self.action_space, episodes }
    }

    /// Episode `index` on its own, as what it adds to this set: a branch whose parent counts its
    /// prefix has that prefix left out (what an HG-DAgger round learns from a retry is exactly
    /// the steps flown after the branch point).
    pub fn own_steps(&self, index: usize) -> Result<Demonstrations, DemosError> {
        let ep = self.episodes.get(index).ok_or(DemosError::NoSuchEpisode(index))?;
        let mut one = self.subset([index]);
        if let Some(b) = ep.branch
            && self.index_of(b.parent).is_some_and(|p| self.episodes[p].included)
            && b.step > 0
        {
            let mut ranges = one.episodes[0].leave_out.clone();
            ranges.push(StepRange { start: 0, end: b.step });
            one.episodes[0].leave_out = normalised(ranges);
        }
        Ok(one)
    }

    /// The included episodes that pass `selection`, as a new dataset (what the next run uses).
    pub fn select(&self, selection: &Selection) -> Demonstrations {
        let keep = |e: &Episode| {
            e.included
                && (!selection.landed_only || e.outcome == Some(Outcome::Landed))
                && selection.min_return.is_none_or(|m| e.ret() >= m)
                && match selection.source {
                    None => true,
                    Some(SourceFilter::Human) => e.steps_by(Actor::Human) > 0,
                    Some(SourceFilter::Heuristic) => e.source == Source::Heuristic,
                }
        };
        self.subset((0..self.len()).filter(|&i| keep(&self.episodes[i])))
    }

    /// Adds an episode after checking it as a loaded file would be checked. An episode without
    /// an id (0), or with one already taken, gets the next free one (nothing in the set can name
    /// it yet); a branch's parent must already be in the set.
    pub fn push(&mut self, mut episode: Episode) -> Result<(), DemosError> {
        validate_episode(&episode, self.episodes.len(), self.action_space, self.n_steps())?;
        if episode.id == 0 || self.index_of(episode.id).is_some() {
            episode.id = self.next_id();
        }
        self.episodes.push(episode);
        if let Err(e) = validate_links(&self.episodes) {
            self.episodes.pop();
            return Err(e);
        }
        Ok(())
    }

    fn next_id(&self) -> u64 {
        self.episodes.iter().map(|e| e.id).max().unwrap_or(0) + 1
    }

    /// Appends `other`'s episodes (their ids renumbered after this set's, their links with them);
    /// fails (changing nothing) if the action spaces differ.
    pub fn merge(&mut self, other: Demonstrations) -> Result<(), DemosError> {
        if other.action_space != self.action_space {
            return Err(DemosError::ActionSpaceMismatch(self.action_space, other.action_space));
        }
        let base = self.next_id();
        let new_id: HashMap<u64, u64> = other.episodes.iter().enumerate().map(|(i, e)| (e.id, base + i as u64)).collect();
        self.episodes.extend(other.episodes.into_iter().map(|mut e| {
            e.id = new_id[&e.id];
            e.branch = e.branch.and_then(|b| new_id.get(&b.parent).map(|&parent| Branch { parent, step: b.step }));
            e
        }));
        Ok(())
    }

    /// The episodes whose return is at least `min_return` (e.g. keep only successful landings).
    pub fn filter_by_return(&self, min_return: f32) -> Demonstrations {
        self.subset((0..self.len()).filter(|&i| self.episodes[i].ret() >= min_return))
    }

    /// Splits whole episodes (not steps: consecutive steps are near-duplicates, so a step-level
    /// split would leak training data into validation) into (train, validation), shuffled by
    /// `seed`. The validation part gets `round(fraction * len)` episodes, at least one when the
    /// fraction is positive and there are two episodes or more.
    pub fn split(
        &self,
        validation_fraction: f32,
        seed: u64,
    ) -> Result<(Demonstrations, Demonstrations), DemosError> {
        if !(0.0..1.0).contains(&validation_fraction) {
            return Err(DemosError::BadFraction(validation_fraction));
        }
        let n = self.episodes.len();
        let mut order: Vec<usize> = (0..n).collect();
        let mut rng = Rng::new(seed);
        for i in (1..n).rev() {
            let j = rng.below(i as u64 + 1) as usize;
            order.swap(i, j);
        }
        let mut n_val = (validation_fraction * n as f32).round() as usize;
        if validation_fraction > 0.0 && n >= 2 {
            n_val = n_val.clamp(1, n - 1);
        }
        let pick = |idx: &[usize]| self.subset(idx.iter().copied());
        let (val, train) = order.split_at(n_val);
        Ok((pick(train), pick(val)))
    }

    /// Serialises to safetensors bytes (see the module docs for the layout).
    pub fn to_safetensors(&self) -> Result<Vec<u8>, DemosError> {
        let n = self.n_steps();
        let e = self.episodes.len();
        let mut obs = Vec::with_capacity(n * OBS_DIM * 4);
        let mut action = Vec::with_capacity(n * 8);
        let mut policy_action = Vec::with_capacity(n * 8);
        let mut reward = Vec::with_capacity(n * 4);
        let (mut terminated, mut truncated) = (Vec::with_capacity(n), Vec::with_capacity(n));
        let (mut actor, mut intervention, mut has_policy_action) =
            (Vec::with_capacity(n), Vec::with_capacity(n), Vec::with_capacity(n));
        let (mut start, mut length, mut seed, mut ret, mut final_obs) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        // Absent policy actions are written as this finite placeholder (see the module docs).
        let placeholder = match self.action_space {
            ActionSpace::Discrete => Action::Discrete(0),
            ActionSpace::Continuous => Action::Continuous([0.0; CONT_ACTION_DIM]),
        };
        let mut offset = 0usize;
        for ep in &self.episodes {
            for (t, (o, a)) in ep.obs.iter().zip(&ep.actions).enumerate() {
                o.iter().for_each(|v| obs.extend(v.to_le_bytes()));
                push_action(&mut action, a);
                push_action(&mut policy_action, ep.policy_actions[t].as_ref().unwrap_or(&placeholder));
                reward.extend(ep.rewards[t].to_le_bytes());
                let last = t + 1 == ep.len();
                terminated.push((last && ep.terminated) as u8);
                truncated.push((last && ep.truncated) as u8);
                actor.push(ep.actors[t].code());
                intervention.push(ep.interventions[t] as u8);
                has_policy_action.push(ep.policy_actions[t].is_some() as u8);
            }
            start.extend((offset as i64).to_le_bytes());
            length.extend((ep.len() as i64).to_le_bytes());
            seed.extend(ep.seed.to_le_bytes());
            ret.extend(ep.ret().to_le_bytes());
            ep.final_obs.iter().for_each(|v| final_obs.extend(v.to_le_bytes()));
            offset += ep.len();
        }
        let action_tensor = |data| match self.action_space {
            ActionSpace::Discrete => RawTensor::new(Dtype::I64, vec![n], data),
            ActionSpace::Continuous => RawTensor::new(Dtype::F32, vec![n, CONT_ACTION_DIM], data),
        };
        let tensors = vec![
            ("obs", RawTensor::new(Dtype::F32, vec![n, OBS_DIM], obs)),
            ("action", action_tensor(action)),
            ("reward", RawTensor::new(Dtype::F32, vec![n], reward)),
            ("terminated", RawTensor::new(Dtype::U8, vec![n], terminated)),
            ("truncated", RawTensor::new(Dtype::U8, vec![n], truncated)),
            ("actor", RawTensor::new(Dtype::U8, vec![n], actor)),
            ("intervention", RawTensor::new(Dtype::U8, vec![n], intervention)),
            ("policy_action", action_tensor(policy_action)),
            ("has_policy_action", RawTensor::new(Dtype::U8, vec![n], has_policy_action)),
            ("episode_start", RawTensor::new(Dtype::I64, vec![e], start)),
            ("episode_length", RawTensor::new(Dtype::I64, vec![e], length)),
            ("episode_seed", RawTensor::new(Dtype::U64, vec![e], seed)),
            ("episode_return", RawTensor::new(Dtype::F32, vec![e], ret)),
            ("final_obs", RawTensor::new(Dtype::F32, vec![e, OBS_DIM], final_obs)),
        ];
        let infos: Vec<EpisodeInfo> = self
            .episodes
            .iter()
            .map(|ep| EpisodeInfo {
                source: ep.source.clone(),
                outcome: ep.outcome,
                speed: ep.speed,
                included: ep.included,
                id: Some(ep.id),
                parent: ep.branch.map(|b| b.parent),
                branch_step: ep.branch.map(|b| b.step),
                leave_out: ep.leave_out.clone(),
            })
            .collect();
        let metadata = HashMap::from([
            ("format".to_string(), FORMAT.to_string()),
            ("version".to_string(), VERSION.to_string()),
            ("action_space".to_string(), self.action_space.name().to_string()),
            (
                "episodes".to_string(),
                serde_json::to_string(&infos).map_err(|e| DemosError::Malformed(e.to_string()))?,
            ),
        ]);
        safetensors::serialize(tensors, Some(metadata)).map_err(|e| DemosError::Malformed(e.to_string()))
    }

    /// Parses and validates safetensors bytes written by [`Demonstrations::to_safetensors`] (or by
    /// any tool following the documented layout).
    pub fn from_safetensors(bytes: &[u8]) -> Result<Self, DemosError> {
        let (_, header) =
            SafeTensors::read_metadata(bytes).map_err(|e| DemosError::Malformed(e.to_string()))?;
        let file = SafeTensors::deserialize(bytes).map_err(|e| DemosError::Malformed(e.to_string()))?;
        let meta = header.metadata().clone().unwrap_or_default();
        let meta_str = |key: &'static str| {
            meta.get(key).map(String::as_str).ok_or(DemosError::BadMetadata {
                key,
                reason: "missing".to_string(),
            })
        };
        if meta_str("format")? != FORMAT {
            return Err(bad_meta("format", format!("expected `{FORMAT}`")));
        }
        let version = meta_str("version")?;
        if ![VERSION_1, VERSION_2, VERSION].contains(&version) {
            return Err(bad_meta("version", format!("this build reads versions {VERSION_1} to {VERSION}")));
        }
        let per_step_actors = version != VERSION_1;
        let action_space = match meta_str("action_space")? {
            "discrete" => ActionSpace::Discrete,
            "continuous" => ActionSpace::Continuous,
            other => return Err(bad_meta("action_space", format!("unknown value `{other}`"))),
        };

        let obs = read_f32(&file, "obs", Some(OBS_DIM))?;
        let n = obs.len() / OBS_DIM;
        let actions = read_actions(&file, "action", action_space, n)?;
        let reward = read_f32(&file, "reward", None)?;
        expect_rows("reward", reward.len(), n, None)?;
        let terminated = read_flags(&file, "terminated", n)?;
        let truncated = read_flags(&file, "truncated", n)?;
        let start = read_i64(&file, "episode_start", usize::MAX)?;
        let e = start.len();
        let length = read_i64(&file, "episode_length", e)?;
        let seed = read_u64(&file, "episode_seed", e)?;
        let stored_return = read_f32(&file, "episode_return", None)?;
        expect_rows("episode_return", stored_return.len(), e, None)?;
        let final_obs = read_f32(&file, "final_obs", Some(OBS_DIM))?;
        expect_rows("final_obs", final_obs.len() / OBS_DIM, e, Some(OBS_DIM))?;
        let infos: Vec<EpisodeInfo> = serde_json::from_str(meta_str("episodes")?)
            .map_err(|err| bad_meta("episodes", err.to_string()))?;
        if infos.len() != e {
            return Err(bad_meta("episodes", format!("{} entries for {e} episodes", infos.len())));
        }
        let steps = if per_step_actors { Some(read_step_actors(&file, action_space, n)?) } else { None };

        // Episodes must tile the step tensors exactly, in order, without gaps or overlaps.
        let mut expected_start = 0i64;
        for (i, (&s, &len)) in start.iter().zip(&length).enumerate() {
            if s != expected_start {
                return Err(DemosError::BadEpisodeIndex {
                    field: "episode_start",
                    reason: format!("episode {i} starts at {s}, expected {expected_start}"),
                });
            }
            if len < 1 {
                return Err(DemosError::BadEpisodeIndex {
                    field: "episode_length",
                    reason: format!("episode {i} has length {len}"),
                });
            }
            expected_start = s.saturating_add(len);
            if expected_start > n as i64 {
                return Err(DemosError::BadEpisodeIndex {
                    field: "episode_length",
                    reason: format!("episode {i} ends at step {expected_start}, past the {n} steps"),
                });
            }
        }
        if expected_start != n as i64 {
            return Err(DemosError::BadEpisodeIndex {
                field: "episode_length",
                reason: format!("episodes cover {expected_start} steps of {n}"),
            });
        }

        let mut demos = Demonstrations::new(action_space);
        for (i, info) in infos.into_iter().enumerate() {
            let (s, len) = (start[i] as usize, length[i] as usize);
            let range = s..s + len;
            for (field, flags) in [("terminated", &terminated), ("truncated", &truncated)] {
                if let Some(row) = range.clone().take(len - 1).find(|&r| flags[r]) {
                    return Err(DemosError::FlagMidEpisode { field, row });
                }
            }
            let last = s + len - 1;
            let mut episode = Episode::from_source(
                info.source,
                seed[i],
                obs[s * OBS_DIM..(s + len) * OBS_DIM].chunks_exact(OBS_DIM).map(to_obs).collect(),
                actions[range.clone()].to_vec(),
                reward[range.clone()].to_vec(),
                to_obs(&final_obs[i * OBS_DIM..(i + 1) * OBS_DIM]),
                terminated[last],
                truncated[last],
                info.outcome,
            );
            episode.speed = info.speed;
            episode.included = info.included;
            // Files before version 3 have no ids: their flights are numbered in file order.
            episode.id = info.id.unwrap_or(i as u64 + 1);
            episode.branch = match (info.parent, info.branch_step) {
                (None, None) => None,
                (Some(parent), Some(step)) => Some(Branch { parent, step }),
                _ => {
                    return Err(DemosError::BadLink {
                        episode: i,
                        field: "branch_step",
                        reason: "a branch needs both `parent` and `branch_step`".to_string(),
                    });
                }
            };
            validate_leave_out(&info.leave_out, len, i)?;
            episode.leave_out = info.leave_out;
            if let Some(steps) = &steps {
                episode.actors = steps.actors[range.clone()].to_vec();
                episode.interventions = steps.interventions[range.clone()].to_vec();
                episode.policy_actions = steps.policy_actions[range].to_vec();
            }
            validate_episode(&episode, i, action_space, s)?;
            let summed = episode.ret();
            let stored = stored_return[i];
            if !stored.is_finite() {
                return Err(DemosError::NonFinite { field: "episode_return", row: i });
            }
            // Rounding differs between writers (f32 vs f64 sums), not by more than this. Finite
            // rewards can sum past f32's range; that return could not be saved again, so refuse.
            if !summed.is_finite() || (stored - summed).abs() > 1e-3 * summed.abs().max(1.0) {
                return Err(DemosError::ReturnMismatch { episode: i, stored, summed });
            }
            demos.episodes.push(episode);
        }
        validate_links(&demos.episodes)?;
        Ok(demos)
    }

    /// Replaces this dataset with the one in `bytes`, or leaves it untouched if they are invalid.
    pub fn replace_from_safetensors(&mut self, bytes: &[u8]) -> Result<(), DemosError> {
        *self = Self::from_safetensors(bytes)?;
        Ok(())
    }
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct EpisodeInfo {
    source: Source,
    outcome: Option<Outcome>,
    #[serde(default = "real_time")]
    speed: f32,
    #[serde(default = "included_by_default")]
    included: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    id: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    parent: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    branch_step: Option<usize>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    leave_out: Vec<StepRange>,
}

/// Checks leave-out ranges against a flight of `len` steps (`index`: the flight, for the message).
fn validate_leave_out(ranges: &[StepRange], len: usize, index: usize) -> Result<(), DemosError> {
    let bad = |reason| Err(DemosError::BadLink { episode: index, field: "leave_out", reason });
    if ranges.len() > len {
        return bad(format!("{} leave-out ranges for {len} steps", ranges.len()));
    }
    for r in ranges {
        if r.start >= r.end {
            return bad(format!("leave-out range {}..{} is inverted or empty", r.start, r.end));
        }
        if r.end > len {
            return bad(format!("leave-out range {}..{} goes past the flight's {len} steps", r.start, r.end));
        }
    }
    Ok(())
}

/// Sorted, overlapping and touching ranges joined.
fn normalised(mut ranges: Vec<StepRange>) -> Vec<StepRange> {
    ranges.sort_by_key(|r| r.start);
    let mut out: Vec<StepRange> = Vec::with_capacity(ranges.len());
    for r in ranges {
        match out.last_mut() {
            Some(last) if r.start <= last.end => last.end = last.end.max(r.end),
            _ => out.push(r),
        }
    }
    out
}

/// Checks the flights' ids and parent links: ids unique and non-zero, every parent in the set,
/// no cycle, each branch point within its parent and the shared prefix the parent's.
fn validate_links(episodes: &[Episode]) -> Result<(), DemosError> {
    let mut index_of = HashMap::with_capacity(episodes.len());
    for (i, e) in episodes.iter().enumerate() {
        if e.id == 0 {
            return Err(DemosError::BadLink { episode: i, field: "id", reason: "the id 0 is reserved for a flight not yet in a set".into() });
        }
        if let Some(j) = index_of.insert(e.id, i) {
            return Err(DemosError::BadLink { episode: i, field: "id", reason: format!("id {} is also flight {j}'s", e.id) });
        }
    }
    for (i, e) in episodes.iter().enumerate() {
        let Some(b) = e.branch else { continue };
        let bad = |reason: String| Err(DemosError::BadLink { episode: i, field: "parent", reason });
        if !index_of.contains_key(&b.parent) {
            return bad(format!("its parent flight (id {}) is not in the set: it was dropped, or the file is incomplete", b.parent));
        }
    }
    // Following parents from any flight must end at a root within as many hops as there are flights.
    for (i, e) in episodes.iter().enumerate() {
        let mut at = e;
        for _ in 0..=episodes.len() {
            let Some(b) = at.branch else { break };
            at = &episodes[index_of[&b.parent]];
            if std::ptr::eq(at, e) {
                return Err(DemosError::BadLink {
                    episode: i,
                    field: "parent",
                    reason: "its parent links form a cycle (a flight cannot be its own ancestor)".into(),
                });
            }
        }
    }
    for (i, e) in episodes.iter().enumerate() {
        let Some(b) = e.branch else { continue };
        let bad = |reason: String| Err(DemosError::BadLink { episode: i, field: "parent", reason });
        let p = index_of[&b.parent];
        let parent = &episodes[p];
        if b.step > parent.len() {
            return bad(format!("it branches at step {}, past the end of its parent (flight {p}, {} steps)", b.step, parent.len()));
        }
        if b.step >= e.len() {
            return bad(format!("it branches at step {} but has only {} steps: none of its own", b.step, e.len()));
        }
        if parent.seed != e.seed {
            return bad(format!("its seed {} is not its parent's (flight {p}, seed {})", e.seed, parent.seed));
        }
        if let Some(t) = (0..b.step).find(|&t| parent.actions[t] != e.actions[t] || parent.obs[t] != e.obs[t]) {
            return bad(format!("step {t} of the prefix it shares with its parent (flight {p}) differs from the parent's"));
        }
    }
    Ok(())
}

fn real_time() -> f32 {
    1.0
}

fn included_by_default() -> bool {
    true
}

/// The per-step tensors of a version 2 file.
struct StepActors {
    actors: Vec<Actor>,
    interventions: Vec<bool>,
    policy_actions: Vec<Option<Action>>,
}

/// Reads `actor`, `intervention`, `policy_action` and `has_policy_action` (`n` rows each).
/// Whether an intervention sits on a human step is checked per episode, with the rest.
fn read_step_actors(file: &SafeTensors<'_>, space: ActionSpace, n: usize) -> Result<StepActors, DemosError> {
    let actors = read_u8(file, "actor", n)?
        .into_iter()
        .enumerate()
        .map(|(row, code)| {
            Actor::from_code(code).ok_or_else(|| DemosError::BadField {
                field: "actor",
                reason: format!("value {code} at row {row} is not 0 (expert), 1 (human) or 2 (policy)"),
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let interventions = read_flags(file, "intervention", n)?;
    let has = read_flags(file, "has_policy_action", n)?;
    let values = read_actions(file, "policy_action", space, n)?;
    let policy_actions = values.into_iter().zip(has).map(|(a, has)| has.then_some(a)).collect();
    Ok(StepActors { actors, interventions, policy_actions })
}

/// Reads an action tensor (`action` or `policy_action`) of `n` rows in the dataset's kind. A
/// discrete `policy_action` outside 0..=3 becomes an out-of-range marker that the per-episode check
/// reports only where a policy action is present (an absent one may hold any placeholder, e.g. -1).
fn read_actions(file: &SafeTensors<'_>, name: &'static str, space: ActionSpace, n: usize) -> Result<Vec<Action>, DemosError> {
    Ok(match space {
        ActionSpace::Discrete => read_i64(file, name, n)?
            .into_iter()
            .enumerate()
            .map(|(row, a)| match u8::try_from(a) {
                Ok(d) if usize::from(d) < N_DISCRETE_ACTIONS => Ok(Action::Discrete(d)),
                _ if name == "policy_action" => Ok(Action::Discrete(u8::MAX)),
                _ => Err(DemosError::ActionOutOfRange { row, value: a.to_string(), space: "discrete" }),
            })
            .collect::<Result<_, _>>()?,
        ActionSpace::Continuous => {
            let flat = read_f32(file, name, Some(CONT_ACTION_DIM))?;
            expect_rows(name, flat.len() / CONT_ACTION_DIM, n, Some(CONT_ACTION_DIM))?;
            flat.chunks_exact(CONT_ACTION_DIM).map(|c| Action::Continuous([c[0], c[1]])).collect()
        }
    })
}

fn push_action(bytes: &mut Vec<u8>, action: &Action) {
    match *action {
        Action::Discrete(d) => bytes.extend((d as i64).to_le_bytes()),
        Action::Continuous(c) => c.iter().for_each(|v| bytes.extend(v.to_le_bytes())),
    }
}

/// Checks an episode's internal consistency. `first_row` is the row of its first step in the
/// file, so that errors point at the same row a Python user would look at.
fn validate_episode(
    ep: &Episode,
    index: usize,
    space: ActionSpace,
    first_row: usize,
) -> Result<(), DemosError> {
    if ep.actions.is_empty() {
        return Err(DemosError::EmptyEpisode(index));
    }
    let per_step = [
        ("obs", ep.obs.len()),
        ("reward", ep.rewards.len()),
        ("actor", ep.actors.len()),
        ("intervention", ep.interventions.len()),
        ("policy_action", ep.policy_actions.len()),
    ];
    for (field, found) in per_step {
        if found != ep.actions.len() {
            return Err(DemosError::LengthMismatch { episode: index, field, expected: ep.actions.len(), found });
        }
    }
    if ep.terminated && ep.truncated {
        return Err(DemosError::BothEndFlags { field: "truncated", episode: index });
    }
    for (t, o) in ep.obs.iter().enumerate() {
        if o.iter().any(|v| !v.is_finite()) {
            return Err(DemosError::NonFinite { field: "obs", row: first_row + t });
        }
    }
    for (t, a) in ep.actions.iter().enumerate() {
        let row = first_row + t;
        match (*a, space) {
            (Action::Discrete(d), ActionSpace::Discrete) => {
                if d as usize >= N_DISCRETE_ACTIONS {
                    return Err(DemosError::ActionOutOfRange { row, value: d.to_string(), space: "discrete" });
                }
            }
            (Action::Continuous(c), ActionSpace::Continuous) => {
                if c.iter().any(|v| !v.is_finite()) {
                    return Err(DemosError::NonFinite { field: "action", row });
                }
                if c.iter().any(|v| v.abs() > 1.0) {
                    return Err(DemosError::ActionOutOfRange { row, value: format!("{c:?}"), space: "continuous" });
                }
            }
            (found, expected) => return Err(DemosError::WrongActionKind { row, expected, found }),
        }
    }
    if let Some(t) = ep.rewards.iter().position(|r| !r.is_finite()) {
        return Err(DemosError::NonFinite { field: "reward", row: first_row + t });
    }
    if ep.final_obs.iter().any(|v| !v.is_finite()) {
        return Err(DemosError::NonFinite { field: "final_obs", row: index });
    }
    if let Some(t) = (0..ep.len()).find(|&t| ep.interventions[t] && ep.actors[t] != Actor::Human) {
        return Err(DemosError::BadField {
            field: "intervention",
            reason: format!("set at row {}, whose actor is {:?}, not human", first_row + t, ep.actors[t]),
        });
    }
    for (t, a) in ep.policy_actions.iter().enumerate() {
        let ok = match (a, space) {
            (None, _) => true,
            (Some(Action::Discrete(d)), ActionSpace::Discrete) => usize::from(*d) < N_DISCRETE_ACTIONS,
            (Some(Action::Continuous(c)), ActionSpace::Continuous) => c.iter().all(|v| v.is_finite() && v.abs() <= 1.0),
            _ => false,
        };
        if !ok {
            return Err(DemosError::BadField {
                field: "policy_action",
                reason: format!("row {} is not a finite {} action in range", first_row + t, space.name()),
            });
        }
    }
    if !(ep.speed.is_finite() && ep.speed > 0.0 && ep.speed <= MAX_SPEED) {
        return Err(DemosError::BadField {
            field: "speed",
            reason: format!("episode {index} was flown at {}, expected a number in (0, {MAX_SPEED}]", ep.speed),
        });
    }
    Ok(())
}

fn bad_meta(key: &'static str, reason: String) -> DemosError {
    DemosError::BadMetadata { key, reason }
}

fn to_obs(values: &[f32]) -> Obs {
    let mut obs = [0.0; OBS_DIM];
    obs.copy_from_slice(values);
    obs
}

/// A tensor owned as little-endian bytes, for `safetensors::serialize`.
struct RawTensor {
    dtype: Dtype,
    shape: Vec<usize>,
    data: Vec<u8>,
}

impl RawTensor {
    fn new(dtype: Dtype, shape: Vec<usize>, data: Vec<u8>) -> Self {
        Self { dtype, shape, data }
    }
}

impl View for RawTensor {
    fn dtype(&self) -> Dtype {
        self.dtype
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> Cow<'_, [u8]> {
        Cow::Borrowed(&self.data)
    }
    fn data_len(&self) -> usize {
        self.data.len()
    }
}

/// Fetches a tensor and checks its dtype. safetensors has already checked that the byte length
/// matches dtype and shape.
fn tensor<'a>(
    file: &'a SafeTensors<'a>,
    name: &'static str,
    dtype: Dtype,
    dtype_name: &'static str,
) -> Result<safetensors::tensor::TensorView<'a>, DemosError> {
    let view = file.tensor(name).map_err(|_| DemosError::MissingTensor(name))?;
    if view.dtype() != dtype {
        return Err(DemosError::WrongDtype { name, expected: dtype_name, found: format!("{:?}", view.dtype()) });
    }
    Ok(view)
}

/// Checks that a tensor is `[rows]` (`cols == None`) or `[rows, cols]`.
fn expect_rows(name: &'static str, found_rows: usize, rows: usize, cols: Option<usize>) -> Result<(), DemosError> {
    if found_rows != rows {
        let expected = match cols {
            None => format!("[{rows}]"),
            Some(c) => format!("[{rows}, {c}]"),
        };
        let found = match cols {
            None => vec![found_rows],
            Some(c) => vec![found_rows, c],
        };
        return Err(DemosError::WrongShape { name, expected, found });
    }
    Ok(())
}

fn check_shape(name: &'static str, shape: &[usize], cols: Option<usize>) -> Result<(), DemosError> {
    let ok = match cols {
        None => shape.len() == 1,
        Some(c) => shape.len() == 2 && shape[1] == c,
    };
    if !ok {
        let expected = match cols {
            None => "[rows]".to_string(),
            Some(c) => format!("[rows, {c}]"),
        };
        return Err(DemosError::WrongShape { name, expected, found: shape.to_vec() });
    }
    Ok(())
}

/// Reads an F32 tensor of shape `[rows]` or `[rows, cols]`, rejecting non-finite values.
fn read_f32(file: &SafeTensors<'_>, name: &'static str, cols: Option<usize>) -> Result<Vec<f32>, DemosError> {
    let view = tensor(file, name, Dtype::F32, "F32")?;
    check_shape(name, view.shape(), cols)?;
    let values: Vec<f32> =
        view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        return Err(DemosError::NonFinite { field: name, row: i / cols.unwrap_or(1) });
    }
    Ok(values)
}

/// Reads an I64 tensor of shape `[rows]`; `rows == usize::MAX` accepts any length.
fn read_i64(file: &SafeTensors<'_>, name: &'static str, rows: usize) -> Result<Vec<i64>, DemosError> {
    let view = tensor(file, name, Dtype::I64, "I64")?;
    check_shape(name, view.shape(), None)?;
    if rows != usize::MAX {
        expect_rows(name, view.shape()[0], rows, None)?;
    }
    Ok(view.data().chunks_exact(8).map(|b| i64::from_le_bytes(b.try_into().expect("8 bytes"))).collect())
}

fn read_u64(file: &SafeTensors<'_>, name: &'static str, rows: usize) -> Result<Vec<u64>, DemosError> {
    let view = tensor(file, name, Dtype::U64, "U64")?;
    check_shape(name, view.shape(), None)?;
    expect_rows(name, view.shape()[0], rows, None)?;
    Ok(view.data().chunks_exact(8).map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes"))).collect())
}

fn read_u8(file: &SafeTensors<'_>, name: &'static str, rows: usize) -> Result<Vec<u8>, DemosError> {
    let view = tensor(file, name, Dtype::U8, "U8")?;
    check_shape(name, view.shape(), None)?;
    expect_rows(name, view.shape()[0], rows, None)?;
    Ok(view.data().to_vec())
}

fn read_flags(file: &SafeTensors<'_>, name: &'static str, rows: usize) -> Result<Vec<bool>, DemosError> {
    let view = tensor(file, name, Dtype::U8, "U8")?;
    check_shape(name, view.shape(), None)?;
    expect_rows(name, view.shape()[0], rows, None)?;
    view.data()
        .iter()
        .enumerate()
        .map(|(row, &b)| match b {
            0 => Ok(false),
            1 => Ok(true),
            _ => Err(DemosError::BadEpisodeIndex { field: name, reason: format!("value {b} at row {row} is not 0 or 1") }),
        })
        .collect()
}

/// Builds an [`Episode`] step by step, for callers that drive the env themselves (the page records
/// a human's flight this way, one key-press-driven step per animation frame).
#[derive(Clone, Debug)]
pub struct EpisodeRecorder {
    episode: Episode,
    /// Each step's actor where the caller named one; the others get the source's at `finish`,
    /// because the page names a flight's source only once the flight is kept.
    actors: Vec<Option<Actor>>,
    done: bool,
}

/// What the env applied: it clips continuous actions, and the file format promises [-1, 1].
fn applied(action: Action) -> Action {
    match action {
        Action::Continuous(c) => Action::Continuous(c.map(|v| v.clamp(-1.0, 1.0))),
        discrete => discrete,
    }
}

impl EpisodeRecorder {
    /// Starts an episode from the observation `reset(seed)` returned.
    pub fn new(source: Source, seed: u64, reset_obs: Obs) -> Self {
        let episode =
            Episode::from_source(source, seed, Vec::new(), Vec::new(), Vec::new(), reset_obs, false, false, None);
        Self { episode, actors: Vec::new(), done: false }
    }

    /// The observation the next action is chosen from.
    pub fn current_obs(&self) -> &Obs {
        &self.episode.final_obs
    }

    /// Records that `action` was taken from the current observation and produced `step`; its
    /// actor is the episode's source's.
    pub fn record(&mut self, action: Action, step: &Step) -> Result<(), DemosError> {
        self.record_by(action, step, None, None)
    }

    /// Like [`EpisodeRecorder::record`], naming who chose `action` and what the flying policy
    /// would have done (`None` where no policy flew). A human step with a policy action is a
    /// take-over step.
    pub fn record_by(
        &mut self,
        action: Action,
        step: &Step,
        actor: Option<Actor>,
        policy_action: Option<Action>,
    ) -> Result<(), DemosError> {
        if self.done {
            return Err(DemosError::EpisodeOver);
        }
        let ep = &mut self.episode;
        ep.obs.push(ep.final_obs);
        ep.actions.push(applied(action));
        ep.policy_actions.push(policy_action.map(applied));
        self.actors.push(actor);
        ep.rewards.push(step.reward);
        ep.final_obs = step.obs;
        ep.terminated = step.terminated;
        ep.truncated = step.truncated && !step.terminated;
        ep.outcome = step.outcome;
        self.done = step.terminated || step.truncated;
        Ok(())
    }

    pub fn is_done(&self) -> bool {
        self.done
    }

    pub fn len(&self) -> usize {
        self.episode.len()
    }

    pub fn is_empty(&self) -> bool {
        self.episode.is_empty()
    }

    /// Ends the recording. An unfinished flight (the human stopped) is marked truncated, so that
    /// learners do not treat its last state as terminal.
    pub fn finish(self) -> Result<Episode, DemosError> {
        let source = self.episode.source.clone();
        self.finish_as(source)
    }

    /// Ends the recording as a flight of `source`: steps recorded without an actor get
    /// `source`'s (see [`Actor::of_source`]).
    pub fn finish_as(self, source: Source) -> Result<Episode, DemosError> {
        let Self { mut episode, actors, done } = self;
        if episode.is_empty() {
            return Err(DemosError::EmptyEpisode(0));
        }
        if !done {
            episode.truncated = true;
        }
        let default = Actor::of_source(&source);
        episode.source = source;
        episode.actors = actors.into_iter().map(|a| a.unwrap_or(default)).collect();
        for t in 0..episode.len() {
            if episode.actors[t] == Actor::Policy && episode.policy_actions[t].is_none() {
                episode.policy_actions[t] = Some(episode.actions[t]);
            }
        }
        episode.interventions =
            (0..episode.len()).map(|t| episode.actors[t] == Actor::Human && episode.policy_actions[t].is_some()).collect();
        Ok(episode)
    }
}

/// Runs `policy` for one episode per seed and records every step.
pub fn record<P: FnMut(&Obs) -> Action>(
    config: &Config,
    seeds: &[u64],
    source: Source,
    mut policy: P,
) -> Result<Demonstrations, DemosError> {
    try_record(config, seeds, source, |obs| Ok::<_, DemosError>(policy(obs)))
}

/// [`record`] for a policy that can fail (a trained agent): its first error ends the recording
/// and is returned, so that no flight goes on with a made-up action.
pub fn try_record<E: From<DemosError>, P: FnMut(&Obs) -> Result<Action, E>>(
    config: &Config,
    seeds: &[u64],
    source: Source,
    mut policy: P,
) -> Result<Demonstrations, E> {
    let mut env = LunarLander::new(config.clone()).map_err(DemosError::from)?;
    let mut demos = Demonstrations::new(ActionSpace::of(config));
    for &seed in seeds {
        let mut recorder = EpisodeRecorder::new(source.clone(), seed, env.reset(seed));
        while !recorder.is_done() {
            let action = policy(recorder.current_obs())?;
            let step = env.step(action);
            recorder.record(action, &step)?;
        }
        demos.push(recorder.finish()?)?;
    }
    Ok(demos)
}

/// Records the built-in heuristic expert, one episode per seed.
pub fn record_heuristic(config: &Config, seeds: &[u64]) -> Result<Demonstrations, DemosError> {
    let continuous = config.continuous;
    record(config, seeds, Source::Heuristic, |obs| crate::env::heuristic(obs, continuous))
}
