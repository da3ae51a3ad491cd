//! The fixed-point membership encoder of a quantized model: pixels in units of 2^-16, triangular
//! degrees in the same units, and IF neurons that integrate them.
//!
//! Per frame, pixel p (BEV byte b: `round(b * bev_input_scale * 2^16)` from a table made at
//! load; pseudo-image value v: `round(v * lidar_input_scale * 2^16)`, the one conversion from
//! the sensor's f32) and triangle (a, b, c) in the same units give the degree
//! `((p - a) << 16) / (b - a)` for a < p <= b, `((c - p) << 16) / (c - b)` for b < p <= c, else 0
//! (integer division rounding toward zero, in i64). Each step every IF neuron does
//! `v += degree; if v >= if_threshold { spike; v -= if_threshold }`; the trains of all steps are
//! computed at once as spike rasters (`super::raster`).
//!
//! A pixel's trains depend on its value only, so both encoders look them up: the BEV's per byte
//! value, the pseudo-image's per value of a window of pixel values made at load
//! ([`PixelTable`]: value -> class, the class's trains), outside it they are computed.

use std::collections::HashMap;
use std::ops::RangeInclusive;

use super::raster::Word;

/// One modality's encoder with its per-frame state.
#[derive(Clone, Debug)]
pub(crate) struct IntEncoder {
    /// Membership functions per channel (N).
    count: usize,
    channels: usize,
    /// Triangles [channel][function] as (a, b, c), units of 2^-16.
    triangles: Vec<[i64; 3]>,
    threshold: i32,
    /// This frame's pixels in units of 2^-16, or the BEV's bytes when `byte_trains` is set.
    pub(crate) pixels: Vec<i32>,
    /// BEV: the trains of every byte value, [channel][byte][function], for the model's steps:
    /// the degrees depend only on the byte, so the encoder is a table lookup.
    byte_trains: Option<Vec<u64>>,
    /// With `byte_trains`: the spikes of all functions of each byte value, [channel][byte].
    byte_spikes: Vec<u32>,
    /// Otherwise, the trains of the pixel values of a window, if tabled.
    table: Option<PixelTable>,
    /// Per channel, the last pixel encoded, its trains [channel][function] and their spikes.
    last_pixel: Vec<i32>,
    last_trains: Vec<u64>,
    last_spikes: Vec<u32>,
    /// Each pixel's class, for a first conv that sums by class ([`IntEncoder::write_classes`]).
    classes: Option<PixelClasses>,
}

/// The pixels' classes of a frame: the index of each pixel's tuple of trains among the distinct
/// tuples of the values a frame can hold ([`IntEncoder::class_trains`]).
#[derive(Clone, Debug)]
struct PixelClasses {
    /// BEV: the class of each byte value (empty: the classes are the pseudo-image table's).
    of_byte: Vec<u16>,
    /// This frame's, one per pixel.
    ids: Vec<u16>,
    /// Whether every pixel of this frame has one (a value outside the table's window has not).
    complete: bool,
}

/// Fraction bits of pixels and degrees.
const FRACTION: u32 = 16;

impl IntEncoder {
    /// `elements` pixels of `channels` channels; `mf` the I32 [channels, N, 3] triangles.
    pub(crate) fn new(
        elements: usize,
        channels: usize,
        count: usize,
        mf: &[i32],
        threshold: i32,
    ) -> IntEncoder {
        IntEncoder {
            count,
            channels,
            triangles: mf
                .chunks_exact(3)
                .map(|p| [p[0], p[1], p[2]].map(i64::from))
                .collect(),
            threshold,
            pixels: vec![0; elements],
            byte_trains: None,
            byte_spikes: Vec::new(),
            table: None,
            last_pixel: vec![0; channels],
            last_trains: vec![0; channels * count],
            last_spikes: vec![0; channels],
            classes: None,
        }
    }

