//! Pruners: whether a running trial should stop at the evaluation it just reported.
//!
//! Both are pure functions of the trials' curves (no state of their own), so a resumed study or
//! the page's workers decide the same from the same curves.
//!
//! - Median (Optuna's `MedianPruner`): after `n_startup_trials` complete trials and from step
//!   `n_warmup_steps` on, stop a trial whose best intermediate value so far is below the median
//!   of the complete trials' values at the same step.
//! - Successive halving, asynchronous (ASHA: Li et al., "A System for Massively Parallel
//!   Hyperparameter Tuning", MLSys 2020; Optuna's `SuccessiveHalvingPruner`): rungs at
//!   `min_resource · ηᵏ` steps. A trial reaching a rung is compared with every trial that reached
//!   it (any state, itself included): it goes on only if its value there is among the top
//!   `⌊m/η⌋` of the `m` values (the top one while `m < η`); its value at a rung is the first one
//!   it reported at or past the rung's step.

use serde::{Deserialize, Serialize};

use super::{Trial, TrialState};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Pruner {
    None,
    Median { n_startup_trials: usize, n_warmup_steps: u64 },
    Asha { min_resource: u64, reduction_factor: u64 },
}

impl Pruner {
    /// Optuna's defaults (5 startup trials, no warm-up).
    pub fn median() -> Self {
        Pruner::Median { n_startup_trials: 5, n_warmup_steps: 0 }
    }

    /// Rungs from the first evaluation (`min_resource` steps), keeping a third at each.
    pub fn asha(min_resource: u64) -> Self {
        Pruner::Asha { min_resource: min_resource.max(1), reduction_factor: 3 }
    }

    pub fn name(&self) -> &'static str {
        match self {
            Pruner::None => "none",
            Pruner::Median { .. } => "median",
            Pruner::Asha { .. } => "asha",
        }
    }

    /// Whether `trial`, whose last intermediate value is the one just reported, should stop;
    /// `others` are the study's other trials (any state).
    pub fn should_prune(&self, trial: &Trial, others: &[Trial]) -> bool {
        let Some(last) = trial.intermediate.last() else { return false };
        if last.value.is_nan() {
            return !matches!(self, Pruner::None);
        }
        match *self {
            Pruner::None => false,
            Pruner::Median { n_startup_trials, n_warmup_steps } => {
                let complete: Vec<&Trial> = others.iter().filter(|t| t.state == TrialState::Complete && t.number != trial.number).collect();
                if complete.is_empty() || complete.len() < n_startup_trials || last.step < n_warmup_steps {
                    return false;
                }
                let at_step: Vec<f64> = complete.iter().filter_map(|t| t.value_at(last.step)).filter(|v| !v.is_nan()).collect();
                let Some(median) = median(at_step) else { return false };
                let best = trial.intermediate.iter().map(|i| i.value).fold(f64::NEG_INFINITY, f64::max);
                best < median
            }
            Pruner::Asha { min_resource, reduction_factor } => {
                let eta = reduction_factor.max(2);
                let previous = trial.intermediate.len().checked_sub(2).map(|i| trial.intermediate[i].step);
                let mut rung = min_resource.max(1);
                while rung <= last.step {
                    // Only rungs first reached by this report are decided now.
                    if previous.is_none_or(|p| p < rung) && !promoted(trial, others, rung, eta) {
                        return true;
                    }
                    rung = match rung.checked_mul(eta) {
                        Some(r) => r,
                        None => break,
                    };
                }
                false
            }
        }
    }
}

/// The value a trial holds at a rung: its first report at or past the rung's step.
fn value_at_rung(trial: &Trial, rung: u64) -> Option<f64> {
    trial.intermediate.iter().find(|i| i.step >= rung).map(|i| i.value)
}

fn promoted(trial: &Trial, others: &[Trial], rung: u64, eta: u64) -> bool {
    let Some(mine) = value_at_rung(trial, rung) else { return true };
    let mut competing: Vec<f64> =
        others.iter().filter(|t| t.number != trial.number).filter_map(|t| value_at_rung(t, rung)).filter(|v| !v.is_nan()).collect();
    competing.push(mine);
    competing.sort_by(|a, b| b.total_cmp(a));
    let keep = (competing.len() / eta as usize).max(1);
    mine >= competing[keep - 1]
}

/// The median (the mean of the middle two for an even count); `None` when empty.
pub fn median(mut xs: Vec<f64>) -> Option<f64> {
    if xs.is_empty() {
        return None;
    }
    xs.sort_by(f64::total_cmp);
    let n = xs.len();
    Some(if n % 2 == 1 { xs[n / 2] } else { 0.5 * (xs[n / 2 - 1] + xs[n / 2]) })
}
