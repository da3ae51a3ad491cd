//! Ternary spiking cross-attention in integers: the scores and coincidence counts are integers
//! already, so only their neurons change: a score `s` enters its neuron as `s << membrane_shift`
//! against the threshold `score_threshold` (= 2^shift theta / s_att), and O's count `n` as
//! `n << membrane_shift` against `value_threshold` (= 2^shift theta). Rows, counting and the
//! deferral of leaks follow the f32 kernel (`crate::attention`): one score neuron per
//! (query i, head h, key j), rows (i, h); a step visits the rows whose query spikes in head h;
//! a skipped row's zero-input leaks are applied when it is next visited. A visited row runs the
//! sparse kernel (only the keys whose score can be nonzero, each neuron catching up its own
//! leaks) or the dense one (every key), chosen per frame from the last frame's coincidences per
//! visited row as the f32 kernel chooses; the sparse one only where deferral is exact.
//!
//! Deferral is exact when no score neuron can be at or above its threshold after a step: a
//! membrane below the threshold `th` that takes the largest input `X = dh << shift` reaches at
//! most `leak(th - 1, X)` (the leak is monotone in both), so we require that to be below `2 th`;
//! otherwise every row is visited every step.
//!
//! The score membranes and a dense row's scores are i16 where that is exact (sixteen lanes to a
//! vector, half the bytes of the membranes, which outgrow the second-level cache at the paper's
//! sizes), i32 otherwise ([`Lanes`]).

use spikedrive_model::Leak;

use super::lane::Lane;
use super::layer::Spikes;
use crate::attention::{AttentionShape, AttentionStep, DENSE_ROW_COINCIDENCES};
use crate::error::EngineError;
use crate::events::IndexSplit;
use crate::simd::Simd;

/// The integer attention with its per-frame state.
#[derive(Clone, Debug)]
pub(crate) struct IntAttention {
    simd: Simd,
    shape: AttentionShape,
    /// K event index -> (key, feature).
    split: IndexSplit,
    leak: Leak,
    shift: u32,
    threshold: i32,
    defer: bool,
    /// This frame's kernel for visited rows (dense, or sparse where deferral is exact), and the
    /// visited rows and coincidences so far, which choose the next frame's as in the f32 kernel.
    dense_rows: bool,
    visited: u64,
    coincidences: u64,
    /// K of this step by feature column: [D][keys].
    k_columns: Vec<i8>,
    k_count: Vec<u32>,
    /// V of this step, dense [keys][D].
    v_dense: Vec<u8>,
    /// Score membranes [(i, h)][keys] and a dense row's scores.
    lanes: Lanes,
    /// Per row: 1 + the step of its last visit, 0 at rest.
    row_step: Vec<u8>,
    /// Which neurons of the current row fired, read by the trace: a dense row writes every
    /// entry, a sparse row its spikes (all zero on entry while tracing: cleared at frame start
    /// and by the trace as it reads them).
    fired: Vec<u8>,
    sparse: SparseRows,
}

/// The score membranes [(i, h)][keys] and one dense row's scores [keys], in i16 when the leak is
/// a shift (`Narrow`'s second field, the shift k of `v + ((x - v) >> k)`) and every value the
/// kernels compute fits i16, else in i32. The bound: with inputs `|x| <= X = head_dim << shift`
/// and a membrane starting at 0, a leak lands between membrane and input and a reset (only at
/// or above the threshold > 0) moves toward 0, so `|v| <= X` and `|x - v| <= 2 X`; i16 when
/// `2 (X + threshold)` fits.
#[derive(Clone, Debug)]
enum Lanes {
    Narrow(RowLanes<i16>, u32),
    Wide(RowLanes<i32>),
}

#[derive(Clone, Debug)]
struct RowLanes<T> {
    membrane: Vec<T>,
    scores: Vec<T>,
}

impl<T: Lane> RowLanes<T> {
    fn new(rows: usize, keys: usize) -> RowLanes<T> {
        RowLanes {
            membrane: vec![T::default(); rows * keys],
            scores: vec![T::default(); keys],
        }
    }

