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

use crate::error::EngineError;
use crate::events::IndexSplit;
use crate::simd::Simd;
use spikedrive_model::Leak;

/// The nonzero outputs of a layer in one step: ascending indices with small integer values
/// (spikes +1 / -1, residual counts 1 or 2).
#[derive(Clone, Debug, Default)]
pub(crate) struct Spikes {
    pub(crate) index: Vec<u32>,
    pub(crate) value: Vec<i8>,
}

impl Spikes {
    /// An empty list holding up to `capacity` events without allocating.
    pub(crate) fn with_capacity(capacity: usize) -> Spikes {
        Spikes {
            index: Vec::with_capacity(capacity),
            value: Vec::with_capacity(capacity),
        }
    }

    pub(crate) fn clear(&mut self) {
        self.index.clear();
        self.value.clear();
    }

    pub(crate) fn push(&mut self, index: u32, value: i8) {
        self.index.push(index);
        self.value.push(value);
    }

    pub(crate) fn len(&self) -> usize {
        self.index.len()
    }

    pub(crate) fn iter(&self) -> impl Iterator<Item = (u32, i8)> + '_ {
        self.index.iter().copied().zip(self.value.iter().copied())
    }

    /// The events as (index, value as f32) pairs, for the trace.
    pub(crate) fn pairs(&self) -> impl Iterator<Item = (u32, f32)> + '_ {
        self.iter().map(|(i, v)| (i, f32::from(v)))
    }
}

/// R = Z + E2 as spike counts: merges two ascending lists of binary spikes, summing equal indices.
pub(crate) fn merge_counts(a: &Spikes, b: &Spikes, out: &mut Spikes) {
    out.clear();
    let (mut i, mut j) = (0, 0);
    while i < a.len() || j < b.len() {
        let (ia, ib) = (a.index.get(i), b.index.get(j));
        match (ia, ib) {
            (Some(x), Some(y)) if x == y => {
                out.push(*x, a.value[i] + b.value[j]);
                (i, j) = (i + 1, j + 1);
            }
            (Some(x), Some(y)) if x < y => {
                out.push(*x, a.value[i]);
                i += 1;
            }
            (Some(x), None) => {
                out.push(*x, a.value[i]);
                i += 1;
            }
            (_, Some(y)) => {
                out.push(*y, b.value[j]);
                j += 1;
            }
            (None, None) => unreachable!("the loop runs while one list has events"),
        }
    }
}

/// The synaptic sums of one step per neuron, weight units: the sum of neuron i is
/// `wide[i] + partial[i]`. Kernels add into `partial` (i16) and move it into `wide` before it
/// could overflow ([`Sums::flush`]); the attention writes its counts into `wide`.
#[derive(Clone, Debug)]
pub(crate) struct Sums {
    pub(crate) partial: Vec<i16>,
    pub(crate) wide: Vec<i32>,
}

impl Sums {
    pub(crate) fn new(n: usize) -> Sums {
        Sums {
            partial: vec![0; n],
            wide: vec![0; n],
        }
    }

    /// Adds the partial sums into the wide ones and clears them.
    #[inline(always)]
    fn flush(&mut self) {
        for (w, p) in self.wide.iter_mut().zip(&mut self.partial) {
            *w += i32::from(*p);
            *p = 0;
        }
    }

    /// The sum of neuron `i`, which is cleared.
    #[inline(always)]
    pub(crate) fn take(&mut self, i: usize) -> i32 {
        let sum = self.wide[i] + i32::from(self.partial[i]);
        (self.wide[i], self.partial[i]) = (0, 0);
        sum
    }
}

/// One layer of integer LIF neurons: thresholds and resting current per neuron (a channel's
/// values repeated over positions), membranes, the synaptic sums of the step and its spikes.
#[derive(Clone, Debug)]
pub(crate) struct IntNeurons {
    simd: Simd,
    leak: Leak,
    shift: u32,
    threshold: Vec<i32>,
    /// Negative thresholds, ternary neurons only.
    threshold_neg: Option<Vec<i32>>,
    /// Bias (+ positional term) per neuron, membrane units.
    rest: Vec<i32>,
    pub(crate) membrane: Vec<i32>,
    /// This step's sum of weights of the input events, weight units.
    pub(crate) sums: Sums,
    /// This step's outputs per neuron.
    flags: Vec<i8>,
    pub(crate) out: Spikes,
}

