//! `lunar`: the native command line over the library.
//!
//! ```text
//! lunar train --agent dqn|ddqn|ppo|bc|gail|gcsl|dagger [--preset NAME] [--config f.json] [--steps N] [--seed S] [--continuous]
//!             [--threads N] [--report-every N] [--eval-every N] [--eval-episodes K] [--first-seed S] [--stop-at R]
//!             [--keep-best] [--json] [--checkpoint-every N] [--checkpoint c.safetensors] [--reward-weights weights.json]
//!             --out w.safetensors
//! lunar train --resume state.safetensors [--steps TOTAL] [...] --out next.safetensors
//! lunar train --agent dagger [--expert heuristic|w.safetensors|model.zip] [--expert-episodes 5 | --demos d.safetensors]
//!             [--iterations 10] [...] --out d.safetensors   (evaluated after every round unless --eval-every)
//! lunar experiment --agent NAME --seeds 1..5 [--steps N] --eval-every N --out-dir DIR [--threads 2] [--config f.json]
//!             [--eval-episodes 100] [--first-seed S] [--continuous] [--demos d.safetensors]
//! lunar bench dqn [--agent ddqn] [--preset rl-zoo,fast] [--steps 1000] [--json]
//! lunar bench dagger [--expert-episodes 5] [--iterations 10] [--eval-episodes 100] [--svg f.svg] [--json]
//! lunar demos record --expert heuristic|w.safetensors|model.zip [--episodes 50] --out d.safetensors
//! lunar demos info --demos d.safetensors
//! lunar eval  --weights w.safetensors|model.zip [--agent NAME] [--episodes 100] [--first-seed S] [--sample]
//!             [--reward-weights weights.json]
//! lunar export --weights w.safetensors --sb3 out.zip
//! lunar pretrain [--only ppo,ddqn,bc,gail,gcsl,ppo_continuous] [--out-dir pretrained] [--readme-only]
//! lunar tune --agent ppo --trials 40 --steps 300000 --eval-every 50000 [--sampler tpe|random] [--pruner median|asha|none]
//!            [--threads 2] [--space space.json] [--seed S] --out-dir tune/ppo   (see docs/tuning.md)
//! ```
//!
//! Each subcommand is one function taking the parsed [`Args`]; adding one is a line in
//! [`COMMANDS`] and a function. The wall clock lives here, never in the library.

use std::collections::BTreeMap;
use std::process::ExitCode;
use std::time::Instant;

use lunar_lab::agents::{self, Agent, AgentSetup, RecentReturns, WorkUnit};
use lunar_lab::agents::gcsl::GoalChoice;
use lunar_lab::{demos, env, sb3};
use lunar_lab::eval::{self, Stats};
use lunar_lab::session::{self, Session, SessionConfig};

type CommandFn = fn(Args) -> Result<(), String>;

/// (name, one-line usage, function).
const COMMANDS: &[(&str, &str, CommandFn)] = &[
    (
        "train",
        "train --agent dqn|ddqn|ppo|bc|gail|gcsl|dagger [--demos d.safetensors] [--preset rl-zoo|fast] [--config f.json] [--steps N] [--seed S] [--continuous] [--reward-weights w.json] \
         [--threads N] [--report-every N] [--eval-every N] [--eval-episodes K] [--first-seed S] [--stop-at R] [--keep-best] [--json] \
         [--checkpoint-every N] [--checkpoint c.safetensors] --out w.safetensors\n  \
         lunar train --resume state.safetensors [--steps TOTAL] [--demos d.safetensors] [--report-every N] [--eval-every N] ... --out next.safetensors\n  \
         (the training state is saved to --checkpoint, default --out, every --checkpoint-every N units, else once a minute, and on SIGINT/SIGTERM: docs/checkpoints.md)\n  \
         lunar train --agent dagger [--expert heuristic|w.safetensors] [--expert-episodes 5 | --demos d.safetensors] [--iterations 10] \
         [...as above] --out d.safetensors   (evaluated after every round unless --eval-every)",
        train,
    ),
    (
        "experiment",
        "experiment --agent dqn|ddqn|ppo|bc|gail|gcsl|dagger --seeds 1..5|1,3,7|5 [--steps N] --eval-every N --out-dir DIR [--threads N] \
         [--preset NAME] [--config f.json] [--eval-episodes 100] [--first-seed S] [--continuous] [--demos d.safetensors]   \
         (one run per seed, resumed where it stopped when rerun; see docs/experiments.md)",
        experiment,
    ),
    (
        "learning-report",
        "learning-report (--dir target/learning-bench --rows dqn,ppo,... --commit C --machine M --date D [--merge-into docs/learning-benchmark.json] | --from-json docs/learning-benchmark.json) \
         [--json docs/learning-benchmark.json] [--figures docs] [--readme README.md] [--doc docs/learning-benchmark.md]   \
         (the learning benchmark's table and figures from its experiments; see docs/learning-benchmark.md)",
        learning_report,
    ),
    (
        "demos record",
        "demos record --expert heuristic|w.safetensors|model.zip [--episodes 50] [--first-seed 0] [--continuous] --out demos.safetensors",
        demos_record,
    ),
    (
        "demos info",
        "demos info --demos d.safetensors   (one line per flight: who flew it, take-overs, speed, included)",
        demos_info,
    ),
    (
        "eval",
        "eval --weights w.safetensors|model.zip [--agent NAME] [--episodes 100] [--first-seed S] [--sample] [--reward-weights w.json]   (model.zip: a Stable-Baselines3 save)",
        evaluate,
    ),
    ("export", "export --weights w.safetensors --sb3 out.zip   (a PPO or DQN checkpoint as a zip for SB3's PPO.load / DQN.load)", export),
    (
        "forward",
        "forward --weights w.safetensors|model.zip --obs obs.json   (raw network outputs on {\"observations\": [[8 floats], ...]}, as JSON)",
        forward,
    ),
    ("bench env", "bench env [--steps 200000] [--repeats 5] [--json]", bench_env),
    (
        "bench dagger",
        "bench dagger [--expert-episodes 5] [--iterations 10] [--eval-episodes 100] [--seed 0] [--svg f.svg] [--json]   \
         (DAgger vs BC against expert-labelled steps, heuristic expert)",
        bench_dagger,
    ),
    (
        "bench dqn",
        "bench dqn [--agent ddqn] [--preset rl-zoo,fast] [--steps 1000] [--repeats 5] [--json]   \
         (microseconds per env step of training, and where they go: gradient step, its sampling and TD targets, acting)",
        bench_dqn,
    ),
    ("update-time", "update-time [--rollouts 3] [--dqn-steps 300] [--json]   (time of one PPO minibatch step and one DQN gradient step)", update_time),
    (
        "pretrain",
        "pretrain [--only ppo,ddqn,bc,gail,gcsl,ppo_continuous] [--out-dir pretrained] [--readme-only] [--commit C]   (see src/pretrain.rs)\n  \
         lunar pretrain --check [--only ...] [--out-dir pretrained]   (retrain in memory; is every file reproduced bit for bit?)",
        pretrain,
    ),
    (
        "tune",
        "tune --agent NAME --trials 40 --steps 300000 --eval-every 50000 [--sampler tpe|random] [--pruner median|asha|none] \
         [--threads 2] [--space space.json] [--seed S] [--seeds-per-trial 1] [--eval-episodes 10] [--last-k 3] \
         [--enqueue-defaults] [--enqueue trials.json] [--write-top K] [--timeout SECONDS] [--demos d.safetensors] --out-dir tune/NAME\n  \
         lunar tune --agent NAME [--space space.json] --print-space   (the search space as JSON; see docs/tuning.md)",
        tune,
    ),
    (
        "soak",
        "soak [--steps 10000000] [--seed 0] [--dqn-steps 50000] [--buffer 5000]   (random flights checked step by step; DQN memory)",
        soak,
    ),
];

fn main() -> ExitCode {
    // candle splits every matmul over all cores; for these tiny networks the threads cost more
    // than they save (single-threaded PPO ran ~1.8x faster here) and wasm has one thread anyway.
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // SAFETY: set before any other thread exists.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    }
    let mut argv = std::env::args().skip(1);
    let Some(command) = argv.next() else {
        eprint!("{}", usage());
        return ExitCode::FAILURE;
    };
    if matches!(command.as_str(), "help" | "-h" | "--help") {
        print!("{}", usage());
        return ExitCode::SUCCESS;
    }
    // Two-word commands (`demos record`).
    let mut argv: Vec<String> = argv.collect();
    let command = match command.as_str() {
        "demos" | "bench" if !argv.is_empty() => format!("{command} {}", argv.remove(0)),
        _ => command,
    };
    // `--check-args`: read the options as the command would, then stop before it does anything.
    let checking = argv.iter().any(|a| a == "--check-args");
    argv.retain(|a| a != "--check-args");
    CHECK_ARGS.store(checking, std::sync::atomic::Ordering::Relaxed);
    let argv = argv.into_iter();
    let Some((_, _, run)) = COMMANDS.iter().find(|(name, _, _)| *name == command) else {
        eprintln!("lunar: unknown command `{command}`\n\n{}", usage());
        return ExitCode::FAILURE;
    };
    let result = Args::parse(argv.collect()).and_then(run);
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("lunar {command}: {message}");
            ExitCode::FAILURE
        }
    }
}

fn usage() -> String {
    let mut s = String::from("usage:\n");
    for (_, line, _) in COMMANDS {
        s.push_str(&format!("  lunar {line}\n"));
    }
    s.push_str("  (any command with --check-args: its options are read and checked, then nothing is run)\n");
    s
}

/// `--check-args` was given: [`Args::finish`] ends the process once the options are read (what
/// the check of the documentation's commands runs for the long ones). Files a command reads while
/// it takes its options (`--reward-weights`, `--space`) are read and checked too.
static CHECK_ARGS: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// `--out` of `lunar train` holds the weights and, for the agents that can save it (DQN, Double
/// DQN, PPO, GCSL, BC), the whole training state (`agents::state`): `--resume` continues from it exactly,
/// `--steps` then being the run's new total. It flies and evaluates like a weights-only file.
///
/// `--name value` options and `--name` switches. Every option must be consumed by the command,
/// so a misspelt flag is an error rather than silently ignored.
pub struct Args {
    values: BTreeMap<String, Option<String>>,
}

impl Args {
    fn parse(argv: Vec<String>) -> Result<Self, String> {
        let mut values = BTreeMap::new();
        let mut it = argv.into_iter().peekable();
        while let Some(arg) = it.next() {
            let Some(name) = arg.strip_prefix("--") else {
                return Err(format!("unexpected argument `{arg}` (options are --name value)"));
            };
            let value = match it.peek() {
                Some(next) if !next.starts_with("--") => it.next(),
                _ => None,
            };
            if values.insert(name.to_string(), value).is_some() {
                return Err(format!("--{name} given twice"));
            }
        }
        Ok(Self { values })
    }

    fn take(&mut self, name: &str) -> Result<Option<String>, String> {
        match self.values.remove(name) {
            None => Ok(None),
            Some(Some(v)) => Ok(Some(v)),
            Some(None) => Err(format!("--{name} needs a value")),
        }
    }

    fn required(&mut self, name: &str) -> Result<String, String> {
        self.take(name)?.ok_or_else(|| format!("--{name} is required"))
    }

    fn parsed<T: std::str::FromStr>(&mut self, name: &str) -> Result<Option<T>, String>
    where
        T::Err: std::fmt::Display,
    {
        match self.take(name)? {
            None => Ok(None),
            Some(v) => v.parse().map(Some).map_err(|e| format!("--{name} `{v}`: {e}")),
        }
    }

    fn switch(&mut self, name: &str) -> Result<bool, String> {
        match self.values.remove(name) {
            None => Ok(false),
            Some(None) => Ok(true),
            Some(Some(v)) => Err(format!("--{name} takes no value (got `{v}`)")),
        }
    }