    /// The dense kernel's arithmetic on `row`: scores every key from the row's Q events
    /// (`index - base` is the feature of K's column in `k_columns`, [D][keys]), catches up the
    /// row's `deferred` zero-input leaks (`None`: the row is at rest), then advances every
    /// neuron one step (leak `leak(v, x)`, input `score << shift`, threshold) in one
    /// branch-free pass (vectorised) that writes `fired`; returns the number of spikes.
    #[inline(always)]
    fn dense_row(
        &mut self,
        row: usize,
        deferred: Option<usize>,
        (index, base, value): (&[u32], usize, &[i8]),
        k_columns: &[i8],
        (leak, shift, threshold): (impl Fn(T, T) -> T + Copy, u32, T),
        fired: &mut [u8],
    ) -> u32 {
        let nk = fired.len();
        let column = |i: u32| &k_columns[(i as usize - base) * nk..][..nk];
        let scores = &mut self.scores[..nk];
        // The first event's column is written, the others added (no pass to clear the row).
        match index.first() {
            None => scores.fill(T::default()),
            Some(&i) => {
                let s = T::from(value[0]);
                for (score, &kv) in scores.iter_mut().zip(column(i)) {
                    *score = s * T::from(kv);
                }
            }
        }
        for (&i, &s) in index.iter().zip(value).skip(1) {
            let s = T::from(s);
            for (score, &kv) in scores.iter_mut().zip(column(i)) {
                *score = *score + s * T::from(kv);
            }
        }
        let membrane = &mut self.membrane[row * nk..][..nk];
        match deferred {
            None => membrane.fill(T::default()),
            Some(steps) => {
                for _ in 0..steps {
                    for v in membrane.iter_mut() {
                        *v = leak(*v, T::default());
                    }
                }
            }
        }
        let mut spikes = 0u32;
        for ((v, &score), f) in membrane.iter_mut().zip(&*scores).zip(fired) {
            let x = leak(*v, score << shift);
            let fire = x >= threshold;
            *v = if fire { x - threshold } else { x };
            *f = u8::from(fire);
            spikes += u32::from(fire);
        }
        spikes
    }
}

impl Lanes {
    fn new(rows: usize, keys: usize, leak: Leak, largest: i32, threshold: i32) -> Lanes {
        let fits = 2 * (i64::from(largest) + i64::from(threshold)) <= i64::from(i16::MAX);
        match leak {
            Leak::Shift(k) if fits && k < 15 => Lanes::Narrow(RowLanes::new(rows, keys), k),
            _ => Lanes::Wide(RowLanes::new(rows, keys)),
        }
    }

    /// Score neuron `n`'s membrane.
    #[inline(always)]
    fn membrane(&self, n: usize) -> i32 {
        match self {
            Lanes::Narrow(l, _) => l.membrane[n].widen(),
            Lanes::Wide(l) => l.membrane[n],
        }
    }

    /// Sets score neuron `n`'s membrane to `v` (within the bound of [`Lanes`]).
    #[inline(always)]
    fn set_membrane(&mut self, n: usize, v: i32) {
        match self {
            Lanes::Narrow(l, _) => l.membrane[n] = i16::narrow(v),
            Lanes::Wide(l) => l.membrane[n] = v,
        }
    }
}

/// The sparse row kernel's state: it visits only the keys whose score can be nonzero (the union
/// of the K bitmasks of the features the query spikes in) and defers each neuron's leaks until
/// it next gets input, which the same bound makes exact.
#[derive(Clone, Debug)]
struct SparseRows {
    /// u64 words of one bitmask over the keys.
    key_words: usize,
    /// K of this step, dense [keys][D].
    k_dense: Vec<i8>,
    /// Per feature c, the keys with a nonzero K in c: [D][key_words].
    k_mask: Vec<u64>,
    /// Per score neuron: 1 + the step of its last update, 0 at rest (valid from its row's first
    /// visit of the frame on).
    last_update: Vec<u8>,
    /// The current row's candidate keys.
    candidates: Vec<u64>,
}

