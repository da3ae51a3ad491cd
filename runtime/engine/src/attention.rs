//! Ternary spiking cross-attention (TTSA): integer scores of ternary spikes, score neurons, and
//! the coincidence counts of attention x V (docs/architecture.md §3, one time step).
//!
//! Per step, with Q [queries][D] and K [keys][D] ternary, V [keys][D] binary, D = heads x dh, head
//! h owning features h*dh .. (h+1)*dh:
//! ```text
//! score[h][i][j] = sum_d Q[i][h*dh+d] * K[j][h*dh+d]          integer in [-dh, dh]
//! A[h][i][j]     = LIF(score) with threshold theta / s_att   (s_att folded into the threshold;
//!                                                            the membrane is in score units)
//! O_in[i][h*dh+d] = sum_j A[h][i][j] * V[j][h*dh+d]          integer coincidence count
//! ```
//! One score neuron per (h, i, j), rows ordered (i, h) with j fastest. A row's scores are all 0
//! unless its query spikes in head h, so each step visits only those rows. A neuron that gets
//! input 0 only leaks; its leak is deferred until it next gets input (the same
//! `v + (0 - v) * beta` per skipped step, so results are bit-identical to updating every neuron
//! every step), and a neuron not reached yet this frame is at rest (0) without being written.
//! Deferring is exact only when no score neuron can stay above threshold after its reset: after a
//! step v <= (1 - beta) theta + beta dh, so we require `beta * (dh - theta) < 0.999 theta` (0.1%
//! margin for f32 rounding); otherwise every row is updated every step.
//!
//! Two kernels compute a visited row, with the same results. The sparse one visits only the keys
//! whose score can be nonzero (the union of the K bitmasks of the features the query spikes in)
//! and defers leaks per neuron; the dense one computes the whole row as vectors over its keys
//! (one column of K per query event, then one LIF step of every neuron) and defers leaks per
//! row. A key costs the sparse kernel a scattered membrane access and the dense one a few vector
//! lanes, so the dense kernel wins on busy rows: each frame runs the kernel that suits the
//! coincidences per visited row of the frame before ([`DENSE_ROW_COINCIDENCES`]; the counts per row
//! of sparse and busy frames are in docs/bench/README.md).
//!
//! Note: for tau_m > 1 a membrane that starts at 0 stays a convex combination of 0 and its past
//! inputs, hence strictly below the largest score dh until it first fires: a score neuron can only
//! fire if `dh > theta / s_att` (in f32 the gap to dh rounds away only after about 24 steps). With
//! dh = 4, theta = 1 and the default s_att = 0.25 the folded threshold is 4 and **A is always 0**
//! for any practical T (the paper's T is 5), so the attention branch is silent.
//!
//! Counting (docs/architecture.md §5, spike x spike): score synaptic ops are the coincidences, the
//! nonzero products Q * K; attention x V ops are the coincident A * V pairs. Neuron updates count the
//! row-granular event-driven work, whichever kernel ran: every neuron of a visited row, deferred
//! leaks included (a row that never gets input in a frame costs nothing).

use crate::events::{Events, add_row};
use crate::neuron::Lif;
use crate::simd::Simd;

/// Sizes of one cross-attention.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct AttentionShape {
    /// Heads.
    pub(crate) heads: usize,
    /// Width of one head (dh).
    pub(crate) head_dim: usize,
    /// Query tokens.
    pub(crate) queries: usize,
    /// Key/value tokens.
    pub(crate) keys: usize,
}

impl AttentionShape {
    /// Feature width D = heads x dh.
    pub(crate) fn width(&self) -> usize {
        self.heads * self.head_dim
    }

    /// Score neurons: heads x queries x keys.
    pub(crate) fn score_neurons(&self) -> usize {
        self.heads * self.queries * self.keys
    }

    /// Dense multiply-accumulates of Q K^T (equal to those of A V).
    pub(crate) fn dense_macs(&self) -> u64 {
        (self.score_neurons() * self.head_dim) as u64
    }
}

/// What one attention step did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(crate) struct AttentionStep {
    /// Nonzero Q events that reached a score row.
    pub(crate) query_events: u64,
    /// Coincidences Q * K (score synaptic ops).
    pub(crate) score_ops: u64,
    /// Score-neuron updates computed (deferred leaks included).
    pub(crate) score_updates: u64,
    /// Score spikes (A).
    pub(crate) score_spikes: u64,
    /// Coincidences A * V (attention x V synaptic ops).
    pub(crate) value_ops: u64,
}