    /// Fails on any option the command did not read; under `--check-args`, ends the process
    /// here when there is none.
    fn finish(self) -> Result<(), String> {
        if let Some(name) = self.values.keys().next() {
            return Err(format!("unknown option --{name}"));
        }
        if CHECK_ARGS.load(std::sync::atomic::Ordering::Relaxed) {
            println!("lunar: the options are valid (--check-args: nothing was run)");
            std::process::exit(0);
        }
        Ok(())
    }
}

/// CPU time of this process in seconds, summed over its threads (a thread pool may run part of
/// the work), where the OS tells it (Linux's per-thread schedstat, in ns). The benchmarks report
/// it beside the wall time: on a shared machine the wall clock also counts the time other
/// processes held the core.
fn process_cpu_seconds() -> Option<f64> {
    let mut nanos = 0.0f64;
    for task in std::fs::read_dir("/proc/self/task").ok()? {
        let text = std::fs::read_to_string(task.ok()?.path().join("schedstat")).ok()?;
        nanos += text.split_whitespace().next()?.parse::<f64>().ok()?;
    }
    Some(nanos * 1e-9)
}

/// Wall and CPU seconds since a start point.
#[derive(Clone, Copy)]
struct Clock {
    wall: Instant,
    cpu: Option<f64>,
}

impl Clock {
    fn start() -> Self {
        Self { wall: Instant::now(), cpu: process_cpu_seconds() }
    }

    /// (wall, cpu) seconds elapsed; cpu is NaN where the OS does not tell it.
    fn elapsed(&self) -> (f64, f64) {
        let cpu = match (self.cpu, process_cpu_seconds()) {
            (Some(a), Some(b)) => b - a,
            _ => f64::NAN,
        };
        (self.wall.elapsed().as_secs_f64(), cpu)
    }
}

fn read_bytes(path: &str) -> Result<Vec<u8>, String> {
    std::fs::read(path).map_err(|e| format!("cannot read `{path}`: {e}"))
}

/// A UTF-8 text file of at most `max` bytes, its size checked before it is read.
fn read_text_capped(path: &str, max: usize) -> Result<String, String> {
    let size = std::fs::metadata(path).map_err(|e| format!("cannot read `{path}`: {e}"))?.len();
    if size > max as u64 {
        return Err(format!("`{path}` is over {max} bytes"));
    }
    String::from_utf8(read_bytes(path)?).map_err(|_| format!("`{path}` is not UTF-8"))
}

/// A weights file: one of our checkpoints, or a Stable-Baselines3 zip converted into one.
fn read_weights(path: &str) -> Result<Vec<u8>, String> {
    sb3::checkpoint_bytes(read_bytes(path)?).map_err(|e| format!("`{path}`: {e}"))
}

/// `--reward-weights`: a JSON object of reward-term weights (see `env::RewardWeights`).
fn read_reward_weights(path: &str) -> Result<env::RewardWeights, String> {
    const MAX_BYTES: u64 = 64 * 1024;
    let size = std::fs::metadata(path).map_err(|e| format!("cannot read `{path}`: {e}"))?.len();
    if size > MAX_BYTES {
        return Err(format!("`{path}` has {size} bytes; reward weights are a small JSON object (at most {MAX_BYTES} bytes)"));
    }
    let text = String::from_utf8(read_bytes(path)?).map_err(|_| format!("`{path}` is not UTF-8"))?;
    env::RewardWeights::from_json(&text).map_err(|e| format!("`{path}`: {e}"))
}

fn write_bytes(path: &str, bytes: &[u8]) -> Result<(), String> {
    std::fs::write(path, bytes).map_err(|e| format!("cannot write `{path}`: {e}"))
}

fn print_stats(label: &str, s: &Stats) {
    println!(
        "{label}: {} episodes  mean {:.1}  std {:.1}  min {:.1}  max {:.1}  >=200 {:.0}%  landed {:.0}%  mean length {:.0}{}",
        s.episodes,
        s.mean,
        s.std,
        s.min,
        s.max,
        100.0 * s.solved_share,
        100.0 * s.landed_share,
        s.mean_length,
        s.goal_success.map(|g| format!("  goal success {:.0}%", 100.0 * g)).unwrap_or_default()
    );
    if let Some(standard) = &s.standard {
        println!(
            "{label}: standard (Gymnasium) return: mean {:.1}  std {:.1}  >=200 {:.0}%   (the mean above is the reshaped reward's)",
            standard.mean,
            standard.std,
            100.0 * standard.solved_share
        );
    }
}

// ---------------------------------------------------------------------------------------------

fn train(mut args: Args) -> Result<(), String> {
    let resume = args.take("resume")?;
    let name = match &resume {
        Some(_) => args.take("agent")?,
        None => Some(args.required("agent")?),
    };
    let out = args.required("out")?;
    let config_path = args.take("config")?;
    let preset = args.take("preset")?;
    let steps: Option<u64> = args.parsed("steps")?;
    let seed: Option<u64> = args.parsed("seed")?;
    let continuous = args.switch("continuous")?;
    let threads: Option<usize> = args.parsed("threads")?;
    let report_every: u64 = args.parsed("report-every")?.unwrap_or(20_000);
    let eval_every: Option<u64> = args.parsed("eval-every")?;
    let eval_episodes: usize = args.parsed("eval-episodes")?.unwrap_or(100);
    let stop_at: Option<f32> = args.parsed("stop-at")?;
    let first_seed: u64 = args.parsed("first-seed")?.unwrap_or(session::DEFAULT_EVAL_FIRST_SEED);
    let demos_path = args.take("demos")?;
    let keep_best = args.switch("keep-best")?;
    let json = args.switch("json")?;
    let checkpoint_every: Option<u64> = args.parsed("checkpoint-every")?;
    let checkpoint_path = args.take("checkpoint")?.unwrap_or_else(|| out.clone());
    let reward_weights = args.take("reward-weights")?.as_deref().map(read_reward_weights).transpose()?;
    let expert = ExpertArgs::take(&mut args)?;
    // Checked before `finish`, so that `--check-args` checks them too.
    if checkpoint_every == Some(0) {
        let counting_updates = agent_names(|a| a.budget.is_none(), " and ");
        return Err(format!(
            "--checkpoint-every must be at least 1 (the run's unit: env steps, updates for {counting_updates}); \
             leave it out for a checkpoint once a minute"
        ));
    }
    if let Some(name) = &name {
        check_agent_and_preset(name, preset.as_deref())?;
    }
    args.finish()?;
    if resume.is_some() && reward_weights.is_some() {
        return Err("--reward-weights cannot change a resumed run: its reward is the one in the file".into());
    }
    // Before any training: a run that cannot save its result must not run for hours first.
    check_writable("--out", &out)?;
    if checkpoint_path != out {
        check_writable("--checkpoint", &checkpoint_path)?;
    }
    if keep_best && eval_every.is_none() {
        return Err("--keep-best selects among the periodic evaluations: give --eval-every".into());
    }
    if stop_at.is_some() && eval_every.is_none() {
        return Err("--stop-at is judged on the periodic evaluations: give --eval-every".into());
    }
    if preset.is_some() && resume.is_some() {
        return Err("--preset chooses the hyperparameters of a new run; a resumed run keeps its own".into());
    }
    let taught_by_expert = |name: &str| agents::registry::info(name).is_ok_and(|a| a.expert.is_some());
    if !expert.is_empty() && (resume.is_some() || !name.as_deref().is_some_and(taught_by_expert)) {
        let taught = agent_names(|a| a.expert.is_some(), "` or `--agent ");
        return Err(format!("--expert, --expert-episodes and --iterations configure a new `--agent {taught}` run"));
    }
    let demos = demos_path.as_deref().map(read_bytes).transpose()?;
    let mut agent = match &resume {
        Some(path) => resume_agent(path, name.as_deref(), continuous, config_path.is_some() || seed.is_some(), steps, demos)?,
        None => {
            let name = name.expect("required without --resume");
            let mut config: serde_json::Value = match &config_path {
                Some(path) => {
                    let text = String::from_utf8(read_bytes(path)?).map_err(|_| format!("`{path}` is not UTF-8"))?;
                    serde_json::from_str(&text).map_err(|e| format!("`{path}`: {e}"))?
                }
                None => serde_json::json!({}),
            };
            if let Some(preset) = &preset {
                config = over_preset(&name, preset, &config)?;
            }
            if let Some(n) = steps {
                agents::registry::info(&name).and_then(|a| a.set_budget(&mut config, n)).map_err(|e| e.to_string())?;
            }
            // One rollout shard per thread: the run is deterministic for its shard count.
            if let Some(n) = threads {
                agents::registry::info(&name).and_then(|a| a.set_rollout_shards(&mut config, n)).map_err(|e| format!("--threads: {e}"))?;
            }
            let env_config = env::Config { continuous, reward_weights: reward_weights.unwrap_or_default(), ..env::Config::default() };
            let setup = AgentSetup { config_json: Some(config.to_string()), demos, ..AgentSetup::new(&name, env_config, seed.unwrap_or(0)) };
            match agents::registry::info(&name).ok().and_then(|a| a.expert) {
                Some(teaching) => expert.build(&name, teaching, setup, demos_path.is_some())?,
                None => agents::build_agent(&setup).map_err(|e| e.to_string())?,
            }
        }
    };
    if let (Some(n), Some(mut shards)) = (threads, agent.sharded_rollout()) {
        // A resumed run keeps its shards (they decide its results); the threads only run them.
        shards.set_threads(n);
    }
    let name = agent.name();
    println!("{} {}", agent.name(), agent.config_json());

    // An agent with rounds is evaluated after every round unless told otherwise.
    let eval_every = eval_every.or_else(|| round_length(agent.as_ref()));
    let session_config = SessionConfig {
        eval_every,
        eval_episodes,
        eval_first_seed: first_seed,
        keep_best,
        keep_state: true,
        stop_at,
        ..SessionConfig::for_agent(agent.as_ref())
    };
    let started = Instant::now();
    let mut session = Session::new(agent.as_ref(), session_config, Box::new(move || started.elapsed().as_secs_f64()));
    let mut recent = RecentReturns::new(100);
    let mut training_cpu_secs = 0.0f64;
    let mut checkpoints = Checkpoints::new(checkpoint_path, checkpoint_every, agent.progress().done);
    let interrupts = Interrupts::install()?;
    while !session.done(agent.as_ref()) {
        let cpu = Clock::start();
        let budget = checkpoints.chunk(agent.progress().done, report_every);
        let result = session.train(agent.as_mut(), budget);
        training_cpu_secs += cpu.elapsed().1;
        let progress = match result {
            Ok(p) => p,
            Err(e) => {
                // The guard kept the last good weights: save them so the run is not lost.
                write_atomically(&out, &agent.save_state().map_err(|e| e.to_string())?)?;
                return Err(format!("{e} (last good weights saved to {out})"));
            }
        };
        for ep in &progress.episodes {
            recent.push(ep.ret);
        }
        let mut line = format!(
            "{} {:>8}/{}  {:>6.0} steps/s  train {:>6.1}s (cpu {:>6.1}s)  recent mean return {}",
            if progress.unit == WorkUnit::Updates { "updates" } else { "steps" },
            progress.done,
            progress.total,
            progress.steps_per_second.unwrap_or(0.0),
            session.train_seconds(),
            training_cpu_secs,
            recent.mean().map(|m| format!("{m:>7.1}")).unwrap_or_else(|| "      -".into())
        );
        if let Some(eps) = progress.epsilon {
            line.push_str(&format!("  eps {eps:.3}"));
        }
        for (k, v) in &progress.metrics {
            line.push_str(&format!("  {k} {v:.4}"));
        }
        println!("{line}");
        if let Some(point) = session.evaluate_if_due(agent.as_mut(), &progress).map_err(|e| e.to_string())? {
            let best = if point.best { " (best)" } else { "" };
            let label = match (progress.metrics.get("round"), progress.metrics.get("expert_labelled_steps")) {
                (Some(round), Some(labelled)) => format!("round {round:>2} ({labelled} expert-labelled steps, {:.1}s of training){best}", session.train_seconds()),
                _ => format!("eval at {} steps, {:.1}s of training{best}", point.env_steps, session.train_seconds()),
            };
            print_stats(&label, &point.stats);
            if let Some(r) = session.reached().filter(|r| r.env_steps == point.env_steps) {
                println!(
                    "reached mean {:.1} >= {} after {} env steps, {:.1}s of training (cpu {training_cpu_secs:.1}s; {:.1}s wall with {:.1}s of evaluation)",
                    r.mean,
                    stop_at.unwrap_or(f32::NAN),
                    r.env_steps,
                    r.train_seconds,
                    started.elapsed().as_secs_f64(),
                    session.eval_seconds()
                );
            }
        }
        if session.done(agent.as_ref()) {
            break;
        }
        if let Some((signal, code)) = interrupts.received() {
            let path = checkpoints.write(agent.as_ref())?;
            println!(
                "interrupted by {signal}: training state at {}/{} saved to {path}; go on with `lunar train --resume {path} --out ...`",
                progress.done, progress.total
            );
            // The exit status a shell gives a process ended by that signal (128 + its number).
            std::process::exit(code);
        }
        if checkpoints.due(progress.done) {
            let path = checkpoints.write(agent.as_ref())?;
            println!("checkpoint at {}/{} saved to {path}", progress.done, progress.total);
        }
    }
    let saved_from = match session.best() {
        Some(b) => format!("best evaluation score {:.3} at {} steps", b.score, b.at),
        None => "the last weights".to_string(),
    };
    let bytes = match session.best() {
        Some(b) => b.weights.clone(),
        None => agent.save_state().map_err(|e| e.to_string())?,
    };
    write_atomically(&out, &bytes)?;
    println!(
        "saved {out} ({saved_from}; {:.1}s training, cpu {training_cpu_secs:.1}s, {:.1}s evaluation, {:.1}s wall)",
        session.train_seconds(),
        session.eval_seconds(),
        started.elapsed().as_secs_f64()
    );
    if json {
        let reached = session.reached();
        println!(
            "{}",
            serde_json::json!({
                "learning": name, "engine": "native", "seed": seed, "target": stop_at,
                "reached_at_env_steps": reached.map(|r| r.env_steps), "train_wall_s": reached.map(|r| r.train_seconds),
                "train_cpu_s": reached.map(|_| training_cpu_secs), "reached_mean": reached.map(|r| r.mean),
                "eval_wall_s": session.eval_seconds(), "total_wall_s": started.elapsed().as_secs_f64(),
                "last_eval_mean": session.last_evaluation().map(|e| e.stats.mean),
            })
        );
    }
    Ok(())
}

