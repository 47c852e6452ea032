//! Behavioural Cloning: supervised learning of the expert's action from the observation.
//!
//! It learns from the human and expert steps of the included flights only
//! (`Demonstrations::learnable_pairs`): a policy's own steps in a dataset (a flight a person took
//! over, say) are what was being corrected, not something to imitate. The fitting itself is a
//! [`Cloner`], which DAgger shares.
//!
//! Discrete actions: cross-entropy on the policy's logits. Continuous actions: mean squared error
//! between tanh(output) and the recorded action (the recorded actions live in [-1, 1]).
//! Minibatches are drawn from a shuffled epoch over the training episodes' steps; after every
//! epoch the loss on held-out *episodes* is measured, the best weights kept, and training stops
//! once the validation loss has not improved for `patience` epochs (the best weights are then
//! restored).

use candle_core::Tensor;

use serde::{Deserialize, Serialize};

use super::{Agent, AgentError, DivergenceGuard, Identity, PolicyView, Progress};
use super::hyperparams::hyperparameters;
use crate::demos::{ActionSpace, Demonstrations};
use crate::env::{self, Action, CONT_ACTION_DIM, N_DISCRETE_ACTIONS, OBS_DIM, Obs};
use crate::nn::optim::{Adam, AdamConfig};
use crate::nn::{Activation, DEVICE, Mlp, NnError, categorical};
use super::state::{self, StateReader, StateWriter};
use crate::rng::Rng;

const AGENT: &str = "bc";

hyperparameters! {
    /// Hyperparameters; what the defaults and cheaper settings score, natively and in wasm, is in
    /// the README ("Benchmark").
    ///
    /// Tensor names of the checkpoint: `policy.{i}.weight|bias`.
    pub struct BcConfig(agent = AGENT) {
        hidden: Vec<usize> = vec![64, 64], "hidden layer widths of the policy, e.g. 64, 64" .layers().tune_among(&["[64, 64]", "[256, 256]"]);
        activation: Activation = Activation::Tanh, "non-linearity between layers";
        /// Adam's.
        learning_rate: f64 = 1e-3, "size of each gradient step" .above(0.0).tune_log(1e-5, 1e-2);
        batch_size: usize = 128, "demonstration steps per gradient step" .from(1.0).tune_among(&["32", "64", "128", "256"]);
        /// For the validation loss and early stopping.
        validation_fraction: f64 = 0.1, "share of episodes held out to detect over-fitting" .from(0.0).to(0.95);
        patience: usize = 20, "epochs without a better validation loss before stopping" .from(0.0);
        max_epochs: usize = 100, "upper limit on passes over the demonstrations" .from(1.0);
    }
}

/// Observations and targets of labelled steps, as tensors.
pub struct Labelled {
    obs: Tensor,
    target: Tensor,
    len: usize,
}

