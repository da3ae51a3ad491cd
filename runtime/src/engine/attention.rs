//! Ternary spiking cross-attention (TTSA): integer scores of ternary spikes, score neurons, and
//! the coincidence counts of attention x V (DESIGN.md "The networks", spiking dataflow).
//!
//! Per step, with Q [queries][D] and K [keys][D] ternary, V [keys][D] binary, D = heads x dh, head
//! h owning features h*dh .. (h+1)*dh:
//! ```text
//! score[h][i][j] = sum_d Q[i][h*dh+d] * K[j][h*dh+d]          integer in [-dh, dh]
//! A[h][i][j]     = LIF(score) with threshold theta / s_att   (s_att folded into the threshold;
//!                                                            the membrane is in score units)
//! O_in[i][h*dh+d] = sum_j A[h][i][j] * V[j][h*dh+d]          integer coincidence count
//! ```
//! One score neuron per (h, i, j), rows ordered (i, h) with j fastest. Only rows whose query has a
//! nonzero spike in head h get input this step; the others leak, and their leak is deferred until
//! the row next gets input (the same `v + (0 - v) * beta` per skipped step, so results are
//! bit-identical to updating every row every step). Deferring is exact only when no score neuron
//! can stay above threshold after its reset: after a step v <= (1 - beta) theta + beta dh, so we
//! require `beta * (dh - theta) < 0.999 theta` (0.1% margin for f32 rounding); otherwise every row
//! is updated every step.
//!
//! Note: for tau_m > 1 a membrane that starts at 0 stays a convex combination of 0 and its past
//! inputs, hence strictly below the largest score dh until it first fires: a score neuron can only
//! fire if `dh > theta / s_att` (in f32 the gap to dh rounds away only after about 24 steps). With
//! dh = 4, theta = 1 and the default s_att = 0.25 the folded threshold is 4 and **A is always 0**
//! for any practical T (the paper's T is 5), so the attention branch is silent.
//!
//! Counting (anchors note §2, spike x spike): score synaptic ops are the coincidences, the nonzero
//! products Q * K; attention x V ops are the coincident A * V pairs. Neuron updates count every
//! score-neuron step actually computed, deferred leaks included.

use super::events::Events;
use super::neuron::Lif;

/// Sizes of one cross-attention.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AttentionShape {
    /// Heads.
    pub heads: usize,
    /// Width of one head (dh).
    pub head_dim: usize,
    /// Query tokens.
    pub queries: usize,
    /// Key/value tokens.
    pub keys: usize,
}

impl AttentionShape {
    /// Feature width D = heads x dh.
    pub fn width(&self) -> usize {
        self.heads * self.head_dim
    }

    /// Score neurons: heads x queries x keys.
    pub fn score_neurons(&self) -> usize {
        self.heads * self.queries * self.keys
    }

    /// Dense multiply-accumulates of Q K^T (equal to those of A V).
    pub fn dense_macs(&self) -> u64 {
        (self.score_neurons() * self.head_dim) as u64
    }
}

/// What one attention step did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct AttentionStep {
    /// Nonzero Q events that reached a score row.
    pub query_events: u64,
    /// Coincidences Q * K (score synaptic ops).
    pub score_ops: u64,
    /// Score-neuron updates computed (deferred leaks included).
    pub score_updates: u64,
    /// Score spikes (A).
    pub score_spikes: u64,
    /// Coincidences A * V (attention x V synaptic ops).
    pub value_ops: u64,
}

/// The attention kernel with its per-frame state, allocated at load.
#[derive(Clone, Debug)]
pub struct SpikingAttention {
    shape: AttentionShape,
    lif: Lif,
    defer_leak: bool,
    /// K transposed: [D][keys].
    k_columns: Vec<i8>,
    /// Nonzeros per K column.
    k_count: Vec<u32>,
    /// V of this step, dense [keys][D].
    v_dense: Vec<f32>,
    /// Score membranes [(i, h)][keys].
    membrane: Vec<f32>,
    /// Per row: 0 if untouched this frame, else 1 + the step of its last update.
    last_update: Vec<u8>,
    scores: Vec<i8>,
    flags: Vec<i8>,
    row_spikes: Events,
}

