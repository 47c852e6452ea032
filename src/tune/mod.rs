//! Hyperparameter search: a space of named parameters, samplers that propose the next trial from
//! the finished ones ([`sampler`]: random search and TPE) and pruners that stop a trial whose
//! intermediate evaluations trail the others' ([`pruner`]: median and successive halving), and a
//! rank statistic of how much each parameter went with the objective ([`importance`]).
//!
//! A leaf: parameters are names with distributions and trials are plain data (parameters as JSON
//! values, a curve of intermediate values, a state), so the study that trains agents
//! (`crate::study`) and the page both drive it. Every random draw comes from [`Rng`], seeded per
//! trial from the study's seed and the trial's number: the same history gives the same trial,
//! natively and in wasm. The objective is maximised (returns).

pub mod importance;
pub mod pruner;
pub mod sampler;

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::rng::Rng;

pub use pruner::Pruner;
pub use sampler::Sampler;

/// How many of a trial's last evaluations its objective averages (see [`objective`]).
pub const DEFAULT_LAST_K: usize = 3;

/// Where one parameter is searched.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Dist {
    /// `low..=high`; `log`: uniform in the logarithm (learning rates).
    Float { low: f64, high: f64, log: bool },
    /// The integers `low..=high`; `log`: spread evenly in the logarithm.
    Int { low: i64, high: i64, log: bool },
    /// One of `values` (numbers, strings, booleans, layer lists).
    Categorical { values: Vec<Value> },
}

/// A named parameter of a [`Space`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Dimension {
    pub name: String,
    #[serde(flatten)]
    pub dist: Dist,
}

/// The parameters a sampler draws, in a fixed order (draws follow it, so it is part of the seed).
pub type Space = Vec<Dimension>;

/// A trial's parameters by name.
pub type Params = BTreeMap<String, Value>;

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("`{param}`: {message}")]
pub struct SpaceError {
    pub param: String,
    pub message: String,
}

impl SpaceError {
    pub fn new(param: &str, message: impl Into<String>) -> Self {
        Self { param: param.to_string(), message: message.into() }
    }
}

impl Dist {
    /// Refuses what no sampler can draw from: a non-finite, empty or inverted range, a log range
    /// reaching 0 or below, a categorical with no (or repeated) values.
    pub fn validate(&self, name: &str) -> Result<(), SpaceError> {
        let range = |low: f64, high: f64, log: bool| {
            if !low.is_finite() || !high.is_finite() {
                return Err(SpaceError::new(name, format!("range bounds must be finite numbers, got {low} and {high}")));
            }
            if low > high {
                return Err(SpaceError::new(name, format!("inverted range: low {low} is above high {high}")));
            }
            if low == high {
                return Err(SpaceError::new(name, format!("empty range: low and high are both {low} (give the value itself to fix it)")));
            }
            if log && low <= 0.0 {
                return Err(SpaceError::new(name, format!("a log range must lie above 0, got low {low}")));
            }
            Ok(())
        };
        match self {
            Dist::Float { low, high, log } => range(*low, *high, *log),
            Dist::Int { low, high, log } => range(*low as f64, *high as f64, *log),
            Dist::Categorical { values } => {
                if values.is_empty() {
                    return Err(SpaceError::new(name, "a categorical needs at least one value"));
                }
                for (i, v) in values.iter().enumerate() {
                    if values[..i].contains(v) {
                        return Err(SpaceError::new(name, format!("value {v} is listed twice")));
                    }
                }
                Ok(())
            }
        }
    }

    /// Whether `value` is one this distribution can produce.
    pub fn contains(&self, value: &Value) -> bool {
        match self {
            Dist::Float { low, high, .. } => value.as_f64().is_some_and(|x| (*low..=*high).contains(&x)),
            Dist::Int { low, high, .. } => value.as_i64().is_some_and(|x| (*low..=*high).contains(&x)),
            Dist::Categorical { values } => values.contains(value),
        }
    }

