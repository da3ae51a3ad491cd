//! The event-driven, accumulate-only inference engine with exact op accounting.
//!
//! [`Engine::new`] takes a validated [`Model`](spikedrive_model::Model) of any variant, re-lays out its weights for
//! contiguous scatter and allocates every per-frame buffer; [`Engine::infer`] then runs one frame
//! ([`FrameInput`]) without allocating and returns the Q-values, the greedy action and per-layer
//! [`OpCounts`] with an [`Energy`] estimate. Results depend only on the model, the frame and its
//! seed. The dense forms of these computations exist only as test oracles (`runtime/engine/tests/`).
//!
//! # Semantics (the training crate implements exactly this)
//!
//! Layouts: a picture or feature map is `[first][second][channels]` (channels fastest; the first
//! axis is along the road and is the conv "height"); tokens are conv output positions in row-major
//! order of (first, second); `flatten(F)` is token-major. Inputs: BEV byte `b` -> `b as f32 *
//! bev_input_scale` (1/255 as f32); pseudo-image value `v` -> `v * lidar_input_scale`, which must
//! lie in [0, 1].
//!
//! Every spiking variant, per frame: all membranes start at 0; membership degrees (and, for
//! `analog-in`, conv1's current) are computed once. Then for t = 0..T, in this order:
//! 1. encoders (`encoder`): BEV then pseudo-image events of step t;
//! 2. each trunk, conv by conv: current = bias + sum of weights of this step's input events,
//!    then LIF (`neuron`): `v <- v + (x - v) * (1/tau_m)`, spike at `v >= theta` with
//!    `v -= theta` (tau_m, theta, theta_n from the manifest's neuron parameters; paper: 2, +1, -4);
//! 3. E1, E2 = LIF(W_e S + (b + P)) per token;
//! 4. Q = LIF3(W_q E2 + b), K = LIF3(W_k E1 + b) (ternary: +1 at v >= theta with v -= theta, -1
//!    at v <= theta_n with v -= theta_n), V = LIF(W_v E1 + b);
//! 5. scores per head as integer counts, A = LIF(score) with threshold `theta / s_att`,
//!    O = LIF(sum_j A V) (`attention`);
//! 6. Z = LIF(W_o O + b); R = Z + E2 as spike counts in {0, 1, 2};
//! 7. H = LIF(W_1 R + b_1); F = LIF((W_2 H + b_2) + R) (the residual added after the synaptic sum);
//! 8. G = LIF(W_h flatten(F) + b_h); y_t = W_out G + b_out; lambda += y_t.
//!
//! All layers of one step see this step's spikes of the layer before (no synaptic delay). Every
//! synaptic sum is `rest + sum of value * weight` with events in ascending input index (for a
//! conv: (ky, kx, c) order; for a linear layer: input feature order), which the dense oracles
//! reproduce bit for bit. After T steps: weighted-sum variants `Q = lambda`; population variants
//! `Q_a = decoder(lambda_a)` (`decoder`). The `ann` variant is documented in its module.
//!
//! # Modules
//!
//! Kernels: `encoder`, `conv` (per-step scatter) and `conv::raster` (a chunk of steps with its
//! LIF neurons), `linear`, `attention`, `neuron`, `decoder`. Their shared pieces: `events` (event
//! lists, the `Scatter` trait), `pack` (flag bytes into event lists), `tensors` (lookup and
//! length checks), `simd` (the one choice of vector copies), `pages` (large weight arrays in huge
//! pages), `error`. Networks: `spiking`, `ann` and `quant` (the integer network of quantized
//! models, with its own kernels; docs/quantization.md), assembled by `network` (the
//! [`Engine`]); every layer books its counts and spikes into `ledger`. Imports run one way
//! (networks import kernels and the ledger, kernels import `neuron` and the shared pieces, nothing
//! imports a network), so no two files import each other (`tools/module_graph.py
//! runtime/engine/src` checks it).

#[macro_use]
mod simd;
mod ann;
mod attention;
mod conv;
mod decoder;
mod encoder;
mod error;
mod events;
mod ledger;
mod linear;
mod network;
mod neuron;
mod pack;
mod pages;
mod quant;
mod spiking;
mod tensors;
#[cfg(test)]
mod testing;

pub use encoder::{episode_frame_seed, rate_uniform};
pub use error::EngineError;
pub use ledger::{Energy, LayerOps, OpCounts, Trace};
pub use network::{Engine, FrameInput, Inference, MAX_ACTIONS};
