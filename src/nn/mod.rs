//! Networks shared by every agent: a seeded MLP on candle-nn, the two policy heads (categorical for
//! the discrete lander, diagonal Gaussian for the continuous one), the optimiser and checkpoints.
//!
//! Parameters live in candle `Var`s collected in a [`ParamSet`] with stable names; the names are the
//! tensor names of the safetensors checkpoints (see [`checkpoint`]), so renaming a layer changes the
//! file format.

pub mod checkpoint;
mod dense;
pub mod optim;

use candle_core::{D, DType, Device, Tensor, Var};
use serde::{Deserialize, Serialize};

use crate::rng::Rng;

/// Every network runs on the CPU: the browser has no GPU backend for candle, and these models are
/// far too small to gain from one natively.
pub const DEVICE: Device = Device::Cpu;

/// Errors of the network layer. Candle's own errors are kept as text so that this type stays
/// `Clone`-free of candle internals and prints one clear line.
#[derive(Debug, thiserror::Error)]
pub enum NnError {
    #[error("tensor operation failed: {0}")]
    Candle(String),
    #[error("invalid network shape: {0}")]
    Shape(String),
    #[error("non-finite {what} (NaN or infinity); the update was not applied")]
    NonFinite { what: String },
}

impl From<candle_core::Error> for NnError {
    fn from(e: candle_core::Error) -> Self {
        NnError::Candle(e.to_string())
    }
}

/// A named trainable tensor. The name is the checkpoint's tensor name.
#[derive(Clone, Debug)]
pub struct Param {
    pub name: String,
    pub var: Var,
}

/// An ordered list of parameters: the optimiser's and the checkpoint's view of a model.
#[derive(Clone, Debug, Default)]
pub struct ParamSet {
    params: Vec<Param>,
}

impl ParamSet {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn push(&mut self, name: impl Into<String>, var: Var) {
        self.params.push(Param { name: name.into(), var });
    }

    pub fn extend(&mut self, other: &ParamSet) {
        self.params.extend(other.params.iter().cloned());
    }

    pub fn iter(&self) -> impl Iterator<Item = &Param> {
        self.params.iter()
    }

    pub fn len(&self) -> usize {
        self.params.len()
    }

    pub fn is_empty(&self) -> bool {
        self.params.is_empty()
    }

    pub fn vars(&self) -> Vec<Var> {
        self.params.iter().map(|p| p.var.clone()).collect()
    }

    /// Number of scalar parameters.
    pub fn numel(&self) -> usize {
        self.params.iter().map(|p| p.var.elem_count()).sum()
    }

    /// Copies every value of `source` into `self` (`tau = 1`) or blends them (Polyak averaging,
    /// `self = tau * source + (1 - tau) * self`). Both sets must have the same shapes in the same order.
    pub fn update_from(&self, source: &ParamSet, tau: f64) -> Result<(), NnError> {
        if self.params.len() != source.params.len() {
            return Err(NnError::Shape(format!(
                "cannot copy {} parameters into {}",
                source.params.len(),
                self.params.len()
            )));
        }
        for (dst, src) in self.params.iter().zip(&source.params) {
            if dst.var.shape() != src.var.shape() {
                return Err(NnError::Shape(format!(
                    "cannot copy `{}` {:?} into `{}` {:?}",
                    src.name,
                    src.var.dims(),
                    dst.name,
                    dst.var.dims()
                )));
            }
            let blended = if tau >= 1.0 {
                src.var.as_tensor().detach()
            } else {
                ((src.var.as_tensor() * tau)? + (dst.var.as_tensor() * (1.0 - tau))?)?
            };
            // `Var::set` refuses a tensor sharing its storage; a detached copy of another var is fine.
            dst.var.set(&blended.copy()?)?;
        }
        Ok(())
    }

