//! A model's tensors as the kernels read them: lookup by name, and the length check of a
//! tensor against the size its layer needs.

use crate::error::EngineError;
use spikedrive_model::Model;

/// Tensor lookup by name on a model.
pub(crate) struct Weights<'a>(pub(crate) &'a Model);

impl Weights<'_> {
    /// The data of tensor `name`.
    pub(crate) fn get(&self, name: &str) -> Result<&[f32], EngineError> {
        Ok(&self.0.tensor(name)?.data)
    }
}

/// Fails with a [`EngineError::Shape`] of `layer` unless tensor `tensor` has `expected` values.
pub(crate) fn expect_len(
    layer: &str,
    tensor: &str,
    got: usize,
    expected: usize,
) -> Result<(), EngineError> {
    if got == expected {
        Ok(())
    } else {
        Err(EngineError::Shape {
            layer: layer.to_owned(),
            reason: format!("{tensor} has {got} values, expected {expected}"),
        })
    }
}
