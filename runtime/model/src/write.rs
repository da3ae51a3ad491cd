//! Building a model from tensors and writing it: the writer the training crate's export uses.
//!
//! [`Model::save`] writes both files into a fresh temporary sibling folder, syncs them, then renames
//! the folder into place ([`spikedrive_files::replace_dir`]), so a reader sees the old model, the new
//! one, or no folder; never a manifest paired with another model's tensors.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use safetensors::tensor::TensorView;

use super::error::ModelError;
use super::graph::Dtype;
use super::load::{check_tensors, sha256_hex};
use super::manifest::{Manifest, Provenance};
use super::model::{MANIFEST_FILE, Model, TENSORS_FILE, Tensor};
use super::preset::Preset;
use super::variant::Variant;

impl Model {
    /// A model of `variant` at `preset`'s sizes holding `tensors`, which must be exactly
    /// `tensor_specs(variant, ..)` with those shapes and finite values (errors name
    /// `model.safetensors`, the file they would go to). The checksum is computed here.
    pub fn from_tensors(
        variant: Variant,
        preset: &Preset,
        provenance: Provenance,
        tensors: BTreeMap<String, Tensor>,
    ) -> Result<Model, ModelError> {
        let mut manifest = Manifest::new(variant, preset, provenance)?;
        check_tensors(&manifest, &tensors, Path::new(TENSORS_FILE))?;
        let mut model = Model {
            manifest: manifest.clone(),
            tensors,
            quant: None,
        };
        manifest.safetensors_sha256 = sha256_hex(&model.safetensors_bytes()?);
        model.manifest = manifest;
        Ok(model)
    }

    /// The two files' contents: (`manifest.json`, `model.safetensors`).
    pub fn to_bytes(&self) -> Result<(Vec<u8>, Vec<u8>), ModelError> {
        let tensors = self.safetensors_bytes()?;
        let manifest = Manifest {
            safetensors_sha256: sha256_hex(&tensors),
            ..self.manifest.clone()
        };
        let mut json = serde_json::to_vec_pretty(&manifest).map_err(|e| ModelError::Write {
            path: PathBuf::from(MANIFEST_FILE),
            source: std::io::Error::other(e),
        })?;
        json.push(b'\n');
        Ok((json, tensors))
    }

    /// Writes the model folder `dir` atomically, creating its parent if needed. An existing `dir`
    /// is replaced only if it holds nothing but a model's two files (anything else is refused, so a
    /// mistyped path cannot delete unrelated data).
    pub fn save(&self, dir: &Path) -> Result<(), ModelError> {
        let (manifest, tensors) = self.to_bytes()?;
        prepare_target(dir)?;
        let staging = spikedrive_files::sibling(dir, "tmp")?;
        let result = write_folder(&staging, &manifest, &tensors)
            .and_then(|()| Ok(spikedrive_files::replace_dir(&staging, dir)?));
        if result.is_err() {
            // Best effort: the staging folder is ours and holds nothing of value.
            let _ = fs::remove_dir_all(&staging);
        }
        result
    }

    /// The tensor file: an f32 model's tensors, or a quantized model's stored ones with their
    /// dtypes.
    pub(crate) fn safetensors_bytes(&self) -> Result<Vec<u8>, ModelError> {
        let bytes: Vec<(&str, &[usize], Dtype, Vec<u8>)> = match &self.quant {
            Some(q) => q
                .tensors()
                .map(|(name, t)| {
                    let (dtype, data) = t.data.to_le_bytes();
                    (name, t.shape.as_slice(), dtype, data)
                })
                .collect(),
            None => self
                .tensors
                .iter()
                .map(|(name, t)| {
                    let data = t.data.iter().flat_map(|v| v.to_le_bytes()).collect();
                    (name.as_str(), t.shape.as_slice(), Dtype::F32, data)
                })
                .collect(),
        };
        let st_error = |e: safetensors::SafeTensorError| ModelError::Safetensors {
            path: PathBuf::from(TENSORS_FILE),
            reason: e.to_string(),
        };
        let views = bytes
            .iter()
            .map(|(name, shape, dtype, data)| {
                let dtype = match dtype {
                    Dtype::F32 => safetensors::Dtype::F32,
                    Dtype::I8 => safetensors::Dtype::I8,
                    Dtype::I32 => safetensors::Dtype::I32,
                };
                TensorView::new(dtype, shape.to_vec(), data).map(|view| (*name, view))
            })
            .collect::<Result<Vec<_>, _>>()
            .map_err(st_error)?;
        safetensors::serialize(views, None).map_err(st_error)
    }
}

/// Checks that `dir` is absent, or a folder holding only model files; creates its parent.
fn prepare_target(dir: &Path) -> Result<(), ModelError> {
    if dir.file_name().is_none() {
        return Err(ModelError::Replace {
            path: dir.to_owned(),
            reason: "the path has no final folder name".into(),
        });
    }
    if let Some(parent) = dir.parent().filter(|p| !p.as_os_str().is_empty()) {
        fs::create_dir_all(parent).map_err(|source| ModelError::Write {
            path: parent.to_owned(),
            source,
        })?;
    }
    if dir.exists() {
        check_replaceable(dir)?;
    }
    Ok(())
}

/// Refuses anything but a folder whose entries are all model files.
fn check_replaceable(dir: &Path) -> Result<(), ModelError> {
    let refuse = |reason: String| ModelError::Replace {
        path: dir.to_owned(),
        reason,
    };
    if !dir.is_dir() {
        return Err(refuse("it exists and is not a folder".into()));
    }
    let entries = fs::read_dir(dir).map_err(|source| ModelError::Read {
        path: dir.to_owned(),
        source,
    })?;
    for entry in entries {
        let entry = entry.map_err(|source| ModelError::Read {
            path: dir.to_owned(),
            source,
        })?;
        let name = entry.file_name();
        if name != MANIFEST_FILE && name != TENSORS_FILE {
            return Err(refuse(format!(
                "it holds `{}`, which is not part of a model",
                name.to_string_lossy()
            )));
        }
    }
    Ok(())
}

/// Creates `dir` with both files, each synced to disk.
fn write_folder(dir: &Path, manifest: &[u8], tensors: &[u8]) -> Result<(), ModelError> {
    fs::create_dir(dir).map_err(|source| ModelError::Write {
        path: dir.to_owned(),
        source,
    })?;
    for (name, bytes) in [(TENSORS_FILE, tensors), (MANIFEST_FILE, manifest)] {
        spikedrive_files::write_file(&dir.join(name), bytes)?;
    }
    Ok(())
}
