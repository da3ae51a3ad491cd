//! A trunk's first convolution summed per pixel class. The encoder's trains depend on a pixel's
//! value only (`crate::quant::encoder`), so the pixels of a single-channel sensor fall into a few
//! classes (21-35 at highway-v0's sizes, docs/bench/engine-ab.txt), each a tuple of one train
//! per membership function; and
//! tap (ky, kx) of the first conv adds the same currents for every pixel of class `k`: at step
//! t, `sum over c of w[o][c][ky][kx]` over the functions c whose train of `k` fires at t. Those
//! are tabled at load per (tap, class), two steps to a register (lanes 0-7 the even step, 8-15
//! the odd one, channel o in lane o of each half), so a field's currents of a frame take k^2
//! register adds per pair of steps, where the rasters' kernel takes one masked add per function,
//! step and firing train and the collection of those trains. Integer addition is associative and
//! no partial sum leaves the layer's i16 bound (every partial sum is a sum of distinct weights of
//! one channel, `super`), so the currents, hence the spikes, equal the rasters' kernel's exactly.
//!
//! Layers of at most [`PAIRED`] channels with i16 currents only (the presets' first convs have
//! 4 or 8), frames of at most eight steps, tables of at most [`MAX_TABLE_BYTES`]; each position
//! compares with its twins by class, equal exactly when its rasters are.

use super::{
    ClassTable, Fields, Frame, Geometry, MaskLane, NARROW, NeuronParams, RasterConv, Rows, Scratch,
    Word, advance,
};

/// Most channels of a layer summed per class: one half register per step.
pub(super) const PAIRED: usize = NARROW / 2;

/// Largest table made: the paper preset's pseudo-image conv (49 taps, 35 classes, 3 pairs of
/// steps, 32 bytes each) takes 161 KiB, which stays in a core's second-level cache beside the
/// rest.
const MAX_TABLE_BYTES: usize = 1 << 20;

impl ClassTable {
    /// The table of a layer of weight rows `rows` (row `(ky * k + kx) * in + c`) for classes of
    /// `in` trains each (`trains`, [class][c]) of `steps` steps; `None` where the layer is not
    /// summed per class (module doc).
    fn new(g: &Geometry, rows: &Rows, trains: &[u64], steps: usize) -> Option<ClassTable> {
        let (ci, co, k) = (g.in_channels, g.out_channels, g.kernel);
        let Rows::Narrow(rows) = rows else {
            return None;
        };
        let classes = trains.len() / ci.max(1);
        let pairs = steps.div_ceil(2);
        let bytes = k * k * classes * pairs * size_of::<[i16; NARROW]>();
        let usable = co <= PAIRED && (1..=8).contains(&steps) && bytes <= MAX_TABLE_BYTES;
        if !usable || ci == 0 || !trains.len().is_multiple_of(ci) || u16::try_from(classes).is_err()
        {
            return None;
        }
        // Narrow rows of at most 16 channels: one block per row, channel o in lane o.
        let weight = |tap: usize, o: usize| rows[tap][o];
        let mut entries = vec![[0; NARROW]; k * k * classes * pairs];
        for (tap, entry) in entries.chunks_exact_mut(classes * pairs).enumerate() {
            for (class, entry) in entry.chunks_exact_mut(pairs).enumerate() {
                let trains = &trains[class * ci..][..ci];
                for t in 0..steps {
                    let lanes = &mut entry[t / 2][t % 2 * PAIRED..][..PAIRED];
                    for (o, lane) in lanes.iter_mut().enumerate().take(co) {
                        let firing = trains.iter().enumerate().filter(|(_, r)| *r >> t & 1 == 1);
                        // Within the layer's bound: a sum of distinct weights of channel o.
                        *lane = firing.map(|(c, _)| weight(tap * ci + c, o)).sum();
                    }
                }
            }
        }
        let spikes = trains
            .chunks_exact(ci)
            .map(|t| t.iter().map(|r| r.count_ones()).sum());
        Some(ClassTable {
            classes,
            steps,
            pairs,
            entries,
            spikes: spikes.collect(),
        })
    }
}

impl RasterConv {
    /// Makes this (first) conv sum its input per pixel class where it can (module doc): the
    /// classes' trains of `steps` steps, [class][input channel]; afterwards a frame may pass its
    /// class ids to [`RasterConv::fire_frame`]. Returns whether it can.
    pub(crate) fn sum_by_class(&mut self, trains: &[u64], steps: usize) -> bool {
        self.classes = ClassTable::new(&self.geometry, &self.rows, trains, steps);
        self.classes.is_some()
    }

