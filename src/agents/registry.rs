//! The one table of agents: what the CLI's `--agent`, the page's menu and form, the wasm facade and
//! `lunar pretrain` know about each agent, in menu order.
//!
//! An entry holds the agent's name, label and one-line description, whether it learns from
//! demonstrations, its hyperparameters (one line of doc, a type and bounds each; nested configs
//! such as GAIL's `ppo` appear under dotted names) and three functions over its config type:
//! the defaults, their validation, and the constructor. Adding an agent is one entry here.
//!
//! The decisions a front end would otherwise make by the agent's name are the entry's too: the
//! [`Score`] that picks its best evaluation, the length of its rounds (where a run evaluates when
//! not told otherwise), whether it learns from corrections, and how its expert is set up
//! ([`ExpertSetup`]).
//!
//! The hyperparameters are declared with their agent (`super::hyperparams::hyperparameters!`):
//! the table, the defaults and the bound checks come from that one declaration, so forms show
//! (as input hints) the bounds validation applies.
//!
//! A tunable hyperparameter also carries its default search range ([`SearchRange`]), what
//! `lunar tune` and the page search when the user does not narrow, widen or fix it
//! (`crate::study`); `tests/tune.rs` checks every range lies within the bounds.

use serde::Serialize;

use super::dagger::ExpertKind;
use crate::eval::Stats;
pub use super::hyperparams::{Hyperparameters, Param, ParamType, SearchRange, set_path};
use super::{
    Agent, AgentError, AgentKind, AgentSetup, Bc, BcConfig, Dagger, DaggerConfig, Dqn, DqnConfig, Gail, GailConfig, Gcsl, GcslConfig,
    Ppo, PpoConfig, config_from_json,
};

/// A named set of hyperparameters over an agent's defaults: what `lunar train --preset` (and the
/// page's form) starts from before the user's own changes.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Preset {
    pub name: &'static str,
    /// What it is for and how it differs from the defaults.
    pub about: &'static str,
    /// JSON over the defaults.
    #[serde(skip)]
    pub config: &'static str,
    /// The page's form starts from this preset (at most one per agent); the CLI and the
    /// registry's defaults stay the agent's own, so runs compare with Stable-Baselines3's.
    pub page_default: bool,
}

/// DQN's and Double DQN's presets (docs/dqn.md has the figures behind them).
pub const DQN_PRESETS: &[Preset] = &[
    Preset {
        name: "rl-zoo",
        about: "rl-baselines3-zoo's tuned LunarLander settings (the defaults): 256x256 network, batch 128, one gradient step per env step",
        config: "{}",
        page_default: false,
    },
    Preset {
        name: "fast",
        about: "for learning while you watch, the page's default: 64x64 network, batch 64, one gradient step every 2 env steps \
                (about 20x less CPU per env step than rl-zoo's), 3-step returns and prioritized replay to learn more from each step; \
                over 5 seeds of 300k env steps, all 5 reached a greedy mean of 200, after a median 150k env steps and 13 s of training CPU \
                (the learning benchmark in the README; docs/dqn.md)",
        config: r#"{"hidden": [64, 64], "batch_size": 64, "train_freq": 2, "gradient_steps": 1, "n_step": 3, "prioritized": true,
                    "learning_starts": 1000, "total_steps": 300000}"#,
        page_default: true,
    },
];

/// PPO's presets (docs/tuning.md has the study behind `fast`).
pub const PPO_PRESETS: &[Preset] = &[
    Preset {
        name: "rl-zoo",
        about: "rl-baselines3-zoo's tuned LunarLander settings (the defaults): 16 envs of 1024 steps, minibatches of 64, 4 epochs, 1M env steps",
        config: "{}",
        page_default: false,
    },
    Preset {
        name: "fast",
        about: "for learning while you watch, the page's default, found by a 30-trial search at 300k env steps: 8 envs of 512 steps, \
                minibatches of 256 (a quarter as many gradient steps per epoch), 6 epochs, a learning rate 4x rl-zoo's, clip 0.3, \
                little entropy bonus, 600k env steps (about 30 s in a browser); on 5 fresh seeds natively all 5 \
                reached a greedy mean of 200 (median 250k env steps, 10 s of training CPU), and in the page 5 of 5 seeds did within \
                45 s (median 28 s; docs/tuning.md)",
        config: r#"{"n_envs": 8, "n_steps": 512, "batch_size": 256, "n_epochs": 6, "learning_rate": 0.001166263525, "clip_range": 0.3,
                    "ent_coef": 0.0007839625436, "max_grad_norm": 1.0, "total_steps": 600000}"#,
        page_default: true,
    },
];

