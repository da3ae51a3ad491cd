//! The integer kernels of a quantized network's token layers: integer spike lists, integer LIF
//! populations with per-channel thresholds, and the event-driven token-wise linear layer on I8
//! weights (`runtime/model/FORMAT.md`, "Quantized models"; the convolutions are in `raster`).
//!
//! A layer's current for neuron n of channel c at one step is
//! `(sum of w_int * value over this step's input events) << membrane_shift + rest[n]`
//! (+ the residual term of `ffn.2`), in i32: the loader bounds every layer's worst case by 2^30,
//! so no sum overflows, whatever the order. Then `v <- leak(v, x)`; `v >= threshold[c]` emits +1
//! and subtracts the threshold; a ternary neuron with `v <= threshold_neg[c]` emits -1 and
//! subtracts that.
//!
//! The synaptic sums are accumulated in i16 (sixteen lanes per 256-bit add instead of eight) and
//! widened into i32 where a layer's bound requires ([`Sums`], [`IntLinear`]): integer addition
//! is associative while nothing overflows, so the sums, hence the spikes, are exactly the i32
//! ones.

mod fused;

use super::raster::Word;
use crate::error::EngineError;
use crate::events::IndexSplit;
use crate::pack::{PACK_SLACK, pack_words};
use crate::pages::{PREFETCH_AHEAD, Rows};
use crate::simd::Simd;
use spikedrive_model::Leak;

/// The nonzero outputs of a layer in one step: ascending indices with small integer values
/// (spikes +1 / -1, residual counts 1 or 2). The events are the first `len` entries of `index`
/// and `value`, which only grow: a layer's list, once as long as the layer, is written in place
/// frame after frame without length updates per event.
#[derive(Clone, Debug, Default)]
pub(crate) struct Spikes {
    index: Vec<u32>,
    value: Vec<i8>,
    len: usize,
}

impl Spikes {
    /// An empty list holding up to `capacity` events without allocating.
    pub(crate) fn with_capacity(capacity: usize) -> Spikes {
        Spikes {
            index: vec![0; capacity],
            value: vec![0; capacity],
            len: 0,
        }
    }

    pub(crate) fn clear(&mut self) {
        self.len = 0;
    }

    /// Room for `more` events after the current ones.
    fn reserve(&mut self, more: usize) {
        let need = self.len + more;
        if self.index.len() < need {
            self.index.resize(need, 0);
            self.value.resize(need, 0);
        }
    }

    /// The spikes (value 1) of step `t` of a layer's `rasters` (bit t of one raster per neuron),
    /// packed eight neurons at a time in the copy `simd` selects.
    pub(crate) fn set_step<W: Word>(&mut self, simd: Simd, rasters: &[W], t: usize) {
        self.clear();
        self.reserve(rasters.len() + PACK_SLACK);
        let word = |r: &[W; 8]| W::step_bytes(r, t);
        let lists = (&mut self.index[..], &mut self.value[..]);
        (self.len, _) = pack_words(simd, rasters, 0, word, lists, 0);
    }

    /// Appends one event per nonzero entry of `flags` (values -1, 0, +1), with index
    /// `first + position`, in the copy `simd` selects; `first` lies above every index held.
    pub(crate) fn push_flags(&mut self, simd: Simd, flags: &[i8], first: usize) {
        self.reserve(flags.len() + PACK_SLACK);
        let word = |w: &[i8; 8]| u64::from_le_bytes(w.map(|f| f as u8));
        let lists = (&mut self.index[..], &mut self.value[..]);
        (self.len, _) = pack_words(simd, flags, first as u32, word, lists, self.len);
    }

    pub(crate) fn push(&mut self, index: u32, value: i8) {
        self.reserve(1);
        (self.index[self.len], self.value[self.len]) = (index, value);
        self.len += 1;
    }

    pub(crate) fn len(&self) -> usize {
        self.len
    }

    /// The events' indices, ascending.
    pub(crate) fn indices(&self) -> &[u32] {
        &self.index[..self.len]
    }

    /// The events' values.
    pub(crate) fn values(&self) -> &[i8] {
        &self.value[..self.len]
    }

