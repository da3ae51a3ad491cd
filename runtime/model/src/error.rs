//! [`ModelError`]: every way reading, checking or writing a model can fail. Each message names the
//! file (and the tensor, where there is one) and the problem.

use std::path::PathBuf;

use super::preset::PresetError;

/// Why a model could not be loaded, built or saved.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// A file could not be read.
    #[error("cannot read {}: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A file or folder could not be written.
    #[error("cannot write {}: {source}", path.display())]
    Write {
        /// The file or folder.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The manifest is not JSON, or lacks / mistypes / adds a field.
    #[error("{}: not a valid manifest: {source}", path.display())]
    ManifestSyntax {
        /// The manifest file.
        path: PathBuf,
        /// The cause (with line and column).
        source: serde_json::Error,
    },
    /// The manifest's `format_version` is missing or not the one this build reads.
    #[error("{}: unsupported format_version {found} (this build reads versions 1 to {supported})", path.display())]
    UnsupportedVersion {
        /// The manifest file.
        path: PathBuf,
        /// The value found, as JSON (`none` if absent).
        found: String,
        /// [`super::FORMAT_VERSION`].
        supported: u32,
    },
    /// The manifest contradicts itself (stored layer graph or tensor list differs from the one its
    /// sizes give, invalid sizes, malformed checksum).
    #[error("{}: inconsistent manifest: {reason}", path.display())]
    Inconsistent {
        /// The manifest file.
        path: PathBuf,
        /// What does not match.
        reason: String,
    },
    /// The tensor file is not a well-formed safetensors file (truncated, bad header, bad offsets).
    #[error("{}: not a valid safetensors file: {reason}", path.display())]
    Safetensors {
        /// The tensor file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The tensor file's SHA-256 differs from the manifest's: corrupted, or not the file the
    /// manifest was written with.
    #[error("{}: checksum mismatch (corrupted or replaced file): manifest says sha256 {expected}, file has {actual}", path.display())]
    Checksum {
        /// The tensor file.
        path: PathBuf,
        /// The manifest's `safetensors_sha256`.
        expected: String,
        /// The file's actual SHA-256.
        actual: String,
    },
    /// The tensor names differ from the variant's; both directions are listed.
    #[error("{}: tensors do not match the variant: missing [{}], unexpected [{}]", path.display(), missing.join(", "), unexpected.join(", "))]
    TensorNames {
        /// The tensor file.
        path: PathBuf,
        /// Names the variant needs that are absent.
        missing: Vec<String>,
        /// Names present that the variant does not have.
        unexpected: Vec<String>,
    },
    /// A tensor's dtype is not the one the manifest lists for it.
    #[error("{}: tensor `{tensor}` has dtype {found}, expected {expected}", path.display())]
    Dtype {
        /// The tensor file.
        path: PathBuf,
        /// The tensor.
        tensor: String,
        /// Its dtype as safetensors names it.
        found: String,
        /// The dtype the manifest lists (F32 for every tensor of an f32 model).
        expected: String,
    },
    /// A quantized model's fixed-point values break the scheme (weight beyond the bit width,
    /// non-positive scale, threshold out of range, a current that could overflow).
    #[error("{}: quantized tensor `{tensor}`: {reason}", path.display())]
    Quantized {
        /// The tensor file.
        path: PathBuf,
        /// The tensor or layer.
        tensor: String,
        /// What is wrong.
        reason: String,
    },
    /// [`crate::Model::quantize`] cannot quantize this model at these settings.
    #[error("cannot quantize: {0}")]
    Quantize(String),
    /// A tensor's shape differs from its spec.
    #[error("{}: tensor `{tensor}` has shape {found:?}, expected {expected:?}", path.display())]
    Shape {
        /// The tensor file.
        path: PathBuf,
        /// The tensor.
        tensor: String,
        /// The spec's shape.
        expected: Vec<usize>,
        /// The shape found.
        found: Vec<usize>,
    },
    /// A tensor holds NaN or an infinity.
    #[error("{}: tensor `{tensor}` element {index} is {value}; weights must be finite", path.display())]
    NonFinite {
        /// The tensor file.
        path: PathBuf,
        /// The tensor.
        tensor: String,
        /// Flat (row-major) index of the first bad element.
        index: usize,
        /// The bad value.
        value: f32,
    },
    /// Membership-function parameters the encoder cannot use.
    #[error("{}: tensor `{tensor}`: {reason}", path.display())]
    Membership {
        /// The tensor file.
        path: PathBuf,
        /// The tensor.
        tensor: String,
        /// What is wrong, naming the channel and function.
        reason: String,
    },
    /// [`crate::Model::tensor`] was asked for a name the model does not have.
    #[error("this model has no tensor `{0}`")]
    UnknownTensor(String),
    /// The preset a model was to be built from is invalid.
    #[error(transparent)]
    Preset(#[from] PresetError),
    /// [`crate::Model::random_with_gain`] was given a gain that is not positive and finite.
    #[error("initialisation gain must be positive and finite, got {0}")]
    InvalidGain(f32),
    /// [`crate::Model::save`] will not replace this path.
    #[error("refusing to replace {}: {reason}", path.display())]
    Replace {
        /// The target folder.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// Writing a file or replacing the model folder failed.
    #[error(transparent)]
    Output(#[from] spikedrive_files::AtomicError),
}
