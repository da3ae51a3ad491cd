//! Dense reference of the engine's maths, written independently of `spikedrive_engine`
//! from the semantics in its module docs: every neuron and every connection evaluated every step,
//! zeros included. Used by the engine tests as the oracle and by `benches/engine.rs` as the dense
//! baseline. Sums run in the order the engine documents (bias first, inputs ascending), so the
//! spiking variants agree bit for bit; the `ann` forward is a plain dense implementation.

#![allow(dead_code)]

use std::collections::BTreeMap;

use spikedrive_model::{ConvShape, EncoderKind, Model, Variant};

pub(crate) mod ann;

/// One dense convolution: weights [in][kh][kw][out].
struct Conv {
    ci: usize,
    co: usize,
    k: usize,
    s: usize,
    input: [usize; 2],
    output: [usize; 2],
    w: Vec<f32>,
    b: Vec<f32>,
}

impl Conv {
    fn new(model: &Model, shape: &ConvShape) -> Conv {
        let (name, ci, co, k) = (
            &shape.name,
            shape.in_channels,
            shape.out_channels,
            shape.kernel,
        );
        let (s, input, output) = (shape.stride, shape.input, shape.output);
        let src = &model.tensor(&format!("{name}.weight")).unwrap().data;
        let mut w = vec![0.0; src.len()];
        for o in 0..co {
            for c in 0..ci {
                for t in 0..k * k {
                    w[(c * k * k + t) * co + o] = src[(o * ci + c) * k * k + t];
                }
            }
        }
        Conv {
            ci,
            co,
            k,
            s,
            input,
            output,
            w,
            b: model.tensor(&format!("{name}.bias")).unwrap().data.clone(),
        }
    }

    fn out_len(&self) -> usize {
        self.output[0] * self.output[1] * self.co
    }

    /// y = b + sum over (ky, kx, c) of w x.
    fn forward(&self, x: &[f32], y: &mut [f32]) {
        let (ci, co, k, s, iw) = (self.ci, self.co, self.k, self.s, self.input[1]);
        for ox in 0..self.output[0] {
            for oy in 0..self.output[1] {
                let acc = &mut y[(ox * self.output[1] + oy) * co..][..co];
                acc.copy_from_slice(&self.b);
                for ky in 0..k {
                    for kx in 0..k {
                        let base = ((ox * s + ky) * iw + oy * s + kx) * ci;
                        for c in 0..ci {
                            let xv = x[base + c];
                            let w = &self.w[((c * k + ky) * k + kx) * co..][..co];
                            for (a, &w) in acc.iter_mut().zip(w) {
                                *a += w * xv;
                            }
                        }
                    }
                }
            }
        }
    }
}

/// One dense token-wise linear layer: weights [in][out], rest = bias (+ pos) per token.
struct Linear {
    fi: usize,
    fo: usize,
    tokens: usize,
    w: Vec<f32>,
    rest: Vec<f32>,
}

impl Linear {
    fn new(model: &Model, name: &str, tokens: usize, positional: bool) -> Linear {
        let src = &model.tensor(&format!("{name}.weight")).unwrap();
        let (fo, fi) = (src.shape[0], src.shape[1]);
        let mut w = vec![0.0; fo * fi];
        for o in 0..fo {
            for i in 0..fi {
                w[i * fo + o] = src.data[o * fi + i];
            }
        }
        let bias = &model.tensor(&format!("{name}.bias")).unwrap().data;
        let mut rest = bias.repeat(tokens);
        if positional {
            for (r, &p) in rest
                .iter_mut()
                .zip(&model.tensor(&format!("{name}.pos")).unwrap().data)
            {
                *r += p;
            }
        }
        Linear {
            fi,
            fo,
            tokens,
            w,
            rest,
        }
    }

    fn forward(&self, x: &[f32], y: &mut [f32]) {
        y.copy_from_slice(&self.rest);
        for t in 0..self.tokens {
            let acc = &mut y[t * self.fo..][..self.fo];
            for i in 0..self.fi {
                let xv = x[t * self.fi + i];
                for (a, &w) in acc.iter_mut().zip(&self.w[i * self.fo..][..self.fo]) {
                    *a += w * xv;
                }
            }
        }
    }
}

/// v <- v + (x - v) beta; +1 at v >= up (v -= up), -1 at v <= down (v -= down).
fn lif(v: &mut [f32], x: &[f32], s: &mut [f32], beta: f32, up: f32, down: f32) {
    for ((v, &x), s) in v.iter_mut().zip(x).zip(s.iter_mut()) {
        *v += (x - *v) * beta;
        *s = 0.0;
        if *v >= up {
            *v -= up;
            *s = 1.0;
        } else if *v <= down {
            *v -= down;
            *s = -1.0;
        }
    }
}

