//! An experiment: one agent configuration (agent, hyperparameters, env settings, budget,
//! demonstrations if any) trained once per seed of a list, each run the ordinary training
//! [`Session`], evaluated greedily every `eval_every` units on seeds disjoint from training, and
//! summarised over the runs with `crate::stats` (IQM with its stratified bootstrap interval,
//! median, share of runs solved, work to a mean of 200 with the runs that never got there counted).
//!
//! The record ([`Record`], `experiment.json` for `lunar experiment`) holds the plan and every
//! run's evaluation curve; it carries a digest of its own text so an edited file is refused rather
//! than resumed into something else. Its format is `FORMAT`; see docs/experiments.md.
//!
//! One run is a [`Run`]: it trains a chunk at a time with the clocks it is given (no clock and no
//! filesystem in it, so the page's worker can drive one). Natively, [`run`] spreads the runs over
//! threads, keeps each run's training state in `<out-dir>/seed-<k>.safetensors` (saved at every
//! evaluation) and the record in `<out-dir>/experiment.json`, and resumes every unfinished run
//! from its state file when called again with the same plan: the state is saved at evaluation
//! points only, and a resumed session lays its schedule from there exactly as the straight run
//! did after that evaluation, so a killed and resumed experiment gives the same evaluations,
//! weights and aggregates, bit for bit, as an uninterrupted one (wall and CPU times aside).
//!
//! Writes are ordered so that a kill at any moment leaves a consistent pair: the new state goes
//! to `seed-<k>.safetensors.tmp`, then the record (naming that state's digest) replaces
//! `experiment.json` (through a temporary file and a rename), then the state file is renamed into
//! place. A rerun that finds the record one state ahead of `seed-<k>.safetensors` finishes the
//! rename when the temporary file is the one the record names.

use serde::{Deserialize, Serialize};

use crate::agents::{self, Agent, AgentError, AgentSetup, WorkUnit, registry};
use crate::env;
use crate::eval::SOLVED_RETURN;
use crate::session::{Session, SessionConfig};
use crate::stats::{self, Bootstrap, Interval, Statistic, StatsError, ToThreshold};

/// The record's format tag, bumped when its fields change incompatibly.
pub const FORMAT: &str = "lunar-lab-experiment/1";
/// Most seeds one experiment runs.
pub const MAX_SEEDS: usize = 1000;
/// Most evaluations one run makes (`budget / eval_every`, plus the final one).
pub const MAX_EVALUATIONS: u64 = 10_000;
/// Most episodes per evaluation.
pub const MAX_EVAL_EPISODES: usize = 10_000;
/// Largest record a reader accepts.
pub const MAX_RECORD_BYTES: u64 = 256 << 20;

#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    #[error("{0}")]
    Plan(String),
    #[error("seed {seed}: {error}")]
    Agent { seed: u64, error: AgentError },
    #[error("experiment record: {0}")]
    Record(String),
    #[error("statistics: {0}")]
    Stats(#[from] StatsError),
    #[error("{0}")]
    Io(String),
}

fn plan_error(message: impl Into<String>) -> ExperimentError {
    ExperimentError::Plan(message.into())
}

/// Seeds from the command line: a range `a..b` (both ends included: `1..5` is five seeds), a list
/// `1,3,7`, or a count `5` (seeds `1..=5`).
pub fn parse_seeds(text: &str) -> Result<Vec<u64>, ExperimentError> {
    let text = text.trim();
    let number = |s: &str| s.trim().parse::<u64>().map_err(|e| plan_error(format!("--seeds `{text}`: `{s}` is not a seed ({e})")));
    let seeds: Vec<u64> = if let Some((a, b)) = text.split_once("..") {
        let (a, b) = (number(a)?, number(b.strip_prefix('=').unwrap_or(b))?);
        if b < a {
            return Err(plan_error(format!("--seeds `{text}` is an empty range: the first seed must not be above the last (`{b}..{a}`?)")));
        }
        if b - a >= MAX_SEEDS as u64 {
            return Err(plan_error(format!("--seeds `{text}` is {} seeds, at most {MAX_SEEDS}", u128::from(b - a) + 1)));
        }
        (a..=b).collect()
    } else if text.contains(',') {
        text.split(',').map(number).collect::<Result<_, _>>()?
    } else {
        let count = number(text)?;
        if count == 0 {
            return Err(plan_error("--seeds 0 asks for no runs: give a count (5), a range (1..5) or a list (1,3,7)"));
        }
        if count > MAX_SEEDS as u64 {
            return Err(plan_error(format!("--seeds {count}: at most {MAX_SEEDS} seeds")));
        }
        (1..=count).collect()
    };
    check_seeds(&seeds)?;
    Ok(seeds)
}

