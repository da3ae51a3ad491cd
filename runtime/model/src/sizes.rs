//! The sizes a preset and a manifest hold: sensor geometry, network sizes and the spiking dynamics.
//! Plain data; [`crate::Preset`] validates them together.

use serde::{Deserialize, Serialize};

/// Geometry of the two picture-like inputs and of the LiDAR they are made from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorGeometry {
    /// The BEV (GrayscaleObservation) picture.
    pub bev: BevGeometry,
    /// The raw LiDAR.
    pub lidar: LidarGeometry,
    /// The LiDAR pseudo-image (occupancy grid).
    pub pseudo: PseudoGeometry,
}

/// BEV picture geometry: `size` is [first, second] as GrayscaleObservation indexes it ([x, y]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BevGeometry {
    /// Pixels along [first axis (road x), second axis (road y)].
    pub size: [usize; 2],
    /// Pixels per metre.
    pub scaling: f64,
    /// Picture channels (stacked frames); the pixel values are 0..=255.
    pub channels: usize,
}

/// Raw LiDAR geometry.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LidarGeometry {
    /// Rays (angular sectors) over 360 degrees.
    pub cells: usize,
    /// Maximum range in metres.
    pub range: f64,
}

/// Pseudo-image geometry: ego-centred grid with the BEV's axes; values in [0, 1].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PseudoGeometry {
    /// Cells along [first axis, second axis].
    pub size: [usize; 2],
    /// Cell edge in metres.
    pub cell: f64,
    /// Image channels.
    pub channels: usize,
}

/// One convolution of a trunk: square kernel, equal stride on both axes, no padding.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConvSize {
    /// Kernel edge.
    pub kernel: usize,
    /// Stride on both axes.
    pub stride: usize,
    /// Output channels.
    pub channels: usize,
}

/// Sizes of the network, shared by every variant (a variant uses the parts it has).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetworkSizes {
    /// Convolutions of the BEV trunk, in order (tensors `bev.conv1`, `bev.conv2`, ...).
    pub bev_convs: Vec<ConvSize>,
    /// Convolutions of the pseudo-image trunk, in order (tensors `lidar.conv1`, ...).
    pub lidar_convs: Vec<ConvSize>,
    /// Token embedding width.
    pub embed: usize,
    /// Attention heads; must divide `embed`.
    pub heads: usize,
    /// Feed-forward width.
    pub ffn: usize,
    /// Width of the head's hidden layer.
    pub hidden: usize,
    /// Discrete actions.
    pub actions: usize,
    /// Membership functions per input channel (N) of the fuzzy/gauss encoders.
    pub mf_count: usize,
    /// Output neurons per action (M) of the population variants.
    pub population: usize,
    /// Hidden width of the decoder MLP of the population variants.
    #[serde(default = "default_decoder_hidden")]
    pub decoder_hidden: usize,
}

/// Spiking dynamics of every spiking variant.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NeuronParams {
    /// Time steps per frame (T).
    pub time_steps: usize,
    /// LIF membrane time constant: v <- v + (x - v) / tau_m.
    pub tau_m: f64,
    /// Positive firing threshold (binary and ternary neurons).
    pub threshold: f64,
    /// Negative firing threshold of ternary neurons.
    pub threshold_neg: f64,
    /// Fixed scale of the attention scores, folded into the score neurons' threshold.
    pub attention_scale: f64,
}

/// The paper leaves the decoder's hidden width open ("single hidden layer with ReLU"); 16 is ours.
fn default_decoder_hidden() -> usize {
    16
}