/// The parameters' importance (`tune::importance`), the strongest first: Spearman's ρ for
/// ordered parameters (its sign says which way went with higher returns), the correlation ratio
/// η for unordered ones.
fn print_importance(importance: &[lunar_lab::tune::importance::Importance], complete: usize) {
    use lunar_lab::tune::importance::{MIN_TRIALS, Measure};
    if complete < MIN_TRIALS {
        println!("importance: needs {MIN_TRIALS} complete trials ({complete} so far)");
        return;
    }
    let mut rows: Vec<_> = importance.iter().collect();
    rows.sort_by(|a, b| b.value.map_or(-1.0, f64::abs).total_cmp(&a.value.map_or(-1.0, f64::abs)));
    println!("importance over {complete} complete trials (rank statistics, docs/tuning.md):");
    for i in rows {
        let measure = match i.measure {
            Measure::Spearman => "rho",
            Measure::CorrelationRatio => "eta",
        };
        match i.value {
            Some(v) => println!("  {:<24} {measure} {v:+.2}", i.name),
            None => println!("  {:<24} {measure}   —  (one value among the complete trials)", i.name),
        }
    }
}

/// `config` (a `--config` file's hyperparameters) over preset `preset` of agent `name`, in full.
/// Refuses an unknown agent or a preset it does not have, with the messages the full command
/// gives; called before `Args::finish`, so that `--check-args` refuses them too.
fn check_agent_and_preset(name: &str, preset: Option<&str>) -> Result<(), String> {
    let info = agents::registry::info(name).map_err(|e| e.to_string())?;
    if let Some(preset) = preset {
        info.preset(preset).map_err(|e| format!("--preset: {e}"))?;
    }
    Ok(())
}

fn over_preset(name: &str, preset: &str, config: &serde_json::Value) -> Result<serde_json::Value, String> {
    let mut base = agents::registry::info(name).and_then(|a| a.preset(preset)).map_err(|e| format!("--preset: {e}"))?;
    let own = config.as_object().ok_or("--config must hold a JSON object of hyperparameters")?;
    base.as_object_mut().expect("a preset is an object").extend(own.clone());
    Ok(base)
}

/// The registry's names of the agents `which` picks, joined by `separator`.
fn agent_names(which: impl Fn(&agents::AgentInfo) -> bool, separator: &str) -> String {
    agents::REGISTRY.iter().filter(|a| which(a)).map(|a| a.name).collect::<Vec<_>>().join(separator)
}

/// The units of work of one of `agent`'s rounds (its registry entry's `round_length`), for an
/// evaluation after each round; `None` for an agent without rounds.
fn round_length(agent: &dyn Agent) -> Option<u64> {
    agents::registry::info(agent.name()).ok().and_then(|info| (info.round_length)(&agent.config_json()))
}

/// `lunar experiment`: one configuration over several training seeds (`lunar_lab::experiment`).
/// Rerun with the same command, it resumes every unfinished run from its state file.
#[cfg(not(target_arch = "wasm32"))]
fn experiment(mut args: Args) -> Result<(), String> {
    use lunar_lab::experiment::{self, Options, Plan};
    let agent = args.required("agent")?;
    let seeds = experiment::parse_seeds(&args.required("seeds")?).map_err(|e| e.to_string())?;
    let steps: Option<u64> = args.parsed("steps")?;
    let eval_every: u64 = args.parsed("eval-every")?.ok_or("--eval-every is required")?;
    let out_dir = args.required("out-dir")?;
    let threads: Option<usize> = args.parsed("threads")?;
    let config_path = args.take("config")?;
    let preset = args.take("preset")?;
    let eval_episodes: usize = args.parsed("eval-episodes")?.unwrap_or(100);
    let eval_first_seed: u64 = args.parsed("first-seed")?.unwrap_or(session::DEFAULT_EVAL_FIRST_SEED);
    let continuous = args.switch("continuous")?;
    let demos_path = args.take("demos")?;
    check_agent_and_preset(&agent, preset.as_deref())?;
    args.finish()?;
    let config: serde_json::Value = match &config_path {
        Some(path) => serde_json::from_slice(&read_bytes(path)?).map_err(|e| format!("`{path}`: {e}"))?,
        None => serde_json::json!({}),
    };
    // The record holds the preset's hyperparameters in full, so it reads without the registry.
    let config = match &preset {
        Some(preset) => over_preset(&agent, preset, &config)?,
        None => config,
    };
    let demos = demos_path.as_deref().map(read_bytes).transpose()?;
    let plan = Plan {
        agent,
        config,
        env: env::Config { continuous, ..env::Config::default() },
        steps,
        eval_every,
        eval_episodes,
        eval_first_seed,
        demos_digest: demos.as_deref().map(experiment::digest),
        seeds,
    };
    let threads = threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()).min(plan.seeds.len()));
    let options = Options { plan, out_dir: out_dir.clone().into(), threads, demos, stop_after_evaluations: None };
    println!("experiment: {} over seeds {:?} on {threads} thread(s) -> {out_dir}", options.plan.agent, options.plan.seeds);
    let started = Instant::now();
    let record = experiment::run(&options, &|line| println!("{line}")).map_err(|e| e.to_string())?;
    for run in &record.runs {
        let reached = match &run.reached_200 {
            Some(r) => format!("mean >= 200 first at {} ({:.1}s of training)", r.at, r.train_wall_seconds),
            None => "never reached mean 200".to_string(),
        };
        println!("seed {:>4}: final mean {:>7.1}  {reached}", run.seed, run.final_mean.unwrap_or(f32::NAN));
    }
    let summary = record.summary.as_ref().ok_or("the experiment is not finished")?;
    let threshold = |t: &lunar_lab::stats::ToThreshold, unit: &str| match t.median {
        Some(m) => format!("{m:.0} {unit} ({}/{} runs reached it)", t.reached, t.runs),
        None => format!("not reached ({}/{} runs reached it)", t.reached, t.runs),
    };
    let unit = if record.unit == WorkUnit::Updates { "updates" } else { "env steps" };
    println!(
        "IQM of the final means {:.1} [{:.1}, {:.1}] (95% stratified bootstrap, {} resamples)  median {:.1}  mean {:.1}  share >= 200 {:.0}%",
        summary.iqm.estimate,
        summary.iqm.lo,
        summary.iqm.hi,
        summary.bootstrap.resamples,
        summary.median,
        summary.mean,
        100.0 * summary.solved_share
    );
    println!("median {unit} to a mean >= 200: {}", threshold(&summary.to_200, unit));
    if let Some(cpu) = &summary.cpu_seconds_to_200 {
        println!("median training CPU seconds to a mean >= 200: {}", threshold(cpu, "s"));
    }
    println!("({:.1}s wall in this call; record {out_dir}/experiment.json)", started.elapsed().as_secs_f64());
    Ok(())
}

/// `lunar learning-report`: the learning benchmark's experiments (or its committed JSON) into
/// the JSON, the README's and docs' table and the SVG figures (`lunar_lab::learning_report`).
fn learning_report(mut args: Args) -> Result<(), String> {
    use lunar_lab::learning_report::{self as report, Provenance, Report};
    let from_json = args.take("from-json")?;
    let dir = args.take("dir")?;
    let rows = args.take("rows")?;
    let provenance = Provenance {
        commit: args.take("commit")?.unwrap_or_default(),
        machine: args.take("machine")?.unwrap_or_default(),
        date: args.take("date")?.unwrap_or_default(),
    };
    let merge_into = args.take("merge-into")?;
    let json_out = args.take("json")?;
    let figures = args.take("figures")?;
    let readme = args.take("readme")?;
    let doc = args.take("doc")?;
    args.finish()?;
    let report: Report = match (from_json, dir, rows) {
        (Some(path), None, None) => {
            let report: Report = serde_json::from_slice(&read_bytes(&path)?).map_err(|e| format!("`{path}`: {e}"))?;
            if report.format != report::FORMAT {
                return Err(format!("`{path}` is a {:?} file, not {:?}", report.format, report::FORMAT));
            }
            report
        }
        (None, Some(dir), Some(rows)) => {
            let mut records = Vec::new();
            for name in rows.split(',').filter(|n| !n.is_empty()) {
                let path = format!("{dir}/{name}/experiment.json");
                let text = String::from_utf8(read_bytes(&path)?).map_err(|e| format!("`{path}`: {e}"))?;
                let record = lunar_lab::experiment::Record::from_json(&text).map_err(|e| format!("`{path}`: {e}"))?;
                records.push((name.to_string(), record));
            }
            report::build(&records, provenance).map_err(|e| e.to_string())?
        }
        _ => return Err("give either --from-json FILE, or --dir DIR and --rows NAMES".into()),
    };
    // Rows run on their own (`learning.sh --only`) join the committed report instead of replacing it.
    let report = match merge_into {
        Some(path) => {
            let base: Report = serde_json::from_slice(&read_bytes(&path)?).map_err(|e| format!("`{path}`: {e}"))?;
            if base.format != report::FORMAT {
                return Err(format!("`{path}` is a {:?} file, not {:?}", base.format, report::FORMAT));
            }
            report::merge(base, report)
        }
        None => report,
    };
    let table = report::markdown(&report);
    print!("{table}");
    if let Some(path) = json_out {
        let json = serde_json::to_string_pretty(&report).map_err(|e| e.to_string())?;
        write_atomically(&path, format!("{json}\n").as_bytes())?;
    }
    if let Some(dir) = figures {
        write_atomically(&format!("{dir}/learning-curves.svg"), report::curves_svg(&report).as_bytes())?;
        write_atomically(&format!("{dir}/learning-profile.svg"), report::profile_svg(&report).as_bytes())?;
    }
    let source = report::source_line(&report);
    for path in [readme, doc].into_iter().flatten() {
        let text = String::from_utf8(read_bytes(&path)?).map_err(|e| format!("`{path}`: {e}"))?;
        let updated = report::replace_between_markers(&text, "learning-table", &format!("{table}\n{source}"))
            .ok_or_else(|| format!("`{path}` has no `<!-- begin learning-table -->` ... `<!-- end learning-table -->` markers"))?;
        write_atomically(&path, updated.as_bytes())?;
    }
    Ok(())
}