    pub(crate) fn iter(&self) -> impl Iterator<Item = (u32, i8)> + '_ {
        self.indices()
            .iter()
            .copied()
            .zip(self.values().iter().copied())
    }

    /// The events as (index, value as f32) pairs, for the trace.
    pub(crate) fn pairs(&self) -> impl Iterator<Item = (u32, f32)> + '_ {
        self.iter().map(|(i, v)| (i, f32::from(v)))
    }
}

/// R = Z + E2 as spike counts: merges two ascending lists of binary spikes, summing equal indices.
pub(crate) fn merge_counts(a: &Spikes, b: &Spikes, out: &mut Spikes) {
    out.clear();
    let ((ai, av), (bi, bv)) = ((a.indices(), a.values()), (b.indices(), b.values()));
    let (mut i, mut j) = (0, 0);
    while i < ai.len() || j < bi.len() {
        match (ai.get(i), bi.get(j)) {
            (Some(x), Some(y)) if x == y => {
                out.push(*x, av[i] + bv[j]);
                (i, j) = (i + 1, j + 1);
            }
            (Some(x), Some(y)) if x < y => {
                out.push(*x, av[i]);
                i += 1;
            }
            (Some(x), None) => {
                out.push(*x, av[i]);
                i += 1;
            }
            (_, Some(y)) => {
                out.push(*y, bv[j]);
                j += 1;
            }
            (None, None) => unreachable!("the loop runs while one list has events"),
        }
    }
}

/// The synaptic sums of one step per neuron, weight units: the sum of neuron i is
/// `wide[i] + partial[i]`. Kernels add into `partial` (i16) and, in layers whose bound needs it,
/// move it into `wide` before it could overflow ([`Sums::flush`]); the attention writes its counts
/// into `wide`. Layers that never do have no `wide` (empty).
#[derive(Clone, Debug)]
pub(crate) struct Sums {
    pub(crate) partial: Vec<i16>,
    pub(crate) wide: Vec<i32>,
}

impl Sums {
    /// Sums of `n` neurons, with i32 ones if `wide`.
    pub(crate) fn new(n: usize, wide: bool) -> Sums {
        Sums {
            partial: vec![0; n],
            wide: vec![0; if wide { n } else { 0 }],
        }
    }

    /// Adds the partial sums into the wide ones and clears them.
    #[inline(always)]
    fn flush(&mut self) {
        debug_assert_eq!(
            self.wide.len(),
            self.partial.len(),
            "no wide sums to flush into"
        );
        for (w, p) in self.wide.iter_mut().zip(&mut self.partial) {
            *w += i32::from(*p);
            *p = 0;
        }
    }

    /// The sum of neuron `i`, which is cleared.
    #[inline(always)]
    pub(crate) fn take(&mut self, i: usize) -> i32 {
        let wide = self.wide.get_mut(i).map_or(0, std::mem::take);
        wide + i32::from(std::mem::take(&mut self.partial[i]))
    }
}

/// Neurons per pass of an update, at least (whole tokens): long enough for the vector loop, short
/// enough for its flags and per-channel values to stay in the first-level cache.
const GROUP: usize = 512;

/// The resting current of one layer of [`IntNeurons`], membrane units.
#[derive(Clone, Debug)]
pub(crate) enum Rest {
    /// The bias per channel, the same at every token.
    Channel(Vec<i32>),
    /// Per neuron: bias plus positional term, or a bias to which a residual is added.
    Neuron(Vec<i32>),
}

/// One layer of integer LIF neurons, token-major (neuron `token * channels + c` is of channel
/// c): thresholds per channel, the resting current, membranes, the synaptic sums of the step and
/// its spikes.
#[derive(Clone, Debug)]
pub(crate) struct IntNeurons {
    simd: Simd,
    leak: Leak,
    shift: u32,
    /// Neurons per pass of the update: whole tokens; the per-channel values below (and a
    /// [`Rest::Channel`]) are tiled to this length.
    group: usize,
    threshold: Vec<i32>,
    /// Negative thresholds, ternary neurons only.
    threshold_neg: Option<Vec<i32>>,
    rest: Rest,
    pub(crate) membrane: Vec<i32>,
    /// This step's sum of weights of the input events, weight units.
    pub(crate) sums: Sums,
    /// One token's outputs per channel.
    flags: Vec<i8>,
    pub(crate) out: Spikes,
}

