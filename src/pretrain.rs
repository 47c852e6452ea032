//! Pretrained weights: how each agent's file in `pretrained/` is made, what its header records,
//! and how a file is evaluated again (by `lunar pretrain` and by `tests/pretrained.rs`).
//!
//! `lunar pretrain [--only ppo,ddqn,bc,gail,gcsl,ppo_continuous] [--out-dir pretrained]` works
//! through [`PLANS`], the one table of per-agent choices (file name, agent, training seed, action
//! space, hyperparameter overrides, checkpoint validation, the issue's bar). For each agent it:
//!
//! 1. builds the agent with its documented defaults (plus the plan's overrides: a longer budget for PPO)
//!    and the plan's seed; BC and GAIL get [`DEMO_EPISODES`] heuristic-expert episodes recorded
//!    from seeds `DEMO_FIRST_SEED..` by the same command;
//! 2. trains it to its budget in chunks, printing a progress line per chunk; every
//!    `validate_every` env steps (and at the end) the greedy policy is scored on
//!    [`VALIDATION_EPISODES`] validation seeds and the best checkpoint so far is kept (as
//!    rl-zoo's `EvalCallback` keeps its best model: deep-RL scores swing between checkpoints);
//! 3. evaluates the kept checkpoint, reloaded from its bytes, over [`EVAL_EPISODES`] episodes from
//!    seeds `EVAL_FIRST_SEED..` -- disjoint from the demonstrations' seeds, from the validation
//!    seeds, and from the training episodes' seeds (hashed 64-bit values derived from the run seed);
//! 4. writes `<file>.safetensors` with two header keys added to the checkpoint format of
//!    `crate::agents` (every value JSON): `evaluation` ([`Evaluation`]: scores, seeds, every
//!    episode's return) and `pretrain` ([`TrainingRecord`]: seed, budget, wall time, crate
//!    version, demonstrations, the checkpoint selection);
//! 5. regenerates `README.md` in the output directory from the headers of *all* files there, so
//!    `--only` can regenerate one agent and the table still lists the others (`--readme-only`
//!    rebuilds just the table).
//!
//! Evaluation is greedy. GCSL is commanded the landing goal with the exact time left in the episode
//! (`Gcsl::evaluate_landing`); its `mean` is the env return of those episodes and its
//! `landing_success` the share that comes to rest on the pad (outcome `Landed`, |x| < 0.2).
//!
//! This module's evaluation and header parts build for wasm too (the test evaluates the files
//! there); the training driver, which needs a clock and a filesystem, is native only.

use serde::{Deserialize, Serialize};

use crate::agents::{self, AgentError};
use crate::demos::{self, Demonstrations, DemosError};
use crate::env;
use crate::eval::{self, SOLVED_RETURN};
use crate::nn::checkpoint::{self, CheckpointError, Metadata, Reader, TensorData};

/// Header key of the evaluation record.
pub const EVALUATION_KEY: &str = "evaluation";
/// Header key of the training record.
pub const PRETRAIN_KEY: &str = "pretrain";

/// The heuristic-expert demonstrations BC and GAIL learn from: seeds `DEMO_FIRST_SEED..+DEMO_EPISODES`.
pub const DEMO_FIRST_SEED: u64 = 0;
pub const DEMO_EPISODES: usize = 50;
/// Seeds scoring checkpoints during training (to keep the best one).
pub const VALIDATION_FIRST_SEED: u64 = 3_000_000;
pub const VALIDATION_EPISODES: usize = 50;
/// Seeds of the recorded evaluation.
pub const EVAL_FIRST_SEED: u64 = 2_000_000;
pub const EVAL_EPISODES: usize = 100;

/// What a file must reach (the issue's bars).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Bar {
    /// Evaluation mean return at least this.
    MeanReturn(f32),
    /// Landing-goal success rate (0..1) at least this.
    LandingSuccess(f32),
}

impl Bar {
    pub fn met(self, e: &Evaluation) -> bool {
        match self {
            Bar::MeanReturn(r) => e.mean >= r,
            Bar::LandingSuccess(s) => e.landing_success.is_some_and(|v| v >= s),
        }
    }

    pub fn describe(self) -> String {
        match self {
            Bar::MeanReturn(r) => format!("mean ≥ {r:.0}"),
            Bar::LandingSuccess(s) => format!("landing success ≥ {:.0}%", 100.0 * s),
        }
    }
}