/// The rate encoder's draw: SplitMix64 output for counter (stream, step, element).
fn uniform(seed: u64, stream: u64, t: u64, e: u64) -> f32 {
    let c = stream * (1 << 40) + t * (1 << 32) + e;
    let mut z = seed.wrapping_add((c + 1).wrapping_mul(0x9E3779B97F4A7C15));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58476D1CE4E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D049BB133111EB);
    z ^= z >> 31;
    (z >> 40) as f32 / 16_777_216.0
}

fn membership(kind: EncoderKind, [a, b, c]: [f32; 3], p: f32) -> f32 {
    match kind {
        EncoderKind::Triangular if a < p && p <= b => (p - a) / (b - a),
        EncoderKind::Triangular if b < p && p <= c => (c - p) / (c - b),
        EncoderKind::Triangular => 0.0,
        EncoderKind::Gaussian => (-((p - a) * (p - a)) / (2.0 * b * b)).exp(),
        _ => unreachable!("not a membership encoder"),
    }
}

/// One modality's encoder and trunk, dense.
struct Trunk {
    kind: EncoderKind,
    stream: u64,
    channels: usize,
    n: usize,
    mf: Vec<[f32; 3]>,
    if_threshold: f32,
    convs: Vec<Conv>,
    pixels: Vec<f32>,
    degrees: Vec<f32>,
    enc_v: Vec<f32>,
    enc_s: Vec<f32>,
    cur: Vec<Vec<f32>>,
    mem: Vec<Vec<f32>>,
    spk: Vec<Vec<f32>>,
}

/// Membranes, currents and spikes of one population.
type Neurons = (Vec<f32>, Vec<f32>, Vec<f32>);

/// Population decoder: M, W1, b1, W2, b2.
type Decoder = (usize, Vec<f32>, Vec<f32>, Vec<f32>, f32);

/// What one frame produced.
pub(crate) struct DenseResult {
    /// Q-values.
    pub(crate) q: Vec<f32>,
    /// Spikes per layer name per step, dense (empty unless recording).
    pub(crate) spikes: BTreeMap<String, Vec<Vec<f32>>>,
    /// Coincidences Q x K of the score layer, summed over steps.
    pub(crate) score_coincidences: u64,
}

/// The dense network of a spiking model.
pub(crate) struct DenseNet {
    variant: Variant,
    t_steps: usize,
    beta: f32,
    up: f32,
    down: f32,
    score_up: f32,
    bev_scale: f32,
    pseudo_scale: f32,
    bev: Trunk,
    lidar: Trunk,
    lin: BTreeMap<&'static str, Linear>,
    heads: usize,
    dh: usize,
    nq: usize,
    nk: usize,
    d: usize,
    decoder: Option<Decoder>,
    state: BTreeMap<&'static str, Neurons>,
    score_v: Vec<f32>,
    record: bool,
}

const LINEARS: [&str; 10] = [
    "embed.bev",
    "embed.lidar",
    "attn.q",
    "attn.k",
    "attn.v",
    "attn.o",
    "ffn.1",
    "ffn.2",
    "head.hidden",
    "head.out",
];