impl IntNeurons {
    /// `neurons` neurons of `channels` channels (a multiple) at rest `rest` (of `channels` or
    /// `neurons` values), with per-channel thresholds `threshold` and `threshold_neg` (a
    /// length dividing `channels`: repeated), wide sums if `wide`.
    pub(crate) fn new(
        simd: Simd,
        (leak, shift): (Leak, u32),
        (neurons, channels): (usize, usize),
        rest: Rest,
        (threshold, threshold_neg): (&[i32], Option<&[i32]>),
        wide: bool,
    ) -> IntNeurons {
        assert!(
            channels > 0 && neurons.is_multiple_of(channels),
            "{neurons} neurons are not tokens of {channels} channels"
        );
        let rest_len = match &rest {
            Rest::Channel(r) => (r.len(), channels),
            Rest::Neuron(r) => (r.len(), neurons),
        };
        assert_eq!(
            rest_len.0, rest_len.1,
            "resting currents do not fit the layer"
        );
        // Whole tokens of at least GROUP neurons (or all of them) per pass.
        let group = (GROUP.div_ceil(channels) * channels).min(neurons.max(channels));
        let tiled = |t: &[i32]| {
            (0..group)
                .map(|i| t[i % channels % t.len()])
                .collect::<Vec<_>>()
        };
        let rest = match rest {
            Rest::Channel(r) => Rest::Channel(tiled(&r)),
            rest => rest,
        };
        IntNeurons {
            simd,
            leak,
            shift,
            group,
            threshold: tiled(threshold),
            threshold_neg: threshold_neg.map(tiled),
            rest,
            membrane: vec![0; neurons],
            sums: Sums::new(neurons, wide),
            flags: vec![0; group],
            out: Spikes::with_capacity(neurons),
        }
    }

    pub(crate) fn len(&self) -> usize {
        self.membrane.len()
    }

    /// Membranes to rest (frame start).
    pub(crate) fn reset(&mut self) {
        self.membrane.fill(0);
    }

    /// One step on [`IntNeurons::sums`] plus `extra` (the residual's membrane-unit term per
    /// neuron, added after the synaptic sum; only with [`Rest::Neuron`]); writes the spikes into
    /// [`IntNeurons::out`], clears the sums for the next step and returns the spike count.
    pub(crate) fn fire(&mut self, extra: Option<(&Spikes, &[i32])>) -> u64 {
        self.add_residual(extra, 1);
        self.update();
        self.add_residual(extra, -1);
        self.out.len() as u64
    }

    /// Adds `sign` times the residual term of `extra` to the resting currents.
    fn add_residual(&mut self, extra: Option<(&Spikes, &[i32])>, sign: i32) {
        let Some((residual, unit)) = extra else {
            return;
        };
        let Rest::Neuron(rest) = &mut self.rest else {
            panic!("a residual needs resting currents per neuron");
        };
        let channels = unit.len();
        for (i, v) in residual.iter() {
            let i = i as usize;
            // Fits: the loader bounds |bias| + |w| terms + 2 |residual unit| below 2^30.
            rest[i] += sign * i32::from(v) * unit[i % channels];
        }
    }

    simd_copies! {
        /// The membrane update of every neuron, token by token, with its spikes into
        /// [`IntNeurons::out`], clearing the sums.
        fn update(&mut self) = update_avx2 => update_pass, by self.simd
    }