impl Labelled {
    /// `pairs` must all be of the `space` kind (a `Demonstrations` guarantees one kind per set).
    pub fn new<'a>(space: ActionSpace, pairs: impl Iterator<Item = (&'a Obs, &'a Action)>) -> Result<Self, AgentError> {
        let (obs, actions): (Vec<&Obs>, Vec<&Action>) = pairs.unzip();
        let len = obs.len();
        let obs = Tensor::from_vec(obs.into_iter().flatten().copied().collect::<Vec<f32>>(), (len, OBS_DIM), &DEVICE)?;
        let target = match space {
            ActionSpace::Discrete => {
                let a: Vec<u32> = actions.iter().filter_map(|a| if let Action::Discrete(d) = a { Some(*d as u32) } else { None }).collect();
                Tensor::from_vec(a, len, &DEVICE)
            }
            ActionSpace::Continuous => {
                let a: Vec<f32> =
                    actions.iter().filter_map(|a| if let Action::Continuous(c) = a { Some(*c) } else { None }).flatten().collect();
                Tensor::from_vec(a, (len, CONT_ACTION_DIM), &DEVICE)
            }
        };
        // A wrong-kind action leaves the target short, which `from_vec` refuses.
        let target = target.map_err(|_| AgentError::Unsupported("labelled actions of the wrong kind".into()))?;
        Ok(Self { obs, target, len })
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

impl Labelled {
    /// As `state.<key>.obs` rows and `state.<key>.actions` (see `StateWriter::actions`).
    fn save(&self, w: &mut StateWriter, key: &str, space: ActionSpace) -> Result<(), AgentError> {
        let obs: Vec<f32> = self.obs.flatten_all()?.to_vec1()?;
        let actions: Vec<Action> = match space {
            ActionSpace::Discrete => self.target.to_vec1::<u32>()?.into_iter().map(|a| Action::Discrete(a as u8)).collect(),
            ActionSpace::Continuous => self.target.to_vec2::<f32>()?.into_iter().map(|a| Action::Continuous([a[0], a[1]])).collect(),
        };
        w.floats(&format!("{key}.obs"), &[self.len, OBS_DIM], &obs);
        w.action_rows(&format!("{key}.actions"), &actions);
        Ok(())
    }

    fn restore(r: &StateReader, key: &str, space: ActionSpace) -> Result<Self, AgentError> {
        let actions = r.action_rows(&format!("{key}.actions"), space.is_continuous())?;
        let obs = state::rows_obs(&r.floats(&format!("{key}.obs"), &[actions.len(), OBS_DIM])?);
        Labelled::new(space, obs.iter().zip(&actions))
    }
}

/// The supervised core that BC and DAgger share: a policy network fitted to labelled steps by
/// minibatches of shuffled epochs. Cross-entropy on the logits (discrete) or the mean squared
/// error of tanh(output) (continuous). The caller owns the RNG, so each learner keeps its own
/// random stream.
pub struct Cloner {
    space: ActionSpace,
    policy: Mlp,
    optimizer: Adam,
    batch_size: usize,
    data: Labelled,
    order: Vec<u32>,
    cursor: usize,
}

/// One minibatch step of a [`Cloner`].
pub struct FitStep {
    pub loss: f32,
    /// The step finished a pass over the data.
    pub epoch_end: bool,
}

impl Cloner {
    /// A fresh `OBS_DIM -> hidden -> actions` policy with no data yet.
    pub fn new(
        space: ActionSpace,
        hidden: &[usize],
        activation: Activation,
        learning_rate: f64,
        batch_size: usize,
        init_rng: &mut Rng,
    ) -> Result<Self, AgentError> {
        let out = if space.is_continuous() { CONT_ACTION_DIM } else { N_DISCRETE_ACTIONS };
        let mut sizes = vec![OBS_DIM];
        sizes.extend(hidden);
        sizes.push(out);
        let policy = Mlp::new("policy", &sizes, activation, 0.01, init_rng)?;
        let optimizer = Adam::new(policy.params().clone(), AdamConfig { lr: learning_rate, ..AdamConfig::default() });
        let data = Labelled::new(space, std::iter::empty())?;
        Ok(Self { space, policy, optimizer, batch_size, data, order: Vec::new(), cursor: 0 })
    }

    /// Trains on `data` from now on, starting a new epoch (the weights and Adam's moments stay:
    /// DAgger warm-starts each round from the last).
    pub fn set_data(&mut self, data: Labelled) {
        self.order = (0..data.len as u32).collect();
        self.cursor = data.len; // forces a shuffle before the first batch
        self.data = data;
    }

    pub fn data_len(&self) -> usize {
        self.data.len
    }

    /// Steps of the current epoch already trained on.
    pub fn cursor(&self) -> usize {
        self.cursor
    }

    pub fn params(&self) -> &crate::nn::ParamSet {
        self.policy.params()
    }