impl SpikingAttention {
    /// Score neurons with leak `beta` and threshold `theta / s_att` (`threshold` > 0, `scale` > 0).
    pub fn new(shape: AttentionShape, beta: f32, threshold: f64, scale: f64) -> SpikingAttention {
        let lif = Lif {
            beta,
            threshold: (threshold / scale) as f32,
            threshold_neg: f32::NEG_INFINITY,
        };
        let defer_leak = beta * (shape.head_dim as f32 - lif.threshold) < 0.999 * lif.threshold;
        let (d, nk, rows) = (shape.width(), shape.keys, shape.queries * shape.heads);
        SpikingAttention {
            shape,
            lif,
            defer_leak,
            k_columns: vec![0; d * nk],
            k_count: vec![0; d],
            v_dense: vec![0.0; nk * d],
            membrane: vec![0.0; rows * nk],
            last_update: vec![0; rows],
            scores: vec![0; nk],
            flags: vec![0; nk],
            row_spikes: Events::with_capacity(nk),
        }
    }

    /// The sizes.
    pub fn shape(&self) -> &AttentionShape {
        &self.shape
    }

    /// The score neurons' parameters (threshold already divided by s_att).
    pub fn score_lif(&self) -> &Lif {
        &self.lif
    }

    /// Zeroes the membranes touched in the last frame.
    pub fn begin_frame(&mut self) {
        let nk = self.shape.keys;
        for (row, last) in self.last_update.iter_mut().enumerate() {
            if *last != 0 {
                self.membrane[row * nk..][..nk].fill(0.0);
                *last = 0;
            }
        }
    }

    /// Step `t` (< 255) of the frame: Q/K/V events (index token * D + feature) in, O's input
    /// current (length queries x D, overwritten) out. Score spikes are appended to `trace`, if
    /// given, with index `((i * heads + h) * keys + j)`.
    pub fn step(
        &mut self,
        t: usize,
        q: &Events,
        k: &Events,
        v: &Events,
        o_current: &mut [f32],
        mut trace: Option<&mut Events>,
    ) -> AttentionStep {
        self.load_keys_values(k, v);
        o_current.fill(0.0);
        let mut out = AttentionStep::default();
        let (dh, nk) = (self.shape.head_dim, self.shape.keys);
        let (qi, qv) = (q.indices(), q.values());
        let mut cursor = 0;
        for row in 0..self.shape.queries * self.shape.heads {
            let start = cursor;
            while cursor < qi.len() && qi[cursor] as usize / dh == row {
                cursor += 1;
            }
            if cursor == start && self.defer_leak {
                continue;
            }
            out.query_events += (cursor - start) as u64;
            out.score_ops += self.score_row(&qi[start..cursor], &qv[start..cursor]);
            out.score_updates += self.update_row(row, t);
            let spikes = std::mem::replace(&mut self.row_spikes, Events::with_capacity(0));
            out.score_spikes += spikes.len() as u64;
            out.value_ops += self.gather_values(row, &spikes, o_current);
            if let Some(trace) = trace.as_deref_mut() {
                for &j in spikes.indices() {
                    trace.push((row * nk) as u32 + j, 1.0);
                }
            }
            self.row_spikes = spikes;
        }
        out
    }

    fn load_keys_values(&mut self, k: &Events, v: &Events) {
        let (d, nk) = (self.shape.width(), self.shape.keys);
        self.k_columns.fill(0);
        self.k_count.fill(0);
        for (index, value) in k.iter() {
            let (j, c) = (index as usize / d, index as usize % d);
            self.k_columns[c * nk + j] = value as i8;
            self.k_count[c] += 1;
        }
        self.v_dense.fill(0.0);
        for (index, value) in v.iter() {
            self.v_dense[index as usize] = value;
        }
    }

