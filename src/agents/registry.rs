//! The one table of agents: what the CLI's `--agent`, the page's menu and form, the wasm facade and
//! `lunar pretrain` know about each agent, in menu order.
//!
//! An entry holds the agent's name, label and one-line description, whether it learns from
//! demonstrations, its hyperparameters (one line of doc, a type and bounds each; nested configs
//! such as GAIL's `ppo` appear under dotted names) and three functions over its config type:
//! the defaults, their validation, and the constructor. Adding an agent is one entry here.
//!
//! The bounds are a description for forms (input hints); the agent's own `validate` stays the
//! judge, and `tests/registry.rs` checks the two agree at every bound.
//!
//! A tunable hyperparameter also carries its default search range ([`SearchRange`]), what
//! `lunar tune` and the page search when the user does not narrow, widen or fix it
//! (`crate::study`); `tests/tune.rs` checks every range lies within the bounds.

use serde::Serialize;
use serde::de::DeserializeOwned;

use super::{
    Agent, AgentError, AgentKind, AgentSetup, Bc, BcConfig, ConfigError, Dagger, DaggerConfig, Dqn, DqnConfig, Gail, GailConfig,
    Gcsl, GcslConfig, Ppo, PpoConfig, config_from_json,
};
use super::dagger::ExpertKind;

/// The value type of a hyperparameter, as a form shows it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ParamType {
    Int,
    Float,
    Bool,
    /// Layer widths, e.g. `[64, 64]`.
    Layers,
    /// A number, or `null` for "off".
    OptionalFloat,
    /// One of `choices`.
    Choice,
}

/// One hyperparameter: a name (dotted inside nested configs), a one-line doc, its type and bounds.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Param {
    /// Exported as [`ParamView::name`], with its prefix inside nested configs.
    #[serde(skip)]
    pub name: &'static str,
    pub doc: &'static str,
    #[serde(rename = "type")]
    pub ty: ParamType,
    /// Smallest accepted value (`min_exclusive`: values must be above it).
    pub min: Option<f64>,
    pub min_exclusive: bool,
    /// Largest accepted value, inclusive.
    pub max: Option<f64>,
    /// The accepted values of a `Choice`.
    pub choices: &'static [&'static str],
    /// Where a hyperparameter search looks by default (`None`: not searched unless asked).
    pub search: Option<SearchRange>,
}

/// A default search range: how `crate::study` builds the search space of an agent.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum SearchRange {
    /// A real in `low..=high`, uniform in the logarithm when `log` (learning rates).
    Float { low: f64, high: f64, log: bool },
    /// An integer in `low..=high`.
    Int { low: i64, high: i64, log: bool },
    /// One of these values, each written as JSON (`"64"`, `"[256, 256]"`); an empty list means
    /// every value of the type: a `Choice`'s choices, or both booleans.
    Values { values: &'static [&'static str] },
}

const fn p(name: &'static str, ty: ParamType, doc: &'static str) -> Param {
    Param { name, doc, ty, min: None, min_exclusive: false, max: None, choices: &[], search: None }
}

impl Param {
    /// At least `v`.
    const fn from(self, v: f64) -> Self {
        Param { min: Some(v), min_exclusive: false, ..self }
    }
    /// Above `v`.
    const fn above(self, v: f64) -> Self {
        Param { min: Some(v), min_exclusive: true, ..self }
    }
    const fn to(self, v: f64) -> Self {
        Param { max: Some(v), ..self }
    }
    const fn of(self, choices: &'static [&'static str]) -> Self {
        Param { choices, ..self }
    }
    /// Searched uniformly in `low..=high`.
    const fn tune(self, low: f64, high: f64) -> Self {
        Param { search: Some(SearchRange::Float { low, high, log: false }), ..self }
    }
    /// Searched log-uniformly in `low..=high`.
    const fn tune_log(self, low: f64, high: f64) -> Self {
        Param { search: Some(SearchRange::Float { low, high, log: true }), ..self }
    }
    /// Searched over the integers `low..=high`.
    const fn tune_int(self, low: i64, high: i64) -> Self {
        Param { search: Some(SearchRange::Int { low, high, log: false }), ..self }
    }
    /// Searched among `values` (JSON texts; `&[]`: every choice, or both booleans).
    const fn tune_among(self, values: &'static [&'static str]) -> Self {
        Param { search: Some(SearchRange::Values { values }), ..self }
    }
}

use ParamType::{Bool, Choice, Float, Int, Layers, OptionalFloat};

