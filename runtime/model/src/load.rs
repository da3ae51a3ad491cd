//! Reading a model folder (or its two files' bytes) and checking every tensor against the manifest.
//!
//! Order of checks, each failing with its own [`ModelError`]: manifest version, syntax and
//! self-consistency; safetensors structure (truncation, header, offsets); SHA-256 against the
//! manifest; tensor names (missing and unexpected); dtype; shape; finite values; membership-function
//! order. Nothing here panics on any input bytes (see the fuzz target in `runtime/model/fuzz/`).

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use safetensors::{Dtype as StDtype, SafeTensorError, SafeTensors};
use sha2::{Digest, Sha256};

use super::error::ModelError;
use super::graph::{Dtype, TensorSpec, tensor_specs};
use super::manifest::Manifest;
use super::model::{MANIFEST_FILE, Model, TENSORS_FILE, Tensor};
use super::quant_tensors::{QuantTensor, QuantTensors, TensorData};
use super::variant::EncoderKind;

impl Model {
    /// Loads and validates the model folder `dir` (`manifest.json` + `model.safetensors`).
    pub fn load(dir: &Path) -> Result<Model, ModelError> {
        let manifest_path = dir.join(MANIFEST_FILE);
        let tensors_path = dir.join(TENSORS_FILE);
        let read = |path: &Path| {
            std::fs::read(path).map_err(|source| ModelError::Read {
                path: path.to_owned(),
                source,
            })
        };
        let manifest = read(&manifest_path)?;
        let tensors = read(&tensors_path)?;
        Self::parse(&manifest, &manifest_path, &tensors, &tensors_path)
    }

    /// Validates a model given the bytes of its two files (e.g. a model embedded with
    /// `include_bytes!`). Errors name the files by their bare names.
    pub fn from_bytes(manifest: &[u8], tensors: &[u8]) -> Result<Model, ModelError> {
        Self::parse(
            manifest,
            Path::new(MANIFEST_FILE),
            tensors,
            Path::new(TENSORS_FILE),
        )
    }

    fn parse(
        manifest: &[u8],
        manifest_path: &Path,
        tensors: &[u8],
        tensors_path: &Path,
    ) -> Result<Model, ModelError> {
        let manifest = Manifest::from_json(manifest, manifest_path)?;
        let stored = decode(&manifest, tensors, tensors_path)?;
        Model::assemble(manifest, stored, tensors_path)
    }

    /// The model of `manifest` from its stored tensors (already checked against the manifest's
    /// names and dtypes): an f32 model's tensors as they are, a quantized model's checked by
    /// [`QuantTensors`] and viewed as f32; then the f32 checks.
    pub(crate) fn assemble(
        manifest: Manifest,
        stored: BTreeMap<String, QuantTensor>,
        path: &Path,
    ) -> Result<Model, ModelError> {
        let (tensors, quant) = match &manifest.quantization {
            Some(params) => {
                let q = QuantTensors::new(params.clone(), &manifest.tensors, stored, path)?;
                (float_view(&q, &float_specs(&manifest)), Some(Box::new(q)))
            }
            None => {
                let tensors = stored
                    .into_iter()
                    .filter_map(|(name, t)| match t.data {
                        TensorData::F32(data) => Some((
                            name,
                            Tensor {
                                shape: t.shape,
                                data,
                            },
                        )),
                        // decode() admitted only the manifest's dtypes, all F32 here.
                        _ => None,
                    })
                    .collect();
                (tensors, None)
            }
        };
        check_tensors(&manifest, &tensors, path)?;
        Ok(Model {
            manifest,
            tensors,
            quant,
        })
    }
}

