//! DAgger, Dataset Aggregation (Ross, Gordon & Bagnell 2011, Algorithm 3.1), and its human-gated
//! variant HG-DAgger (Kelly et al. 2019).
//!
//! ```text
//! D <- the human and expert steps of the demonstrations
//! pi_1 <- BC on D                                                (round 0: the BC start)
//! for i = 1..=iterations:
//!     beta_i = beta * beta_decay^(i - 1)
//!     fly episodes_per_iteration episodes, each step executing the expert's action with
//!         probability beta_i, else pi_i's                            (Dagger::fly_episode)
//!     D_i <- {(s, pi*(s)) : every state s visited}                   (the expert labels them all)
//!     D <- D u D_i                                                   (aggregate)
//!     pi_{i+1} <- BC on D                                            (Cloner, shared with agents::bc)
//! ```
//!
//! BC alone trains on the expert's state distribution and then meets states of its own, where
//! its errors compound (Ross et al. show a cost quadratic in the horizon); DAgger labels the
//! learner's own states, so the aggregate covers where the learner actually goes.
//!
//! The expert (`expert` in the config): `heuristic`, the built-in controller; a loaded policy
//! checkpoint (any agent, acting greedily; [`Dagger::set_expert_checkpoint`], the CLI's
//! `--expert w.safetensors`; saved as `policy`, whose weights are not in the DAgger file); or
//! `human`: HG-DAgger, where a person flies with the learner, takes over where it goes wrong, and
//! only the steps the person flew are labelled. The page records such a flight and hands it to
//! [`Dagger::aggregate`], one round per flight; nothing is flown automatically then.
//!
//! Choices where the papers leave room, and why:
//! - beta defaults to 0 (the learner flies every step from round 1 on): round 0's BC on expert
//!   flights already plays the role of beta_1 = 1, which Ross et al. report works well in practice.
//! - Each round trains `updates_per_iteration` minibatch updates warm-started from the previous
//!   policy, rather than a fresh network to convergence: cheaper, and every round costs the same,
//!   so progress is exact (`done / total` in updates). The BC start is such a round too.
//! - The learner flies greedily (what is evaluated), unless `sample_actions`.
//! - Training flights use seeds below 1,000,000 (drawn from the agent's seed); evaluation seeds
//!   from 1,000,000 on (the CLI's default) are therefore never flown in training.
//!
//! Work unit: gradient updates. A `train_for(budget)` chunk does at most `budget` updates; it ends
//! early when a round's fit is complete ([`Dagger::fitted`]: the moment to evaluate a round's
//! policy) and after flying one training episode (up to the env's time limit, 1000 steps by
//! default; reported in `env_steps` and as an episode of the learning curve), so chunks stay short in a browser worker.
//!
//! How far it gets against BC, from 5 heuristic flights: the README, "DAgger vs BC".
//!
//! Tensor names of the checkpoint: BC's, `policy.{i}.weight|bias`.

use serde::{Deserialize, Serialize};

use super::bc::{Cloner, Labelled};
use super::{
    Agent, AgentError, Corrections, Identity, DivergenceGuard, EpisodeSummary, Metrics, PolicyView, Progress,
};
use super::hyperparams::{Hyperparameter, ParamType, hyperparameters};
use super::state::{self, StateReader, StateWriter};
use crate::demos::{ActionSpace, Demonstrations};
use crate::env::{self, Action, LunarLander, Obs};
use crate::nn::Activation;
use crate::rng::Rng;

const AGENT: &str = "dagger";

/// Training flights draw their seeds below this; evaluate at or above it.
pub const TRAINING_SEEDS_BELOW: u64 = 1_000_000;

/// Who labels the states the learner visits.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ExpertKind {
    /// The built-in heuristic controller.
    Heuristic,
    /// A loaded policy checkpoint (`Dagger::set_expert_checkpoint`).
    Policy,
    /// A person, through `Dagger::aggregate` (HG-DAgger).
    Human,
}

impl Hyperparameter for ExpertKind {
    const TYPE: ParamType = ParamType::Choice;
    const CHOICES: &'static [&'static str] = &["heuristic", "policy", "human"];
}

