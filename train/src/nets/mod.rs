//! The differentiable networks of the variant table of docs/architecture.md §3, built with tch
//! from a runtime [`Preset`] and a [`Variant`]. [`QNet`] owns the parameters, named exactly as the
//! runtime's model format names its tensors (`bev.conv1.weight`, `embed.lidar.pos`,
//! `head.out.bias`, ...), so export is a copy by name. The spiking forward pass lives in
//! [`spiking`], the `ann` baseline in [`ann`], the neuron and membership-function primitives in
//! [`surrogate`].

pub mod ann;
mod conv;
mod encoded_conv;
mod scan;
pub mod spiking;
pub mod surrogate;
mod tape;

use tape::Neurons;
pub use tape::Tape;

use spikedrive_model::{ConvSize, EncoderKind, Preset, Variant};
use tch::Tensor;
use tch::nn;

use surrogate::LifParams;

/// Smallest gap kept between a triangle's a, b and c after every optimiser step.
pub const MF_GAP: f64 = 1e-3;

/// Network sizes resolved from a preset for one variant: input shapes, conv geometry, token counts.
#[derive(Clone, Debug)]
pub struct NetSpec {
    /// The family member.
    pub variant: Variant,
    /// BEV input [channels, first, second].
    pub bev_input: [i64; 3],
    /// Pseudo-image input [channels, first, second].
    pub lidar_input: [i64; 3],
    /// BEV trunk convolutions.
    pub bev_convs: Vec<ConvSize>,
    /// Pseudo-image trunk convolutions.
    pub lidar_convs: Vec<ConvSize>,
    /// Tokens of the BEV trunk (keys/values).
    pub bev_tokens: i64,
    /// Tokens of the pseudo-image trunk (queries).
    pub lidar_tokens: i64,
    /// Embedding width.
    pub embed: i64,
    /// Attention heads.
    pub heads: i64,
    /// Feed-forward width.
    pub ffn: i64,
    /// Head hidden width.
    pub hidden: i64,
    /// Discrete actions.
    pub actions: i64,
    /// Membership functions per channel (N).
    pub mf_count: i64,
    /// Output neurons per action (M) of the population variants.
    pub population: i64,
    /// Decoder MLP hidden width.
    pub decoder_hidden: i64,
    /// Time steps per frame (T).
    pub steps: i64,
    /// LIF constants.
    pub lif: LifParams,
    /// Attention score scale s_att.
    pub attention_scale: f64,
}

impl NetSpec {
    /// Resolves the sizes of `variant` from a (validated) preset.
    pub fn new(preset: &Preset, variant: Variant) -> NetSpec {
        let s = &preset.sensors;
        let n = &preset.network;
        let bev_input = [
            s.bev.channels as i64,
            s.bev.size[0] as i64,
            s.bev.size[1] as i64,
        ];
        let lidar_input = [
            s.pseudo.channels as i64,
            s.pseudo.size[0] as i64,
            s.pseudo.size[1] as i64,
        ];
        NetSpec {
            variant,
            bev_tokens: tokens(bev_input, &n.bev_convs),
            lidar_tokens: tokens(lidar_input, &n.lidar_convs),
            bev_input,
            lidar_input,
            bev_convs: n.bev_convs.clone(),
            lidar_convs: n.lidar_convs.clone(),
            embed: n.embed as i64,
            heads: n.heads as i64,
            ffn: n.ffn as i64,
            hidden: n.hidden as i64,
            actions: n.actions as i64,
            mf_count: n.mf_count as i64,
            population: n.population as i64,
            decoder_hidden: n.decoder_hidden as i64,
            steps: preset.spiking.time_steps as i64,
            lif: LifParams {
                tau_m: preset.spiking.tau_m,
                threshold: preset.spiking.threshold,
                threshold_neg: preset.spiking.threshold_neg,
            },
            attention_scale: preset.spiking.attention_scale,
        }
    }

    /// Width of the head's output layer: M x actions for population variants, actions otherwise.
    pub fn out_width(&self) -> i64 {
        if self.variant.has_decoder() {
            self.population * self.actions
        } else {
            self.actions
        }
    }

    /// Input channels of a trunk's first convolution: C x N for the membership-function encoders.
    fn conv1_in(&self, channels: i64) -> i64 {
        if self.variant.encoder().has_membership() {
            channels * self.mf_count
        } else {
            channels
        }
    }
}