    /// The loop of [`IntNeurons::update`]: per token a branch-free pass over its channels (the
    /// compiler vectorises it) into `flags`, then their nonzero ones. Currents and membranes stay
    /// below 2^30 in magnitude (the loader's bound; a leak lands between membrane and current, a
    /// reset moves toward 0), so `x - v` fits i32 and the shift form equals [`Leak::apply`].
    #[inline(always)]
    fn update_pass(&mut self) {
        let (n, group) = (self.membrane.len(), self.group);
        self.out.clear();
        let leak = self.leak;
        for first in (0..n).step_by(group) {
            let len = group.min(n - first);
            let range = first..first + len;
            let rest = match &self.rest {
                Rest::Channel(r) => &r[..len],
                Rest::Neuron(r) => &r[range.clone()],
            };
            let neurons = TokenNeurons {
                partial: &mut self.sums.partial[range.clone()],
                rest,
                membrane: &mut self.membrane[range.clone()],
                up: &self.threshold[..len],
                flags: &mut self.flags[..len],
                shift: self.shift,
            };
            let (down, wide) = (
                self.threshold_neg.as_deref(),
                self.sums.wide.get_mut(range.clone()),
            );
            // One copy of the loop per leak form, neuron kind and sum width; with AVX2 the shift
            // form packs its spikes as it goes (`fused`).
            match (leak, self.simd) {
                #[cfg(target_arch = "x86_64")]
                // SAFETY: `Simd::Avx2` is only made on a CPU with AVX2, BMI1 and POPCNT.
                (Leak::Shift(k), Simd::Avx2) => unsafe {
                    neurons.fused_shift_avx2(k, (down, wide), &mut self.out, first);
                    continue;
                },
                (Leak::Shift(k), _) => {
                    neurons.with_down(move |v, x| v + ((x - v) >> k), down, wide)
                }
                (leak, _) => neurons.with_down(move |v, x| leak.apply(v, x), down, wide),
            }
            self.out.push_flags(self.simd, &self.flags[..len], first);
        }
    }
}

/// One token's neurons in [`IntNeurons::update_pass`].
struct TokenNeurons<'a> {
    partial: &'a mut [i16],
    rest: &'a [i32],
    membrane: &'a mut [i32],
    up: &'a [i32],
    flags: &'a mut [i8],
    shift: u32,
}

impl TokenNeurons<'_> {
    /// [`TokenNeurons::pass`] for binary neurons (no `down` thresholds) or ternary ones.
    #[inline(always)]
    fn with_down(
        self,
        leak: impl Fn(i32, i32) -> i32,
        down: Option<&[i32]>,
        wide: Option<&mut [i32]>,
    ) {
        // A copy per neuron kind: binary neurons skip the negative threshold's compare, select
        // and flag.
        match down {
            None => self.with_wide::<false>(leak, |_| i32::MIN, wide),
            Some(down) => self.with_wide::<true>(leak, |i| down[i], wide),
        }
    }

    /// The pass's sums, rests, membranes, thresholds and flags, each of the pass's length.
    #[allow(clippy::type_complexity)]
    #[inline(always)]
    fn slices(&mut self) -> (&mut [i16], &[i32], &mut [i32], &[i32], &mut [i8]) {
        let n = self.flags.len();
        (
            &mut self.partial[..n],
            &self.rest[..n],
            &mut self.membrane[..n],
            &self.up[..n],
            &mut *self.flags,
        )
    }

    /// [`TokenNeurons::pass`] with or without wide sums.
    #[inline(always)]
    fn with_wide<const TERNARY: bool>(
        self,
        leak: impl Fn(i32, i32) -> i32,
        down: impl Fn(usize) -> i32,
        wide: Option<&mut [i32]>,
    ) {
        match wide {
            None => self.pass::<TERNARY>(leak, down, |_| 0),
            Some(wide) => self.pass::<TERNARY>(leak, down, |i| std::mem::take(&mut wide[i])),
        }
    }

    /// The branch-free update with the leak `leak(v, x)`, negative threshold `down(i)` (read
    /// only when `TERNARY`) and `wide(i)`, which takes neuron i's wide sum.
    #[inline(always)]
    fn pass<const TERNARY: bool>(
        mut self,
        leak: impl Fn(i32, i32) -> i32,
        down: impl Fn(usize) -> i32,
        mut wide: impl FnMut(usize) -> i32,
    ) {
        let shift = self.shift;
        let (partial, rest, membrane, up, flags) = self.slices();
        for i in 0..flags.len() {
            let sum = wide(i) + i32::from(std::mem::take(&mut partial[i]));
            let v = leak(membrane[i], (sum << shift) + rest[i]);
            let (up, down) = (up[i], down(i));
            let (fire, fire_down) = (v >= up, TERNARY && v < up && v <= down);
            let reset = if fire {
                up
            } else if fire_down {
                down
            } else {
                0
            };
            membrane[i] = v - reset;
            flags[i] = i8::from(fire) - i8::from(fire_down);
        }
    }
}