/// Coincidences per visited row above which a frame runs the dense row kernel (module doc): between
/// the counts of sparse and busy frames, near the low end, where the estimated costs per key (a
/// scattered membrane access against a few vector lanes) cross. The measurements it rests on are in
/// docs/bench/README.md.
pub(crate) const DENSE_ROW_COINCIDENCES: u64 = 12;

/// The attention kernel with its per-frame state, allocated at load.
#[derive(Clone, Debug)]
pub(crate) struct SpikingAttention {
    shape: AttentionShape,
    simd: Simd,
    lif: Lif,
    defer_leak: bool,
    /// The kernel of this frame, and the visited rows and coincidences so far (which choose the
    /// next frame's).
    dense_rows: bool,
    visited: u64,
    coincidences: u64,
    /// Nonzeros per K column.
    k_count: Vec<u32>,
    /// V of this step, dense [keys][D]; entries are cleared event by event after the step.
    v_dense: Vec<f32>,
    /// Score membranes [(i, h)][keys]; an entry is meaningful only where its kernel's state says
    /// it was updated this frame.
    membrane: Vec<f32>,
    /// Per row: 1 + the step of its last visit this frame, 0 for a row at rest (the dense
    /// kernel's deferral and both kernels' counts).
    row_step: Vec<u8>,
    sparse: SparseRows,
    dense: DenseRows,
}

/// The sparse kernel's state.
#[derive(Clone, Debug)]
struct SparseRows {
    /// u64 words of one bitmask over the keys.
    key_words: usize,
    /// K of this step, dense [keys][D]; cleared like `v_dense`.
    k_dense: Vec<i8>,
    /// Per feature c, the keys with a nonzero K in c: bitmask [D][key_words].
    k_mask: Vec<u64>,
    /// Per score neuron: 1 + the step of its last update (meaningful where `live` is set).
    last_update: Vec<u8>,
    /// Per row, the neurons updated this frame: bitmask [(i, h)][key_words].
    live: Vec<u64>,
    /// The keys one row visits this step (bitmask of key_words).
    candidates: Vec<u64>,
}

/// The dense kernel's state.
#[derive(Clone, Debug)]
struct DenseRows {
    /// K of this step by column, [D][keys]; cleared like `v_dense`.
    k_columns: Vec<f32>,
    /// One row's scores, spike flags and spikes.
    scores: Vec<f32>,
    flags: Vec<i8>,
    spikes: Events,
}

impl SpikingAttention {
    /// Score neurons with leak `beta` and threshold `theta / s_att` (`threshold` > 0, `scale` > 0);
    /// the steps run the copy `simd` selects.
    pub(crate) fn new(
        shape: AttentionShape,
        simd: Simd,
        beta: f32,
        threshold: f64,
        scale: f64,
    ) -> SpikingAttention {
        let lif = Lif {
            beta,
            threshold: (threshold / scale) as f32,
            threshold_neg: f32::NEG_INFINITY,
        };
        let defer_leak = beta * (shape.head_dim as f32 - lif.threshold) < 0.999 * lif.threshold;
        let (d, nk, rows) = (shape.width(), shape.keys, shape.queries * shape.heads);
        let key_words = nk.div_ceil(64);
        SpikingAttention {
            shape,
            simd,
            lif,
            defer_leak,
            dense_rows: false,
            visited: 0,
            coincidences: 0,
            k_count: vec![0; d],
            v_dense: vec![0.0; nk * d],
            membrane: vec![0.0; rows * nk],
            row_step: vec![0; rows],
            sparse: SparseRows {
                key_words,
                k_dense: vec![0; nk * d],
                k_mask: vec![0; d * key_words],
                last_update: vec![0; rows * nk],
                live: vec![0; rows * key_words],
                candidates: vec![0; key_words],
            },
            dense: DenseRows {
                k_columns: vec![0.0; d * nk],
                scores: vec![0.0; nk],
                flags: vec![0; nk],
                spikes: Events::with_capacity(nk),
            },
        }
    }

    /// The sizes.
    pub(crate) fn shape(&self) -> &AttentionShape {
        &self.shape
    }

