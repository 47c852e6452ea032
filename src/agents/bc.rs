//! Behavioural Cloning: supervised learning of the expert's action from the observation.
//!
//! Discrete actions: cross-entropy on the policy's logits. Continuous actions: mean squared error
//! between tanh(output) and the recorded action (the recorded actions live in [-1, 1]).
//! Minibatches are drawn from a shuffled epoch over the training episodes' steps; after every
//! epoch the loss on held-out *episodes* is measured, the best weights kept, and training stops
//! once the validation loss has not improved for `patience` epochs (the best weights are then
//! restored).

use candle_core::Tensor;
use serde::{Deserialize, Serialize};

use super::{Agent, AgentError, AgentKind, ConfigError, PolicyView, Progress, WorkUnit, check};
use crate::demos::{ActionSpace, Demonstrations};
use crate::env::{self, Action, CONT_ACTION_DIM, N_DISCRETE_ACTIONS, OBS_DIM, Obs};
use crate::nn::optim::{Adam, AdamConfig};
use crate::nn::{Activation, DEVICE, Mlp, NnError, categorical};
use crate::rng::Rng;

const AGENT: &str = "bc";

/// Hyperparameters. Measured natively (release, one thread) on 50 heuristic episodes, 100
/// evaluation episodes, expert mean 223.3: these defaults reach 218.4 (98%) after 13.4 s of
/// training; with `patience: 10` training stops at 7.4 s but at 194.3 (87%), the validation loss
/// still being noisy when it stops.
///
/// In wasm (`tests/bench/bc_wasm.mjs`, Node, release build, the page's chunks of 200 updates, the
/// 50 demonstration episodes' mean 220.9): 8100 updates (the 100-epoch cap; early stopping did
/// not trigger), 8.8 s of CPU time, 218.4 (99%). Its wall time was 32.6 s, on a 2-core machine
/// running about 14 busy processes; on an idle core wall time is about CPU time. Cheaper, with less
/// margin: `learning_rate: 0.002, max_epochs: 60` (60% of the updates) reached 209.0 (95%)
/// natively; `batch_size: 512, learning_rate: 0.003` 197.7 (89%), below the 90% bar.
///
/// Tensor names of the checkpoint: `policy.{i}.weight|bias`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BcConfig {
    /// Hidden layer widths of the policy MLP.
    pub hidden: Vec<usize>,
    pub activation: Activation,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Steps per gradient update.
    pub batch_size: usize,
    /// Share of episodes held out for the validation loss (and early stopping).
    pub validation_fraction: f64,
    /// Epochs without a better validation loss before training stops.
    pub patience: usize,
    /// Hard limit on epochs.
    pub max_epochs: usize,
}

impl Default for BcConfig {
    fn default() -> Self {
        Self {
            hidden: vec![64, 64],
            activation: Activation::Tanh,
            learning_rate: 1e-3,
            batch_size: 128,
            validation_fraction: 0.1,
            patience: 20,
            max_epochs: 100,
        }
    }
}

impl BcConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check::hidden(AGENT, "hidden", &self.hidden)?;
        check::positive(AGENT, "learning_rate", self.learning_rate)?;
        check::non_zero(AGENT, "batch_size", self.batch_size as u64)?;
        check::in_range(AGENT, "validation_fraction", self.validation_fraction, 0.0, 0.95)?;
        check::non_zero(AGENT, "max_epochs", self.max_epochs as u64)?;
        Ok(())
    }
}

/// Observations and targets of one split, as tensors.
struct Split {
    obs: Tensor,
    target: Tensor,
    len: usize,
}

impl Split {
    fn new(demos: &Demonstrations) -> Result<Self, AgentError> {
        let len = demos.n_steps();
        let obs: Vec<f32> = demos.pairs().flat_map(|(o, _)| *o).collect();
        let obs = Tensor::from_vec(obs, (len, OBS_DIM), &DEVICE)?;
        // Demonstrations guarantees one action kind per dataset, so the other arm never matches.
        let target = match demos.action_space() {
            ActionSpace::Discrete => {
                let a: Vec<u32> =
                    demos.pairs().filter_map(|(_, a)| if let Action::Discrete(d) = a { Some(*d as u32) } else { None }).collect();
                Tensor::from_vec(a, len, &DEVICE)?
            }
            ActionSpace::Continuous => {
                let a: Vec<f32> =
                    demos.pairs().filter_map(|(_, a)| if let Action::Continuous(c) = a { Some(*c) } else { None }).flatten().collect();
                Tensor::from_vec(a, (len, CONT_ACTION_DIM), &DEVICE)?
            }
        };
        Ok(Self { obs, target, len })
    }
}

pub struct Bc {
    config: BcConfig,
    env_config: env::Config,
    space: ActionSpace,
    policy: Mlp,
    optimizer: Adam,
    train: Split,
    validation: Option<Split>,
    rng: Rng,
    order: Vec<u32>,
    cursor: usize,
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
    diverged: super::DivergenceGuard,
}

