//! Helpers shared by the model-format integration tests: scratch folders and surgery on the two
//! files of a saved model (rewriting tensors while keeping the checksum right).

#![allow(dead_code)] // each test binary uses a different subset

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};
use serde_json::Value;
use sha2::{Digest, Sha256};
use spikedrive_model::{MANIFEST_FILE, Model, Preset, TENSORS_FILE, Variant};

/// A scratch folder under the system temp dir, removed on drop.
pub(crate) struct Scratch(pub PathBuf);

impl Scratch {
    pub(crate) fn new(tag: &str) -> Scratch {
        static NEXT: AtomicUsize = AtomicUsize::new(0);
        let n = NEXT.fetch_add(1, Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("spikedrive-{tag}-{}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Scratch(dir)
    }

    pub(crate) fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

pub(crate) fn tiny() -> Preset {
    Preset::by_name("tiny").unwrap()
}

/// A saved random tiny model of `variant` in a fresh scratch folder; returns (scratch, model dir).
pub(crate) fn saved(variant: Variant) -> (Scratch, PathBuf) {
    let scratch = Scratch::new("model");
    let dir = scratch.path("m");
    Model::random(variant, &tiny(), 11)
        .unwrap()
        .save(&dir)
        .unwrap();
    (scratch, dir)
}

pub(crate) fn read_manifest(dir: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(dir.join(MANIFEST_FILE)).unwrap()).unwrap()
}

pub(crate) fn write_manifest(dir: &Path, manifest: &Value) {
    std::fs::write(
        dir.join(MANIFEST_FILE),
        serde_json::to_vec_pretty(manifest).unwrap(),
    )
    .unwrap();
}

/// One tensor as raw safetensors parts.
pub(crate) struct RawTensor {
    pub(crate) dtype: Dtype,
    pub(crate) shape: Vec<usize>,
    pub(crate) bytes: Vec<u8>,
}

impl RawTensor {
    pub(crate) fn f32(shape: Vec<usize>, values: &[f32]) -> RawTensor {
        RawTensor {
            dtype: Dtype::F32,
            shape,
            bytes: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        }
    }

    pub(crate) fn values(&self) -> Vec<f32> {
        self.bytes
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
            .collect()
    }
}

/// The tensors of the saved model in `dir`, by name.
pub(crate) fn read_tensors(dir: &Path) -> Vec<(String, RawTensor)> {
    let bytes = std::fs::read(dir.join(TENSORS_FILE)).unwrap();
    let file = SafeTensors::deserialize(&bytes).unwrap();
    let mut out: Vec<_> = file
        .iter()
        .map(|(name, v)| {
            (
                name.to_owned(),
                RawTensor {
                    dtype: v.dtype(),
                    shape: v.shape().to_vec(),
                    bytes: v.data().to_vec(),
                },
            )
        })
        .collect();
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out
}

/// Replaces the tensor file of `dir` with `tensors` and updates the manifest's checksum, so only
/// the tensor contents differ from a valid model.
pub(crate) fn write_tensors(dir: &Path, tensors: &[(String, RawTensor)]) {
    let views: Vec<_> = tensors
        .iter()
        .map(|(name, t)| {
            (
                name.as_str(),
                TensorView::new(t.dtype, t.shape.clone(), &t.bytes).unwrap(),
            )
        })
        .collect();
    let bytes = safetensors::serialize(views, None).unwrap();
    std::fs::write(dir.join(TENSORS_FILE), &bytes).unwrap();
    fix_checksum(dir);
}

/// Sets the manifest's checksum to the tensor file's actual SHA-256.
pub(crate) fn fix_checksum(dir: &Path) {
    let bytes = std::fs::read(dir.join(TENSORS_FILE)).unwrap();
    let hex: String = Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    let mut manifest = read_manifest(dir);
    manifest["safetensors_sha256"] = Value::String(hex);
    write_manifest(dir, &manifest);
}

/// Applies `edit` to the named tensor of the saved model in `dir` (checksum kept right).
pub(crate) fn edit_tensor(dir: &Path, name: &str, edit: impl FnOnce(&mut RawTensor)) {
    let mut tensors = read_tensors(dir);
    let (_, tensor) = tensors.iter_mut().find(|(n, _)| n == name).unwrap();
    edit(tensor);
    write_tensors(dir, &tensors);
}