    pub fn loss(&self, data: &Labelled) -> candle_core::Result<Tensor> {
        let out = self.policy.forward(&data.obs)?;
        self.loss_of(&out, &data.target)
    }

    fn loss_of(&self, out: &Tensor, target: &Tensor) -> candle_core::Result<Tensor> {
        match self.space {
            ActionSpace::Discrete => candle_nn::loss::cross_entropy(out, target),
            ActionSpace::Continuous => candle_nn::loss::mse(&out.tanh()?, target),
        }
    }

    /// One gradient step on the next minibatch, shuffling (with `rng`) at each epoch's start. A
    /// non-finite loss or gradient is refused before the weights change (`NnError::NonFinite`).
    pub fn step(&mut self, rng: &mut Rng) -> Result<FitStep, NnError> {
        if self.data.len == 0 {
            return Err(NnError::Shape("no labelled steps to fit".into()));
        }
        if self.cursor >= self.data.len {
            for i in (1..self.order.len()).rev() {
                let j = rng.below(i as u64 + 1) as usize;
                self.order.swap(i, j);
            }
            self.cursor = 0;
        }
        let end = (self.cursor + self.batch_size).min(self.data.len);
        let idx = Tensor::from_slice(&self.order[self.cursor..end], end - self.cursor, &DEVICE)?;
        self.cursor = end;
        let out = self.policy.forward(&self.data.obs.index_select(&idx, 0)?)?;
        let loss = self.loss_of(&out, &self.data.target.index_select(&idx, 0)?)?;
        let value = loss.to_scalar::<f32>()?;
        // Adam refuses non-finite losses and gradients before touching the weights.
        self.optimizer.backward_step(&loss)?;
        Ok(FitStep { loss: value, epoch_end: self.cursor >= self.data.len })
    }

    /// Passes over the data per `batch_size` updates, rounded up.
    pub fn batches_per_epoch(&self) -> u64 {
        self.data.len.div_ceil(self.batch_size) as u64
    }

    /// Greedy: the most likely action (discrete) or the predicted action (continuous); sampled
    /// (discrete only) with `rng`.
    pub fn act(&self, obs: &Obs, greedy: bool, rng: &mut Rng) -> Result<Action, AgentError> {
        let out = self.policy.forward_rows(obs)?.remove(0);
        Ok(match self.space {
            ActionSpace::Discrete if greedy => Action::Discrete(categorical::argmax(&out) as u8),
            ActionSpace::Discrete => Action::Discrete(categorical::sample(&categorical::probs(&out), rng) as u8),
            ActionSpace::Continuous => Action::Continuous([out[0].tanh(), out[1].tanh()]),
        })
    }

    pub fn policy_view(&self, obs: &Obs) -> Result<PolicyView, AgentError> {
        let out = self.policy.forward_rows(obs)?.remove(0);
        Ok(match self.space {
            ActionSpace::Discrete => PolicyView::of_logits(&out, None),
            ActionSpace::Continuous => {
                let mean: Vec<f32> = out.iter().map(|v| v.tanh()).collect();
                PolicyView {
                    action: Action::Continuous([mean[0], mean[1]]),
                    q_values: None,
                    action_probs: None,
                    action_mean: Some(mean),
                    action_std: None,
                    value: None,
                }
            }
        })
    }

    /// Copies of the weights, to restore later.
    pub fn snapshot(&self) -> candle_core::Result<Vec<Tensor>> {
        self.policy.params().iter().map(|p| p.var.as_tensor().copy()).collect()
    }

