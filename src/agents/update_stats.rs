//! What one PPO update reports (`agents::ppo`, and through it GAIL's generator): the means of its
//! minibatches' losses, under the names a chunk's metrics carry them, and how much of the return
//! the critic explained before the update.

use serde::{Deserialize, Serialize};

/// Averages over one update's minibatches.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct UpdateStats {
    pub loss: f32,
    pub policy_loss: f32,
    pub value_loss: f32,
    pub entropy: f32,
    /// Estimate of KL(pi_old || pi): mean of (ratio - 1) - ln ratio.
    pub approx_kl: f32,
    /// Share of samples whose ratio left [1 - eps, 1 + eps].
    pub clip_fraction: f32,
    /// 1 - Var(returns - V_old) / Var(returns) over the rollout: how much of the return the
    /// critic explained before this update (1 perfect, 0 no better than a constant, below 0 worse).
    pub explained_variance: f32,
    pub grad_norm: f32,
    pub learning_rate: f64,
    pub minibatches: u32,
}

impl UpdateStats {
    /// What a chunk reports of an update, by name (the one place the names are written).
    pub fn metrics(&self) -> [(&'static str, f32); 8] {
        [
            ("loss", self.loss),
            ("policy_loss", self.policy_loss),
            ("value_loss", self.value_loss),
            ("entropy", self.entropy),
            ("approx_kl", self.approx_kl),
            ("clip_fraction", self.clip_fraction),
            ("explained_variance", self.explained_variance),
            ("grad_norm", self.grad_norm),
        ]
    }

    /// The update's report: the means over its minibatches `steps` (summed in f64, in order),
    /// with the explained variance of the rollout's `values` for its `returns` and the update's
    /// learning rate.
    pub fn of_update(steps: &[UpdateStats], values: &[f32], returns: &[f32], learning_rate: f64) -> Self {
        let mut sums = [0.0f64; 8];
        for step in steps {
            sums.iter_mut().zip(step.metrics()).for_each(|(sum, (_, value))| *sum += value as f64);
        }
        let [loss, policy_loss, value_loss, entropy, approx_kl, clip_fraction, _, grad_norm] = sums.map(|sum| (sum / steps.len() as f64) as f32);
        let (explained_variance, minibatches) = (explained_variance(values, returns), steps.len() as u32);
        UpdateStats { loss, policy_loss, value_loss, entropy, approx_kl, clip_fraction, explained_variance, grad_norm, learning_rate, minibatches }
    }
}

/// 1 - Var(y - pred) / Var(y), NaN when the returns do not vary (as CleanRL reports it).
fn explained_variance(pred: &[f32], y: &[f32]) -> f32 {
    let var = |xs: &mut dyn Iterator<Item = f64>| {
        let v: Vec<f64> = xs.collect();
        let mean = v.iter().sum::<f64>() / v.len().max(1) as f64;
        v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len().max(1) as f64
    };
    let var_y = var(&mut y.iter().map(|&x| x as f64));
    if var_y == 0.0 {
        return f32::NAN;
    }
    let var_residual = var(&mut y.iter().zip(pred).map(|(&a, &b)| a as f64 - b as f64));
    (1.0 - var_residual / var_y) as f32
}