/// What an evaluation is scored by, for keeping the best weights.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Score {
    #[default]
    MeanReturn,
    /// The share of episodes that reached the commanded goal (a goal-conditioned agent).
    GoalSuccess,
}

impl Score {
    pub fn of(self, stats: &Stats) -> f32 {
        match self {
            Score::MeanReturn => stats.mean,
            Score::GoalSuccess => stats.goal_success.unwrap_or(0.0),
        }
    }
}

/// How an agent taught by an expert from its start is set up (`lunar train --expert
/// heuristic|w.safetensors`, `--expert-episodes N`, `--iterations N`): it starts from the
/// expert's flights unless given demonstrations, and a policy expert's weights are handed to it
/// once built ([`Corrections::set_expert_checkpoint`](super::Corrections::set_expert_checkpoint)).
#[derive(Clone, Copy, Debug)]
pub struct ExpertSetup {
    /// The hyperparameter counting its rounds of labelling (`--iterations`).
    pub rounds: &'static str,
    /// The hyperparameter naming who labels, and its value when a policy checkpoint does.
    pub expert: &'static str,
    pub policy_expert: &'static str,
    /// The expert's flights it starts from when no demonstrations are given.
    pub start_flights: usize,
}

/// DAgger's.
const DAGGER_EXPERT: ExpertSetup = ExpertSetup { rounds: "iterations", expert: "expert", policy_expert: "policy", start_flights: 5 };

/// `json` over `base`, validated.
pub fn parse<C: Hyperparameters>(base: C, json: &str) -> Result<C, AgentError> {
    let config = config_from_json(&base, json)?;
    config.check()?;
    Ok(config)
}

fn defaults_of<C: Hyperparameters>(base: C) -> serde_json::Value {
    serde_json::to_value(base).expect("config structs serialise to JSON")
}

/// One agent of the table.
#[derive(Clone, Copy)]
pub struct AgentInfo {
    /// The name it is built and saved under (`--agent`, checkpoint headers).
    pub name: &'static str,
    pub label: &'static str,
    /// One line for the menu.
    pub about: &'static str,
    pub kind: AgentKind,
    /// Learns from a demonstrations set (and is built from one).
    pub needs_demos: bool,
    /// Its own hyperparameters, then nested configs' under a prefix (`ppo.` for GAIL).
    pub params: &'static [Param],
    pub nested: &'static [(&'static str, &'static [Param])],
    /// The dotted name of the run's budget in env steps (`None`: BC and DAgger, which count updates).
    pub budget: Option<&'static str>,
    /// The documented defaults as a JSON object.
    pub defaults: fn() -> serde_json::Value,
    /// Validates a JSON object of hyperparameters over the defaults, without allocating the agent.
    pub validate: fn(&str) -> Result<(), AgentError>,
    /// Builds the agent from a JSON object of hyperparameters over the defaults.
    pub build: fn(&str, &AgentSetup) -> Result<Box<dyn Agent>, AgentError>,
    /// Hyperparameters (JSON over the defaults) under which the agent's update code runs at once
    /// and keeps running, for the page's warm-up of the browser's optimising compiler. `None`:
    /// the agent needs demonstrations, or its code is another entry's (Double DQN is DQN's).
    pub warm_up: Option<&'static str>,
    /// Whether a run with these hyperparameters (JSON over the defaults) learns from a person's
    /// take-overs (HG-DAgger: DAgger with a `human` expert); false for hyperparameters that do not parse.
    pub learns_from_corrections: fn(&str) -> bool,
    /// Named hyperparameter sets, the defaults' first (empty: the agent has none).
    pub presets: &'static [Preset],
    /// What picks its best evaluation (`--keep-best`, the page's and the experiments' `best`).
    pub score: Score,
    /// The units of work of one round under these hyperparameters (JSON over the defaults), where
    /// its `train_for` ends a chunk so that an evaluation there sees the round's final policy:
    /// where a run evaluates when not told otherwise. `None`: it has no rounds, or the
    /// hyperparameters do not parse.
    pub round_length: fn(&str) -> Option<u64>,
    /// How its expert is set up, for an agent taught by one from its start (`None`: the others).
    pub expert: Option<ExpertSetup>,
}