impl DenseNet {
    /// The dense form of a spiking `model`; `record` keeps every layer's spikes.
    pub(crate) fn new(model: &Model, record: bool) -> DenseNet {
        let m = model.manifest();
        let g = model.geometry();
        let n = m.neuron.as_ref().expect("spiking model");
        let trunk = |prefix: &str, t: &spikedrive_model::Trunk, stream| {
            let kind = m.encoder.kind;
            let nmf = m.encoder.mf_count.unwrap_or(1);
            let mf = if kind.has_membership() {
                model
                    .tensor(&format!("enc.{prefix}.mf"))
                    .unwrap()
                    .data
                    .chunks(3)
                    .map(|p| [p[0], p[1], p[2]])
                    .collect()
            } else {
                Vec::new()
            };
            let convs: Vec<Conv> = t.convs.iter().map(|c| Conv::new(model, c)).collect();
            let pix = convs[0].input[0] * convs[0].input[1] * t.sensor_channels;
            Trunk {
                kind,
                stream,
                channels: t.sensor_channels,
                n: nmf,
                mf,
                if_threshold: m.encoder.if_threshold.unwrap_or(1.0) as f32,
                pixels: vec![0.0; pix],
                degrees: vec![0.0; pix * nmf],
                enc_v: vec![0.0; pix * nmf],
                enc_s: vec![0.0; pix * nmf],
                cur: convs.iter().map(|c| vec![0.0; c.out_len()]).collect(),
                mem: convs.iter().map(|c| vec![0.0; c.out_len()]).collect(),
                spk: convs.iter().map(|c| vec![0.0; c.out_len()]).collect(),
                convs,
            }
        };
        let (nq, nk, d) = (g.lidar.tokens, g.bev.tokens, g.embed);
        let mut lin = BTreeMap::new();
        for name in LINEARS {
            let tokens = match name {
                "embed.bev" | "attn.k" | "attn.v" => nk,
                "head.hidden" | "head.out" => 1,
                _ => nq,
            };
            lin.insert(
                name,
                Linear::new(model, name, tokens, name.starts_with("embed")),
            );
        }
        let zeros = |n: usize| (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        let mut state: BTreeMap<_, _> =
            lin.iter().map(|(k, l)| (*k, zeros(l.rest.len()))).collect();
        state.insert("attn.av", zeros(nq * d));
        let decoder = g.decoder.map(|p| {
            let t = |n: &str| model.tensor(n).unwrap().data.clone();
            (
                p.population,
                t("decoder.1.weight"),
                t("decoder.1.bias"),
                t("decoder.2.weight"),
                t("decoder.2.bias")[0],
            )
        });
        DenseNet {
            variant: model.variant(),
            t_steps: n.time_steps,
            beta: (1.0 / n.tau_m) as f32,
            up: n.threshold as f32,
            down: n.threshold_neg as f32,
            score_up: (n.threshold / n.attention_scale) as f32,
            bev_scale: m.encoder.bev_input_scale as f32,
            pseudo_scale: m.encoder.lidar_input_scale as f32,
            bev: trunk("bev", &g.bev, 0),
            lidar: trunk("lidar", &g.lidar, 1),
            lin,
            heads: g.heads,
            dh: g.head_dim,
            nq,
            nk,
            d,
            decoder,
            state,
            score_v: vec![0.0; g.heads * nq * nk],
            record,
        }
    }

    /// Runs one frame.
    pub(crate) fn run(&mut self, bev: &[u8], pseudo: &[f32], seed: u64) -> DenseResult {
        for (p, &b) in self.bev.pixels.iter_mut().zip(bev) {
            *p = f32::from(b) * self.bev_scale;
        }
        for (p, &v) in self.lidar.pixels.iter_mut().zip(pseudo) {
            *p = v * self.pseudo_scale;
        }
        let mut out = DenseResult {
            q: Vec::new(),
            spikes: BTreeMap::new(),
            score_coincidences: 0,
        };
        for trunk in [&mut self.bev, &mut self.lidar] {
            trunk.begin();
        }
        for (m, _, _) in self.state.values_mut() {
            m.fill(0.0);
        }
        self.score_v.fill(0.0);
        let head_out = self.lin["head.out"].rest.len();
        let mut lambda = vec![0.0f32; head_out];
        for t in 0..self.t_steps {
            self.step(seed, t, &mut lambda, &mut out);
        }
        out.q = match &self.decoder {
            None => lambda,
            Some((m, w1, b1, w2, b2)) => lambda
                .chunks(*m)
                .map(|lam| {
                    let mut q = *b2;
                    for (h, &b) in b1.iter().enumerate() {
                        let mut acc = b;
                        for (i, &l) in lam.iter().enumerate() {
                            acc += w1[h * m + i] * l;
                        }
                        q += w2[h] * acc.max(0.0);
                    }
                    q
                })
                .collect(),
        };
        out
    }

    fn record(&self, out: &mut DenseResult, name: &str, s: &[f32]) {
        if self.record {
            out.spikes
                .entry(name.to_owned())
                .or_default()
                .push(s.to_vec());
        }
    }

    /// Runs linear layer `name` on `x` and its LIF (ternary if `ternary`); returns its spikes.
    fn layer(
        &mut self,
        name: &'static str,
        x: &[f32],
        extra: Option<&[f32]>,
        ternary: bool,
        out: &mut DenseResult,
    ) -> Vec<f32> {
        let (beta, up, down) = (
            self.beta,
            self.up,
            if ternary {
                self.down
            } else {
                f32::NEG_INFINITY
            },
        );
        let (mem, cur, spk) = self.state.get_mut(name).unwrap();
        self.lin[name].forward(x, cur);
        if let Some(r) = extra {
            for (c, &r) in cur.iter_mut().zip(r) {
                *c += r;
            }
        }
        lif(mem, cur, spk, beta, up, down);
        let s = spk.clone();
        self.record(out, name, &s);
        s
    }

    fn step(&mut self, seed: u64, t: usize, lambda: &mut [f32], out: &mut DenseResult) {
        let (beta, up) = (self.beta, self.up);
        let analog = self.variant == Variant::AnalogIn;
        for (prefix, trunk) in [("bev", &mut self.bev), ("lidar", &mut self.lidar)] {
            trunk.encode(seed, t);
            if self.record && !analog {
                out.spikes
                    .entry(format!("enc.{prefix}"))
                    .or_default()
                    .push(trunk.enc_s.clone());
            }
            for i in 0..trunk.convs.len() {
                let input = match i {
                    0 if analog => &trunk.pixels,
                    0 => &trunk.enc_s,
                    _ => &trunk.spk[i - 1],
                };
                trunk.convs[i].forward(input, &mut trunk.cur[i]);
                lif(
                    &mut trunk.mem[i],
                    &trunk.cur[i],
                    &mut trunk.spk[i],
                    beta,
                    up,
                    f32::NEG_INFINITY,
                );
                if self.record {
                    out.spikes
                        .entry(format!("{prefix}.conv{}", i + 1))
                        .or_default()
                        .push(trunk.spk[i].clone());
                }
            }
        }
        let s1 = self.bev.spk.last().unwrap().clone();
        let s2 = self.lidar.spk.last().unwrap().clone();
        let e1 = self.layer("embed.bev", &s1, None, false, out);
        let e2 = self.layer("embed.lidar", &s2, None, false, out);
        let q = self.layer("attn.q", &e2, None, true, out);
        let k = self.layer("attn.k", &e1, None, true, out);
        let v = self.layer("attn.v", &e1, None, false, out);
        let o_in = self.attention(&q, &k, &v, out);
        let o_spikes = self.o_neurons(&o_in, out);
        let z = self.layer("attn.o", &o_spikes, None, false, out);
        let r: Vec<f32> = z.iter().zip(&e2).map(|(a, b)| a + b).collect();
        let h = self.layer("ffn.1", &r, None, false, out);
        let f = self.layer("ffn.2", &h, Some(&r), false, out);
        let g = self.layer("head.hidden", &f, None, false, out);
        let mut y = vec![0.0; lambda.len()];
        self.lin["head.out"].forward(&g, &mut y);
        for (l, y) in lambda.iter_mut().zip(y) {
            *l += y;
        }
    }

    fn o_neurons(&mut self, o_in: &[f32], out: &mut DenseResult) -> Vec<f32> {
        let (beta, up) = (self.beta, self.up);
        let (mem, _, spk) = self.state.get_mut("attn.av").unwrap();
        lif(mem, o_in, spk, beta, up, f32::NEG_INFINITY);
        let s = spk.clone();
        self.record(out, "attn.av", &s);
        s
    }

    /// Scores, score neurons (every one, every step) and O's integer input.
    fn attention(&mut self, q: &[f32], k: &[f32], v: &[f32], out: &mut DenseResult) -> Vec<f32> {
        let (h_n, dh, nq, nk, d) = (self.heads, self.dh, self.nq, self.nk, self.d);
        let mut a = vec![0.0f32; h_n * nq * nk];
        let mut o = vec![0.0f32; nq * d];
        for i in 0..nq {
            for h in 0..h_n {
                let row = (i * h_n + h) * nk;
                for j in 0..nk {
                    let mut score = 0.0f32;
                    for e in 0..dh {
                        let p = q[i * d + h * dh + e] * k[j * d + h * dh + e];
                        score += p;
                        out.score_coincidences += u64::from(p != 0.0);
                    }
                    let v_m = &mut self.score_v[row + j];
                    *v_m += (score - *v_m) * self.beta;
                    if *v_m >= self.score_up {
                        *v_m -= self.score_up;
                        a[row + j] = 1.0;
                    }
                    for e in 0..dh {
                        o[i * d + h * dh + e] += a[row + j] * v[j * d + h * dh + e];
                    }
                }
            }
        }
        self.record(out, "attn.score", &a);
        o
    }
}

impl Trunk {
    fn begin(&mut self) {
        self.enc_v.fill(0.0);
        for m in &mut self.mem {
            m.fill(0.0);
        }
        if self.kind.has_membership() {
            for (e, &p) in self.pixels.iter().enumerate() {
                for i in 0..self.n {
                    self.degrees[e * self.n + i] =
                        membership(self.kind, self.mf[(e % self.channels) * self.n + i], p);
                }
            }
        }
    }

    /// This step's encoder spikes into `enc_s`.
    fn encode(&mut self, seed: u64, t: usize) {
        match self.kind {
            EncoderKind::Analog => {}
            EncoderKind::Rate => {
                for (e, (s, &p)) in self.enc_s.iter_mut().zip(&self.pixels).enumerate() {
                    *s = if uniform(seed, self.stream, t as u64, e as u64) < p {
                        1.0
                    } else {
                        0.0
                    };
                }
            }
            EncoderKind::Triangular | EncoderKind::Gaussian => {
                for ((v, s), &mu) in self
                    .enc_v
                    .iter_mut()
                    .zip(self.enc_s.iter_mut())
                    .zip(&self.degrees)
                {
                    *v += mu;
                    *s = if *v >= self.if_threshold { 1.0 } else { 0.0 };
                    if *s != 0.0 {
                        *v -= self.if_threshold;
                    }
                }
            }
        }
    }
}
