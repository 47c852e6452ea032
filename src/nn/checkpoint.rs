//! Named tensors <-> safetensors bytes, with JSON metadata in the header.
//!
//! Files on disk and buffers in the browser are the same bytes: the format is plain safetensors, so
//! `safetensors.numpy.load_file` opens a checkpoint in Python. The header's `__metadata__` map holds
//! strings; by convention every value written by this crate is JSON (a bare string is JSON too).
//!
//! Loading never trusts the file: every expected tensor must be present with the expected shape
//! and dtype, no unexpected tensor may be there, and every value must be finite. The first problem
//! found is reported by name, and nothing is written into the model unless everything checks out,
//! so a bad file leaves the previous weights in place.

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};

use candle_core::Tensor;
use safetensors::tensor::{Dtype, SafeTensors, View};

use super::{DEVICE, ParamSet};

/// Header metadata: key -> JSON text.
pub type Metadata = BTreeMap<String, String>;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CheckpointError {
    #[error("not a readable safetensors buffer ({len} bytes): {reason}")]
    Malformed { len: usize, reason: String },
    #[error("missing tensor `{name}` (expected shape {expected:?})")]
    Missing { name: String, expected: Vec<usize> },
    #[error("unexpected tensor `{name}` (this model has no parameter of that name)")]
    Unexpected { name: String },
    #[error("tensor `{name}` has shape {found:?}, expected {expected:?}")]
    Shape { name: String, found: Vec<usize>, expected: Vec<usize> },
    #[error("tensor `{name}` has dtype {found}, expected {expected}")]
    DType { name: String, found: String, expected: String },
    #[error("tensor `{name}` holds a non-finite value (NaN or infinity) at flat index {index}")]
    NonFinite { name: String, index: usize },
    #[error("metadata key `{key}`: {reason}")]
    Metadata { key: String, reason: String },
    #[error("could not write the checkpoint: {0}")]
    Write(String),
}

/// One tensor to write: an owned little-endian byte buffer with its dtype and shape.
#[derive(Clone, Debug, PartialEq)]
pub struct TensorData {
    pub dtype: Dtype,
    pub shape: Vec<usize>,
    pub bytes: Vec<u8>,
}

impl TensorData {
    pub fn f32(shape: &[usize], values: &[f32]) -> Self {
        debug_assert_eq!(shape.iter().product::<usize>(), values.len());
        let bytes = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        Self { dtype: Dtype::F32, shape: shape.to_vec(), bytes }
    }

    pub fn i64(shape: &[usize], values: &[i64]) -> Self {
        debug_assert_eq!(shape.iter().product::<usize>(), values.len());
        let bytes = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        Self { dtype: Dtype::I64, shape: shape.to_vec(), bytes }
    }
}

impl View for &TensorData {
    fn dtype(&self) -> Dtype {
        self.dtype
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> Cow<'_, [u8]> {
        Cow::Borrowed(&self.bytes)
    }
    fn data_len(&self) -> usize {
        self.bytes.len()
    }
}

/// Serialises named tensors and metadata to safetensors bytes.
pub fn write(tensors: &[(String, TensorData)], metadata: &Metadata) -> Result<Vec<u8>, CheckpointError> {
    let info: HashMap<String, String> = metadata.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    let info = if info.is_empty() { None } else { Some(info) };
    let bytes = safetensors::tensor::serialize(tensors.iter().map(|(n, t)| (n.as_str(), t)), info)
        .map_err(|e| CheckpointError::Write(e.to_string()))?;
    canonical_header(bytes)
}