hyperparameters! {
    /// DAgger's hyperparameters.
    pub struct DaggerConfig(agent = AGENT) {
        expert: ExpertKind = ExpertKind::Heuristic, "who labels the states the policy visits: the heuristic, a loaded policy, or you (take over when it goes wrong)";
        /// Automatic experts.
        iterations: usize = 10, "rounds of fly, label, aggregate and retrain after the Behavioural Cloning start" .from(0.0).to(10_000.0);
        episodes_per_iteration: usize = 5, "flights of the policy per round" .from(1.0).to(10_000.0);
        updates_per_iteration: u64 = 2000, "gradient steps per round (the start included)" .from(1.0).to(10_000_000.0);
        /// It decays by `beta_decay` per round.
        beta: f64 = 0.0, "chance of flying the expert's action in round 1 (it decays each round)" .from(0.0).to(1.0).tune(0.0, 1.0);
        beta_decay: f64 = 0.5, "factor on beta after each round" .from(0.0).to(1.0).tune(0.5, 1.0);
        /// Discrete actions.
        sample_actions: bool = false, "fly sampled rather than greedy actions";
        /// BC's.
        hidden: Vec<usize> = vec![64, 64], "hidden layer widths of the policy, e.g. 64, 64" .layers();
        activation: Activation = Activation::Tanh, "non-linearity between layers";
        learning_rate: f64 = 1e-3, "size of each gradient step" .above(0.0).tune_log(1e-5, 1e-2);
        batch_size: usize = 128, "labelled steps per gradient step" .from(1.0).tune_among(&["32", "64", "128", "256"]);
        /// Memory: 36 bytes a step.
        max_aggregate_steps: usize = 1_000_000, "cap on the aggregated dataset, in labelled steps" .from(1.0).to(10_000_000.0);
    }
}

/// The labeller of visited states.
enum Expert {
    Heuristic,
    Policy(Box<dyn Agent>),
    /// `ExpertKind::Policy` before a checkpoint is set (e.g. a DAgger file loaded to fly).
    MissingPolicy,
    Human,
}

pub struct Dagger {
    config: DaggerConfig,
    env_config: env::Config,
    space: ActionSpace,
    cloner: Cloner,
    expert: Expert,
    env: LunarLander,
    /// Shuffles, beta draws, flight seeds.
    rng: Rng,
    /// Sampling in `act`, apart so that acting does not change training.
    act_rng: Rng,
    /// The aggregate dataset D.
    obs: Vec<Obs>,
    labels: Vec<Action>,
    counters: DaggerCounters,
    finished: bool,
    diverged: DivergenceGuard,
}

impl Dagger {
    /// Round 0's BC fit on the human and expert steps of the included demonstrations.
    pub fn new(config: DaggerConfig, env_config: env::Config, demos: &Demonstrations, seed: u64) -> Result<Self, AgentError> {
        config.validate()?;
        env_config.validate()?;
        // DAgger starts from BC on them.
        super::check_demonstrations("DAgger", &env_config, demos)?;
        let space = ActionSpace::of(&env_config);
        let mut rng = Rng::new(seed);
        let mut init_rng = rng.split();
        let act_rng = rng.split();
        let cloner = Cloner::new(space, &config.hidden, config.activation, config.learning_rate, config.batch_size, &mut init_rng)?;
        let (obs, labels): (Vec<Obs>, Vec<Action>) = demos.learnable_pairs().map(|(o, a)| (*o, *a)).unzip();
        let expert = match config.expert {
            ExpertKind::Heuristic => Expert::Heuristic,
            ExpertKind::Policy => Expert::MissingPolicy,
            ExpertKind::Human => Expert::Human,
        };
        let planned_rounds = if expert_is_automatic(config.expert) { config.iterations } else { 0 };
        let mut agent = Self {
            env: LunarLander::new(env_config.clone())?,
            counters: DaggerCounters {
                round: 0,
                planned_rounds,
                fit_left: config.updates_per_iteration,
                flown: 0,
                updates: 0,
                env_steps: 0,
                labelled_steps: 0,
                demo_steps: obs.len() as u64,
                fitted_on: 0,
                cursor: 0,
            },
            config,
            env_config,
            space,
            cloner,
            expert,
            rng,
            act_rng,
            obs,
            labels,
            finished: false,
            diverged: DivergenceGuard::default(),
        };
        agent.check_cap()?;
        agent.refresh_data()?;
        Ok(agent)
    }

    pub fn config(&self) -> &DaggerConfig {
        &self.config
    }

    /// Rounds begun after the BC start.
    pub fn round(&self) -> usize {
        self.counters.round
    }

    /// The current round's fit is complete (its policy is final until the next round's data).
    pub fn fitted(&self) -> bool {
        self.counters.fit_left == 0
    }