    /// Fills `scores` with one row's integer scores from that row's Q events; returns coincidences.
    fn score_row(&mut self, index: &[u32], value: &[f32]) -> u64 {
        let (d, nk) = (self.shape.width(), self.shape.keys);
        self.scores.fill(0);
        let mut coincidences = 0;
        for (&i, &s) in index.iter().zip(value) {
            let c = i as usize % d;
            let column = &self.k_columns[c * nk..][..nk];
            let sign = s as i8;
            for (score, &kv) in self.scores.iter_mut().zip(column) {
                *score += sign * kv;
            }
            coincidences += u64::from(self.k_count[c]);
        }
        coincidences
    }

    /// Catches up the row's deferred leaks, runs its step on `scores`, and leaves its spikes in
    /// `row_spikes`. Returns the neuron updates done.
    fn update_row(&mut self, row: usize, t: usize) -> u64 {
        let nk = self.shape.keys;
        let membrane = &mut self.membrane[row * nk..][..nk];
        let last = self.last_update[row] as usize;
        // Steps strictly between the last update (step last - 1) and this one.
        let deferred = if last == 0 { 0 } else { t - last };
        for _ in 0..deferred {
            self.lif.leak(membrane);
        }
        self.row_spikes.clear();
        self.lif.update(membrane, &self.scores, &mut self.flags);
        self.row_spikes.push_flags(&self.flags, 0);
        self.last_update[row] = (t + 1) as u8;
        ((deferred + 1) * nk) as u64
    }

