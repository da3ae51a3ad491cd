//! Why the engine could not be built or could not run a frame.

use spikedrive_model::ModelError;

/// Why the engine could not be built or could not run a frame.
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    /// A tensor the engine needs is missing from the model.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// A layer's tensors or sizes do not fit together.
    #[error("layer {layer}: {reason}")]
    Shape {
        /// The layer (tensor prefix).
        layer: String,
        /// What does not fit.
        reason: String,
    },
    /// The model is valid but outside what this engine runs.
    #[error("unsupported model: {reason}")]
    Unsupported {
        /// Why.
        reason: String,
    },
    /// A frame input has the wrong number of values.
    #[error("frame input `{input}` has {got} values, expected {expected}")]
    InputLength {
        /// `bev` or `pseudo`.
        input: &'static str,
        /// Values the model's sensor geometry needs.
        expected: usize,
        /// Values given.
        got: usize,
    },
    /// A frame input value is not finite or outside [0, 1].
    #[error(
        "frame input `{input}` value {value} at index {index} is not a finite number in [0, 1]"
    )]
    InputValue {
        /// `pseudo`.
        input: &'static str,
        /// Position of the first bad value.
        index: usize,
        /// The value.
        value: f32,
    },
}