fn check_seeds(seeds: &[u64]) -> Result<(), ExperimentError> {
    if seeds.is_empty() {
        return Err(plan_error("no seeds: give a count (5), a range (1..5) or a list (1,3,7)"));
    }
    if seeds.len() > MAX_SEEDS {
        return Err(plan_error(format!("{} seeds, at most {MAX_SEEDS}", seeds.len())));
    }
    let mut sorted = seeds.to_vec();
    sorted.sort_unstable();
    if let Some(w) = sorted.windows(2).find(|w| w[0] == w[1]) {
        return Err(plan_error(format!("seed {} is listed twice", w[0])));
    }
    Ok(())
}

/// What an experiment is: everything that decides its results. A rerun must ask for the same.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Plan {
    pub agent: String,
    /// Hyperparameters over the agent's defaults, as given (`--config`); `steps` is set into them.
    pub config: serde_json::Value,
    pub env: env::Config,
    /// The run's budget in env steps (`None`: the one in the hyperparameters; BC and DAgger count
    /// updates and have none).
    pub steps: Option<u64>,
    /// Units of work (the agent's unit: env steps, BC and DAgger updates) between evaluations.
    pub eval_every: u64,
    pub eval_episodes: usize,
    pub eval_first_seed: u64,
    /// FNV-1a digest of the demonstrations file, for the agents that learn from one.
    pub demos_digest: Option<String>,
    pub seeds: Vec<u64>,
}

impl Plan {
    fn check(&self) -> Result<(), ExperimentError> {
        let info = registry::info(&self.agent).map_err(|e| plan_error(e.to_string()))?;
        check_seeds(&self.seeds)?;
        if !self.config.is_object() {
            return Err(plan_error("the hyperparameters must be a JSON object"));
        }
        if self.eval_every == 0 {
            return Err(plan_error("--eval-every must be at least 1"));
        }
        if self.eval_episodes == 0 || self.eval_episodes > MAX_EVAL_EPISODES {
            return Err(plan_error(format!("--eval-episodes must be in 1..={MAX_EVAL_EPISODES}, got {}", self.eval_episodes)));
        }
        if self.steps == Some(0) {
            return Err(plan_error("--steps must be at least 1"));
        }
        if info.needs_demos != self.demos_digest.is_some() {
            return Err(plan_error(if info.needs_demos {
                format!("`{}` learns from demonstrations: give --demos", self.agent)
            } else {
                format!("`{}` does not learn from demonstrations: drop --demos", self.agent)
            }));
        }
        Ok(())
    }

    /// The hyperparameters with the budget set in.
    fn config_json(&self) -> Result<String, ExperimentError> {
        let mut config = self.config.clone();
        if let Some(steps) = self.steps {
            registry::info(&self.agent).and_then(|info| info.set_budget(&mut config, steps)).map_err(|e| plan_error(e.to_string()))?;
        }
        Ok(config.to_string())
    }

    /// A fresh agent for `seed`.
    pub fn build(&self, seed: u64, demos: Option<&[u8]>) -> Result<Box<dyn Agent>, ExperimentError> {
        let setup = AgentSetup {
            config_json: Some(self.config_json()?),
            demos: demos.map(<[u8]>::to_vec),
            ..AgentSetup::new(&self.agent, self.env.clone(), seed)
        };
        agents::build_agent(&setup).map_err(|error| ExperimentError::Agent { seed, error })
    }

    fn session_config(&self, agent: &dyn Agent) -> SessionConfig {
        SessionConfig {
            eval_every: Some(self.eval_every),
            eval_episodes: self.eval_episodes,
            eval_first_seed: self.eval_first_seed,
            keep_best: false,
            keep_state: false,
            stop_at: None,
            ..SessionConfig::for_agent(agent)
        }
    }