fn ddqn_defaults() -> DqnConfig {
    DqnConfig { double_q: true, ..DqnConfig::default() }
}

/// One entry of [`REGISTRY`]: its table, budget and defaults are its `config` type's (the
/// defaults can be replaced by a `base`); its functions read JSON over the defaults and
/// build with `new`, given the parsed config `c` and the setup `s`. `warm_up` (default: none),
/// `corrections` (whether the parsed config learns from take-overs; default: never), `rounds`
/// (the parsed config's round length; default: none), `expert` (default: none) and `score`
/// (default: the mean return) are given only by the agents that have them.
macro_rules! entry {
    (@some) => { None };
    (@some $value:expr) => { Some($value) };
    (@or_none) => { &[] };
    (@or_none $value:expr) => { $value };
    (@base $config:ty) => { <$config>::default() };
    (@base $config:ty, $base:expr) => { $base };
    (@corrections ($($base:tt)*)) => { |_json| false };
    (@corrections ($($base:tt)*) |$cc:pat_param| $corrections:expr) => { |json| parse($($base)*, json).is_ok_and(|$cc| $corrections) };
    (@rounds ($($base:tt)*)) => { |_json| None };
    (@rounds ($($base:tt)*) |$rc:pat_param| $rounds:expr) => { |json| parse($($base)*, json).ok().map(|$rc| $rounds) };
    (@score) => { Score::MeanReturn };
    (@score $score:ident) => { Score::$score };
    ($name:literal, $label:literal, $kind:ident, demos: $demos:literal, config: $config:ty, $(base: $base:expr,)? new: |$c:ident, $s:ident| $new:expr, $(warm_up: $warm_up:expr,)?
     $(corrections: |$cc:pat_param| $corrections:expr,)? $(rounds: |$rc:pat_param| $rounds:expr,)? $(expert: $expert:expr,)? $(score: $score:ident,)?
     $(presets: $presets:expr,)? about: $about:literal $(,)?) => {
        AgentInfo {
            name: $name,
            label: $label,
            about: $about,
            kind: AgentKind::$kind,
            needs_demos: $demos,
            params: <$config as Hyperparameters>::PARAMS,
            nested: <$config as Hyperparameters>::NESTED,
            budget: <$config as Hyperparameters>::BUDGET,
            defaults: || defaults_of(entry!(@base $config $(, $base)?)),
            validate: |json| parse(entry!(@base $config $(, $base)?), json).map(drop),
            build: |json, $s| {
                let $c = parse(entry!(@base $config $(, $base)?), json)?;
                Ok(Box::new($new?))
            },
            warm_up: entry!(@some $($warm_up)?),
            learns_from_corrections: entry!(@corrections (entry!(@base $config $(, $base)?)) $(|$cc| $corrections)?),
            presets: entry!(@or_none $($presets)?),
            score: entry!(@score $($score)?),
            round_length: entry!(@rounds (entry!(@base $config $(, $base)?)) $(|$rc| $rounds)?),
            expert: entry!(@some $($expert)?),
        }
    };
}

