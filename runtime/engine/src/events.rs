//! Event lists: the nonzero outputs of one layer in one time step, as (index, value) pairs in
//! ascending index order, in buffers allocated once at load.
//!
//! The value is the event's signed magnitude: 1 for a binary spike, -1/+1 for a ternary spike, a
//! small integer spike count on residual paths, or an analog intensity for the `analog-in` first
//! layer. Consumers multiply each weight row by the value; for spike values this is exact (a sign
//! flip or a doubling), so the accumulate-only result equals the dense product bit for bit.

use crate::pack::{PACK_SLACK, pack_words};
use crate::simd::Simd;

/// A preallocated list of events. Pushing never allocates as long as at most `capacity()` events
/// are pushed between two [`Events::clear`] calls; every producer in the engine pushes at most one
/// event per neuron of its layer, and the list is sized to that neuron count.
///
/// The buffers are allocated at their full length once (plus the slack of the vector packing,
/// [`PACK_SLACK`]) and `len` marks the events held, so a push is a plain store into the next slot
/// (no capacity test and growth path of `Vec::push` on the hot path of [`Events::push_flags`]).
#[derive(Clone, Debug)]
pub(crate) struct Events {
    /// `index[..len]` are the events; the rest is scratch of the same length as `value`.
    index: Vec<u32>,
    value: Vec<f32>,
    len: usize,
    /// Events whose value is not exactly 1.
    non_unit: usize,
}

impl Events {
    /// An empty list that holds up to `capacity` events without allocating.
    pub(crate) fn with_capacity(capacity: usize) -> Events {
        Events {
            index: vec![0; capacity + PACK_SLACK],
            value: vec![0.0; capacity + PACK_SLACK],
            len: 0,
            non_unit: 0,
        }
    }

    /// Removes every event, keeping the buffers.
    pub(crate) fn clear(&mut self) {
        self.len = 0;
        self.non_unit = 0;
    }

    /// Appends one event. Callers push indices in ascending order and stay within the load-time
    /// `capacity()` (both checked in debug builds); in release builds a push past it grows the
    /// buffers (an allocation) rather than failing.
    pub(crate) fn push(&mut self, index: u32, value: f32) {
        debug_assert!(
            self.len < self.capacity(),
            "event list over its load-time capacity"
        );
        debug_assert!(
            self.indices().last().is_none_or(|&last| last < index),
            "events out of order"
        );
        self.store(index, value);
        self.non_unit += usize::from(value != 1.0);
    }

    /// Writes one event into the next slot (growing the buffers only past `capacity()`).
    #[inline(always)]
    fn store(&mut self, index: u32, value: f32) {
        if self.len == self.index.len() {
            self.index.push(index);
            self.value.push(value);
        } else {
            self.index[self.len] = index;
            self.value[self.len] = value;
        }
        self.len += 1;
    }

    /// Appends one event per nonzero entry of `flags` (values -1, 0 or +1), with index
    /// `base + position` and the flag as value, in the copy `simd` selects; `base` must lie above
    /// every index held.
    pub(crate) fn push_flags(&mut self, simd: Simd, flags: &[i8], base: u32) {
        self.push_words(simd, flags, base, |chunk| {
            u64::from_le_bytes(chunk.map(|f| f as u8))
        });
    }

    /// Appends one event of value 1 per entry of `raster` (one byte per neuron, bit j = a spike
    /// at step j of a chunk) whose bit `step` (< 8) is set, with index `base + position`; `base`
    /// must lie above every index held.
    pub(crate) fn push_raster_step(&mut self, simd: Simd, raster: &[u8], step: u32, base: u32) {
        debug_assert!(step < 8, "a raster byte holds eight steps");
        self.push_words(simd, raster, base, |chunk| {
            (u64::from_le_bytes(*chunk) >> step) & LOW_BITS
        });
    }