    /// The fields in which `other` differs from this plan.
    fn differences(&self, other: &Plan) -> Vec<String> {
        let mut out = Vec::new();
        let mut field = |name: &str, a: String, b: String| {
            if a != b {
                out.push(format!("{name}: {a} in the record, {b} asked for"));
            }
        };
        field("agent", self.agent.clone(), other.agent.clone());
        field("hyperparameters", self.config.to_string(), other.config.to_string());
        field("env", json(&self.env), json(&other.env));
        field("steps", json(&self.steps), json(&other.steps));
        field("eval_every", self.eval_every.to_string(), other.eval_every.to_string());
        field("eval_episodes", self.eval_episodes.to_string(), other.eval_episodes.to_string());
        field("eval_first_seed", self.eval_first_seed.to_string(), other.eval_first_seed.to_string());
        field("demonstrations (digest)", json(&self.demos_digest), json(&other.demos_digest));
        field("seeds", json(&self.seeds), json(&other.seeds));
        out
    }
}

fn json<T: Serialize + ?Sized>(value: &T) -> String {
    serde_json::to_string(value).expect("plain data serialises to JSON")
}

/// FNV-1a, 64 bit, as 16 hex digits: detects edits and swapped files (not an adversary).
pub fn digest(bytes: &[u8]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// One greedy evaluation of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Evaluation {
    /// Work done, in the run's unit.
    pub at: u64,
    pub env_steps: u64,
    pub mean: f32,
    pub std: f32,
    pub min: f32,
    pub max: f32,
    pub solved_share: f32,
    pub landed_share: f32,
    pub mean_length: f32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub goal_success: Option<f32>,
    /// Seconds inside training (evaluations excluded) up to this point: wall clock and this run's
    /// thread's CPU time (`None` where the OS does not tell it).
    pub train_wall_seconds: f64,
    pub train_cpu_seconds: Option<f64>,
}

/// Where a run first evaluated to a mean of at least 200.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Reached {
    pub at: u64,
    pub env_steps: u64,
    pub train_wall_seconds: f64,
    pub train_cpu_seconds: Option<f64>,
}

/// One seed's run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunRecord {
    pub seed: u64,
    pub evaluations: Vec<Evaluation>,
    /// Trained to its budget and evaluated at the end.
    #[serde(default)]
    pub done: bool,
    /// The final evaluation's mean return, once done.
    #[serde(default)]
    pub final_mean: Option<f32>,
    /// The first evaluation with a mean >= 200 (`None`: not reached, so far).
    #[serde(default)]
    pub reached_200: Option<Reached>,
    /// Seconds of training and evaluation (wall) and this run's CPU time, over the work kept.
    #[serde(default)]
    pub wall_seconds: f64,
    #[serde(default)]
    pub cpu_seconds: Option<f64>,
    /// Digest of the training state last saved for this run (`seed-<k>.safetensors`).
    #[serde(default)]
    pub state_digest: Option<String>,
}

impl RunRecord {
    fn new(seed: u64) -> Self {
        Self { seed, evaluations: Vec::new(), done: false, final_mean: None, reached_200: None, wall_seconds: 0.0, cpu_seconds: None, state_digest: None }
    }
}

/// The aggregate over the finished runs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub runs: usize,
    /// The final evaluation's mean return of each run, in the runs' order.
    pub final_means: Vec<f64>,
    /// IQM of the final means with its 95 % percentile bootstrap interval (`bootstrap`).
    pub iqm: Interval,
    pub median: f64,
    pub mean: f64,
    /// Share of runs whose final mean is >= 200.
    pub solved_share: f64,
    /// Work (the run's unit) and env steps to the first evaluation >= 200, unreached runs counted.
    pub to_200: ToThreshold,
    pub env_steps_to_200: ToThreshold,
    /// Training CPU seconds to the first evaluation >= 200 (`None` where a run's CPU time is unknown).
    pub cpu_seconds_to_200: Option<ToThreshold>,
    pub bootstrap: Bootstrap,
}

/// The aggregate of `runs` (each with at least one evaluation; its last one is its final one).
pub fn summarize(runs: &[RunRecord]) -> Result<Summary, ExperimentError> {
    let mut finals = Vec::with_capacity(runs.len());
    for run in runs {
        let last = run.evaluations.last().ok_or_else(|| ExperimentError::Record(format!("seed {} has no evaluation", run.seed)))?;
        finals.push(f64::from(last.mean));
    }
    let bootstrap = Bootstrap::default();
    let threshold = f64::from(SOLVED_RETURN);
    // From the curves themselves, so a caller's runs need no `reached_200` filled in.
    let first: Vec<Option<&Evaluation>> = runs.iter().map(|r| r.evaluations.iter().find(|e| e.mean >= SOLVED_RETURN)).collect();
    let to = |f: &dyn Fn(&Evaluation) -> Option<f64>| -> Result<Option<ToThreshold>, ExperimentError> {
        let mut values = Vec::with_capacity(runs.len());
        for e in &first {
            match e {
                Some(e) => match f(e) {
                    Some(v) => values.push(Some(v)),
                    None => return Ok(None),
                },
                None => values.push(None),
            }
        }
        Ok(Some(stats::to_threshold(&values)?))
    };
    Ok(Summary {
        runs: runs.len(),
        iqm: stats::bootstrap_ci(&[&finals], Statistic::Iqm, &bootstrap)?,
        median: stats::median(&finals)?,
        mean: stats::mean(&finals)?,
        solved_share: stats::share_at_least(&finals, threshold)?,
        to_200: to(&|e| Some(e.at as f64))?.expect("always known"),
        env_steps_to_200: to(&|e| Some(e.env_steps as f64))?.expect("always known"),
        cpu_seconds_to_200: to(&|e| e.train_cpu_seconds)?,
        final_means: finals,
        bootstrap,
    })
}