    pub fn restore(&self, weights: &[Tensor]) -> candle_core::Result<()> {
        for (p, w) in self.policy.params().iter().zip(weights) {
            p.var.set(w)?;
        }
        Ok(())
    }
}

pub struct Bc {
    config: BcConfig,
    env_config: env::Config,
    cloner: Cloner,
    validation: Option<Labelled>,
    rng: Rng,
    epoch: usize,
    updates: u64,
    epoch_loss_sum: f64,
    epoch_batches: usize,
    last_train_loss: Option<f32>,
    last_validation_loss: Option<f32>,
    /// Best validation loss so far and the weights that reached it.
    best: Option<(f32, Vec<Tensor>)>,
    epochs_since_best: usize,
    finished: bool,
    diverged: DivergenceGuard,
}

impl Bc {
    /// Splits `demos` by episode into training and validation sets and builds the policy. Only
    /// the human and expert steps of included episodes are learned from
    /// (`Demonstrations::learnable_pairs`): a policy's own steps are never imitated.
    pub fn new(config: BcConfig, env_config: env::Config, demos: &Demonstrations, seed: u64) -> Result<Self, AgentError> {
        config.validate()?;
        env_config.validate()?;
        super::check_demonstrations("BC", &env_config, demos)?;
        let mut rng = Rng::new(seed);
        let mut init_rng = rng.split();
        let (train, validation) = demos
            .split(config.validation_fraction as f32, rng.next_u64())
            .map_err(|e| AgentError::Unsupported(e.to_string()))?;
        let space = demos.action_space();
        // Held-out episodes may hold every learnable step (the others being policy flights):
        // then train on all of them, without early stopping.
        let (train, validation) = if train.learnable_steps() == 0 { (demos.clone(), None) } else { (train, Some(validation)) };
        let validation = match validation {
            Some(v) if v.learnable_steps() > 0 => Some(Labelled::new(space, v.learnable_pairs())?),
            _ => None,
        };
        let mut cloner =
            Cloner::new(space, &config.hidden, config.activation, config.learning_rate, config.batch_size, &mut init_rng)?;
        cloner.set_data(Labelled::new(space, train.learnable_pairs())?);
        Ok(Self {
            config,
            env_config,
            cloner,
            validation,
            rng,
            epoch: 0,
            updates: 0,
            epoch_loss_sum: 0.0,
            epoch_batches: 0,
            last_train_loss: None,
            last_validation_loss: None,
            best: None,
            epochs_since_best: 0,
            finished: false,
            diverged: super::DivergenceGuard::default(),
        })
    }

    pub fn config(&self) -> &BcConfig {
        &self.config
    }

    pub fn epoch(&self) -> usize {
        self.epoch
    }

    pub fn validation_loss(&self) -> Option<f32> {
        self.last_validation_loss
    }

    /// The policy's weights (`policy.{i}.weight|bias`), e.g. to start another learner from them.
    pub fn policy_params(&self) -> &crate::nn::ParamSet {
        self.cloner.params()
    }

    fn gradient_step(&mut self) -> Result<(), AgentError> {
        let step = self.cloner.step(&mut self.rng).map_err(|e| self.diverge(e))?;
        self.updates += 1;
        self.epoch_loss_sum += step.loss as f64;
        self.epoch_batches += 1;
        if step.epoch_end {
            self.end_epoch()?;
        }
        Ok(())
    }

    fn end_epoch(&mut self) -> Result<(), AgentError> {
        self.epoch += 1;
        self.last_train_loss = Some((self.epoch_loss_sum / self.epoch_batches.max(1) as f64) as f32);
        self.epoch_loss_sum = 0.0;
        self.epoch_batches = 0;
        if let Some(val) = &self.validation {
            let v = self.cloner.loss(val)?.to_scalar::<f32>()?;
            if !v.is_finite() {
                return Err(self.diverge(NnError::NonFinite { what: "validation loss".into() }));
            }
            self.last_validation_loss = Some(v);
            if self.best.as_ref().is_none_or(|(b, _)| v < *b) {
                self.best = Some((v, self.cloner.snapshot()?));
                self.epochs_since_best = 0;
            } else {
                self.epochs_since_best += 1;
            }
        }
        if self.epochs_since_best >= self.config.patience || self.epoch >= self.config.max_epochs {
            self.finished = true;
            if let Some((_, weights)) = &self.best {
                self.cloner.restore(weights)?;
            }
        }
        Ok(())
    }

