//! Networks, optimiser and checkpoints: behaviour and every loader error path.

use candle_core::{DType, Tensor, Var};
use lunar_lab::nn::checkpoint::{self, CheckpointError, Metadata, Reader, TensorData};
use lunar_lab::nn::optim::{Adam, AdamConfig, clip_by_global_norm, global_norm};
use lunar_lab::nn::{Activation, DEVICE, Mlp, NnError, ParamSet, categorical, gaussian, orthogonal};
use lunar_lab::rng::Rng;
use wasm_bindgen_test::wasm_bindgen_test;

fn mlp(seed: u64) -> Mlp {
    Mlp::new("net", &[8, 16, 4], Activation::Tanh, 1.0, &mut Rng::new(seed)).unwrap()
}

#[wasm_bindgen_test(unsupported = test)]
fn orthogonal_init_has_orthonormal_rows_scaled_by_gain() {
    let mut rng = Rng::new(3);
    let (rows, cols, gain) = (4, 9, 2.0);
    let w = orthogonal(rows, cols, gain, &mut rng);
    for i in 0..rows {
        for j in 0..rows {
            let dot: f64 = (0..cols).map(|k| w[i * cols + k] as f64 * w[j * cols + k] as f64).sum();
            let expected = if i == j { gain * gain } else { 0.0 };
            assert!((dot - expected).abs() < 1e-4, "rows {i},{j}: {dot}");
        }
    }
    // Tall matrices: the columns are orthonormal instead.
    let w = orthogonal(9, 4, 1.0, &mut rng);
    for i in 0..4 {
        let norm: f64 = (0..9).map(|k| (w[k * 4 + i] as f64).powi(2)).sum();
        assert!((norm - 1.0).abs() < 1e-4);
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn same_seed_same_network_different_seed_different_network() {
    let a = mlp(1).params().flat_values().unwrap();
    let b = mlp(1).params().flat_values().unwrap();
    let c = mlp(2).params().flat_values().unwrap();
    assert_eq!(a, b);
    assert_ne!(a, c);
}

#[wasm_bindgen_test(unsupported = test)]
fn mlp_rejects_bad_sizes_and_bad_rows() {
    assert!(matches!(Mlp::new("x", &[8], Activation::Relu, 1.0, &mut Rng::new(0)), Err(NnError::Shape(_))));
    assert!(matches!(Mlp::new("x", &[8, 0, 4], Activation::Relu, 1.0, &mut Rng::new(0)), Err(NnError::Shape(_))));
    let net = mlp(0);
    assert!(matches!(net.forward_rows(&[0.0; 7]), Err(NnError::Shape(_))));
    let out = net.forward_rows(&[0.0; 16]).unwrap();
    assert_eq!((out.len(), out[0].len()), (2, 4));
}

/// The MLP's fused feature-major layers against the textbook batch-major `act(x W^T + b)` built from
/// candle's own ops: same outputs, same gradients for every weight and bias, for both activations.
#[wasm_bindgen_test(unsupported = test)]
fn mlp_forward_and_gradients_match_plain_candle_ops() {
    for activation in [Activation::Tanh, Activation::Relu] {
        let net = Mlp::new("net", &[8, 16, 12, 4], activation, 0.5, &mut Rng::new(9)).unwrap();
        let mut rng = Rng::new(10);
        let x: Vec<f32> = (0..5 * 8).map(|_| rng.normal_f32()).collect();
        let x = Tensor::from_vec(x, (5, 8), &DEVICE).unwrap();
        let target = Tensor::from_vec((0..20).map(|i| i as f32 * 0.1).collect::<Vec<_>>(), (5, 4), &DEVICE).unwrap();
        let vars: Vec<Var> = net.params().vars();
        let mut h = x.clone();
        for (i, layer) in vars.chunks(2).enumerate() {
            h = h.matmul(&layer[0].as_tensor().t().unwrap()).unwrap().broadcast_add(layer[1].as_tensor()).unwrap();
            if i + 1 < vars.len() / 2 {
                h = match activation {
                    Activation::Tanh => h.tanh().unwrap(),
                    Activation::Relu => h.relu().unwrap(),
                };
            }
        }
        let out = net.forward(&x).unwrap();
        let (a, b) = (out.to_vec2::<f32>().unwrap(), h.to_vec2::<f32>().unwrap());
        for (ra, rb) in a.iter().zip(&b) {
            for (va, vb) in ra.iter().zip(rb) {
                assert!((va - vb).abs() < 1e-5, "{activation:?}: output {va} vs {vb}");
            }
        }
        let loss = |y: &Tensor| (y - &target).unwrap().sqr().unwrap().mean_all().unwrap();
        let (grads, reference) = (loss(&out).backward().unwrap(), loss(&h).backward().unwrap());
        for (p, var) in net.params().iter().zip(&vars) {
            let g = grads.get(var.as_tensor()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let r = reference.get(var.as_tensor()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
            assert_eq!(g.len(), r.len());
            for (gi, ri) in g.iter().zip(&r) {
                assert!((gi - ri).abs() < 1e-5 * (1.0 + ri.abs()), "{activation:?} `{}`: {gi} vs {ri}", p.name);
            }
        }
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn categorical_head_matches_hand_computation() {
    let logits = Tensor::new(&[[0.0f32, 1.0, 2.0]], &DEVICE).unwrap();
    let actions = Tensor::new(&[2u32], &DEVICE).unwrap();
    let lp = categorical::log_prob(&logits, &actions).unwrap().to_vec1::<f32>().unwrap()[0];
    let z = 1.0f64 + 1f64.exp() + 2f64.exp();
    assert!((lp as f64 - (2.0 - z.ln())).abs() < 1e-5);
    let p = categorical::probs(&[0.0, 1.0, 2.0]);
    let h: f64 = -p.iter().map(|&x| x as f64 * (x as f64).ln()).sum::<f64>();
    let ent = categorical::entropy(&logits).unwrap().to_vec1::<f32>().unwrap()[0];
    assert!((ent as f64 - h).abs() < 1e-5);
    assert_eq!(categorical::argmax(&[0.1, 3.0, -1.0]), 1);
}

#[wasm_bindgen_test(unsupported = test)]
fn gaussian_head_matches_hand_computation() {
    let mean = Tensor::new(&[[0.5f32, -1.0]], &DEVICE).unwrap();
    let log_std = Tensor::new(&[0.0f32, 1.0f32.ln()], &DEVICE).unwrap();
    let a = Tensor::new(&[[1.5f32, -1.0]], &DEVICE).unwrap();
    let lp = gaussian::log_prob(&mean, &log_std, &a).unwrap().to_vec1::<f32>().unwrap()[0];
    let half_ln_2pi = 0.5 * (2.0 * std::f64::consts::PI).ln();
    let expected = (-0.5 - half_ln_2pi) + (-half_ln_2pi);
    assert!((lp as f64 - expected).abs() < 1e-5, "{lp} vs {expected}");
    let ent = gaussian::entropy(&log_std).unwrap().to_scalar::<f32>().unwrap();
    assert!((ent as f64 - 2.0 * (0.5 + half_ln_2pi)).abs() < 1e-5);
}

#[wasm_bindgen_test(unsupported = test)]
fn clip_by_global_norm_scales_to_the_threshold_and_keeps_small_gradients() {
    // norm of (3, 4, 12) is 13.
    let mut grads = vec![vec![3.0f32, 4.0], vec![12.0]];
    let before = clip_by_global_norm(&mut grads, 6.5);
    assert!((before - 13.0).abs() < 1e-5);
    assert!((global_norm(grads.iter().map(|g| g.as_slice())) - 6.5).abs() < 1e-4);
    assert!((grads[0][0] - 1.5).abs() < 1e-4 && (grads[1][0] - 6.0).abs() < 1e-4);
    let mut small = vec![vec![0.3f32, 0.4]];
    clip_by_global_norm(&mut small, 1.0);
    assert_eq!(small, vec![vec![0.3, 0.4]]);
}

/// Minimises (w - 3)^2 with Adam: the first step moves by lr (Adam's normalised step), and many
/// steps reach the minimum.
#[wasm_bindgen_test(unsupported = test)]
fn adam_first_step_is_lr_and_converges() {
    let w = Var::from_vec(vec![0.0f32], 1, &DEVICE).unwrap();
    let mut params = ParamSet::new();
    params.push("w", w.clone());
    let mut adam = Adam::new(params, AdamConfig { lr: 0.1, ..AdamConfig::default() });
    let loss = |w: &Var| (w.as_tensor() - 3.0).unwrap().sqr().unwrap().sum_all().unwrap();
    adam.backward_step(&loss(&w)).unwrap();
    let after_one = w.as_tensor().to_vec1::<f32>().unwrap()[0];
    assert!((after_one - 0.1).abs() < 1e-5, "{after_one}");
    for _ in 0..300 {
        adam.backward_step(&loss(&w)).unwrap();
    }
    let end = w.as_tensor().to_vec1::<f32>().unwrap()[0];
    assert!((end - 3.0).abs() < 0.05, "{end}");
}

#[wasm_bindgen_test(unsupported = test)]
fn adam_clips_the_step_through_the_global_norm() {
    // With clipping at 1e-3 of a gradient of norm 6, the moments see a gradient 6000x smaller, but
    // Adam's first step is scale-free: the size stays lr. The second moment differs, so we check
    // the clip flag and the reported pre-clip norm instead.
    let w = Var::from_vec(vec![0.0f32], 1, &DEVICE).unwrap();
    let mut params = ParamSet::new();
    params.push("w", w.clone());
    let mut adam = Adam::new(params, AdamConfig { lr: 0.1, max_grad_norm: Some(1e-3), ..AdamConfig::default() });
    let loss = (w.as_tensor() - 3.0).unwrap().sqr().unwrap().sum_all().unwrap();
    let info = adam.backward_step(&loss).unwrap();
    assert!(info.clipped);
    assert!((info.grad_norm - 6.0).abs() < 1e-5);
}

#[wasm_bindgen_test(unsupported = test)]
fn non_finite_loss_or_gradient_leaves_weights_and_moments_untouched() {
    // Both activations must pass NaN through to the loss.
    let relu = Mlp::new("net", &[8, 16, 4], Activation::Relu, 1.0, &mut Rng::new(5)).unwrap();
    let nan = Tensor::new(&[[f32::NAN; 8]], &DEVICE).unwrap();
    assert!(relu.forward(&nan).unwrap().to_vec2::<f32>().unwrap()[0].iter().all(|v| v.is_nan()));
    let net = mlp(5);
    let before = net.params().flat_values().unwrap();
    let mut adam = Adam::new(net.params().clone(), AdamConfig::default());
    let x = Tensor::new(&[[f32::NAN; 8]], &DEVICE).unwrap();
    let loss = net.forward(&x).unwrap().sum_all().unwrap();
    let err = adam.backward_step(&loss).unwrap_err();
    assert!(matches!(err, NnError::NonFinite { .. }), "{err}");
    assert_eq!(net.params().flat_values().unwrap(), before);
    assert_eq!(adam.steps(), 0);
}

#[wasm_bindgen_test(unsupported = test)]
fn soft_and_hard_parameter_updates() {
    let a = mlp(1);
    let b = mlp(2);
    let (va, vb) = (a.params().flat_values().unwrap(), b.params().flat_values().unwrap());
    b.params().update_from(a.params(), 0.25).unwrap();
    let blended = b.params().flat_values().unwrap();
    for i in 0..va.len() {
        assert!((blended[i] - (0.25 * va[i] + 0.75 * vb[i])).abs() < 1e-6);
    }
    b.params().update_from(a.params(), 1.0).unwrap();
    assert_eq!(b.params().flat_values().unwrap(), va);
    let other = Mlp::new("net", &[8, 5, 4], Activation::Tanh, 1.0, &mut Rng::new(0)).unwrap();
    assert!(matches!(other.params().update_from(a.params(), 1.0), Err(NnError::Shape(_))));
}

// ---------------------------------------------------------------------------------------------
// Checkpoints

fn meta() -> Metadata {
    let mut m = Metadata::new();
    m.insert("agent".into(), "\"test\"".into());
    m
}

#[wasm_bindgen_test(unsupported = test)]
fn safetensors_round_trip_restores_weights_and_metadata() {
    let a = mlp(1);
    let bytes = checkpoint::save_params(a.params(), &meta()).unwrap();
    let b = mlp(2);
    let loaded_meta = checkpoint::load_params(b.params(), &bytes).unwrap();
    assert_eq!(b.params().flat_values().unwrap(), a.params().flat_values().unwrap());
    assert_eq!(loaded_meta, meta());
    let reader = Reader::new(&bytes).unwrap();
    assert_eq!(reader.names(), vec!["net.0.bias", "net.0.weight", "net.1.bias", "net.1.weight"]);
    assert_eq!(reader.metadata_json::<String>("agent").unwrap(), "test");
    // Same output after the round trip.
    let x = [0.3f32; 8];
    assert_eq!(a.forward_rows(&x).unwrap(), b.forward_rows(&x).unwrap());
}

#[wasm_bindgen_test(unsupported = test)]
fn equal_checkpoints_are_equal_bytes_with_a_sorted_header() {
    let net = mlp(1);
    let mut m = Metadata::new();
    for key in ["zeta", "agent", "env", "pretrain", "evaluation", "config", "progress", "format", "b", "a", "y", "x"] {
        m.insert(key.into(), format!("{{\"z\":1,\"a\":[{{\"k\":2,\"c\":3}}],\"of\":\"{key}\"}}"));
    }
    let first = checkpoint::save_params(net.params(), &m).unwrap();
    // Each save builds a fresh hash map with its own random order; all must give the same bytes.
    for _ in 0..20 {
        assert_eq!(checkpoint::save_params(net.params(), &m).unwrap(), first);
    }
    let header_len = u64::from_le_bytes(first[..8].try_into().unwrap()) as usize;
    assert_eq!(header_len % 8, 0, "the data section stays 8-byte aligned");
    let header = std::str::from_utf8(&first[8..8 + header_len]).unwrap();
    let at = |needle: &str| header.find(needle).unwrap_or_else(|| panic!("{needle} in {header}"));
    assert!(at("\"a\":") < at("\"agent\":") && at("\"agent\":") < at("\"zeta\":"), "{header}");
    assert!(at("\"__metadata__\"") < at("\"net.0.bias\""), "{header}");
    let loaded = checkpoint::load_params(mlp(2).params(), &first).unwrap();
    assert_eq!(loaded, m);
}

/// Rewrites a valid checkpoint with one tensor changed.
fn with_tensor(bytes: &[u8], name: &str, replacement: Option<(String, TensorData)>) -> Vec<u8> {
    let reader = Reader::new(bytes).unwrap();
    let mut tensors = Vec::new();
    for n in reader.names() {
        let shape = reader.shape(&n).unwrap();
        if n == name {
            if let Some(r) = replacement.clone() {
                tensors.push(r);
            }
            continue;
        }
        tensors.push((n.clone(), TensorData::f32(&shape, &reader.f32(&n, &shape).unwrap())));
    }
    checkpoint::write(&tensors, reader.metadata()).unwrap()
}

fn assert_load_fails_and_keeps_weights(bytes: &[u8], expected: CheckpointError) {
    let net = mlp(9);
    let before = net.params().flat_values().unwrap();
    let err = checkpoint::load_params(net.params(), bytes).unwrap_err();
    assert_eq!(err, expected, "message: {err}");
    assert_eq!(net.params().flat_values().unwrap(), before, "a failed load must not change weights");
}

#[wasm_bindgen_test(unsupported = test)]
fn loader_rejects_truncated_and_garbage_bytes() {
    let good = checkpoint::save_params(mlp(1).params(), &meta()).unwrap();
    for cut in [0, 4, 8, 20, good.len() / 2, good.len() - 1] {
        let net = mlp(9);
        let err = checkpoint::load_params(net.params(), &good[..cut]).unwrap_err();
        assert!(matches!(err, CheckpointError::Malformed { len, .. } if len == cut), "cut {cut}: {err}");
        assert!(err.to_string().starts_with("not a readable safetensors buffer"));
    }
    let err = checkpoint::load_params(mlp(9).params(), b"hello, this is not a checkpoint").unwrap_err();
    assert!(matches!(err, CheckpointError::Malformed { .. }));
}

#[wasm_bindgen_test(unsupported = test)]
fn loader_names_a_missing_tensor() {
    let good = checkpoint::save_params(mlp(1).params(), &meta()).unwrap();
    let bytes = with_tensor(&good, "net.1.bias", None);
    assert_load_fails_and_keeps_weights(&bytes, CheckpointError::Missing { name: "net.1.bias".into(), expected: vec![4] });
}

#[wasm_bindgen_test(unsupported = test)]
fn loader_names_a_wrong_tensor_name() {
    let good = checkpoint::save_params(mlp(1).params(), &meta()).unwrap();
    let bytes = with_tensor(&good, "net.1.bias", Some(("net.1.bais".into(), TensorData::f32(&[4], &[0.0; 4]))));
    let err = checkpoint::load_params(mlp(9).params(), &bytes).unwrap_err();
    assert_eq!(err, CheckpointError::Unexpected { name: "net.1.bais".into() });
    assert_eq!(err.to_string(), "unexpected tensor `net.1.bais` (this model has no parameter of that name)");
}

#[wasm_bindgen_test(unsupported = test)]
fn loader_names_a_wrong_shape() {
    let good = checkpoint::save_params(mlp(1).params(), &meta()).unwrap();
    let bytes = with_tensor(&good, "net.0.weight", Some(("net.0.weight".into(), TensorData::f32(&[8, 16], &[0.0; 128]))));
    assert_load_fails_and_keeps_weights(
        &bytes,
        CheckpointError::Shape { name: "net.0.weight".into(), found: vec![8, 16], expected: vec![16, 8] },
    );
    let err = checkpoint::load_params(mlp(9).params(), &bytes).unwrap_err();
    assert_eq!(err.to_string(), "tensor `net.0.weight` has shape [8, 16], expected [16, 8]");
}

#[wasm_bindgen_test(unsupported = test)]
fn loader_names_a_wrong_dtype() {
    let good = checkpoint::save_params(mlp(1).params(), &meta()).unwrap();
    let bytes = with_tensor(&good, "net.0.bias", Some(("net.0.bias".into(), TensorData::i64(&[16], &[0; 16]))));
    assert_load_fails_and_keeps_weights(
        &bytes,
        CheckpointError::DType { name: "net.0.bias".into(), found: "I64".into(), expected: "F32".into() },
    );
}

#[wasm_bindgen_test(unsupported = test)]
fn loader_rejects_non_finite_weights() {
    let good = checkpoint::save_params(mlp(1).params(), &meta()).unwrap();
    let mut values = vec![0.0f32; 4];
    values[2] = f32::NAN;
    let bytes = with_tensor(&good, "net.1.bias", Some(("net.1.bias".into(), TensorData::f32(&[4], &values))));
    assert_load_fails_and_keeps_weights(&bytes, CheckpointError::NonFinite { name: "net.1.bias".into(), index: 2 });
}

#[wasm_bindgen_test(unsupported = test)]
fn metadata_errors_name_the_key() {
    let bytes = checkpoint::save_params(mlp(1).params(), &meta()).unwrap();
    let reader = Reader::new(&bytes).unwrap();
    let err = reader.metadata_json::<u32>("agent").unwrap_err();
    assert!(matches!(err, CheckpointError::Metadata { ref key, .. } if key == "agent"));
    let err = reader.metadata_json::<String>("config").unwrap_err();
    assert_eq!(err.to_string(), "metadata key `config`: missing");
}

#[wasm_bindgen_test(unsupported = test)]
fn var_dtype_is_f32() {
    // The checkpoint code reads every parameter as f32; the MLP must create f32 parameters.
    for p in mlp(0).params().iter() {
        assert_eq!(p.var.dtype(), DType::F32, "{}", p.name);
    }
}

/// The policy acts on one observation at a time (batch 1); the rollout and the update see batches.
/// Each row of a batch must give what that row alone gives.
#[wasm_bindgen_test(unsupported = test)]
fn one_row_forward_equals_its_row_in_a_batch() {
    let net = Mlp::new("net", &[8, 16, 4], Activation::Tanh, 1.0, &mut Rng::new(4)).unwrap();
    let mut rng = Rng::new(5);
    let rows: Vec<f32> = (0..3 * 8).map(|_| rng.normal_f32()).collect();
    let batch = net.forward_rows(&rows).unwrap();
    for (i, row) in batch.iter().enumerate() {
        let alone = net.forward_rows(&rows[i * 8..(i + 1) * 8]).unwrap();
        for (a, b) in alone[0].iter().zip(row) {
            assert!((a - b).abs() < 1e-6, "row {i}: {a} vs {b}");
        }
    }
}