    /// The pixel classes of a single-channel encoder whose trains are tabled: the trains of
    /// each class, [class][function], and the class of each byte value (BEV; empty for the
    /// pseudo-image's table, whose classes these are). `None` for several channels (a position's
    /// tuple would combine the channels' classes) or untabled trains.
    pub(crate) fn class_trains(&self) -> Option<(Vec<u64>, Vec<u16>)> {
        if self.channels != 1 || self.count == 0 {
            return None;
        }
        if let Some(trains) = &self.byte_trains {
            let mut classes = TrainClasses::default();
            let of_byte = trains.chunks_exact(self.count).map(|t| classes.of(t));
            let of_byte = of_byte.collect::<Option<Vec<u16>>>()?;
            return Some((classes.trains, of_byte));
        }
        self.table.as_ref().map(|t| (t.trains.clone(), Vec::new()))
    }

    /// Makes [`IntEncoder::encode`] write each pixel's class (`of_byte` as from
    /// [`IntEncoder::class_trains`]), for [`IntEncoder::class_ids`].
    pub(crate) fn write_classes(&mut self, of_byte: Vec<u16>) {
        self.classes = Some(PixelClasses {
            of_byte,
            ids: vec![0; self.pixels.len()],
            complete: false,
        });
    }

    /// This frame's pixel classes, when written and every pixel has one.
    pub(crate) fn class_ids(&self) -> Option<&[u16]> {
        self.classes
            .as_ref()
            .filter(|c| c.complete)
            .map(|c| c.ids.as_slice())
    }

    /// Each pixel's class into [`PixelClasses::ids`], if written; returns the frame's spikes
    /// when every pixel has one.
    fn classify(&mut self) -> Option<u64> {
        let classes = self.classes.as_mut()?;
        let (ids, pixels) = (&mut classes.ids, &self.pixels);
        let mut spikes = 0;
        classes.complete = if classes.of_byte.is_empty() {
            let table = self.table.as_ref()?.lookup();
            let mut complete = true;
            for (id, &p) in ids.iter_mut().zip(pixels) {
                match table.class(0, p) {
                    Some(k) => {
                        // Class numbers fit u16 (`PixelTable::new`).
                        *id = k as u16;
                        spikes += u64::from(table.spikes[k]);
                    }
                    None => complete = false,
                }
            }
            complete
        } else {
            let of_byte = &classes.of_byte;
            for (id, &b) in ids.iter_mut().zip(pixels) {
                *id = of_byte[b as usize];
                spikes += u64::from(self.byte_spikes[b as usize]);
            }
            true
        };
        classes.complete.then_some(spikes)
    }

    /// This frame's pixel classes only, without the rasters (for a first conv that sums by
    /// class, when nothing reads the rasters): the degrees and spikes [`IntEncoder::encode`]
    /// returns, or `None` when classes are not written or a pixel has none (then `encode`).
    pub(crate) fn encode_classes(&mut self) -> Option<(u64, u64)> {
        let spikes = self.classify()?;
        Some(((self.pixels.len() * self.count) as u64, spikes))
    }

    /// Makes this encoder read bytes: `pixel_of_byte[b]` is byte b in units of 2^-16; the trains of
    /// `steps` steps are computed here, once.
    pub(crate) fn read_bytes(&mut self, pixel_of_byte: &[i32; 256], steps: usize) {
        let (n, c) = (self.count, self.channels);
        let mut trains = vec![0; c * 256 * n];
        for ch in 0..c {
            for (b, &p) in pixel_of_byte.iter().enumerate() {
                for i in 0..n {
                    let d = degree(self.triangles[ch * n + i], i64::from(p));
                    trains[(ch * 256 + b) * n + i] = train(d, self.threshold, steps);
                }
            }
        }
        self.byte_spikes = trains.chunks_exact(n).map(spikes_of).collect();
        self.byte_trains = Some(trains);
    }