const ACTIVATIONS: &[&str] = &["relu", "tanh"];
const MAX_LAYER: f64 = 4096.0;

pub const DQN_PARAMS: &[Param] = &[
    p("total_steps", Int, "length of the whole run, in environment steps").from(1.0),
    p("learning_rate", Float, "size of each gradient step (too big diverges, too small crawls)").above(0.0).tune_log(1e-5, 1e-2),
    p("anneal_lr", Bool, "decay the learning rate linearly to 0 over the run"),
    p("batch_size", Int, "transitions per gradient step").from(1.0).tune_among(&["32", "64", "128", "256"]),
    p("buffer_size", Int, "replay buffer capacity (the oldest steps are forgotten)").from(1.0).to(super::dqn::MAX_BUFFER_SIZE as f64).tune_among(&["10000", "50000", "100000", "1000000"]),
    p("learning_starts", Int, "random steps before learning begins").from(0.0).tune_among(&["0", "1000", "10000"]),
    p("gamma", Float, "discount: how much future reward counts (0.99 ≈ a 100-step horizon)").from(0.0).to(1.0).tune_among(&["0.95", "0.98", "0.99", "0.995", "0.999"]),
    p("target_update_interval", Int, "env steps between updates of the target network").from(1.0).tune_among(&["1", "250", "1000", "5000"]),
    p("tau", Float, "target update weight: 1 copies, below 1 averages (Polyak)").above(0.0).to(1.0),
    p("train_freq", Int, "env steps between training phases").from(1.0).tune_among(&["1", "4", "8", "16"]),
    p("gradient_steps", Int, "gradient steps per phase (-1: one per env step since the last)").from(-1.0),
    p("exploration_fraction", Float, "share of the run over which ε falls to its final value").from(0.0).to(1.0).tune(0.0, 0.5),
    p("exploration_initial_eps", Float, "ε at the start: the chance of a random action").from(0.0).to(1.0),
    p("exploration_final_eps", Float, "ε at the end of its decay").from(0.0).to(1.0).tune(0.0, 0.2),
    p("hidden", Layers, "hidden layer widths of the Q-network, e.g. 64, 64").from(1.0).to(MAX_LAYER).tune_among(&["[64, 64]", "[256, 256]"]),
    p("activation", Choice, "non-linearity between layers").of(ACTIVATIONS).tune_among(&[]),
    p("max_grad_norm", Float, "gradient norm clip").above(0.0),
    p("double_q", Bool, "Double DQN target: the online network picks the next action, the target network values it"),
    p("n_step", Int, "rewards summed before the target bootstraps (n-step return; 1: one-step DQN); at most buffer_size").from(1.0),
    p("prioritized", Bool, "prioritized replay: replay surprising transitions (large TD error) more often"),
    p("per_alpha", Float, "prioritized replay: how strongly priorities skew sampling (0: uniform)").from(0.0).to(1.0),
    p("per_beta0", Float, "prioritized replay: importance-weight correction at the start, annealed to 1").from(0.0).to(1.0),
    p("per_eps", Float, "prioritized replay: added to every |TD error| so no priority is 0").above(0.0),
];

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
}

/// DQN's and Double DQN's presets (docs/dqn.md has the figures behind them).
pub const DQN_PRESETS: &[Preset] = &[
    Preset {
        name: "rl-zoo",
        about: "rl-baselines3-zoo's tuned LunarLander settings (the defaults): 256x256 network, batch 128, one gradient step per env step",
        config: "{}",
    },
    Preset {
        name: "fast",
        about: "a candidate for wall-clock learning in the browser, not yet chosen by a multi-seed study: 64x64 network, batch 64, \
                one gradient step every 2 env steps, 3-step returns and prioritized replay to learn more from each step",
        config: r#"{"hidden": [64, 64], "batch_size": 64, "train_freq": 2, "gradient_steps": 1, "n_step": 3, "prioritized": true,
                    "learning_starts": 1000}"#,
    },
];