/// Adds the I8 row `w` times `value` into `sum` (sign-extended sixteen at a time with AVX2).
#[inline(always)]
fn add_row(sum: &mut [i16], w: &[i8], value: i8) {
    if value == 1 {
        for (s, &w) in sum.iter_mut().zip(w) {
            *s += i16::from(w);
        }
    } else {
        let value = i16::from(value);
        for (s, &w) in sum.iter_mut().zip(w) {
            *s += i16::from(w) * value;
        }
    }
}

/// A token-wise linear layer on I8 weights (kept as I8: the head's rows are read from memory at
/// every event, and twice the bytes cost more than the sign extensions), transposed to
/// [in][out] so that an event adds one contiguous row: input event `token * in + c` adds row c
/// into outputs `token * out ..`.
///
/// Its events add into i16 partial sums. Each output receives at most one event per input
/// feature of its token, of magnitude at most `max_value`, so when `max_value * sum_c |w[o][c]|`
/// fits i16 for every output o (computed at load) no partial sum can overflow; otherwise every
/// `flush_every` events (each adding at most `max_value * max |w|` to a sum) the partial sums
/// are moved into the i32 ones.
#[derive(Clone, Debug)]
pub(crate) struct IntLinear {
    simd: Simd,
    inputs: usize,
    outputs: usize,
    split: IndexSplit,
    weights: Rows<i8>,
    max_value: u8,
    flush_every: Option<usize>,
}

impl IntLinear {
    /// From a PyTorch-layout weight [out, in], for `tokens` tokens whose input values lie in
    /// ±`max_value` (spikes 1, residual counts 2).
    pub(crate) fn new(
        simd: Simd,
        weight: &[i8],
        outputs: usize,
        tokens: usize,
        max_value: i8,
    ) -> Result<IntLinear, EngineError> {
        let inputs = weight.len() / outputs;
        let mut weights = vec![0; weight.len()];
        for o in 0..outputs {
            for c in 0..inputs {
                weights[c * outputs + o] = weight[o * inputs + c];
            }
        }
        let split =
            IndexSplit::new(inputs, tokens * inputs).ok_or_else(|| EngineError::Unsupported {
                reason: format!("{tokens} tokens of {inputs} features: too many for u32 indices"),
            })?;
        let value = i64::from(max_value.unsigned_abs());
        let row_bound = |o: usize| {
            let row = &weight[o * inputs..(o + 1) * inputs];
            value * row.iter().map(|&w| i64::from(w).abs()).sum::<i64>()
        };
        let limit = i64::from(i16::MAX);
        let flush_every = ((0..outputs).map(row_bound).max().unwrap_or(0) > limit).then(|| {
            let largest = weight
                .iter()
                .map(|&w| i64::from(w).abs())
                .max()
                .unwrap_or(1);
            (limit / (value * largest).max(1)) as usize
        });
        Ok(IntLinear {
            simd,
            inputs,
            outputs,
            split,
            weights: Rows::new(weights),
            max_value: max_value.unsigned_abs(),
            flush_every,
        })
    }

    pub(crate) fn outputs(&self) -> usize {
        self.outputs
    }

    pub(crate) fn inputs(&self) -> usize {
        self.inputs
    }

    /// Whether the partial sums are flushed within a step (the bound does not fit i16): its
    /// sums need wide ones.
    pub(crate) fn flushes(&self) -> bool {
        self.flush_every.is_some()
    }

    simd_copies! {
        /// Adds the rows of `events` into `sums`; returns the synaptic ops (out_features per
        /// event).
        pub(crate) fn scatter(&self, events: &Spikes, sums: &mut Sums) -> u64
            = scatter_avx2 => scatter_pass, by self.simd
    }

    #[inline(always)]
    fn scatter_pass(&self, events: &Spikes, sums: &mut Sums) -> u64 {
        let every = self.flush_every.unwrap_or(usize::MAX);
        let batches = events
            .indices()
            .chunks(every)
            .zip(events.values().chunks(every));
        for (index, value) in batches {
            debug_assert!(
                value.iter().all(|v| v.unsigned_abs() <= self.max_value),
                "input beyond the bound"
            );
            self.add_batch(index, value, &mut sums.partial);
            if self.flush_every.is_some() {
                sums.flush();
            }
        }
        (events.len() * self.outputs) as u64
    }

