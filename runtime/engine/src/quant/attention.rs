//! Ternary spiking cross-attention in integers: the scores and coincidence counts are integers
//! already, so only their neurons change: a score `s` enters its neuron as `s << membrane_shift`
//! against the threshold `score_threshold` (= 2^shift theta / s_att), and O's count `n` as
//! `n << membrane_shift` against `value_threshold` (= 2^shift theta). Rows, counting and the
//! deferral of leaks follow the f32 kernel (`crate::attention`): one score neuron per
//! (query i, head h, key j), rows (i, h); a step visits the rows whose query spikes in head h;
//! a skipped row's zero-input leaks are applied when it is next visited.
//!
//! Deferral is exact when no score neuron can be at or above its threshold after a step: a
//! membrane below the threshold `th` that takes the largest input `X = dh << shift` reaches at
//! most `leak(th - 1, X)` (the leak is monotone in both), so we require that to be below `2 th`;
//! otherwise every row is visited every step.

use spikedrive_model::Leak;

use super::layer::Spikes;
use crate::attention::{AttentionShape, AttentionStep};
use crate::simd::Simd;

/// The integer attention with its per-frame state.
#[derive(Clone, Debug)]
pub(crate) struct IntAttention {
    simd: Simd,
    shape: AttentionShape,
    leak: Leak,
    shift: u32,
    threshold: i32,
    defer: bool,
    /// K of this step by feature column: [D][keys].
    k_columns: Vec<i8>,
    k_count: Vec<u32>,
    /// V of this step, dense [keys][D].
    v_dense: Vec<u8>,
    /// Score membranes [(i, h)][keys].
    membrane: Vec<i32>,
    /// Per row: 1 + the step of its last visit, 0 at rest.
    row_step: Vec<u8>,
    scores: Vec<i32>,
    /// Which neurons of the current row fired.
    fired: Vec<u8>,
}

impl IntAttention {
    pub(crate) fn new(
        simd: Simd,
        shape: AttentionShape,
        leak: Leak,
        shift: u32,
        threshold: i32,
    ) -> IntAttention {
        let (d, nk, rows) = (shape.width(), shape.keys, shape.queries * shape.heads);
        let largest = (shape.head_dim as i32) << shift;
        let defer = i64::from(leak.apply(threshold - 1, largest)) < 2 * i64::from(threshold);
        IntAttention {
            simd,
            shape,
            leak,
            shift,
            threshold,
            defer,
            k_columns: vec![0; d * nk],
            k_count: vec![0; d],
            v_dense: vec![0; nk * d],
            membrane: vec![0; rows * nk],
            row_step: vec![0; rows],
            scores: vec![0; nk],
            fired: vec![0; nk],
        }
    }

    pub(crate) fn begin_frame(&mut self) {
        self.row_step.fill(0);
    }

    simd_copies! {
        /// Step `t` (< 255): Q/K/V spikes (index token * D + feature) in; O's counts (queries x
        /// D, zero on entry: the O neurons clear their sums after each step) out; score spikes into `trace` (index (i * heads + h) * keys + j), if
        /// given.
        pub(crate) fn step(
            &mut self,
            t: usize,
            spikes: (&Spikes, &Spikes, &Spikes),
            o_counts: &mut [i32],
            trace: Option<&mut Spikes>,
        ) -> AttentionStep = step_avx2 => step_pass, by self.simd
    }

    #[inline(always)]
    fn step_pass(
        &mut self,
        t: usize,
        (q, k, v): (&Spikes, &Spikes, &Spikes),
        o_counts: &mut [i32],
        mut trace: Option<&mut Spikes>,
    ) -> AttentionStep {
        let (d, dh, nk, heads) = (
            self.shape.width(),
            self.shape.head_dim,
            self.shape.keys,
            self.shape.heads,
        );
        for (index, value) in k.iter() {
            let (j, c) = (index as usize / d, index as usize % d);
            self.k_columns[c * nk + j] = value;
            self.k_count[c] += 1;
        }
        for &index in &v.index {
            self.v_dense[index as usize] = 1;
        }
        let mut out = AttentionStep::default();
        let mut cursor = 0;
        for row in 0..self.shape.queries * heads {
            let start = cursor;
            while cursor < q.len() && q.index[cursor] as usize / dh == row {
                cursor += 1;
            }
            if cursor == start && self.defer {
                continue;
            }
            let events = start..cursor;
            out.query_events += events.len() as u64;
            out.score_ops += q.index[events.clone()]
                .iter()
                .map(|&i| u64::from(self.k_count[i as usize % d]))
                .sum::<u64>();
            let deferred = match self.row_step[row] {
                0 => None,
                last => Some(t - usize::from(last)),
            };
            self.row_step[row] = (t + 1) as u8;
            out.score_updates += ((deferred.unwrap_or(0) + 1) * nk) as u64;
            self.scores.fill(0);
            for e in events {
                let (c, s) = (q.index[e] as usize % d, i32::from(q.value[e]));
                for (score, &kv) in self.scores.iter_mut().zip(&self.k_columns[c * nk..][..nk]) {
                    *score += s * i32::from(kv);
                }
            }
            let membrane = &mut self.membrane[row * nk..][..nk];
            match deferred {
                None => membrane.fill(0),
                Some(steps) => {
                    for v in membrane.iter_mut() {
                        (0..steps).for_each(|_| *v = self.leak.apply(*v, 0));
                    }
                }
            }
            // A branch-free pass over the row (vectorised), then the rare spikes.
            let (leak, shift, threshold) = (self.leak, self.shift, self.threshold);
            for ((v, &score), f) in membrane.iter_mut().zip(&self.scores).zip(&mut self.fired) {
                let x = leak.apply(*v, score << shift);
                let fire = x >= threshold;
                *v = x - i32::from(fire) * threshold;
                *f = u8::from(fire);
            }
            let (i, h) = (row / heads, row % heads);
            let o_row = &mut o_counts[i * d + h * dh..][..dh];
            for j in (0..nk).filter(|&j| self.fired[j] != 0) {
                out.score_spikes += 1;
                let values = &self.v_dense[j * d + h * dh..][..dh];
                for (o, &val) in o_row.iter_mut().zip(values) {
                    *o += i32::from(val);
                    out.value_ops += u64::from(val);
                }
                if let Some(trace) = trace.as_deref_mut() {
                    trace.push((row * nk + j) as u32, 1);
                }
            }
        }
        for &index in &k.index {
            let (j, c) = (index as usize / d, index as usize % d);
            self.k_columns[c * nk + j] = 0;
        }
        for &index in &v.index {
            self.v_dense[index as usize] = 0;
        }
        self.k_count.fill(0);
        out
    }
}
