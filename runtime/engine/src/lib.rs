//! The event-driven, accumulate-only inference engine with exact op accounting.
//!
//! [`Engine::new`] takes a validated [`Model`] of any variant, re-lays out its weights for
//! contiguous scatter and allocates every per-frame buffer; [`Engine::infer`] then runs one frame
//! ([`FrameInput`]) without allocating and returns the Q-values, the greedy action and per-layer
//! [`OpCounts`] with an [`Energy`] estimate. Results depend only on the model, the frame and its
//! seed. The dense forms of these computations exist only as test oracles (`runtime/engine/tests/`).
//!
//! # Semantics (the training crate implements exactly this)
//!
//! Layouts: a picture or feature map is [first][second][channels] (channels fastest; the first
//! axis is along the road and is the conv "height"); tokens are conv output positions in row-major
//! order of (first, second); `flatten(F)` is token-major. Inputs: BEV byte `b` -> `b as f32 *
//! bev_input_scale` (1/255 as f32); pseudo-image value `v` -> `v * lidar_input_scale`, which must
//! lie in [0, 1].
//!
//! Every spiking variant, per frame: all membranes start at 0; membership degrees (and, for
//! `analog-in`, conv1's current) are computed once. Then for t = 0..T, in this order:
//! 1. encoders ([`encoder`]): BEV then pseudo-image events of step t;
//! 2. each trunk, conv by conv: current = bias + sum of weights of this step's input events,
//!    then LIF ([`neuron`]): `v <- v + (x - v) * (1/tau_m)`, spike at `v >= theta` with
//!    `v -= theta` (tau_m, theta, theta_n from the manifest's neuron parameters; paper: 2, +1, -4);
//! 3. E1, E2 = LIF(W_e S + (b + P)) per token;
//! 4. Q = LIF3(W_q E2 + b), K = LIF3(W_k E1 + b) (ternary: +1 at v >= theta with v -= theta, -1
//!    at v <= theta_n with v -= theta_n), V = LIF(W_v E1 + b);
//! 5. scores per head as integer counts, A = LIF(score) with threshold `theta / s_att`,
//!    O = LIF(sum_j A V) ([`attention`]);
//! 6. Z = LIF(W_o O + b); R = Z + E2 as spike counts in {0, 1, 2};
//! 7. H = LIF(W_1 R + b_1); F = LIF((W_2 H + b_2) + R) (the residual added after the synaptic sum);
//! 8. G = LIF(W_h flatten(F) + b_h); y_t = W_out G + b_out; lambda += y_t.
//!
//! All layers of one step see this step's spikes of the layer before (no synaptic delay). Every
//! synaptic sum is `rest + sum of value * weight` with events in ascending input index (for a
//! conv: (ky, kx, c) order; for a linear layer: input feature order), which the dense oracles
//! reproduce bit for bit. After T steps: weighted-sum variants `Q = lambda`; population variants
//! `Q_a = decoder(lambda_a)` ([`decoder`]). The `ann` variant is documented in its module.

#[macro_use]
mod avx2;
mod ann;
pub mod attention;
pub mod conv;
pub mod decoder;
pub mod encoder;
pub mod events;
pub mod linear;
mod network;
pub mod neuron;
pub mod ops;
mod spiking;

pub use encoder::rate_uniform;
pub use events::Events;
pub use network::{Engine, FrameInput, Inference, MAX_ACTIONS, Trace};
pub use ops::{Energy, LayerOps, OpCounts};

use spikedrive_model::{Model, ModelError};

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

/// Tensor lookup by name on a model.
pub(crate) struct Weights<'a>(pub(crate) &'a Model);

impl Weights<'_> {
    /// The data of tensor `name`.
    pub(crate) fn get(&self, name: &str) -> Result<&[f32], EngineError> {
        Ok(&self.0.tensor(name)?.data)
    }
}
