//! Generative Adversarial Imitation Learning (Ho & Ermon 2016, Algorithm 1 of the paper, the seed's
//! Algorithm 2).
//!
//! ```text
//! expert pairs (s, a) from the demonstrations (their human and expert steps, never a policy's)
//! optionally (bc_init): pi <- Behavioural Cloning on the expert pairs            (agents::bc)
//! repeat:
//!     collect:        run pi in the envs for one PPO rollout               (Ppo::collect)
//!     discriminator:  for disc_epochs, over minibatches of policy pairs and as many expert pairs:
//!                         L_D = -mean log D(s_E, a_E) - mean log(1 - D(s_pi, a_pi))
//!                     where D(s, a) = sigmoid(f(s, onehot(a))) = P(pair is the expert's)
//!     reward:         r_t = log D - log(1 - D) = f(s_t, a_t)          (default, `logit`)
//!                  or r_t = -log(1 - D) = softplus(f(s_t, a_t))        (`survival_bonus`)
//!     generator:      one PPO update on r_t                                (Ppo::update)
//! ```
//!
//! The generator is the crate's PPO, not a copy: GAIL drives its collect/update split. A PPO
//! rollout carries no rewards (see `agents::Rollout`); the env's rewards stay private inside
//! `Ppo`, and the only rewards `Ppo::update` receives here are the discriminator's. So the
//! environment's reward cannot reach GAIL's update; it reaches only the episode summaries
//! (`EpisodeSummary::ret`) that are logged for the learning curve. The BC pre-training sees only
//! the demonstrations' (s, a) pairs, never a reward either.
//!
//! # Which reward, and why the BC start
//! The reward is the discriminator's logit f = log D - log(1 - D) (as in AIRL): its sum over an
//! episode estimates log(rho_expert / rho_pi), and it has no sign of its own. The two classic
//! forms do: `-log(1 - D)` is always positive, so every step alive pays and hovering until the
//! time limit beats the expert's landing (a landing at rest ends the episode, and with it the
//! pay); `log D` is always negative, so ending the episode early, i.e. crashing, pays. In
//! LunarLander, where the expert's own episodes end on a landing, both biases point away from
//! imitation; the logit's does not.
//!
//! From a random policy neither reward reached 200 in 1.5M steps (the measurements are in the
//! README, "Benchmark"): the policy has to stumble on landings before the discriminator can tell
//! it what a good one looks like. So by default (`bc_init: true`) the generator's actor starts
//! from BC on the same demonstrations (the critic starts fresh), a common way to cut GAIL's
//! sample cost; GAIL's part is then to keep and refine a policy that already flies. Its score
//! swings between checkpoints, so train with `--eval-every` and `--keep-best` or `--stop-at 200`.
//!
//! Tensor names: PPO's (`actor.*`, `critic.*`, `actor.log_std`) and `discriminator.{i}.weight|bias`.

use candle_core::Tensor;
use serde::{Deserialize, Serialize};

use super::bc::{Bc, BcConfig};
use super::ppo::{Ppo, PpoConfig};
use super::rollout::ShardedRollout;
use super::hyperparams::{Hyperparameter, ParamType, hyperparameters};
use super::{Agent, AgentError, DivergenceGuard, Identity, Metrics, PolicyView, Progress};
use super::state::{self, StateReader, StateWriter};
use crate::demos::{ActionSpace, Demonstrations};
use crate::env::{self, Action, CONT_ACTION_DIM, N_DISCRETE_ACTIONS, OBS_DIM, Obs};
use crate::nn::optim::{Adam, AdamConfig};
use crate::nn::{Activation, DEVICE, Mlp, ParamSet};
use crate::rng::Rng;

const AGENT: &str = "gail";