    /// Tables the trains of `steps` steps of the pixel values in `window` (the values the frames
    /// hold, e.g. `0..=2^16`), unless the window has more than [`MAX_TABLE`] values or their
    /// trains more than 2^16 distinct tuples; other values are still computed.
    pub(crate) fn tabulate(&mut self, window: RangeInclusive<i32>, steps: usize) {
        self.table = PixelTable::new(&self.triangles, self.count, window, |d| {
            train(d, self.threshold, steps)
        });
    }

    /// IF neurons (= the first conv's input elements).
    pub(crate) fn neurons(&self) -> usize {
        self.pixels.len() * self.count
    }

    /// The spike rasters of all `steps` (<= 64) of this frame's pixels into `raster` (bit t =
    /// spike at step t, one u64 per neuron); returns the degrees computed (all of them by the
    /// definition of the count; a byte encoder, and a tabled one for the values in its window,
    /// look the trains up, and `steps` must then be the table's; otherwise a pixel equal to the
    /// previous one of its channel has the same trains, which are copied), and the spikes of the
    /// rasters.
    pub(crate) fn encode<W: Word>(&mut self, steps: usize, raster: &mut [W]) -> (u64, u64) {
        let _ = self.classify();
        // The paper's three functions per channel have a copy (the trains of a pixel copied as
        // three words, not by a call to memcpy), and so do single-channel sensors (highway-v0's
        // grayscale BEV and the pseudo-image: no channel to track); 0: any count.
        match (self.count, self.channels) {
            (3, 1) => self.encode_with::<W, 3, 1>(steps, raster),
            (3, _) => self.encode_with::<W, 3, 0>(steps, raster),
            _ => self.encode_with::<W, 0, 0>(steps, raster),
        }
    }

    /// [`IntEncoder::encode`] for `N` functions per channel and `C` channels (0: `self.count`,
    /// `self.channels`).
    #[inline(always)]
    fn encode_with<W: Word, const N: usize, const C: usize>(
        &mut self,
        steps: usize,
        raster: &mut [W],
    ) -> (u64, u64) {
        let n = if N == 0 { self.count } else { N };
        let c = if C == 0 { self.channels } else { C };
        // The channel of pixel e is e % c, kept as a counter (a division per pixel costs more
        // than the rest of the lookup).
        let mut ch = 0;
        let mut next_channel = || {
            let this = ch;
            ch = if ch + 1 == c { 0 } else { ch + 1 };
            this
        };
        let degrees = (self.pixels.len() * n) as u64;
        let mut spikes = 0;
        if let Some(trains) = &self.byte_trains {
            for (&b, rasters) in self.pixels.iter().zip(raster.chunks_exact_mut(n)) {
                let value = next_channel() * 256 + b as usize;
                copy_trains(rasters, &trains[value * n..][..n]);
                spikes += u64::from(self.byte_spikes[value]);
            }
            return (degrees, spikes);
        }
        // Without a table, the trains of pixel p of channel ch into `trains`; returns their
        // spikes.
        let computed = |ch: usize, p: i32, trains: &mut [u64]| {
            for (i, train_i) in trains.iter_mut().enumerate() {
                let d = degree(self.triangles[ch * n + i], i64::from(p));
                *train_i = train(d, self.threshold, steps);
            }
            spikes_of(trains)
        };
        let (last, last_trains, last_spikes) = (
            &mut self.last_pixel,
            &mut self.last_trains,
            &mut self.last_spikes,
        );
        if let Some(table) = &self.table {
            let table = table.lookup();
            // Branch-free but for a value outside the window (computed into `last_trains`).
            for (&p, rasters) in self.pixels.iter().zip(raster.chunks_exact_mut(n)) {
                let ch = next_channel();
                let (trains, train_spikes) = match table.class(ch, p) {
                    Some(k) => (&table.trains[k * n..][..n], table.spikes[k]),
                    None => {
                        let trains = &mut last_trains[ch * n..][..n];
                        let s = computed(ch, p, trains);
                        (&*trains, s)
                    }
                };
                copy_trains(rasters, trains);
                spikes += u64::from(train_spikes);
            }
            return (degrees, spikes);
        }
        // The last pixel of each channel and its trains: copied from here, not from the raster
        // just written, whose reload would wait for the store.
        for (ch, &p) in self.pixels.iter().take(c).enumerate() {
            last[ch] = p;
            last_spikes[ch] = computed(ch, p, &mut last_trains[ch * n..][..n]);
        }
        for (&p, rasters) in self.pixels.iter().zip(raster.chunks_exact_mut(n)) {
            let ch = next_channel();
            let trains = &mut last_trains[ch * n..][..n];
            if p != last[ch] {
                last[ch] = p;
                last_spikes[ch] = computed(ch, p, trains);
            }
            copy_trains(rasters, trains);
            spikes += u64::from(last_spikes[ch]);
        }
        (degrees, spikes)
    }
}