pub const PPO_PARAMS: &[Param] = &[
    p("total_steps", Int, "length of the whole run, in environment steps (all landers together)").from(1.0),
    p("n_envs", Int, "landers flown in parallel").from(1.0).to(256.0),
    p("n_steps", Int, "steps per lander in each rollout").from(1.0).tune_among(&["64", "128", "256", "512", "1024"]),
    p("batch_size", Int, "samples per minibatch (at least 2 when advantages are normalised)").from(2.0).tune_among(&["32", "64", "128", "256"]),
    p("n_epochs", Int, "passes over each rollout").from(1.0).tune_int(1, 10),
    p("gamma", Float, "discount: how much future reward counts (0.999 ≈ a 1000-step horizon)").from(0.0).to(1.0).tune_among(&["0.98", "0.99", "0.995", "0.999", "0.9999"]),
    p("gae_lambda", Float, "GAE λ: bias/variance trade-off of the advantage").from(0.0).to(1.0).tune_among(&["0.9", "0.95", "0.98", "0.99"]),
    p("clip_range", Float, "how far one update may move the policy (ratio clip ε)").above(0.0).tune_among(&["0.1", "0.2", "0.3"]),
    p("clip_range_vf", OptionalFloat, "clip of the value change per update (empty: off)").above(0.0),
    p("normalize_advantage", Bool, "standardise advantages per minibatch"),
    p("ent_coef", Float, "entropy bonus: rewards keeping options open").from(0.0).tune_log(1e-8, 0.1),
    p("vf_coef", Float, "weight of the value loss").from(0.0).tune(0.0, 1.0),
    p("max_grad_norm", Float, "gradient norm clip").above(0.0).tune_log(0.3, 5.0),
    p("learning_rate", Float, "size of each gradient step (too big diverges, too small crawls)").above(0.0).tune_log(1e-5, 1e-2),
    p("anneal_lr", Bool, "decay the learning rate linearly to 0 over the run"),
    p("hidden", Layers, "hidden layer widths of actor and critic, e.g. 64, 64").from(1.0).to(MAX_LAYER).tune_among(&["[64, 64]", "[256, 256]"]),
    p("activation", Choice, "non-linearity between layers").of(ACTIVATIONS).tune_among(&[]),
    p("log_std_init", Float, "initial log std of continuous actions").from(-20.0).to(2.0),
];

pub const BC_PARAMS: &[Param] = &[
    p("hidden", Layers, "hidden layer widths of the policy, e.g. 64, 64").from(1.0).to(MAX_LAYER).tune_among(&["[64, 64]", "[256, 256]"]),
    p("activation", Choice, "non-linearity between layers").of(ACTIVATIONS),
    p("learning_rate", Float, "size of each gradient step").above(0.0).tune_log(1e-5, 1e-2),
    p("batch_size", Int, "demonstration steps per gradient step").from(1.0).tune_among(&["32", "64", "128", "256"]),
    p("validation_fraction", Float, "share of episodes held out to detect over-fitting").from(0.0).to(0.95),
    p("patience", Int, "epochs without a better validation loss before stopping").from(0.0),
    p("max_epochs", Int, "upper limit on passes over the demonstrations").from(1.0),
];

pub const GAIL_PARAMS: &[Param] = &[
    p("disc_hidden", Layers, "hidden layer widths of the discriminator").from(1.0).to(MAX_LAYER),
    p("disc_learning_rate", Float, "the discriminator's step size").above(0.0).tune_log(1e-5, 1e-2),
    p("disc_batch_size", Int, "agent steps per discriminator minibatch (with as many demonstration steps)").from(1.0).tune_among(&["32", "64", "128", "256"]),
    p("disc_epochs", Int, "discriminator passes over each rollout").from(1.0).tune_int(1, 10),
    p("reward", Choice, "what the generator is paid: the discriminator's logit, or -log(1 - D) (a bonus per step survived)")
        .of(&["logit", "survival_bonus"]),
    p("bc_init", Bool, "start the policy from Behavioural Cloning of the demonstrations"),
];

