//! Adam (Kingma & Ba 2015) with clipping by global gradient norm, as PPO's `max_grad_norm` needs.
//!
//! The step is fused: each parameter's gradient is read once into plain floats, the moments live
//! in `Vec<f32>`s owned by the optimiser, and the new values are written back with one `Var::set`.
//! The per-element loop runs over zipped slices so that it vectorises (it was scalar, with a
//! dependent square root and two divisions per element, a quarter of a DQN update's time).
//! candle's generic `AdamW` builds about a dozen intermediate tensors per parameter per step, which
//! dominates the cost of the small networks used here.
//!
//! The step is also the last line of the NaN guard: a non-finite gradient or a non-finite updated
//! value aborts the step before anything (weights or moments) is changed.

use candle_core::Tensor;
use candle_core::backprop::GradStore;
use serde::{Deserialize, Serialize};

use super::{DEVICE, NnError, ParamSet, dense};

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdamConfig {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// Global gradient-norm clipping threshold; `None` disables clipping.
    pub max_grad_norm: Option<f64>,
}

impl Default for AdamConfig {
    /// PyTorch's Adam defaults, no clipping.
    fn default() -> Self {
        Self { lr: 1e-3, beta1: 0.9, beta2: 0.999, eps: 1e-8, max_grad_norm: None }
    }
}

/// What one step did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepInfo {
    /// Global L2 norm of the gradient before clipping.
    pub grad_norm: f32,
    pub clipped: bool,
}

pub struct Adam {
    params: ParamSet,
    config: AdamConfig,
    first_moment: Vec<Vec<f32>>,
    second_moment: Vec<Vec<f32>>,
    scratch: Vec<Scratch>,
    steps: u64,
}

impl Adam {
    pub fn new(params: ParamSet, config: AdamConfig) -> Self {
        let zeros = |p: &super::Param| vec![0.0f32; p.var.elem_count()];
        let first_moment = params.iter().map(zeros).collect();
        let second_moment = params.iter().map(zeros).collect();
        Self { params, config, first_moment, second_moment, scratch: Vec::new(), steps: 0 }
    }

    pub fn config(&self) -> &AdamConfig {
        &self.config
    }

    pub fn set_lr(&mut self, lr: f64) {
        self.config.lr = lr;
    }

    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// First and second moments per parameter (in the parameter set's order), for a training
    /// state checkpoint.
    pub fn moments(&self) -> (&[Vec<f32>], &[Vec<f32>]) {
        (&self.first_moment, &self.second_moment)
    }

    /// Restores moments and the step count saved by [`moments`](Self::moments) and
    /// [`steps`](Self::steps); refuses a count of moments or of values that does not fit.
    pub fn restore(&mut self, first: Vec<Vec<f32>>, second: Vec<Vec<f32>>, steps: u64) -> Result<(), NnError> {
        let fits = |m: &[Vec<f32>]| m.len() == self.first_moment.len() && m.iter().zip(&self.first_moment).all(|(a, b)| a.len() == b.len());
        if !fits(&first) || !fits(&second) {
            return Err(NnError::Shape("optimiser moments do not fit the parameters".into()));
        }
        self.first_moment = first;
        self.second_moment = second;
        self.steps = steps;
        Ok(())
    }

    /// Computes the gradients of `loss` and applies one step.
    pub fn backward_step(&mut self, loss: &Tensor) -> Result<StepInfo, NnError> {
        let loss_value = loss.to_scalar::<f32>()?;
        if !loss_value.is_finite() {
            return Err(NnError::NonFinite { what: "loss".into() });
        }
        let grads = loss.backward()?;
        self.step(&grads)
    }