/// One point of an experiment's curve: the work done there (the median over the runs that have
/// evaluated there), how many runs have, and the median, 25th and 75th percentiles of their
/// greedy means.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    pub at: f64,
    pub runs: usize,
    pub median: f64,
    pub q25: f64,
    pub q75: f64,
}

/// An experiment's curve (the page's median line and interquartile band). The runs of one
/// configuration evaluate on one schedule, each a chunk of training away from the scheduled step,
/// so the k-th point is every run's k-th evaluation.
pub fn curve(runs: &[RunRecord]) -> Result<Vec<CurvePoint>, StatsError> {
    let points = runs.iter().map(|r| r.evaluations.len()).max().unwrap_or(0);
    (0..points)
        .map(|k| {
            let reached: Vec<&Evaluation> = runs.iter().filter_map(|r| r.evaluations.get(k)).collect();
            let at: Vec<f64> = reached.iter().map(|e| e.at as f64).collect();
            let means: Vec<f64> = reached.iter().map(|e| f64::from(e.mean)).collect();
            Ok(CurvePoint {
                at: stats::median(&at)?,
                runs: means.len(),
                median: stats::median(&means)?,
                q25: stats::quantile(&means, 0.25)?,
                q75: stats::quantile(&means, 0.75)?,
            })
        })
        .collect()
}

/// An experiment's record: the plan, each run's curve so far, and the summary once all are done.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Record {
    pub format: String,
    pub plan: Plan,
    /// The runs' whole hyperparameters (the agent's defaults under `plan.config`).
    pub resolved_config: serde_json::Value,
    pub unit: WorkUnit,
    /// Each run's budget in `unit`.
    pub total: u64,
    pub runs: Vec<RunRecord>,
    pub summary: Option<Summary>,
    /// FNV-1a of this record's JSON with `digest` empty.
    pub digest: String,
}

impl Record {
    /// A new record for `plan`, checked by building its first seed's agent.
    pub fn new(plan: Plan, demos: Option<&[u8]>) -> Result<Self, ExperimentError> {
        plan.check()?;
        let agent = plan.build(plan.seeds[0], demos)?;
        let progress = agent.progress();
        let evaluations = progress.total / plan.eval_every + 1;
        if evaluations > MAX_EVALUATIONS {
            return Err(plan_error(format!(
                "{} units with an evaluation every {} is {evaluations} evaluations per run, at most {MAX_EVALUATIONS}",
                progress.total, plan.eval_every
            )));
        }
        let resolved_config = serde_json::from_str(&agent.config_json()).map_err(|e| plan_error(e.to_string()))?;
        let runs = plan.seeds.iter().map(|&s| RunRecord::new(s)).collect();
        Ok(Self { format: FORMAT.into(), plan, resolved_config, unit: progress.unit, total: progress.total, runs, summary: None, digest: String::new() })
    }

    /// Over the JSON text as parsed back: the parser's rounding of a float then cancels out
    /// between writing and reading.
    fn computed_digest(&self) -> String {
        let mut copy = self.clone();
        copy.digest.clear();
        let value: serde_json::Value = serde_json::from_str(&json(&copy)).expect("our own JSON parses");
        digest(value.to_string().as_bytes())
    }

    /// The record as JSON, with its digest.
    pub fn to_json(&mut self) -> String {
        self.digest = self.computed_digest();
        serde_json::to_string_pretty(self).expect("plain data serialises to JSON") + "\n"
    }

