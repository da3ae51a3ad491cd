//! The layer graph derived from a variant and its sizes: per-layer shapes, token counts, and the one
//! list ([`tensor_specs`]) of which tensors a variant has and their shapes (`runtime/model/FORMAT.md`,
//! "Tensors").
//!
//! Convolutions have no padding (the trunk sizes of docs/architecture.md §3 imply it): output =
//! floor((in - k) / s) + 1.

use serde::{Deserialize, Serialize};

use super::sizes::{ConvSize, NetworkSizes, SensorGeometry};
use super::variant::Variant;

/// Largest tensor the format holds, in elements (4 GiB of f32; the paper's largest has 2.8 M).
pub const MAX_TENSOR_ELEMENTS: usize = 1 << 30;

/// Element type of a tensor: f32 models hold only F32; quantized models (format version 2) also
/// I8 weights and I32 fixed-point values.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Dtype {
    /// IEEE 754 binary32, little-endian.
    F32,
    /// Two's-complement 8-bit integer.
    I8,
    /// Two's-complement 32-bit integer, little-endian.
    I32,
}

impl Dtype {
    /// The name safetensors gives this dtype.
    pub fn name(self) -> &'static str {
        match self {
            Dtype::F32 => "F32",
            Dtype::I8 => "I8",
            Dtype::I32 => "I32",
        }
    }
}

/// Name, element type and shape of one tensor of a model.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TensorSpec {
    /// Dotted name, e.g. `bev.conv1.weight`.
    pub name: String,
    /// Element type.
    pub dtype: Dtype,
    /// Shape, PyTorch conventions: conv `[out, in, kh, kw]`, linear `[out, in]`, bias `[out]`.
    pub shape: Vec<usize>,
}

/// One convolution with its derived input and output sizes.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConvShape {
    /// Tensor prefix, e.g. `bev.conv1`.
    pub name: String,
    /// Input channels (after encoding for conv1).
    pub in_channels: usize,
    /// Output channels.
    pub out_channels: usize,
    /// Kernel edge (square kernel).
    pub kernel: usize,
    /// Stride on both axes.
    pub stride: usize,
    /// Input spatial size [first, second].
    pub input: [usize; 2],
    /// Output spatial size [first, second].
    pub output: [usize; 2],
}

/// One modality's trunk: encoder expansion, convolutions and the tokens they leave.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Trunk {
    /// Channels of the sensor picture before encoding.
    pub sensor_channels: usize,
    /// The convolutions, in order.
    pub convs: Vec<ConvShape>,
    /// Tokens: spatial positions of the last convolution's output (row-major in [first, second]).
    pub tokens: usize,
    /// Channels of a token (the last convolution's output channels).
    pub token_channels: usize,
}

/// The whole derived layer graph of one variant at one set of sizes.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Geometry {
    /// The BEV trunk (keys/values of the cross-attention).
    pub bev: Trunk,
    /// The pseudo-image trunk (queries of the cross-attention).
    pub lidar: Trunk,
    /// Token embedding width.
    pub embed: usize,
    /// Attention heads.
    pub heads: usize,
    /// Width of one head: embed / heads.
    pub head_dim: usize,
    /// Feed-forward width.
    pub ffn: usize,
    /// Input of the head's hidden layer: lidar tokens * embed (token-major flatten).
    pub head_input: usize,
    /// Width of the head's hidden layer.
    pub hidden: usize,
    /// Discrete actions.
    pub actions: usize,
    /// Rows of `head.out`: actions, or population * actions (action-major) for decoder variants.
    pub head_outputs: usize,
    /// Membership functions per channel, for the MF encoders.
    pub mf_count: Option<usize>,
    /// Decoder sizes, for the population variants.
    pub decoder: Option<DecoderParams>,
}

/// Population decoder: each action's M accumulated values -> hidden (ReLU) -> 1 Q-value.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DecoderParams {
    /// Output neurons per action (M).
    pub population: usize,
    /// Hidden width of the decoder MLP.
    pub hidden: usize,
}

/// Output size of a valid (unpadded) convolution, `None` when the input is smaller than the kernel
/// or kernel/stride is zero.
pub fn conv_output(input: usize, kernel: usize, stride: usize) -> Option<usize> {
    if kernel == 0 || stride == 0 || input < kernel {
        None
    } else {
        Some((input - kernel) / stride + 1)
    }
}

