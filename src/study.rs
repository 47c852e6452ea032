//! A hyperparameter study of one agent: its search space (the registry's default ranges, narrowed,
//! widened or fixed by a space file), the trials asked of a [`tune`] sampler, their evaluations
//! told to a pruner, and the study file that holds all of it.
//!
//! Each trial is a training [`Session`] of `steps` env steps with a greedy evaluation every
//! `eval_every` steps on the session's evaluation seeds (from `DEFAULT_EVAL_FIRST_SEED`,
//! disjoint from the hashed training seeds); each evaluation's mean return is an intermediate
//! value, reported at the nominal step `k · eval_every`, and the trial's objective is the mean
//! of its last `last_k` evaluations ([`tune::objective`]). Trial `n` trains with seed
//! `seed + n`, or, with `seeds_per_trial` = k > 1, one run per seed `seed + n·k + j` (j < k), its
//! values the runs' means.
//!
//! No threads, clock or files here: the caller runs [`run_trial`] where it likes (`lunar tune`:
//! std threads; the page: workers), holding the [`Study`] between calls, and writes the study
//! file ([`Study::to_json`]) when it likes. A study read back ([`Study::from_json`]) keeps its
//! complete, pruned and failed trials and re-runs its running ones from scratch with the same
//! parameters.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::agents::registry::{self, AgentInfo, Param, ParamType, SearchRange};
use crate::agents::{self, AgentSetup};
use crate::env;
use crate::session::{Session, SessionConfig};
use crate::tune::{self, Dimension, Dist, Intermediate, Params, Pruner, Sampler, Space, SpaceError, Trial, TrialState};

pub const FORMAT: &str = "lunar-lab-study";
pub const VERSION: u32 = 1;
/// Readers refuse larger study and space files before parsing them.
pub const MAX_FILE_BYTES: usize = 64 << 20;
pub const MAX_TRIALS: usize = 100_000;
const MAX_EVAL_EPISODES: usize = 10_000;
/// Greedy episodes per evaluation unless a study says otherwise.
pub const DEFAULT_EVAL_EPISODES: usize = 10;

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct StudyError(pub String);

impl From<SpaceError> for StudyError {
    fn from(e: SpaceError) -> Self {
        StudyError(e.to_string())
    }
}

fn err<T>(message: impl Into<String>) -> Result<T, StudyError> {
    Err(StudyError(message.into()))
}

/// What a study runs; fixed for its life (a resumed study must be asked for the same).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Settings {
    pub agent: String,
    /// Env steps per trial.
    pub steps: u64,
    pub eval_every: u64,
    pub eval_episodes: usize,
    /// The objective averages this many of a trial's last evaluations.
    pub last_k: usize,
    /// Of the sampler; trial `n` trains with seeds `seed + n·k` to `seed + n·k + k − 1`, `k` =
    /// `seeds_per_trial`.
    pub seed: u64,
    pub sampler: Sampler,
    pub pruner: Pruner,
    /// Training seeds per trial; a trial's value at each step is their mean (files from before
    /// this field: 1).
    #[serde(default = "one_seed")]
    pub seeds_per_trial: usize,
}

fn one_seed() -> usize {
    1
}

/// More seeds than this per trial is a typing error, not a study.
pub const MAX_SEEDS_PER_TRIAL: usize = 100;

impl Settings {
    fn validate(&self) -> Result<&'static AgentInfo, StudyError> {
        let info = registry::info(&self.agent).map_err(|e| StudyError(e.to_string()))?;
        if info.budget.is_none() {
            return err(format!("`{}` has no env-step budget to tune over (its length is in its hyperparameters)", info.name));
        }
        if self.steps == 0 {
            return err("steps must be at least 1");
        }
        if self.eval_every == 0 || self.eval_every > self.steps {
            return err(format!("eval_every must be between 1 and the {} steps of a trial, got {}", self.steps, self.eval_every));
        }
        if self.eval_episodes == 0 || self.eval_episodes > MAX_EVAL_EPISODES {
            return err(format!("eval_episodes must be between 1 and {MAX_EVAL_EPISODES}, got {}", self.eval_episodes));
        }
        if self.last_k == 0 {
            return err("last_k must be at least 1");
        }
        if !(1..=MAX_SEEDS_PER_TRIAL).contains(&self.seeds_per_trial) {
            return err(format!("seeds_per_trial must be between 1 and {MAX_SEEDS_PER_TRIAL}, got {}", self.seeds_per_trial));
        }
        match &self.sampler {
            Sampler::Tpe(c) if c.n_ei_candidates == 0 || !(c.prior_weight > 0.0 && c.prior_weight.is_finite()) => {
                return err("the TPE sampler needs n_ei_candidates >= 1 and a positive prior_weight");
            }
            _ => {}
        }
        if let Pruner::Asha { min_resource: 0, .. } | Pruner::Asha { reduction_factor: 0..=1, .. } = self.pruner {
            return err("ASHA needs min_resource >= 1 and reduction_factor >= 2");
        }
        Ok(info)
    }
}