impl IntAttention {
    pub(crate) fn new(
        simd: Simd,
        shape: AttentionShape,
        leak: Leak,
        shift: u32,
        threshold: i32,
    ) -> Result<IntAttention, EngineError> {
        let (d, nk, rows) = (shape.width(), shape.keys, shape.queries * shape.heads);
        let split = IndexSplit::new(d, nk * d).ok_or_else(|| EngineError::Unsupported {
            reason: format!("{nk} keys of {d} features: too many for u32 indices"),
        })?;
        let largest = (shape.head_dim as i32) << shift;
        let defer = i64::from(leak.apply(threshold - 1, largest)) < 2 * i64::from(threshold);
        let lanes = Lanes::new(rows, nk, leak, largest, threshold);
        Ok(IntAttention {
            simd,
            shape,
            split,
            leak,
            shift,
            threshold,
            defer,
            dense_rows: !defer,
            visited: 0,
            coincidences: 0,
            k_columns: vec![0; d * nk],
            k_count: vec![0; d],
            v_dense: vec![0; nk * d],
            lanes,
            row_step: vec![0; rows],
            fired: vec![0; nk],
            sparse: SparseRows {
                key_words: nk.div_ceil(64),
                k_dense: vec![0; nk * d],
                k_mask: vec![0; d * nk.div_ceil(64)],
                last_update: vec![0; rows * nk],
                candidates: vec![0; nk.div_ceil(64)],
            },
        })
    }

    pub(crate) fn begin_frame(&mut self) {
        self.row_step.fill(0);
        self.fired.fill(0);
        self.dense_rows = !self.defer || self.coincidences > DENSE_ROW_COINCIDENCES * self.visited;
        (self.visited, self.coincidences) = (0, 0);
    }

    simd_copies! {
        /// Step `t` (< 255): Q/K/V spikes (index token * D + feature) in; O's counts (queries x
        /// D, zero on entry: the O neurons clear their sums after each step) out; score spikes
        /// into `trace` (index (i * heads + h) * keys + j), if given.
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
        let words = self.sparse.key_words;
        // K in the layout of this frame's row kernel only.
        for (index, value) in k.iter() {
            let (j, c) = self.split.split(index);
            if self.dense_rows {
                self.k_columns[c * nk + j] = value;
            } else {
                self.sparse.k_dense[index as usize] = value;
                self.sparse.k_mask[c * words + j / 64] |= 1 << (j % 64);
            }
            self.k_count[c] += 1;
        }
        for &index in v.indices() {
            self.v_dense[index as usize] = 1;
        }
        let mut out = AttentionStep::default();
        let mut cursor = 0;
        for row in 0..self.shape.queries * heads {
            // Query events of row (i, h) have indices i * D + h * dh + f, f < dh, in ascending
            // order: those below (row + 1) * dh; feature `index - base`.
            let (start, base) = (cursor, (row / heads) * d);
            while cursor < q.len() && (q.indices()[cursor] as usize) < (row + 1) * dh {
                cursor += 1;
            }
            if cursor == start && self.defer {
                continue;
            }
            let events = (&q.indices()[start..cursor], &q.values()[start..cursor]);
            out.query_events += events.0.len() as u64;
            let coincidences = (events.0.iter())
                .map(|&i| u64::from(self.k_count[i as usize - base]))
                .sum::<u64>();
            out.score_ops += coincidences;
            (self.visited, self.coincidences) =
                (self.visited + 1, self.coincidences + coincidences);
            let deferred = match self.row_step[row] {
                0 => None,
                last => Some(t - usize::from(last)),
            };
            self.row_step[row] = (t + 1) as u8;
            out.score_updates += ((deferred.unwrap_or(0) + 1) * nk) as u64;
            let (i, h) = (row / heads, row % heads);
            let o_row = &mut o_counts[i * d + h * dh..][..dh];
            let (features, values) = events;
            let features = (features, base, values);
            if self.dense_rows {
                self.dense_row(row, deferred, features, o_row, &mut out);
            } else {
                self.sparse_row(row, t, deferred.is_none(), features, o_row, &mut out);
            }
            if let Some(trace) = trace.as_deref_mut() {
                for (j, fired) in self.fired.iter_mut().enumerate() {
                    if *fired != 0 {
                        trace.push((row * nk + j) as u32, 1);
                    }
                    // Cleared for the next sparse row, which only sets its spikes.
                    *fired = 0;
                }
            }
        }
        for &index in k.indices() {
            let (j, c) = self.split.split(index);
            if self.dense_rows {
                self.k_columns[c * nk + j] = 0;
            } else {
                self.sparse.k_dense[index as usize] = 0;
            }
        }
        if !self.dense_rows {
            self.sparse.k_mask.fill(0);
        }
        for &index in v.indices() {
            self.v_dense[index as usize] = 0;
        }
        self.k_count.fill(0);
        out
    }