/// The safetensors crate writes the metadata map in hash order, so the same checkpoint saved twice
/// gave different bytes. Rewriting the header with every object's keys sorted makes equal
/// checkpoints byte-identical (and diffs of committed files readable). Tensor offsets are relative
/// to the data section, so only the header moves.
fn canonical_header(bytes: Vec<u8>) -> Result<Vec<u8>, CheckpointError> {
    let bad = |reason: &str| CheckpointError::Write(format!("rewriting the header: {reason}"));
    let len_bytes: [u8; 8] = bytes.get(..8).and_then(|b| b.try_into().ok()).ok_or_else(|| bad("no length prefix"))?;
    let header_len = usize::try_from(u64::from_le_bytes(len_bytes)).map_err(|_| bad("length prefix too large"))?;
    let header_end = 8usize.checked_add(header_len).filter(|&end| end <= bytes.len()).ok_or_else(|| bad("truncated"))?;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..header_end]).map_err(|e| bad(&e.to_string()))?;
    let mut text = serde_json::to_string(&sorted_keys(header)).map_err(|e| bad(&e.to_string()))?;
    // The crate pads the header with spaces to a multiple of 8 so the data section stays aligned.
    while text.len() % 8 != 0 {
        text.push(' ');
    }
    let mut out = Vec::with_capacity(8 + text.len() + bytes.len() - header_end);
    out.extend_from_slice(&(text.len() as u64).to_le_bytes());
    out.extend_from_slice(text.as_bytes());
    out.extend_from_slice(&bytes[header_end..]);
    Ok(out)
}

/// Rebuilds every object with its keys inserted in sorted order, which serialises sorted whether
/// serde_json's map keeps insertion order or sorts by itself.
fn sorted_keys(value: serde_json::Value) -> serde_json::Value {
    match value {
        serde_json::Value::Object(map) => {
            let mut entries: Vec<_> = map.into_iter().collect();
            entries.sort_by(|a, b| a.0.cmp(&b.0));
            serde_json::Value::Object(entries.into_iter().map(|(k, v)| (k, sorted_keys(v))).collect())
        }
        serde_json::Value::Array(items) => serde_json::Value::Array(items.into_iter().map(sorted_keys).collect()),
        other => other,
    }
}

/// Tensors under this prefix are an agent's training state (see `crate::agents::state`), beside
/// its weights in the same file: weight loaders pass over them, so a state file also flies.
pub const STATE_PREFIX: &str = "state.";

/// A parsed safetensors buffer with typed, validating accessors.
pub struct Reader<'a> {
    tensors: SafeTensors<'a>,
    metadata: Metadata,
}

impl<'a> Reader<'a> {
    pub fn new(bytes: &'a [u8]) -> Result<Self, CheckpointError> {
        let malformed = |e: safetensors::SafeTensorError| CheckpointError::Malformed {
            len: bytes.len(),
            reason: e.to_string(),
        };
        let tensors = SafeTensors::deserialize(bytes).map_err(malformed)?;
        let (_, header) = SafeTensors::read_metadata(bytes).map_err(malformed)?;
        let metadata = header
            .metadata()
            .as_ref()
            .map(|m| m.iter().map(|(k, v)| (k.clone(), v.clone())).collect())
            .unwrap_or_default();
        Ok(Self { tensors, metadata })
    }

    pub fn metadata(&self) -> &Metadata {
        &self.metadata
    }

    /// A metadata value parsed from JSON.
    pub fn metadata_json<T: serde::de::DeserializeOwned>(&self, key: &str) -> Result<T, CheckpointError> {
        let text = self.metadata.get(key).ok_or_else(|| CheckpointError::Metadata {
            key: key.into(),
            reason: "missing".into(),
        })?;
        serde_json::from_str(text).map_err(|e| CheckpointError::Metadata { key: key.into(), reason: e.to_string() })
    }

    /// Tensor names, sorted.
    pub fn names(&self) -> Vec<String> {
        let mut names: Vec<String> = self.tensors.names().into_iter().map(String::from).collect();
        names.sort();
        names
    }

    /// Fails on the first name in the file that is not in `expected` (training-state tensors,
    /// under [`STATE_PREFIX`], aside), then on the first expected name missing from the file (with
    /// its expected shape, for the message).
    pub fn expect_exactly(&self, expected: &[(String, Vec<usize>)]) -> Result<(), CheckpointError> {
        for name in self.names().into_iter().filter(|n| !n.starts_with(STATE_PREFIX)) {
            if !expected.iter().any(|(n, _)| *n == name) {
                return Err(CheckpointError::Unexpected { name });
            }
        }
        for (name, shape) in expected {
            if self.tensors.tensor(name).is_err() {
                return Err(CheckpointError::Missing { name: name.clone(), expected: shape.clone() });
            }
        }
        Ok(())
    }