/// Every hyperparameter of an agent under its full (dotted) name.
fn all_params(info: &AgentInfo) -> Vec<(String, &'static Param)> {
    let mut out: Vec<(String, &'static Param)> = info.params.iter().map(|p| (p.name.to_string(), p)).collect();
    for (prefix, nested) in info.nested {
        out.extend(nested.iter().map(|p| (format!("{prefix}.{}", p.name), p)));
    }
    out
}

/// A registry range as a distribution.
fn dist_of(param: &Param, range: SearchRange) -> Dist {
    match range {
        SearchRange::Float { low, high, log } => Dist::Float { low, high, log },
        SearchRange::Int { low, high, log } => Dist::Int { low, high, log },
        SearchRange::Values { values: [] } => Dist::Categorical {
            values: match param.ty {
                ParamType::Bool => vec![false.into(), true.into()],
                _ => param.choices.iter().map(|c| Value::from(*c)).collect(),
            },
        },
        SearchRange::Values { values } => Dist::Categorical {
            values: values.iter().map(|v| serde_json::from_str(v).expect("the registry's search values are JSON")).collect(),
        },
    }
}

/// The registry's default search space of an agent, in table order (nested configs last).
pub fn default_space(info: &AgentInfo) -> Space {
    all_params(info)
        .into_iter()
        .filter_map(|(name, p)| p.search.map(|range| Dimension { name, dist: dist_of(p, range) }))
        .collect()
}

/// Whether `v` is a value the registry accepts for `param` (type and bounds).
fn check_value(name: &str, param: &Param, v: &Value) -> Result<(), SpaceError> {
    let bad = |what: String| Err(SpaceError::new(name, what));
    let in_bounds = |x: f64| -> Result<(), SpaceError> {
        if !x.is_finite() {
            return bad(format!("{x} is not a finite number"));
        }
        match param.min {
            Some(m) if param.min_exclusive && x <= m => return bad(format!("{x} is out of bounds: must be above {m}")),
            Some(m) if x < m => return bad(format!("{x} is out of bounds: must be at least {m}")),
            _ => {}
        }
        match param.max {
            Some(m) if x > m => bad(format!("{x} is out of bounds: must be at most {m}")),
            _ => Ok(()),
        }
    };
    match param.ty {
        ParamType::Int => match v.as_i64() {
            Some(x) => in_bounds(x as f64),
            None => bad(format!("{v} is not an integer")),
        },
        ParamType::Float => match v.as_f64() {
            Some(x) => in_bounds(x),
            None => bad(format!("{v} is not a number")),
        },
        ParamType::OptionalFloat => match v {
            Value::Null => Ok(()),
            _ => v.as_f64().map_or_else(|| bad(format!("{v} is neither a number nor null")), in_bounds),
        },
        ParamType::Bool => match v {
            Value::Bool(_) => Ok(()),
            _ => bad(format!("{v} is not true or false")),
        },
        ParamType::Choice => match v.as_str() {
            Some(s) if param.choices.contains(&s) => Ok(()),
            _ => bad(format!("{v} is not one of {}", param.choices.join(", "))),
        },
        ParamType::Layers => match v.as_array() {
            Some(a) if !a.is_empty() => {
                for x in a {
                    match x.as_u64() {
                        Some(w) => in_bounds(w as f64)?,
                        None => return bad(format!("layer width {x} is not a positive integer")),
                    }
                }
                Ok(())
            }
            _ => bad(format!("{v} is not a non-empty list of layer widths")),
        },
    }
}

/// Checks a dimension against its registry parameter: a range of the right kind within bounds,
/// categorical values the parameter accepts.
fn check_dimension(name: &str, param: &Param, dist: &Dist) -> Result<(), SpaceError> {
    dist.validate(name)?;
    match dist {
        Dist::Float { low, high, .. } => {
            if !matches!(param.ty, ParamType::Float | ParamType::OptionalFloat) {
                return Err(SpaceError::new(name, "a real range needs a real-valued parameter (give {\"values\": [...]})"));
            }
            check_value(name, param, &Value::from(*low))?;
            check_value(name, param, &Value::from(*high))
        }
        Dist::Int { low, high, .. } => {
            if param.ty != ParamType::Int {
                return Err(SpaceError::new(name, "an integer range needs an integer parameter"));
            }
            check_value(name, param, &Value::from(*low))?;
            check_value(name, param, &Value::from(*high))
        }
        Dist::Categorical { values } => values.iter().try_for_each(|v| check_value(name, param, v)),
    }
}

fn lookup(params: &[(String, &'static Param)], info: &AgentInfo, name: &str) -> Result<&'static Param, SpaceError> {
    if info.budget == Some(name) {
        return Err(SpaceError::new(name, "is the trial's length: set it with the study's steps (--steps), not in the space"));
    }
    params.iter().find(|(n, _)| n == name).map(|(_, p)| *p).ok_or_else(|| {
        let names: Vec<&str> = params.iter().map(|(n, _)| n.as_str()).collect();
        SpaceError::new(name, format!("unknown parameter of `{}` (its parameters: {})", info.name, names.join(", ")))
    })
}

/// The space of a study: the registry's defaults with a space file's changes. The file is a JSON
/// object by parameter name: `{"low": a, "high": b, "log": true}` searches a range (`log`
/// defaults to the registry range's scale; integer parameters get integer ranges),
/// `{"values": [...]}` a categorical, and any other value fixes the parameter. A parameter
/// without a default range may be searched this way too. Returns the space and the fixed values.
pub fn resolve_space(info: &AgentInfo, file: Option<&str>) -> Result<(Space, Params), StudyError> {
    let mut space = default_space(info);
    let mut fixed = Params::new();
    let params = all_params(info);
    if let Some(text) = file {
        if text.len() > MAX_FILE_BYTES {
            return err(format!("the space file is over {MAX_FILE_BYTES} bytes"));
        }
        let value: Value = serde_json::from_str(text).map_err(|e| StudyError(format!("the space file is not JSON: {e}")))?;
        let Value::Object(entries) = value else {
            return err("the space file must be a JSON object of parameters, e.g. {\"learning_rate\": {\"low\": 1e-4, \"high\": 1e-3, \"log\": true}}");
        };
        for (name, spec) in entries {
            let param = lookup(&params, info, &name)?;
            let position = space.iter().position(|d| d.name == name);
            let dist = match &spec {
                Value::Object(o) if o.contains_key("values") => {
                    if let Some(k) = o.keys().find(|k| *k != "values") {
                        return Err(SpaceError::new(&name, format!("`{k}` does not go with `values`")).into());
                    }
                    let Some(values) = o["values"].as_array() else {
                        return Err(SpaceError::new(&name, "`values` must be a list").into());
                    };
                    Some(Dist::Categorical { values: values.clone() })
                }
                Value::Object(o) => {
                    if let Some(k) = o.keys().find(|k| !matches!(k.as_str(), "low" | "high" | "log")) {
                        return Err(SpaceError::new(&name, format!("unknown key `{k}` (a range has low, high and log; a categorical has values)")).into());
                    }
                    let bound = |key: &str| o.get(key).ok_or_else(|| SpaceError::new(&name, format!("a range needs `{key}`")));
                    let (low, high) = (bound("low")?, bound("high")?);
                    let default_log = position.is_some_and(|i| matches!(space[i].dist, Dist::Float { log: true, .. } | Dist::Int { log: true, .. }));
                    let log = match o.get("log") {
                        None => default_log,
                        Some(Value::Bool(b)) => *b,
                        Some(v) => return Err(SpaceError::new(&name, format!("`log` must be true or false, got {v}")).into()),
                    };
                    let number = |v: &Value| v.as_f64().ok_or_else(|| SpaceError::new(&name, format!("range bound {v} is not a number")));
                    Some(if param.ty == ParamType::Int {
                        let int = |v: &Value| v.as_i64().ok_or_else(|| SpaceError::new(&name, format!("range bound {v} is not an integer")));
                        Dist::Int { low: int(low)?, high: int(high)?, log }
                    } else {
                        Dist::Float { low: number(low)?, high: number(high)?, log }
                    })
                }
                _ => None,
            };
            match dist {
                Some(dist) => {
                    check_dimension(&name, param, &dist)?;
                    fixed.remove(&name);
                    match position {
                        Some(i) => space[i].dist = dist,
                        None => space.push(Dimension { name, dist }),
                    }
                }
                None => {
                    check_value(&name, param, &spec)?;
                    if let Some(i) = position {
                        space.remove(i);
                    }
                    fixed.insert(name, spec);
                }
            }
        }
    }
    tune::validate_space(&space)?;
    for d in &space {
        check_dimension(&d.name, lookup(&params, info, &d.name)?, &d.dist)?;
    }
    Ok((space, fixed))
}

/// How a trial ended without an error.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Ended {
    Complete,
    Pruned,
}

/// A trial handed out by [`Study::ask`].
#[derive(Clone, Debug, PartialEq)]
pub struct Ask {
    pub number: usize,
    pub params: Params,
    /// The hyperparameters to train with: a JSON object over the agent's defaults.
    pub config: Value,
    /// Its first training seed (see [`Settings::seed`]).
    pub seed: u64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Study {
    pub format: String,
    pub version: u32,
    pub settings: Settings,
    pub space: Space,
    pub fixed: Params,
    pub trials: Vec<Trial>,
    /// Trials given before the sampler's (Optuna's `enqueue_trial`): trial `n` <
    /// `enqueued.len()` runs `enqueued[n]` instead of a draw, so a study can measure a known
    /// configuration (the defaults, last study's best) under its own objective and start from it
    /// (files from before this field: none).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub enqueued: Vec<Params>,
    /// Trials interrupted while running, to be run again first.
    #[serde(skip)]
    rerun: VecDeque<usize>,
}

impl Study {
    /// A new study; `space_file` is the text of a space file (see [`resolve_space`]).
    pub fn new(settings: Settings, space_file: Option<&str>) -> Result<Self, StudyError> {
        let info = settings.validate()?;
        let (space, fixed) = resolve_space(info, space_file)?;
        Ok(Self { format: FORMAT.into(), version: VERSION, settings, space, fixed, trials: Vec::new(), enqueued: Vec::new(), rerun: VecDeque::new() })
    }

    pub fn info(&self) -> &'static AgentInfo {
        registry::info(&self.settings.agent).expect("a study's agent was checked when it was made or read")
    }

    /// A study file read back, checked through (agent, settings, space against the registry,
    /// every trial's parameters, states and curve); `agent`: the agent it must be a study of.
    pub fn from_json(text: &str, agent: &str) -> Result<Self, StudyError> {
        if text.len() > MAX_FILE_BYTES {
            return err(format!("the study file is over {MAX_FILE_BYTES} bytes"));
        }
        let raw: Value = serde_json::from_str(text).map_err(|e| StudyError(format!("the study file is not JSON: {e}")))?;
        if raw.get("format").and_then(Value::as_str) != Some(FORMAT) {
            return err(format!("not a study file (no \"format\": \"{FORMAT}\")"));
        }
        match raw.get("version").and_then(Value::as_u64) {
            Some(v) if v == VERSION as u64 => {}
            v => return err(format!("study file version {v:?}, this build reads version {VERSION}")),
        }
        if let Some(found) = raw.pointer("/settings/agent").and_then(Value::as_str)
            && found != agent
        {
            return err(format!("the study file is a study of `{found}`, not `{agent}`"));
        }
        // The space's entries are read through a tagged enum, which would pass over a stray key.
        for entry in raw.get("space").and_then(Value::as_array).into_iter().flatten() {
            let name = entry.get("name").and_then(Value::as_str).unwrap_or("?");
            let allowed: &[&str] = match entry.get("kind").and_then(Value::as_str) {
                Some("categorical") => &["name", "kind", "values"],
                _ => &["name", "kind", "low", "high", "log"],
            };
            if let Some(key) = entry.as_object().and_then(|o| o.keys().find(|k| !allowed.contains(&k.as_str()))) {
                return Err(SpaceError::new(name, format!("the study's space has a stray `{key}`")).into());
            }
        }
        let mut study: Study = serde_json::from_value(raw).map_err(|e| StudyError(format!("the study file does not read as a study: {e}")))?;
        let info = study.settings.validate()?;
        let params = all_params(info);
        tune::validate_space(&study.space)?;
        for d in &study.space {
            check_dimension(&d.name, lookup(&params, info, &d.name)?, &d.dist)?;
        }
        for (name, v) in &study.fixed {
            check_value(name, lookup(&params, info, name)?, v)?;
            if study.space.iter().any(|d| &d.name == name) {
                return Err(SpaceError::new(name, "is both fixed and searched").into());
            }
        }
        if study.trials.len() > MAX_TRIALS {
            return err(format!("the study file holds more than {MAX_TRIALS} trials"));
        }
        if study.enqueued.len() > MAX_TRIALS {
            return err(format!("the study file enqueues more than {MAX_TRIALS} trials"));
        }
        for (i, params) in study.enqueued.iter().enumerate() {
            study.check_params(params).map_err(|what| StudyError(format!("enqueued trial {i}: {what}")))?;
        }
        for (i, t) in study.trials.iter().enumerate() {
            let bad = |what: String| err(format!("trial {i}: {what}"));
            if study.enqueued.get(i).is_some_and(|p| p != &t.params) {
                return bad("its parameters are not the ones enqueued for it".into());
            }
            if t.number != i {
                return bad(format!("numbered {} (trials are numbered 0, 1, 2, ... in order)", t.number));
            }
            if let Err(what) = study.check_params(&t.params) {
                return bad(what);
            }
            if t.intermediate.windows(2).any(|w| w[0].step >= w[1].step) || t.intermediate.iter().any(|p| !p.value.is_finite()) {
                return bad("its intermediate values must be finite, at increasing steps".into());
            }
            if t.intermediate.last().is_some_and(|p| p.step > study.settings.steps) {
                return bad("has an evaluation past the trial's steps".into());
            }
            let value_ok = match t.state {
                TrialState::Complete => t.value.is_some_and(f64::is_finite) && !t.intermediate.is_empty(),
                _ => t.value.is_none(),
            };
            if !value_ok {
                return bad(format!("a {:?} trial with value {:?}", t.state, t.value));
            }
        }
        study.rerun = study.trials.iter().filter(|t| t.state == TrialState::Running).map(|t| t.number).collect();
        Ok(study)
    }

    /// Whether `params` names each dimension of the space once, with a value inside it.
    fn check_params(&self, params: &Params) -> Result<(), String> {
        if params.len() != self.space.len() {
            return Err("its parameters are not the space's".into());
        }
        for d in &self.space {
            match params.get(&d.name) {
                Some(v) if d.dist.contains(v) => {}
                Some(v) => return Err(format!("`{}` = {v} lies outside the space", d.name)),
                None => return Err(format!("has no `{}`", d.name)),
            }
        }
        Ok(())
    }

    /// Queues a trial of `values`, a JSON object of searched parameters; those it leaves out take
    /// the agent's defaults (`{}`: the defaults themselves). Refused for a parameter the space
    /// does not search, a value (given or default) outside the space, and once the sampler has
    /// drawn a trial, since the queue comes first.
    pub fn enqueue(&mut self, values: &Value) -> Result<(), StudyError> {
        let Some(given) = values.as_object() else {
            return err("an enqueued trial is a JSON object of parameter values");
        };
        if self.trials.len() > self.enqueued.len() {
            return err("trials can only be enqueued before the sampler's first one");
        }
        if self.enqueued.len() >= MAX_TRIALS {
            return err(format!("more than {MAX_TRIALS} enqueued trials"));
        }
        let info = self.info();
        let all = all_params(info);
        for name in given.keys() {
            lookup(&all, info, name)?;
            if self.fixed.contains_key(name) {
                return Err(SpaceError::new(name, "is fixed by the space, not searched: it cannot be enqueued").into());
            }
            if !self.space.iter().any(|d| &d.name == name) {
                return Err(SpaceError::new(name, "is not searched by this space: it cannot be enqueued").into());
            }
        }
        let defaults = (info.defaults)();
        let mut params = Params::new();
        for d in &self.space {
            let (v, whose) = match given.get(&d.name) {
                Some(v) => (v.clone(), "the enqueued value"),
                None => (defaults.pointer(&format!("/{}", d.name.replace('.', "/"))).cloned().unwrap_or(Value::Null), "its default"),
            };
            if !d.dist.contains(&v) {
                return Err(SpaceError::new(&d.name, format!("{whose} {v} lies outside the space ({})", serde_json::to_string(&d.dist).unwrap_or_default())).into());
            }
            params.insert(d.name.clone(), v);
        }
        self.enqueued.push(params);
        Ok(())
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("studies serialise to JSON")
    }

    /// Refuses to resume this study under other settings or another space, naming what differs.
    pub fn check_same(&self, settings: &Settings, space_file: Option<&str>) -> Result<(), StudyError> {
        let (a, b) = (&self.settings, settings);
        let differs = [
            ("agent", a.agent != b.agent),
            ("steps", a.steps != b.steps),
            ("eval_every", a.eval_every != b.eval_every),
            ("eval_episodes", a.eval_episodes != b.eval_episodes),
            ("last_k", a.last_k != b.last_k),
            ("seed", a.seed != b.seed),
            ("seeds_per_trial", a.seeds_per_trial != b.seeds_per_trial),
            ("sampler", a.sampler != b.sampler),
            ("pruner", a.pruner != b.pruner),
        ];
        if let Some((what, _)) = differs.iter().find(|(_, d)| *d) {
            return err(format!("the study was run with another {what} ({}); resume it with its own settings or start a new one elsewhere", match *what {
                "agent" => a.agent.clone(),
                "steps" => a.steps.to_string(),
                "eval_every" => a.eval_every.to_string(),
                "eval_episodes" => a.eval_episodes.to_string(),
                "last_k" => a.last_k.to_string(),
                "seed" => a.seed.to_string(),
                "seeds_per_trial" => a.seeds_per_trial.to_string(),
                "sampler" => a.sampler.name().to_string(),
                _ => a.pruner.name().to_string(),
            }));
        }
        if let Some(text) = space_file {
            let (space, fixed) = resolve_space(self.info(), Some(text))?;
            if space != self.space || fixed != self.fixed {
                return err("the study was run over another space than the space file's");
            }
        }
        Ok(())
    }

    /// The next trial to run, or `None` once `n_trials` have been handed out: first an
    /// interrupted one again (same number and parameters, from scratch), else a new one drawn by
    /// the sampler from the trials so far.
    pub fn ask(&mut self, n_trials: usize) -> Result<Option<Ask>, StudyError> {
        let number = if let Some(n) = self.rerun.pop_front() {
            let t = &mut self.trials[n];
            t.intermediate.clear();
            n
        } else {
            let number = self.trials.len();
            if number >= n_trials.min(MAX_TRIALS) {
                return Ok(None);
            }
            let params = match self.enqueued.get(number) {
                Some(params) => params.clone(),
                None => self.settings.sampler.sample(&self.space, &self.trials, &mut tune::trial_rng(self.settings.seed, number)),
            };
            self.trials.push(Trial { number, state: TrialState::Running, params, intermediate: Vec::new(), value: None, error: None });
            number
        };
        let params = self.trials[number].params.clone();
        let config = self.config_of(&params)?;
        Ok(Some(Ask { number, params, config, seed: self.settings.seed.wrapping_add((number as u64).wrapping_mul(self.settings.seeds_per_trial as u64)) }))
    }

    /// The trials running now are interrupted (their workers stopped): [`ask`](Self::ask) hands
    /// them out again first, from scratch, as if the study had been read back from its file.
    pub fn interrupt(&mut self) {
        for t in &self.trials {
            if t.state == TrialState::Running && !self.rerun.contains(&t.number) {
                self.rerun.push_back(t.number);
            }
        }
    }

    /// Per parameter of the space, how much it went with the objective ([`tune::importance`]).
    pub fn importance(&self) -> Vec<tune::importance::Importance> {
        tune::importance::importance(&self.space, &self.trials)
    }

    /// Trials not yet handed out again after an interruption.
    pub fn pending_reruns(&self) -> usize {
        self.rerun.len()
    }

    /// The hyperparameters of a trial: the fixed values and `params` over the agent's defaults
    /// (nested configs in full), with the budget set to the study's steps.
    pub fn config_of(&self, params: &Params) -> Result<Value, StudyError> {
        let info = self.info();
        let defaults = (info.defaults)();
        let mut config = serde_json::json!({});
        for (prefix, _) in info.nested {
            config[*prefix] = defaults[*prefix].clone();
        }
        let bad = |e: agents::AgentError| StudyError(e.to_string());
        for (name, v) in self.fixed.iter().chain(params) {
            registry::set_path(&mut config, name, v.clone()).map_err(bad)?;
        }
        info.set_budget(&mut config, self.settings.steps).map_err(bad)?;
        Ok(config)
    }

    /// Records trial `number`'s evaluation at `step` (to 10 significant digits: [`tune::short`])
    /// and says whether the pruner stops it.
    pub fn report(&mut self, number: usize, step: u64, value: f64) -> bool {
        let Some(trial) = self.trials.get_mut(number).filter(|t| t.state == TrialState::Running) else { return false };
        if trial.intermediate.last().is_some_and(|p| p.step >= step) {
            return false;
        }
        trial.intermediate.push(Intermediate { step, value: tune::short(value) });
        let trial = &self.trials[number];
        self.settings.pruner.should_prune(trial, &self.trials)
    }

    /// Ends trial `number`: complete (its objective computed), pruned, or failed with a reason.
    pub fn finish(&mut self, number: usize, outcome: Result<Ended, String>) {
        let last_k = self.settings.last_k;
        let Some(trial) = self.trials.get_mut(number) else { return };
        match outcome {
            Ok(Ended::Complete) => match tune::objective(&trial.intermediate, last_k) {
                Some(v) => {
                    trial.state = TrialState::Complete;
                    trial.value = Some(tune::short(v));
                }
                None => {
                    trial.state = TrialState::Failed;
                    trial.error = Some("finished without an evaluation".into());
                }
            },
            Ok(Ended::Pruned) => trial.state = TrialState::Pruned,
            Err(e) => {
                trial.state = TrialState::Failed;
                trial.error = Some(e);
            }
        }
    }

    /// The complete trial with the highest objective (the first of equals).
    pub fn best(&self) -> Option<&Trial> {
        self.ranked().into_iter().next()
    }

    /// The complete trials, the highest objective first (equals in trial order).
    pub fn ranked(&self) -> Vec<&Trial> {
        let mut complete: Vec<&Trial> = self.trials.iter().filter(|t| t.state == TrialState::Complete).collect();
        complete.sort_by(|a, b| b.value.partial_cmp(&a.value).unwrap_or(std::cmp::Ordering::Equal).then(a.number.cmp(&b.number)));
        complete
    }

    /// The best trial's hyperparameters, as a `--config` file for `lunar train`.
    pub fn best_config(&self) -> Option<Result<Value, StudyError>> {
        self.best().map(|t| self.config_of(&t.params))
    }

    /// Trials in each state, for progress lines: (complete, pruned, failed, running).
    pub fn counts(&self) -> (usize, usize, usize, usize) {
        let n = |s| self.trials.iter().filter(|t| t.state == s).count();
        (n(TrialState::Complete), n(TrialState::Pruned), n(TrialState::Failed), n(TrialState::Running))
    }
}

/// What one [`TrialRun::advance`] did.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Advanced {
    /// Env steps trained so far, and the trial's budget.
    pub env_steps: u64,
    pub total: u64,
    /// The evaluation that fell due, at its nominal step (see the module doc).
    pub evaluation: Option<Intermediate>,
    /// The trial has spent its budget.
    pub finished: bool,
    pub steps_per_second: Option<f64>,
}

/// One trial in training, a piece at a time: what [`run_trial`] runs to the end in one go, and
/// the page's workers a bounded piece per call so they answer messages between pieces. A piece
/// never goes past the next evaluation point, so the evaluations fall at the same env steps
/// (and give the same values) however the pieces are sized.
///
/// A trial of `seeds_per_trial` seeds trains one run per seed, in turn up to each evaluation
/// point; its value at a nominal step is the mean of the runs' values there, reported once all
/// of them have evaluated it, so the pruner judges the configuration, not one seed's luck.
pub struct TrialRun {
    settings: Settings,
    runs: Vec<SeedRun>,
    /// The nominal step of the last evaluation handed out (0: none yet).
    reported_step: u64,
}

/// One training seed of a trial.
struct SeedRun {
    agent: Box<dyn agents::Agent>,
    session: Session,
    evaluations: u64,
    /// The work at which the session evaluates next (it evaluates `eval_every` after the last
    /// evaluation's actual step, as [`Session::evaluate_if_due`] counts).
    next_eval: u64,
    /// Its value at the nominal step the trial reports next, once it has evaluated there.
    waiting: Option<f64>,
}

impl TrialRun {
    /// `config`: see [`Ask::config`]; the runs train with seeds `seed`, `seed + 1`, ... (see
    /// [`Ask::seed`]); `demos`: for the imitation agents that need them.
    pub fn new(settings: &Settings, config: &Value, seed: u64, demos: Option<Vec<u8>>, clock: Box<dyn FnMut() -> f64>) -> Result<Self, String> {
        settings.validate().map_err(|e| e.0)?;
        // The runs share the caller's clock: their sessions time their own pieces with it.
        let clock = std::rc::Rc::new(std::cell::RefCell::new(clock));
        let runs = (0..settings.seeds_per_trial as u64)
            .map(|k| {
                let setup = AgentSetup {
                    config_json: Some(config.to_string()),
                    demos: demos.clone(),
                    ..AgentSetup::new(&settings.agent, env::Config::default(), seed.wrapping_add(k))
                };
                let agent = agents::build_agent(&setup).map_err(|e| e.to_string())?;
                let session_config = SessionConfig { eval_every: Some(settings.eval_every), eval_episodes: settings.eval_episodes, ..SessionConfig::default() };
                let shared = clock.clone();
                let session = Session::new(agent.as_ref(), session_config, Box::new(move || (shared.borrow_mut())()));
                Ok(SeedRun { agent, session, evaluations: 0, next_eval: settings.eval_every, waiting: None })
            })
            .collect::<Result<Vec<_>, String>>()?;
        Ok(Self { settings: settings.clone(), runs, reported_step: 0 })
    }

    /// Trains about `budget` env steps of one run (fewer when its next evaluation comes first),
    /// then evaluates if one fell due. An evaluation with a non-finite mean return is an error.
    pub fn advance(&mut self, budget: u64) -> Result<Advanced, String> {
        let (eval_every, steps) = (self.settings.eval_every, self.settings.steps);
        // The first run still short of the next nominal step (or of its budget's end).
        let index = self.runs.iter().position(|r| r.waiting.is_none() && !r.session.done(r.agent.as_ref()));
        let mut steps_per_second = None;
        if let Some(i) = index {
            let run = &mut self.runs[i];
            let done = run.agent.progress().env_steps;
            let piece = budget.min(run.next_eval.saturating_sub(done)).max(1);
            let progress = run.session.step(run.agent.as_mut(), piece).map_err(|e| e.to_string())?;
            steps_per_second = progress.steps_per_second;
            if let Some(point) = &progress.evaluation {
                run.evaluations += 1;
                run.next_eval = point.at + eval_every;
                let value = point.stats.mean as f64;
                if !value.is_finite() {
                    return Err(format!("evaluation {} gave a non-finite mean return", run.evaluations));
                }
                // Rollouts can end the budget past the last nominal step, where the session
                // evaluates once more; that step already holds its value, and a second report
                // there would be a verdict on nothing new.
                let step = run.evaluations.saturating_mul(eval_every).min(steps);
                if step > self.reported_step {
                    run.waiting = Some(value);
                }
            }
        }
        // Runs of one configuration share their schedule, so they all evaluate at each nominal
        // step; one that ended without (it cannot, but a hang would be worse) is left out.
        let ready = self.runs.iter().all(|r| r.waiting.is_some() || r.session.done(r.agent.as_ref()));
        let values: Vec<f64> = if ready { self.runs.iter_mut().filter_map(|r| r.waiting.take()).collect() } else { Vec::new() };
        let evaluation = if !values.is_empty() {
            let step = self.reported_step.saturating_add(eval_every).min(steps);
            self.reported_step = step;
            Some(Intermediate { step, value: values.iter().sum::<f64>() / values.len() as f64 })
        } else {
            None
        };
        Ok(Advanced {
            env_steps: self.runs.iter().map(|r| r.agent.progress().env_steps).sum(),
            total: self.runs.iter().map(|r| r.agent.progress().total).sum(),
            evaluation,
            finished: self.runs.iter().all(|r| r.waiting.is_none() && r.session.done(r.agent.as_ref())),
            steps_per_second,
        })
    }
}

/// Trains one trial: `config` (see [`Ask::config`]) with `seed`, evaluated every
/// `settings.eval_every` steps on the session's evaluation seeds; `report(step, mean return)`
/// after each evaluation returns whether to stop (the pruner's decision). `demos`: for the
/// imitation agents that need them.
pub fn run_trial(
    settings: &Settings,
    config: &Value,
    seed: u64,
    demos: Option<Vec<u8>>,
    clock: Box<dyn FnMut() -> f64>,
    report: &mut dyn FnMut(u64, f64) -> bool,
) -> Result<Ended, String> {
    let mut run = TrialRun::new(settings, config, seed, demos, clock)?;
    loop {
        let advanced = run.advance(settings.eval_every)?;
        if let Some(point) = advanced.evaluation
            && report(point.step, point.value)
        {
            return Ok(Ended::Pruned);
        }
        if advanced.finished {
            return Ok(Ended::Complete);
        }
    }
}