    /// Every neuron of `row` ([`RowLanes::dense_row`] in this model's lanes), then O's counts
    /// from the keys that fired.
    #[inline(always)]
    fn dense_row(
        &mut self,
        row: usize,
        deferred: Option<usize>,
        features: (&[u32], usize, &[i8]),
        o_row: &mut [i32],
        out: &mut AttentionStep,
    ) {
        let nk = self.shape.keys;
        let (columns, fired) = (&self.k_columns[..], &mut self.fired[..nk]);
        let (shift, threshold) = (self.shift, self.threshold);
        // One copy of the row's pass per lane type and leak form; the shift form in i16 or i32,
        // not `Leak::apply`'s i64 (exact by the bound of `Lanes`).
        let spikes = match (&mut self.lanes, self.leak) {
            (Lanes::Narrow(lanes, k), _) => {
                let k = *k;
                let leak = move |v: i16, x: i16| v + ((x - v) >> k);
                let neuron = (leak, shift, i16::narrow(threshold));
                lanes.dense_row(row, deferred, features, columns, neuron, fired)
            }
            (Lanes::Wide(lanes), Leak::Shift(k)) => {
                let leak = move |v: i32, x: i32| v + ((x - v) >> k);
                let neuron = (leak, shift, threshold);
                lanes.dense_row(row, deferred, features, columns, neuron, fired)
            }
            (Lanes::Wide(lanes), leak) => {
                let leak = move |v, x| leak.apply(v, x);
                let neuron = (leak, shift, threshold);
                lanes.dense_row(row, deferred, features, columns, neuron, fired)
            }
        };
        // Most rows of a step do not fire: their flags are not scanned.
        if spikes > 0 {
            for_each_nonzero(&self.fired[..nk], |j| self.attend(row, j, o_row, out));
        }
    }

    /// The candidate keys of `row` only (see [`SparseRows`]), each catching up its own deferred
    /// leaks; `first`: the row's first visit of the frame (all its neurons at rest).
    #[inline(always)]
    fn sparse_row(
        &mut self,
        row: usize,
        t: usize,
        first: bool,
        (index, base, value): (&[u32], usize, &[i8]),
        o_row: &mut [i32],
        out: &mut AttentionStep,
    ) {
        let (d, nk) = (self.shape.width(), self.shape.keys);
        let words = self.sparse.key_words;
        let last = &mut self.sparse.last_update[row * nk..][..nk];
        if first {
            last.fill(0);
        }
        self.sparse.candidates.fill(0);
        for &i in index {
            let mask = &self.sparse.k_mask[(i as usize - base) * words..][..words];
            for (c, &m) in self.sparse.candidates.iter_mut().zip(mask) {
                *c |= m;
            }
        }
        for w in 0..words {
            let mut bits = self.sparse.candidates[w];
            while bits != 0 {
                let j = w * 64 + bits.trailing_zeros() as usize;
                bits &= bits - 1;
                let k_row = &self.sparse.k_dense[j * d..][..d];
                let score: i32 = (index.iter().zip(value))
                    .map(|(&i, &s)| i32::from(s) * i32::from(k_row[i as usize - base]))
                    .sum();
                let n = row * nk + j;
                let mut v = match self.sparse.last_update[n] {
                    0 => 0,
                    l => {
                        let mut v = self.lanes.membrane(n);
                        (0..t - usize::from(l)).for_each(|_| v = self.leak.apply(v, 0));
                        v
                    }
                };
                self.sparse.last_update[n] = (t + 1) as u8;
                v = self.leak.apply(v, score << self.shift);
                if v >= self.threshold {
                    v -= self.threshold;
                    self.fired[j] = 1;
                    self.attend(row, j, o_row, out);
                }
                self.lanes.set_membrane(n, v);
            }
        }
    }

    /// Adds V's head slice of spiking key `j` of `row` into O's counts `o_row`, counting the
    /// spike and its coincidences.
    #[inline(always)]
    fn attend(&self, row: usize, j: usize, o_row: &mut [i32], out: &mut AttentionStep) {
        let (d, dh, heads) = (self.shape.width(), self.shape.head_dim, self.shape.heads);
        out.score_spikes += 1;
        let values = &self.v_dense[j * d + (row % heads) * dh..][..dh];
        for (o, &val) in o_row.iter_mut().zip(values) {
            *o += i32::from(val);
            out.value_ops += u64::from(val);
        }
    }
}