    fn diverge(&mut self, e: NnError) -> AgentError {
        self.diverged.network_error(self.updates + 1, e)
    }

    /// Trains until early stopping or `max_epochs`.
    pub fn train_to_end(&mut self) -> Result<Progress, AgentError> {
        while !self.finished {
            self.train_for(1000)?;
        }
        Ok(self.progress())
    }

    /// An upper bound of the updates left, for progress bars (early stopping may end sooner).
    fn total_updates(&self) -> u64 {
        if self.finished { self.updates } else { self.cloner.batches_per_epoch() * self.config.max_epochs as u64 }
    }
}

impl Agent for Bc {
    fn identity(&self) -> Identity<'_> {
        Identity { name: AGENT, config: &self.config, env: &self.env_config }
    }

    /// `budget` counts gradient updates: BC never steps the environment while training.
    fn train_for(&mut self, budget: u64) -> Result<Progress, AgentError> {
        self.diverged.check()?;
        let mut metrics = super::Metrics::default();
        let epoch_before = self.epoch;
        for _ in 0..budget {
            if self.finished {
                break;
            }
            self.gradient_step()?;
        }
        if self.epoch > epoch_before {
            if let Some(l) = self.last_train_loss {
                metrics.add("loss", l);
            }
            if let Some(v) = self.last_validation_loss {
                metrics.add("validation_loss", v);
            }
            if let Some((b, _)) = &self.best {
                metrics.add("best_validation_loss", *b);
            }
            metrics.add("epoch", self.epoch as f32);
        }
        Ok(Progress { metrics: metrics.means(), ..self.progress() })
    }

    fn progress(&self) -> Progress {
        Progress { learning_rate: self.config.learning_rate, finished: self.finished, ..Progress::of_updates(self.updates, self.total_updates(), 0) }
    }

    /// Greedy: the most likely action (discrete) or the predicted action (continuous). BC's policy
    /// is its prediction, so sampling differs only for discrete actions.
    fn act(&mut self, obs: &Obs, greedy: bool) -> Result<Action, AgentError> {
        self.cloner.act(obs, greedy, &mut self.rng)
    }

    fn policy_view(&self, obs: &Obs) -> Result<PolicyView, AgentError> {
        self.cloner.policy_view(obs)
    }

    fn weights(&self) -> &crate::nn::ParamSet {
        self.cloner.params()
    }

    /// State tensors: `state.adam.policy.*`, the training and validation steps
    /// `state.{train,validation}.{obs,actions}`, the epoch order `state.order`, the best weights so
    /// far `state.best.*`; JSON: its `Record`. The demonstrations themselves are not needed
    /// again. GAIL writes its BC start's state so, under `bc_init.`.
    fn write_state(&self, w: &mut StateWriter) -> Result<(), AgentError> {
        let c = &self.cloner;
        c.write_state(w);
        c.data.save(w, "train", c.space)?;
        if let Some(v) = &self.validation {
            v.save(w, "validation", c.space)?;
        }
        if let Some((_, weights)) = &self.best {
            for (p, t) in c.params().iter().zip(weights) {
                w.floats(&format!("best.{}", p.name), p.var.dims(), &t.flatten_all()?.to_vec1::<f32>()?);
            }
        }
        let (epoch, updates, epoch_batches, epochs_since_best) = (self.epoch, self.updates, self.epoch_batches, self.epochs_since_best);
        let bits = |v: Option<f32>| v.map(f32::to_bits);
        w.record(&Record {
            rng: self.rng.clone(),
            counters: BcCounters { cursor: c.cursor, epoch, updates, epoch_batches, epochs_since_best },
            losses: Losses {
                epoch_sum: self.epoch_loss_sum.to_bits(),
                train: bits(self.last_train_loss),
                validation: bits(self.last_validation_loss),
                best: bits(self.best.as_ref().map(|b| b.0)),
            },
            flags: Flags { validation: self.validation.is_some(), finished: self.finished },
            diverged: self.diverged.clone(),
        });
        Ok(())
    }

