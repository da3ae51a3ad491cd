//! Dense reference of the `ann` variant, straight from the formulas in the engine's `ann` module
//! doc: direct loops, no zero skipping, no shared code with the engine.

use spikedrive_model::Model;

fn t<'a>(m: &'a Model, name: &str) -> &'a [f32] {
    &m.tensor(name).unwrap().data
}

/// y[t][o] = b[o] (+ pos[t][o]) + sum_i W[o][i] x[t][i].
fn linear(m: &Model, name: &str, x: &[f32], tokens: usize, pos: bool) -> Vec<f32> {
    let shape = &m.tensor(&format!("{name}.weight")).unwrap().shape;
    let (fo, fi) = (shape[0], shape[1]);
    let (w, b) = (
        t(m, &format!("{name}.weight")),
        t(m, &format!("{name}.bias")),
    );
    let mut y = vec![0.0; tokens * fo];
    for tok in 0..tokens {
        for o in 0..fo {
            let mut acc = b[o]
                + if pos {
                    t(m, &format!("{name}.pos"))[tok * fo + o]
                } else {
                    0.0
                };
            for i in 0..fi {
                acc += w[o * fi + i] * x[tok * fi + i];
            }
            y[tok * fo + o] = acc;
        }
    }
    y
}

fn layer_norm(m: &Model, name: &str, x: &[f32], d: usize) -> Vec<f32> {
    let (w, b) = (
        t(m, &format!("{name}.weight")),
        t(m, &format!("{name}.bias")),
    );
    x.chunks(d)
        .flat_map(|row| {
            let mean = row.iter().sum::<f32>() / d as f32;
            let var = row.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / d as f32;
            row.iter()
                .enumerate()
                .map(move |(i, v)| (v - mean) / (var + 1e-5).sqrt() * w[i] + b[i])
                .collect::<Vec<_>>()
        })
        .collect()
}

fn gelu(x: f32) -> f32 {
    0.5 * x * (1.0 + ((2.0 / std::f32::consts::PI).sqrt() * (x + 0.044715 * x.powi(3))).tanh())
}

/// Q-values of the `ann` model for one frame.
pub(crate) fn forward(m: &Model, bev: &[u8], pseudo: &[f32]) -> Vec<f32> {
    let g = m.geometry();
    let enc = &m.manifest().encoder;
    let mut maps = Vec::new();
    for (trunk, pixels) in [
        (
            &g.bev,
            bev.iter()
                .map(|&b| f32::from(b) * enc.bev_input_scale as f32)
                .collect::<Vec<_>>(),
        ),
        (
            &g.lidar,
            pseudo
                .iter()
                .map(|&v| v * enc.lidar_input_scale as f32)
                .collect(),
        ),
    ] {
        let mut x = pixels;
        for c in &trunk.convs {
            let (w, b) = (
                t(m, &format!("{}.weight", c.name)),
                t(m, &format!("{}.bias", c.name)),
            );
            let (k, s, ci, co) = (c.kernel, c.stride, c.in_channels, c.out_channels);
            let mut y = vec![0.0; c.output[0] * c.output[1] * co];
            for ox in 0..c.output[0] {
                for oy in 0..c.output[1] {
                    for o in 0..co {
                        let mut acc = b[o];
                        for i in 0..ci {
                            for ky in 0..k {
                                for kx in 0..k {
                                    let xi = ((ox * s + ky) * c.input[1] + oy * s + kx) * ci + i;
                                    acc += w[((o * ci + i) * k + ky) * k + kx] * x[xi];
                                }
                            }
                        }
                        y[(ox * c.output[1] + oy) * co + o] = acc.max(0.0);
                    }
                }
            }
            x = y;
        }
        maps.push(x);
    }
    let (d, nq, nk, h_n, dh) = (g.embed, g.lidar.tokens, g.bev.tokens, g.heads, g.head_dim);
    let e1 = linear(m, "embed.bev", &maps[0], nk, true);
    let e2 = linear(m, "embed.lidar", &maps[1], nq, true);
    let kv = layer_norm(m, "norm.kv", &e1, d);
    let q = linear(m, "attn.q", &layer_norm(m, "norm.q", &e2, d), nq, false);
    let k = linear(m, "attn.k", &kv, nk, false);
    let v = linear(m, "attn.v", &kv, nk, false);
    let mut o = vec![0.0; nq * d];
    for i in 0..nq {
        for h in 0..h_n {
            let scores: Vec<f32> = (0..nk)
                .map(|j| {
                    (0..dh)
                        .map(|e| q[i * d + h * dh + e] * k[j * d + h * dh + e])
                        .sum::<f32>()
                        / (dh as f32).sqrt()
                })
                .collect();
            let max = scores.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let z: f32 = scores.iter().map(|s| (s - max).exp()).sum();
            for j in 0..nk {
                let a = (scores[j] - max).exp() / z;
                for e in 0..dh {
                    o[i * d + h * dh + e] += a * v[j * d + h * dh + e];
                }
            }
        }
    }
    let r: Vec<f32> = linear(m, "attn.o", &o, nq, false)
        .iter()
        .zip(&e2)
        .map(|(a, b)| a + b)
        .collect();
    let hid: Vec<f32> = linear(m, "ffn.1", &layer_norm(m, "norm.ffn", &r, d), nq, false)
        .into_iter()
        .map(gelu)
        .collect();
    let f: Vec<f32> = linear(m, "ffn.2", &hid, nq, false)
        .iter()
        .zip(&r)
        .map(|(a, b)| a + b)
        .collect();
    let gh: Vec<f32> = linear(m, "head.hidden", &f, 1, false)
        .into_iter()
        .map(|x| x.max(0.0))
        .collect();
    linear(m, "head.out", &gh, 1, false)
}