    /// Whether frames of `steps` steps with class ids are summed by class (and do not read
    /// the input rasters).
    pub(crate) fn sums_by_class(&self, steps: usize) -> bool {
        self.classes.as_ref().is_some_and(|t| t.steps == steps)
    }

    /// The frame summed by class from the input positions' class `ids`, when this conv does
    /// ([`RasterConv::sums_by_class`]); its synaptic ops and output spikes.
    #[inline(always)]
    pub(super) fn frame_by_class<W: Word>(
        &mut self,
        ids: &[u16],
        steps: usize,
        out: &mut [W],
    ) -> Option<(u64, u64)> {
        let (g, simd) = (self.geometry, self.simd);
        let usable = self.sums_by_class(steps) && ids.len() == g.input[0] * g.input[1];
        let (Rows::Narrow(rows), Some(table), true) = (&self.rows, &self.classes, usable) else {
            return None;
        };
        let scratch = &mut self.scratch;
        scratch.twins.build_on(&g, ids, |a, b| a != b);
        let frame = Frame {
            g,
            rows,
            neurons: &self.neurons,
            simd,
        };
        Some(frame.run_with(&Classes { ids, table }, steps, out, scratch))
    }
}

/// The fields of a frame's pixel classes (`ids`, one per input position) through `table`.
struct Classes<'a> {
    ids: &'a [u16],
    table: &'a ClassTable,
}

impl Classes<'_> {
    /// The currents of `S` steps of the field of (ox, oy), step t in lanes 0..8 of row t, and its
    /// input spikes.
    #[inline(always)]
    fn currents<const S: usize>(
        &self,
        g: &Geometry,
        (ox, oy): (usize, usize),
    ) -> ([[i16; NARROW]; S], u64) {
        let mut pairs = [[0i16; NARROW]; 4];
        let pairs = &mut pairs[..S.div_ceil(2)];
        let (k, t) = (g.kernel, self.table);
        let mut spikes = 0;
        for ky in 0..k {
            let start = g.field_position(ox, oy, ky);
            for (kx, &class) in self.ids[start..start + k].iter().enumerate() {
                let e = ((ky * k + kx) * t.classes + usize::from(class)) * t.pairs;
                let entry = &t.entries[e..][..pairs.len()];
                for (pair, entry) in pairs.iter_mut().zip(entry) {
                    for (x, &c) in pair.iter_mut().zip(entry) {
                        *x += c;
                    }
                }
                spikes += u64::from(t.spikes[usize::from(class)]);
            }
        }
        let mut current = [[0; NARROW]; S];
        for (t, current) in current.iter_mut().enumerate() {
            current[..PAIRED].copy_from_slice(&pairs[t / 2][t % 2 * PAIRED..][..PAIRED]);
        }
        (current, spikes)
    }

    /// [`Classes::currents`] then the neurons of one position, for `S` steps.
    #[inline(always)]
    fn fire<W: Word, const S: usize>(
        &self,
        (g, at): (&Geometry, (usize, usize)),
        (out, v): (&mut [W], &mut [i32; NARROW]),
        params: NeuronParams<'_, NARROW>,
        leak: impl Fn(i32, i32) -> i32,
    ) -> u64 {
        let (current, spikes) = self.currents::<S>(g, at);
        advance(&current, v, params, leak, (out, 0));
        spikes
    }
}