    /// One Adam step from a gradient store. Parameters the loss does not reach have no gradient and
    /// are skipped, as PyTorch skips a `None` grad, so their moments do not decay; the global norm
    /// is taken over the gradients that exist.
    pub fn step(&mut self, grads: &GradStore) -> Result<StepInfo, NnError> {
        let n = self.params.len();
        self.scratch.resize_with(n, Scratch::default);
        for (p, scratch) in self.params.iter().zip(&mut self.scratch) {
            let g = grads.get(p.var.as_tensor());
            if let Some(g) = g {
                dense::read_values(g, |values| {
                    scratch.grad.clear();
                    scratch.grad.extend_from_slice(values);
                })?;
            }
            scratch.has_grad = g.is_some();
        }
        let grad_norm = global_norm(self.scratch.iter().filter(|s| s.has_grad).map(|s| s.grad.as_slice()));
        if !grad_norm.is_finite() {
            return Err(NnError::NonFinite { what: "gradient".into() });
        }
        let scale = clip_scale(grad_norm, self.config.max_grad_norm);

        let t = self.steps + 1;
        let AdamConfig { lr, beta1, beta2, eps, .. } = self.config;
        let bias1 = 1.0 - beta1.powi(t.min(i32::MAX as u64) as i32);
        let bias2 = 1.0 - beta2.powi(t.min(i32::MAX as u64) as i32);
        let step_size = (lr / bias1) as f32;
        let bias2_sqrt = bias2.sqrt() as f32;
        let (b1, b2, eps) = (beta1 as f32, beta2 as f32, eps as f32);

        // Compute every new value into scratch first, so a non-finite result leaves all state
        // untouched. The loop is over zipped slices (no bounds checks) so that it vectorises.
        for (i, (p, scratch)) in self.params.iter().zip(&mut self.scratch).enumerate() {
            let Scratch { has_grad, grad, values, m, v } = scratch;
            if !*has_grad {
                continue;
            }
            dense::read_values(p.var.as_tensor(), |current| {
                values.clear();
                values.extend_from_slice(current);
            })?;
            m.clear();
            m.extend_from_slice(&self.first_moment[i]);
            v.clear();
            v.extend_from_slice(&self.second_moment[i]);
            for (((x, m), v), &g) in values.iter_mut().zip(m.iter_mut()).zip(v.iter_mut()).zip(grad.iter()) {
                let g = g * scale;
                *m = b1 * *m + (1.0 - b1) * g;
                *v = b2 * *v + (1.0 - b2) * g * g;
                let denom = v.sqrt() / bias2_sqrt + eps;
                *x -= step_size * *m / denom;
            }
            if values.iter().any(|x| !x.is_finite()) {
                return Err(NnError::NonFinite { what: format!("updated value of `{}`", p.name) });
            }
        }
        for (i, (p, scratch)) in self.params.iter().zip(&mut self.scratch).enumerate() {
            if scratch.has_grad {
                p.var.set(&Tensor::from_slice(&scratch.values, p.var.shape(), &DEVICE)?)?;
                std::mem::swap(&mut self.first_moment[i], &mut scratch.m);
                std::mem::swap(&mut self.second_moment[i], &mut scratch.v);
            }
        }
        self.steps = t;
        Ok(StepInfo { grad_norm, clipped: scale < 1.0 })
    }
}

/// Per-parameter buffers reused across steps, so a step allocates nothing proportional to the
/// model but the new value tensors.
#[derive(Clone, Debug, Default)]
struct Scratch {
    /// Whether the loss reached this parameter in the current step (`grad` is then its gradient).
    has_grad: bool,
    grad: Vec<f32>,
    values: Vec<f32>,
    m: Vec<f32>,
    v: Vec<f32>,
}

/// L2 norm of all gradients taken together, accumulated in f64 in eight lanes (one running sum
/// would be a chain of dependent additions that cannot vectorise).
pub fn global_norm<'a>(grads: impl IntoIterator<Item = &'a [f32]>) -> f32 {
    let mut lanes = [0.0f64; 8];
    for g in grads {
        let chunks = g.chunks_exact(8);
        let rest = chunks.remainder();
        for chunk in chunks {
            for (lane, &x) in lanes.iter_mut().zip(chunk) {
                *lane += (x as f64) * (x as f64);
            }
        }
        for (lane, &x) in lanes.iter_mut().zip(rest) {
            *lane += (x as f64) * (x as f64);
        }
    }
    lanes.iter().sum::<f64>().sqrt() as f32
}

/// The factor that brings a gradient of norm `norm` down to `max_norm` (1 if already within).
/// Same rule as `torch.nn.utils.clip_grad_norm_`: scale = max_norm / (norm + 1e-6), capped at 1.
pub fn clip_scale(norm: f32, max_norm: Option<f64>) -> f32 {
    match max_norm {
        Some(max) => ((max as f32) / (norm + 1e-6)).min(1.0),
        None => 1.0,
    }
}

/// Clips gradients in place so that their global norm is at most `max_norm`; returns the norm
/// before clipping.
pub fn clip_by_global_norm(grads: &mut [Vec<f32>], max_norm: f64) -> f32 {
    let norm = global_norm(grads.iter().map(|g| g.as_slice()));
    let scale = clip_scale(norm, Some(max_norm));
    if scale < 1.0 {
        for g in grads.iter_mut() {
            for x in g.iter_mut() {
                *x *= scale;
            }
        }
    }
    norm
}
