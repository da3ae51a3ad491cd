//! The integer dense oracle of a quantized model: every layer of every step computed densely with
//! plain loops over all neurons and all their inputs, from the scheme as `runtime/model/FORMAT.md`
//! ("Quantized models") states it, sharing no code with the engine. Every value is an integer and
//! every sum is exact, so the engine must agree bit for bit.

use std::collections::BTreeMap;

use spikedrive_model::{ConvShape, Leak, Model, QuantTensors};

/// Spikes of every layer at every step (dense, as f32 like the engine's trace) and the integer
/// head output lambda, plus the Q-values.
pub(crate) struct QuantResult {
    pub(crate) spikes: BTreeMap<String, Vec<Vec<f32>>>,
    pub(crate) lambda: Vec<i64>,
    pub(crate) q: Vec<f32>,
}

/// `v + floor((x - v) / tau)` with the model's leak, by floor division (not shifts).
fn leak(rule: Leak, v: i64, x: i64) -> i64 {
    match rule {
        Leak::Shift(k) => v + (x - v).div_euclid(1 << k),
        Leak::Multiplier(m) => v + ((x - v) * i64::from(m)).div_euclid(1 << 16),
    }
}

/// One population of LIF neurons of one layer.
struct Neurons {
    v: Vec<i64>,
    up: Vec<i64>,
    down: Option<Vec<i64>>,
}

impl Neurons {
    fn new(n: usize, up: &[i32], down: Option<&[i32]>) -> Neurons {
        let per = |t: &[i32]| (0..n).map(|i| i64::from(t[i % t.len()])).collect();
        Neurons {
            v: vec![0; n],
            up: per(up),
            down: down.map(per),
        }
    }

    /// One step on currents `x`; returns the spikes (-1, 0, +1).
    fn step(&mut self, rule: Leak, x: &[i64]) -> Vec<i64> {
        let mut s = vec![0; x.len()];
        for n in 0..x.len() {
            let v = leak(rule, self.v[n], x[n]);
            if v >= self.up[n] {
                s[n] = 1;
                self.v[n] = v - self.up[n];
            } else if let Some(down) = &self.down
                && v <= down[n]
            {
                s[n] = -1;
                self.v[n] = v - down[n];
            } else {
                self.v[n] = v;
            }
        }
        s
    }
}

/// A dense synaptic layer: weights [out][in...] and the rest current per output neuron.
struct Dense {
    weight: Vec<i64>,
    outputs: usize,
    rest: Vec<i64>,
}

/// The oracle network.
pub(crate) struct QuantDense {
    store: QuantTensors,
    rule: Leak,
    shift: u32,
    steps: usize,
    model: Model,
}

impl QuantDense {
    pub(crate) fn new(model: &Model) -> QuantDense {
        let store = model.quantized().expect("a quantized model").clone();
        let p = store.params().clone();
        QuantDense {
            rule: p.leak,
            shift: p.membrane_shift,
            steps: model.manifest().neuron.as_ref().unwrap().time_steps,
            store,
            model: model.clone(),
        }
    }

    fn i32s(&self, name: &str) -> Vec<i64> {
        self.store
            .i32(name)
            .unwrap()
            .iter()
            .map(|&v| i64::from(v))
            .collect()
    }

    fn weights(&self, layer: &str) -> Vec<i64> {
        let w = self.store.i8(&format!("{layer}.weight")).unwrap();
        w.iter().map(|&v| i64::from(v)).collect()
    }

    fn neurons(&self, layer: &str, n: usize) -> Neurons {
        let up = self.store.i32(&format!("{layer}.threshold")).unwrap();
        let down = self.store.i32(&format!("{layer}.threshold_neg")).ok();
        Neurons::new(n, up, down)
    }

    /// A linear layer over `tokens` tokens: rest = bias (+ positional term).
    fn dense_linear(&self, layer: &str, tokens: usize, positional: bool) -> Dense {
        let bias = self.i32s(&format!("{layer}.bias"));
        let m = bias.len();
        let mut rest: Vec<i64> = (0..tokens * m).map(|i| bias[i % m]).collect();
        if positional {
            for (r, p) in rest.iter_mut().zip(self.i32s(&format!("{layer}.pos"))) {
                *r += p;
            }
        }
        Dense {
            weight: self.weights(layer),
            outputs: m,
            rest,
        }
    }