/// The f32 view of a quantized model: the tensors of `float_specs` (the variant's f32 list), each
/// value times its unit (weights x scale, biases and positional terms x scale / 2^membrane_shift,
/// membership parameters / 2^input_fraction_bits; the decoder as stored).
fn float_view(q: &QuantTensors, float_specs: &[TensorSpec]) -> BTreeMap<String, Tensor> {
    let membrane = (1u64 << q.params().membrane_shift) as f32;
    let input = (1u64 << q.params().input_fraction_bits) as f32;
    let mut view = BTreeMap::new();
    for spec in float_specs {
        let Some(stored) = q.get(&spec.name) else {
            continue; // QuantTensors checked every name; check_tensors reports a gap anyway.
        };
        let (layer, kind) = spec.name.rsplit_once('.').unwrap_or(("", ""));
        let scale = q.f32(&format!("{layer}.scale")).unwrap_or(&[]);
        let out = scale.len().max(1);
        let per_channel = |i: usize, len: usize, v: f32, unit: f32| {
            let c = if kind == "pos" {
                i % out
            } else {
                i / (len / out)
            };
            v * scale.get(c).copied().unwrap_or(1.0) / unit
        };
        let data = match &stored.data {
            TensorData::F32(v) => v.clone(),
            TensorData::I8(v) => (v.iter().enumerate())
                .map(|(i, &w)| per_channel(i, v.len(), f32::from(w), 1.0))
                .collect(),
            TensorData::I32(v) if kind == "mf" => v.iter().map(|&x| x as f32 / input).collect(),
            TensorData::I32(v) => (v.iter().enumerate())
                .map(|(i, &b)| per_channel(i, v.len(), b as f32, membrane))
                .collect(),
        };
        let tensor = Tensor {
            shape: stored.shape.clone(),
            data,
        };
        view.insert(spec.name.clone(), tensor);
    }
    view
}

/// The f32 tensors of the manifest's variant: its tensor list, or for a quantized model the list
/// its f32 view follows.
fn float_specs(manifest: &Manifest) -> Vec<TensorSpec> {
    tensor_specs(manifest.variant, &manifest.geometry)
}