/// Most pixel values a [`PixelTable`] holds per channel.
const MAX_TABLE: usize = (1 << 17) + 1;

/// The trains of every pixel value of a window, per channel: the value's class (the index of its
/// tuple of N trains among the distinct tuples), and per class the trains and their spikes.
#[derive(Clone, Debug)]
struct PixelTable {
    /// The window's first value and its number of values.
    first: i32,
    len: usize,
    /// [channel][value - first].
    class: Vec<u16>,
    /// [class][function].
    trains: Vec<u64>,
    /// [class]: the spikes of its trains.
    spikes: Vec<u32>,
}

impl PixelTable {
    /// The table of `count` functions per channel of `triangles` over `window`, with `train_of`
    /// the train of a degree; `None` if the window or the classes are too many.
    fn new(
        triangles: &[[i64; 3]],
        count: usize,
        window: RangeInclusive<i32>,
        train_of: impl Fn(i32) -> u64,
    ) -> Option<PixelTable> {
        let first = *window.start();
        let len = usize::try_from(i64::from(*window.end()) - i64::from(first) + 1).ok()?;
        if len > MAX_TABLE || count == 0 {
            return None;
        }
        let mut classes = TrainClasses::default();
        let mut class = Vec::with_capacity(len * triangles.len() / count);
        let mut tuple = vec![0; count];
        for channel in triangles.chunks_exact(count) {
            for p in window.clone() {
                for (train, &t) in tuple.iter_mut().zip(channel) {
                    *train = train_of(degree(t, i64::from(p)));
                }
                class.push(classes.of(&tuple)?);
            }
        }
        let trains = classes.trains;
        let spikes = trains.chunks_exact(count).map(spikes_of).collect();
        Some(PixelTable {
            first,
            len,
            class,
            trains,
            spikes,
        })
    }

    /// The table as a value (its slices in registers: the encoder's byte stores could
    /// otherwise alias the table's fields, reloaded after each one).
    fn lookup(&self) -> Lookup<'_> {
        Lookup {
            first: self.first,
            len: self.len,
            class: &self.class,
            trains: &self.trains,
            spikes: &self.spikes,
        }
    }
}

/// The distinct tuples of trains seen so far, numbered in order: a class per tuple.
#[derive(Default)]
struct TrainClasses {
    ids: HashMap<Vec<u64>, u16>,
    /// The classes' tuples, [class][function].
    trains: Vec<u64>,
}

impl TrainClasses {
    /// The class of `tuple`, a new one if unseen; `None` past 2^16 classes.
    fn of(&mut self, tuple: &[u64]) -> Option<u16> {
        if let Some(&id) = self.ids.get(tuple) {
            return Some(id);
        }
        let id = u16::try_from(self.ids.len()).ok()?;
        self.trains.extend_from_slice(tuple);
        self.ids.insert(tuple.to_vec(), id);
        Some(id)
    }
}

/// [`PixelTable`]'s fields, borrowed.
#[derive(Clone, Copy)]
struct Lookup<'a> {
    first: i32,
    len: usize,
    class: &'a [u16],
    trains: &'a [u64],
    spikes: &'a [u32],
}