    fn read_state(&mut self, r: &StateReader) -> Result<(), AgentError> {
        let Record { rng, counters, losses, flags, diverged } = r.record()?;
        let space = self.cloner.space;
        let data = Labelled::restore(r, "train", space)?;
        self.validation = if flags.validation { Some(Labelled::restore(r, "validation", space)?) } else { None };
        let c = &mut self.cloner;
        c.read_state(r, data, counters.cursor)?;
        self.best = match losses.best {
            Some(b) => {
                let weights = c
                    .params()
                    .iter()
                    .map(|p| Ok(Tensor::from_vec(r.floats(&format!("best.{}", p.name), p.var.dims())?, p.var.dims(), &DEVICE)?))
                    .collect::<Result<Vec<_>, AgentError>>()?;
                Some((f32::from_bits(b), weights))
            }
            None => None,
        };
        self.rng = rng;
        let BcCounters { epoch, updates, epoch_batches, epochs_since_best, .. } = counters;
        (self.epoch, self.updates, self.epoch_batches, self.epochs_since_best) = (epoch, updates, epoch_batches, epochs_since_best);
        self.epoch_loss_sum = f64::from_bits(losses.epoch_sum);
        self.last_train_loss = losses.train.map(f32::from_bits);
        self.last_validation_loss = losses.validation.map(f32::from_bits);
        (self.finished, self.diverged) = (flags.finished, diverged);
        Ok(())
    }
}

/// What BC's training state holds beside its tensors, by name. Files saved before the fields
/// had names hold `counters`, `losses` and `flags` as arrays in this order.
#[derive(Serialize, Deserialize)]
struct Record {
    rng: Rng,
    counters: BcCounters,
    losses: Losses,
    flags: Flags,
    diverged: DivergenceGuard,
}

#[derive(Serialize, Deserialize)]
struct BcCounters {
    /// Position in the epoch's order.
    cursor: usize,
    epoch: usize,
    updates: u64,
    epoch_batches: usize,
    epochs_since_best: usize,
}

/// Bit patterns (f64 for the sum, f32 for the rest): early stopping compares these losses, and a
/// JSON round trip of floats is not exact.
#[derive(Serialize, Deserialize)]
struct Losses {
    /// The sum of this epoch's training losses so far.
    epoch_sum: u64,
    train: Option<u32>,
    validation: Option<u32>,
    best: Option<u32>,
}

#[derive(Serialize, Deserialize)]
struct Flags {
    /// Whether a validation set was split off.
    validation: bool,
    finished: bool,
}

impl Cloner {
    /// Adam's moments (`state.adam.policy.*`) and the epoch's order (`state.order`); the data and
    /// the position in the epoch are the owner's to save.
    pub(crate) fn write_state(&self, w: &mut StateWriter) {
        w.adam("policy", &self.optimizer, self.params());
        w.ints("order", &self.order.iter().map(|&i| i64::from(i)).collect::<Vec<_>>());
    }

    /// Trains on `data` again from `cursor` in the saved epoch order, with the saved moments.
    pub(crate) fn read_state(&mut self, r: &StateReader, data: Labelled, cursor: usize) -> Result<(), AgentError> {
        let order = r.ints("order", data.len)?;
        if order.iter().any(|&i| i < 0 || i as usize >= data.len) {
            return Err(AgentError::Unsupported("the saved epoch order indexes past the saved steps".into()));
        }
        r.adam("policy", &mut self.optimizer, self.policy.params())?;
        self.set_data(data);
        self.order = order.into_iter().map(|i| i as u32).collect();
        self.cursor = cursor.min(self.data.len);
        Ok(())
    }
}