/// SHA-256 of `bytes` as 64 lowercase hex digits.
pub(crate) fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Parses the safetensors bytes, checks checksum, names and dtypes (each the manifest's), and
/// copies every tensor out.
fn decode(
    manifest: &Manifest,
    bytes: &[u8],
    path: &Path,
) -> Result<BTreeMap<String, QuantTensor>, ModelError> {
    let file = SafeTensors::deserialize(bytes).map_err(|e| ModelError::Safetensors {
        path: path.to_owned(),
        reason: describe(&e),
    })?;
    let actual = sha256_hex(bytes);
    if actual != manifest.safetensors_sha256 {
        let expected = manifest.safetensors_sha256.clone();
        return Err(ModelError::Checksum {
            path: path.to_owned(),
            expected,
            actual,
        });
    }
    check_names(&manifest.tensors, file.names().into_iter(), path)?;
    let mut tensors = BTreeMap::new();
    for (name, view) in file.iter() {
        let expected = manifest
            .tensors
            .iter()
            .find(|s| s.name == name)
            .map_or(Dtype::F32, |s| s.dtype);
        let found = match view.dtype() {
            StDtype::F32 => Some(Dtype::F32),
            StDtype::I8 => Some(Dtype::I8),
            StDtype::I32 => Some(Dtype::I32),
            _ => None,
        };
        if found != Some(expected) {
            return Err(ModelError::Dtype {
                path: path.to_owned(),
                tensor: name.to_owned(),
                found: view.dtype().to_string(),
                expected: expected.name().to_owned(),
            });
        }
        // safetensors checked that the data length is the shape's product times the dtype's size.
        let tensor = QuantTensor {
            shape: view.shape().to_vec(),
            data: TensorData::from_le_bytes(expected, view.data()),
        };
        tensors.insert(name.to_owned(), tensor);
    }
    Ok(tensors)
}

/// Checks that `tensors` are exactly the f32 tensors of the manifest's variant, with their shapes,
/// finite values and usable membership functions. `path` names the tensor file in errors.
pub(crate) fn check_tensors(
    manifest: &Manifest,
    tensors: &BTreeMap<String, Tensor>,
    path: &Path,
) -> Result<(), ModelError> {
    let specs = float_specs(manifest);
    check_names(&specs, tensors.keys().map(String::as_str), path)?;
    for spec in &specs {
        let tensor = &tensors[&spec.name];
        if tensor.shape != spec.shape || tensor.data.len() != spec.shape.iter().product::<usize>() {
            let (expected, found) = (spec.shape.clone(), tensor.shape.clone());
            return Err(ModelError::Shape {
                path: path.to_owned(),
                tensor: spec.name.clone(),
                expected,
                found,
            });
        }
        if let Some((index, &value)) = tensor.data.iter().enumerate().find(|(_, v)| !v.is_finite())
        {
            return Err(ModelError::NonFinite {
                path: path.to_owned(),
                tensor: spec.name.clone(),
                index,
                value,
            });
        }
    }
    for modality in ["bev", "lidar"] {
        let name = format!("enc.{modality}.mf");
        if let Some(mf) = tensors.get(&name) {
            let per_channel = manifest.encoder.mf_count.unwrap_or(1);
            check_membership(manifest.encoder.kind, per_channel, &mf.data).map_err(|reason| {
                ModelError::Membership {
                    path: path.to_owned(),
                    tensor: name,
                    reason,
                }
            })?;
        }
    }
    Ok(())
}

/// Reports every name of `specs` that `names` lacks, and every one it adds.
fn check_names<'a>(
    specs: &[TensorSpec],
    names: impl Iterator<Item = &'a str>,
    path: &Path,
) -> Result<(), ModelError> {
    let found: BTreeSet<&str> = names.collect();
    let wanted: BTreeSet<&str> = specs.iter().map(|s| s.name.as_str()).collect();
    let missing: Vec<String> = wanted.difference(&found).map(|s| (*s).to_owned()).collect();
    let unexpected: Vec<String> = found.difference(&wanted).map(|s| (*s).to_owned()).collect();
    if missing.is_empty() && unexpected.is_empty() {
        Ok(())
    } else {
        Err(ModelError::TensorNames {
            path: path.to_owned(),
            missing,
            unexpected,
        })
    }
}

/// The one validity rule for membership functions (the loader and the engine both apply it):
/// every parameter finite; triangles (a, b, c) need a < b < c; Gaussians (mean, sigma, unused) need
/// sigma > 0. `data` is [channels, n, 3] row-major; the error names the first bad function.
pub fn check_membership(kind: EncoderKind, n: usize, data: &[f32]) -> Result<(), String> {
    for (i, p) in data.chunks_exact(3).enumerate() {
        let ok = p.iter().all(|v| v.is_finite())
            && match kind {
                EncoderKind::Triangular => p[0] < p[1] && p[1] < p[2],
                EncoderKind::Gaussian => p[1] > 0.0,
                EncoderKind::Analog | EncoderKind::Rate => true,
            };
        if !ok {
            let rule = if kind == EncoderKind::Triangular {
                "a < b < c"
            } else {
                "sigma > 0"
            };
            let (channel, function) = (i / n, i % n);
            return Err(format!(
                "channel {channel} function {function} is {p:?}; needs {rule}"
            ));
        }
    }
    Ok(())
}

/// A reader-facing reason for a safetensors parse failure.
fn describe(error: &SafeTensorError) -> String {
    match error {
        SafeTensorError::HeaderTooSmall => {
            "shorter than the 8-byte header length (empty or truncated)".into()
        }
        SafeTensorError::InvalidHeaderLength => {
            "header length runs past the end of the file (truncated)".into()
        }
        SafeTensorError::MetadataIncompleteBuffer => {
            "data section length differs from what the header declares (truncated or padded)".into()
        }
        other => other.to_string(),
    }
}