hyperparameters! {
    /// GAIL's hyperparameters: the generator's (PPO's) under `ppo`, the discriminator's beside them.
    pub struct GailConfig(agent = AGENT, budget = "ppo.total_steps") {
        ppo: PpoConfig = PpoConfig { total_steps: 1_500_000, ..PpoConfig::default() }, "the generator's hyperparameters (PPO's defaults, 1.5M env steps)", nested;
        disc_hidden: Vec<usize> = vec![64, 64], "hidden layer widths of the discriminator" .layers();
        disc_learning_rate: f64 = 3e-4, "the discriminator's step size" .above(0.0).tune_log(1e-5, 1e-2);
        disc_batch_size: usize = 512, "agent steps per discriminator minibatch (with as many demonstration steps)" .from(1.0).tune_among(&["32", "64", "128", "256"]);
        disc_epochs: usize = 1, "discriminator passes over each rollout" .from(1.0).tune_int(1, 10);
        /// See the module docs.
        reward: GailReward = GailReward::Logit, "what the generator is paid: the discriminator's logit, or -log(1 - D) (a bonus per step survived)";
        /// BC's defaults, with PPO's hidden sizes and activation, before the adversarial loop.
        bc_init: bool = true, "start the policy from Behavioural Cloning of the demonstrations";
    }
}

/// The generator's reward as a function of the discriminator.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GailReward {
    /// -log(1 - D) = softplus(f): always positive, so it pays for every step survived.
    SurvivalBonus,
    /// log D - log(1 - D) = f: no sign bias, so ending an episode (a landing at rest ends it) is
    /// not a loss of future pay in itself.
    Logit,
}

impl GailReward {
    fn of_logit(self, logit: f32) -> f32 {
        match self {
            GailReward::SurvivalBonus => softplus_scalar(logit),
            GailReward::Logit => logit,
        }
    }
}

impl Hyperparameter for GailReward {
    const TYPE: ParamType = ParamType::Choice;
    const CHOICES: &'static [&'static str] = &["logit", "survival_bonus"];
}

/// The discriminator f(s, a) -> logit of "expert", on the observation and a one-hot (discrete) or
/// raw (continuous) action.
pub struct Discriminator {
    net: Mlp,
    optimizer: Adam,
    space: ActionSpace,
}

impl Discriminator {
    pub fn new(space: ActionSpace, hidden: &[usize], learning_rate: f64, rng: &mut Rng) -> Result<Self, AgentError> {
        let action_features = if space.is_continuous() { CONT_ACTION_DIM } else { N_DISCRETE_ACTIONS };
        let mut sizes = vec![OBS_DIM + action_features];
        sizes.extend(hidden);
        sizes.push(1);
        let net = Mlp::new("discriminator", &sizes, Activation::Tanh, 1.0, rng)?;
        let optimizer = Adam::new(net.params().clone(), AdamConfig { lr: learning_rate, ..AdamConfig::default() });
        Ok(Self { net, optimizer, space })
    }

    pub fn params(&self) -> &ParamSet {
        self.net.params()
    }

    /// Rows of (obs, action features) for a batch of pairs.
    fn features<'a>(&self, pairs: impl IntoIterator<Item = (&'a Obs, &'a Action)>) -> Result<Tensor, AgentError> {
        let width = self.net.input_dim();
        let mut rows = Vec::new();
        for (o, a) in pairs {
            rows.extend_from_slice(o);
            match *a {
                Action::Discrete(d) => {
                    let mut one_hot = [0.0f32; N_DISCRETE_ACTIONS];
                    one_hot[d as usize] = 1.0;
                    rows.extend_from_slice(&one_hot);
                }
                Action::Continuous(c) => rows.extend(c.map(|v| v.clamp(-1.0, 1.0))),
            }
        }
        if rows.len() % width != 0 || (self.space.is_continuous() != (width == OBS_DIM + CONT_ACTION_DIM)) {
            return Err(AgentError::Unsupported("action kind does not match the discriminator".into()));
        }
        Ok(Tensor::from_vec(rows.clone(), (rows.len() / width, width), &DEVICE)?)
    }

    /// Logits f(s, a), one per pair.
    pub fn logits<'a>(&self, pairs: impl IntoIterator<Item = (&'a Obs, &'a Action)>) -> Result<Vec<f32>, AgentError> {
        let x = self.features(pairs)?;
        Ok(self.net.forward(&x)?.squeeze(1)?.to_vec1::<f32>()?)
    }

    /// One step on the binary cross-entropy of expert pairs (label 1) against policy pairs
    /// (label 0). Returns the loss.
    pub fn train_step<'a>(
        &mut self,
        expert: impl IntoIterator<Item = (&'a Obs, &'a Action)>,
        policy: impl IntoIterator<Item = (&'a Obs, &'a Action)>,
    ) -> Result<f32, AgentError> {
        let expert_logits = self.net.forward(&self.features(expert)?)?;
        let policy_logits = self.net.forward(&self.features(policy)?)?;
        // -log sigmoid(x) = softplus(-x) and -log(1 - sigmoid(x)) = softplus(x), written stably.
        let loss = (softplus(&expert_logits.neg()?)?.mean_all()? + softplus(&policy_logits)?.mean_all()?)?;
        let value = loss.to_scalar::<f32>()?;
        self.optimizer.backward_step(&loss)?;
        Ok(value)
    }

    /// GAIL's reward -log(1 - D(s, a)) = softplus(f(s, a)).
    pub fn rewards<'a>(&self, pairs: impl IntoIterator<Item = (&'a Obs, &'a Action)>) -> Result<Vec<f32>, AgentError> {
        Ok(self.logits(pairs)?.into_iter().map(softplus_scalar).collect())
    }
}