    /// Reads and checks a record: its format, its digest (an edited file is refused), and that
    /// its runs fit its plan.
    pub fn from_json(text: &str) -> Result<Self, ExperimentError> {
        let value: serde_json::Value = serde_json::from_str(text).map_err(|e| ExperimentError::Record(format!("not JSON: {e}")))?;
        match value.get("format").and_then(|f| f.as_str()) {
            Some(FORMAT) => {}
            Some(other) => return Err(ExperimentError::Record(format!("its format is `{other}`; this build reads `{FORMAT}`"))),
            None => return Err(ExperimentError::Record(format!("no `format` field: not a `{FORMAT}` experiment record"))),
        }
        let record: Record = serde_json::from_value(value.clone()).map_err(|e| ExperimentError::Record(e.to_string()))?;
        let mut blanked = value;
        blanked["digest"] = serde_json::Value::String(String::new());
        if digest(blanked.to_string().as_bytes()) != record.digest {
            return Err(ExperimentError::Record(
                "its digest does not match its contents: it was edited by hand or damaged (a record is written by `lunar experiment` only)".into(),
            ));
        }
        let seeds: Vec<u64> = record.runs.iter().map(|r| r.seed).collect();
        if seeds != record.plan.seeds {
            return Err(ExperimentError::Record(format!("its runs are for seeds {seeds:?}, its plan for {:?}", record.plan.seeds)));
        }
        Ok(record)
    }

    /// Fails unless this record is an experiment of `plan`, naming what differs.
    pub fn check_plan(&self, plan: &Plan) -> Result<(), ExperimentError> {
        let differences = self.plan.differences(plan);
        if differences.is_empty() {
            Ok(())
        } else {
            Err(plan_error(format!("this is another experiment than the one asked for ({})", differences.join("; "))))
        }
    }

    /// The summary over all runs, once every run is done.
    pub fn summarize_if_done(&mut self) -> Result<(), ExperimentError> {
        self.summary = if self.runs.iter().all(|r| r.done) { Some(summarize(&self.runs)?) } else { None };
        Ok(())
    }
}

/// A clock: seconds from any origin (`None` where it cannot be read).
pub type Clock = Box<dyn FnMut() -> Option<f64>>;

/// One seed's run, trained a chunk at a time.
pub struct Run {
    agent: Box<dyn Agent>,
    session: Session,
    record: RunRecord,
    cpu: Clock,
    /// Figures of the work before this session (a resumed run's earlier sessions).
    base_train_wall: f64,
    base_train_cpu: Option<f64>,
    base_wall: f64,
    base_cpu: Option<f64>,
    train_cpu: Option<f64>,
    eval_cpu: Option<f64>,
}

fn add(a: Option<f64>, b: Option<f64>) -> Option<f64> {
    Some(a? + b?)
}

impl Run {
    /// A fresh run of `seed`. `wall`: wall-clock seconds; `cpu`: this run's CPU seconds.
    pub fn start(plan: &Plan, seed: u64, demos: Option<&[u8]>, wall: Box<dyn FnMut() -> f64>, cpu: Clock) -> Result<Self, ExperimentError> {
        let agent = plan.build(seed, demos)?;
        Ok(Self::with(plan, agent, RunRecord::new(seed), wall, cpu))
    }

    /// The run of `record` continued from its training state `state` (saved at its last evaluation).
    pub fn resume(
        plan: &Plan,
        record: RunRecord,
        state: &[u8],
        demos: Option<&[u8]>,
        wall: Box<dyn FnMut() -> f64>,
        cpu: Clock,
    ) -> Result<Self, ExperimentError> {
        let seed = record.seed;
        let fresh = plan.build(seed, demos)?;
        let agent = agents::resume(state, demos.map(<[u8]>::to_vec), None).map_err(|error| ExperimentError::Agent { seed, error })?;
        let mismatch = |what: &str| Err(ExperimentError::Record(format!("seed {seed}: the state file's {what} is not the plan's")));
        if agent.name() != plan.agent {
            return mismatch("agent");
        }
        if agent.env_config() != &plan.env {
            return mismatch("environment");
        }
        if fresh.config_json() != agent.config_json() {
            return mismatch("hyperparameters");
        }
        let done = agent.progress().done;
        if record.evaluations.last().map(|e| e.at) != Some(done) {
            return Err(ExperimentError::Record(format!(
                "seed {seed}: the state file is at {done} units, the record's last evaluation at {:?}",
                record.evaluations.last().map(|e| e.at)
            )));
        }
        Ok(Self::with(plan, agent, record, wall, cpu))
    }

