//! Event lists: the nonzero outputs of one layer in one time step, as (index, value) pairs in
//! ascending index order, in buffers allocated once at load.
//!
//! The value is the event's signed magnitude: 1 for a binary spike, -1/+1 for a ternary spike, a
//! small integer spike count on residual paths, or an analog intensity for the `analog-in` first
//! layer. Consumers multiply each weight row by the value; for spike values this is exact (a sign
//! flip or a doubling), so the accumulate-only result equals the dense product bit for bit.

/// A preallocated list of events. Pushing never allocates as long as at most `capacity()` events
/// are pushed between two [`Events::clear`] calls; every producer in the engine pushes at most one
/// event per neuron of its layer, and the list is sized to that neuron count.
///
/// The buffers are allocated at their full length once and `len` marks the events held, so a push
/// is a plain store into the next slot (no capacity test and growth path of `Vec::push` on the
/// hot path of [`Events::push_flags`]).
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
            index: vec![0; capacity],
            value: vec![0.0; capacity],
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
            self.len < self.index.len(),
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
    /// `base + position` and the flag as value; `base` must lie above every index held.
    pub(crate) fn push_flags(&mut self, flags: &[i8], base: u32) {
        self.push_words(flags, base, |chunk| {
            u64::from_le_bytes(chunk.map(|f| f as u8))
        });
    }

    /// Appends one event of value 1 per entry of `raster` (one byte per neuron, bit j = a spike
    /// at step j of a chunk) whose bit `step` (< 8) is set, with index `base + position`; `base`
    /// must lie above every index held.
    pub(crate) fn push_raster_step(&mut self, raster: &[u8], step: u32, base: u32) {
        debug_assert!(step < 8, "a raster byte holds eight steps");
        self.push_words(raster, base, |chunk| {
            (u64::from_le_bytes(*chunk) >> step) & LOW_BITS
        });
    }

    /// Appends the events of `bytes`, read eight at a time as flag words by `word` (byte k of
    /// the word: 0x00 silent, 0x01 a +1 event, 0xFF a -1 event, for entry k of the eight).
    ///
    /// A silent stretch of eight costs one compare, and in a stretch with spikes the set bits are
    /// visited with `trailing_zeros`, so the work is proportional to the spikes and the only
    /// branch is the loop over them (a test per neuron mispredicts often at 5-30% firing).
    #[inline(always)]
    fn push_words<B: Copy + Default>(
        &mut self,
        bytes: &[B],
        base: u32,
        word: impl Fn(&[B; 8]) -> u64,
    ) {
        debug_assert!(
            bytes.is_empty() || self.indices().last().is_none_or(|&last| last < base),
            "events out of order"
        );
        let (words, rest) = bytes.as_chunks::<8>();
        let mut padded = [B::default(); 8];
        padded[..rest.len()].copy_from_slice(rest);
        if self.len + bytes.len() > self.index.len() {
            // Fewer free slots than entries (a list sized below its producer): the growing path.
            for (k, chunk) in words.iter().chain([&padded]).enumerate() {
                let w = word(chunk);
                for b in 0..8 {
                    let flag = (w >> (8 * b)) as u8 as i8;
                    if flag != 0 {
                        self.push(base + (8 * k + b) as u32, f32::from(flag));
                    }
                }
            }
            return;
        }
        // Locals, so the loop keeps the length in a register instead of reloading `self`.
        let (index, value) = (&mut self.index[..], &mut self.value[..]);
        let (mut len, mut negative) = (self.len, 0);
        let mut offset = base;
        for chunk in words {
            // One 8-byte load.
            let w = word(chunk);
            if w != 0 {
                negative += push_word(w, offset, &mut index[len..], &mut value[len..], &mut len);
            }
            offset += 8;
        }
        let w = word(&padded);
        negative += push_word(w, offset, &mut index[len..], &mut value[len..], &mut len);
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
        self.index.len()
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

/// Writes the events of eight flags packed little-endian in `word` (flag k in byte k, index
/// `base + k`) to the front of `index` / `value` (room for eight), advances `len` by their number
/// and returns how many are negative. A flag byte is 0x00, 0x01 (+1) or 0xFF (-1): bit 0 of a
/// byte says "spike", bit 1 "negative".
#[inline(always)]
fn push_word(word: u64, base: u32, index: &mut [u32], value: &mut [f32], len: &mut usize) -> usize {
    // Ternary layers only; binary ones skip the (software, on baseline x86-64) popcount.
    let negative = (word >> 1) & LOW_BITS;
    let negative = if negative == 0 {
        0
    } else {
        negative.count_ones() as usize
    };
    let mut spikes = word & LOW_BITS;
    let mut n = 0;
    while spikes != 0 {
        let k = spikes.trailing_zeros() / 8;
        index[n] = base + k;
        value[n] = f32::from((word >> (8 * k)) as i8);
        n += 1;
        spikes &= spikes - 1;
    }
    *len += n;
    negative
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
        let mut ev = Events::with_capacity(4);
        ev.push_flags(&[], 0);
        ev.push_flags(&[0; 17], 5);
        assert!(ev.is_empty());
    }

    #[test]
    fn nonzero_flags_keep_order_sign_and_base() {
        let mut flags = [0i8; 19];
        flags[0] = 1;
        flags[7] = -1;
        flags[8] = 1;
        flags[18] = 1;
        let mut ev = Events::with_capacity(19);
        ev.push_flags(&flags, 100);
        assert_eq!(ev.indices(), &[100, 107, 108, 118]);
        assert_eq!(ev.values(), &[1.0, -1.0, 1.0, 1.0]);
        assert_eq!(ev.to_dense(120)[107], -1.0);
    }

    #[test]
    fn negative_flags_mark_the_list_non_unit_in_words_and_remainder() {
        for at in [3usize, 17] {
            let mut flags = [0i8; 19];
            flags[at] = -1;
            flags[at + 1] = 1;
            let mut ev = Events::with_capacity(19);
            ev.push_flags(&flags, 0);
            assert!(!ev.all_unit());
            assert_eq!(ev.values(), &[-1.0, 1.0]);
            assert_eq!(ev.indices(), &[at as u32, at as u32 + 1]);
        }
        let mut ev = Events::with_capacity(9);
        ev.push_flags(&[1; 9], 0);
        assert!(ev.all_unit());
        assert_eq!(ev.len(), 9);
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