    /// Size of the aggregate dataset (demonstration steps included).
    pub fn aggregate_len(&self) -> usize {
        self.obs.len()
    }

    /// Steps the expert (or a person) labelled after the demonstrations.
    pub fn labelled_steps(&self) -> u64 {
        self.counters.labelled_steps
    }

    /// Makes a trained policy checkpoint (any agent) the expert; it labels greedily.
    pub fn set_expert_checkpoint(&mut self, bytes: &[u8]) -> Result<(), AgentError> {
        let expert = super::load_agent(bytes, None)?;
        if expert.env_config().continuous != self.env_config.continuous {
            return Err(AgentError::Unsupported("the expert's action kind differs from this environment's".into()));
        }
        let was_automatic = expert_is_automatic(self.config.expert);
        self.expert = Expert::Policy(expert);
        self.config.expert = ExpertKind::Policy;
        if !was_automatic {
            // A person was the expert: the loaded policy's rounds follow the ones flown so far.
            self.counters.planned_rounds = self.counters.round + self.config.iterations;
            self.finished = false;
        }
        Ok(())
    }

    /// HG-DAgger's round: adds the human-flown steps of `demos`' included flights
    /// ([`Demonstrations::human_pairs`]: not the left-out steps, nor a branch's prefix its parent
    /// counts) to the aggregate, labelled with the person's actions, and retrains on the aggregate (the next
    /// `train_for` calls). Returns the number of steps added; a set without human steps changes
    /// nothing.
    pub fn aggregate(&mut self, demos: &Demonstrations) -> Result<usize, AgentError> {
        if demos.action_space() != self.space {
            return Err(AgentError::Unsupported(format!(
                "the flights are {:?} but the environment is {:?}",
                demos.action_space(),
                self.space
            )));
        }
        let human: Vec<(Obs, Action)> = demos.human_pairs().map(|(o, a)| (*o, *a)).collect();
        if human.is_empty() {
            return Ok(0);
        }
        if self.obs.len() + human.len() > self.config.max_aggregate_steps {
            return Err(AgentError::Unsupported(format!(
                "the aggregate would hold {} steps, over max_aggregate_steps {}",
                self.obs.len() + human.len(),
                self.config.max_aggregate_steps
            )));
        }
        let added = human.len();
        for (o, a) in human {
            self.obs.push(o);
            self.labels.push(a);
        }
        self.counters.labelled_steps += added as u64;
        self.counters.planned_rounds += 1;
        self.start_round()?;
        Ok(added)
    }

    fn check_cap(&self) -> Result<(), AgentError> {
        if self.obs.len() > self.config.max_aggregate_steps {
            return Err(AgentError::Unsupported(format!(
                "{} labelled steps exceed max_aggregate_steps {}",
                self.obs.len(),
                self.config.max_aggregate_steps
            )));
        }
        Ok(())
    }

    fn refresh_data(&mut self) -> Result<(), AgentError> {
        self.cloner.set_data(Labelled::new(self.space, self.obs.iter().zip(&self.labels))?);
        Ok(())
    }

    /// Retrains on the aggregate from the current weights.
    fn start_round(&mut self) -> Result<(), AgentError> {
        self.refresh_data()?;
        self.counters.round += 1;
        self.counters.flown = 0;
        self.counters.fit_left = self.config.updates_per_iteration;
        self.finished = false;
        Ok(())
    }

    /// beta_i for the current round (1-based in the formula; round 0 is the BC start).
    fn beta(&self) -> f64 {
        self.config.beta * self.config.beta_decay.powi(self.counters.round as i32)
    }

    fn label(&mut self, obs: &Obs) -> Result<Action, AgentError> {
        match &mut self.expert {
            Expert::Heuristic => Ok(env::heuristic(obs, self.env_config.continuous)),
            Expert::Policy(agent) => agent.act(obs, true),
            Expert::MissingPolicy => Err(AgentError::Unsupported("the DAgger expert is a policy, but none is loaded".into())),
            Expert::Human => Err(AgentError::Unsupported("a human expert labels through aggregate, not automatically".into())),
        }
    }

