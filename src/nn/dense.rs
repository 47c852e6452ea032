//! The bias-plus-activation step of a dense layer as one candle op with its own backward pass.
//!
//! Why: built from candle's generic ops, `act(z + b)` is a broadcast, an add and an activation in
//! the forward pass, and in the backward pass a strided sum over the batch for the bias gradient
//! plus three or four more ops for the activation's derivative (ReLU: zeros, compare, cast,
//! multiply), each allocating a tensor. For the small networks here that bookkeeping cost more
//! than the matrix products (see the README's profile). This op does the forward in one pass and
//! the backward in one pass that yields both gradients.
//!
//! Layout: `z` is feature-major, `[features, batch]` (see [`super::Mlp::forward`]), so a feature's
//! bias is added along one contiguous row and its gradient is a sum along that row.

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp2, Layout, Shape, Storage, Tensor};

use super::Activation;

/// `y = act(z + b[:, None])` for `z` `[features, batch]` and `b` `[features]`; `None` = identity.
pub(super) struct BiasActivation(pub Option<Activation>);

fn msg(text: String) -> candle_core::Error {
    candle_core::Error::Msg(text)
}

/// Runs `f` on the contiguous f32 values of `t` (a CPU tensor).
fn with_values<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> candle_core::Result<R> {
    let (storage, layout) = t.storage_and_layout();
    let (start, end) = layout
        .contiguous_offsets()
        .ok_or_else(|| msg(format!("expected a contiguous tensor, got strides {:?}", layout.stride())))?;
    match &*storage {
        Storage::Cpu(CpuStorage::F32(values)) => Ok(f(&values[start..end])),
        other => Err(msg(format!("expected f32 values on the CPU, got {:?}", other.dtype()))),
    }
}

fn cpu_f32<'a>(storage: &'a CpuStorage, layout: &Layout, what: &str) -> candle_core::Result<&'a [f32]> {
    let (start, end) = layout
        .contiguous_offsets()
        .ok_or_else(|| msg(format!("{what} must be contiguous, got strides {:?}", layout.stride())))?;
    match storage {
        CpuStorage::F32(values) => Ok(&values[start..end]),
        other => Err(msg(format!("{what} must be f32, got {:?}", other.dtype()))),
    }
}

/// `(features, batch)` of `z`, checked against the bias length.
fn dims(z: &Shape, bias: &Shape) -> candle_core::Result<(usize, usize)> {
    match (z.dims(), bias.dims()) {
        (&[features, batch], &[n]) if n == features => Ok((features, batch)),
        (z, b) => Err(msg(format!("bias-activation needs z [features, batch] and b [features], got {z:?} and {b:?}"))),
    }
}

impl CustomOp2 for BiasActivation {
    fn name(&self) -> &'static str {
        "bias-activation"
    }

    fn cpu_fwd(&self, z: &CpuStorage, z_layout: &Layout, b: &CpuStorage, b_layout: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let (features, batch) = dims(z_layout.shape(), b_layout.shape())?;
        let z = cpu_f32(z, z_layout, "z")?;
        let b = cpu_f32(b, b_layout, "bias")?;
        let mut out = Vec::with_capacity(features * batch);
        for (row, &bias) in z.chunks_exact(batch).zip(b) {
            match self.0 {
                None => out.extend(row.iter().map(|&x| x + bias)),
                // Written as a comparison so that NaN passes through (`f32::max` would turn it
                // into 0 and hide a diverged input from the NaN guard).
                Some(Activation::Relu) => out.extend(row.iter().map(|&x| {
                    let v = x + bias;
                    if v < 0.0 { 0.0 } else { v }
                })),
                Some(Activation::Tanh) => out.extend(row.iter().map(|&x| tanh(x + bias))),
            }
        }
        Ok((CpuStorage::F32(out), z_layout.shape().clone()))
    }

    /// d(z + b) = grad * act'(z + b), written through the output `y`: ReLU' = [y > 0], tanh' = 1 - y^2.
    /// The bias gradient sums it over the batch (along each row).
    fn bwd(&self, z: &Tensor, b: &Tensor, y: &Tensor, grad: &Tensor) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let (features, batch) = dims(z.shape(), b.shape())?;
        let grad = grad.contiguous()?;
        let mut dz = Vec::with_capacity(features * batch);
        with_values(&grad, |g| match self.0 {
            None => {
                dz.extend_from_slice(g);
                Ok(())
            }
            Some(act) => with_values(y, |y| match act {
                Activation::Relu => dz.extend(g.iter().zip(y).map(|(&g, &y)| if y > 0.0 { g } else { 0.0 })),
                Activation::Tanh => dz.extend(g.iter().zip(y).map(|(&g, &y)| g * (1.0 - y * y))),
            }),
        })??;
        let db: Vec<f32> = dz.chunks_exact(batch).map(|row| row.iter().sum()).collect();
        let dz = Tensor::from_vec(dz, (features, batch), z.device())?;
        let db = Tensor::from_vec(db, features, b.device())?;
        Ok((Some(dz), Some(db)))
    }
}

/// tanh to within 1.2e-7 (absolute) of the exact value, branch-free so that the loops above
/// vectorise: (1 - t) / (1 + t) with t = exp(-2|x|), the exponential by range reduction to
/// 2^n exp(r), |r| <= ln 2 / 2, and a degree-6 Taylor polynomial. libm's `tanhf` (a call per
/// element) was a quarter of PPO's training time. Only +, -, *, / and bit operations, so the
/// result is the same bit for bit natively and in wasm.
pub(super) fn tanh(x: f32) -> f32 {
    const LOG2_E: f32 = std::f32::consts::LOG2_E;
    // ln 2 split in two so that n * LN2_HI is exact for the n that occur.
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    // Adding and subtracting 1.5 * 2^23 rounds to the nearest integer.
    const ROUND: f32 = 12_582_912.0;
    // exp(-87) is still a normal f32; tanh is 1 in f32 long before that. A comparison rather
    // than `f32::max`, which would turn NaN into -87 (and so NaN into +-1).
    let a = -2.0 * x.abs();
    let a = if a < -87.0 { -87.0 } else { a };
    let n = (a * LOG2_E + ROUND) - ROUND;
    let r = (a - n * LN2_HI) - n * LN2_LO;
    let p = 1.0 + r * (1.0 + r * (0.5 + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    let two_to_n = f32::from_bits(((n as i32 + 127) as u32) << 23);
    let t = p * two_to_n;
    ((1.0 - t) / (1.0 + t)).copysign(x)
}

/// Reads the f32 values of a contiguous CPU tensor without copying them into a new tensor first.
pub(super) fn read_values<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> candle_core::Result<R> {
    if t.is_contiguous() {
        with_values(t, f)
    } else {
        with_values(&t.contiguous()?, f)
    }
}