    /// Appends the events of `bytes`, read eight at a time as flag words by `word`
    /// ([`pack_words`]).
    #[inline(always)]
    fn push_words<B: Copy + Default>(
        &mut self,
        simd: Simd,
        bytes: &[B],
        base: u32,
        word: impl Fn(&[B; 8]) -> u64,
    ) {
        debug_assert!(
            bytes.is_empty() || self.indices().last().is_none_or(|&last| last < base),
            "events out of order"
        );
        if self.len + bytes.len() + PACK_SLACK > self.index.len() {
            // Fewer free slots than entries (a list sized below its producer): the growing path.
            let grown = self.len + bytes.len() + PACK_SLACK;
            self.index.resize(grown, 0);
            self.value.resize(grown, 0.0);
        }
        let lists = (&mut self.index[..], &mut self.value[..]);
        let (len, negative) = pack_words(simd, bytes, base, word, lists, self.len);
        self.len = len;
        self.non_unit += negative;
    }

    /// True when every event has value 1 (binary spikes): consumers may then add weights
    /// without multiplying, with identical results.
    pub(crate) fn all_unit(&self) -> bool {
        self.non_unit == 0
    }

    /// Number of events.
    pub(crate) fn len(&self) -> usize {
        self.len
    }

    /// True when no event is held.
    pub(crate) fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Events held without reallocation.
    pub(crate) fn capacity(&self) -> usize {
        self.index.len() - PACK_SLACK
    }

    /// The event indices, ascending.
    pub(crate) fn indices(&self) -> &[u32] {
        &self.index[..self.len]
    }

    /// The event values, parallel to [`Events::indices`].
    pub(crate) fn values(&self) -> &[f32] {
        &self.value[..self.len]
    }

    /// (index, value) pairs in ascending index order.
    pub(crate) fn iter(&self) -> impl Iterator<Item = (u32, f32)> + '_ {
        self.indices()
            .iter()
            .copied()
            .zip(self.values().iter().copied())
    }

    /// Writes the events into a dense vector of `len` zeros.
    #[cfg(test)]
    pub(crate) fn to_dense(&self, len: usize) -> Vec<f32> {
        let mut dense = vec![0.0; len];
        for (i, v) in self.iter() {
            dense[i as usize] = v;
        }
        dense
    }
}

/// Bit 0 of each byte of a word.
const LOW_BITS: u64 = 0x0101_0101_0101_0101;

/// The spikes held in a raster (one byte per neuron, one bit per step): its set bits.
pub(crate) fn raster_spikes(raster: &[u8]) -> u64 {
    let (words, rest) = raster.as_chunks::<8>();
    let bits: u32 = words
        .iter()
        .map(|w| u64::from_le_bytes(*w).count_ones())
        .sum();
    u64::from(bits + rest.iter().map(|b| b.count_ones()).sum::<u32>())
}

/// Division of event indices by a constant layer width without a hardware divide:
/// `n / d = (n * ceil(2^40 / d)) >> 40`, exact whenever `n * d < 2^40`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct IndexSplit {
    divisor: u32,
    magic: u64,
}

impl IndexSplit {
    /// Splits indices below `limit` by `divisor` (> 0); `None` when the product reaches 2^40.
    pub(crate) fn new(divisor: usize, limit: usize) -> Option<IndexSplit> {
        let ok = divisor > 0 && (divisor as u128) * (limit as u128) < 1 << 40;
        ok.then(|| IndexSplit {
            divisor: divisor as u32,
            magic: (1u64 << 40).div_ceil(divisor as u64),
        })
    }

    /// (index / divisor, index % divisor).
    pub(crate) fn split(&self, index: u32) -> (usize, usize) {
        let q = ((u64::from(index) * self.magic) >> 40) as u32;
        (q as usize, (index - q * self.divisor) as usize)
    }
}

/// `out += w * value` element-wise over `out.len()` values (`w` at least that long). `UNIT`
/// promises `value == 1`, so the weights are added as they are (`w * 1.0 == w` exactly).
#[inline(always)]
pub(crate) fn add_row<const UNIT: bool>(out: &mut [f32], w: &[f32], value: f32) {
    for (o, &w) in out.iter_mut().zip(w) {
        *o += if UNIT { w } else { w * value };
    }
}

/// `out += w * value` for every (w, value) of `rows`, in order, with the row length known at
/// compile time: the row stays in registers across all of `rows` and is stored once, and no
/// length checks remain in the loop. `UNIT` as in [`add_row`].
#[inline(always)]
pub(crate) fn add_rows_fixed<'a, const WIDTH: usize, const UNIT: bool>(
    out: &mut [f32; WIDTH],
    rows: impl Iterator<Item = (&'a [f32; WIDTH], f32)>,
) {
    let mut row = *out;
    for (w, value) in rows {
        for (o, &w) in row.iter_mut().zip(w) {
            *o += if UNIT { w } else { w * value };
        }
    }
    *out = row;
}

