//! The `ann` variant (MM-DQN): the same trunk, fusion and head in dense f32 with ReLU, GELU,
//! LayerNorm and softmax attention, so the same frames can be compared ANN vs SNN.
//!
//! ```text
//! S1 = relu(conv13(relu(conv12(relu(conv11(X1))))))      X = pixels in [0, 1]; S2 likewise
//! E1 = W_e1 S1 + b + P1,  E2 = W_e2 S2 + b + P2          linear embeddings
//! Q = W_q LN_q(E2) + b,  K = W_k LN_kv(E1) + b,  V = W_v LN_kv(E1) + b
//! A_h = softmax_j(Q_h K_h^T / sqrt(dh)),  O = concat_h(A_h V_h)
//! R = W_o O + b + E2
//! F = R + W_2 gelu(W_1 LN_ffn(R) + b_1) + b_2
//! Q-values = W_out relu(W_h flatten(F) + b_h) + b_out
//! ```
//! LayerNorm: biased variance, eps 1e-5 (PyTorch's default), `(x - mean) / sqrt(var + eps) * w + b`.
//! GELU: the tanh form `0.5 x (1 + tanh(sqrt(2/pi) (x + 0.044715 x^3)))` (PyTorch
//! `approximate="tanh"`). Convolutions and linear layers skip zero activations (the sums are the
//! dense ones); their MACs count the products actually formed.

use crate::conv::{ConvShape, EventConv};
use crate::error::EngineError;
use crate::events::{Events, Scatter};
use crate::ledger::Layers;
use crate::linear::EventLinear;
use crate::tensors::{Weights, expect_len};
use spikedrive_model::{Geometry, Model, Trunk};

/// PyTorch's LayerNorm default epsilon.
const LAYER_NORM_EPS: f32 = 1e-5;

/// A dense layer: kernel, its output buffer, and its ledger index.
#[derive(Clone, Debug)]
struct Dense<L> {
    kernel: L,
    out: Vec<f32>,
    layer: usize,
}

#[derive(Clone, Debug)]
struct LayerNorm {
    weight: Vec<f32>,
    bias: Vec<f32>,
    layer: usize,
}

impl LayerNorm {
    /// Normalises each row of `x` (rows of `weight.len()`) into `out`.
    fn apply(&self, x: &[f32], out: &mut [f32], layers: &mut Layers) {
        let d = self.weight.len();
        for (row, o) in x.chunks_exact(d).zip(out.chunks_exact_mut(d)) {
            let mean = row.iter().sum::<f32>() / d as f32;
            let var = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / d as f32;
            let inv = 1.0 / (var + LAYER_NORM_EPS).sqrt();
            for (((o, &v), &w), &b) in o.iter_mut().zip(row).zip(&self.weight).zip(&self.bias) {
                *o = (v - mean) * inv * w + b;
            }
        }
        layers[self.layer].counts.macs += (x.len() * 3) as u64;
    }
}

/// The whole dense network with its buffers.
#[derive(Clone, Debug)]
pub(crate) struct AnnNet {
    bev_pixels: Vec<f32>,
    lidar_pixels: Vec<f32>,
    bev: Vec<Dense<EventConv>>,
    lidar: Vec<Dense<EventConv>>,
    embed_bev: Dense<EventLinear>,
    embed_lidar: Dense<EventLinear>,
    norm_q: LayerNorm,
    norm_kv: LayerNorm,
    norm_ffn: LayerNorm,
    q: Dense<EventLinear>,
    k: Dense<EventLinear>,
    v: Dense<EventLinear>,
    score_layer: usize,
    av_layer: usize,
    heads: usize,
    weights_row: Vec<f32>,
    o: Vec<f32>,
    proj: Dense<EventLinear>,
    ffn1: Dense<EventLinear>,
    ffn2: Dense<EventLinear>,
    head: Dense<EventLinear>,
    out: Dense<EventLinear>,
    normed_q: Vec<f32>,
    normed_kv: Vec<f32>,
    events: Events,
}