/// How one pretrained file is made.
#[derive(Clone, Copy, Debug)]
pub struct Plan {
    /// `<file>.safetensors`: the name the page fetches (see [`offers`]).
    pub file: &'static str,
    /// The agent name given to `agents::build_agent`.
    pub agent: &'static str,
    /// The training seed.
    pub seed: u64,
    /// LunarLanderContinuous instead of the discrete lander.
    pub continuous: bool,
    /// JSON over the agent's documented defaults (`"{}"`: the defaults as they are, including
    /// their step budget `total_steps`). This is the place to change a budget for a re-run.
    pub overrides: &'static str,
    /// Env steps between validations of the current checkpoint; `None`: keep the last one (BC,
    /// whose training already keeps its best checkpoint by held-out loss).
    pub validate_every: Option<u64>,
    pub bar: Bar,
}

/// The per-agent table. Budgets are the agents' documented defaults (`total_steps`) except where
/// `overrides` says otherwise: PPO 3M env steps instead of rl-zoo's 1M (with the learning rate
/// annealed over the longer run; measured with seeds 1 and 2: the greedy policy first passes 200
/// near 0.8–1.3M steps and reaches 258–269 by 2M, where 1M alone left it at 208 and 156), GAIL
/// 1.5M, GCSL 200k (with demonstrations). Double DQN keeps rl-zoo's settings except four: 300k env steps with epsilon
/// still decaying over the first 12k (as in rl-zoo's 100k), a 128x128 net and the learning rate
/// annealed to 0 over the run. rl-zoo's own 100k with [256, 256] peaked at 204-223 on validation;
/// the greedy policy of every 128x128 run oscillates between hovering and landing until ~240k and
/// then holds 240-267 (seed 1, 100 episodes each: constant rate 258.0 at 300k, annealed 267.3 at
/// 260k, a 200k buffer 257.9 at 300k);
/// BC trains until its held-out loss stops improving (at most `max_epochs`). Continuous PPO's bar
/// is the task's solved score (the issue asks for it if it solves LunarLanderContinuous).
pub const PLANS: [Plan; 6] = [
    Plan { file: "ppo", agent: "ppo", seed: 1, continuous: false, overrides: r#"{"total_steps": 3000000}"#, validate_every: Some(250_000), bar: Bar::MeanReturn(230.0) },
    Plan {
        file: "dqn",
        agent: "ddqn",
        seed: 1,
        continuous: false,
        overrides: r#"{"total_steps": 300000, "exploration_fraction": 0.04, "hidden": [128, 128], "anneal_lr": true}"#,
        validate_every: Some(10_000),
        bar: Bar::MeanReturn(230.0),
    },
    Plan { file: "bc", agent: "bc", seed: 1, continuous: false, overrides: "{}", validate_every: None, bar: Bar::MeanReturn(200.0) },
    Plan { file: "gail", agent: "gail", seed: 1, continuous: false, overrides: "{}", validate_every: Some(100_000), bar: Bar::MeanReturn(200.0) },
    // GCSL + demonstrations (1000 steered-heuristic flights in the buffer), 200k env steps: pure
    // GCSL does not come to rest on the pad within the budgets measured (README, GCSL section).
    Plan {
        file: "gcsl",
        agent: "gcsl",
        seed: 1,
        continuous: false,
        overrides: r#"{"demo_episodes": 1000, "total_steps": 200000}"#,
        validate_every: Some(25_000),
        bar: Bar::LandingSuccess(0.5),
    },
    Plan { file: "ppo_continuous", agent: "ppo", seed: 1, continuous: true, overrides: "{}", validate_every: Some(100_000), bar: Bar::MeanReturn(SOLVED_RETURN) },
];

/// A pretrained file the page offers to fly: the plans for the discrete lander the page shows.
#[derive(Clone, Debug, Serialize)]
pub struct Offer {
    /// `pretrained/<file>.safetensors`.
    pub file: &'static str,
    pub agent: &'static str,
    /// The agent's label in the registry.
    pub label: &'static str,
}

/// In the registry's menu order.
pub fn offers() -> Vec<Offer> {
    agents::REGISTRY
        .iter()
        .flat_map(|a| PLANS.iter().filter(move |p| !p.continuous && p.agent == a.name).map(move |p| Offer { file: p.file, agent: p.agent, label: a.label }))
        .collect()
}

/// The plan for a file or agent name (`dqn` and `ddqn` both name the Double DQN file).
pub fn plan(name: &str) -> Option<&'static Plan> {
    PLANS.iter().find(|p| p.file == name || p.agent == name)
}