impl Geometry {
    /// Derives the layer graph of `variant` from its sizes. Fails with the reason, naming the layer
    /// (`bev.conv2: input 4x4 is smaller than its 5x5 kernel`), when a trunk is empty, a kernel,
    /// stride or channel count is zero, or a convolution's output would be empty.
    pub fn derive(
        variant: Variant,
        network: &NetworkSizes,
        sensors: &SensorGeometry,
    ) -> Result<Geometry, String> {
        let mf_count = variant
            .encoder()
            .has_membership()
            .then_some(network.mf_count);
        let expansion = mf_count.unwrap_or(1);
        let bev = Trunk::derive(
            "bev",
            sensors.bev.channels,
            expansion,
            sensors.bev.size,
            &network.bev_convs,
        )?;
        let lidar = Trunk::derive(
            "lidar",
            sensors.pseudo.channels,
            expansion,
            sensors.pseudo.size,
            &network.lidar_convs,
        )?;
        let decoder = variant.has_decoder().then_some(DecoderParams {
            population: network.population,
            hidden: network.decoder_hidden,
        });
        let head_outputs = match decoder {
            Some(d) => mul(
                d.population,
                network.actions,
                "network.population x network.actions",
            )?,
            None => network.actions,
        };
        Ok(Geometry {
            head_input: mul(lidar.tokens, network.embed, "lidar tokens x network.embed")?,
            bev,
            lidar,
            embed: network.embed,
            heads: network.heads,
            head_dim: network.embed.checked_div(network.heads).unwrap_or(0),
            ffn: network.ffn,
            hidden: network.hidden,
            actions: network.actions,
            head_outputs,
            mf_count,
            decoder,
        })
    }
}

impl Trunk {
    fn derive(
        prefix: &str,
        sensor_channels: usize,
        expansion: usize,
        input: [usize; 2],
        sizes: &[ConvSize],
    ) -> Result<Trunk, String> {
        if sizes.is_empty() {
            return Err(format!(
                "network.{prefix}_convs is empty: a trunk needs at least one convolution"
            ));
        }
        let mut convs = Vec::with_capacity(sizes.len());
        let encoded = mul(
            sensor_channels,
            expansion,
            "sensor channels x network.mf_count",
        )?;
        let (mut size, mut channels) = (input, encoded);
        for (i, conv) in sizes.iter().enumerate() {
            let name = format!("{prefix}.conv{}", i + 1);
            let output = conv_shape(&name, size, conv)?;
            convs.push(ConvShape {
                name,
                in_channels: channels,
                out_channels: conv.channels,
                kernel: conv.kernel,
                stride: conv.stride,
                input: size,
                output,
            });
            (size, channels) = (output, conv.channels);
        }
        Ok(Trunk {
            sensor_channels,
            convs,
            tokens: mul(size[0], size[1], "token count")?,
            token_channels: channels,
        })
    }
}

/// `a * b`, or an error naming `what` overflowed.
fn mul(a: usize, b: usize, what: &str) -> Result<usize, String> {
    a.checked_mul(b)
        .ok_or_else(|| format!("{what} overflows ({a} x {b})"))
}

/// Output size of convolution `name` on an input of `size`, or why it has none.
fn conv_shape(name: &str, size: [usize; 2], conv: &ConvSize) -> Result<[usize; 2], String> {
    for (what, value) in [
        ("kernel", conv.kernel),
        ("stride", conv.stride),
        ("channels", conv.channels),
    ] {
        if value == 0 {
            return Err(format!("{name}: {what} must be at least 1"));
        }
    }
    match (
        conv_output(size[0], conv.kernel, conv.stride),
        conv_output(size[1], conv.kernel, conv.stride),
    ) {
        (Some(first), Some(second)) => Ok([first, second]),
        _ => Err(format!(
            "{name}: input {}x{} is smaller than its {}x{} kernel (convolutions have no padding)",
            size[0], size[1], conv.kernel, conv.kernel
        )),
    }
}