impl Lookup<'_> {
    /// The class of value `p` of channel `ch`, if in the window.
    #[inline(always)]
    fn class(self, ch: usize, p: i32) -> Option<usize> {
        // p - first modulo 2^32 is below `len` (< 2^32) exactly when p is in the window.
        let i = p.wrapping_sub(self.first) as u32 as usize;
        (i < self.len).then(|| usize::from(self.class[ch * self.len + i]))
    }
}

/// A pixel's `trains` into its `rasters` (of the same length, a few values).
#[inline(always)]
fn copy_trains<W: Word>(rasters: &mut [W], trains: &[u64]) {
    for (r, &t) in rasters.iter_mut().zip(trains) {
        *r = W::from_bits(t);
    }
}

/// The spikes of a pixel's trains.
fn spikes_of(trains: &[u64]) -> u32 {
    trains.iter().map(|t| t.count_ones()).sum()
}

/// The spikes of an IF neuron with constant input `degree` over `steps` steps, as raster bits:
/// `v += degree; if v >= threshold { spike; v -= threshold }` from v = 0.
fn train(degree: i32, threshold: i32, steps: usize) -> u64 {
    let (mut v, mut bits) = (0i32, 0u64);
    for t in 0..steps {
        // v < threshold <= 2^30 and degree <= 2^16: no overflow.
        v += degree;
        if v >= threshold {
            v -= threshold;
            bits |= 1 << t;
        }
    }
    bits
}