#[derive(Debug, thiserror::Error)]
pub enum PretrainError {
    #[error(transparent)]
    Agent(#[from] AgentError),
    #[error("checkpoint: {0}")]
    Checkpoint(#[from] CheckpointError),
    #[error("demonstrations: {0}")]
    Demos(#[from] DemosError),
    #[error("unknown agent `{0}` (expected some of ppo, ddqn, bc, gail, gcsl, ppo_continuous)")]
    UnknownAgent(String),
    #[error("{0}")]
    Io(String),
}

/// The `evaluation` header key: greedy episodes from seeds `first_seed, first_seed + 1, ...`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    pub episodes: usize,
    pub first_seed: u64,
    /// Mean env return (the page shows it as the recorded score).
    pub mean: f32,
    pub std: f32,
    pub min: f32,
    pub max: f32,
    /// Share of episodes with a return >= 200.
    pub solved_share: f32,
    /// Share of episodes ending at rest on both legs (`Outcome::Landed`).
    pub landed_share: f32,
    pub mean_length: f32,
    /// GCSL only: share of episodes ending with both legs down on the pad, landing goal commanded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub landing_success: Option<f32>,
    /// Every episode's return, in seed order (so a check on fewer seeds knows their recorded mean).
    pub returns: Vec<f32>,
    /// GCSL only: every episode's landing-goal success, in seed order.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub successes: Option<Vec<bool>>,
}

impl Evaluation {
    fn from_stats(stats: &eval::Stats, first_seed: u64, successes: Option<Vec<bool>>) -> Self {
        let landing_success =
            successes.as_ref().map(|s| s.iter().filter(|&&x| x).count() as f32 / s.len().max(1) as f32);
        Self {
            episodes: stats.episodes,
            first_seed,
            mean: stats.mean,
            std: stats.std,
            min: stats.min,
            max: stats.max,
            solved_share: stats.solved_share,
            landed_share: stats.landed_share,
            mean_length: stats.mean_length,
            landing_success,
            returns: stats.returns.clone(),
            successes,
        }
    }
}

/// The demonstrations a file was trained from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DemosRecord {
    pub expert: String,
    pub episodes: usize,
    pub first_seed: u64,
    pub steps: usize,
    pub expert_return: f32,
}

/// Which checkpoint of the run was kept.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Selection {
    /// Env steps (BC: updates) at the kept checkpoint.
    pub at: u64,
    pub validation_first_seed: u64,
    pub validation_episodes: usize,
    /// Its validation score: the mean return, or for GCSL the landing-goal success rate.
    pub validation_score: f32,
}

/// The `pretrain` header key.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainingRecord {
    pub seed: u64,
    /// The plan's overrides over the documented defaults (`{}`: none).
    pub overrides: serde_json::Value,
    /// The run's budget, in its unit (env steps; BC: an upper bound of updates).
    pub budget: u64,
    /// Env steps and updates done when the run ended (the kept checkpoint's are in `progress`).
    pub trained_env_steps: u64,
    pub trained_updates: u64,
    pub demos: Option<DemosRecord>,
    /// `None`: the last checkpoint was kept, without validation.
    pub selection: Option<Selection>,
    /// Training alone, and everything for this agent (demonstrations, validation, evaluation).
    pub train_time_s: f64,
    pub wall_time_s: f64,
    pub crate_version: String,
    pub command: String,
    /// The code's commit the file was made from (`git rev-parse --short HEAD`, as `./build.sh
    /// pretrain` passes it; "+changes" when the tree had uncommitted changes to `src/`). Files
    /// made before this key existed have none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source_commit: Option<String>,
}

/// Everything the header of a pretrained file says.
#[derive(Clone, Debug)]
pub struct FileInfo {
    pub header: agents::CheckpointHeader,
    pub evaluation: Evaluation,
    pub training: TrainingRecord,
}

pub fn read_info(bytes: &[u8]) -> Result<FileInfo, PretrainError> {
    let header = agents::read_checkpoint_header(bytes)?;
    let reader = Reader::new(bytes)?;
    Ok(FileInfo {
        header,
        evaluation: reader.metadata_json(EVALUATION_KEY)?,
        training: reader.metadata_json(PRETRAIN_KEY)?,
    })
}

