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
    pub(crate) sum: Vec<i32>,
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
            sum: vec![0; n],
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

    /// One step on [`IntNeurons::sum`] plus `extra` (the residual's membrane-unit term per
    /// neuron, added after the synaptic sum); writes the spikes into [`IntNeurons::out`], clears
    /// the sums for the next step and returns the spike count.
    pub(crate) fn fire(&mut self, extra: Option<(&Spikes, &[i32])>) -> u64 {
        self.add_residual(extra, 1);
        self.update();
        self.add_residual(extra, -1);
        self.out.clear();
        // Eight flags per test (most neurons are silent), then the rest one by one.
        let push = |out: &mut Spikes, base: usize, flags: &[i8]| {
            for (n, &f) in flags.iter().enumerate().filter(|(_, f)| **f != 0) {
                out.push((base + n) as u32, f);
            }
        };
        let words = self.flags.chunks_exact(8);
        let tail = words.len() * 8;
        for (word, flags) in words.enumerate() {
            let bytes: [u8; 8] = std::array::from_fn(|i| flags[i] as u8);
            if u64::from_ne_bytes(bytes) != 0 {
                push(&mut self.out, word * 8, flags);
            }
        }
        push(&mut self.out, tail, &self.flags[tail..]);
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
        let (sum, rest, membrane, flags) = (
            &mut self.sum[..n],
            &self.rest[..n],
            &mut self.membrane[..n],
            &mut self.flags[..n],
        );
        let up = &self.threshold[..n];
        match (self.leak, &self.threshold_neg) {
            (Leak::Shift(k), None) => {
                for i in 0..n {
                    let x = (sum[i] << shift) + rest[i];
                    let v = membrane[i] + ((x - membrane[i]) >> k);
                    let fire = i32::from(v >= up[i]);
                    membrane[i] = v - fire * up[i];
                    flags[i] = fire as i8;
                    sum[i] = 0;
                }
            }
            (leak, negative) => {
                for i in 0..n {
                    let x = (sum[i] << shift) + rest[i];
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
                    sum[i] = 0;
                }
            }
        }
    }
}

/// Adds the I8 row `w` times `value` into `sum`.
#[inline(always)]
pub(crate) fn add_row(sum: &mut [i32], w: &[i8], value: i8) {
    if value == 1 {
        for (s, &w) in sum.iter_mut().zip(w) {
            *s += i32::from(w);
        }
    } else {
        let value = i32::from(value);
        for (s, &w) in sum.iter_mut().zip(w) {
            *s += i32::from(w) * value;
        }
    }
}

/// A token-wise linear layer on I8 weights, transposed to [in][out] so that an event adds one
/// contiguous row: input event `token * in + c` adds row c into outputs `token * out ..`.
#[derive(Clone, Debug)]
pub(crate) struct IntLinear {
    simd: Simd,
    inputs: usize,
    outputs: usize,
    weights: Vec<i8>,
}

impl IntLinear {
    /// From a PyTorch-layout weight [out, in].
    pub(crate) fn new(simd: Simd, weight: &[i8], outputs: usize) -> IntLinear {
        let inputs = weight.len() / outputs;
        let mut weights = vec![0; weight.len()];
        for o in 0..outputs {
            for c in 0..inputs {
                weights[c * outputs + o] = weight[o * inputs + c];
            }
        }
        IntLinear {
            simd,
            inputs,
            outputs,
            weights,
        }
    }

    pub(crate) fn outputs(&self) -> usize {
        self.outputs
    }

    pub(crate) fn inputs(&self) -> usize {
        self.inputs
    }

    simd_copies! {
        /// Adds the rows of `events` into `sum`; returns the synaptic ops (out_features per event).
        pub(crate) fn scatter(&self, events: &Spikes, sum: &mut [i32]) -> u64
            = scatter_avx2 => scatter_pass, by self.simd
    }

    #[inline(always)]
    fn scatter_pass(&self, events: &Spikes, sum: &mut [i32]) -> u64 {
        let (n, m) = (self.inputs, self.outputs);
        for (index, value) in events.iter() {
            let (token, c) = (index as usize / n, index as usize % n);
            add_row(
                &mut sum[token * m..][..m],
                &self.weights[c * m..][..m],
                value,
            );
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
        n.sum.copy_from_slice(&[9, -17]);
        assert_eq!(n.fire(None), 2);
        // v = 0 + floor(9 / 2) = 4 -> fires, 0; v = floor(-17 / 2) = -9 -> fires, -1.
        assert_eq!(
            (n.out.index.clone(), n.out.value.clone()),
            (vec![0, 1], vec![1, -1])
        );
        assert_eq!(n.membrane, [0, -1]);
        assert_eq!(n.sum, [0, 0], "sums are cleared for the next step");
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