/// What the dense `ann` path needs of a synaptic kernel (event convolution or event linear
/// layer): reset the output current to the bias, then add the weight rows of the input events.
pub(crate) trait Scatter {
    /// Sets `current` to the layer's bias (the constant input current of every time step).
    fn reset_current(&self, current: &mut [f32]);
    /// Adds the weight rows of `events` into `current`; returns the synaptic accumulates done.
    fn scatter(&self, events: &Events, current: &mut [f32]) -> u64;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_flags_push_nothing() {
        for simd in Simd::available() {
            let mut ev = Events::with_capacity(4);
            ev.push_flags(simd, &[], 0);
            // More entries than slots: the growing path.
            ev.push_flags(simd, &[0; 17], 5);
            assert!(ev.is_empty());
        }
    }

    #[test]
    fn nonzero_flags_keep_order_sign_and_base() {
        let mut flags = [0i8; 19];
        flags[0] = 1;
        flags[7] = -1;
        flags[8] = 1;
        flags[18] = 1;
        for simd in Simd::available() {
            let mut ev = Events::with_capacity(19);
            ev.push_flags(simd, &flags, 100);
            assert_eq!(ev.indices(), &[100, 107, 108, 118], "{simd:?}");
            assert_eq!(ev.values(), &[1.0, -1.0, 1.0, 1.0], "{simd:?}");
            assert_eq!(ev.to_dense(120)[107], -1.0);
        }
    }

    #[test]
    fn negative_flags_mark_the_list_non_unit_in_words_and_remainder() {
        for simd in Simd::available() {
            for at in [3usize, 17] {
                let mut flags = [0i8; 19];
                flags[at] = -1;
                flags[at + 1] = 1;
                let mut ev = Events::with_capacity(19);
                ev.push_flags(simd, &flags, 0);
                assert!(!ev.all_unit());
                assert_eq!(ev.values(), &[-1.0, 1.0]);
                assert_eq!(ev.indices(), &[at as u32, at as u32 + 1]);
            }
            let mut ev = Events::with_capacity(9);
            ev.push_flags(simd, &[1; 9], 0);
            assert!(ev.all_unit());
            assert_eq!(ev.len(), 9);
        }
    }

    /// A raster step's spikes, in both copies, after events already held.
    #[test]
    fn raster_steps_push_their_bit() {
        let raster: Vec<u8> = (0..29u8).map(|i| i.wrapping_mul(37)).collect();
        for simd in Simd::available() {
            for step in 0..8 {
                let mut ev = Events::with_capacity(30);
                ev.push(0, 1.0);
                ev.push_raster_step(simd, &raster, step, 1);
                let expect: Vec<u32> = std::iter::once(0)
                    .chain(
                        (raster.iter().enumerate())
                            .filter(|&(_, &r)| r >> step & 1 == 1)
                            .map(|(i, _)| i as u32 + 1),
                    )
                    .collect();
                assert_eq!(ev.indices(), &expect[..], "{simd:?} step {step}");
                assert!(ev.all_unit());
            }
        }
    }

    #[test]
    fn index_split_is_exact_up_to_its_limit() {
        assert!(IndexSplit::new(0, 10).is_none());
        assert!(IndexSplit::new(1 << 16, 1 << 24).is_none());
        for d in [1usize, 2, 3, 5, 7, 8, 16, 24, 32, 96, 5408] {
            let limit = 200_000;
            let s = IndexSplit::new(d, limit).unwrap();
            for n in (0..limit as u32).step_by(7).chain([limit as u32 - 1]) {
                assert_eq!(s.split(n), (n as usize / d, n as usize % d), "{n} / {d}");
            }
        }
    }

    #[test]
    fn clear_keeps_capacity() {
        let mut ev = Events::with_capacity(3);
        ev.push(0, 1.0);
        ev.clear();
        assert!(ev.is_empty());
        assert_eq!(ev.capacity(), 3);
    }
}