    /// Flies one training episode with beta-mixing and has the expert label every state visited.
    fn fly_episode(&mut self, metrics: &mut Metrics) -> Result<EpisodeSummary, AgentError> {
        let seed = self.rng.below(TRAINING_SEEDS_BELOW);
        let beta = self.beta();
        let mut obs = self.env.reset(seed);
        let (mut ret, mut len, mut agreed) = (0.0f64, 0u32, 0u32);
        loop {
            let label = self.label(&obs)?;
            let own = self.cloner.act(&obs, !self.config.sample_actions, &mut self.rng)?;
            let flown = if beta > 0.0 && self.rng.unit_f64() < beta { label } else { own };
            agreed += u32::from(same_action(&own, &label));
            self.obs.push(obs);
            self.labels.push(label);
            let step = self.env.step(flown);
            ret += f64::from(step.reward);
            len += 1;
            self.counters.env_steps += 1;
            self.counters.labelled_steps += 1;
            obs = step.obs;
            if step.terminated || step.truncated {
                metrics.add("expert_agreement", agreed as f32 / len as f32);
                return Ok(EpisodeSummary {
                    ret: ret as f32,
                    len,
                    outcome: step.outcome.unwrap_or(env::Outcome::TimeLimit),
                    at_env_step: self.counters.env_steps,
                });
            }
        }
    }

    fn progress_with(&self, metrics: &Metrics, episodes: Vec<EpisodeSummary>) -> Progress {
        let mut means = metrics.means();
        means.insert("round".into(), self.counters.round as f32);
        means.insert("aggregate_steps".into(), self.obs.len() as f32);
        means.insert("expert_labelled_steps".into(), (self.counters.demo_steps + self.counters.labelled_steps) as f32);
        Progress { episodes, metrics: means, ..self.progress() }
    }
}

fn expert_is_automatic(kind: ExpertKind) -> bool {
    kind != ExpertKind::Human
}

/// Equal actions: discrete the same, continuous within 0.1 on each axis (the engines' dead zone
/// is wider).
fn same_action(a: &Action, b: &Action) -> bool {
    match (a, b) {
        (Action::Discrete(x), Action::Discrete(y)) => x == y,
        (Action::Continuous(x), Action::Continuous(y)) => x.iter().zip(y).all(|(p, q)| (p - q).abs() <= 0.1),
        _ => false,
    }
}