    /// All values, flattened in order: used to compare weights in tests and to snapshot them.
    pub fn flat_values(&self) -> Result<Vec<f32>, NnError> {
        let mut out = Vec::with_capacity(self.numel());
        for p in &self.params {
            out.extend(p.var.as_tensor().flatten_all()?.to_vec1::<f32>()?);
        }
        Ok(out)
    }
}

/// Hidden-layer nonlinearity.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    Tanh,
    Relu,
}

impl Activation {
    /// The activation on one value, for the acting path: libm's tanh, identical natively and in
    /// wasm32. NaN passes through, as in the training op ([`dense::BiasActivation`]).
    fn apply_scalar(self, x: f32) -> f32 {
        match self {
            Activation::Tanh => libm::tanhf(x),
            // Not f32::max: its sign of zero for max(-0, 0) is left to the platform.
            Activation::Relu => {
                if x > 0.0 || x.is_nan() {
                    x
                } else {
                    0.0
                }
            }
        }
    }
}

/// A multilayer perceptron `sizes[0] -> sizes[1] -> ... -> sizes[n]`, activation after every layer
/// but the last.
///
/// Initialisation is orthogonal (Saxe et al. 2014), as in Stable-Baselines3 and CleanRL: hidden
/// layers with gain sqrt(2), the output layer with a caller-chosen gain (0.01 for a policy head so
/// the first policy is near uniform, 1 for a value head), biases zero. It is drawn from the crate's
/// seeded [`Rng`], so the same seed gives the same network on every platform.
///
/// Tensor names: `{prefix}.{i}.weight` `[out, in]` and `{prefix}.{i}.bias` `[out]`, i = 0..layers.
#[derive(Clone, Debug)]
pub struct Mlp {
    /// (weight `[out, in]`, bias `[out]`) of every layer; the same `Var`s as in `params`.
    layers: Vec<(Var, Var)>,
    activation: Activation,
    params: ParamSet,
    sizes: Vec<usize>,
}

impl Mlp {
    pub fn new(
        prefix: &str,
        sizes: &[usize],
        activation: Activation,
        output_gain: f64,
        rng: &mut Rng,
    ) -> Result<Self, NnError> {
        if sizes.len() < 2 || sizes.contains(&0) {
            return Err(NnError::Shape(format!(
                "an MLP needs at least an input and an output size, all non-zero; got {sizes:?}"
            )));
        }
        let mut layers = Vec::with_capacity(sizes.len() - 1);
        let mut params = ParamSet::new();
        for (i, pair) in sizes.windows(2).enumerate() {
            let (fan_in, fan_out) = (pair[0], pair[1]);
            let last = i == sizes.len() - 2;
            let gain = if last { output_gain } else { std::f64::consts::SQRT_2 };
            let w = orthogonal(fan_out, fan_in, gain, rng);
            let weight = Var::from_vec(w, (fan_out, fan_in), &DEVICE)?;
            let bias = Var::zeros(fan_out, DType::F32, &DEVICE)?;
            layers.push((weight.clone(), bias.clone()));
            params.push(format!("{prefix}.{i}.weight"), weight);
            params.push(format!("{prefix}.{i}.bias"), bias);
        }
        Ok(Self { layers, activation, params, sizes: sizes.to_vec() })
    }