    /// Runs one frame.
    pub(crate) fn run(&self, bev: &[u8], pseudo: &[f32]) -> QuantResult {
        let m = self.model.manifest();
        let g = self.model.geometry();
        let unit = 65536.0f64;
        let bev_px: Vec<i64> = bev
            .iter()
            .map(|&b| (f64::from(b) * m.encoder.bev_input_scale * unit).round() as i64)
            .collect();
        let pseudo_px: Vec<i64> = pseudo
            .iter()
            .map(|&v| (f64::from(v) * m.encoder.lidar_input_scale * unit).round() as i64)
            .collect();
        let mut out = QuantResult {
            spikes: BTreeMap::new(),
            lambda: vec![0; g.head_outputs],
            q: Vec::new(),
        };
        let spikes = &mut out.spikes;
        let mut record = |name: &str, s: &[i64]| {
            let dense = s.iter().map(|&v| v as f32).collect();
            spikes.entry(name.to_owned()).or_default().push(dense);
        };
        let (nq, nk, d, heads, dh) = (g.lidar.tokens, g.bev.tokens, g.embed, g.heads, g.head_dim);
        let n_mf = g.mf_count.unwrap();
        let p = self.store.params().clone();
        // Per trunk: degrees, IF membranes, conv layers and neurons.
        let trunks: Vec<_> = [("bev", &g.bev, bev_px), ("lidar", &g.lidar, pseudo_px)]
            .into_iter()
            .map(|(prefix, trunk, px)| {
                let mf = self.i32s(&format!("enc.{prefix}.mf"));
                let channels = trunk.sensor_channels;
                let degrees: Vec<i64> = (0..px.len() * n_mf)
                    .map(|k| {
                        let (e, i) = (k / n_mf, k % n_mf);
                        let f = ((e % channels) * n_mf + i) * 3;
                        triangle(mf[f], mf[f + 1], mf[f + 2], px[e])
                    })
                    .collect();
                let convs: Vec<(ConvShape, Vec<i64>, Vec<i64>, Neurons)> = trunk
                    .convs
                    .iter()
                    .map(|c| {
                        let n = c.output[0] * c.output[1] * c.out_channels;
                        (
                            c.clone(),
                            self.weights(&c.name),
                            self.i32s(&format!("{}.bias", c.name)),
                            self.neurons(&c.name, n),
                        )
                    })
                    .collect();
                (prefix, degrees, vec![0i64; px.len() * n_mf], convs)
            })
            .collect();
        let mut trunks = trunks;
        let mut lin: BTreeMap<&str, (Dense, Neurons)> = BTreeMap::new();
        for (name, tokens, positional) in [
            ("embed.bev", nk, true),
            ("embed.lidar", nq, true),
            ("attn.q", nq, false),
            ("attn.k", nk, false),
            ("attn.v", nk, false),
            ("attn.o", nq, false),
            ("ffn.1", nq, false),
            ("ffn.2", nq, false),
            ("head.hidden", 1, false),
        ] {
            let dense = self.dense_linear(name, tokens, positional);
            let neurons = self.neurons(name, dense.rest.len());
            lin.insert(name, (dense, neurons));
        }
        let head_out = self.dense_linear("head.out", 1, false);
        let residual_unit = self.i32s("ffn.2.residual");
        let mut score = Neurons::new(heads * nq * nk, &[p.score_threshold], None);
        let mut o_neurons = Neurons::new(nq * d, &[p.value_threshold], None);
        for _t in 0..self.steps {
            let mut tokens = Vec::new();
            for (prefix, degrees, if_v, convs) in &mut trunks {
                let mut x: Vec<i64> = vec![0; degrees.len()];
                for k in 0..degrees.len() {
                    if_v[k] += degrees[k];
                    if if_v[k] >= i64::from(p.if_threshold) {
                        if_v[k] -= i64::from(p.if_threshold);
                        x[k] = 1;
                    }
                }
                record(&format!("enc.{prefix}"), &x);
                for (shape, w, bias, neurons) in convs.iter_mut() {
                    let current = conv(shape, w, bias, &x, self.shift);
                    x = neurons.step(self.rule, &current);
                    record(&shape.name, &x);
                }
                tokens.push(x);
            }
            let mut run = |name: &str, input: &[i64], extra: Option<&[i64]>| {
                let (dense, neurons) = lin.get_mut(name).unwrap();
                let mut current = linear(dense, input, self.shift);
                if let Some(extra) = extra {
                    for (c, e) in current.iter_mut().zip(extra) {
                        *c += e;
                    }
                }
                neurons.step(self.rule, &current)
            };
            let mut layer = |name: &str, input: &[i64], extra: Option<&[i64]>| {
                let s = run(name, input, extra);
                record(name, &s);
                s
            };
            let e1 = layer("embed.bev", &tokens[0], None);
            let e2 = layer("embed.lidar", &tokens[1], None);
            let q = layer("attn.q", &e2, None);
            let k = layer("attn.k", &e1, None);
            let v = layer("attn.v", &e1, None);
            // Scores of every (i, h, j), every neuron every step.
            let mut scores = vec![0i64; heads * nq * nk];
            for i in 0..nq {
                for h in 0..heads {
                    for j in 0..nk {
                        let s: i64 = (0..dh)
                            .map(|e| q[i * d + h * dh + e] * k[j * d + h * dh + e])
                            .sum();
                        scores[(i * heads + h) * nk + j] = s << self.shift;
                    }
                }
            }
            let a = score.step(self.rule, &scores);
            record("attn.score", &a);
            let mut counts = vec![0i64; nq * d];
            for i in 0..nq {
                for h in 0..heads {
                    for j in 0..nk {
                        for e in 0..dh {
                            counts[i * d + h * dh + e] +=
                                a[(i * heads + h) * nk + j] * v[j * d + h * dh + e];
                        }
                    }
                }
            }
            let shifted: Vec<i64> = counts.iter().map(|c| c << self.shift).collect();
            let o = o_neurons.step(self.rule, &shifted);
            record("attn.av", &o);
            let z = run("attn.o", &o, None);
            let r: Vec<i64> = z.iter().zip(&e2).map(|(a, b)| a + b).collect();
            let h1 = run("ffn.1", &r, None);
            let res: Vec<i64> = (0..r.len()).map(|n| r[n] * residual_unit[n % d]).collect();
            let f = run("ffn.2", &h1, Some(&res));
            let hidden = run("head.hidden", &f, None);
            let y = linear(&head_out, &hidden, self.shift);
            for (l, y) in out.lambda.iter_mut().zip(y) {
                *l += y;
            }
        }
        out.q = self.decode(&out.lambda);
        out
    }