/// softplus(x) = max(x, 0) + ln(1 + e^-|x|), stable for large |x|.
fn softplus(x: &Tensor) -> candle_core::Result<Tensor> {
    x.relu()? + (x.abs()?.neg()?.exp()? + 1.0)?.log()?
}

fn softplus_scalar(x: f32) -> f32 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

pub struct Gail {
    config: GailConfig,
    generator: Ppo,
    discriminator: Discriminator,
    params: ParamSet,
    expert_obs: Vec<Obs>,
    expert_actions: Vec<Action>,
    rng: Rng,
    /// The BC clone being trained while `bc_init` is on and it has not finished.
    pretrain: Option<Bc>,
    /// The discriminator's: the generator's PPO and the BC start guard themselves.
    diverged: DivergenceGuard,
}

/// BC updates per `train_for` call while the generator is being pre-trained: about half a second
/// of work natively, so a browser worker keeps answering between chunks.
const PRETRAIN_UPDATES_PER_CALL: u64 = 400;

impl Gail {
    pub fn new(config: GailConfig, env_config: env::Config, demos: &Demonstrations, seed: u64) -> Result<Self, AgentError> {
        config.validate()?;
        // The expert pairs are the human and expert steps of included flights: a policy's own
        // steps in the set are not what the discriminator should call "expert".
        super::check_demonstrations("GAIL", &env_config, demos)?;
        let mut rng = Rng::new(seed);
        let generator = Ppo::new(config.ppo.clone(), env_config.clone(), rng.next_u64())?;
        let mut init_rng = rng.split();
        let discriminator =
            Discriminator::new(demos.action_space(), &config.disc_hidden, config.disc_learning_rate, &mut init_rng)?;
        let mut params = generator.params().clone();
        params.extend(discriminator.params());
        let (expert_obs, expert_actions) = demos.learnable_pairs().map(|(o, a)| (*o, *a)).unzip();
        let pretrain = if config.bc_init {
            let bc_config = BcConfig { hidden: config.ppo.hidden.clone(), activation: config.ppo.activation, ..BcConfig::default() };
            Some(Bc::new(bc_config, env_config, demos, rng.next_u64())?)
        } else {
            None
        };
        Ok(Self { config, generator, discriminator, params, expert_obs, expert_actions, rng, pretrain, diverged: DivergenceGuard::default() })
    }

    /// Copies the BC clone's policy into the generator's actor: both are the same MLP (PPO's
    /// sizes), so `policy.{i}` maps onto `actor.{i}`. For the discrete lander the logits mean the
    /// same in both; for the continuous one BC's pre-tanh output becomes the Gaussian mean, which
    /// the env clips to [-1, 1]: close to BC's tanh inside the range, equal at its ends.
    fn start_generator_from(&self, bc: &Bc) -> Result<(), AgentError> {
        for source in bc.policy_params().iter() {
            let name = source.name.replacen("policy.", "actor.", 1);
            let target = self
                .generator
                .params()
                .iter()
                .find(|p| p.name == name)
                .ok_or_else(|| AgentError::Unsupported(format!("the generator has no `{name}` for BC's weights")))?;
            target.var.set(source.var.as_tensor())?;
        }
        Ok(())
    }