    /// `x` `[batch, input]` -> `[batch, output]`.
    ///
    /// Inside, activations are feature-major, `h` `[features, batch]`, and a layer is
    /// `act(W h + b)`: the product reads `W` as stored and both of its backward products
    /// (`dW = dz h^T`, `dh = W^T dz`) write contiguous results, and the bias and activation are one
    /// fused op ([`dense::BiasActivation`]). The batch-major `x W^T + b` of `candle_nn::Linear`
    /// backpropagates through a transposed weight (a strided copy-add) and sums the bias gradient
    /// across rows (a strided reduction), which dominated the cost of an update here.
    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let (_, input) = x.dims2()?;
        if input != self.input_dim() {
            candle_core::bail!("the MLP takes {} inputs per row, got {input}", self.input_dim());
        }
        let mut h = x.t()?;
        for (i, (weight, bias)) in self.layers.iter().enumerate() {
            let z = weight.as_tensor().matmul(&h)?;
            let activation = (i + 1 < self.layers.len()).then_some(self.activation);
            h = z.apply_op2(bias.as_tensor(), dense::BiasActivation(activation))?;
        }
        h.t()?.contiguous()
    }

    /// Forward pass of a batch of rows given as plain floats (`rows * input_dim` values): the
    /// path every agent acts through.
    ///
    /// Computed in plain Rust rather than by candle, so that a policy acts bit-identically natively
    /// and in wasm32: candle's matmul kernels sum in a different order and with fused multiply-adds
    /// on x86_64 (not in wasm32), and its tanh is the platform's. Here each output is
    /// `bias + sum_k w[k] * x[k]` summed in k order with separately rounded products, and tanh is
    /// libm's. (Training keeps candle's `forward`; its gradients need not match across platforms.)
    pub fn forward_rows(&self, rows: &[f32]) -> Result<Vec<Vec<f32>>, NnError> {
        let input = self.sizes[0];
        if rows.is_empty() || rows.len() % input != 0 {
            return Err(NnError::Shape(format!(
                "{} values are not a whole number of rows of {input}",
                rows.len()
            )));
        }
        // Layer by layer over the whole batch, reading the weights in place ([out, in], row j is
        // output j's weights): each output is 0 + w[j,0] x[0] + w[j,1] x[1] + ... + b[j], in that
        // order, whatever the platform.
        let last = self.layers.len() - 1;
        let mut x = rows.to_vec();
        let mut width = input;
        for (i, (weight, bias)) in self.layers.iter().enumerate() {
            let activation = (i < last).then_some(self.activation);
            x = dense::read_values(weight.as_tensor(), |w| {
                dense::read_values(bias.as_tensor(), |b| {
                    let mut y = Vec::with_capacity(x.len() / width * b.len());
                    for row in x.chunks_exact(width) {
                        for (w_j, &b_j) in w.chunks_exact(width).zip(b) {
                            let mut acc = 0.0f32;
                            for (&w_jk, &x_k) in w_j.iter().zip(row) {
                                acc += w_jk * x_k;
                            }
                            acc += b_j;
                            y.push(activation.map_or(acc, |act| act.apply_scalar(acc)));
                        }
                    }
                    y
                })
            })??;
            width = bias.as_tensor().elem_count();
        }
        Ok(x.chunks_exact(width).map(<[f32]>::to_vec).collect())
    }

    pub fn params(&self) -> &ParamSet {
        &self.params
    }

    pub fn sizes(&self) -> &[usize] {
        &self.sizes
    }

    pub fn input_dim(&self) -> usize {
        self.sizes[0]
    }

    pub fn output_dim(&self) -> usize {
        *self.sizes.last().expect("checked non-empty in new")
    }
}

/// An orthogonal `rows x cols` matrix scaled by `gain`, row-major, from Gaussian draws orthonormalised
/// by modified Gram-Schmidt in f64 (only +, *, / and sqrt, all correctly rounded, so native and
/// wasm agree bit for bit).
pub fn orthogonal(rows: usize, cols: usize, gain: f64, rng: &mut Rng) -> Vec<f32> {
    // Orthonormalise the vectors of the longer side... of the shorter count: with k = min(rows, cols)
    // vectors of length n = max(rows, cols), the result has orthonormal rows or columns.
    let (k, n) = (rows.min(cols), rows.max(cols));
    let mut basis: Vec<Vec<f64>> = Vec::with_capacity(k);
    while basis.len() < k {
        let mut v: Vec<f64> = (0..n).map(|_| rng.normal_f32() as f64).collect();
        for b in &basis {
            let dot: f64 = v.iter().zip(b).map(|(x, y)| x * y).sum();
            for (x, y) in v.iter_mut().zip(b) {
                *x -= dot * y;
            }
        }
        let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        // A draw (numerically) inside the span of the previous ones is discarded and redrawn.
        if norm > 1e-6 {
            basis.push(v.into_iter().map(|x| x / norm).collect());
        }
    }
    let mut out = vec![0.0f32; rows * cols];
    for r in 0..rows {
        for c in 0..cols {
            // rows <= cols: basis vectors are the rows; otherwise they are the columns.
            let value = if rows <= cols { basis[r][c] } else { basis[c][r] };
            out[r * cols + c] = (value * gain) as f32;
        }
    }
    out
}