impl Agent for Dagger {
    fn identity(&self) -> Identity<'_> {
        Identity { name: AGENT, config: &self.config, env: &self.env_config }
    }

    /// `budget` counts gradient updates; a chunk also ends after flying one training episode.
    fn train_for(&mut self, budget: u64) -> Result<Progress, AgentError> {
        self.diverged.check()?;
        let mut metrics = Metrics::default();
        let mut episodes = Vec::new();
        let mut done = 0u64;
        while done < budget && !self.finished {
            if self.counters.fit_left > 0 {
                let step = self.cloner.step(&mut self.rng).map_err(|e| self.diverged.network_error(self.counters.updates + 1, e))?;
                metrics.add("loss", step.loss);
                self.counters.fit_left -= 1;
                self.counters.updates += 1;
                done += 1;
                if self.counters.fit_left == 0 {
                    // A round's policy is complete: a natural point to evaluate it.
                    break;
                }
            } else if self.counters.round < self.counters.planned_rounds && expert_is_automatic(self.config.expert) {
                if self.counters.flown < self.config.episodes_per_iteration {
                    // A flight adds at most the env's time limit in steps.
                    if self.obs.len().saturating_add(self.env_config.max_episode_steps as usize) > self.config.max_aggregate_steps {
                        return Err(AgentError::Unsupported(format!(
                            "the aggregate is full ({} steps, max_aggregate_steps {})",
                            self.obs.len(),
                            self.config.max_aggregate_steps
                        )));
                    }
                    episodes.push(self.fly_episode(&mut metrics)?);
                    self.counters.flown += 1;
                    break;
                }
                metrics.add("beta", self.beta() as f32);
                self.start_round()?;
            } else {
                self.finished = true;
            }
        }
        Ok(self.progress_with(&metrics, episodes))
    }

    fn progress(&self) -> Progress {
        let total = (1 + self.counters.planned_rounds as u64) * self.config.updates_per_iteration;
        Progress {
            learning_rate: self.config.learning_rate,
            finished: self.finished,
            ..Progress::of_updates(self.counters.updates, total.max(self.counters.updates), self.counters.env_steps)
        }
    }

    fn weights(&self) -> &crate::nn::ParamSet {
        self.cloner.params()
    }

    /// The learner's own action, sampled with an RNG apart from training's.
    fn act(&mut self, obs: &Obs, greedy: bool) -> Result<Action, AgentError> {
        self.cloner.act(obs, greedy, &mut self.act_rng)
    }

    fn policy_view(&self, obs: &Obs) -> Result<PolicyView, AgentError> {
        self.cloner.policy_view(obs)
    }

    fn corrections(&mut self) -> Option<&mut dyn Corrections> {
        Some(self)
    }

    /// State tensors: the aggregate `state.aggregate.{obs,actions}`, the fit's
    /// `state.adam.policy.*` and epoch order `state.order`, and a policy expert's checkpoint
    /// `state.expert` (see `StateWriter::bytes`); JSON: its `Record`. A flight is flown whole
    /// inside one chunk, so no episode is in flight between chunks.
    fn write_state(&self, w: &mut StateWriter) -> Result<(), AgentError> {
        w.floats("aggregate.obs", &[self.obs.len(), crate::env::OBS_DIM], &state::obs_rows(&self.obs));
        w.action_rows("aggregate.actions", &self.labels);
        self.cloner.write_state(w);
        if let Expert::Policy(expert) = &self.expert {
            w.bytes("expert", &expert.save()?);
        }
        let counters = DaggerCounters { fitted_on: self.cloner.data_len(), cursor: self.cloner.cursor(), ..self.counters };
        let policy_expert = matches!(self.expert, Expert::Policy(_));
        let (rng, act_rng, finished, diverged) = (self.rng.clone(), self.act_rng.clone(), self.finished, self.diverged.clone());
        w.record(&Record { policy_expert, rng, act_rng, counters, finished, diverged });
        Ok(())
    }

    fn read_state(&mut self, r: &StateReader) -> Result<(), AgentError> {
        let labels = r.action_rows("aggregate.actions", self.space.is_continuous())?;
        let obs = state::rows_obs(&r.floats("aggregate.obs", &[labels.len(), crate::env::OBS_DIM])?);
        let Record { policy_expert, rng, act_rng, counters: c, finished, diverged } = r.record()?;
        let fitted_on = c.fitted_on;
        if fitted_on > obs.len() || obs.len() > self.config.max_aggregate_steps {
            return Err(AgentError::Unsupported(format!(
                "the saved fit trains on {fitted_on} of {} aggregate steps (max_aggregate_steps {})",
                obs.len(),
                self.config.max_aggregate_steps
            )));
        }
        // The fit's data is the aggregate as it stood when the round began.
        let data = Labelled::new(self.space, obs[..fitted_on].iter().zip(&labels[..fitted_on]))?;
        self.cloner.read_state(r, data, c.cursor)?;
        if policy_expert {
            let expert = super::load_agent(&r.bytes("expert")?, None)?;
            self.expert = Expert::Policy(expert);
        }
        (self.obs, self.labels) = (obs, labels);
        (self.rng, self.act_rng, self.finished, self.diverged) = (rng, act_rng, finished, diverged);
        self.counters = c;
        Ok(())
    }
}

/// What DAgger's training state holds beside its tensors, by name.
#[derive(Serialize, Deserialize)]
struct Record {
    /// Whether the expert is a policy checkpoint, saved as `state.expert`.
    policy_expert: bool,
    rng: Rng,
    act_rng: Rng,
    counters: DaggerCounters,
    finished: bool,
    diverged: DivergenceGuard,
}

/// DAgger's counters, saved whole in its training state. Files saved before the counters had names
/// hold them as an array in this order.
#[derive(Clone, Copy, Serialize, Deserialize)]
struct DaggerCounters {
    /// Rounds begun after the BC start, and rounds planned (automatic: `iterations`, plus one per
    /// `aggregate` call).
    round: usize,
    planned_rounds: usize,
    /// Updates left in the current round's fit, and flights flown in this round's collection.
    fit_left: u64,
    flown: usize,
    updates: u64,
    env_steps: u64,
    /// Steps labelled by the expert or a person after the demonstrations.
    labelled_steps: u64,
    demo_steps: u64,
    /// The aggregate steps the round's fit trains on (the aggregate as the round began) and the
    /// position in the fit's epoch: the cloner keeps them while training, they are filled in here
    /// when the state is saved.
    fitted_on: usize,
    cursor: usize,
}

impl Corrections for Dagger {
    fn aggregate(&mut self, flights: &Demonstrations) -> Result<usize, AgentError> {
        Dagger::aggregate(self, flights)
    }

    fn set_expert_checkpoint(&mut self, bytes: &[u8]) -> Result<(), AgentError> {
        Dagger::set_expert_checkpoint(self, bytes)
    }
}