impl Bc {
    /// Splits `demos` by episode into training and validation sets and builds the policy.
    pub fn new(config: BcConfig, env_config: env::Config, demos: &Demonstrations, seed: u64) -> Result<Self, AgentError> {
        config.validate()?;
        env_config.validate()?;
        if ActionSpace::of(&env_config) != demos.action_space() {
            return Err(AgentError::Unsupported(format!(
                "the demonstrations are {:?} but the environment is {:?}",
                demos.action_space(),
                ActionSpace::of(&env_config)
            )));
        }
        if demos.n_steps() == 0 {
            return Err(AgentError::Unsupported("BC needs demonstrations with at least one step".into()));
        }
        let mut rng = Rng::new(seed);
        let mut init_rng = rng.split();
        let (train, validation) = demos
            .split(config.validation_fraction as f32, rng.next_u64())
            .map_err(|e| AgentError::Unsupported(e.to_string()))?;
        let train = Split::new(&train)?;
        let validation = if validation.is_empty() { None } else { Some(Split::new(&validation)?) };
        let space = demos.action_space();
        let out = if space.is_continuous() { CONT_ACTION_DIM } else { N_DISCRETE_ACTIONS };
        let mut sizes = vec![OBS_DIM];
        sizes.extend(&config.hidden);
        sizes.push(out);
        let policy = Mlp::new("policy", &sizes, config.activation, 0.01, &mut init_rng)?;
        let optimizer = Adam::new(policy.params().clone(), AdamConfig { lr: config.learning_rate, ..AdamConfig::default() });
        Ok(Self {
            order: (0..train.len as u32).collect(),
            cursor: train.len, // forces a shuffle before the first batch
            config,
            env_config,
            space,
            policy,
            optimizer,
            train,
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
        self.policy.params()
    }

    fn loss(&self, obs: &Tensor, target: &Tensor) -> candle_core::Result<Tensor> {
        let out = self.policy.forward(obs)?;
        match self.space {
            ActionSpace::Discrete => candle_nn::loss::cross_entropy(&out, target),
            ActionSpace::Continuous => candle_nn::loss::mse(&out.tanh()?, target),
        }
    }

    fn gradient_step(&mut self) -> Result<(), AgentError> {
        if self.cursor >= self.train.len {
            self.start_epoch();
        }
        let end = (self.cursor + self.config.batch_size).min(self.train.len);
        let idx = Tensor::from_slice(&self.order[self.cursor..end], end - self.cursor, &DEVICE)?;
        self.cursor = end;
        let loss = self.loss(&self.train.obs.index_select(&idx, 0)?, &self.train.target.index_select(&idx, 0)?)?;
        let value = loss.to_scalar::<f32>()?;
        // Adam refuses non-finite losses and gradients before touching the weights.
        self.optimizer.backward_step(&loss).map_err(|e| self.diverge(e))?;
        self.updates += 1;
        self.epoch_loss_sum += value as f64;
        self.epoch_batches += 1;
        if self.cursor >= self.train.len {
            self.end_epoch()?;
        }
        Ok(())
    }

    fn start_epoch(&mut self) {
        for i in (1..self.order.len()).rev() {
            let j = self.rng.below(i as u64 + 1) as usize;
            self.order.swap(i, j);
        }
        self.cursor = 0;
        self.epoch_loss_sum = 0.0;
        self.epoch_batches = 0;
    }

    fn end_epoch(&mut self) -> Result<(), AgentError> {
        self.epoch += 1;
        self.last_train_loss = Some((self.epoch_loss_sum / self.epoch_batches.max(1) as f64) as f32);
        if let Some(val) = &self.validation {
            let v = self.loss(&val.obs, &val.target)?.to_scalar::<f32>()?;
            if !v.is_finite() {
                return Err(self.diverge(NnError::NonFinite { what: "validation loss".into() }));
            }
            self.last_validation_loss = Some(v);
            if self.best.as_ref().is_none_or(|(b, _)| v < *b) {
                let weights = self.policy.params().iter().map(|p| p.var.as_tensor().copy()).collect::<Result<_, _>>()?;
                self.best = Some((v, weights));
                self.epochs_since_best = 0;
            } else {
                self.epochs_since_best += 1;
            }
        }
        if self.epochs_since_best >= self.config.patience || self.epoch >= self.config.max_epochs {
            self.finished = true;
            if let Some((_, weights)) = &self.best {
                for (p, w) in self.policy.params().iter().zip(weights) {
                    p.var.set(w)?;
                }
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
        let per_epoch = self.train.len.div_ceil(self.config.batch_size) as u64;
        if self.finished { self.updates } else { per_epoch * self.config.max_epochs as u64 }
    }
}

impl Agent for Bc {
    fn kind(&self) -> AgentKind {
        AgentKind::Bc
    }

    fn name(&self) -> &'static str {
        AGENT
    }

    fn config_json(&self) -> String {
        serde_json::to_string(&self.config).expect("config serialises")
    }

    fn env_config(&self) -> &env::Config {
        &self.env_config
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
        Progress {
            done: self.updates,
            total: self.total_updates(),
            unit: WorkUnit::Updates,
            env_steps: 0,
            updates: self.updates,
            learning_rate: self.config.learning_rate,
            finished: self.finished,
            ..Progress::default()
        }
    }

    /// Greedy: the most likely action (discrete) or the predicted action (continuous). BC's policy
    /// is its prediction, so sampling differs only for discrete actions.
    fn act(&mut self, obs: &Obs, greedy: bool) -> Result<Action, AgentError> {
        let out = self.policy.forward_rows(obs)?.remove(0);
        Ok(match self.space {
            ActionSpace::Discrete if greedy => Action::Discrete(categorical::argmax(&out) as u8),
            ActionSpace::Discrete => Action::Discrete(categorical::sample(&categorical::probs(&out), &mut self.rng) as u8),
            ActionSpace::Continuous => Action::Continuous([out[0].tanh(), out[1].tanh()]),
        })
    }

    fn policy_view(&self, obs: &Obs) -> Result<PolicyView, AgentError> {
        let out = self.policy.forward_rows(obs)?.remove(0);
        Ok(match self.space {
            ActionSpace::Discrete => PolicyView {
                action: Action::Discrete(categorical::argmax(&out) as u8),
                q_values: None,
                action_probs: Some(categorical::probs(&out)),
                action_mean: None,
                action_std: None,
                value: None,
            },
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

    fn weights(&self) -> &crate::nn::ParamSet {
        self.policy.params()
    }
}