/// Categorical distribution over discrete actions, parameterised by logits `[batch, n]`.
pub mod categorical {
    use super::*;

    pub fn log_probs_all(logits: &Tensor) -> candle_core::Result<Tensor> {
        candle_nn::ops::log_softmax(logits, D::Minus1)
    }

    /// log pi(a) for the given actions (`u32`, shape `[batch]`) -> `[batch]`.
    pub fn log_prob(logits: &Tensor, actions: &Tensor) -> candle_core::Result<Tensor> {
        let all = log_probs_all(logits)?;
        all.gather(&actions.unsqueeze(1)?, 1)?.squeeze(1)
    }

    /// Entropy of every row -> `[batch]`.
    pub fn entropy(logits: &Tensor) -> candle_core::Result<Tensor> {
        let log_p = log_probs_all(logits)?;
        (log_p.exp()? * &log_p)?.sum(D::Minus1)?.neg()
    }

    /// Softmax of one row of logits, in f64 for a stable sum.
    pub fn probs(logits: &[f32]) -> Vec<f32> {
        let max = logits.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
        // libm's exp: the probabilities a policy samples from are the same natively and in wasm32.
        let exps: Vec<f64> = logits.iter().map(|&l| libm::exp((l - max) as f64)).collect();
        let sum: f64 = exps.iter().sum();
        exps.iter().map(|e| (e / sum) as f32).collect()
    }

    /// Inverse-CDF sample from probabilities.
    pub fn sample(probs: &[f32], rng: &mut Rng) -> usize {
        let u = rng.uniform_f32(0.0, 1.0);
        let mut acc = 0.0f32;
        for (i, &p) in probs.iter().enumerate() {
            acc += p;
            if u < acc {
                return i;
            }
        }
        probs.len() - 1
    }

    pub fn argmax(values: &[f32]) -> usize {
        let mut best = 0;
        for (i, &v) in values.iter().enumerate() {
            if v > values[best] {
                best = i;
            }
        }
        best
    }
}

/// Diagonal Gaussian with a state-independent, learned log standard deviation (as in SB3's PPO):
/// the network outputs the mean, `log_std` is one extra parameter vector.
pub mod gaussian {
    use super::*;

    const HALF_LN_2PI: f64 = 0.918_938_533_204_672_8;

    /// log pi(a) summed over action dimensions: `mean`, `actions` `[batch, d]`, `log_std` `[d]`.
    pub fn log_prob(mean: &Tensor, log_std: &Tensor, actions: &Tensor) -> candle_core::Result<Tensor> {
        let std = log_std.exp()?;
        let z = actions.sub(mean)?.broadcast_div(&std)?;
        let per_dim = (z.sqr()? * -0.5)?.broadcast_sub(log_std)?.affine(1.0, -HALF_LN_2PI)?;
        per_dim.sum(D::Minus1)
    }

    /// Entropy (the same for every state): sum over dims of 0.5 + 0.5 ln(2 pi) + log_std.
    pub fn entropy(log_std: &Tensor) -> candle_core::Result<Tensor> {
        log_std.affine(1.0, 0.5 + HALF_LN_2PI)?.sum_all()
    }

    pub fn sample(mean: &[f32], log_std: &[f32], rng: &mut Rng) -> Vec<f32> {
        mean.iter()
            .zip(log_std)
            .map(|(&m, &ls)| m + libm::expf(ls) * rng.normal_f32())
            .collect()
    }
}