impl AnnNet {
    pub(crate) fn new(model: &Model, layers: &mut Layers) -> Result<AnnNet, EngineError> {
        let w = Weights(model);
        let g: &Geometry = model.geometry();
        let (d, nq, nk) = (g.embed, g.lidar.tokens, g.bev.tokens);
        let bev = trunk(&w, &g.bev, layers)?;
        let lidar = trunk(&w, &g.lidar, layers)?;
        let embed_bev = linear(&w, "embed.bev", nk, layers, true)?;
        let embed_lidar = linear(&w, "embed.lidar", nq, layers, true)?;
        let norm_q = norm(&w, "norm.q", layers)?;
        let norm_kv = norm(&w, "norm.kv", layers)?;
        let q = linear(&w, "attn.q", nq, layers, false)?;
        let k = linear(&w, "attn.k", nk, layers, false)?;
        let v = linear(&w, "attn.v", nk, layers, false)?;
        let macs = (g.heads * nq * nk * g.head_dim) as u64;
        let score_layer = layers.register("attn.score", 0, macs);
        let av_layer = layers.register("attn.av", 0, macs);
        let proj = linear(&w, "attn.o", nq, layers, false)?;
        let norm_ffn = norm(&w, "norm.ffn", layers)?;
        let ffn1 = linear(&w, "ffn.1", nq, layers, false)?;
        let ffn2 = linear(&w, "ffn.2", nq, layers, false)?;
        let head = linear(&w, "head.hidden", 1, layers, false)?;
        let out = linear(&w, "head.out", 1, layers, false)?;
        let largest = [nk * d, nq * g.ffn, g.hidden]
            .into_iter()
            .chain(bev.iter().chain(&lidar).map(|c| c.out.len()))
            .chain([bev_input(g), lidar_input(g)])
            .max()
            .unwrap_or(0);
        Ok(AnnNet {
            bev_pixels: vec![0.0; bev_input(g)],
            lidar_pixels: vec![0.0; lidar_input(g)],
            bev,
            lidar,
            embed_bev,
            embed_lidar,
            norm_q,
            norm_kv,
            norm_ffn,
            q,
            k,
            v,
            score_layer,
            av_layer,
            heads: g.heads,
            weights_row: vec![0.0; nk],
            o: vec![0.0; nq * d],
            proj,
            ffn1,
            ffn2,
            head,
            out,
            normed_q: vec![0.0; nq * d],
            normed_kv: vec![0.0; nk * d],
            events: Events::with_capacity(largest),
        })
    }

    /// The input pictures (BEV, pseudo-image), values in [0, 1].
    pub(crate) fn pixels_mut(&mut self) -> (&mut [f32], &mut [f32]) {
        (&mut self.bev_pixels, &mut self.lidar_pixels)
    }

    /// One forward pass on the pictures in [`AnnNet::pixels_mut`]; Q-values into `q`.
    pub(crate) fn run(&mut self, q: &mut [f32], layers: &mut Layers) {
        let ev = &mut self.events;
        run_trunk(&self.bev_pixels, &mut self.bev, ev, layers);
        run_trunk(&self.lidar_pixels, &mut self.lidar, ev, layers);
        let s1 = &self.bev.last().expect("a trunk has a conv").out;
        let s2 = &self.lidar.last().expect("a trunk has a conv").out;
        apply(&mut self.embed_bev, s1, ev, layers);
        apply(&mut self.embed_lidar, s2, ev, layers);
        self.norm_q
            .apply(&self.embed_lidar.out, &mut self.normed_q, layers);
        self.norm_kv
            .apply(&self.embed_bev.out, &mut self.normed_kv, layers);
        apply(&mut self.q, &self.normed_q, ev, layers);
        apply(&mut self.k, &self.normed_kv, ev, layers);
        apply(&mut self.v, &self.normed_kv, ev, layers);
        self.softmax_attention(layers);
        let ev = &mut self.events;
        apply(&mut self.proj, &self.o, ev, layers);
        // R = Z + E2, kept in proj.out.
        for (r, &e) in self.proj.out.iter_mut().zip(&self.embed_lidar.out) {
            *r += e;
        }
        self.norm_ffn
            .apply(&self.proj.out, &mut self.normed_q, layers);
        apply(&mut self.ffn1, &self.normed_q, ev, layers);
        for x in &mut self.ffn1.out {
            *x = gelu(*x);
        }
        apply(&mut self.ffn2, &self.ffn1.out, ev, layers);
        for (f, &r) in self.ffn2.out.iter_mut().zip(&self.proj.out) {
            *f += r;
        }
        apply(&mut self.head, &self.ffn2.out, ev, layers);
        relu(&mut self.head.out);
        apply(&mut self.out, &self.head.out, ev, layers);
        q.copy_from_slice(&self.out.out);
    }

    fn softmax_attention(&mut self, layers: &mut Layers) {
        let (q, k, v) = (&self.q.out, &self.k.out, &self.v.out);
        let d = self.q.kernel.out_features();
        let (nq, nk, heads) = (self.q.kernel.tokens(), self.k.kernel.tokens(), self.heads);
        let dh = d / heads;
        let scale = 1.0 / (dh as f32).sqrt();
        self.o.fill(0.0);
        for i in 0..nq {
            for h in 0..heads {
                let qi = &q[i * d + h * dh..][..dh];
                let mut max = f32::NEG_INFINITY;
                for (j, s) in self.weights_row.iter_mut().enumerate() {
                    let kj = &k[j * d + h * dh..][..dh];
                    *s = qi.iter().zip(kj).map(|(a, b)| a * b).sum::<f32>() * scale;
                    max = max.max(*s);
                }
                let mut sum = 0.0;
                for s in &mut self.weights_row {
                    *s = (*s - max).exp();
                    sum += *s;
                }
                let o = &mut self.o[i * d + h * dh..][..dh];
                for (j, &a) in self.weights_row.iter().enumerate() {
                    for (o, &vj) in o.iter_mut().zip(&v[j * d + h * dh..][..dh]) {
                        *o += a / sum * vj;
                    }
                }
            }
        }
        let macs = (heads * nq * nk * dh) as u64;
        layers[self.score_layer].counts.macs += macs;
        layers[self.av_layer].counts.macs += macs;
    }
}