pub const GCSL_PARAMS: &[Param] = &[
    p("total_steps", Int, "length of the whole run, in environment steps").from(1.0),
    p("hidden", Layers, "hidden layer widths of the goal-conditioned policy").from(1.0).to(MAX_LAYER).tune_among(&["[64, 64]", "[256, 256]"]),
    p("activation", Choice, "non-linearity between layers").of(ACTIVATIONS),
    p("learning_rate", Float, "size of each gradient step").above(0.0).tune_log(1e-5, 1e-2),
    p("batch_size", Int, "relabelled examples per gradient step").from(1.0).tune_among(&["64", "128", "256", "512"]),
    p("updates_per_step", Float, "gradient steps per env step collected (done after each episode)").from(0.0),
    p("random_episodes", Int, "episodes of random actions before the policy takes over").from(0.0),
    p("buffer_episodes", Int, "most recent episodes kept for relabelling (and as many that came to rest)").from(1.0).to(100_000.0),
    p("final_goal_share", Float, "share of examples whose goal is the episode's final state (0: a uniform later state)")
        .from(0.0)
        .to(1.0),
    p("rest_share", Float, "share of examples drawn from episodes that came to rest, their final state the goal").from(0.0).to(1.0),
    p("goal_space", Choice, "which parts of the state a goal names").of(&["position", "position_angle_legs", "full", "position_rest"]),
    p("rest_speed", Float, "a state on both legs slower than this also counts as at rest (0: only a landing the env ended)")
        .from(0.0)
        .to(10.0),
    p("random_goal_share", Float, "share of exploration flights commanded to a random flat spot rather than the pad").from(0.0).to(1.0),
    p("off_pad_share", Float, "share of those random goals drawn off the pad").from(0.0).to(1.0),
    p("curriculum_steps", Int, "env steps over which the random-goal share grows from 0 (0: at once)").from(0.0),
    p("demo_episodes", Int, "heuristic-expert flights added to the buffer for good before training (0: pure GCSL)")
        .from(0.0)
        .to(super::gcsl::MAX_DEMO_EPISODES as f64),
    p("horizon_conditioning", Bool, "tell the policy the time left to reach its goal"),
    p("command_horizon", Int, "time allowed for the landing goal when it is commanded").from(1.0),
    p("success_x", Float, "distance (observation x) from the goal within which a landing counts as on it").from(0.0).to(1.0),
];

pub const DAGGER_PARAMS: &[Param] = &[
    p("expert", Choice, "who labels the states the policy visits: the heuristic, a loaded policy, or you (take over when it goes wrong)")
        .of(&["heuristic", "policy", "human"]),
    p("iterations", Int, "rounds of fly, label, aggregate and retrain after the Behavioural Cloning start").from(0.0).to(10_000.0),
    p("episodes_per_iteration", Int, "flights of the policy per round").from(1.0).to(10_000.0),
    p("updates_per_iteration", Int, "gradient steps per round (the start included)").from(1.0).to(10_000_000.0),
    p("beta", Float, "chance of flying the expert's action in round 1 (it decays each round)").from(0.0).to(1.0).tune(0.0, 1.0),
    p("beta_decay", Float, "factor on beta after each round").from(0.0).to(1.0).tune(0.5, 1.0),
    p("sample_actions", Bool, "fly sampled rather than greedy actions"),
    p("hidden", Layers, "hidden layer widths of the policy, e.g. 64, 64").from(1.0).to(MAX_LAYER),
    p("activation", Choice, "non-linearity between layers").of(ACTIVATIONS),
    p("learning_rate", Float, "size of each gradient step").above(0.0).tune_log(1e-5, 1e-2),
    p("batch_size", Int, "labelled steps per gradient step").from(1.0).tune_among(&["32", "64", "128", "256"]),
    p("max_aggregate_steps", Int, "cap on the aggregated dataset, in labelled steps").from(1.0).to(10_000_000.0),
];

/// A config struct the registry can parse and check.
pub trait Hyperparameters: Serialize + DeserializeOwned {
    fn check(&self) -> Result<(), ConfigError>;
}

macro_rules! hyperparameters {
    ($($t:ty),*) => {$(
        impl Hyperparameters for $t {
            fn check(&self) -> Result<(), ConfigError> { self.validate() }
        }
    )*};
}
hyperparameters!(DqnConfig, PpoConfig, BcConfig, GailConfig, GcslConfig, DaggerConfig);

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
}

fn ddqn_defaults() -> DqnConfig {
    DqnConfig { double_q: true, ..DqnConfig::default() }
}

/// One entry of [`REGISTRY`]: its functions read JSON over `base` (the documented defaults) and
/// build with `new`, given the parsed config `c` and the setup `s`. `warm_up` (default: none) and
/// `corrections` (whether the parsed config learns from take-overs; default: never) are given
/// only by the agents that have them.
macro_rules! entry {
    (@some) => { None };
    (@some $value:expr) => { Some($value) };
    (@or_none) => { &[] };
    (@or_none $value:expr) => { $value };
    ($name:literal, $label:literal, $kind:ident, demos: $demos:literal, $params:expr, nested: $nested:expr, budget: $budget:expr,
     base: $base:expr, new: |$c:ident, $s:ident| $new:expr, $(warm_up: $warm_up:expr,)?
     $(corrections: |$cc:pat_param| $corrections:expr,)? $(presets: $presets:expr,)? about: $about:literal $(,)?) => {
        AgentInfo {
            name: $name,
            label: $label,
            about: $about,
            kind: AgentKind::$kind,
            needs_demos: $demos,
            params: $params,
            nested: $nested,
            budget: $budget,
            defaults: || defaults_of($base),
            validate: |json| parse($base, json).map(drop),
            build: |json, $s| {
                let $c = parse($base, json)?;
                Ok(Box::new($new?))
            },
            warm_up: entry!(@some $($warm_up)?),
            learns_from_corrections: |_json| false $(|| parse($base, _json).is_ok_and(|$cc| $corrections))?,
            presets: entry!(@or_none $($presets)?),
        }
    };
}