/// The triangular degree of `p` in units of 2^-16 (module doc).
pub(crate) fn degree([a, b, c]: [i64; 3], p: i64) -> i32 {
    let d = if p <= a || p > c {
        0
    } else if p <= b {
        ((p - a) << FRACTION) / (b - a)
    } else {
        ((c - p) << FRACTION) / (c - b)
    };
    d as i32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn degrees_at_the_corners_and_between() {
        let one = 1 << 16;
        let t = [0, one / 2, one];
        assert_eq!(degree(t, 0), 0);
        assert_eq!(degree(t, one / 2), one as i32);
        assert_eq!(degree(t, one / 4), (one / 2) as i32);
        assert_eq!(degree(t, one), 0);
        assert_eq!(degree(t, one + 1), 0);
        // Rounding toward zero: 1/3 of the way up.
        assert_eq!(degree([0, 3, 6], 1), (one / 3) as i32);
    }

    /// The paper's three triangles partitioning [0, 1] (units `one`), as [a, b, c] each.
    fn partition(one: i32) -> [i32; 9] {
        [
            -one / 2,
            0,
            one / 2,
            0,
            one / 2,
            one,
            one / 2,
            one,
            3 * one / 2,
        ]
    }

    #[test]
    fn tabled_trains_equal_the_computed_ones_at_every_value() {
        let one = 1 << 16;
        // Two channels: the paper's partition of [0, 1] (units of 2^-16), and narrow, uneven,
        // overlapping triangles, some reaching outside the window.
        let mf = [
            partition(one),
            [5, 6, 9, 100, 40_000, 40_003, -7, one - 3, one + 20],
        ]
        .concat();
        for (steps, threshold) in [(5, one), (8, one / 3 + 1), (13, 3 * one), (64, one - 1)] {
            let window = -3..=one + 2;
            let pixels: Vec<i32> = (-10..one + 10).flat_map(|p| [p, p]).collect();
            let mut tabled = IntEncoder::new(pixels.len(), 2, 3, &mf, threshold);
            tabled.tabulate(window.clone(), steps);
            let table = tabled.table.as_ref().expect("a table");
            assert_eq!((table.first, table.len), (-3, one as usize + 6));
            let mut computed = tabled.clone();
            computed.table = None;
            for enc in [&mut tabled, &mut computed] {
                enc.pixels.copy_from_slice(&pixels);
            }
            let (mut want, mut got) = (vec![0u64; 3 * pixels.len()], vec![0u64; 3 * pixels.len()]);
            let counts = tabled.encode(steps, &mut got);
            assert_eq!(counts, computed.encode(steps, &mut want), "{steps} steps");
            assert_eq!(got, want, "{steps} steps");
            assert!(want.contains(&0) && want.iter().any(|&r| r.count_ones() > 1));
        }
    }

    /// The classes a first conv sums by: each pixel's class holds its trains, for the BEV's
    /// byte table and the pseudo-image's table; the counts without rasters are `encode`'s; a
    /// value outside the table's window leaves the frame without classes.
    #[test]
    fn every_pixels_class_holds_its_trains() {
        let one = 1 << 16;
        let mf = partition(one);
        let bytes: Vec<i32> = (0..700).map(|i| i * 37 % 256).collect();
        let mut byte_encoder = IntEncoder::new(bytes.len(), 1, 3, &mf, one / 3);
        byte_encoder.read_bytes(&std::array::from_fn(|b| b as i32 * one / 255), 5);
        byte_encoder.pixels.copy_from_slice(&bytes);
        let mut tabled = IntEncoder::new(bytes.len(), 1, 3, &mf, one / 3);
        tabled.tabulate(0..=one, 5);
        for (p, &b) in tabled.pixels.iter_mut().zip(&bytes) {
            *p = b * 97 % (one + 1);
        }
        for mut enc in [byte_encoder, tabled] {
            let (trains, of_byte) = enc.class_trains().expect("tabled trains have classes");
            enc.write_classes(of_byte);
            let mut rasters = vec![0u8; 3 * bytes.len()];
            let counts = enc.encode(5, &mut rasters);
            let ids = enc.class_ids().expect("every pixel has a class");
            for (p, &id) in ids.iter().enumerate() {
                let class: Vec<u8> = (trains[usize::from(id) * 3..][..3].iter())
                    .map(|&t| t as u8)
                    .collect();
                assert_eq!(&rasters[3 * p..][..3], &class[..], "pixel {p}");
            }
            let mut distinct = ids.to_vec();
            distinct.sort_unstable();
            distinct.dedup();
            assert!(
                distinct.len() >= 4,
                "{} classes test little",
                distinct.len()
            );
            assert_eq!(enc.encode_classes(), Some(counts));
            if enc.byte_trains.is_none() {
                enc.pixels[7] = one + 1;
                assert_eq!(enc.encode_classes(), None);
                let _ = enc.encode(5, &mut rasters);
                assert!(enc.class_ids().is_none());
            }
        }
        // Several channels: a position's tuple would combine them; no classes.
        let mut two = IntEncoder::new(4, 2, 3, &[mf, mf].concat(), one / 3);
        two.tabulate(0..=one, 5);
        assert!(two.class_trains().is_none());
    }

    #[test]
    fn windows_too_large_are_not_tabled() {
        let mut enc = IntEncoder::new(1, 1, 1, &[0, 4, 8], 1 << 16);
        enc.tabulate(0..=MAX_TABLE as i32 - 1, 5);
        assert!(enc.table.is_some());
        enc.tabulate(0..=MAX_TABLE as i32, 5);
        assert!(enc.table.is_none());
        enc.tabulate(i32::MIN..=i32::MAX, 5);
        assert!(enc.table.is_none());
    }

    #[test]
    fn if_neurons_fire_at_the_threshold_with_subtractive_reset() {
        let one = 1 << 16;
        // One pixel, one function; the degree is 3/4 of the threshold.
        let mut enc = IntEncoder::new(2, 1, 1, &[0, 4, 8], one);
        enc.pixels.copy_from_slice(&[3, 3]);
        let mut raster = [0u64; 2];
        assert_eq!(enc.encode(4, &mut raster), (2, 6));
        assert_eq!(
            raster,
            [0b1110, 0b1110],
            "steps 1, 2, 3 fire; the repeat is a copy"
        );
    }
}