    /// The sampler's coordinate range of a numeric distribution: the logarithm for log scales,
    /// integers widened by half a step each side so every integer gets an equal share.
    fn internal_range(&self) -> Option<(f64, f64)> {
        let (low, high, log) = match *self {
            Dist::Float { low, high, log } => (low, high, log),
            Dist::Int { low, high, log } => (low as f64 - 0.5, high as f64 + 0.5, log),
            Dist::Categorical { .. } => return None,
        };
        Some(if log { (libm::log(low), libm::log(high)) } else { (low, high) })
    }

    fn is_log(&self) -> bool {
        matches!(self, Dist::Float { log: true, .. } | Dist::Int { log: true, .. })
    }

    /// A parameter value in the sampler's coordinates (`None`: not numeric, or not this dist's).
    fn coordinate_of(&self, value: &Value) -> Option<f64> {
        let x = value.as_f64()?;
        let (a, b) = self.internal_range()?;
        let u = if self.is_log() { libm::log(x) } else { x };
        (u.is_finite()).then_some(u.clamp(a, b))
    }

    /// The parameter value at sampler coordinate `u`: integers rounded, reals to 10 significant
    /// digits (what a study file writes then reads back exactly, whatever the JSON reader's
    /// float parsing), both kept in range.
    fn value_at_coordinate(&self, u: f64) -> Value {
        let x = if self.is_log() { libm::exp(u) } else { u };
        match *self {
            Dist::Float { low, high, .. } => Value::from(short(x).clamp(low, high)),
            Dist::Int { low, high, .. } => Value::from((libm::round(x) as i64).clamp(low, high)),
            Dist::Categorical { .. } => Value::Null,
        }
    }

    /// The index of a categorical value.
    fn index_of(&self, value: &Value) -> Option<usize> {
        match self {
            Dist::Categorical { values } => values.iter().position(|v| v == value),
            _ => None,
        }
    }
}

/// Checks every dimension and that no name repeats.
pub fn validate_space(space: &Space) -> Result<(), SpaceError> {
    for (i, d) in space.iter().enumerate() {
        if space[..i].iter().any(|e| e.name == d.name) {
            return Err(SpaceError::new(&d.name, "named twice in the space"));
        }
        d.dist.validate(&d.name)?;
    }
    Ok(())
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrialState {
    /// Started and not finished (an interrupted study re-runs these).
    Running,
    Complete,
    Pruned,
    /// Its configuration was refused or its training broke (see the trial's `error`).
    Failed,
}

/// One intermediate evaluation of a trial: `step` is the nominal budget point (the k-th
/// evaluation reports `k * eval_every`), so trials whose chunks overshoot differently still meet
/// at the same steps.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intermediate {
    pub step: u64,
    pub value: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Trial {
    pub number: usize,
    pub state: TrialState,
    pub params: Params,
    /// In increasing step order.
    pub intermediate: Vec<Intermediate>,
    /// The objective of a complete trial.
    pub value: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

impl Trial {
    pub fn value_at(&self, step: u64) -> Option<f64> {
        self.intermediate.iter().find(|i| i.step == step).map(|i| i.value)
    }
}

/// `x` to 10 significant digits: a number a study file writes and reads back exactly (a short
/// decimal parses to the nearest double under any JSON reader's float parsing), so a resumed
/// study holds the very values it wrote.
pub fn short(x: f64) -> f64 {
    if x.is_finite() { format!("{x:.9e}").parse().unwrap_or(x) } else { x }
}

/// The objective of a finished curve: the mean of its last `last_k` intermediate values (all of
/// them when fewer). Averaging the end of the curve rewards a configuration that learned and stays
/// good rather than one lucky evaluation; `None` for an empty curve.
pub fn objective(curve: &[Intermediate], last_k: usize) -> Option<f64> {
    let k = last_k.max(1).min(curve.len());
    (k > 0).then(|| curve[curve.len() - k..].iter().map(|i| i.value).sum::<f64>() / k as f64)
}

/// The generator a sampler draws trial `number` of a study seeded `seed` with: independent of
/// the order in which trials are asked for.
pub fn trial_rng(seed: u64, number: usize) -> Rng {
    Rng::new(seed ^ (number as u64 + 1).wrapping_mul(0xD1B5_4A32_D192_ED03))
}