    /// One chunk of the BC pre-training; hands the clone to the generator once it has finished.
    fn pretrain_chunk(&mut self, budget: u64) -> Result<Progress, AgentError> {
        let Some(bc) = self.pretrain.as_mut() else { return Ok(self.progress()) };
        let bc_progress = bc.train_for(budget.clamp(1, PRETRAIN_UPDATES_PER_CALL))?;
        if bc_progress.finished {
            let bc = self.pretrain.take().expect("checked above");
            self.start_generator_from(&bc)?;
        }
        let metrics = bc_progress.metrics.into_iter().map(|(k, v)| (format!("bc_{k}"), v)).collect();
        Ok(Progress { metrics, ..self.progress() })
    }

    pub fn discriminator(&self) -> &Discriminator {
        &self.discriminator
    }

    /// Trains the discriminator on the full rollout, then updates the generator on its reward.
    fn adversarial_update(&mut self, metrics: &mut Metrics) -> Result<(), AgentError> {
        let rollout = self.generator.rollout();
        let n = rollout.len();
        let batch = self.config.disc_batch_size.min(n);
        for _ in 0..self.config.disc_epochs {
            let order = super::permutation(n, &mut self.rng);
            for chunk in order.chunks(batch) {
                let expert_idx: Vec<usize> =
                    (0..chunk.len()).map(|_| self.rng.below(self.expert_obs.len() as u64) as usize).collect();
                let loss = self
                    .discriminator
                    .train_step(
                        expert_idx.iter().map(|&i| (&self.expert_obs[i], &self.expert_actions[i])),
                        chunk.iter().map(|&i| (&rollout.obs[i], &rollout.actions[i])),
                    )
                    .map_err(|e| match e {
                        // Refused before the discriminator changed: it stays as after its last finite step.
                        AgentError::Nn(crate::nn::NnError::NonFinite { what }) => {
                            self.diverged.trip(self.generator.progress().updates + 1, format!("the discriminator's {what}"))
                        }
                        other => other,
                    })?;
                metrics.add("disc_loss", loss);
            }
        }
        let logits = self.discriminator.logits(rollout.obs.iter().zip(&rollout.actions))?;
        let policy_fooled = logits.iter().filter(|&&l| l > 0.0).count() as f32 / n as f32;
        // Accuracy on as many demonstration pairs (the first ones: no draw from the training RNG).
        let m = n.min(self.expert_obs.len());
        let expert_logits = self.discriminator.logits(self.expert_obs[..m].iter().zip(&self.expert_actions[..m]))?;
        let expert_right = expert_logits.iter().filter(|&&l| l > 0.0).count() as f32 / m.max(1) as f32;
        metrics.add("disc_accuracy", 0.5 * (expert_right + 1.0 - policy_fooled));
        let rewards: Vec<f32> = logits.into_iter().map(|l| self.config.reward.of_logit(l)).collect();
        metrics.add("gail_reward", rewards.iter().sum::<f32>() / n as f32);
        metrics.add("disc_policy_as_expert", policy_fooled);
        // The generator's update under the names PPO reports it with (written once, in UpdateStats).
        for (name, value) in self.generator.update(&rewards)?.metrics() {
            metrics.add(name, value);
        }
        Ok(())
    }
}