    fn with(plan: &Plan, agent: Box<dyn Agent>, record: RunRecord, wall: Box<dyn FnMut() -> f64>, cpu: Clock) -> Self {
        let session = Session::new(agent.as_ref(), plan.session_config(agent.as_ref()), wall);
        let last = record.evaluations.last();
        let (base_train_wall, base_train_cpu) = last.map_or((0.0, Some(0.0)), |e| (e.train_wall_seconds, e.train_cpu_seconds));
        let (base_wall, base_cpu) = if last.is_some() { (record.wall_seconds, record.cpu_seconds) } else { (0.0, Some(0.0)) };
        Self { agent, session, record, cpu, base_train_wall, base_train_cpu, base_wall, base_cpu, train_cpu: Some(0.0), eval_cpu: Some(0.0) }
    }

    pub fn record(&self) -> &RunRecord {
        &self.record
    }

    pub fn agent(&self) -> &dyn Agent {
        self.agent.as_ref()
    }

    pub fn done(&self) -> bool {
        self.record.done
    }

    /// Trains one chunk of about `chunk` units and evaluates if one fell due; the evaluation, if
    /// one ran (the record holds it then).
    pub fn advance(&mut self, chunk: u64) -> Result<Option<&Evaluation>, ExperimentError> {
        let seed = self.record.seed;
        let err = |error| ExperimentError::Agent { seed, error };
        if self.record.done {
            return Ok(None);
        }
        let c0 = (self.cpu)();
        let progress = self.session.train(self.agent.as_mut(), chunk).map_err(err)?;
        self.train_cpu = add(self.train_cpu, (self.cpu)().zip(c0).map(|(b, a)| b - a));
        let c0 = (self.cpu)();
        let point = self.session.evaluate_if_due(self.agent.as_mut(), &progress).map_err(err)?;
        self.eval_cpu = add(self.eval_cpu, (self.cpu)().zip(c0).map(|(b, a)| b - a));
        let Some(point) = point else {
            // An agent can finish on a call that does no work (DAgger ends its last round by
            // fitting, then learns on the next call that no round is left): its last evaluation
            // is already of the final weights, so that evaluation is the run's final one. The
            // caller commits the record as after an evaluation.
            let last_at = self.record.evaluations.last().map(|e| e.at);
            if progress.finished && last_at == Some(progress.done) {
                self.record.done = true;
                self.record.final_mean = self.record.evaluations.last().map(|e| e.mean);
                return Ok(self.record.evaluations.last());
            }
            return Ok(None);
        };
        let s = &point.stats;
        // A run on reshaped rewards is scored on Gymnasium's return, like every other run, so an
        // experiment never compares reshaped runs on their own terms.
        let (mean, std, min, max, solved_share) = match &s.standard {
            Some(g) => (g.mean, g.std, g.min, g.max, g.solved_share),
            None => (s.mean, s.std, s.min, s.max, s.solved_share),
        };
        let evaluation = Evaluation {
            at: point.at,
            env_steps: point.env_steps,
            mean,
            std,
            min,
            max,
            solved_share,
            landed_share: s.landed_share,
            mean_length: s.mean_length,
            goal_success: s.goal_success,
            train_wall_seconds: self.base_train_wall + self.session.train_seconds(),
            train_cpu_seconds: add(self.base_train_cpu, self.train_cpu),
        };
        if self.record.reached_200.is_none() && evaluation.mean >= SOLVED_RETURN {
            self.record.reached_200 = Some(Reached {
                at: evaluation.at,
                env_steps: evaluation.env_steps,
                train_wall_seconds: evaluation.train_wall_seconds,
                train_cpu_seconds: evaluation.train_cpu_seconds,
            });
        }
        self.record.wall_seconds = self.base_wall + self.session.train_seconds() + self.session.eval_seconds();
        self.record.cpu_seconds = add(self.base_cpu, add(self.train_cpu, self.eval_cpu));
        self.record.done = progress.finished;
        self.record.final_mean = progress.finished.then_some(evaluation.mean);
        self.record.evaluations.push(evaluation);
        Ok(self.record.evaluations.last())
    }

    /// The training state to resume from (weights included).
    pub fn save_state(&self) -> Result<Vec<u8>, ExperimentError> {
        self.agent.save_state().map_err(|error| ExperimentError::Agent { seed: self.record.seed, error })
    }

    /// Notes the digest of the state file about to be written for the current evaluation.
    pub fn set_state_digest(&mut self, digest: String) {
        self.record.state_digest = Some(digest);
    }
}

#[cfg(not(target_arch = "wasm32"))]
pub use native::{Options, run, state_path};