    /// Shape of a tensor in the file.
    pub fn shape(&self, name: &str) -> Result<Vec<usize>, CheckpointError> {
        let view = self
            .tensors
            .tensor(name)
            .map_err(|_| CheckpointError::Missing { name: name.into(), expected: vec![] })?;
        Ok(view.shape().to_vec())
    }

    fn checked_bytes(&self, name: &str, expected_shape: &[usize], dtype: Dtype) -> Result<&'a [u8], CheckpointError> {
        let view = self.tensors.tensor(name).map_err(|_| CheckpointError::Missing {
            name: name.into(),
            expected: expected_shape.to_vec(),
        })?;
        if view.dtype() != dtype {
            return Err(CheckpointError::DType {
                name: name.into(),
                found: format!("{:?}", view.dtype()),
                expected: format!("{dtype:?}"),
            });
        }
        if view.shape() != expected_shape {
            return Err(CheckpointError::Shape {
                name: name.into(),
                found: view.shape().to_vec(),
                expected: expected_shape.to_vec(),
            });
        }
        Ok(view.data())
    }

    /// A tensor's bytes as stored, whatever its dtype (for digests).
    pub fn raw(&self, name: &str) -> Result<&'a [u8], CheckpointError> {
        let view = self.tensors.tensor(name).map_err(|_| CheckpointError::Missing { name: name.into(), expected: vec![] })?;
        Ok(view.data())
    }

    /// An f32 tensor of exactly `expected_shape`, all values finite.
    pub fn f32(&self, name: &str, expected_shape: &[usize]) -> Result<Vec<f32>, CheckpointError> {
        let bytes = self.checked_bytes(name, expected_shape, Dtype::F32)?;
        let values: Vec<f32> = bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        if let Some(index) = values.iter().position(|v| !v.is_finite()) {
            return Err(CheckpointError::NonFinite { name: name.into(), index });
        }
        Ok(values)
    }

    /// An i64 tensor of exactly `expected_shape`.
    pub fn i64(&self, name: &str, expected_shape: &[usize]) -> Result<Vec<i64>, CheckpointError> {
        let bytes = self.checked_bytes(name, expected_shape, Dtype::I64)?;
        Ok(bytes
            .chunks_exact(8)
            .map(|c| i64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
            .collect())
    }
}

/// The parameters of a model as safetensors bytes.
pub fn save_params(params: &ParamSet, metadata: &Metadata) -> Result<Vec<u8>, CheckpointError> {
    let mut tensors = Vec::with_capacity(params.len());
    for p in params.iter() {
        let values = p
            .var
            .as_tensor()
            .flatten_all()
            .and_then(|t| t.to_vec1::<f32>())
            .map_err(|e| CheckpointError::Write(e.to_string()))?;
        tensors.push((p.name.clone(), TensorData::f32(p.var.dims(), &values)));
    }
    write(&tensors, metadata)
}

/// Loads weights into `params` after validating the whole file; returns the file's metadata.
/// On any error, no parameter has been modified.
pub fn load_params(params: &ParamSet, bytes: &[u8]) -> Result<Metadata, CheckpointError> {
    let reader = Reader::new(bytes)?;
    let expected: Vec<(String, Vec<usize>)> = params.iter().map(|p| (p.name.clone(), p.var.dims().to_vec())).collect();
    reader.expect_exactly(&expected)?;
    let mut staged = Vec::with_capacity(params.len());
    for (p, (name, shape)) in params.iter().zip(&expected) {
        let values = reader.f32(name, shape)?;
        let tensor = Tensor::from_vec(values, shape.as_slice(), &DEVICE).map_err(|e| CheckpointError::Write(e.to_string()))?;
        staged.push((p, tensor));
    }
    for (p, tensor) in staged {
        p.var.set(&tensor).map_err(|e| CheckpointError::Write(e.to_string()))?;
    }
    Ok(reader.metadata.clone())
}