/// The experiment driver (threads, files) is native only; this stub lets `wasm-pack test` build the binary.
#[cfg(target_arch = "wasm32")]
fn experiment(_: Args) -> Result<(), String> {
    Err("experiment needs a native build (threads and a filesystem)".into())
}

/// The agent of a `--resume` file, checked against what the command line says.
fn resume_agent(
    path: &str,
    agent: Option<&str>,
    continuous: bool,
    reconfigured: bool,
    steps: Option<u64>,
    demos: Option<Vec<u8>>,
) -> Result<Box<dyn Agent>, String> {
    let bytes = read_bytes(path)?;
    let header = agents::read_checkpoint_header(&bytes).map_err(|e| format!("`{path}`: {e}"))?;
    if let Some(name) = agent
        && name != header.agent
    {
        return Err(format!("`{path}` holds a `{}` run, not `{name}`", header.agent));
    }
    if header.env.continuous != continuous {
        let kind = |c: bool| if c { "continuous" } else { "discrete" };
        return Err(format!(
            "`{path}` was trained on the {} lander, this command asks for the {} one (--continuous)",
            kind(header.env.continuous),
            kind(continuous)
        ));
    }
    if reconfigured {
        return Err("--config and --seed cannot change a resumed run: its hyperparameters and RNG states come from the file".into());
    }
    if let Some(total) = steps
        && total < header.env_steps
    {
        return Err(format!("--steps {total} is less than the {} env steps `{path}` has trained already", header.env_steps));
    }
    let agent = agents::resume(&bytes, demos, steps).map_err(|e| format!("`{path}`: {e}"))?;
    println!("resumed `{path}` at {} env steps, {} updates", header.env_steps, header.updates);
    let started_total = stored_total(&header);
    if let (Some(total), Some(before)) = (steps, started_total)
        && total != before
    {
        println!(
            "the run's total changes from {before} to {total} env steps: its schedules (exploration, learning-rate annealing) \
             are re-laid over the new total from here on, so the result differs from a straight {total}-step run"
        );
    }
    Ok(agent)
}

/// The total a run was started with: its budget hyperparameter, which the state file keeps
/// (`None` for the learners whose length is in other hyperparameters, BC and DAgger).
fn stored_total(header: &agents::CheckpointHeader) -> Option<u64> {
    let path = agents::registry::info(&header.agent).ok()?.budget?;
    let config: serde_json::Value = serde_json::from_str(&header.config_json).ok()?;
    path.split('.').try_fold(&config, |node, key| node.get(key))?.as_u64()
}

/// Fails unless a file can be made at `path`: its folder exists and takes a new file (`what`
/// names the option in the message). Leaves nothing behind.
fn check_writable(what: &str, path: &str) -> Result<(), String> {
    let target = std::path::Path::new(path);
    if target.is_dir() {
        return Err(format!("{what} `{path}` is a folder, not a file"));
    }
    let folder = folder_of(target);
    if !folder.is_dir() {
        return Err(format!("{what} `{path}`: the folder `{}` does not exist", folder.display()));
    }
    let probe = partial_path(target);
    std::fs::write(&probe, b"").map_err(|e| format!("{what} `{path}`: cannot write in the folder `{}`: {e}", folder.display()))?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

fn folder_of(path: &std::path::Path) -> &std::path::Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => std::path::Path::new("."),
    }
}

/// Where a file is written before it is renamed over `path`: beside it, as renames are atomic
/// only within one file system. A kill mid-write leaves it behind; the next write replaces it.
fn partial_path(path: &std::path::Path) -> std::path::PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".partial");
    path.with_file_name(name)
}

/// Writes `bytes` to `path` so that a kill or a power cut at any moment leaves either the old
/// file or the new one, whole: into the partial file beside it, flushed to the disk, renamed over
/// `path` (atomic on POSIX), and the folder flushed so the rename itself is on the disk.
fn write_atomically(path: &str, bytes: &[u8]) -> Result<(), String> {
    use std::io::Write;
    let target = std::path::Path::new(path);
    let partial = partial_path(target);
    let written = (|| {
        let mut file = std::fs::File::create(&partial)?;
        file.write_all(bytes)?;
        file.sync_all()?;
        drop(file);
        std::fs::rename(&partial, target)?;
        // Not every file system lets a folder be opened and flushed; the rename is done anyway.
        if let Ok(folder) = std::fs::File::open(folder_of(target)) {
            let _ = folder.sync_all();
        }
        Ok::<(), std::io::Error>(())
    })();
    written.map_err(|e| {
        let _ = std::fs::remove_file(&partial);
        format!("cannot write `{path}`: {e} (any earlier file there is unchanged)")
    })
}

/// When `lunar train` saves its training state during the run: every `every` units (chunks end
/// on the multiples, so the checkpoint lands there exactly) or, without `every`, at the first
/// chunk boundary a minute of wall time after the last one; and on SIGINT/SIGTERM.
struct Checkpoints {
    path: String,
    every: Option<u64>,
    next: u64,
    last: Instant,
}

/// Wall time between checkpoints when `--checkpoint-every` is not given.
const CHECKPOINT_SECONDS: u64 = 60;

impl Checkpoints {
    fn new(path: String, every: Option<u64>, done: u64) -> Self {
        let next = every.map_or(u64::MAX, |n| (done / n + 1) * n);
        Self { path, every, next, last: Instant::now() }
    }

    /// The next chunk's budget: up to the next multiple of `report_every` or of the checkpoint
    /// interval, whichever comes first. Counted from 0, not from where a resumed run started, so
    /// a resumed run reports (and evaluates) at the points the run left alone does.
    fn chunk(&self, done: u64, report_every: u64) -> u64 {
        let report = report_every.max(1);
        let next_report = (done / report + 1) * report;
        next_report.min(self.next).saturating_sub(done).max(1)
    }

    fn due(&self, done: u64) -> bool {
        match self.every {
            Some(_) => done >= self.next,
            None => self.last.elapsed().as_secs() >= CHECKPOINT_SECONDS,
        }
    }

    /// Saves what `--out` would hold now; returns the path.
    fn write(&mut self, agent: &dyn Agent) -> Result<&str, String> {
        let bytes = agent.save_state().map_err(|e| e.to_string())?;
        write_atomically(&self.path, &bytes)?;
        let done = agent.progress().done;
        if let Some(n) = self.every {
            self.next = (done / n + 1) * n;
        }
        self.last = Instant::now();
        Ok(&self.path)
    }
}

/// SIGINT and SIGTERM, noted for the training loop to save and stop at its next chunk boundary.
/// A second one of the same signal ends the process at once; the last checkpoint stays whole, as
/// every write goes through a partial file.
#[cfg(not(target_arch = "wasm32"))]
struct Interrupts {
    int: std::sync::Arc<std::sync::atomic::AtomicBool>,
    term: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

#[cfg(not(target_arch = "wasm32"))]
impl Interrupts {
    fn install() -> Result<Self, String> {
        use signal_hook::consts::{SIGINT, SIGTERM};
        use std::sync::Arc;
        let int = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let term = Arc::new(std::sync::atomic::AtomicBool::new(false));
        for (signal, flag, code) in [(SIGINT, &int, 130), (SIGTERM, &term, 143)] {
            // Registered first, so it sees the flag as the previous signal left it.
            signal_hook::flag::register_conditional_shutdown(signal, code, Arc::clone(flag))
                .and_then(|_| signal_hook::flag::register(signal, Arc::clone(flag)))
                .map_err(|e| format!("cannot watch for signal {signal}: {e}"))?;
        }
        Ok(Self { int, term })
    }

    /// The signal received, and the exit status that reports it.
    fn received(&self) -> Option<(&'static str, i32)> {
        use std::sync::atomic::Ordering;
        if self.int.load(Ordering::Relaxed) {
            Some(("SIGINT", 130))
        } else if self.term.load(Ordering::Relaxed) {
            Some(("SIGTERM", 143))
        } else {
            None
        }
    }
}

/// wasm32 builds the binary only for `wasm-pack test`: no signals there.
#[cfg(target_arch = "wasm32")]
struct Interrupts;

#[cfg(target_arch = "wasm32")]
impl Interrupts {
    fn install() -> Result<Self, String> {
        Ok(Self)
    }