/// Spatial size after a trunk of valid (unpadded) convolutions, as tokens (first x second).
fn tokens(input: [i64; 3], convs: &[ConvSize]) -> i64 {
    let out = |size: i64| {
        convs
            .iter()
            .fold(size, |s, c| (s - c.kernel as i64) / c.stride as i64 + 1)
    };
    out(input[1]) * out(input[2])
}

/// One modality's trunk: the convolutions, the token embedding and the positional term.
#[derive(Debug)]
pub(crate) struct Trunk {
    pub(crate) convs: Vec<nn::Conv2D>,
    /// Each convolution's stride (`nn::Conv2D` keeps its configuration private).
    pub(crate) strides: Vec<i64>,
    pub(crate) embed: nn::Linear,
    pub(crate) pos: Tensor,
    /// Membership functions `[C, N, 3]` (fuzzy/gauss only).
    pub(crate) mf: Option<Tensor>,
}

/// A Q-network of one variant: parameters registered in a [`nn::VarStore`] under the runtime's
/// tensor names. Inputs are frames as f32 in [0, 1]: BEV `[B, C, X, Y]` (pixels / 255) and the
/// pseudo-image `[B, C, X, Y]`.
#[derive(Debug)]
pub struct QNet {
    pub(crate) spec: NetSpec,
    pub(crate) bev: Trunk,
    pub(crate) lidar: Trunk,
    pub(crate) q: nn::Linear,
    pub(crate) k: nn::Linear,
    pub(crate) v: nn::Linear,
    pub(crate) o: nn::Linear,
    pub(crate) ffn1: nn::Linear,
    pub(crate) ffn2: nn::Linear,
    pub(crate) head_hidden: nn::Linear,
    pub(crate) head_out: nn::Linear,
    /// Decoder MLP (population variants).
    pub(crate) decoder: Option<(nn::Linear, nn::Linear)>,
    /// LayerNorms `norm.q`, `norm.kv`, `norm.ffn` (`ann` only).
    pub(crate) norms: Option<[nn::LayerNorm; 3]>,
}

/// Named per-layer activity of one forward pass (spiking variants), each `[T, B, ...]`, in network
/// order; names follow the tensor names of the layer that produced them (`bev.conv1`, `attn.score`...).
pub type Trace = Vec<(String, Tensor)>;

impl QNet {
    /// Registers the parameters of `spec.variant` under `root`. Their values are placeholders (tch's
    /// defaults; membership functions all 0.5, which is not a valid triangle): load real parameters
    /// with `export::load_into`, e.g. the runtime's seeded initialisation `Model::random_with_gain`.
    pub fn new(root: &nn::Path, spec: NetSpec) -> QNet {
        let bev = trunk(
            &(root / "bev"),
            root,
            "bev",
            &spec,
            spec.bev_input,
            spec.bev_tokens,
            &spec.bev_convs,
        );
        let lidar = trunk(
            &(root / "lidar"),
            root,
            "lidar",
            &spec,
            spec.lidar_input,
            spec.lidar_tokens,
            &spec.lidar_convs,
        );
        let (e, f, h) = (spec.embed, spec.ffn, spec.hidden);
        let attn = root / "attn";
        let lin = |p: nn::Path, i: i64, o: i64| nn::linear(p, i, o, Default::default());
        let decoder = spec.variant.has_decoder().then(|| {
            let d = root / "decoder";
            (
                lin(&d / "1", spec.population, spec.decoder_hidden),
                lin(&d / "2", spec.decoder_hidden, 1),
            )
        });
        let norms = (!spec.variant.is_spiking()).then(|| {
            let n = root / "norm";
            let ln = |name: &str| nn::layer_norm(&n / name, vec![e], Default::default());
            [ln("q"), ln("kv"), ln("ffn")]
        });
        QNet {
            bev,
            lidar,
            q: lin(&attn / "q", e, e),
            k: lin(&attn / "k", e, e),
            v: lin(&attn / "v", e, e),
            o: lin(&attn / "o", e, e),
            ffn1: lin(root / "ffn" / "1", e, f),
            ffn2: lin(root / "ffn" / "2", f, e),
            head_hidden: lin(root / "head" / "hidden", spec.lidar_tokens * e, h),
            head_out: lin(root / "head" / "out", h, spec.out_width()),
            decoder,
            norms,
            spec,
        }
    }

    /// The sizes this network was built with.
    pub fn spec(&self) -> &NetSpec {
        &self.spec
    }

    /// Q-values `[B, actions]` of a batch of frames (see [`QNet`] for the input contract); `seeds`
    /// holds one rate-encoder seed per frame (read by the `rate` variant only).
    pub fn forward(&self, bev: &Tensor, pseudo: &Tensor, seeds: &[u64]) -> Tensor {
        self.forward_with(bev, pseudo, seeds, Neurons::Graph)
    }