/// Heuristic-expert demonstrations from seeds `first_seed..first_seed + episodes`.
pub fn heuristic_demos(env_config: &env::Config, first_seed: u64, episodes: usize) -> Result<Demonstrations, PretrainError> {
    Ok(demos::record_heuristic(env_config, &eval::seeds(first_seed, episodes))?)
}


/// Evaluates a checkpoint's greedy policy over `episodes` seeds from `first_seed` (GCSL: commanded
/// to land, with its success rate).
pub fn evaluate_bytes(bytes: &[u8], first_seed: u64, episodes: usize) -> Result<Evaluation, PretrainError> {
    let mut agent = agents::load_agent(bytes, None)?;
    // One episode per call, so every episode's goal success (GCSL) is on record.
    let mut runs = Vec::with_capacity(episodes);
    let mut successes = Vec::new();
    for seed in eval::seeds(first_seed, episodes) {
        let one = agent.evaluate(&[seed], true)?;
        let landed = (one.landed_share > 0.5).then_some(env::Outcome::Landed);
        runs.push((one.mean, one.mean_length as u32, landed));
        successes.extend(one.goal_success.map(|g| g > 0.5));
    }
    let successes = (!successes.is_empty()).then_some(successes);
    Ok(Evaluation::from_stats(&eval::Stats::from_episodes(&runs), first_seed, successes))
}

/// Adds keys to a checkpoint's header, keeping its tensors and other keys.
pub fn with_metadata(bytes: &[u8], extra: &[(&str, String)]) -> Result<Vec<u8>, PretrainError> {
    let reader = Reader::new(bytes)?;
    let mut metadata: Metadata = reader.metadata().clone();
    for (k, v) in extra {
        metadata.insert(k.to_string(), v.clone());
    }
    let mut tensors = Vec::new();
    for name in reader.names() {
        let shape = reader.shape(&name)?;
        let values = reader.f32(&name, &shape)?;
        tensors.push((name, TensorData::f32(&shape, &values)));
    }
    Ok(checkpoint::write(&tensors, &metadata)?)
}

// ---------------------------------------------------------------------------------------------
// The score table

/// A file of the output directory by stem, with its header or why it could not be read.
pub type ListedFile = (String, Result<FileInfo, String>);

/// The agent column: GCSL seeded with demonstrations is named so (it is no longer demo-free).
fn agent_label(header: &agents::CheckpointHeader) -> String {
    let config: serde_json::Value = serde_json::from_str(&header.config_json).unwrap_or_default();
    let seeded = header.agent == "gcsl" && config.get("demo_episodes").and_then(|v| v.as_u64()).is_some_and(|n| n > 0);
    if seeded { format!("{} + demonstrations", header.agent) } else { header.agent.clone() }
}

