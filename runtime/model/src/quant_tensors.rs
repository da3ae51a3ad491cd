//! The tensors of a quantized model as stored (I8 weights, I32 fixed-point values, F32 scales and
//! decoder) and their checks on load.

use std::collections::BTreeMap;
use std::path::Path;

use super::error::ModelError;
use super::graph::{Dtype, TensorSpec};
use super::quant::{CURRENT_LIMIT, Granularity, Quantization, layer_neurons};

/// The values of one stored tensor.
#[derive(Clone, Debug, PartialEq)]
pub enum TensorData {
    /// F32 values (scales, decoder).
    F32(Vec<f32>),
    /// I8 values (weights).
    I8(Vec<i8>),
    /// I32 values (fixed point).
    I32(Vec<i32>),
}

impl TensorData {
    /// Decodes little-endian `bytes` of `dtype` (whose length the safetensors parser checked).
    pub(crate) fn from_le_bytes(dtype: Dtype, bytes: &[u8]) -> TensorData {
        match dtype {
            Dtype::F32 => TensorData::F32(
                bytes
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                    .collect(),
            ),
            Dtype::I8 => TensorData::I8(bytes.iter().map(|&b| b as i8).collect()),
            Dtype::I32 => TensorData::I32(
                bytes
                    .chunks_exact(4)
                    .map(|b| i32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                    .collect(),
            ),
        }
    }

    /// The little-endian bytes and dtype.
    pub(crate) fn to_le_bytes(&self) -> (Dtype, Vec<u8>) {
        match self {
            TensorData::F32(v) => (Dtype::F32, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
            TensorData::I8(v) => (Dtype::I8, v.iter().map(|&x| x as u8).collect()),
            TensorData::I32(v) => (Dtype::I32, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
        }
    }

    fn len(&self) -> usize {
        match self {
            TensorData::F32(v) => v.len(),
            TensorData::I8(v) => v.len(),
            TensorData::I32(v) => v.len(),
        }
    }
}

/// One stored tensor of a quantized model.
#[derive(Clone, Debug, PartialEq)]
pub struct QuantTensor {
    /// Extent of each axis.
    pub shape: Vec<usize>,
    /// The values, row-major.
    pub data: TensorData,
}

/// The stored tensors of a quantized model and its scheme, checked: exactly the manifest's
/// tensors with their dtypes and shapes; weights within ±qmax; scales positive and finite (one
/// value per layer at layer granularity); thresholds in 1..=2^30 (negative ones in -2^30..=-1);
/// membership triangles ordered; every layer's worst-case current below 2^30.
#[derive(Clone, Debug, PartialEq)]
pub struct QuantTensors {
    params: Quantization,
    tensors: BTreeMap<String, QuantTensor>,
}

impl QuantTensors {
    /// Checks `tensors` against the manifest's `specs` and `params`; `path` names the tensor file
    /// in errors.
    pub(crate) fn new(
        params: Quantization,
        specs: &[TensorSpec],
        tensors: BTreeMap<String, QuantTensor>,
        path: &Path,
    ) -> Result<QuantTensors, ModelError> {
        let q = QuantTensors { params, tensors };
        for spec in specs {
            q.check_spec(spec, path)?;
        }
        q.check_values(specs, path)?;
        Ok(q)
    }

    /// The stored tensor `name`.
    pub fn get(&self, name: &str) -> Option<&QuantTensor> {
        self.tensors.get(name)
    }

    /// The scheme.
    pub fn params(&self) -> &Quantization {
        &self.params
    }

    /// All stored tensors, by name.
    pub fn tensors(&self) -> impl Iterator<Item = (&str, &QuantTensor)> {
        self.tensors.iter().map(|(n, t)| (n.as_str(), t))
    }

    /// The I8 tensor `name`.
    pub fn i8(&self, name: &str) -> Result<&[i8], ModelError> {
        match self.data(name)? {
            TensorData::I8(v) => Ok(v),
            _ => Err(ModelError::UnknownTensor(format!("{name} (as I8)"))),
        }
    }

    /// The I32 tensor `name`.
    pub fn i32(&self, name: &str) -> Result<&[i32], ModelError> {
        match self.data(name)? {
            TensorData::I32(v) => Ok(v),
            _ => Err(ModelError::UnknownTensor(format!("{name} (as I32)"))),
        }
    }

    /// The F32 tensor `name`.
    pub fn f32(&self, name: &str) -> Result<&[f32], ModelError> {
        match self.data(name)? {
            TensorData::F32(v) => Ok(v),
            _ => Err(ModelError::UnknownTensor(format!("{name} (as F32)"))),
        }
    }

    fn data(&self, name: &str) -> Result<&TensorData, ModelError> {
        self.tensors
            .get(name)
            .map(|t| &t.data)
            .ok_or_else(|| ModelError::UnknownTensor(name.to_owned()))
    }

    fn check_spec(&self, spec: &TensorSpec, path: &Path) -> Result<(), ModelError> {
        let Some(t) = self.tensors.get(&spec.name) else {
            return Err(ModelError::TensorNames {
                path: path.to_owned(),
                missing: vec![spec.name.clone()],
                unexpected: vec![],
            });
        };
        let dtype = t.data.to_le_bytes().0;
        if dtype != spec.dtype {
            return Err(ModelError::Dtype {
                path: path.to_owned(),
                tensor: spec.name.clone(),
                found: dtype.name().to_owned(),
                expected: spec.dtype.name().to_owned(),
            });
        }
        if t.shape != spec.shape || t.data.len() != spec.shape.iter().product::<usize>() {
            return Err(ModelError::Shape {
                path: path.to_owned(),
                tensor: spec.name.clone(),
                expected: spec.shape.clone(),
                found: t.shape.clone(),
            });
        }
        Ok(())
    }

    /// The value checks of the type doc, layer by layer.
    fn check_values(&self, specs: &[TensorSpec], path: &Path) -> Result<(), ModelError> {
        let bad = |tensor: &str, reason: String| ModelError::Quantized {
            path: path.to_owned(),
            tensor: tensor.to_owned(),
            reason,
        };
        for spec in specs {
            let name = spec.name.as_str();
            if let TensorData::F32(v) = &self.tensors[name].data
                && let Some((i, x)) = v.iter().enumerate().find(|(_, x)| !x.is_finite())
            {
                return Err(ModelError::NonFinite {
                    path: path.to_owned(),
                    tensor: name.to_owned(),
                    index: i,
                    value: *x,
                });
            }
            if let Some(layer) = name.strip_suffix(".scale") {
                self.check_layer(layer).map_err(|r| bad(layer, r))?;
            }
            if name.ends_with(".mf") {
                check_triangles(self.i32(name)?).map_err(|r| bad(name, r))?;
            }
        }
        Ok(())
    }

    /// Weights, scales, thresholds and the current bound of the synaptic layer `layer`.
    fn check_layer(&self, layer: &str) -> Result<(), String> {
        let get = |kind: &str| format!("{layer}.{kind}");
        let weights = self.i8(&get("weight")).map_err(|e| e.to_string())?;
        let scale = self.f32(&get("scale")).map_err(|e| e.to_string())?;
        let bias = self.i32(&get("bias")).map_err(|e| e.to_string())?;
        let qmax = self.params.qmax();
        if let Some(i) = weights.iter().position(|&w| i32::from(w).abs() > qmax) {
            return Err(format!(
                "weight {i} is {}, outside ±{qmax} of {} bits",
                weights[i], self.params.bits
            ));
        }
        if let Some(s) = scale.iter().find(|s| s.is_nan() || **s <= 0.0) {
            return Err(format!("scale {s} must be positive"));
        }
        if self.params.granularity == Granularity::Layer && scale.iter().any(|s| *s != scale[0]) {
            return Err("scales differ within the layer, but granularity is `layer`".into());
        }
        if let Some(ternary) = layer_neurons(layer) {
            let limit = CURRENT_LIMIT as i32;
            let pos = self.i32(&get("threshold")).map_err(|e| e.to_string())?;
            if let Some(t) = pos.iter().find(|t| !(1..=limit).contains(*t)) {
                return Err(format!("threshold {t} is outside 1..=2^30"));
            }
            if ternary {
                let neg = self.i32(&get("threshold_neg")).map_err(|e| e.to_string())?;
                if let Some(t) = neg.iter().find(|t| !(-limit..=-1).contains(*t)) {
                    return Err(format!("threshold_neg {t} is outside -2^30..=-1"));
                }
            }
        }
        self.check_current_bound(layer, weights, bias)
    }

    /// Worst case per output channel: |bias| + max |positional| + (2 sum |w|) << shift + 2 |residual|
    /// (inputs are spikes or residual counts of at most 2) must stay below 2^30.
    fn check_current_bound(&self, layer: &str, weights: &[i8], bias: &[i32]) -> Result<(), String> {
        let out = bias.len();
        let fan_in = weights.len() / out.max(1);
        let extra = |kind: &str| self.i32(&format!("{layer}.{kind}")).ok();
        let (pos, residual) = (extra("pos"), extra("residual"));
        for c in 0..out {
            let synaptic: i64 = weights[c * fan_in..(c + 1) * fan_in]
                .iter()
                .map(|&w| i64::from(w).abs() * 2)
                .sum();
            let pos_max = pos.map_or(0, |p| {
                p.iter()
                    .skip(c)
                    .step_by(out)
                    .map(|v| i64::from(*v).abs())
                    .max()
                    .unwrap_or(0)
            });
            let bound = i64::from(bias[c]).abs()
                + pos_max
                + (synaptic << self.params.membrane_shift)
                + residual.map_or(0, |r| 2 * i64::from(r[c]).abs());
            if bound >= CURRENT_LIMIT {
                return Err(format!(
                    "output channel {c} can reach a current of {bound}, not below 2^30 (the \
                     i32 accumulator's safe range)"
                ));
            }
        }
        Ok(())
    }
}

/// Triangles (a, b, c) in fixed point need a < b < c, each within ±2^30.
fn check_triangles(params: &[i32]) -> Result<(), String> {
    let limit = CURRENT_LIMIT as i32;
    for (i, p) in params.chunks_exact(3).enumerate() {
        if !(p[0] < p[1] && p[1] < p[2]) || p.iter().any(|v| v.abs() > limit) {
            return Err(format!(
                "function {i} is {p:?}; needs a < b < c within ±2^30"
            ));
        }
    }
    Ok(())
}