/// The agents, in menu order.
pub const REGISTRY: &[AgentInfo] = &[
    entry!("dqn", "DQN", Dqn, demos: false, config: DqnConfig, new: |c, s| Dqn::new(c, s.env.clone(), s.seed),
        warm_up: r#"{"learning_starts": 64, "total_steps": 1000000000}"#, presets: DQN_PRESETS,
        about: "Deep Q-Network: learns how much return each action will bring, from a replay buffer of past steps; explores ε-greedily."),
    entry!("ddqn", "Double DQN", Dqn, demos: false, config: DqnConfig, base: ddqn_defaults(), new: |c, s| Dqn::new(c, s.env.clone(), s.seed), presets: DQN_PRESETS,
        about: "DQN whose target uses the online network to pick the next action, which curbs over-optimistic Q-values."),
    entry!("ppo", "PPO", Ppo, demos: false, config: PpoConfig, new: |c, s| Ppo::new(c, s.env.clone(), s.seed),
        warm_up: r#"{"n_steps": 32, "total_steps": 1000000000}"#, presets: PPO_PRESETS,
        about: "Proximal Policy Optimization: a policy-gradient method that flies many landers at once and takes small, clipped policy steps."),
    entry!("bc", "Behavioural Cloning", Bc, demos: true, config: BcConfig, new: |c, s| Bc::new(c, s.env.clone(), &s.demonstrations()?, s.seed),
        about: "Supervised learning of your demonstrations: copies what the pilot did in each state. Needs demonstrations."),
    entry!("gail", "GAIL", Gail, demos: true, config: GailConfig, new: |c, s| Gail::new(c, s.env.clone(), &s.demonstrations()?, s.seed),
        about: "Generative Adversarial Imitation: a discriminator tells demonstration moves from the agent's, and PPO learns to fool it. Needs demonstrations."),
    entry!("gcsl", "GCSL", Gcsl, demos: false, config: GcslConfig, new: |c, s| Gcsl::new(c, s.env.clone(), s.seed),
        warm_up: r#"{"random_episodes": 1, "total_steps": 1000000000}"#, score: GoalSuccess,
        about: "Goal-Conditioned Supervised Learning: relabels its own flights with the states they reached and learns to reach any goal."),
    entry!("dagger", "DAgger", Dagger, demos: true, config: DaggerConfig, new: |c, s| Dagger::new(c, s.env.clone(), &s.demonstrations()?, s.seed),
        corrections: |c| c.expert == ExpertKind::Human, rounds: |c| c.updates_per_iteration, expert: DAGGER_EXPERT,
        about: "Dataset Aggregation: starts as Behavioural Cloning on the demonstrations, then flies its own policy, has an expert label the states it visits (the heuristic, or you: take over when it goes wrong) and learns again from all of it. Needs demonstrations."),
];

/// Names accepted by `build_agent`, in menu order.
pub const AGENT_NAMES: [&str; REGISTRY.len()] = {
    let mut names = [""; REGISTRY.len()];
    let mut i = 0;
    while i < names.len() {
        names[i] = REGISTRY[i].name;
        i += 1;
    }
    names
};

/// The entry of an agent name.
pub fn info(name: &str) -> Result<&'static AgentInfo, AgentError> {
    REGISTRY.iter().find(|a| a.name == name).ok_or_else(|| AgentError::UnknownAgent(name.to_string()))
}

/// A hyperparameter as exported: its full (possibly dotted) name with the rest of its description.
#[derive(Clone, Debug, Serialize)]
pub struct ParamView {
    pub name: String,
    #[serde(flatten)]
    pub param: Param,
}

/// An agent as exported to the page: everything in the table but the functions.
#[derive(Clone, Debug, Serialize)]
pub struct AgentView {
    pub name: &'static str,
    pub label: &'static str,
    pub about: &'static str,
    pub needs_demos: bool,
    pub defaults: serde_json::Value,
    pub params: Vec<ParamView>,
    pub warm_up: Option<serde_json::Value>,
    /// Each preset with its hyperparameters in full (the defaults with the preset's changes).
    pub presets: Vec<PresetView>,
    /// What picks its best evaluation (`mean_return`, `goal_success`).
    pub score: Score,
}

/// A preset as exported: its name and description, and the hyperparameters it sets.
#[derive(Clone, Debug, Serialize)]
pub struct PresetView {
    #[serde(flatten)]
    pub preset: Preset,
    pub config: serde_json::Value,
}