/// `pretrained/README.md` from the headers of the files present, in [`PLANS`] order, then any
/// other file by name. A file whose header cannot be read is listed with the reason.
pub fn readme(files: &[ListedFile]) -> String {
    let mut ordered: Vec<&ListedFile> = Vec::new();
    for p in &PLANS {
        ordered.extend(files.iter().filter(|(f, _)| f == p.file));
    }
    ordered.extend(files.iter().filter(|(f, _)| plan(f).is_none_or(|p| p.file != f)));

    let mut s = String::new();
    s.push_str("# Pretrained weights\n\n");
    s.push_str(
        "Generated by `lunar pretrain` from the metadata in each file's header; do not edit by hand.\n\
         Each agent was trained natively from a fixed seed with its documented default hyperparameters,\n\
         the checkpoint with the best validation score kept (BC: the one with the best held-out loss, by\n\
         its own early stopping), then evaluated greedily over episodes whose seeds are disjoint from\n\
         training and validation. GCSL is commanded the landing goal; its success is the share of\n\
         episodes that come to rest on the pad (the env's `Landed` outcome, |x| < `success_x`).\n\n",
    );
    s.push_str(
        "| file | agent | env steps (kept / trained) | seed | mean ± std | min | max | ≥ 200 | landed | landing success | bar | bar met | train time |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for (file, info) in &ordered {
        let bar = plan(file).filter(|p| p.file == file).map(|p| p.bar);
        match info {
            Err(reason) => s.push_str(&format!("| {file}.safetensors | unreadable: {reason} | | | | | | | | | | | |\n")),
            Ok(i) => {
                let e = &i.evaluation;
                let steps = if i.header.env_steps == 0 && i.training.trained_env_steps == 0 {
                    format!("{} updates", i.header.updates)
                } else {
                    format!("{} / {}", i.header.env_steps, i.training.trained_env_steps)
                };
                let landing = e.landing_success.map(|v| format!("{:.0}%", 100.0 * v)).unwrap_or_else(|| "—".into());
                let (bar_text, met) = match bar {
                    Some(b) => (b.describe(), if b.met(e) { "met" } else { "**NOT met**" }.to_string()),
                    None => ("—".into(), "—".into()),
                };
                s.push_str(&format!(
                    "| {file}.safetensors | {} | {steps} | {} | {:.1} ± {:.1} | {:.1} | {:.1} | {:.0}% | {:.0}% | {landing} | {bar_text} | {met} | {:.0} s |\n",
                    if i.header.env.continuous { format!("{} (continuous)", i.header.agent) } else { agent_label(&i.header) },
                    i.training.seed,
                    e.mean,
                    e.std,
                    e.min,
                    e.max,
                    100.0 * e.solved_share,
                    100.0 * e.landed_share,
                    i.training.train_time_s,
                ));
            }
        }
    }
    for p in &PLANS {
        if !files.iter().any(|(f, _)| f == p.file) {
            s.push_str(&format!("| {}.safetensors | missing | | | | | | | | | {} | **NOT met** | |\n", p.file, p.bar.describe()));
        }
    }
    let details: Vec<String> = ordered
        .iter()
        .filter_map(|(file, info)| info.as_ref().ok().map(|i| (file, i)))
        .map(|(file, i)| {
            let e = &i.evaluation;
            let demos = i
                .training
                .demos
                .as_ref()
                .map(|d| {
                    format!(
                        "; {} {} episodes (seeds {}..{}, {} steps, expert mean {:.1})",
                        d.expert,
                        d.episodes,
                        d.first_seed,
                        d.first_seed + d.episodes as u64 - 1,
                        d.steps,
                        d.expert_return
                    )
                })
                .unwrap_or_default();
            let kept = match &i.training.selection {
                Some(sel) => format!(
                    "kept the checkpoint at {} (validation score {:.3} over {} seeds from {})",
                    sel.at, sel.validation_score, sel.validation_episodes, sel.validation_first_seed
                ),
                None => "kept the last checkpoint".into(),
            };
            format!(
                "- `{file}`: {} evaluation episodes from seed {}, mean length {:.0}; {kept}{demos}; {:.0} s in all; lunar-lab {}{}; overrides `{}`",
                e.episodes,
                e.first_seed,
                e.mean_length,
                i.training.wall_time_s,
                i.training.crate_version,
                i.training.source_commit.as_deref().map(|c| format!(" at commit {c}")).unwrap_or_default(),
                i.training.overrides
            )
        })
        .collect();
    if !details.is_empty() {
        s.push('\n');
        s.push_str(&details.join("\n"));
        s.push('\n');
    }
    s.push_str(
        "\nBars from the project's issue: PPO and Double DQN mean ≥ 230 (rl-zoo publishes PPO 242 ± 32, DQN\n\
         154 ± 79), BC and GAIL mean ≥ 200, GCSL at rest on the pad in ≥ 50% (its landing-goal success); continuous PPO, which the issue\n\
         asks for if it solves LunarLanderContinuous, is held to the solved score, 200. A bar not met is\n\
         reported as such.\n\n\
         Reproduce (native, release build, fixed seeds; the times depend on the machine and its load):\n\n\
         ```sh\n\
         ./build.sh pretrain                      # all of them\n\
         ./build.sh pretrain --only gail,gcsl     # some; the table is rebuilt from every file present\n\
         ./build.sh pretrain --readme-only        # only this table, from the files present\n\
         ```\n\n\
         The per-agent choices (seed, budget overrides, validation interval, bar) are the table `PLANS` in\n\
         `src/pretrain.rs`. `tests/pretrained.rs` re-evaluates every file (natively and in wasm) and fails\n\
         when one no longer reaches 90% of its recorded score.\n",
    );
    s
}

// ---------------------------------------------------------------------------------------------
// The training driver (native: it needs a clock and the filesystem)

#[cfg(not(target_arch = "wasm32"))]
pub use driver::{Check, Options, check, run, weight_difference, write_readme};