fn bev_input(g: &Geometry) -> usize {
    let c = &g.bev.convs[0];
    c.input[0] * c.input[1] * c.in_channels
}

fn lidar_input(g: &Geometry) -> usize {
    let c = &g.lidar.convs[0];
    c.input[0] * c.input[1] * c.in_channels
}

/// The tanh form of GELU.
fn gelu(x: f32) -> f32 {
    // sqrt(2 / pi)
    const K: f32 = 0.797_884_6;
    0.5 * x * (1.0 + (K * (x + 0.044_715 * x * x * x)).tanh())
}

fn relu(x: &mut [f32]) {
    for v in x {
        *v = v.max(0.0);
    }
}

/// Fills `events` with the nonzero entries of `x`.
fn nonzero(x: &[f32], events: &mut Events) {
    events.clear();
    for (i, &v) in x.iter().enumerate() {
        if v != 0.0 {
            events.push(i as u32, v);
        }
    }
}

fn apply<L: Scatter>(layer: &mut Dense<L>, x: &[f32], events: &mut Events, layers: &mut Layers) {
    nonzero(x, events);
    layer.kernel.reset_current(&mut layer.out);
    let macs = layer.kernel.scatter(events, &mut layer.out);
    let counts = &mut layers[layer.layer].counts;
    counts.input_events += events.len() as u64;
    counts.macs += macs;
}

fn run_trunk(
    pixels: &[f32],
    convs: &mut [Dense<EventConv>],
    events: &mut Events,
    layers: &mut Layers,
) {
    for i in 0..convs.len() {
        let (done, rest) = convs.split_at_mut(i);
        let input = done.last().map_or(pixels, |prev| &prev.out);
        apply(&mut rest[0], input, events, layers);
        relu(&mut rest[0].out);
    }
}

fn trunk(
    w: &Weights,
    trunk: &Trunk,
    layers: &mut Layers,
) -> Result<Vec<Dense<EventConv>>, EngineError> {
    trunk
        .convs
        .iter()
        .map(|c| {
            let shape = ConvShape {
                in_channels: c.in_channels,
                out_channels: c.out_channels,
                kernel: c.kernel,
                stride: c.stride,
                input: c.input,
            };
            let kernel = EventConv::new(
                &c.name,
                shape,
                w.get(&format!("{}.weight", c.name))?,
                w.get(&format!("{}.bias", c.name))?,
            )?;
            let layer = layers.register(&c.name, 0, shape.dense_macs(kernel.output()));
            Ok(Dense {
                out: vec![0.0; kernel.output_len()],
                kernel,
                layer,
            })
        })
        .collect()
}

fn linear(
    w: &Weights,
    name: &str,
    tokens: usize,
    layers: &mut Layers,
    positional: bool,
) -> Result<Dense<EventLinear>, EngineError> {
    let kernel = EventLinear::from_model(w, name, tokens, positional)?;
    let layer = layers.register(name, 0, kernel.dense_macs());
    Ok(Dense {
        out: vec![0.0; kernel.output_len()],
        kernel,
        layer,
    })
}

fn norm(w: &Weights, name: &str, layers: &mut Layers) -> Result<LayerNorm, EngineError> {
    let weight = w.get(&format!("{name}.weight"))?.to_vec();
    let bias = w.get(&format!("{name}.bias"))?.to_vec();
    expect_len(name, "bias", bias.len(), weight.len())?;
    Ok(LayerNorm {
        weight,
        bias,
        layer: layers.register(name, 0, 0),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gelu_reference_points() {
        assert_eq!(gelu(0.0), 0.0);
        // PyTorch gelu(approximate="tanh") at 1 and -1.
        assert!((gelu(1.0) - 0.841_192).abs() < 1e-5);
        assert!((gelu(-1.0) + 0.158_808).abs() < 1e-5);
    }

    #[test]
    fn layer_norm_of_a_constant_row_is_the_bias() {
        let ln = LayerNorm {
            weight: vec![2.0; 4],
            bias: vec![0.5; 4],
            layer: 0,
        };
        let mut layers = Layers(Vec::new());
        layers.register("n", 0, 0);
        let mut out = [0.0; 4];
        ln.apply(&[3.0; 4], &mut out, &mut layers);
        assert_eq!(out, [0.5; 4]);
        ln.apply(&[1.0, -1.0, 1.0, -1.0], &mut out, &mut layers);
        assert!(
            out.iter()
                .zip([2.5, -1.5, 2.5, -1.5])
                .all(|(a, b)| (a - b).abs() < 1e-4)
        );
    }
}
