//! Forward pass of the spiking variants (`rate`, `fuzzy`, `fuzzy-nodec`, `analog-in`, `gauss`):
//! the time step of docs/architecture.md §3, evaluated layer by layer over all T steps at once.
//! Because the network is feed-forward, a layer's input at step t depends only on earlier layers at
//! steps <= t, so running each layer over `[T, B, ...]` (the synaptic op on all steps batched, then
//! the membrane update step by step) gives the same spikes as the runtime's step-by-step propagation,
//! with large batched convolutions for training speed.

use tch::Tensor;
use tch::nn::Module;

use spikedrive_engine::rate_uniform;
use spikedrive_model::EncoderKind;

use super::encoded_conv::Membership;
use super::surrogate::{self, LifParams};
use super::tape::Neurons;
use super::{QNet, Trace, Trunk, to_tokens};

/// Q-values `[B, actions]` for frames in [0, 1] (`bev`, `pseudo`: `[B, C, X, Y]` f32).
/// `seeds` holds one rate-encoder seed per frame (used by `rate` only; see [`rate_noise`]). Where
/// `trace` is given, every layer's output `[T, B, ...]` is appended to it in network order.
/// `neurons` says where the populations put their surrogate derivative (graph or tape).
pub(crate) fn forward(
    net: &QNet,
    (bev, pseudo): (&Tensor, &Tensor),
    seeds: &[u64],
    neurons: Neurons,
    mut trace: Option<&mut Trace>,
) -> Tensor {
    let spec = &net.spec;
    let p = &spec.lif;
    // A membership encoder and the first convolutions run as one pass, unless the encoder's
    // spikes are to be recorded.
    let fused = trace.is_none() && spec.variant.encoder().has_membership();
    let mut record = |name: &str, t: &Tensor| {
        if let Some(tr) = trace.as_deref_mut() {
            tr.push((name.to_owned(), t.shallow_clone()));
        }
    };
    let c1 = first_conv(
        net,
        (&net.bev, "enc.bev"),
        bev,
        (seeds, 0),
        (neurons, fused),
        &mut record,
    );
    let c2 = first_conv(
        net,
        (&net.lidar, "enc.lidar"),
        pseudo,
        (seeds, 1),
        (neurons, fused),
        &mut record,
    );
    let e1 = trunk(&net.bev, "bev", &c1, (p, neurons), &mut record);
    let e2 = trunk(&net.lidar, "lidar", &c2, (p, neurons), &mut record);

    let q = neurons.ternary_lif(&net.q.forward(&e2), p);
    record("attn.q", &q);
    let k = neurons.ternary_lif(&net.k.forward(&e1), p);
    record("attn.k", &k);
    let v = neurons.lif(&net.v.forward(&e1), p, 1.0);
    record("attn.v", &v);
    let scores = heads(&q, spec.heads).matmul(&heads(&k, spec.heads).transpose(-1, -2));
    let a = neurons.lif(&scores, p, spec.attention_scale);
    record("attn.score", &a);
    let o = neurons.lif(&merge_heads(&a.matmul(&heads(&v, spec.heads))), p, 1.0);
    record("attn.av", &o);
    let z = neurons.lif(&net.o.forward(&o), p, 1.0);
    record("attn.o", &z);
    let r = neurons.join(&z, &e2);
    let f1 = neurons.lif(&net.ffn1.forward(&r), p, 1.0);
    record("ffn.1", &f1);
    let f = neurons.lif(&(net.ffn2.forward(&f1) + &r), p, 1.0);
    record("ffn.2", &f);
    let g = neurons.lif(&net.head_hidden.forward(&f.flatten(2, 3)), p, 1.0);
    record("head.hidden", &g);
    let y = net.head_out.forward(&g).sum_dim_intlist(0, false, g.kind());
    decode(net, &y)
}

/// The first convolution's output `[T, B, O, X', Y']` of trunk `t` for frames `x`: the encoder
/// (its spikes recorded as `name`) and the convolution, or (`fused`, membership encoders) the pass
/// of [`Neurons::encoded_conv`] where it applies.
fn first_conv(
    net: &QNet,
    (t, name): (&Trunk, &str),
    x: &Tensor,
    seeds: (&[u64], u64),
    (neurons, fused): (Neurons, bool),
    record: &mut impl FnMut(&str, &Tensor),
) -> Tensor {
    let conv = (&t.convs[0], t.strides[0]);
    let membership: Membership = match net.spec.variant.encoder() {
        EncoderKind::Gaussian => surrogate::gaussian,
        _ => surrogate::triangular,
    };
    if fused && let Some(out) = neurons.encoded_conv(x, (membership, mf(t)), conv, net.spec.steps) {
        return out;
    }
    let spikes = encode(net, t, x, seeds, neurons);
    // The analog input is a current, not spikes: no encoder neurons to record.
    if net.spec.variant.encoder() != EncoderKind::Analog {
        record(name, &spikes);
    }
    neurons.conv(conv.0, conv.1, &spikes)
}