    /// Adds the rows of the events (`index`, `value`) into the partial sums. With AVX2 and rows
    /// of 16 to 128 outputs in whole 16-lane blocks (the presets' token layers but the head), a
    /// token's events (consecutive, as indices ascend) add into sums held in registers, loaded
    /// and stored once per token: event after event through memory, each add waited for the
    /// store of the one before to the same sums.
    #[inline(always)]
    fn add_batch(&self, index: &[u32], value: &[i8], partial: &mut [i16]) {
        let m = self.outputs;
        #[cfg(target_arch = "x86_64")]
        if self.simd == Simd::Avx2 && matches!(m, 16 | 32 | 64 | 128) {
            // SAFETY: `Simd::Avx2` is only made on a CPU with AVX2; each kernel is the one of
            // the layer's width.
            unsafe {
                match m {
                    16 => self.add_tokens_avx2::<1>(index, value, partial),
                    32 => self.add_tokens_avx2::<2>(index, value, partial),
                    64 => self.add_tokens_avx2::<4>(index, value, partial),
                    _ => self.add_tokens_avx2::<8>(index, value, partial),
                }
            }
            return;
        }
        for (e, (&i, &value)) in index.iter().zip(value).enumerate() {
            if let Some(&ahead) = index.get(e + PREFETCH_AHEAD) {
                let (_, c) = self.split.split(ahead);
                self.weights.prefetch(c * m, m);
            }
            let (token, c) = self.split.split(i);
            add_row(
                &mut partial[token * m..][..m],
                &self.weights[c * m..][..m],
                value,
            );
        }
    }

