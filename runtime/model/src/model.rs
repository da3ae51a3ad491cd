//! The validated model: a manifest and its tensors, and the two file names of a model folder.

use std::collections::BTreeMap;

use super::error::ModelError;
use super::graph::Geometry;
use super::manifest::Manifest;
use super::quant_tensors::QuantTensors;
use super::variant::Variant;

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
/// tensors by their spec without further checks. A quantized model (format version 2) also holds
/// its stored fixed-point tensors ([`Model::quantized`]); its f32 tensors are then their values
/// times their units.
#[derive(Clone, Debug, PartialEq)]
pub struct Model {
    pub(crate) manifest: Manifest,
    pub(crate) tensors: BTreeMap<String, Tensor>,
    pub(crate) quant: Option<Box<QuantTensors>>,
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

    /// The stored fixed-point tensors and scheme of a quantized model; `None` for an f32 model.
    pub fn quantized(&self) -> Option<&QuantTensors> {
        self.quant.as_deref()
    }

    /// Total number of parameters (elements of all tensors).
    pub fn parameter_count(&self) -> usize {
        self.tensors.values().map(|t| t.data.len()).sum()
    }
}