    /// The score neurons' parameters (threshold already divided by s_att).
    #[cfg(test)]
    pub(crate) fn score_lif(&self) -> &Lif {
        &self.lif
    }

    /// Puts every score neuron at rest (membranes are marked stale, not written) and picks this
    /// frame's kernel from the last frame's coincidences per visited row.
    pub(crate) fn begin_frame(&mut self) {
        self.dense_rows = self.coincidences > DENSE_ROW_COINCIDENCES * self.visited;
        (self.visited, self.coincidences) = (0, 0);
        self.row_step.fill(0);
        self.sparse.live.fill(0);
    }

    simd_copies! {
        /// Step `t` (< 255) of the frame: Q/K/V events (index token * D + feature) in, O's input
        /// current (length queries x D, overwritten) out. Score spikes are appended to `trace`,
        /// if given, with index `((i * heads + h) * keys + j)`.
        pub(crate) fn step(
            &mut self,
            t: usize,
            q: &Events,
            k: &Events,
            v: &Events,
            o_current: &mut [f32],
            trace: Option<&mut Events>,
        ) -> AttentionStep = step_avx2 => step_pass, by self.simd
    }

    /// The loop of [`SpikingAttention::step`], inlined into each of its copies.
    #[inline(always)]
    fn step_pass(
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
        let (d, dh, nk) = (self.shape.width(), self.shape.head_dim, self.shape.keys);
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
            let (index, value) = (&qi[start..cursor], &qv[start..cursor]);
            out.query_events += index.len() as u64;
            let coincidences = index
                .iter()
                .map(|&i| u64::from(self.k_count[i as usize % d]))
                .sum::<u64>();
            out.score_ops += coincidences;
            (self.visited, self.coincidences) =
                (self.visited + 1, self.coincidences + coincidences);
            // Steps strictly between the row's last visit (step last - 1) and this one.
            let deferred = match self.row_step[row] {
                0 => None,
                last => Some(t - usize::from(last)),
            };
            self.row_step[row] = (t + 1) as u8;
            out.score_updates += ((deferred.unwrap_or(0) + 1) * nk) as u64;
            let query = (index, value);
            let trace = trace.as_deref_mut();
            if self.dense_rows {
                self.dense_row(row, deferred, query, o_current, &mut out, trace);
            } else {
                self.sparse_row(row, t, query, o_current, &mut out, trace);
            }
        }
        self.unload_keys_values(k, v);
        out
    }

    /// Loads K in the layout of this frame's kernel, its column counts, and V.
    fn load_keys_values(&mut self, k: &Events, v: &Events) {
        let (d, nk, words) = (self.shape.width(), self.shape.keys, self.sparse.key_words);
        for (index, value) in k.iter() {
            let (j, c) = (index as usize / d, index as usize % d);
            if self.dense_rows {
                self.dense.k_columns[c * nk + j] = value;
            } else {
                self.sparse.k_dense[index as usize] = value as i8;
                self.sparse.k_mask[c * words + j / 64] |= 1 << (j % 64);
            }
            self.k_count[c] += 1;
        }
        for (index, value) in v.iter() {
            self.v_dense[index as usize] = value;
        }
    }

    /// Clears what [`SpikingAttention::load_keys_values`] set: work in proportion to the events.
    fn unload_keys_values(&mut self, k: &Events, v: &Events) {
        let (d, nk) = (self.shape.width(), self.shape.keys);
        for &index in k.indices() {
            let (j, c) = (index as usize / d, index as usize % d);
            if self.dense_rows {
                self.dense.k_columns[c * nk + j] = 0.0;
            } else {
                self.sparse.k_dense[index as usize] = 0;
            }
        }
        for &index in v.indices() {
            self.v_dense[index as usize] = 0.0;
        }
        if !self.dense_rows {
            self.sparse.k_mask.fill(0);
        }
        self.k_count.fill(0);
    }

    /// Adds V's head slice of spiking key `j` of `row` into O's input `o_row`, counting the
    /// spike and its coincidences in `out` and recording it in `trace`.
    #[inline(always)]
    fn attend_key(
        &self,
        row: usize,
        j: usize,
        o_row: &mut [f32],
        out: &mut AttentionStep,
        trace: Option<&mut Events>,
    ) {
        let (heads, dh, d) = (self.shape.heads, self.shape.head_dim, self.shape.width());
        out.score_spikes += 1;
        let values = &self.v_dense[j * d + (row % heads) * dh..][..dh];
        for (o, &v) in o_row.iter_mut().zip(values) {
            *o += v;
            out.value_ops += u64::from(v != 0.0);
        }
        if let Some(trace) = trace {
            trace.push((row * self.shape.keys + j) as u32, 1.0);
        }
    }

    /// O's input slice of `row`: query token `row / heads`, head `row % heads`.
    fn o_range(&self, row: usize) -> std::ops::Range<usize> {
        let (heads, dh) = (self.shape.heads, self.shape.head_dim);
        let start = (row / heads) * self.shape.width() + (row % heads) * dh;
        start..start + dh
    }

    /// The dense kernel on one row: catches up the row's `deferred` leaks (`None`: the row is at
    /// rest), scores every key from the row's Q events (indices, values) and advances every
    /// neuron one step.
    #[inline(always)]
    fn dense_row(
        &mut self,
        row: usize,
        deferred: Option<usize>,
        (index, value): (&[u32], &[f32]),
        o_current: &mut [f32],
        out: &mut AttentionStep,
        mut trace: Option<&mut Events>,
    ) {
        let (d, nk) = (self.shape.width(), self.shape.keys);
        let membrane = &mut self.membrane[row * nk..][..nk];
        match deferred {
            None => membrane.fill(0.0),
            Some(steps) => (0..steps).for_each(|_| self.lif.leak(membrane)),
        }
        // Integer scores, exact in f32 in any order. The first event's column is written, the
        // others added (no pass to clear the row); a score of -0.0 (a zero K entry times -1)
        // instead of 0.0 leaves the LIF update unchanged: x - v is the same for both zeros when
        // v != 0, and v + (-0.0 - 0.0) * beta is 0.0 when v is 0.0.
        let dense = &mut self.dense;
        let column = |i: u32| &dense.k_columns[(i as usize % d) * nk..][..nk];
        match (index.first(), value.first()) {
            (Some(&i), Some(&s)) => {
                for (score, &k) in dense.scores.iter_mut().zip(column(i)) {
                    *score = k * s;
                }
            }
            _ => dense.scores.fill(0.0),
        }
        for (&i, &s) in index.iter().zip(value).skip(1) {
            add_row::<false>(&mut dense.scores, column(i), s);
        }
        self.lif
            .update_pass(membrane, &dense.scores, &mut dense.flags);
        dense.spikes.clear();
        // Most rows of a step do not fire: an OR over the flags (vectorised) skips their scan.
        if dense.flags.iter().fold(0, |any, &f| any | f) != 0 {
            dense.spikes.push_flags(self.simd, &dense.flags, 0);
        }
        let o_row = &mut o_current[self.o_range(row)];
        for &j in self.dense.spikes.indices() {
            self.attend_key(row, j as usize, o_row, out, trace.as_deref_mut());
        }
    }

    /// The sparse kernel on one row: advances the neurons whose score can be nonzero one step on
    /// their scores from the row's Q events (indices, values), catching up each one's deferred
    /// leaks first.
    #[inline(always)]
    fn sparse_row(
        &mut self,
        row: usize,
        t: usize,
        (index, value): (&[u32], &[f32]),
        o_current: &mut [f32],
        out: &mut AttentionStep,
        mut trace: Option<&mut Events>,
    ) {
        self.select_keys(index);
        let (d, nk, words) = (self.shape.width(), self.shape.keys, self.sparse.key_words);
        let o_range = self.o_range(row);
        for w in 0..words {
            let mut bits = self.sparse.candidates[w];
            while bits != 0 {
                let j = w * 64 + bits.trailing_zeros() as usize;
                let bit = bits & bits.wrapping_neg();
                bits ^= bit;
                let k_row = &self.sparse.k_dense[j * d..][..d];
                let score: i8 = index
                    .iter()
                    .zip(value)
                    .map(|(&i, &s)| s as i8 * k_row[i as usize % d])
                    .sum();
                let n = row * nk + j;
                let (live, membrane) = (
                    &mut self.sparse.live[row * words + w],
                    &mut self.membrane[n],
                );
                // Steps strictly between the last update (step last - 1) and this one.
                let deferred = if *live & bit == 0 {
                    *membrane = 0.0;
                    *live |= bit;
                    0
                } else {
                    t - usize::from(self.sparse.last_update[n])
                };
                for _ in 0..deferred {
                    self.lif.leak(std::slice::from_mut(membrane));
                }
                let fired = self.lif.advance(membrane, f32::from(score)) > 0;
                self.sparse.last_update[n] = (t + 1) as u8;
                if fired {
                    let o_row = &mut o_current[o_range.clone()];
                    self.attend_key(row, j, o_row, out, trace.as_deref_mut());
                }
            }
        }
    }

    /// Sets the sparse kernel's candidates to the keys whose score can be nonzero for a row with
    /// these Q events (every key when leaks are not deferred).
    fn select_keys(&mut self, index: &[u32]) {
        let (d, words) = (self.shape.width(), self.sparse.key_words);
        let candidates = &mut self.sparse.candidates;
        if !self.defer_leak {
            candidates.fill(u64::MAX);
            let tail = self.shape.keys % 64;
            if tail != 0 {
                candidates[words - 1] = (1 << tail) - 1;
            }
            return;
        }
        candidates.fill(0);
        for &i in index {
            let c = i as usize % d;
            let mask = &self.sparse.k_mask[c * words..][..words];
            for (m, &k) in candidates.iter_mut().zip(mask) {
                *m |= k;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shape(heads: usize, head_dim: usize, queries: usize, keys: usize) -> AttentionShape {
        AttentionShape {
            heads,
            head_dim,
            queries,
            keys,
        }
    }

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
                    lif.update(
                        Simd::Portable,
                        &mut v_mem[row * nk..][..nk],
                        &score,
                        &mut flags,
                    );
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
            .map(|i| match crate::encoder::rate_uniform(seed, 0, 0, i) {
                u if u < density as f32 / 200.0 => -1.0,
                u if u < density as f32 / 100.0 => 1.0,
                _ => 0.0,
            })
            .collect()
    }

    #[test]
    fn no_queries_means_no_work() {
        let shape = shape(2, 2, 3, 4);
        let mut att = SpikingAttention::new(shape, Simd::detect(), 0.5, 1.0, 0.5);
        let mut o = vec![1.0; 12];
        let k = events(&[1.0; 16]);
        let step = att.step(0, &Events::with_capacity(0), &k, &k, &mut o, None);
        assert_eq!(step, AttentionStep::default());
        assert!(o.iter().all(|&x| x == 0.0));
    }

    #[test]
    fn default_scale_does_not_fire_at_head_dim_4() {
        // tau_m 2, theta 1, s_att 0.25: threshold 4 = the largest possible score.
        let shape = shape(1, 4, 1, 1);
        let mut att = SpikingAttention::new(shape, Simd::detect(), 0.5, 1.0, 0.25);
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
        let shape = shape(2, 2, 3, 4);
        let mut att = SpikingAttention::new(shape, Simd::detect(), 1.0, 1.0, 0.5);
        let ones = events(&[1.0; 16]);
        let mut o = vec![0.0; 12];
        let step = att.step(0, &events(&[1.0; 12]), &ones, &ones, &mut o, None);
        assert_eq!(step.score_ops, shape.dense_macs());
        assert_eq!(step.score_spikes, shape.score_neurons() as u64);
        assert_eq!(step.value_ops, shape.dense_macs());
        assert!(o.iter().all(|&x| x == 4.0));
    }

    #[test]
    fn a_neuron_without_input_leaks_before_its_next_input() {
        // dh 4, s_att 0.5: threshold 2. Score 3 at step 0 gives v = 1.5; step 1 has no query
        // (v leaks to 0.75); score 3 at step 2 gives 1.875, no spike. Without the leak it
        // would be 2.25, a spike. Both kernels, every copy.
        let shape = shape(1, 4, 1, 1);
        for (dense_rows, simd) in [false, true]
            .into_iter()
            .flat_map(|d| Simd::available().into_iter().map(move |s| (d, s)))
        {
            let what = format!("dense rows {dense_rows}, {simd:?}");
            let mut att = SpikingAttention::new(shape, simd, 0.5, 1.0, 0.5);
            att.begin_frame();
            att.dense_rows = dense_rows;
            let (q, k) = (events(&[1.0, 1.0, 1.0, 0.0]), events(&[1.0; 4]));
            let none = Events::with_capacity(0);
            let mut o = vec![0.0; 4];
            let spikes: Vec<u64> = [&q, &none, &q]
                .iter()
                .enumerate()
                .map(|(t, q)| att.step(t, q, &k, &k, &mut o, None).score_spikes)
                .collect();
            assert_eq!(spikes, [0, 0, 0], "{what}");
            // Step 3, score 3 again: 1.875 + 0.5625 = 2.4375, a spike.
            let step = att.step(3, &q, &k, &k, &mut o, None);
            assert_eq!(step.score_spikes, 1, "{what}");
        }
    }

    #[test]
    fn each_frame_runs_the_kernel_its_predecessor_suits() {
        // 1 query, 64 keys, every K feature spiking: a row holds 64 * 4 coincidences.
        let shape = shape(1, 4, 1, 64);
        let mut att = SpikingAttention::new(shape, Simd::detect(), 0.5, 1.0, 0.5);
        let (q, k) = (events(&[1.0; 4]), events(&[1.0; 256]));
        let sparse_k = events(&[&[1.0; 4][..], &[0.0; 252][..]].concat());
        let mut o = vec![0.0; 4];
        att.begin_frame();
        assert!(!att.dense_rows, "a fresh engine starts sparse");
        att.step(0, &q, &k, &k, &mut o, None);
        att.begin_frame();
        assert!(att.dense_rows, "{} coincidences per row", 64 * 4);
        att.step(0, &q, &sparse_k, &sparse_k, &mut o, None);
        att.begin_frame();
        assert!(!att.dense_rows, "4 coincidences per row");
    }

    #[test]
    fn deferred_leak_matches_dense_bit_for_bit() {
        // (s_att, heads, dh, keys, Q density %, K density %). 130 keys: bitmasks of three words,
        // the last one partial. Dense inputs make score neurons fire at dh 4; sparse ones leave
        // most neurons without input at most steps (deferred leaks).
        let cases = [
            (0.5, 2, 4, 7, 90, 90),
            (0.25, 1, 4, 7, 90, 90),
            (1.0, 3, 2, 7, 30, 60),
            (2.0, 2, 3, 7, 30, 60),
            (0.5, 2, 4, 130, 90, 90),
            (1.0, 3, 2, 130, 20, 40),
            (2.0, 2, 3, 130, 30, 60),
        ];
        let mut deferred = false;
        for (scale, heads, dh, keys, q_density, k_density) in cases {
            let shape = AttentionShape {
                heads,
                head_dim: dh,
                queries: 5,
                keys,
            };
            let d = shape.width();
            let lif = *SpikingAttention::new(shape, Simd::Portable, 0.5, 1.0, scale).score_lif();
            let t_n = 6;
            let qs: Vec<_> = (0..t_n).map(|t| ternary(5 * d, t, q_density)).collect();
            let ks: Vec<_> = (0..t_n)
                .map(|t| ternary(keys * d, 100 + t, k_density))
                .collect();
            let vs: Vec<_> = (0..t_n)
                .map(|t| {
                    ternary(keys * d, 200 + t, 60)
                        .iter()
                        .map(|v| v.abs())
                        .collect()
                })
                .collect();
            let expected = dense(shape, lif, &qs, &ks, &vs);
            let fires = expected.iter().any(|(a, _)| a.iter().any(|&x| x != 0.0));
            assert!(
                fires || scale < 0.5,
                "no score spikes to compare at scale {scale}"
            );
            // Every copy of both kernels, each kernel for a frame after one of the other (their
            // state must not leak).
            for simd in Simd::available() {
                let mut att = SpikingAttention::new(shape, simd, 0.5, 1.0, scale);
                for (frame, dense_rows) in [false, true, false, true].into_iter().enumerate() {
                    att.begin_frame();
                    att.dense_rows = dense_rows;
                    let what =
                        format!("scale {scale} frame {frame}, dense rows {dense_rows}, {simd:?}");
                    let mut updates = 0;
                    for t in 0..t_n as usize {
                        let mut o = vec![0.0; 5 * d];
                        let mut trace = Events::with_capacity(shape.score_neurons());
                        let step = att.step(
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
                            "A, t {t}, {what}"
                        );
                        assert_eq!(o, expected[t].1, "O input, t {t}, {what}");
                        updates += step.score_updates;
                    }
                    deferred |= updates < (shape.score_neurons() * t_n as usize) as u64;
                }
            }
        }
        assert!(deferred, "no case skipped a score-neuron update");
    }
}