impl<W: Word> Fields<W> for Classes<'_> {
    #[inline(always)]
    fn position<A: MaskLane, const L: usize>(
        &self,
        frame: &Frame<'_, A, L>,
        at: (usize, usize),
        steps: usize,
        (out, scratch): (&mut [W], &mut Scratch),
        leak: impl Fn(i32, i32) -> i32 + Copy,
    ) -> u64 {
        let neurons = frame.neurons;
        let params = (
            &neurons.bias.as_chunks::<NARROW>().0[0],
            &neurons.threshold.as_chunks::<NARROW>().0[0],
            neurons.shift,
        );
        let v = &mut scratch.membrane.as_chunks_mut::<NARROW>().0[0];
        let field = (&frame.g, at);
        let spikes = match steps {
            1 => self.fire::<W, 1>(field, (out, v), params, leak),
            2 => self.fire::<W, 2>(field, (out, v), params, leak),
            3 => self.fire::<W, 3>(field, (out, v), params, leak),
            4 => self.fire::<W, 4>(field, (out, v), params, leak),
            5 => self.fire::<W, 5>(field, (out, v), params, leak),
            6 => self.fire::<W, 6>(field, (out, v), params, leak),
            7 => self.fire::<W, 7>(field, (out, v), params, leak),
            _ => self.fire::<W, 8>(field, (out, v), params, leak),
        };
        spikes * frame.g.out_channels as u64
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::{hash, parameters, shape};
    use super::super::{FrameRasters, RasterConv};
    use crate::simd::Simd;
    use spikedrive_model::Leak;

    /// `classes` classes of `ci` trains of `steps` steps: silent, firing at every step, and
    /// mixed ones.
    fn class_trains(classes: usize, ci: usize, steps: usize, seed: u64) -> Vec<u64> {
        let all = (1u64 << steps) - 1;
        (0..classes * ci)
            .map(|i| match hash(seed, i) % 4 {
                0 => 0,
                1 => all,
                _ => hash(seed ^ 1, i) & all,
            })
            .collect()
    }

    /// A background class with islands of others at about one position in `island`.
    fn class_ids(positions: usize, classes: usize, seed: u64, island: u64) -> Vec<u16> {
        (0..positions)
            .map(|p| match hash(seed ^ 2, p).is_multiple_of(island) {
                true => (hash(seed ^ 3, p) % classes as u64) as u16,
                false => 0,
            })
            .collect()
    }

    /// Summed by class, a first conv gives the rasters' results: the same spikes, synaptic ops
    /// and output spikes, for both leak forms, chunk lengths 1-8 and both kernel copies.
    #[test]
    fn class_sums_equal_the_rasters_kernel() {
        // (ci, co, k, stride, input): the presets' first convs (4 and 8 channels) and odd sizes.
        for (ci, co, k, s, input) in [
            (3, 8, 7, 3, [23, 26]),
            (3, 8, 5, 3, [20, 17]),
            (3, 4, 3, 2, [11, 9]),
            (2, 5, 2, 1, [7, 8]),
        ] {
            let shape = shape(ci, co, k, s, input);
            let (weight, bias, threshold) = parameters(&shape, ci as u64 * 7 + co as u64, false);
            for (leak, steps, seed) in [
                (Leak::Shift(1), 5, 1),
                (Leak::Multiplier(21_845), 8, 2),
                (Leak::Shift(2), 1, 3),
                (Leak::Shift(1), 4, 4),
            ] {
                let classes = 9;
                let trains = class_trains(classes, ci, steps, seed);
                let positions = input[0] * input[1];
                let ids = class_ids(positions, classes, seed, 5);
                let rasters: Vec<u8> = (ids.iter())
                    .flat_map(|&c| &trains[usize::from(c) * ci..][..ci])
                    .map(|&r| r as u8)
                    .collect();
                for simd in Simd::available() {
                    let params = (&weight[..], &bias[..], &threshold[..]);
                    let new =
                        || RasterConv::new((simd, leak, 8), &shape, params.0, params.1, params.2);
                    let (mut plain, mut summed) = (new().unwrap(), new().unwrap());
                    assert!(summed.sum_by_class(&trains, steps));
                    let mut want = vec![0u8; plain.output_len()];
                    let want_counts =
                        plain.fire_frame(FrameRasters::Bytes(&rasters, &mut want), None, steps);
                    // Outputs start as all ones: every bit must be written.
                    let mut got = vec![u8::MAX; plain.output_len()];
                    let counts = summed.fire_frame(
                        FrameRasters::Bytes(&rasters, &mut got),
                        Some(&ids),
                        steps,
                    );
                    let what = format!("ci {ci} co {co} k {k} {leak:?} {steps} steps {simd:?}");
                    assert_eq!(got, want, "{what}");
                    assert_eq!(counts, want_counts, "{what}");
                    if steps >= 4 {
                        let tests_something = want.iter().any(|&r| r != 0) && want.contains(&0);
                        assert!(tests_something, "{what}: the spikes test nothing");
                    }
                }
            }
        }
    }

    /// Layers of more than eight channels, with i32 currents, or frames of other lengths than
    /// the table's are not summed by class (the rasters' kernel runs).
    #[test]
    fn layers_and_frames_the_tables_do_not_fit_run_on_rasters() {
        // Heavy weights over 16 x 5 x 5 taps leave the i16 bound.
        for (ci, co, heavy, usable) in [
            (3, 8, false, true),
            (3, 9, false, false),
            (16, 8, true, false),
        ] {
            let trains = class_trains(4, ci, 5, 9);
            let shape = shape(ci, co, 5, 1, [8, 8]);
            let (w, b, t) = parameters(&shape, 5, heavy);
            let mut conv =
                RasterConv::new((Simd::Portable, Leak::Shift(1), 8), &shape, &w, &b, &t).unwrap();
            assert_eq!(
                conv.sum_by_class(&trains, 5),
                usable,
                "co {co} heavy {heavy}"
            );
            assert_eq!(conv.sums_by_class(5), usable);
            assert!(
                !conv.sums_by_class(4),
                "a table is made for one frame length"
            );
        }
    }
}