    /// Q-values from lambda: each unit is scale / 2^shift; then the f32 decoder MLP (bias
    /// first, ascending inputs), or lambda itself without a decoder.
    fn decode(&self, lambda: &[i64]) -> Vec<f32> {
        let scale = self.store.f32("head.out.scale").unwrap();
        let unit = f64::from(1u32 << self.shift);
        let real: Vec<f32> = lambda
            .iter()
            .zip(scale)
            .map(|(&l, &s)| (l as f64 * (f64::from(s) / unit)) as f32)
            .collect();
        let Some(dec) = self.model.geometry().decoder else {
            return real;
        };
        let t = |n: &str| self.model.tensor(n).unwrap().data.clone();
        let (w1, b1, w2, b2) = (
            t("decoder.1.weight"),
            t("decoder.1.bias"),
            t("decoder.2.weight"),
            t("decoder.2.bias")[0],
        );
        real.chunks(dec.population)
            .map(|lam| {
                let mut q = b2;
                for h in 0..dec.hidden {
                    let mut acc = b1[h];
                    for (m, &l) in lam.iter().enumerate() {
                        acc += w1[h * dec.population + m] * l;
                    }
                    q += w2[h] * acc.max(0.0);
                }
                q
            })
            .collect()
    }
}

/// The triangular degree in units of 2^-16, truncating division.
fn triangle(a: i64, b: i64, c: i64, p: i64) -> i64 {
    if p > a && p <= b {
        (p - a) * 65536 / (b - a)
    } else if p > b && p <= c {
        (c - p) * 65536 / (c - b)
    } else {
        0
    }
}

/// Dense unpadded convolution of spikes `x` ([first][second][in]) with weights [out][in][k][k]:
/// `(sum << shift) + bias` per output neuron ([first][second][out]).
fn conv(s: &ConvShape, w: &[i64], bias: &[i64], x: &[i64], shift: u32) -> Vec<i64> {
    let (ci, co, k) = (s.in_channels, s.out_channels, s.kernel);
    let mut out = vec![0; s.output[0] * s.output[1] * co];
    for ox in 0..s.output[0] {
        for oy in 0..s.output[1] {
            for o in 0..co {
                let mut sum = 0;
                for ky in 0..k {
                    for kx in 0..k {
                        for c in 0..ci {
                            let (ix, iy) = (ox * s.stride + ky, oy * s.stride + kx);
                            let input = x[(ix * s.input[1] + iy) * ci + c];
                            sum += w[((o * ci + c) * k + ky) * k + kx] * input;
                        }
                    }
                }
                out[(ox * s.output[1] + oy) * co + o] = (sum << shift) + bias[o];
            }
        }
    }
    out
}

/// Token-wise dense linear layer on `x` ([token][in]): `(sum << shift) + rest` per (token, out).
fn linear(layer: &Dense, x: &[i64], shift: u32) -> Vec<i64> {
    let (n_out, n_in) = (layer.outputs, layer.weight.len() / layer.outputs);
    let tokens = layer.rest.len() / n_out;
    let mut out = vec![0; tokens * n_out];
    for t in 0..tokens {
        for o in 0..n_out {
            let mut sum = 0;
            for c in 0..n_in {
                sum += layer.weight[o * n_in + c] * x[t * n_in + c];
            }
            out[t * n_out + o] = (sum << shift) + layer.rest[t * n_out + o];
        }
    }
    out
}