impl Agent for Gail {
    fn identity(&self) -> Identity<'_> {
        Identity { name: AGENT, config: &self.config, env: self.generator.env_config() }
    }

    /// `budget` counts env steps; a rollout that fills up is followed by its whole update. While
    /// the BC pre-training runs (`bc_init`), a call does at most `PRETRAIN_UPDATES_PER_CALL` BC
    /// updates instead and takes no env step.
    fn train_for(&mut self, budget: u64) -> Result<Progress, AgentError> {
        self.diverged.check()?;
        if self.pretrain.is_some() {
            return self.pretrain_chunk(budget);
        }
        let mut episodes = Vec::new();
        let mut metrics = Metrics::default();
        let start = self.generator.env_steps();
        while !self.generator.progress().finished && (self.generator.env_steps() == start || self.generator.env_steps() - start < budget) {
            let left = budget.saturating_sub(self.generator.env_steps() - start);
            // Episode summaries carry the env's return: logged, never learned from.
            episodes.extend(self.generator.collect(left)?);
            if self.generator.rollout().is_full() {
                self.adversarial_update(&mut metrics)?;
            }
        }
        Ok(Progress { episodes, metrics: metrics.means(), ..self.progress() })
    }

    fn progress(&self) -> Progress {
        self.generator.progress()
    }

    fn act(&mut self, obs: &Obs, greedy: bool) -> Result<Action, AgentError> {
        self.generator.act(obs, greedy)
    }

    fn policy_view(&self, obs: &Obs) -> Result<PolicyView, AgentError> {
        self.generator.policy_view(obs)
    }

    fn weights(&self) -> &crate::nn::ParamSet {
        &self.params
    }

    /// The generator's, once the BC pre-training (which takes no env step) is over.
    fn sharded_rollout(&mut self) -> Option<ShardedRollout<'_>> {
        if self.pretrain.is_some() { None } else { self.generator.sharded_rollout() }
    }

    fn loaded(&mut self) -> Result<(), AgentError> {
        // The loaded actor already holds whatever pre-training its run did.
        self.pretrain = None;
        Ok(())
    }

    /// State tensors: the generator's PPO state under `state.generator.` (see `agents::ppo`),
    /// `state.adam.discriminator.{m,v}.*`, the expert pairs `state.expert.{obs,actions}` (so the
    /// demonstrations are not needed again), and while the BC start runs its state under
    /// `state.bc_init.` with its weights as `state.bc_init.weights.policy.*`; JSON: its
    /// `Record`, and the nested learners' keys.
    fn write_state(&self, w: &mut StateWriter) -> Result<(), AgentError> {
        w.nested("generator", |w| self.generator.write_state(w))?;
        w.adam("discriminator", &self.discriminator.optimizer, self.discriminator.params());
        w.floats("expert.obs", &[self.expert_obs.len(), OBS_DIM], &state::obs_rows(&self.expert_obs));
        w.action_rows("expert.actions", &self.expert_actions);
        w.record(&Record { rng: self.rng.clone(), bc_init: self.pretrain.is_some(), diverged: self.diverged.clone() });
        if let Some(bc) = &self.pretrain {
            w.nested("bc_init", |w| {
                w.params("weights", bc.policy_params())?;
                bc.write_state(w)
            })?;
        }
        Ok(())
    }

    fn read_state(&mut self, r: &StateReader) -> Result<(), AgentError> {
        r.nested("generator", |r| self.generator.read_state(r))?;
        r.adam("discriminator", &mut self.discriminator.optimizer, self.discriminator.net.params())?;
        let actions = r.action_rows("expert.actions", self.discriminator.space.is_continuous())?;
        if actions.is_empty() {
            return Err(AgentError::Unsupported("the saved state holds no expert pairs".into()));
        }
        self.expert_obs = state::rows_obs(&r.floats("expert.obs", &[actions.len(), OBS_DIM])?);
        self.expert_actions = actions;
        let Record { rng, bc_init, diverged } = r.record()?;
        (self.rng, self.diverged) = (rng, diverged);
        match (bc_init, self.pretrain.as_mut()) {
            (false, _) => self.pretrain = None,
            (true, Some(bc)) => r.nested("bc_init", |r| {
                r.params("weights", bc.policy_params())?;
                bc.read_state(r)
            })?,
            (true, None) => return Err(AgentError::Unsupported("the state is mid BC start, but bc_init is off".into())),
        }
        Ok(())
    }
}

/// What GAIL's training state holds beside its tensors and nested learners, by name.
#[derive(Serialize, Deserialize)]
struct Record {
    rng: Rng,
    /// Whether the BC start is still running.
    bc_init: bool,
    /// The discriminator's guard (absent from files saved before GAIL had one: not diverged).
    #[serde(default)]
    diverged: DivergenceGuard,
}