    fn received(&self) -> Option<(&'static str, i32)> {
        None
    }
}

fn evaluate(mut args: Args) -> Result<(), String> {
    let weights = args.required("weights")?;
    let expected = args.take("agent")?;
    let episodes: usize = args.parsed("episodes")?.unwrap_or(100);
    let first_seed: u64 = args.parsed("first-seed")?.unwrap_or(session::DEFAULT_EVAL_FIRST_SEED);
    let sample = args.switch("sample")?;
    let reward_weights = args.take("reward-weights")?.as_deref().map(read_reward_weights).transpose()?;
    args.finish()?;

    let bytes = read_weights(&weights)?;
    let mut agent: Box<dyn Agent> = agents::load_agent(&bytes, None).map_err(|e| format!("`{weights}`: {e}"))?;
    if let Some(name) = expected
        && name != agent.name()
    {
        return Err(format!("`{weights}` holds a `{}` agent, not `{name}`", agent.name()));
    }
    let started = Instant::now();
    let seeds = eval::seeds(first_seed, episodes);
    let stats = match reward_weights {
        // The agent flies its own env with these weights (its file's weights otherwise).
        Some(reward_weights) if agent.goal_command().is_none() => {
            let config = env::Config { reward_weights, ..agent.env_config().clone() };
            eval::evaluate(&mut |obs: &env::Obs| agent.act(obs, !sample), &config, &seeds).map_err(|e| e.to_string())?
        }
        Some(_) => return Err("--reward-weights: a goal-conditioned agent is evaluated on its goals, not on a reshaped reward".into()),
        None => agent.evaluate(&seeds, !sample).map_err(|e| e.to_string())?,
    };
    print_stats(&format!("{} {}", agent.name(), if sample { "sampled" } else { "greedy" }), &stats);
    println!("({:.1}s)", started.elapsed().as_secs_f64());
    if let Some(goals) = agent.goal_command() {
        print_goal_stats(goals, first_seed, episodes)?;
    }
    Ok(())
}

fn export(mut args: Args) -> Result<(), String> {
    let weights = args.required("weights")?;
    let out = args.required("sb3")?;
    args.finish()?;
    let zip = sb3::export(&read_bytes(&weights)?).map_err(|e| format!("`{weights}`: {e}"))?;
    write_bytes(&out, &zip)?;
    println!("{weights} -> {out} ({} bytes; load it with PPO.load / DQN.load)", zip.len());
    Ok(())
}

fn forward(mut args: Args) -> Result<(), String> {
    #[derive(serde::Deserialize)]
    struct ObsFile {
        observations: Vec<env::Obs>,
    }
    let weights = args.required("weights")?;
    let obs_path = args.required("obs")?;
    args.finish()?;
    let obs: ObsFile = serde_json::from_slice(&read_bytes(&obs_path)?).map_err(|e| format!("`{obs_path}`: {e}"))?;
    let out = sb3::forward(&read_bytes(&weights)?, &obs.observations).map_err(|e| format!("`{weights}`: {e}"))?;
    let mut json = serde_json::json!({ out.kind: out.head, "actions": out.actions });
    if let Some(values) = out.values {
        json["values"] = values.into();
    }
    if let Some(log_std) = out.log_std {
        json["log_std"] = log_std.into();
    }
    println!("{json}");
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Imitation learning

/// Records demonstrations from the heuristic expert or from a trained agent's greedy policy.
fn demos_record(mut args: Args) -> Result<(), String> {
    let expert = args.required("expert")?;
    let out = args.required("out")?;
    let episodes: usize = args.parsed("episodes")?.unwrap_or(50);
    let first_seed: u64 = args.parsed("first-seed")?.unwrap_or(0);
    let continuous = args.switch("continuous")?;
    args.finish()?;
    let started = Instant::now();
    let demos = expert_demos(&expert, &eval::seeds(first_seed, episodes), continuous)?;
    write_bytes(&out, &demos.to_safetensors().map_err(|e| e.to_string())?)?;
    println!(
        "recorded {} episodes, {} steps, mean return {:.1}, in {:.1}s -> {out}",
        demos.len(),
        demos.n_steps(),
        demos.mean_return().unwrap_or(f32::NAN),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

/// Lists a demonstrations file's flights, and what BC, GAIL and DAgger would learn from.
fn demos_info(mut args: Args) -> Result<(), String> {
    let path = args.required("demos")?;
    args.finish()?;
    let demos = demos::Demonstrations::from_safetensors(&read_bytes(&path)?).map_err(|e| format!("`{path}`: {e}"))?;
    println!("{path}: {:?}, {} flights, {} steps", demos.action_space(), demos.len(), demos.n_steps());
    for (i, e) in demos.episodes().iter().enumerate() {
        let by = |a| e.steps_by(a);
        println!(
            "{i:>4}  {:<14} seed {:>8}  return {:>7.1}  {:>4} steps (expert {}, human {}, policy {})  take-overs {}  speed {}x  {}{}",
            e.source.to_string(),
            e.seed,
            e.ret(),
            e.len(),
            by(demos::Actor::Expert),
            by(demos::Actor::Human),
            by(demos::Actor::Policy),
            e.intervention_segments(),
            e.speed,
            e.outcome.map_or("unfinished".to_string(), |o| format!("{o:?}")),
            if e.included { "" } else { "  (excluded)" }
        );
    }
    println!("learnable (human + expert steps of included flights): {}", demos.learnable_steps());
    Ok(())
}

/// Flights of `expert` (`heuristic` or a checkpoint's greedy policy), one per seed, every step
/// marked as the expert's. `continuous` applies to the heuristic; a checkpoint brings its own env.
fn expert_demos(expert: &str, seeds: &[u64], continuous: bool) -> Result<demos::Demonstrations, String> {
    if expert == "heuristic" {
        return demos::record_heuristic(&env::Config { continuous, ..env::Config::default() }, seeds).map_err(|e| e.to_string());
    }
    let mut agent = agents::load_agent(&read_weights(expert)?, None).map_err(|e| format!("`{expert}`: {e}"))?;
    let config = agent.env_config().clone();
    let source = demos::Source::Agent(agent.name().to_string());
    let mut failure = None;
    let mut demos = demos::record(&config, seeds, source, |obs| {
        agent.act(obs, true).unwrap_or_else(|e| {
            failure.get_or_insert(e.to_string());
            env::Action::Discrete(0)
        })
    })
    .map_err(|e| e.to_string())?;
    if let Some(e) = failure {
        return Err(format!("the agent failed to act: {e}"));
    }
    // Recorded to be imitated: an `agent:*` source alone would mark its steps as a policy's.
    demos.set_actor(demos::Actor::Expert);
    Ok(demos)
}

/// One evaluated point of a DAgger or BC learning curve.
#[derive(Clone, Copy, serde::Serialize)]
struct CurvePoint {
    /// Steps labelled by the expert so far: the demonstrations' plus every state DAgger flew.
    labelled_steps: u64,
    mean: f32,
    landed_share: f32,
}

/// DAgger through a training session that evaluates greedily on `eval_episodes` seeds from
/// `first_seed` after the BC start and after every round; `report` sees each point as it is
/// measured, with its round.
fn dagger_curve(
    agent: &mut dyn Agent,
    first_seed: u64,
    eval_episodes: usize,
    report: &mut dyn FnMut(f32, &CurvePoint, &Stats),
) -> Result<Vec<CurvePoint>, String> {
    let config = SessionConfig { eval_every: round_length(agent), eval_episodes, eval_first_seed: first_seed, ..SessionConfig::for_agent(agent) };
    let clock = Instant::now();
    let mut session = Session::new(agent, config, Box::new(move || clock.elapsed().as_secs_f64()));
    let mut curve = Vec::new();
    session
        .run(agent, 1000, &mut |progress| {
            if let Some(point) = &progress.evaluation {
                let metric = |k: &str| progress.metrics.get(k).copied().unwrap_or(0.0);
                let stats = &point.stats;
                let point = CurvePoint { labelled_steps: metric("expert_labelled_steps") as u64, mean: stats.mean, landed_share: stats.landed_share };
                report(metric("round"), &point, stats);
                curve.push(point);
            }
        })
        .map_err(|e| e.to_string())?;
    Ok(curve)
}

/// `lunar train`'s options for an agent taught by an expert (`agents::registry::ExpertSetup`):
/// who labels, and what it starts from.
struct ExpertArgs {
    expert: Option<String>,
    expert_episodes: Option<usize>,
    iterations: Option<usize>,
}

impl ExpertArgs {
    fn take(args: &mut Args) -> Result<Self, String> {
        Ok(Self { expert: args.take("expert")?, expert_episodes: args.parsed("expert-episodes")?, iterations: args.parsed("iterations")? })
    }

    fn is_empty(&self) -> bool {
        self.expert.is_none() && self.expert_episodes.is_none() && self.iterations.is_none()
    }

    /// Agent `name` of `setup` (whose `demos`, if any, came from `--demos`), taught as `teaching`
    /// says: its expert's flights to start from unless demonstrations were given (the env's
    /// action kind follows theirs), and a checkpoint expert loaded.
    fn build(self, name: &str, teaching: agents::registry::ExpertSetup, setup: AgentSetup, demos_given: bool) -> Result<Box<dyn Agent>, String> {
        let expert = self.expert.unwrap_or_else(|| "heuristic".into());
        let policy_expert = expert != "heuristic";
        if demos_given && self.expert_episodes.is_some() {
            return Err("give --demos (recorded flights) or --expert-episodes (fresh expert flights), not both".into());
        }
        let mut config: serde_json::Value = serde_json::from_str(setup.config_json.as_deref().unwrap_or("{}")).map_err(|e| e.to_string())?;
        agents::registry::info(name).and_then(|a| a.set_expert(&mut config, self.iterations, policy_expert)).map_err(|e| e.to_string())?;
        let (demos, bytes) = match setup.demos {
            Some(bytes) => (demos::Demonstrations::from_safetensors(&bytes).map_err(|e| format!("--demos: {e}"))?, bytes),
            None => {
                let flights = self.expert_episodes.unwrap_or(teaching.start_flights);
                let demos = expert_demos(&expert, &eval::seeds(0, flights), setup.env.continuous)?;
                let bytes = demos.to_safetensors().map_err(|e| e.to_string())?;
                (demos, bytes)
            }
        };
        println!("starting from {} flights, {} learnable steps", demos.len(), demos.learnable_steps());
        let env_config = env::Config { continuous: demos.action_space().is_continuous(), ..setup.env };
        let setup = AgentSetup { config_json: Some(config.to_string()), env: env_config, demos: Some(bytes), ..setup };
        let mut agent = agents::build_agent(&setup).map_err(|e| e.to_string())?;
        if policy_expert {
            let bytes = read_weights(&expert)?;
            let taught = agent.corrections().ok_or_else(|| format!("`{name}` takes no expert checkpoint"))?;
            taught.set_expert_checkpoint(&bytes).map_err(|e| format!("`{expert}`: {e}"))?;
        }
        Ok(agent)
    }
}

/// The goal-reaching report of `lunar eval` for an agent that takes goals (GCSL): at rest on the
/// commanded goal, for the pad and for random flat spots (seeds from `first_seed`, the goals drawn
/// from each episode's seed).
fn print_goal_stats(goals: &dyn agents::GoalCommand, first_seed: u64, episodes: usize) -> Result<(), String> {
    for (choice, label) in [(GoalChoice::Pad, "pad"), (GoalChoice::Random, "random flat spots"), (GoalChoice::OffPad, "flat spots off the pad")] {
        let s = goals.evaluate_goals(choice, first_seed, episodes).map_err(|e| e.to_string())?;
        println!(
            "goal {label:<22} at rest on the goal (|x - goal| < {}) {:>5.1}% of {}  mean distance {:.3}  env return {:.1}",
            goals.goal_tolerance(),
            100.0 * s.success_rate,
            s.env.episodes,
            s.mean_distance,
            s.env.mean
        );
    }
    Ok(())
}

/// The DAgger-vs-BC benchmark (`lunar bench dagger`): DAgger with the heuristic as expert from
/// `expert-episodes` heuristic flights, evaluated after the BC start and each round; beside it BC
/// on 5, 10, 20, ... heuristic flights (all of them fitted, at least one DAgger round's updates)
/// until it has as many expert-labelled steps as DAgger's last round, and BC with its defaults on
/// the first 5. Both as mean greedy return on `eval-episodes` seeds from 1,000,000 on
/// (training flights use seeds below that), written as a table, JSON lines and an SVG figure.
fn bench_dagger(mut args: Args) -> Result<(), String> {
    let expert_episodes: usize = args.parsed("expert-episodes")?.unwrap_or(5);
    let iterations: usize = args.parsed("iterations")?.unwrap_or(10);
    let eval_episodes: usize = args.parsed("eval-episodes")?.unwrap_or(100);
    let seed: u64 = args.parsed("seed")?.unwrap_or(0);
    let svg = args.take("svg")?;
    let json = args.switch("json")?;
    args.finish()?;
    let started = Instant::now();
    let config = env::Config::default();
    let eval_seeds = eval::seeds(session::DEFAULT_EVAL_FIRST_SEED, eval_episodes);
    let mut heuristic = |obs: &env::Obs| Ok::<_, env::EnvError>(env::heuristic(obs, false));
    let expert = eval::evaluate(&mut heuristic, &config, &eval_seeds).map_err(|e| e.to_string())?;
    print_stats("expert (heuristic)", &expert);

    let demos = expert_demos("heuristic", &eval::seeds(0, expert_episodes), false)?;
    let dagger_config = agents::DaggerConfig { iterations, ..agents::DaggerConfig::default() };
    println!("dagger {}", serde_json::to_string(&dagger_config).unwrap_or_default());
    let updates_per_round = dagger_config.updates_per_iteration;
    let mut agent = agents::Dagger::new(dagger_config, config.clone(), &demos, seed).map_err(|e| e.to_string())?;
    let dagger = dagger_curve(&mut agent, session::DEFAULT_EVAL_FIRST_SEED, eval_episodes, &mut |round, point, stats| {
        print_stats(&format!("dagger round {round:>2}, {:>6} expert-labelled steps", point.labelled_steps), stats);
    })?;

    // BC fits every flight (no held-out episode) for at least as many updates as one DAgger round
    // and at least its default 100 epochs, so that at 5 flights it is trained as DAgger's BC start
    // is. BC's defaults (one of 5 flights held out for early stopping) are measured once beside.
    let every_flight = |n_steps: usize| {
        let batches = n_steps.div_ceil(agents::BcConfig::default().batch_size) as u64;
        let epochs = updates_per_round.div_ceil(batches.max(1)).max(100) as usize;
        agents::BcConfig { validation_fraction: 0.0, max_epochs: epochs, ..agents::BcConfig::default() }
    };
    let bc_on = |episodes: usize, every: bool, label: &str| -> Result<CurvePoint, String> {
        let demos = expert_demos("heuristic", &eval::seeds(0, episodes), false)?;
        let bc_config = if every { every_flight(demos.n_steps()) } else { agents::BcConfig::default() };
        let mut agent = agents::Bc::new(bc_config, config.clone(), &demos, seed).map_err(|e| e.to_string())?;
        agent.train_to_end().map_err(|e| e.to_string())?;
        let stats = agent.evaluate(&eval_seeds, true).map_err(|e| e.to_string())?;
        let point = CurvePoint { labelled_steps: demos.n_steps() as u64, mean: stats.mean, landed_share: stats.landed_share };
        print_stats(&format!("{label} on {episodes:>3} expert flights, {:>6} expert-labelled steps", point.labelled_steps), &stats);
        Ok(point)
    };
    let bc_defaults = bc_on(expert_episodes, false, "bc (defaults: 10% held out)")?;
    let mut bc = Vec::new();
    let last = dagger.last().map_or(0, |p| p.labelled_steps);
    let mut episodes = expert_episodes;
    loop {
        let point = bc_on(episodes, true, "bc (every flight)")?;
        bc.push(point);
        if point.labelled_steps >= last || episodes >= 640 {
            break;
        }
        episodes *= 2;
    }
    let bar = 0.95 * expert.mean;
    let reached = dagger.iter().position(|p| p.mean >= bar);
    println!(
        "expert mean {:.1}; 95% bar {bar:.1}; dagger {} (best {:.1}, last {:.1}); bc on {expert_episodes} flights {:.1} (defaults {:.1}); {:.1}s",
        expert.mean,
        reached.map_or("never reached it".to_string(), |r| format!("reached it at round {r}")),
        dagger.iter().map(|p| p.mean).fold(f32::NEG_INFINITY, f32::max),
        dagger.last().map_or(f32::NAN, |p| p.mean),
        bc[0].mean,
        bc_defaults.mean,
        started.elapsed().as_secs_f64()
    );
    if json {
        println!(
            "{}",
            serde_json::json!({"bench": "dagger", "expert_mean": expert.mean, "eval_episodes": eval_episodes, "seed": seed,
                "dagger": dagger, "bc": bc, "bc_defaults": bc_defaults, "reached_round": reached})
        );
    }
    if let Some(path) = svg {
        let title = format!(
            "lunar bench dagger --expert-episodes {expert_episodes} --iterations {iterations} --eval-episodes {eval_episodes} --seed {seed}"
        );
        write_bytes(&path, curve_svg(&title, expert.mean, &[("DAgger from 5 expert flights", "#1f77b4", &dagger), ("BC on more expert flights", "#d62728", &bc)]).as_bytes())?;
        println!("wrote {path}");
    }
    Ok(())
}

/// A line chart of mean return against expert-labelled steps (log scale), with the expert's mean
/// and the 95% bar as dashed lines: plain SVG, so the README shows it without any tool.
fn curve_svg(title: &str, expert_mean: f32, series: &[(&str, &str, &[CurvePoint])]) -> String {
    let (w, h, left, right, top, bottom) = (720.0f64, 420.0f64, 60.0f64, 20.0f64, 40.0f64, 50.0f64);
    let expert = f64::from(expert_mean);
    let (mut x_lo, mut x_hi, mut y_lo, mut y_hi) = (f64::INFINITY, 1.0f64, expert, expert);
    for p in series.iter().flat_map(|s| s.2.iter()) {
        x_lo = x_lo.min(p.labelled_steps.max(1) as f64);
        x_hi = x_hi.max(p.labelled_steps.max(1) as f64);
        y_lo = y_lo.min(f64::from(p.mean));
        y_hi = y_hi.max(f64::from(p.mean));
    }
    let (x_lo, x_hi) = (x_lo.min(x_hi).log10(), x_hi.log10().max(x_lo.min(x_hi).log10() + 0.1));
    let (y_lo, y_hi) = ((y_lo / 50.0).floor() * 50.0, (y_hi / 50.0).ceil() * 50.0 + 10.0);
    let px = |steps: f64| left + (steps.max(1.0).log10() - x_lo) / (x_hi - x_lo) * (w - left - right);
    let py = |ret: f64| top + (y_hi - ret) / (y_hi - y_lo) * (h - top - bottom);
    let mut svg = format!(
        r##"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="12">
<rect width="100%" height="100%" fill="white"/>
<text x="{left}" y="20">{title}</text>
"##
    );
    let mut y = y_lo;
    while y <= y_hi {
        let (yy, tx) = (py(y), left - 6.0);
        svg.push_str(&format!(
            r##"<line x1="{left}" x2="{:.1}" y1="{yy:.1}" y2="{yy:.1}" stroke="#eee"/><text x="{tx:.1}" y="{:.1}" text-anchor="end">{y}</text>
"##,
            w - right,
            yy + 4.0
        ));
        y += 50.0;
    }
    for decade in (x_lo.floor() as i32)..=(x_hi.ceil() as i32) {
        for m in [1.0, 2.0, 5.0] {
            let steps = m * 10f64.powi(decade);
            if steps.log10() >= x_lo - 1e-9 && steps.log10() <= x_hi + 1e-9 {
                let (x, ty) = (px(steps), h - bottom + 16.0);
                svg.push_str(&format!(r##"<text x="{x:.1}" y="{ty:.1}" text-anchor="middle">{steps}</text>
"##));
            }
        }
    }
    let (cx, cy, ly) = ((left + w - right) / 2.0, (top + h - bottom) / 2.0, h - 12.0);
    svg.push_str(&format!(
        r##"<text x="{cx:.1}" y="{ly:.1}" text-anchor="middle">expert-labelled steps (log scale)</text>
<text transform="translate(14 {cy:.1}) rotate(-90)" text-anchor="middle">mean greedy return</text>
"##
    ));
    for (value, label) in [(expert, "expert"), (0.95 * expert, "95% of expert")] {
        let (yy, tx) = (py(value), w - right - 4.0);
        svg.push_str(&format!(
            r##"<line x1="{left}" x2="{:.1}" y1="{yy:.1}" y2="{yy:.1}" stroke="#888" stroke-dasharray="5 4"/><text x="{tx:.1}" y="{:.1}" text-anchor="end" fill="#666">{label} {value:.1}</text>
"##,
            w - right,
            yy - 4.0
        ));
    }
    for (i, (name, colour, points)) in series.iter().enumerate() {
        let xy: Vec<(f64, f64)> = points.iter().map(|p| (px(p.labelled_steps as f64), py(f64::from(p.mean)))).collect();
        let path: Vec<String> = xy.iter().map(|(x, y)| format!("{x:.1},{y:.1}")).collect();
        svg.push_str(&format!(
            r##"<polyline fill="none" stroke="{colour}" stroke-width="2" points="{}"/>
"##,
            path.join(" ")
        ));
        for (x, y) in &xy {
            svg.push_str(&format!(r##"<circle cx="{x:.1}" cy="{y:.1}" r="3" fill="{colour}"/>
"##));
        }
        let (x1, x2, tx, ly) = (left + 12.0, left + 36.0, left + 42.0, top + 16.0 + 18.0 * i as f64);
        svg.push_str(&format!(
            r##"<line x1="{x1:.1}" x2="{x2:.1}" y1="{ly:.1}" y2="{ly:.1}" stroke="{colour}" stroke-width="2"/><text x="{tx:.1}" y="{:.1}">{name}</text>
"##,
            ly + 4.0
        ));
    }
    svg.push_str("</svg>\n");
    svg
}

/// The middle value (the upper one of an even count), as every benchmark here reports.
fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(f64::total_cmp);
    xs[xs.len() / 2]
}

/// Env throughput with uniform random actions on one thread: the median over repeats, as JSON
/// lines for `./build.sh bench` (which sets them beside the wasm and Gymnasium figures).
fn bench_env(mut args: Args) -> Result<(), String> {
    let steps: u64 = args.parsed("steps")?.unwrap_or(200_000);
    let repeats: u64 = args.parsed("repeats")?.unwrap_or(5);
    let json = args.switch("json")?;
    args.finish()?;
    for continuous in [false, true] {
        let config = env::Config { continuous, ..env::Config::default() };
        let mut runs = Vec::new();
        for seed in 0..repeats.max(1) {
            let started = Instant::now();
            let run = env::random_run(&config, steps, seed).map_err(|e| e.to_string())?;
            runs.push(steps as f64 / started.elapsed().as_secs_f64());
            if run.non_finite > 0 {
                return Err(format!("{} non-finite observations in a random run (seed {seed})", run.non_finite));
            }
        }
        let median = median(runs.clone());
        let mode = if continuous { "continuous" } else { "discrete" };
        if json {
            println!("{}", serde_json::json!({"engine": "lunar-native", "mode": mode, "median_steps_per_s": median, "runs": runs}));
        } else {
            println!("{mode}: {median:.0} env steps/s (median of {repeats} runs of {steps} random steps)");
        }
    }
    Ok(())
}

/// Where a DQN env step's time goes, per preset: a run past its learning start (buffer of 2,000
/// random transitions, epsilon at its final value) trains `steps` env steps, timed whole; then
/// its parts are timed alone, each per env step (a gradient step times the gradient steps per env
/// step, a greedy action times 1 - epsilon). "other" is the rest: the env step, the epsilon draw,
/// storing the transition, the target network's sync. CPU time, medians over repeats, one thread.
fn bench_dqn(mut args: Args) -> Result<(), String> {
    let agent: String = args.take("agent")?.unwrap_or_else(|| "ddqn".into());
    let presets: String = args.take("preset")?.unwrap_or_else(|| "rl-zoo,fast".into());
    let steps: u64 = args.parsed("steps")?.unwrap_or(1000);
    let repeats: usize = args.parsed("repeats")?.unwrap_or(5);
    let json = args.switch("json")?;
    args.finish()?;
    let info = agents::registry::info(&agent).map_err(|e| e.to_string())?;
    if info.kind != agents::AgentKind::Dqn {
        return Err(format!("`{agent}` is not a DQN (dqn or ddqn)"));
    }
    // CPU microseconds per call (the machine may be shared; the run is on one thread), or wall
    // time where the OS does not tell the CPU time. The OS counts CPU time in scheduler ticks, so
    // the calls are repeated, doubling, until they take at least 0.2 s.
    let time_per = |n: u64, f: &mut dyn FnMut() -> Result<(), agents::AgentError>| -> Result<f64, String> {
        let mut n = n;
        loop {
            let t = Clock::start();
            for _ in 0..n {
                f().map_err(|e| e.to_string())?;
            }
            let (wall, cpu) = t.elapsed();
            let seconds = if cpu.is_nan() { wall } else { cpu };
            if seconds >= 0.2 || n >= 1 << 20 {
                return Ok(1e6 * seconds / n as f64);
            }
            n *= 2;
        }
    };
    for preset in presets.split(',') {
        let mut config = info.preset(preset).map_err(|e| e.to_string())?;
        config["learning_starts"] = 2_000.into();
        config["total_steps"] = 1_000_000_000u64.into();
        config["exploration_fraction"] = 1e-6.into();
        let config = agents::registry::parse(agents::DqnConfig::default(), &config.to_string()).map_err(|e| e.to_string())?;
        let epsilon = config.exploration_final_eps;
        let grads_per_step = if config.gradient_steps < 0 { 1.0 } else { config.gradient_steps as f64 / config.train_freq as f64 };
        let mut dqn = agents::Dqn::new(config, env::Config::default(), 0).map_err(|e| e.to_string())?;
        dqn.train_for(2_000).map_err(|e| e.to_string())?;
        let obs = dqn.buffer().get(0).expect("a filled buffer").0;
        let mut rows: BTreeMap<&str, Vec<f64>> = BTreeMap::new();
        for _ in 0..repeats.max(1) {
            let train = time_per(1, &mut || dqn.train_for(steps).map(drop))? / steps as f64;
            let grad = time_per(20, &mut || dqn.gradient_step().map(drop))?;
            let sample = time_per(20, &mut || Ok(drop(dqn.sample_batch())))?;
            let (batch, _) = dqn.sample_batch();
            let targets = time_per(20, &mut || dqn.td_targets(&batch).map(drop))?;
            let act = time_per(100, &mut || dqn.act(&obs, true).map(drop))?;
            let parts = [
                ("train", train),
                ("gradient_step", grad * grads_per_step),
                ("sampling", sample * grads_per_step),
                ("td_targets", targets * grads_per_step),
                ("update", (grad - sample - targets) * grads_per_step),
                ("acting", act * (1.0 - epsilon)),
                ("other", train - grad * grads_per_step - act * (1.0 - epsilon)),
            ];
            for (name, us) in parts {
                rows.entry(name).or_default().push(us);
            }
        }
        let medians: BTreeMap<&str, f64> = rows.iter().map(|(k, v)| (*k, median(v.clone()))).collect();
        if json {
            println!("{}", serde_json::json!({"bench": "dqn", "engine": "native", "agent": agent, "preset": preset, "us_per_env_step": medians}));
        } else {
            println!("{agent} {preset}: {:.0} us of CPU per env step (median of {repeats} runs of {steps} steps)", medians["train"]);
            for name in ["gradient_step", "sampling", "td_targets", "update", "acting", "other"] {
                println!("  {name:<14} {:>8.1} us per env step", medians[name]);
            }
        }
    }
    Ok(())
}

/// Times one update of each learner, on one thread: PPO's minibatch step at the zoo sizes (full
/// rollouts of 16 envs x 1024 steps, 4 epochs of batch-64 minibatches, 64x64 actor and critic) and
/// DQN's gradient step at batch 64 with a 64x64 net and at the zoo's batch 128 with 256x256.
/// Medians over repeats, as text or as JSON lines for `./build.sh bench`.
fn update_time(mut args: Args) -> Result<(), String> {
    let rollouts: u32 = args.parsed("rollouts")?.unwrap_or(3);
    let dqn_steps: u32 = args.parsed("dqn-steps")?.unwrap_or(300);
    let json = args.switch("json")?;
    args.finish()?;
    // runs: (wall, cpu) microseconds per update of each repeat.
    let report = |name: &str, what: &str, runs: &[(f64, f64)]| {
        let wall = median(runs.iter().map(|r| r.0).collect());
        let cpu = median(runs.iter().map(|r| r.1).collect());
        if json {
            println!("{}", serde_json::json!({"update": name, "engine": "native", "median_us": wall, "median_cpu_us": cpu, "runs_us": runs}));
        } else {
            println!("{name:<24} {wall:>8.0} us wall {cpu:>8.0} us cpu  ({what}; median of {})", runs.len());
        }
    };

    let mut ppo = agents::Ppo::new(agents::PpoConfig::default(), env::Config::default(), 0).map_err(|e| e.to_string())?;
    let (mut per_minibatch, mut collect_secs, mut update_secs) = (Vec::new(), 0.0f64, 0.0f64);
    for _ in 0..rollouts.max(1) {
        let t = Instant::now();
        ppo.collect(u64::MAX).map_err(|e| e.to_string())?;
        collect_secs += t.elapsed().as_secs_f64();
        // The rewards' values do not change the amount of work.
        let rewards = vec![0.0f32; ppo.rollout().len()];
        let t = Clock::start();
        let stats = ppo.update(&rewards).map_err(|e| e.to_string())?;
        let (wall, cpu) = t.elapsed();
        update_secs += wall;
        let n = stats.minibatches as f64;
        per_minibatch.push((1e6 * wall / n, 1e6 * cpu / n));
    }
    report("ppo-minibatch-64x64", "batch 64, actor + critic forward, backward, Adam", &per_minibatch);
    if !json {
        let steps = rollouts.max(1) as f64 * 16.0 * 1024.0;
        println!(
            "  rollout collection: {:.1} us per env step (policy + value forward for 16 envs, env step); update share {:.0}%",
            1e6 * collect_secs / steps,
            100.0 * update_secs / (update_secs + collect_secs)
        );
    }

    let dqn_cases: [(&str, &str, agents::DqnConfig); 3] = [
        ("ddqn-step-64x64", "batch 64, Double DQN", agents::dqn::update_bench_config()),
        ("dqn-step-256x256-zoo", "batch 128, zoo DQN", agents::DqnConfig::default()),
        ("ddqn-step-256x256-zoo", "batch 128, zoo sizes, Double DQN", agents::DqnConfig { double_q: true, ..Default::default() }),
    ];
    for (name, what, config) in dqn_cases {
        let mut dqn = agents::dqn::update_bench_agent(config).map_err(|e| e.to_string())?;
        let mut runs = Vec::new();
        for _ in 0..5 {
            let t = Clock::start();
            for _ in 0..dqn_steps.max(1) {
                dqn.gradient_step().map_err(|e| e.to_string())?;
            }
            let (wall, cpu) = t.elapsed();
            let n = dqn_steps.max(1) as f64;
            runs.push((1e6 * wall / n, 1e6 * cpu / n));
        }
        report(name, what, &runs);
    }
    Ok(())
}

/// Trains, evaluates and writes the pretrained files and their README (`lunar_lab::pretrain`).
#[cfg(not(target_arch = "wasm32"))]
fn pretrain(mut args: Args) -> Result<(), String> {
    use lunar_lab::pretrain;
    let only = args.take("only")?;
    let out_dir = args.take("out-dir")?.unwrap_or_else(|| "pretrained".into());
    let readme_only = args.switch("readme-only")?;
    let check = args.switch("check")?;
    let commit = args.take("commit")?;
    args.finish()?;
    if readme_only {
        return pretrain::write_readme(out_dir.as_ref(), &mut |line| println!("{line}")).map_err(|e| e.to_string());
    }
    let plans = pretrain::Options::select(only.as_deref()).map_err(|e| e.to_string())?;
    let mut command = String::from("lunar pretrain");
    if let Some(list) = &only {
        command.push_str(&format!(" --only {list}"));
    }
    let options = pretrain::Options { only: plans, out_dir: out_dir.clone().into(), command, commit };
    let started = Instant::now();
    if check {
        let checks = pretrain::check(&options, out_dir.as_ref(), &mut |line| println!("{line}"));
        println!("check finished in {:.1}s:", started.elapsed().as_secs_f64());
        for c in &checks {
            println!("  {:<16} {:<28} {:>7.1}s", c.file, if c.difference.is_none() { "reproduced bit for bit" } else { "DIFFERS" }, c.seconds);
        }
        let differing: Vec<&str> = checks.iter().filter(|c| c.difference.is_some()).map(|c| c.file).collect();
        return if differing.is_empty() { Ok(()) } else { Err(format!("not reproduced: {}", differing.join(", "))) };
    }
    pretrain::run(&options, &mut |line| println!("{line}")).map_err(|e| e.to_string())?;
    println!("pretrain finished in {:.1}s", started.elapsed().as_secs_f64());
    Ok(())
}

/// The library's training driver is native only; this stub lets `wasm-pack test` build the binary.
#[cfg(target_arch = "wasm32")]
fn pretrain(_: Args) -> Result<(), String> {
    Err("pretrain needs a native build (a clock and a filesystem)".into())
}

/// Long-run checks: `steps` random-action env steps spread over the four env variants (discrete
/// and continuous, with and without wind), every observation checked finite and against the
/// observation space; then a DQN run of several times its replay capacity, with the buffer's
/// length and the process's resident memory sampled along the way. Fails on a non-finite value,
/// a buffer past its capacity, or memory that keeps growing once the buffer is full.
fn soak(mut args: Args) -> Result<(), String> {
    let steps: u64 = args.parsed("steps")?.unwrap_or(10_000_000);
    let seed: u64 = args.parsed("seed")?.unwrap_or(0);
    let dqn_steps: u64 = args.parsed("dqn-steps")?.unwrap_or(50_000);
    let buffer: usize = args.parsed("buffer")?.unwrap_or(5_000);
    args.finish()?;

    let variants = [(false, false), (true, false), (false, true), (true, true)];
    let mut total = env::RandomRun::default();
    for (i, (continuous, enable_wind)) in variants.into_iter().enumerate() {
        let config = env::Config { continuous, enable_wind, ..env::Config::default() };
        let share = steps / 4 + u64::from((i as u64) < steps % 4);
        let started = Instant::now();
        let run = env::random_run(&config, share, seed.wrapping_add(i as u64 * 1_000_003)).map_err(|e| e.to_string())?;
        println!(
            "{} {}: {} steps, {} episodes, {} non-finite, {} outside the observation space (by component {:?}) in {:.1}s",
            if continuous { "continuous" } else { "discrete" },
            if enable_wind { "wind" } else { "no wind" },
            run.steps,
            run.episodes,
            run.non_finite,
            run.outside_bounds,
            run.outside_by_component,
            started.elapsed().as_secs_f64()
        );
        println!("    min {:?}\n    max {:?}", run.min, run.max);
        total.steps += run.steps;
        total.episodes += run.episodes;
        total.non_finite += run.non_finite;
        total.outside_bounds += run.outside_bounds;
        for c in 0..env::OBS_DIM {
            total.outside_by_component[c] += run.outside_by_component[c];
            total.min[c] = total.min[c].min(run.min[c]);
            total.max[c] = total.max[c].max(run.max[c]);
        }
    }
    println!(
        "all: {} steps, {} episodes, {} non-finite, {} outside the observation space ({:.4}%), by component {:?}",
        total.steps,
        total.episodes,
        total.non_finite,
        total.outside_bounds,
        100.0 * total.outside_bounds as f64 / total.steps.max(1) as f64,
        total.outside_by_component
    );
    if total.non_finite > 0 {
        return Err(format!("{} steps gave a non-finite observation or reward", total.non_finite));
    }
    if dqn_steps > 0 {
        soak_dqn_memory(dqn_steps, buffer, seed)?;
    }
    Ok(())
}

/// Resident set size of this process in KiB (Linux; `None` elsewhere).
fn resident_kib() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

fn soak_dqn_memory(steps: u64, buffer: usize, seed: u64) -> Result<(), String> {
    let config = agents::DqnConfig {
        total_steps: steps,
        buffer_size: buffer,
        batch_size: 64,
        hidden: vec![64, 64],
        ..agents::DqnConfig::default()
    };
    let mut dqn = agents::Dqn::new(config, env::Config::default(), seed).map_err(|e| e.to_string())?;
    let chunk = (steps / 20).max(1);
    let started = Instant::now();
    let mut full_at: Option<(u64, u64)> = None;
    let mut peak_after_full = 0u64;
    let mut done = 0;
    println!("DQN memory: {steps} env steps, replay capacity {buffer} ({:.1}x the capacity)", steps as f64 / buffer as f64);
    while done < steps {
        let progress = dqn.train_for(chunk).map_err(|e| e.to_string())?;
        done = progress.env_steps;
        let len = dqn.buffer().len();
        let rss = resident_kib().unwrap_or(0);
        println!("    {done:>9} steps  buffer {len:>7}/{}  rss {:>7} KiB", dqn.buffer().capacity(), rss);
        if len > dqn.buffer().capacity() {
            return Err(format!("the replay buffer holds {len} transitions, past its capacity {buffer}"));
        }
        if len == buffer {
            if full_at.is_none() {
                full_at = Some((done, rss));
            }
            peak_after_full = peak_after_full.max(rss);
        }
        if progress.finished {
            break;
        }
    }
    let Some((full_step, rss_full)) = full_at else {
        return Err(format!("the buffer never filled ({} of {buffer}): run more steps than the capacity", dqn.buffer().len()));
    };
    let growth = peak_after_full.saturating_sub(rss_full);
    println!(
        "DQN memory: buffer full at step {full_step} with rss {rss_full} KiB; peak after that {peak_after_full} KiB (+{growth} KiB) over {:.1}s",
        started.elapsed().as_secs_f64()
    );
    // Allocator slack and candle's scratch buffers move by a few MiB; a leak of one transition or
    // one tensor per step would grow by tens of MiB over these runs.
    if growth > 16 * 1024 {
        return Err(format!("resident memory grew by {growth} KiB after the replay buffer filled"));
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------

/// `lunar tune`: a hyperparameter study (`lunar_lab::study`) with its trials on `--threads` std
/// threads. `--out-dir` holds `study.json`, rewritten (through a temporary file and a rename)
/// after every trial event, so an interrupted study resumes from it: complete, pruned and failed
/// trials are kept and running ones run again from scratch. `best.json` is the best trial's
/// hyperparameters, a `--config` file for `lunar train`, rewritten whenever the best changes;
/// `--write-top K` adds `top-1.json` .. `top-K.json` at the end.
fn tune(mut args: Args) -> Result<(), String> {
    use lunar_lab::study::{self, Study};
    use lunar_lab::tune::{Pruner, Sampler, TrialState};
    use std::sync::Mutex;

    let agent = args.required("agent")?;
    let space_path = args.take("space")?;
    let space_text = space_path.as_deref().map(|path| read_text_capped(path, study::MAX_FILE_BYTES)).transpose()?;
    let space_error = |e: study::StudyError| match &space_path {
        Some(path) => format!("`{path}`: {e}"),
        None => e.to_string(),
    };
    if args.switch("print-space")? {
        args.finish()?;
        let info = agents::registry::info(&agent).map_err(|e| e.to_string())?;
        let (space, fixed) = study::resolve_space(info, space_text.as_deref()).map_err(space_error)?;
        println!("{}", serde_json::json!({"agent": agent, "budget": info.budget, "space": space, "fixed": fixed, "defaults": (info.defaults)()}));
        return Ok(());
    }
    let trials: usize = args.parsed("trials")?.unwrap_or(40);
    let steps: u64 = args.parsed("steps")?.ok_or("--steps is required")?;
    let eval_every: u64 = args.parsed("eval-every")?.ok_or("--eval-every is required")?;
    let eval_episodes: usize = args.parsed("eval-episodes")?.unwrap_or(10);
    let sampler = match args.take("sampler")?.as_deref().unwrap_or("tpe") {
        "tpe" => Sampler::tpe(),
        "random" => Sampler::Random,
        other => return Err(format!("--sampler `{other}`: expected tpe or random")),
    };
    let pruner = match args.take("pruner")?.as_deref().unwrap_or("median") {
        "median" => Pruner::median(),
        "asha" => Pruner::asha(eval_every),
        "none" => Pruner::None,
        other => return Err(format!("--pruner `{other}`: expected median, asha or none")),
    };
    let threads: usize = args.parsed("threads")?.unwrap_or(1);
    let seed: u64 = args.parsed("seed")?.unwrap_or(0);
    let seeds_per_trial: usize = args.parsed("seeds-per-trial")?.unwrap_or(1);
    let last_k: usize = args.parsed("last-k")?.unwrap_or(lunar_lab::tune::DEFAULT_LAST_K);
    let enqueue_defaults = args.switch("enqueue-defaults")?;
    let enqueue_path = args.take("enqueue")?;
    let write_top: usize = args.parsed("write-top")?.unwrap_or(1);
    // As Optuna's `optimize(timeout=...)`: no trial starts after it, the running ones finish.
    let timeout: Option<f64> = args.parsed("timeout")?;
    if timeout.is_some_and(|t| !(t >= 0.0 && t.is_finite())) {
        return Err("--timeout must be a number of seconds, 0 or more".into());
    }
    let demos = args.take("demos")?.map(|path| read_bytes(&path)).transpose()?;
    let out_dir = args.required("out-dir")?;
    args.finish()?;
    if threads == 0 {
        return Err("--threads must be at least 1".into());
    }
    if write_top == 0 || write_top > study::MAX_TRIALS {
        return Err(format!("--write-top must be between 1 and {}", study::MAX_TRIALS));
    }
    let settings = study::Settings { agent: agent.clone(), steps, eval_every, eval_episodes, last_k, seed, sampler, pruner, seeds_per_trial };
    // The enqueued trials as this command asks for them, checked against the space before any
    // file is touched: a new study takes them, a resumed one must have been given the same.
    let mut asked = Study::new(settings.clone(), space_text.as_deref()).map_err(space_error)?;
    if enqueue_defaults {
        asked.enqueue(&serde_json::json!({})).map_err(|e| format!("--enqueue-defaults: {e}"))?;
    }
    if let Some(path) = &enqueue_path {
        let text = read_text_capped(path, study::MAX_FILE_BYTES)?;
        let value: serde_json::Value = serde_json::from_str(&text).map_err(|e| format!("`{path}` is not JSON: {e}"))?;
        let entries = match value {
            serde_json::Value::Array(entries) => entries,
            one => vec![one],
        };
        for (i, entry) in entries.iter().enumerate() {
            asked.enqueue(entry).map_err(|e| format!("`{path}`, trial {i}: {e}"))?;
        }
    }

    let dir = std::path::Path::new(&out_dir);
    let study_path = dir.join("study.json");
    let shown = study_path.display().to_string();
    let study = if study_path.exists() {
        let text = read_text_capped(&shown, study::MAX_FILE_BYTES).map_err(|e| format!("{e} (the file is left as it is)"))?;
        let study = Study::from_json(&text, &agent).map_err(|e| format!("`{shown}`: {e} (the file is left as it is)"))?;
        study.check_same(&settings, space_text.as_deref()).map_err(|e| format!("`{shown}`: {e} (the file is left as it is)"))?;
        if study.enqueued != asked.enqueued {
            return Err(format!(
                "`{shown}`: the study was run with {} enqueued trials, this command gives {} others; resume it with its own --enqueue options (the file is left as it is)",
                study.enqueued.len(),
                asked.enqueued.len()
            ));
        }
        let (complete, pruned, failed, running) = study.counts();
        println!("resuming `{shown}`: {complete} complete, {pruned} pruned, {failed} failed, {running} interrupted (run again from scratch)");
        study
    } else {
        asked
    };
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create `{out_dir}`: {e}"))?;
    let save = |study: &Study| write_atomically(&shown, study.to_json().as_bytes());
    // A trial's hyperparameters as a `--config` file for `lunar train`.
    let save_config = |study: &Study, trial: &lunar_lab::tune::Trial, path: &str| -> Result<(), String> {
        let config = study.config_of(&trial.params).map_err(|e| e.to_string())?;
        write_atomically(path, serde_json::to_string_pretty(&config).expect("JSON").as_bytes())
    };
    let best_path = dir.join("best.json").display().to_string();
    // Rewritten whenever the best changes, so a study stopped by a kill still leaves its best.
    let save_best = |study: &Study| study.best().map_or(Ok(()), |best| save_config(study, best, &best_path));
    save(&study)?;
    let settings = study.settings.clone();
    println!(
        "tuning {agent}: {trials} trials of {steps} steps, evaluated every {eval_every} on {eval_episodes} episodes, {} sampler, {} pruner, {threads} threads",
        settings.sampler.name(),
        settings.pruner.name()
    );
    for d in &study.space {
        println!("  {} {}", d.name, serde_json::to_string(&d.dist).unwrap_or_default());
    }
    let started = Instant::now();
    let shared = Mutex::new(study);
    let failure: Mutex<Option<String>> = Mutex::new(None);
    let lock = || shared.lock().unwrap_or_else(|e| e.into_inner());
    let worker = || -> Result<(), String> {
        loop {
            if failure.lock().map(|f| f.is_some()).unwrap_or(true) {
                return Ok(());
            }
            if timeout.is_some_and(|t| started.elapsed().as_secs_f64() >= t) {
                return Ok(());
            }
            let ask = {
                let mut st = lock();
                let Some(ask) = st.ask(trials).map_err(|e| e.to_string())? else { return Ok(()) };
                save(&st)?;
                ask
            };
            let trial_started = Instant::now();
            let mut write_error = None;
            let mut report = |step: u64, value: f64| {
                let mut st = lock();
                let prune = st.report(ask.number, step, value);
                if let Err(e) = save(&st) {
                    write_error = Some(e);
                    return true;
                }
                prune
            };
            let result = study::run_trial(&settings, &ask.config, ask.seed, demos.clone(), Box::new(move || trial_started.elapsed().as_secs_f64()), &mut report);
            if let Some(e) = write_error {
                return Err(e);
            }
            let mut st = lock();
            st.finish(ask.number, result);
            save(&st)?;
            if st.best().is_some_and(|b| b.number == ask.number) {
                save_best(&st)?;
            }
            let t = &st.trials[ask.number];
            let outcome = match t.state {
                TrialState::Complete => format!("complete  value {:>7.1}", t.value.unwrap_or(f64::NAN)),
                TrialState::Pruned => format!(
                    "pruned at {} steps ({:.1})",
                    t.intermediate.last().map(|p| p.step).unwrap_or(0),
                    t.intermediate.last().map(|p| p.value).unwrap_or(f64::NAN)
                ),
                _ => format!("failed: {}", t.error.as_deref().unwrap_or("?")),
            };
            let best = st.best().map(|b| format!("best {:.1} (trial {})", b.value.unwrap_or(f64::NAN), b.number)).unwrap_or_else(|| "no best yet".into());
            let params: Vec<String> = t.params.iter().map(|(k, v)| format!("{k}={v}")).collect();
            println!(
                "trial {:>3}/{trials} {outcome}  {:.0}s  {best}  [{}]  ({:.0}s elapsed)",
                t.number,
                trial_started.elapsed().as_secs_f64(),
                params.join(" "),
                started.elapsed().as_secs_f64()
            );
        }
    };
    std::thread::scope(|s| {
        for _ in 0..threads.min(trials.max(1)) {
            s.spawn(|| {
                if let Err(e) = worker() {
                    let mut f = failure.lock().unwrap_or_else(|e| e.into_inner());
                    f.get_or_insert(e);
                }
            });
        }
    });
    if let Some(e) = failure.into_inner().unwrap_or_else(|e| e.into_inner()) {
        return Err(e);
    }
    let study = shared.into_inner().unwrap_or_else(|e| e.into_inner());
    let (complete, pruned, failed, running) = study.counts();
    println!("study `{shown}`: {complete} complete, {pruned} pruned, {failed} failed, {running} running ({:.0}s)", started.elapsed().as_secs_f64());
    print_importance(&study.importance(), complete);
    match study.best() {
        Some(best) => {
            save_best(&study)?;
            println!(
                "best: trial {} with value {:.1} -> {best_path}\n  train it: lunar train --agent {agent} --config {best_path} --eval-every {eval_every} --out {agent}.safetensors",
                best.number,
                best.value.unwrap_or(f64::NAN)
            );
        }
        None => println!("no trial completed: no best.json"),
    }
    if write_top > 1 {
        for (rank, t) in study.ranked().into_iter().take(write_top).enumerate() {
            let path = dir.join(format!("top-{}.json", rank + 1)).display().to_string();
            save_config(&study, t, &path)?;
            println!("top {}: trial {} with value {:.1} -> {path}", rank + 1, t.number, t.value.unwrap_or(f64::NAN));
        }
    }
    Ok(())
}