impl IntNeurons {
    /// `rest.len()` neurons whose channel is `n % channels` for the per-channel `threshold` and
    /// `threshold_neg` (`channels` = their length).
    pub(crate) fn new(
        simd: Simd,
        leak: Leak,
        shift: u32,
        rest: Vec<i32>,
        threshold: &[i32],
        threshold_neg: Option<&[i32]>,
    ) -> IntNeurons {
        let n = rest.len();
        let per_neuron = |t: &[i32]| (0..n).map(|i| t[i % t.len()]).collect::<Vec<_>>();
        IntNeurons {
            simd,
            leak,
            shift,
            threshold: per_neuron(threshold),
            threshold_neg: threshold_neg.map(per_neuron),
            rest,
            membrane: vec![0; n],
            sums: Sums::new(n),
            flags: vec![0; n],
            out: Spikes::with_capacity(n),
        }
    }

    pub(crate) fn len(&self) -> usize {
        self.rest.len()
    }

    /// Membranes to rest (frame start).
    pub(crate) fn reset(&mut self) {
        self.membrane.fill(0);
    }

    /// One step on [`IntNeurons::sums`] plus `extra` (the residual's membrane-unit term per
    /// neuron, added after the synaptic sum); writes the spikes into [`IntNeurons::out`], clears
    /// the sums for the next step and returns the spike count.
    pub(crate) fn fire(&mut self, extra: Option<(&Spikes, &[i32])>) -> u64 {
        self.add_residual(extra, 1);
        self.update();
        self.add_residual(extra, -1);
        self.out.clear();
        // A mask of 32 flags at a time (most neurons are silent), then its set bits.
        let words = self.flags.chunks_exact(32);
        let tail = words.len() * 32;
        for (word, flags) in words.enumerate() {
            let mut mask = flags
                .iter()
                .enumerate()
                .fold(0u32, |m, (i, &f)| m | u32::from(f != 0) << i);
            while mask != 0 {
                let i = mask.trailing_zeros() as usize;
                mask &= mask - 1;
                self.out.push((word * 32 + i) as u32, flags[i]);
            }
        }
        for (i, &f) in self.flags.iter().enumerate().skip(tail) {
            if f != 0 {
                self.out.push(i as u32, f);
            }
        }
        self.out.len() as u64
    }

    /// Adds `sign` times the residual term of `extra` to the resting currents.
    fn add_residual(&mut self, extra: Option<(&Spikes, &[i32])>, sign: i32) {
        if let Some((residual, unit)) = extra {
            let channels = unit.len();
            for (i, v) in residual.iter() {
                let i = i as usize;
                // Fits: the loader bounds |bias| + |w| terms + 2 |residual unit| below 2^30.
                self.rest[i] += sign * i32::from(v) * unit[i % channels];
            }
        }
    }

    simd_copies! {
        /// The membrane update of every neuron into `flags` (-1, 0, +1), clearing the sums.
        fn update(&mut self) = update_avx2 => update_pass, by self.simd
    }

    /// The loop of [`IntNeurons::update`]: branch-free, so the compiler vectorises it. Currents
    /// and membranes stay below 2^30 in magnitude (the loader's bound; a leak lands between
    /// membrane and current, a reset moves toward 0), so `x - v` fits i32 and the shift form
    /// equals [`Leak::apply`].
    #[inline(always)]
    fn update_pass(&mut self) {
        let shift = self.shift;
        let n = self.rest.len();
        let (partial, sum, rest, membrane, flags) = (
            &mut self.sums.partial[..n],
            &mut self.sums.wide[..n],
            &self.rest[..n],
            &mut self.membrane[..n],
            &mut self.flags[..n],
        );
        let up = &self.threshold[..n];
        match (self.leak, &self.threshold_neg) {
            (Leak::Shift(k), None) => {
                for i in 0..n {
                    let x = ((sum[i] + i32::from(partial[i])) << shift) + rest[i];
                    let v = membrane[i] + ((x - membrane[i]) >> k);
                    let fire = i32::from(v >= up[i]);
                    membrane[i] = v - fire * up[i];
                    flags[i] = fire as i8;
                    (sum[i], partial[i]) = (0, 0);
                }
            }
            (leak, negative) => {
                for i in 0..n {
                    let x = ((sum[i] + i32::from(partial[i])) << shift) + rest[i];
                    let v = leak.apply(membrane[i], x);
                    let down = negative.as_ref().map_or(i32::MIN, |t| t[i]);
                    let (f, reset) = if v >= up[i] {
                        (1, up[i])
                    } else if v <= down {
                        (-1, down)
                    } else {
                        (0, 0)
                    };
                    membrane[i] = v - reset;
                    flags[i] = f;
                    (sum[i], partial[i]) = (0, 0);
                }
            }
        }
    }
}

/// Adds the row `w` times `value` into `sum`.
#[inline(always)]
fn add_row(sum: &mut [i16], w: &[i16], value: i8) {
    if value == 1 {
        for (s, &w) in sum.iter_mut().zip(w) {
            *s += w;
        }
    } else {
        let value = i16::from(value);
        for (s, &w) in sum.iter_mut().zip(w) {
            *s += w * value;
        }
    }
}