#[cfg(not(target_arch = "wasm32"))]
mod driver {
    use std::path::{Path, PathBuf};
    use std::time::Instant;

    use super::*;
    use crate::agents::{AgentSetup, RecentReturns, WorkUnit};
    use crate::session::{Score, Session, SessionConfig};

    pub struct Options {
        /// Plans to run (default: all of [`PLANS`]).
        pub only: Vec<&'static Plan>,
        pub out_dir: PathBuf,
        /// The command line to record (how to reproduce this file).
        pub command: String,
        /// The code's commit, recorded in every file made (see [`TrainingRecord::source_commit`]).
        pub commit: Option<String>,
    }

    impl Options {
        /// Parses `--only a,b,c`.
        pub fn select(only: Option<&str>) -> Result<Vec<&'static Plan>, PretrainError> {
            let Some(list) = only else { return Ok(PLANS.iter().collect()) };
            let mut chosen: Vec<&'static Plan> = Vec::new();
            for name in list.split(',').map(str::trim).filter(|n| !n.is_empty()) {
                let p = plan(name).ok_or_else(|| PretrainError::UnknownAgent(name.to_string()))?;
                if !chosen.iter().any(|c| c.file == p.file) {
                    chosen.push(p);
                }
            }
            if chosen.is_empty() {
                return Err(PretrainError::UnknownAgent(list.to_string()));
            }
            Ok(chosen)
        }
    }

    fn io(path: &Path, e: std::io::Error) -> PretrainError {
        PretrainError::Io(format!("{}: {e}", path.display()))
    }

    /// Runs the chosen plans one after the other, then rebuilds the README. `log` receives the
    /// progress lines. An agent that fails (e.g. its training diverges) is reported and the others
    /// still run; its previous file, if any, is left as it was.
    pub fn run(options: &Options, log: &mut dyn FnMut(&str)) -> Result<(), PretrainError> {
        std::fs::create_dir_all(&options.out_dir).map_err(|e| io(&options.out_dir, e))?;
        let mut summary = Vec::new();
        let mut failures = Vec::new();
        for plan in &options.only {
            let started = Instant::now();
            let path = options.out_dir.join(format!("{}.safetensors", plan.file));
            let written = train_one(plan, options, log).and_then(|(bytes, info)| {
                write_atomically(&path, &bytes)?;
                Ok((bytes.len(), info))
            });
            let line = match written {
                Ok((len, info)) => {
                    let e = &info.evaluation;
                    format!(
                        "[{}] wrote {} ({} KiB): mean {:.1} ± {:.1}, min {:.1}, max {:.1}, >=200 {:.0}%{}; {} {}; wall {:.1}s (training {:.1}s)",
                        plan.file,
                        path.display(),
                        len / 1024,
                        e.mean,
                        e.std,
                        e.min,
                        e.max,
                        100.0 * e.solved_share,
                        e.landing_success.map(|v| format!(", landing success {:.0}%", 100.0 * v)).unwrap_or_default(),
                        plan.bar.describe(),
                        if plan.bar.met(e) { "met" } else { "NOT met" },
                        started.elapsed().as_secs_f64(),
                        info.training.train_time_s,
                    )
                }
                Err(e) => {
                    failures.push(format!("{}: {e}", plan.file));
                    format!("[{}] FAILED after {:.1}s: {e}", plan.file, started.elapsed().as_secs_f64())
                }
            };
            log(&line);
            summary.push(line);
        }
        write_readme(&options.out_dir, log)?;
        for line in summary {
            log(&line);
        }
        if failures.is_empty() { Ok(()) } else { Err(PretrainError::Io(format!("failed: {}", failures.join("; ")))) }
    }

    /// One plan's reproduction check.
    pub struct Check {
        pub file: &'static str,
        /// `None`: every tensor's bits equal the committed file's; else what differs.
        pub difference: Option<String>,
        pub seconds: f64,
    }

    /// Retrains the chosen plans in memory (nothing written) and compares each one's weights,
    /// bit for bit, with the file of the same name in `committed_dir`.
    pub fn check(options: &Options, committed_dir: &Path, log: &mut dyn FnMut(&str)) -> Vec<Check> {
        let mut checks = Vec::new();
        for plan in &options.only {
            let started = Instant::now();
            let path = committed_dir.join(format!("{}.safetensors", plan.file));
            let difference = match (std::fs::read(&path), train_one(plan, options, log)) {
                (Err(e), _) => Some(format!("{}: {e}", path.display())),
                (_, Err(e)) => Some(format!("retraining failed: {e}")),
                (Ok(committed), Ok((fresh, _))) => weight_difference(&committed, &fresh),
            };
            let seconds = started.elapsed().as_secs_f64();
            log(&format!(
                "[{}] {} ({seconds:.1}s)",
                plan.file,
                difference.as_deref().map_or("reproduced bit for bit".to_string(), |d| format!("DIFFERS: {d}"))
            ));
            checks.push(Check { file: plan.file, difference, seconds });
        }
        checks
    }

    /// What differs between two checkpoints' tensors (names, shapes, bits), `None` if nothing.
    pub fn weight_difference(committed: &[u8], fresh: &[u8]) -> Option<String> {
        use crate::nn::checkpoint::Reader;
        let (old, new) = match (Reader::new(committed), Reader::new(fresh)) {
            (Ok(old), Ok(new)) => (old, new),
            (Err(e), _) => return Some(format!("the committed file does not read: {e}")),
            (_, Err(e)) => return Some(format!("the new file does not read: {e}")),
        };
        if old.names() != new.names() {
            return Some(format!("tensors {:?} against {:?}", new.names(), old.names()));
        }
        let mut differing = Vec::new();
        for name in old.names() {
            let (Ok(shape), Ok(new_shape)) = (old.shape(&name), new.shape(&name)) else { return Some(format!("{name}: no shape")) };
            if shape != new_shape {
                return Some(format!("{name}: shape {new_shape:?} against {shape:?}"));
            }
            // Raw bytes: bit for bit, whatever the tensor's dtype.
            let (Ok(a), Ok(b)) = (old.raw(&name), new.raw(&name)) else { return Some(format!("{name}: unreadable data")) };
            let n = a.iter().zip(b).filter(|(x, y)| x != y).count() + a.len().abs_diff(b.len());
            if n > 0 {
                differing.push(format!("{name} ({n} of {} bytes)", a.len()));
            }
        }
        (!differing.is_empty()).then(|| format!("values differ in {}", differing.join(", ")))
    }

    /// Rebuilds `README.md` from the files present in `dir`, without training.
    pub fn write_readme(dir: &Path, log: &mut dyn FnMut(&str)) -> Result<(), PretrainError> {
        let path = dir.join("README.md");
        write_atomically(&path, readme(&read_dir(dir)?).as_bytes())?;
        log(&format!("wrote {}", path.display()));
        Ok(())
    }

    /// Writes beside the target and renames, so an interrupted run never leaves half a file.
    fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), PretrainError> {
        let partial = path.with_extension("partial");
        std::fs::write(&partial, bytes).map_err(|e| io(&partial, e))?;
        std::fs::rename(&partial, path).map_err(|e| io(path, e))
    }

    /// Every `*.safetensors` in `dir` with its header (or why it could not be read), by name.
    fn read_dir(dir: &Path) -> Result<Vec<ListedFile>, PretrainError> {
        let mut files = Vec::new();
        for entry in std::fs::read_dir(dir).map_err(|e| io(dir, e))? {
            let path = entry.map_err(|e| io(dir, e))?.path();
            let Some(stem) = path.file_name().and_then(|n| n.to_str()).and_then(|n| n.strip_suffix(".safetensors")) else {
                continue;
            };
            let info = std::fs::read(&path)
                .map_err(|e| e.to_string())
                .and_then(|b| read_info(&b).map_err(|e| e.to_string()));
            files.push((stem.to_string(), info));
        }
        files.sort_by(|a, b| a.0.cmp(&b.0));
        Ok(files)
    }

    fn train_one(plan: &Plan, options: &Options, log: &mut dyn FnMut(&str)) -> Result<(Vec<u8>, FileInfo), PretrainError> {
        let started = Instant::now();
        let env_config = env::Config { continuous: plan.continuous, ..env::Config::default() };
        let tag = plan.file;

        let (demos_bytes, demos_record) = if agents::registry::info(plan.agent)?.needs_demos {
            let demos = heuristic_demos(&env_config, DEMO_FIRST_SEED, DEMO_EPISODES)?;
            let record = DemosRecord {
                expert: "heuristic".into(),
                episodes: demos.len(),
                first_seed: DEMO_FIRST_SEED,
                steps: demos.n_steps(),
                expert_return: demos.mean_return().unwrap_or(f32::NAN),
            };
            log(&format!(
                "[{tag}] recorded {} heuristic episodes (seeds {}..{}), {} steps, expert mean return {:.1}",
                record.episodes,
                DEMO_FIRST_SEED,
                DEMO_FIRST_SEED + DEMO_EPISODES as u64 - 1,
                record.steps,
                record.expert_return
            ));
            (Some(demos.to_safetensors()?), Some(record))
        } else {
            (None, None)
        };

        let setup = AgentSetup {
            config_json: Some(plan.overrides.to_string()),
            demos: demos_bytes,
            ..AgentSetup::new(plan.agent, env_config.clone(), plan.seed)
        };
        let mut agent = agents::build_agent(&setup)?;
        log(&format!("[{tag}] {} seed {} {}", agent.name(), plan.seed, agent.config_json()));

        let total = agent.progress().total;
        let score = match plan.bar {
            Bar::MeanReturn(_) => Score::MeanReturn,
            Bar::LandingSuccess(_) => Score::GoalSuccess,
        };
        let session_config = SessionConfig {
            eval_every: plan.validate_every,
            eval_episodes: VALIDATION_EPISODES,
            eval_first_seed: VALIDATION_FIRST_SEED,
            keep_best: plan.validate_every.is_some(),
            keep_state: false,
            score,
            stop_at: None,
        };
        let clock = Instant::now();
        let mut session = Session::new(agent.as_ref(), session_config, Box::new(move || clock.elapsed().as_secs_f64()));
        let mut recent = RecentReturns::new(100);
        // About 50 progress lines per run, whatever the unit.
        session.run(agent.as_mut(), (total / 50).max(1), &mut |progress| {
            for ep in &progress.episodes {
                recent.push(ep.ret);
            }
            let mut line = format!(
                "[{tag}] {:>8}/{} {}  train {:>6.1}s  recent mean return {}",
                progress.done,
                progress.total,
                if progress.unit == WorkUnit::Updates { "updates" } else { "steps" },
                progress.train_seconds.unwrap_or(0.0),
                recent.mean().map(|m| format!("{m:>7.1}")).unwrap_or_else(|| "      -".into()),
            );
            for key in ["loss", "validation_loss", "landing_success"] {
                if let Some(v) = progress.metrics.get(key) {
                    line.push_str(&format!("  {key} {v:.4}"));
                }
            }
            if let Some(point) = &progress.evaluation {
                line.push_str(&format!("  validation {:.3}{}", score.of(&point.stats), if point.best { " (best)" } else { "" }));
            }
            log(&line);
        })?;
        let end = agent.progress();
        let bytes = session.kept_weights(agent.as_ref())?;
        let selection = session.best().map(|b| Selection {
            at: b.at,
            validation_first_seed: VALIDATION_FIRST_SEED,
            validation_episodes: VALIDATION_EPISODES,
            validation_score: b.score,
        });
        if let Some(sel) = &selection {
            log(&format!("[{tag}] kept the checkpoint at {} (validation {:.3})", sel.at, sel.validation_score));
        }
        let train_secs = session.train_seconds();

        let t = Instant::now();
        let evaluation = evaluate_bytes(&bytes, EVAL_FIRST_SEED, EVAL_EPISODES)?;
        log(&format!("[{tag}] evaluated {} episodes in {:.1}s", evaluation.episodes, t.elapsed().as_secs_f64()));
        let training = TrainingRecord {
            seed: plan.seed,
            overrides: serde_json::from_str(plan.overrides).unwrap_or(serde_json::Value::Null),
            budget: end.total,
            trained_env_steps: end.env_steps,
            trained_updates: end.updates,
            demos: demos_record,
            selection,
            train_time_s: train_secs,
            wall_time_s: started.elapsed().as_secs_f64(),
            crate_version: env!("CARGO_PKG_VERSION").to_string(),
            command: options.command.clone(),
            source_commit: options.commit.clone(),
        };
        let bytes = with_metadata(&bytes, &[(EVALUATION_KEY, to_json(&evaluation)), (PRETRAIN_KEY, to_json(&training))])?;
        let info = read_info(&bytes)?;
        Ok((bytes, info))
    }

    fn to_json<T: Serialize>(value: &T) -> String {
        serde_json::to_string(value).expect("plain data serialises to JSON")
    }
}
