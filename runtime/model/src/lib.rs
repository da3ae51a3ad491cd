//! The model format (docs/architecture.md §6; the byte-level description is `runtime/model/FORMAT.md`).
//!
//! A model is a folder with `manifest.json` ([`Manifest`]: format version, variant, sizes, derived
//! layer graph, neuron/encoder/decoder parameters, sensor geometry, policy frequency, provenance,
//! tensor list, SHA-256 of the tensor file) and `model.safetensors` (every tensor, f32; quantized
//! models, format version 2, hold I8 weights and I32 fixed-point values: [`Model::quantize`],
//! [`Model::quantized`]). [`Model::load`]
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
mod model;
mod preset;
mod quant;
mod quant_tensors;
mod quantize;
mod sizes;
mod variant;
mod write;

pub use error::ModelError;
pub use graph::{
    ConvShape, DecoderParams, Dtype, Geometry, MAX_TENSOR_ELEMENTS, TensorSpec, Trunk, conv_output,
    tensor_specs,
};
pub use init::default_gain;
pub use load::check_membership;
pub use manifest::{EncoderParams, FLOAT_FORMAT_VERSION, FORMAT_VERSION, Manifest, Provenance};
pub use model::{MANIFEST_FILE, Model, TENSORS_FILE, Tensor};
pub use preset::{Preset, PresetError};
pub use quant::{
    CURRENT_LIMIT, Granularity, INPUT_FRACTION_BITS, LEAK_FRACTION_BITS, Leak, MAX_BITS,
    MEMBRANE_SHIFT, MIN_BITS, Quantization, layer_neurons, quant_tensor_specs, supports,
};
pub use quant_tensors::{QuantTensor, QuantTensors, TensorData};
pub use sizes::{
    BevGeometry, ConvSize, LidarGeometry, NetworkSizes, NeuronParams, PseudoGeometry,
    SensorGeometry,
};
pub use variant::{EncoderKind, UnknownVariant, Variant};
