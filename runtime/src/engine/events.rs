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
#[derive(Clone, Debug)]
pub struct Events {
    index: Vec<u32>,
    value: Vec<f32>,
    /// Events whose value is not exactly 1.
    non_unit: usize,
}

impl Events {
    /// An empty list that holds up to `capacity` events without allocating.
    pub fn with_capacity(capacity: usize) -> Events {
        Events {
            index: Vec::with_capacity(capacity),
            value: Vec::with_capacity(capacity),
            non_unit: 0,
        }
    }

    /// Removes every event, keeping the buffers.
    pub fn clear(&mut self) {
        self.index.clear();
        self.value.clear();
        self.non_unit = 0;
    }

    /// Appends one event. Callers push indices in ascending order.
    pub fn push(&mut self, index: u32, value: f32) {
        debug_assert!(
            self.index.len() < self.index.capacity(),
            "event list over its load-time capacity"
        );
        debug_assert!(
            self.index.last().is_none_or(|&last| last < index),
            "events out of order"
        );
        self.index.push(index);
        self.value.push(value);
        self.non_unit += usize::from(value != 1.0);
    }

    /// True when every event has value 1 (binary spikes): consumers may then add weights
    /// without multiplying, with identical results.
    pub fn all_unit(&self) -> bool {
        self.non_unit == 0
    }

    /// Number of events.
    pub fn len(&self) -> usize {
        self.index.len()
    }

    /// True when no event is held.
    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }

    /// Events held without reallocation.
    pub fn capacity(&self) -> usize {
        self.index.capacity()
    }

    /// The event indices, ascending.
    pub fn indices(&self) -> &[u32] {
        &self.index
    }

    /// The event values, parallel to [`Events::indices`].
    pub fn values(&self) -> &[f32] {
        &self.value
    }

    /// (index, value) pairs in ascending index order.
    pub fn iter(&self) -> impl Iterator<Item = (u32, f32)> + '_ {
        self.index.iter().copied().zip(self.value.iter().copied())
    }

    /// Writes the events into a dense vector of `len` zeros (test and trace helper).
    pub fn to_dense(&self, len: usize) -> Vec<f32> {
        let mut dense = vec![0.0; len];
        for (i, v) in self.iter() {
            dense[i as usize] = v;
        }
        dense
    }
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

/// `out += w * value` for every (w, value) of `rows`, in order, element-wise over `out.len()`
/// values (each `w` at least that long). `WIDTH > 0` states the length at compile time: the row is
/// then kept in registers across all of `rows` and stored once. `UNIT` promises every value is 1,
/// so the weights are added as they are (`w * 1.0 == w` exactly).
#[inline(always)]
pub(crate) fn add_rows<'a, const WIDTH: usize, const UNIT: bool>(
    out: &mut [f32],
    rows: impl Iterator<Item = (&'a [f32], f32)>,
) {
    if WIDTH == 0 {
        for (w, value) in rows {
            for (o, &w) in out.iter_mut().zip(w) {
                *o += if UNIT { w } else { w * value };
            }
        }
    } else {
        let out: &mut [f32; WIDTH] = (&mut out[..WIDTH]).try_into().expect("row of WIDTH values");
        let mut row = *out;
        for (w, value) in rows {
            let w: &[f32; WIDTH] = w[..WIDTH].try_into().expect("row of WIDTH values");
            for (o, &w) in row.iter_mut().zip(w) {
                *o += if UNIT { w } else { w * value };
            }
        }
        *out = row;
    }
}

/// Appends one event per nonzero entry of `flags` to `out`, with index `base + position` and the
/// flag as value. Scans eight flags at a time so that silent stretches cost one compare.
pub(crate) fn push_nonzero(flags: &[i8], base: u32, out: &mut Events) {
    let mut chunks = flags.chunks_exact(8);
    let mut offset = base;
    for chunk in chunks.by_ref() {
        let word = u64::from_ne_bytes([
            chunk[0] as u8,
            chunk[1] as u8,
            chunk[2] as u8,
            chunk[3] as u8,
            chunk[4] as u8,
            chunk[5] as u8,
            chunk[6] as u8,
            chunk[7] as u8,
        ]);
        if word != 0 {
            push_each(chunk, offset, out);
        }
        offset += 8;
    }
    push_each(chunks.remainder(), offset, out);
}

fn push_each(flags: &[i8], base: u32, out: &mut Events) {
    for (k, &f) in flags.iter().enumerate() {
        if f != 0 {
            out.push(base + k as u32, f32::from(f));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_flags_push_nothing() {
        let mut ev = Events::with_capacity(4);
        push_nonzero(&[], 0, &mut ev);
        push_nonzero(&[0; 17], 5, &mut ev);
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
        push_nonzero(&flags, 100, &mut ev);
        assert_eq!(ev.indices(), &[100, 107, 108, 118]);
        assert_eq!(ev.values(), &[1.0, -1.0, 1.0, 1.0]);
        assert_eq!(ev.to_dense(120)[107], -1.0);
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