/// Threads and files: the native driver of [`Run`]s.
#[cfg(not(target_arch = "wasm32"))]
mod native {
    use std::collections::VecDeque;
    use std::io::Write;
    use std::path::{Path, PathBuf};
    use std::sync::Mutex;
    use std::time::Instant;

    use super::{ExperimentError, Plan, Record, Run, digest};

    pub struct Options {
        pub plan: Plan,
        pub out_dir: PathBuf,
        /// Runs trained at once, each on its own thread.
        pub threads: usize,
        /// The demonstrations file's bytes, for the agents that learn from one.
        pub demos: Option<Vec<u8>>,
        /// Stop each run after this many evaluations in this call, as a kill right after a save
        /// would (for tests of the resume).
        pub stop_after_evaluations: Option<usize>,
    }

    pub const RECORD_FILE: &str = "experiment.json";

    pub fn state_path(out_dir: &Path, seed: u64) -> PathBuf {
        out_dir.join(format!("seed-{seed}.safetensors"))
    }

    fn temporary(path: &Path) -> PathBuf {
        let mut name = path.file_name().expect("a file path").to_os_string();
        name.push(".tmp");
        path.with_file_name(name)
    }

    fn io(path: &Path, what: &str, e: std::io::Error) -> ExperimentError {
        ExperimentError::Io(format!("cannot {what} `{}`: {e}", path.display()))
    }

    /// Writes `bytes` to `path`'s temporary sibling, flushed to disk.
    fn write_temporary(path: &Path, bytes: &[u8]) -> Result<PathBuf, ExperimentError> {
        let tmp = temporary(path);
        let mut file = std::fs::File::create(&tmp).map_err(|e| io(&tmp, "create", e))?;
        file.write_all(bytes).and_then(|_| file.sync_all()).map_err(|e| io(&tmp, "write", e))?;
        Ok(tmp)
    }

    fn rename(from: &Path, to: &Path) -> Result<(), ExperimentError> {
        std::fs::rename(from, to).map_err(|e| io(to, "replace", e))
    }

    fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), ExperimentError> {
        let tmp = write_temporary(path, bytes)?;
        rename(&tmp, path)
    }

    fn read_capped(path: &Path, cap: u64) -> Result<Vec<u8>, ExperimentError> {
        let len = std::fs::metadata(path).map_err(|e| io(path, "read", e))?.len();
        if len > cap {
            return Err(ExperimentError::Io(format!("`{}` is {len} bytes, more than the {cap} a reader takes", path.display())));
        }
        std::fs::read(path).map_err(|e| io(path, "read", e))
    }

    /// CPU seconds of the calling thread (Linux; `None` elsewhere).
    fn thread_cpu_seconds() -> Option<f64> {
        let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
        Some(text.split_whitespace().next()?.parse::<f64>().ok()? * 1e-9)
    }

    /// Largest training-state file a run reads back.
    const MAX_STATE_BYTES: u64 = 4 << 30;

    /// The state file of an unfinished run that has one, checked against the record's digest; a
    /// save interrupted between the record and the rename is completed here.
    fn checked_state(out_dir: &Path, seed: u64, expected: Option<&str>) -> Result<Option<Vec<u8>>, ExperimentError> {
        let path = state_path(out_dir, seed);
        let Some(expected) = expected else {
            if path.exists() {
                return Err(ExperimentError::Record(format!(
                    "`{}` exists but the record has no state for seed {seed}: it belongs to another experiment; move it away",
                    path.display()
                )));
            }
            return Ok(None);
        };
        if path.exists() {
            let bytes = read_capped(&path, MAX_STATE_BYTES)?;
            if digest(&bytes) == expected {
                return Ok(Some(bytes));
            }
        }
        let tmp = temporary(&path);
        if tmp.exists() {
            let bytes = read_capped(&tmp, MAX_STATE_BYTES)?;
            if digest(&bytes) == expected {
                rename(&tmp, &path)?;
                return Ok(Some(bytes));
            }
        }
        Err(ExperimentError::Record(format!(
            "`{}` is not the training state this experiment last saved for seed {seed} (missing, replaced or edited)",
            path.display()
        )))
    }

    /// Runs (or resumes) the experiment of `options.plan` in `options.out_dir`; `report` gets a
    /// line per evaluation. Returns the record as written.
    pub fn run(options: &Options, report: &(dyn Fn(&str) + Sync)) -> Result<Record, ExperimentError> {
        let plan = &options.plan;
        if options.threads == 0 || options.threads > 1024 {
            return Err(ExperimentError::Plan(format!("--threads must be in 1..=1024, got {}", options.threads)));
        }
        let demos = options.demos.as_deref();
        let fresh = Record::new(plan.clone(), demos)?;
        let out_dir = options.out_dir.as_path();
        let record_path = out_dir.join(RECORD_FILE);
        let existing = record_path.exists();
        let mut record = if existing {
            let text = read_capped(&record_path, super::MAX_RECORD_BYTES)?;
            let text = String::from_utf8(text).map_err(|_| ExperimentError::Record(format!("`{}` is not UTF-8", record_path.display())))?;
            let record = Record::from_json(&text).map_err(|e| ExperimentError::Record(format!("`{}`: {e}", record_path.display())))?;
            record.check_plan(plan).map_err(|e| ExperimentError::Plan(format!("`{}`: {e}; use another --out-dir", record_path.display())))?;
            if (record.unit, record.total, &record.resolved_config) != (fresh.unit, fresh.total, &fresh.resolved_config) {
                return Err(ExperimentError::Record(format!(
                    "`{}` was made with other agent defaults (its whole hyperparameters differ from this build's); use another --out-dir",
                    record_path.display()
                )));
            }
            record
        } else {
            fresh
        };
        // Every check before anything is written.
        let mut states = Vec::with_capacity(record.runs.len());
        for run in &record.runs {
            states.push(if run.done { None } else { checked_state(out_dir, run.seed, run.state_digest.as_deref())? });
        }
        if !existing {
            // The plan is fixed from the start, so a rerun with another one is refused.
            std::fs::create_dir_all(out_dir).map_err(|e| io(out_dir, "create", e))?;
            write_atomically(&record_path, record.to_json().as_bytes())?;
        }

        let queue: Mutex<VecDeque<(usize, Option<Vec<u8>>)>> =
            Mutex::new(states.into_iter().enumerate().filter(|(i, _)| !record.runs[*i].done).collect());
        let threads = options.threads.min(queue.lock().expect("not poisoned").len());
        let total = record.total;
        let shared = Mutex::new(record);
        let errors: Mutex<Vec<ExperimentError>> = Mutex::new(Vec::new());
        let commit = |run: &mut Run, index: usize| -> Result<(), ExperimentError> {
            let state = run.save_state()?;
            let path = state_path(out_dir, run.record().seed);
            let tmp = write_temporary(&path, &state)?;
            run.set_state_digest(digest(&state));
            {
                let mut record = shared.lock().expect("not poisoned");
                record.runs[index] = run.record().clone();
                record.summarize_if_done()?;
                write_atomically(&record_path, record.to_json().as_bytes())?;
            }
            rename(&tmp, &path)
        };
        std::thread::scope(|scope| {
            for _ in 0..threads {
                scope.spawn(|| {
                    loop {
                        let Some((index, state)) = queue.lock().expect("not poisoned").pop_front() else { break };
                        let started = Instant::now();
                        let wall = Box::new(move || started.elapsed().as_secs_f64());
                        let cpu = Box::new(thread_cpu_seconds);
                        let run_record = shared.lock().expect("not poisoned").runs[index].clone();
                        let seed = run_record.seed;
                        let result = (|| -> Result<(), ExperimentError> {
                            let mut run = match state {
                                Some(bytes) => Run::resume(plan, run_record, &bytes, demos, wall, cpu)?,
                                None => Run::start(plan, seed, demos, wall, cpu)?,
                            };
                            let mut evaluations = 0;
                            while !run.done() && options.stop_after_evaluations.is_none_or(|n| evaluations < n) {
                                let Some(e) = run.advance(plan.eval_every)? else { continue };
                                evaluations += 1;
                                report(&format!(
                                    "seed {seed}: {:>9}/{total}  mean {:>7.1}  std {:>6.1}  >=200 {:>3.0}%  ({:.1}s training)",
                                    e.at,
                                    e.mean,
                                    e.std,
                                    100.0 * e.solved_share,
                                    e.train_wall_seconds
                                ));
                                commit(&mut run, index)?;
                            }
                            Ok(())
                        })();
                        if let Err(e) = result {
                            errors.lock().expect("not poisoned").push(e);
                        }
                    }
                });
            }
        });
        let errors = errors.into_inner().expect("not poisoned");
        if let Some(first) = errors.into_iter().next() {
            return Err(first);
        }
        Ok(shared.into_inner().expect("not poisoned"))
    }
}