    /// Adds V's head slice of every spiking key into O's input; returns coincidences A * V.
    fn gather_values(&self, row: usize, spikes: &Events, o_current: &mut [f32]) -> u64 {
        let (heads, dh, d) = (self.shape.heads, self.shape.head_dim, self.shape.width());
        let (i, h) = (row / heads, row % heads);
        let out = &mut o_current[i * d + h * dh..][..dh];
        let mut coincidences = 0;
        for &j in spikes.indices() {
            let values = &self.v_dense[j as usize * d + h * dh..][..dh];
            for (o, &v) in out.iter_mut().zip(values) {
                *o += v;
                coincidences += u64::from(v != 0.0);
            }
        }
        coincidences
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn events(dense: &[f32]) -> Events {
        let mut ev = Events::with_capacity(dense.len());
        for (i, &v) in dense.iter().enumerate().filter(|(_, v)| **v != 0.0) {
            ev.push(i as u32, v);
        }
        ev
    }

    /// Dense oracle of T steps: every score neuron updated every step.
    fn dense(
        shape: AttentionShape,
        lif: Lif,
        qs: &[Vec<f32>],
        ks: &[Vec<f32>],
        vs: &[Vec<f32>],
    ) -> Vec<(Vec<f32>, Vec<f32>)> {
        let (h_n, dh, nq, nk, d) = (
            shape.heads,
            shape.head_dim,
            shape.queries,
            shape.keys,
            shape.width(),
        );
        let mut v_mem = vec![0.0f32; nq * h_n * nk];
        let mut flags = vec![0i8; nk];
        let mut steps = Vec::new();
        for t in 0..qs.len() {
            let mut o = vec![0.0; nq * d];
            let mut a = vec![0.0; nq * h_n * nk];
            for i in 0..nq {
                for h in 0..h_n {
                    let row = i * h_n + h;
                    let score: Vec<f32> = (0..nk)
                        .map(|j| {
                            (0..dh)
                                .map(|e| qs[t][i * d + h * dh + e] * ks[t][j * d + h * dh + e])
                                .sum()
                        })
                        .collect();
                    lif.update(&mut v_mem[row * nk..][..nk], &score, &mut flags);
                    for j in 0..nk {
                        a[row * nk + j] = f32::from(flags[j]);
                        for e in 0..dh {
                            o[i * d + h * dh + e] += a[row * nk + j] * vs[t][j * d + h * dh + e];
                        }
                    }
                }
            }
            steps.push((a, o));
        }
        steps
    }

    fn ternary(n: usize, seed: u64, density: u64) -> Vec<f32> {
        (0..n as u64)
            .map(
                |i| match crate::engine::encoder::rate_uniform(seed, 0, 0, i) {
                    u if u < density as f32 / 200.0 => -1.0,
                    u if u < density as f32 / 100.0 => 1.0,
                    _ => 0.0,
                },
            )
            .collect()
    }

    #[test]
    fn no_queries_means_no_work() {
        let shape = AttentionShape {
            heads: 2,
            head_dim: 2,
            queries: 3,
            keys: 4,
        };
        let mut att = SpikingAttention::new(shape, 0.5, 1.0, 0.5);
        let mut o = vec![1.0; 12];
        let k = events(&[1.0; 16]);
        let step = att.step(0, &Events::with_capacity(0), &k, &k, &mut o, None);
        assert_eq!(step, AttentionStep::default());
        assert!(o.iter().all(|&x| x == 0.0));
    }

    #[test]
    fn default_scale_does_not_fire_at_head_dim_4() {
        // tau_m 2, theta 1, s_att 0.25: threshold 4 = the largest possible score.
        let shape = AttentionShape {
            heads: 1,
            head_dim: 4,
            queries: 1,
            keys: 1,
        };
        let mut att = SpikingAttention::new(shape, 0.5, 1.0, 0.25);
        let ones = events(&[1.0; 4]);
        let mut o = vec![0.0; 4];
        // 20 steps: f32 rounding closes the gap to 4 at step 24.
        for t in 0..20 {
            assert_eq!(
                att.step(t, &ones, &ones, &ones, &mut o, None).score_spikes,
                0
            );
        }
    }

    #[test]
    fn all_ones_count_every_product() {
        // beta 1: v = score = dh = 2, which meets threshold 1 / 0.5 = 2 at once.
        let shape = AttentionShape {
            heads: 2,
            head_dim: 2,
            queries: 3,
            keys: 4,
        };
        let mut att = SpikingAttention::new(shape, 1.0, 1.0, 0.5);
        let ones = events(&[1.0; 16]);
        let mut o = vec![0.0; 12];
        let step = att.step(0, &events(&[1.0; 12]), &ones, &ones, &mut o, None);
        assert_eq!(step.score_ops, shape.dense_macs());
        assert_eq!(step.score_spikes, shape.score_neurons() as u64);
        assert_eq!(step.value_ops, shape.dense_macs());
        assert!(o.iter().all(|&x| x == 4.0));
    }

    #[test]
    fn deferred_leak_matches_dense_bit_for_bit() {
        for (scale, heads, dh) in [(0.5, 2, 4), (0.25, 1, 4), (1.0, 3, 2), (2.0, 2, 3)] {
            let shape = AttentionShape {
                heads,
                head_dim: dh,
                queries: 5,
                keys: 7,
            };
            let d = shape.width();
            let mut att = SpikingAttention::new(shape, 0.5, 1.0, scale);
            let lif = *att.score_lif();
            let t_n = 6;
            let qs: Vec<_> = (0..t_n).map(|t| ternary(5 * d, t, 30)).collect();
            let ks: Vec<_> = (0..t_n).map(|t| ternary(7 * d, 100 + t, 60)).collect();
            let vs: Vec<_> = (0..t_n)
                .map(|t| {
                    ternary(7 * d, 200 + t, 60)
                        .iter()
                        .map(|v| v.abs())
                        .collect()
                })
                .collect();
            let expected = dense(shape, lif, &qs, &ks, &vs);
            for frame in 0..2 {
                att.begin_frame();
                for t in 0..t_n as usize {
                    let mut o = vec![0.0; 5 * d];
                    let mut trace = Events::with_capacity(shape.score_neurons());
                    att.step(
                        t,
                        &events(&qs[t]),
                        &events(&ks[t]),
                        &events(&vs[t]),
                        &mut o,
                        Some(&mut trace),
                    );
                    assert_eq!(
                        trace.to_dense(shape.score_neurons()),
                        expected[t].0,
                        "A, scale {scale} t {t} frame {frame}"
                    );
                    assert_eq!(o, expected[t].1, "O input, scale {scale} t {t}");
                }
            }
        }
    }
}