/// The encoder's output `[T, B, C', X, Y]`: membership degrees through IF neurons, Bernoulli rate
/// spikes (`stream` 0 for the BEV, 1 for the pseudo-image), or (analog-in) the pixel values
/// themselves as the same current every step.
fn encode(
    net: &QNet,
    trunk: &Trunk,
    x: &Tensor,
    (seeds, stream): (&[u64], u64),
    neurons: Neurons,
) -> Tensor {
    let steps = net.spec.steps;
    match net.spec.variant.encoder() {
        EncoderKind::Triangular => neurons.if_encode(&surrogate::triangular(x, mf(trunk)), steps),
        EncoderKind::Gaussian => neurons.if_encode(&surrogate::gaussian(x, mf(trunk)), steps),
        EncoderKind::Rate => {
            let repeated = x.unsqueeze(0).expand([steps, -1, -1, -1, -1], false);
            rate_noise(seeds, stream, &x.size(), steps)
                .to_device(x.device())
                .lt_tensor(&repeated)
                .to_kind(x.kind())
        }
        EncoderKind::Analog => x.unsqueeze(0).expand([steps, -1, -1, -1, -1], false),
    }
}

/// The rate encoder's uniforms `[T, B, C, X, Y]` for frames `[B, C, X, Y]`, drawn exactly as the
/// runtime draws them: `rate_uniform(seed_b, stream, t, e)` with element `e = (x * Y + y) * C + c`
/// (the runtime's [first][second][channels] layout). A frame spikes where `u < p`.
pub fn rate_noise(seeds: &[u64], stream: u64, shape: &[i64], steps: i64) -> Tensor {
    let [b, c, nx, ny] = [shape[0], shape[1], shape[2], shape[3]].map(|d| d as u64);
    assert_eq!(seeds.len() as u64, b, "one rate-encoder seed per frame");
    let mut u = Vec::with_capacity((steps as u64 * b * c * nx * ny) as usize);
    for t in 0..steps as u64 {
        for &seed in seeds {
            for ch in 0..c {
                for x in 0..nx {
                    for y in 0..ny {
                        u.push(rate_uniform(seed, stream, t, (x * ny + y) * c + ch));
                    }
                }
            }
        }
    }
    Tensor::from_slice(&u).reshape([steps, shape[0], shape[1], shape[2], shape[3]])
}

fn mf(trunk: &Trunk) -> &Tensor {
    trunk
        .mf
        .as_ref()
        .expect("membership-function variants register enc.*.mf")
}

/// Conv trunk and embedding from the first convolution's output `first`: LIF after every
/// convolution, tokens, `E = LIF(W_e S + P)`.
fn trunk(
    t: &Trunk,
    name: &str,
    first: &Tensor,
    (p, neurons): (&LifParams, Neurons),
    record: &mut impl FnMut(&str, &Tensor),
) -> Tensor {
    let mut s = neurons.lif(first, p, 1.0);
    record(&format!("{name}.conv1"), &s);
    for (i, (conv, &stride)) in t.convs.iter().zip(&t.strides).enumerate().skip(1) {
        s = neurons.lif(&neurons.conv(conv, stride, &s), p, 1.0);
        record(&format!("{name}.conv{}", i + 1), &s);
    }
    let sz = s.size();
    let tokens = to_tokens(&s.reshape([sz[0] * sz[1], sz[2], sz[3], sz[4]]));
    let tokens = tokens.reshape([sz[0], sz[1], sz[3] * sz[4], sz[2]]);
    let e = neurons.lif(&(t.embed.forward(&tokens) + &t.pos), p, 1.0);
    record(&format!("embed.{name}"), &e);
    e
}

/// `[T, B, L, E]` to `[T, B, H, L, E/H]`: head h takes channels `[h*E/H, (h+1)*E/H)`.
fn heads(x: &Tensor, h: i64) -> Tensor {
    let s = x.size();
    x.reshape([s[0], s[1], s[2], h, s[3] / h])
        .permute([0, 1, 3, 2, 4])
}

/// Inverse of [`heads`]: concatenates the heads back into `[T, B, L, E]`.
fn merge_heads(x: &Tensor) -> Tensor {
    let s = x.size();
    x.permute([0, 1, 3, 2, 4])
        .reshape([s[0], s[1], s[3], s[2] * s[4]])
}

/// Q-values from the output summed over T: the weighted sum itself, or per action the decoder MLP of
/// its M population values (rows action-major).
fn decode(net: &QNet, y: &Tensor) -> Tensor {
    match &net.decoder {
        None => y.shallow_clone(),
        Some((d1, d2)) => {
            let b = y.size()[0];
            let lambda = y.reshape([b, net.spec.actions, net.spec.population]);
            d2.forward(&d1.forward(&lambda).relu()).squeeze_dim(-1)
        }
    }
}
