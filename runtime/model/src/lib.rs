//! The model format (docs/architecture.md §6; the byte-level description is `runtime/model/FORMAT.md`).
//!
//! A model is a folder with `manifest.json` ([`Manifest`]: format version, variant, sizes, derived
//! layer graph, neuron/encoder/decoder parameters, sensor geometry, policy frequency, provenance,
//! tensor list, SHA-256 of the tensor file) and `model.safetensors` (every tensor, f32). [`Model::load`]
//! validates all of it against [`tensor_specs`] and fails with a [`ModelError`] naming the file,
//! tensor and problem; [`Model::save`] writes both files atomically. [`Preset`]s give the sizes by name.
//!
//! ```
//! use spikedrive_model::{Model, Preset, Variant};
//! let preset = Preset::by_name("tiny").unwrap();
//! let model = Model::random(Variant::Fuzzy, &preset, 7).unwrap();
//! let rows = preset.network.actions * preset.network.population; // action-major population rows
//! assert_eq!(model.tensor("head.out.weight").unwrap().shape, [rows, preset.network.hidden]);
//! ```

mod error;
mod graph;
mod init;
mod load;
mod manifest;
mod preset;
mod variant;
mod write;

use std::collections::BTreeMap;

pub use error::ModelError;
pub use graph::{
    ConvShape, DecoderParams, Dtype, Geometry, MAX_TENSOR_ELEMENTS, TensorSpec, Trunk, conv_output,
    tensor_specs,
};
pub use init::default_gain;
pub use load::check_membership;
pub use manifest::{EncoderParams, FORMAT_VERSION, Manifest, Provenance};
pub use preset::{
    BevGeometry, ConvSize, LidarGeometry, NetworkSizes, NeuronParams, Preset, PresetError,
    PseudoGeometry, SensorGeometry,
};
pub use variant::{EncoderKind, UnknownVariant, Variant};

/// File name of the manifest inside a model folder.
pub const MANIFEST_FILE: &str = "manifest.json";
/// File name of the tensor file inside a model folder.
pub const TENSORS_FILE: &str = "model.safetensors";

/// One dense f32 tensor, row-major (C order) in `shape`.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    /// Extent of each axis.
    pub shape: Vec<usize>,
    /// `shape.iter().product()` values, row-major.
    pub data: Vec<f32>,
}

/// A validated model: a manifest and exactly the tensors [`tensor_specs`] names for it, each with
/// the listed shape and only finite values. Every constructor checks this, so holders can index
/// tensors by their spec without further checks.
#[derive(Clone, Debug, PartialEq)]
pub struct Model {
    manifest: Manifest,
    tensors: BTreeMap<String, Tensor>,
}

impl Model {
    /// The manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// The variant (shorthand for `manifest().variant`).
    pub fn variant(&self) -> Variant {
        self.manifest.variant
    }

    /// The derived layer graph (shorthand for `manifest().geometry`).
    pub fn geometry(&self) -> &Geometry {
        &self.manifest.geometry
    }

    /// The tensor `name`, or [`ModelError::UnknownTensor`] if this variant has no such tensor.
    pub fn tensor(&self, name: &str) -> Result<&Tensor, ModelError> {
        self.tensors
            .get(name)
            .ok_or_else(|| ModelError::UnknownTensor(name.to_owned()))
    }

    /// All tensors, by name in lexicographic order.
    pub fn tensors(&self) -> impl Iterator<Item = (&str, &Tensor)> {
        self.tensors
            .iter()
            .map(|(name, tensor)| (name.as_str(), tensor))
    }

    /// Total number of parameters (elements of all tensors).
    pub fn parameter_count(&self) -> usize {
        self.tensors.values().map(|t| t.data.len()).sum()
    }
}
