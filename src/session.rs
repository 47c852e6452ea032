//! One training session, the loop every front end drives (`lunar train`, `lunar pretrain`, the
//! page's worker): chunks of [`Agent::train_for`], a greedy evaluation every `eval_every` units
//! on seeds disjoint from training (SB3's `EvalCallback`), the best weights kept, a target score
//! that ends the run, and the clock figures of each chunk.
//!
//! There is no clock and no filesystem in here: the caller injects a clock (seconds, any origin)
//! and decides what to print or write. Time between calls (a paused worker, the caller's own
//! printing) is not counted: only the time inside `train_for` is training time.

use crate::agents::{Agent, AgentError, Progress, WorkUnit, registry};
use crate::eval::{self, EvalPoint};

/// What an evaluation is scored by; each agent's is its registry entry's
/// ([`SessionConfig::for_agent`]).
pub use crate::agents::registry::Score;

/// Evaluation seeds start here by default: far from the training episodes' seeds, which a VecEnv
/// derives by hashing (64-bit values), and from the demonstrations' small ones.
pub const DEFAULT_EVAL_FIRST_SEED: u64 = 1_000_000;

/// The page's periodic evaluations fly half the CLI's episodes: they run on the training worker
/// between chunks, so each one is time the student waits for the next frame of progress.
pub const PAGE_EVAL_EPISODES: usize = 5;

#[derive(Clone, Debug)]
pub struct SessionConfig {
    /// Units of work (see [`Progress::unit`]) between evaluations; `None`: never evaluate.
    /// An evaluation also runs when training finishes.
    pub eval_every: Option<u64>,
    pub eval_episodes: usize,
    pub eval_first_seed: u64,
    /// Keep the weights of the best-scoring evaluation (see [`Session::best`]).
    pub keep_best: bool,
    /// Keep the training state with them where the agent can save it (a file to resume from),
    /// rather than the weights alone.
    pub keep_state: bool,
    pub score: Score,
    /// End the run once an evaluation's mean return reaches this (unless `keep_best`, which
    /// trains on to the budget and keeps the best).
    pub stop_at: Option<f32>,
}

impl Default for SessionConfig {
    fn default() -> Self {
        Self {
            eval_every: None,
            eval_episodes: 10,
            eval_first_seed: DEFAULT_EVAL_FIRST_SEED,
            keep_best: false,
            keep_state: false,
            score: Score::MeanReturn,
            stop_at: None,
        }
    }
}

impl SessionConfig {
    /// The defaults, with the score that picks `agent`'s best evaluation (its registry entry's).
    pub fn for_agent(agent: &dyn Agent) -> Self {
        let score = registry::info(agent.name()).map_or(Score::MeanReturn, |info| info.score);
        Self { score, ..Self::default() }
    }
}

/// The weights of the best evaluation so far.
#[derive(Clone, Debug)]
pub struct Best {
    pub score: f32,
    /// Work done when it was taken, in the run's unit.
    pub at: u64,
    pub weights: Vec<u8>,
}

/// When the target score was first reached.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reached {
    pub env_steps: u64,
    pub train_seconds: f64,
    pub mean: f32,
}

/// A session's state; the agent it drives is passed to each call, so the owner of the agent (the
/// CLI, the wasm facade) keeps it.
pub struct Session {
    config: SessionConfig,
    clock: Box<dyn FnMut() -> f64>,
    seeds: Vec<u64>,
    next_eval: Option<u64>,
    best: Option<Best>,
    last_eval: Option<EvalPoint>,
    reached: Option<Reached>,
    train_seconds: f64,
    eval_seconds: f64,
}

/// Work done so far, in the run's unit.
fn work(p: &Progress) -> u64 {
    match p.unit {
        WorkUnit::EnvSteps => p.env_steps,
        WorkUnit::Updates => p.updates,
    }
}

impl Session {
    /// A session for `agent` from where it stands now. A resumed agent evaluates at the multiples
    /// of `eval_every` the run would have reached had it not stopped (from 0: at `eval_every`,
    /// twice that, ...), so an interrupted run evaluates where the same run left alone does.
    pub fn new(agent: &dyn Agent, config: SessionConfig, clock: Box<dyn FnMut() -> f64>) -> Self {
        let seeds = eval::seeds(config.eval_first_seed, config.eval_episodes);
        let done = work(&agent.progress());
        let next_eval = config.eval_every.map(|every| (done / every.max(1) + 1) * every.max(1));
        Self {
            config,
            clock,
            seeds,
            next_eval,
            best: None,
            last_eval: None,
            reached: None,
            train_seconds: 0.0,
            eval_seconds: 0.0,
        }
    }