/// The agents, in menu order.
pub const REGISTRY: &[AgentInfo] = &[
    entry!("dqn", "DQN", Dqn, demos: false, DQN_PARAMS, nested: &[], budget: Some("total_steps"),
        base: DqnConfig::default(), new: |c, s| Dqn::new(c, s.env.clone(), s.seed),
        warm_up: r#"{"learning_starts": 64, "total_steps": 1000000000}"#, presets: DQN_PRESETS,
        about: "Deep Q-Network: learns how much return each action will bring, from a replay buffer of past steps; explores ε-greedily."),
    entry!("ddqn", "Double DQN", Dqn, demos: false, DQN_PARAMS, nested: &[], budget: Some("total_steps"),
        base: ddqn_defaults(), new: |c, s| Dqn::new(c, s.env.clone(), s.seed), presets: DQN_PRESETS,
        about: "DQN whose target uses the online network to pick the next action, which curbs over-optimistic Q-values."),
    entry!("ppo", "PPO", Ppo, demos: false, PPO_PARAMS, nested: &[], budget: Some("total_steps"),
        base: PpoConfig::default(), new: |c, s| Ppo::new(c, s.env.clone(), s.seed),
        warm_up: r#"{"n_steps": 32, "total_steps": 1000000000}"#,
        about: "Proximal Policy Optimization: a policy-gradient method that flies 16 landers at once and takes small, clipped policy steps."),
    entry!("bc", "Behavioural Cloning", Bc, demos: true, BC_PARAMS, nested: &[], budget: None,
        base: BcConfig::default(), new: |c, s| Bc::new(c, s.env.clone(), &s.demonstrations()?, s.seed),
        about: "Supervised learning of your demonstrations: copies what the pilot did in each state. Needs demonstrations."),
    entry!("gail", "GAIL", Gail, demos: true, GAIL_PARAMS, nested: &[("ppo", PPO_PARAMS)], budget: Some("ppo.total_steps"),
        base: GailConfig::default(), new: |c, s| Gail::new(c, s.env.clone(), &s.demonstrations()?, s.seed),
        about: "Generative Adversarial Imitation: a discriminator tells demonstration moves from the agent's, and PPO learns to fool it. Needs demonstrations."),
    entry!("gcsl", "GCSL", Gcsl, demos: false, GCSL_PARAMS, nested: &[], budget: Some("total_steps"),
        base: GcslConfig::default(), new: |c, s| Gcsl::new(c, s.env.clone(), s.seed),
        warm_up: r#"{"random_episodes": 1, "total_steps": 1000000000}"#,
        about: "Goal-Conditioned Supervised Learning: relabels its own flights with the states they reached and learns to reach any goal."),
    entry!("dagger", "DAgger", Dagger, demos: true, DAGGER_PARAMS, nested: &[], budget: None,
        base: DaggerConfig::default(), new: |c, s| Dagger::new(c, s.env.clone(), &s.demonstrations()?, s.seed),
        corrections: |c| c.expert == ExpertKind::Human,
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
        AgentView { name: self.name, label: self.label, about: self.about, needs_demos: self.needs_demos, defaults: (self.defaults)(), params, warm_up, presets }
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

/// Sets `value` at a dotted path in a JSON object (nested objects made as needed).
pub fn set_path(config: &mut serde_json::Value, path: &str, value: serde_json::Value) -> Result<(), AgentError> {
    let mut node = config;
    let mut keys = path.split('.').peekable();
    while let Some(key) = keys.next() {
        let object = node.as_object_mut().ok_or_else(|| AgentError::ConfigJson(format!("`{path}` must sit in JSON objects")))?;
        if keys.peek().is_none() {
            object.insert(key.into(), value);
            return Ok(());
        }
        node = object.entry(key).or_insert_with(|| serde_json::json!({}));
    }
    Ok(())
}

/// The whole table as exported (menu order).
pub fn views() -> Vec<AgentView> {
    REGISTRY.iter().map(AgentInfo::view).collect()
}