/// Every tensor `variant` has at `geometry`, in a fixed order (encoder, trunks, embedding,
/// attention, feed-forward, head, decoder, LayerNorms). Names and shapes follow the tensor table of
/// `runtime/model/FORMAT.md`;
/// this is the one place that knows them.
pub fn tensor_specs(variant: Variant, geometry: &Geometry) -> Vec<TensorSpec> {
    let g = geometry;
    let mut specs = Specs(Vec::new());
    if let Some(n) = g.mf_count {
        specs.tensor("enc.bev.mf".into(), vec![g.bev.sensor_channels, n, 3]);
        specs.tensor("enc.lidar.mf".into(), vec![g.lidar.sensor_channels, n, 3]);
    }
    for conv in g.bev.convs.iter().chain(&g.lidar.convs) {
        let weight = vec![
            conv.out_channels,
            conv.in_channels,
            conv.kernel,
            conv.kernel,
        ];
        specs.tensor(format!("{}.weight", conv.name), weight);
        specs.tensor(format!("{}.bias", conv.name), vec![conv.out_channels]);
    }
    for (modality, trunk) in [("bev", &g.bev), ("lidar", &g.lidar)] {
        specs.linear(&format!("embed.{modality}"), g.embed, trunk.token_channels);
        specs.tensor(format!("embed.{modality}.pos"), vec![trunk.tokens, g.embed]);
    }
    for proj in ["q", "k", "v", "o"] {
        specs.linear(&format!("attn.{proj}"), g.embed, g.embed);
    }
    specs.linear("ffn.1", g.ffn, g.embed);
    specs.linear("ffn.2", g.embed, g.ffn);
    specs.linear("head.hidden", g.hidden, g.head_input);
    specs.linear("head.out", g.head_outputs, g.hidden);
    if let Some(d) = g.decoder {
        specs.linear("decoder.1", d.hidden, d.population);
        specs.linear("decoder.2", 1, d.hidden);
    }
    if variant == Variant::Ann {
        for norm in ["q", "kv", "ffn"] {
            specs.tensor(format!("norm.{norm}.weight"), vec![g.embed]);
            specs.tensor(format!("norm.{norm}.bias"), vec![g.embed]);
        }
    }
    specs.0
}

/// Rejects tensors over [`MAX_TENSOR_ELEMENTS`] elements, naming the first.
pub(crate) fn check_sizes(specs: &[TensorSpec]) -> Result<(), String> {
    for spec in specs {
        let elements = spec.shape.iter().try_fold(1usize, |n, &d| n.checked_mul(d));
        if elements.is_none_or(|n| n > MAX_TENSOR_ELEMENTS) {
            return Err(format!(
                "tensor `{}` of shape {:?} has more than {MAX_TENSOR_ELEMENTS} elements",
                spec.name, spec.shape
            ));
        }
    }
    Ok(())
}

/// Accumulates [`TensorSpec`]s in order.
struct Specs(Vec<TensorSpec>);

impl Specs {
    fn tensor(&mut self, name: String, shape: Vec<usize>) {
        self.0.push(TensorSpec {
            name,
            dtype: Dtype::F32,
            shape,
        });
    }

    /// A linear layer: `{name}.weight` [out, inp] and `{name}.bias` [out].
    fn linear(&mut self, name: &str, out: usize, inp: usize) {
        self.tensor(format!("{name}.weight"), vec![out, inp]);
        self.tensor(format!("{name}.bias"), vec![out]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conv_output_edges() {
        assert_eq!(conv_output(4, 5, 1), None);
        assert_eq!(conv_output(5, 5, 1), Some(1));
        assert_eq!(conv_output(5, 0, 1), None);
        assert_eq!(conv_output(5, 1, 0), None);
        // The paper trunks (docs/architecture.md §3): 128 -> 42 -> 20 -> 18 and 150 -> 48 -> 15 -> 13.
        assert_eq!(conv_output(128, 5, 3), Some(42));
        assert_eq!(conv_output(42, 3, 2), Some(20));
        assert_eq!(conv_output(20, 3, 1), Some(18));
        assert_eq!(conv_output(150, 7, 3), Some(48));
        assert_eq!(conv_output(48, 5, 3), Some(15));
        assert_eq!(conv_output(15, 3, 1), Some(13));
    }
}