    pub fn config(&self) -> &SessionConfig {
        &self.config
    }

    /// One chunk of about `budget` units, then the evaluation if one fell due; the agent's
    /// `Progress` with the session's figures (`evaluation`, `train_seconds`, `steps_per_second`).
    pub fn step(&mut self, agent: &mut dyn Agent, budget: u64) -> Result<Progress, AgentError> {
        let mut progress = self.train(agent, budget)?;
        progress.evaluation = self.evaluate_if_due(agent, &progress)?;
        Ok(progress)
    }

    /// The training half of [`step`](Self::step) (for callers that time the two apart).
    pub fn train(&mut self, agent: &mut dyn Agent, budget: u64) -> Result<Progress, AgentError> {
        let before = agent.progress().env_steps;
        let t0 = (self.clock)();
        let result = agent.train_for(budget);
        let secs = ((self.clock)() - t0).max(0.0);
        self.train_seconds += secs;
        let mut progress = result?;
        progress.train_seconds = Some(self.train_seconds);
        let steps = progress.env_steps - before;
        progress.steps_per_second = (secs > 0.0 && steps > 0).then(|| steps as f64 / secs);
        Ok(progress)
    }

    /// The evaluation half of [`step`](Self::step): runs one if `progress` (the chunk just
    /// trained) reached the next evaluation point or finished training.
    pub fn evaluate_if_due(&mut self, agent: &mut dyn Agent, progress: &Progress) -> Result<Option<EvalPoint>, AgentError> {
        let Some(every) = self.config.eval_every else { return Ok(None) };
        let at = work(progress);
        let due = self.next_eval.is_some_and(|n| at >= n) || progress.finished;
        if !due || self.last_eval.as_ref().is_some_and(|e| e.at == at) {
            return Ok(None);
        }
        self.next_eval = Some(at + every.max(1));
        let t0 = (self.clock)();
        let stats = agent.evaluate(&self.seeds, true)?;
        self.eval_seconds += ((self.clock)() - t0).max(0.0);
        let score = self.config.score.of(&stats);
        let best = self.best.as_ref().is_none_or(|b| score > b.score);
        if best {
            // Tracked without `keep_best` too, so the `best` flag means the same either way.
            let weights = match (self.config.keep_best, self.config.keep_state) {
                (false, _) => Vec::new(),
                (true, false) => agent.save()?,
                (true, true) => agent.save_state()?,
            };
            self.best = Some(Best { score, at, weights });
        }
        if let Some(target) = self.config.stop_at
            && stats.mean >= target
            && self.reached.is_none()
        {
            self.reached = Some(Reached { env_steps: progress.env_steps, train_seconds: self.train_seconds, mean: stats.mean });
        }
        let point = EvalPoint { at, env_steps: progress.env_steps, stats, best };
        self.last_eval = Some(point.clone());
        Ok(Some(point))
    }

    /// Training is over: the budget is spent, or the target was reached (without `keep_best`).
    pub fn done(&self, agent: &dyn Agent) -> bool {
        agent.progress().finished || (self.reached.is_some() && !self.config.keep_best)
    }

    /// Steps until [`done`](Self::done), calling `report` after every chunk.
    pub fn run(&mut self, agent: &mut dyn Agent, chunk: u64, report: &mut dyn FnMut(&Progress)) -> Result<(), AgentError> {
        while !self.done(agent) {
            let progress = self.step(agent, chunk)?;
            report(&progress);
        }
        Ok(())
    }

    /// The best evaluation's weights, when `keep_best`.
    pub fn best(&self) -> Option<&Best> {
        self.best.as_ref().filter(|_| self.config.keep_best)
    }

    /// The weights to keep: the best evaluation's with `keep_best`, else the current ones.
    pub fn kept_weights(&self, agent: &dyn Agent) -> Result<Vec<u8>, AgentError> {
        match self.best() {
            Some(b) => Ok(b.weights.clone()),
            None => agent.save(),
        }
    }

    pub fn last_evaluation(&self) -> Option<&EvalPoint> {
        self.last_eval.as_ref()
    }

    pub fn reached(&self) -> Option<Reached> {
        self.reached
    }

    pub fn train_seconds(&self) -> f64 {
        self.train_seconds
    }

    pub fn eval_seconds(&self) -> f64 {
        self.eval_seconds
    }
}