/// Calls `f` with the position of every nonzero flag, ascending: the flags are read eight at a
/// time as one word (most are zero: a zero word costs one test), the set bytes of a word visited
/// with `trailing_zeros` (a test per flag mispredicts often at a few percent set).
#[inline(always)]
fn for_each_nonzero(flags: &[u8], mut f: impl FnMut(usize)) {
    let (words, tail) = flags.as_chunks::<8>();
    for (k, word) in words.iter().enumerate() {
        let mut bits = u64::from_le_bytes(*word);
        while bits != 0 {
            let b = (bits.trailing_zeros() / 8) as usize;
            bits &= !(0xFF << (8 * b));
            f(8 * k + b);
        }
    }
    let at = words.len() * 8;
    for (i, &flag) in tail.iter().enumerate() {
        if flag != 0 {
            f(at + i);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::draw;

    /// `len` neurons firing with probability `percent` %, ternary (-1 one time in eight) or not.
    fn spikes(seed: u64, len: usize, percent: u64, ternary: bool) -> Spikes {
        let mut s = Spikes::default();
        for i in 0..len {
            if draw(seed, i, 100) < percent {
                let negative = ternary && draw(seed ^ 7, i, 8) == 0;
                s.push(i as u32, if negative { -1 } else { 1 });
            }
        }
        s
    }

    /// Both row kernels on the same busy steps, each in i16 lanes (where the leak is a shift)
    /// and in i32 lanes: the dense kernel (every key, one pass) and the sparse one (candidate
    /// keys, deferred leaks per neuron) give the same O counts, score spikes and counts at every
    /// step, for both leak forms and every compiled copy. The engine's tests reach the dense
    /// kernel only on busy frames; this one forces it.
    #[test]
    fn dense_and_sparse_rows_agree() {
        // 37 keys: not a multiple of the eight flags scanned as one word.
        let shape = AttentionShape {
            heads: 2,
            head_dim: 4,
            queries: 5,
            keys: 37,
        };
        let d = shape.width();
        for simd in Simd::available() {
            // Thresholds low enough to fire, high enough for deferral to be exact.
            for (leak, threshold, seed) in [
                (Leak::Shift(1), 384, 1),
                (Leak::Shift(2), 256, 2),
                (Leak::Multiplier(21_845), 300, 3),
            ] {
                let kinds = [(true, false), (false, false), (true, true), (false, true)];
                let mut kernels = kinds.map(|(dense, wide)| {
                    let mut a = IntAttention::new(simd, shape, leak, 8, threshold).unwrap();
                    assert!(
                        a.defer,
                        "{leak:?}: deferral must be exact for the sparse rows"
                    );
                    let narrow = matches!(a.lanes, Lanes::Narrow(..));
                    assert_eq!(narrow, matches!(leak, Leak::Shift(_)), "{leak:?}: lanes");
                    if wide {
                        a.lanes =
                            Lanes::Wide(RowLanes::new(shape.queries * shape.heads, shape.keys));
                    }
                    a.begin_frame();
                    a.dense_rows = dense;
                    a
                });
                let mut fired = 0;
                for t in 0..6 {
                    let step_seed = seed * 100 + t as u64;
                    // Rows of some steps stay silent (their leaks are deferred).
                    let q = spikes(step_seed, shape.queries * d, 15 + 50 * (t as u64 % 2), true);
                    let k = spikes(step_seed ^ 11, shape.keys * d, 60, true);
                    let v = spikes(step_seed ^ 13, shape.keys * d, 50, false);
                    let results = kernels.each_mut().map(|a| {
                        let mut o = vec![0; shape.queries * d];
                        let mut trace = Spikes::default();
                        let step = a.step(t, (&q, &k, &v), &mut o, Some(&mut trace));
                        (step, o, trace.indices().to_vec())
                    });
                    for (kind, result) in kinds.iter().zip(&results).skip(1) {
                        let what = format!("{simd:?} {leak:?} step {t}, (dense, wide) {kind:?}");
                        assert_eq!(results[0].0, result.0, "{what}: counts");
                        assert_eq!(results[0].1, result.1, "{what}: O counts");
                        assert_eq!(results[0].2, result.2, "{what}: score spikes");
                    }
                    fired += results[0].0.score_spikes;
                }
                assert!(fired > 20, "{leak:?}: {fired} score spikes test too little");
            }
        }
    }
}