    /// As [`QNet::forward`], for a gradient: the spiking populations are cut onto `tape`, and
    /// `tape.backward(&loss)` (not `loss.backward()`) fills the parameters' gradients. Faster than
    /// the graph formulation on CPU, with the same Q-values (the `ann` baseline has no
    /// populations: its tape stays empty).
    pub fn forward_taped(
        &self,
        bev: &Tensor,
        pseudo: &Tensor,
        seeds: &[u64],
        tape: &Tape,
    ) -> Tensor {
        self.forward_with(bev, pseudo, seeds, Neurons::Tape(tape))
    }

    /// As [`QNet::forward`] with every neuron update a tensor op of its own, as a network written in
    /// PyTorch runs (the same Q-values; slower on CPU): the libtorch baseline of the runtime's
    /// benchmarks.
    pub fn forward_per_op(&self, bev: &Tensor, pseudo: &Tensor, seeds: &[u64]) -> Tensor {
        self.forward_with(bev, pseudo, seeds, Neurons::PerOp)
    }

    fn forward_with(
        &self,
        bev: &Tensor,
        pseudo: &Tensor,
        seeds: &[u64],
        neurons: Neurons,
    ) -> Tensor {
        if self.spec.variant.is_spiking() {
            spiking::forward(self, (bev, pseudo), seeds, neurons, None)
        } else {
            ann::forward(self, bev, pseudo)
        }
    }

    /// As [`QNet::forward`] for a spiking variant, also returning every layer's spikes (`None` for
    /// `ann`, which has no spikes).
    pub fn forward_trace(
        &self,
        bev: &Tensor,
        pseudo: &Tensor,
        seeds: &[u64],
    ) -> Option<(Tensor, Trace)> {
        let mut trace = Trace::new();
        self.spec.variant.is_spiking().then(|| {
            (
                spiking::forward(self, (bev, pseudo), seeds, Neurons::Graph, Some(&mut trace)),
                trace,
            )
        })
    }

    /// Keeps the learnable membership functions valid after a parameter update: triangles ordered
    /// a < b < c, Gaussian widths positive.
    pub fn constrain(&mut self) {
        let kind = self.spec.variant.encoder();
        for mf in [&mut self.bev.mf, &mut self.lidar.mf].into_iter().flatten() {
            match kind {
                EncoderKind::Triangular => surrogate::order_triangles(mf, MF_GAP),
                EncoderKind::Gaussian => surrogate::floor_sigma(mf, MF_GAP),
                EncoderKind::Analog | EncoderKind::Rate => {}
            }
        }
    }
}

fn trunk(
    path: &nn::Path,
    root: &nn::Path,
    name: &str,
    spec: &NetSpec,
    input: [i64; 3],
    tokens: i64,
    convs: &[ConvSize],
) -> Trunk {
    let mut in_ch = spec.conv1_in(input[0]);
    let mut layers = Vec::with_capacity(convs.len());
    let strides = convs.iter().map(|c| c.stride as i64).collect();
    for (i, c) in convs.iter().enumerate() {
        let cfg = nn::ConvConfig {
            stride: c.stride as i64,
            ..Default::default()
        };
        layers.push(nn::conv2d(
            path / format!("conv{}", i + 1),
            in_ch,
            c.channels as i64,
            c.kernel as i64,
            cfg,
        ));
        in_ch = c.channels as i64;
    }
    let embed_path = root / "embed" / name;
    let embed = nn::linear(&embed_path, in_ch, spec.embed, Default::default());
    let pos = embed_path.var(
        "pos",
        &[tokens, spec.embed],
        nn::Init::Randn {
            mean: 0.0,
            stdev: 0.02,
        },
    );
    // Placeholder values: [`QNet::new`]'s contract is that the caller loads real parameters.
    let mf = spec.variant.encoder().has_membership().then(|| {
        (root / "enc" / name).var("mf", &[input[0], spec.mf_count, 3], nn::Init::Const(0.5))
    });
    Trunk {
        convs: layers,
        strides,
        embed,
        pos,
        mf,
    }
}

/// `[N, C, X, Y]` feature map to `[N, X*Y, C]` tokens in row-major order of (first, second).
pub(crate) fn to_tokens(x: &Tensor) -> Tensor {
    let s = x.size();
    x.reshape([s[0], s[1], s[2] * s[3]]).transpose(1, 2)
}