impl AgentInfo {
    pub fn view(&self) -> AgentView {
        let mut params: Vec<ParamView> = self.params.iter().map(|q| ParamView { name: q.name.to_string(), param: *q }).collect();
        for (prefix, nested) in self.nested {
            params.extend(nested.iter().map(|q| ParamView { name: format!("{prefix}.{}", q.name), param: *q }));
        }
        let warm_up = self.warm_up.map(|json| serde_json::from_str(json).expect("the table's warm-up configs are JSON"));
        let presets = self.presets.iter().map(|p| PresetView { preset: *p, config: self.preset(p.name).expect("the table's presets are valid") }).collect();
        AgentView {
            name: self.name,
            label: self.label,
            about: self.about,
            needs_demos: self.needs_demos,
            defaults: (self.defaults)(),
            params,
            warm_up,
            presets,
            score: self.score,
        }
    }

    /// The hyperparameters of preset `name` in full: the defaults with the preset's changes.
    pub fn preset(&self, name: &str) -> Result<serde_json::Value, AgentError> {
        let Some(preset) = self.presets.iter().find(|p| p.name == name) else {
            let known: Vec<&str> = self.presets.iter().map(|p| p.name).collect();
            return Err(AgentError::Unsupported(if known.is_empty() {
                format!("`{}` has no presets", self.name)
            } else {
                format!("`{}` has no preset `{name}` (known: {})", self.name, known.join(", "))
            }));
        };
        let mut config = (self.defaults)();
        let changes: serde_json::Map<String, serde_json::Value> =
            serde_json::from_str(preset.config).map_err(|e| AgentError::ConfigJson(format!("preset `{name}`: {e}")))?;
        config.as_object_mut().expect("config structs serialise to objects").extend(changes);
        (self.validate)(&config.to_string())?;
        Ok(config)
    }
}

impl AgentInfo {
    /// Sets how its expert teaches in a JSON object of hyperparameters: `rounds` of labelling (if
    /// given), and a policy checkpoint as the expert (`policy_expert`; its weights follow once the
    /// agent is built). An agent without an expert set-up refuses.
    pub fn set_expert(&self, config: &mut serde_json::Value, rounds: Option<usize>, policy_expert: bool) -> Result<(), AgentError> {
        let setup = self.expert.ok_or_else(|| AgentError::Unsupported(format!("`{}` is not taught by an expert", self.name)))?;
        if let Some(n) = rounds {
            set_path(config, setup.rounds, n.into())?;
        }
        if policy_expert {
            set_path(config, setup.expert, setup.policy_expert.into())?;
        }
        Ok(())
    }

    /// Sets the run's budget in a JSON object of hyperparameters (nested objects made as needed).
    pub fn set_budget(&self, config: &mut serde_json::Value, env_steps: u64) -> Result<(), AgentError> {
        let path = self.budget.ok_or_else(|| {
            AgentError::Unsupported(format!(
                "`{}` has no env-step budget: its length is in its hyperparameters (BC: max_epochs; DAgger: iterations, updates_per_iteration)",
                self.name
            ))
        })?;
        set_path(config, path, env_steps.into())
    }

    /// Sets the shard count of the run's PPO rollout (`rollout_shards`: PPO's own, GAIL's under
    /// `ppo.`) in a JSON object of hyperparameters: what `--threads` and the page's worker count do.
    pub fn set_rollout_shards(&self, config: &mut serde_json::Value, shards: usize) -> Result<(), AgentError> {
        let path = match (self.kind, self.nested.iter().any(|(prefix, _)| *prefix == "ppo")) {
            (AgentKind::Ppo, _) => "rollout_shards",
            (_, true) => "ppo.rollout_shards",
            _ => return Err(AgentError::Unsupported(format!("`{}` has no PPO rollout to split over threads or workers", self.name))),
        };
        set_path(config, path, shards.into())
    }
}

/// The whole table as exported (menu order).
pub fn views() -> Vec<AgentView> {
    REGISTRY.iter().map(AgentInfo::view).collect()
}