/// A token-wise linear layer on I8 weights (held as i16), transposed to [in][out] so that an
/// event adds one contiguous row: input event `token * in + c` adds row c into outputs
/// `token * out ..`.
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
    weights: Vec<i16>,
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
                weights[c * outputs + o] = i16::from(weight[o * inputs + c]);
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
            weights,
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

    /// Whether the partial sums are flushed within a step (the bound does not fit i16).
    #[cfg(test)]
    fn flushes(&self) -> bool {
        self.flush_every.is_some()
    }

    simd_copies! {
        /// Adds the rows of `events` into `sums`; returns the synaptic ops (out_features per event).
        pub(crate) fn scatter(&self, events: &Spikes, sums: &mut Sums) -> u64
            = scatter_avx2 => scatter_pass, by self.simd
    }

    #[inline(always)]
    fn scatter_pass(&self, events: &Spikes, sums: &mut Sums) -> u64 {
        let m = self.outputs;
        let every = self.flush_every.unwrap_or(usize::MAX);
        let batches = events.index.chunks(every).zip(events.value.chunks(every));
        for (index, value) in batches {
            for (&index, &value) in index.iter().zip(value) {
                debug_assert!(
                    value.unsigned_abs() <= self.max_value,
                    "input beyond the bound"
                );
                let (token, c) = self.split.split(index);
                add_row(
                    &mut sums.partial[token * m..][..m],
                    &self.weights[c * m..][..m],
                    value,
                );
            }
            if self.flush_every.is_some() {
                sums.flush();
            }
        }
        (events.len() * m) as u64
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
        for (inputs, outputs, tokens, max_value, heavy, flushes) in [
            (32, 24, 3, 1, 127, false),
            (600, 20, 1, 1, 127, true),
            (200, 40, 2, 2, 127, true),
            (128, 16, 2, 2, 100, false),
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
            // Every input of every token fires (value max_value, every seventh -1).
            let mut events = Spikes::default();
            for i in 0..tokens * inputs {
                events.push(i as u32, if i % 7 == 6 { -1 } else { max_value });
            }
            let want = dense_sums(&weight, outputs, &events);
            assert!(
                flushes == want.iter().any(|s| s.abs() > i64::from(i16::MAX)),
                "{inputs} inputs: the case does not test the flush"
            );
            for simd in Simd::available() {
                let layer = IntLinear::new(simd, &weight, outputs, tokens, max_value).unwrap();
                assert_eq!(layer.flushes(), flushes, "{inputs} inputs");
                let mut sums = Sums::new(tokens * outputs);
                assert_eq!(
                    layer.scatter(&events, &mut sums),
                    events.len() as u64 * outputs as u64
                );
                let got: Vec<i64> = (0..want.len()).map(|i| i64::from(sums.take(i))).collect();
                assert_eq!(got, want, "{inputs} inputs, {simd:?}");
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
        assert_eq!(out.index, [0, 1, 4, 9, 10]);
        assert_eq!(out.value, [1, 1, 2, 1, 1]);
    }

    #[test]
    fn ternary_neurons_fire_both_ways_with_subtractive_reset() {
        // Two neurons of one channel; threshold 4, negative threshold -8, tau 2, shift 0.
        let mut n = IntNeurons::new(
            Simd::Portable,
            Leak::Shift(1),
            0,
            vec![0, 0],
            &[4],
            Some(&[-8]),
        );
        n.sums.wide.copy_from_slice(&[9, -17]);
        assert_eq!(n.fire(None), 2);
        // v = 0 + floor(9 / 2) = 4 -> fires, 0; v = floor(-17 / 2) = -9 -> fires, -1.
        assert_eq!(
            (n.out.index.clone(), n.out.value.clone()),
            (vec![0, 1], vec![1, -1])
        );
        assert_eq!(n.membrane, [0, -1]);
        assert_eq!(n.sums.wide, [0, 0], "sums are cleared for the next step");
    }

    #[test]
    fn residual_is_added_for_one_step_only() {
        let mut n = IntNeurons::new(
            Simd::Portable,
            Leak::Shift(0),
            0,
            vec![0, 0],
            &[10, 10],
            None,
        );
        let residual = spikes(&[(1, 2)]);
        n.fire(Some((&residual, &[3, 5])));
        assert_eq!(n.membrane, [0, 10 - 10]);
        assert_eq!(n.out.index, [1]);
        n.fire(None);
        assert_eq!(n.membrane, [0, 0], "the rest current went back to the bias");
    }
}