    /// [`IntLinear::add_batch`] for rows of `16 * K` outputs: per token, its `K` blocks of sums
    /// in registers while its events' rows (sign-extended, times the value) are added.
    ///
    /// # Safety
    /// The CPU has AVX2, and `16 * K` is the layer's output width.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn add_tokens_avx2<const K: usize>(
        &self,
        index: &[u32],
        value: &[i8],
        partial: &mut [i16],
    ) {
        use std::arch::x86_64::{
            __m256i, _mm_loadu_si128, _mm256_add_epi16, _mm256_cvtepi8_epi16, _mm256_loadu_si256,
            _mm256_mullo_epi16, _mm256_set1_epi16, _mm256_storeu_si256,
        };
        let (m, inputs) = (16 * K, self.inputs);
        debug_assert_eq!(m, self.outputs, "rows of another width");
        let mut e = 0;
        while e < index.len() {
            let (token, _) = self.split.split(index[e]);
            let end = ((token + 1) * inputs) as u32;
            let sum = &mut partial[token * m..][..m];
            // SAFETY: every access is to a block of 16 inside `sum` or inside a weight row of
            // m = 16 K bytes (unaligned loads and stores).
            unsafe {
                let mut acc: [__m256i; K] =
                    std::array::from_fn(|k| _mm256_loadu_si256(sum[16 * k..].as_ptr().cast()));
                while let Some(&i) = index.get(e).filter(|&&i| i < end) {
                    let c = i as usize - token * inputs;
                    let row = &self.weights[c * m..][..m];
                    let v = _mm256_set1_epi16(i16::from(value[e]));
                    for (k, acc) in acc.iter_mut().enumerate() {
                        let w =
                            _mm256_cvtepi8_epi16(_mm_loadu_si128(row[16 * k..].as_ptr().cast()));
                        *acc = _mm256_add_epi16(*acc, _mm256_mullo_epi16(w, v));
                    }
                    e += 1;
                }
                for (k, acc) in acc.iter().enumerate() {
                    _mm256_storeu_si256(sum[16 * k..].as_mut_ptr().cast(), *acc);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spikes(pairs: &[(u32, i8)]) -> Spikes {
        let mut s = Spikes::with_capacity(pairs.len());
        for &(i, v) in pairs {
            s.push(i, v);
        }
        s
    }

    /// The sums of `events` on weight [out, in] (tokens of `inputs` features), in i64.
    fn dense_sums(weight: &[i8], outputs: usize, events: &Spikes) -> Vec<i64> {
        let inputs = weight.len() / outputs;
        let tokens = events
            .index
            .iter()
            .max()
            .map_or(1, |&i| i as usize / inputs + 1);
        let mut sums = vec![0i64; tokens * outputs];
        for (index, value) in events.iter() {
            let (token, c) = (index as usize / inputs, index as usize % inputs);
            for o in 0..outputs {
                let w = i64::from(weight[o * inputs + c]);
                sums[token * outputs + o] += w * i64::from(value);
            }
        }
        sums
    }

    #[test]
    fn linear_sums_equal_wide_sums_with_and_without_flushes() {
        // (inputs, outputs, tokens, max value, weight of output 0, flushes): a small fan-in that
        // fits i16; a large one whose output 0 reaches 600 * 127 (flushed every 258 events); the
        // residual counts of 2 that halve that.
        // Widths 16, 32, 64 and 128 run the AVX2 kernel of sums in registers per token (with
        // flushes between batches that split a token's events: 600 inputs at 64 and 128).
        for (inputs, outputs, tokens, max_value, heavy, flushes) in [
            (32, 24, 3, 1, 127, false),
            (600, 20, 1, 1, 127, true),
            (200, 40, 2, 2, 127, true),
            (128, 16, 2, 2, 100, false),
            (32, 32, 5, 2, 127, false),
            (600, 64, 2, 1, 127, true),
            (600, 128, 3, 1, 127, true),
        ] {
            let weight: Vec<i8> = (0..inputs * outputs)
                .map(|i| match i < inputs {
                    true => heavy,
                    false => ((i * 37 + 11) % 255) as i8,
                })
                .map(|w| if w == i8::MIN { 0 } else { w })
                .map(|w| {
                    if w.unsigned_abs() > heavy.unsigned_abs() {
                        w / 2
                    } else {
                        w
                    }
                })
                .collect();
            // Every input of every token fires (value max_value, every seventh -1), or with
            // token 1 silent and gaps.
            for sparse in [false, true] {
                let mut events = Spikes::default();
                for i in 0..tokens * inputs {
                    let silent = sparse && (i / inputs == 1 || i % 3 == 0);
                    if !silent {
                        events.push(i as u32, if i % 7 == 6 { -1 } else { max_value });
                    }
                }
                let want = dense_sums(&weight, outputs, &events);
                let what = format!("{inputs} x {outputs}, sparse {sparse}");
                if !sparse {
                    let wide = want.iter().any(|s| s.abs() > i64::from(i16::MAX));
                    assert_eq!(flushes, wide, "{what}: the case does not test the flush");
                }
                for simd in Simd::available() {
                    let layer = IntLinear::new(simd, &weight, outputs, tokens, max_value).unwrap();
                    assert_eq!(layer.flushes(), flushes, "{what}");
                    let mut sums = Sums::new(tokens * outputs, flushes);
                    assert_eq!(
                        layer.scatter(&events, &mut sums),
                        events.len() as u64 * outputs as u64
                    );
                    let got: Vec<i64> = (0..want.len()).map(|i| i64::from(sums.take(i))).collect();
                    assert_eq!(got, want, "{what}, {simd:?}");
                }
            }
        }
    }

    #[test]
    fn merge_sums_coincident_spikes() {
        let mut out = Spikes::default();
        merge_counts(
            &spikes(&[(1, 1), (4, 1), (9, 1)]),
            &spikes(&[(0, 1), (4, 1), (10, 1)]),
            &mut out,
        );
        assert_eq!(out.indices(), [0, 1, 4, 9, 10]);
        assert_eq!(out.values(), [1, 1, 2, 1, 1]);
    }

    /// Tokens of 48 channels in passes of 528 neurons (the last one shorter), and of 36 in
    /// passes of 540 (not whole words of eight: the fused AVX2 pass's tail): per-channel
    /// thresholds and rests, binary and ternary neurons, with and without wide sums and rests
    /// per neuron, in every copy, against the update written out neuron by neuron.
    #[test]
    fn neurons_in_groups_equal_the_update_per_neuron() {
        for (channels, simd) in [48, 36]
            .into_iter()
            .flat_map(|c| Simd::available().into_iter().map(move |s| (c, s)))
        {
            groups_equal_the_update_per_neuron(channels, simd);
        }
    }

    fn groups_equal_the_update_per_neuron(channels: usize, simd: Simd) {
        let neurons = channels * 25;
        let hash = |seed: usize, i: usize| {
            let z = (seed as u64 ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15))
                .wrapping_mul(0xBF58_476D_1CE4_E5B9);
            (z ^ (z >> 29)) as i64
        };
        let up: Vec<i32> = (0..channels).map(|c| 40 + c as i32 * 3).collect();
        let down: Vec<i32> = (0..channels).map(|c| -40 - c as i32).collect();
        for (leak, ternary, wide, per_neuron) in [
            (Leak::Shift(1), false, false, false),
            (Leak::Shift(2), true, true, true),
            (Leak::Multiplier(21_845), true, false, true),
            (Leak::Shift(0), false, true, false),
        ] {
            let rest_of =
                |i: usize| (hash(9, if per_neuron { i } else { i % channels }) % 64) as i32;
            let rest = match per_neuron {
                true => Rest::Neuron((0..neurons).map(rest_of).collect()),
                false => Rest::Channel((0..channels).map(rest_of).collect()),
            };
            let negative = ternary.then_some(&down[..]);
            let mut n = IntNeurons::new(
                simd,
                (leak, 2),
                (neurons, channels),
                rest,
                (&up, negative),
                wide,
            );
            let mut membrane = vec![0i32; neurons];
            for step in 0..3 {
                let mut want = Spikes::default();
                for (i, m) in membrane.iter_mut().enumerate() {
                    let partial = (hash(step, i) % 100) as i16;
                    let wide_sum = if wide {
                        (hash(step + 7, i) % 50) as i32
                    } else {
                        0
                    };
                    n.sums.partial[i] = partial;
                    if wide {
                        n.sums.wide[i] = wide_sum;
                    }
                    let x = ((i32::from(partial) + wide_sum) << 2) + rest_of(i);
                    let v = leak.apply(*m, x);
                    let c = i % channels;
                    *m = if v >= up[c] {
                        want.push(i as u32, 1);
                        v - up[c]
                    } else if ternary && v <= down[c] {
                        want.push(i as u32, -1);
                        v - down[c]
                    } else {
                        v
                    };
                }
                let what = format!(
                    "{channels} channels {simd:?} {leak:?} ternary {ternary} wide {wide} step {step}"
                );
                assert_eq!(n.fire(None), want.len() as u64, "{what}");
                assert_eq!(
                    (n.out.indices(), n.out.values()),
                    (want.indices(), want.values()),
                    "{what}"
                );
                assert_eq!(n.membrane, membrane, "{what}");
                let cleared = n.sums.partial.iter().all(|&s| s == 0);
                assert!(cleared && n.sums.wide.iter().all(|&s| s == 0), "{what}");
                assert!(
                    want.values().contains(&1) && (!ternary || want.values().contains(&-1)),
                    "{what}: the spikes test nothing"
                );
            }
        }
    }

    #[test]
    fn ternary_neurons_fire_both_ways_with_subtractive_reset() {
        // Two neurons of one channel; threshold 4, negative threshold -8, tau 2, shift 0.
        let mut n = IntNeurons::new(
            Simd::Portable,
            (Leak::Shift(1), 0),
            (2, 1),
            Rest::Channel(vec![0]),
            (&[4], Some(&[-8])),
            true,
        );
        n.sums.wide.copy_from_slice(&[9, -17]);
        assert_eq!(n.fire(None), 2);
        // v = 0 + floor(9 / 2) = 4 -> fires, 0; v = floor(-17 / 2) = -9 -> fires, -1.
        assert_eq!(
            (n.out.indices().to_vec(), n.out.values().to_vec()),
            (vec![0, 1], vec![1, -1])
        );
        assert_eq!(n.membrane, [0, -1]);
        assert_eq!(n.sums.wide, [0, 0], "sums are cleared for the next step");
    }

    #[test]
    fn residual_is_added_for_one_step_only() {
        let mut n = IntNeurons::new(
            Simd::Portable,
            (Leak::Shift(0), 0),
            (2, 2),
            Rest::Neuron(vec![0, 0]),
            (&[10, 10], None),
            false,
        );
        let residual = spikes(&[(1, 2)]);
        n.fire(Some((&residual, &[3, 5])));
        assert_eq!(n.membrane, [0, 10 - 10]);
        assert_eq!(n.out.indices(), [1]);
        n.fire(None);
        assert_eq!(n.membrane, [0, 0], "the rest current went back to the bias");
    }
}
