//! A trunk convolution of a quantized network and its integer LIF neurons over all steps of a
//! frame at once, on spike rasters: one u64 per neuron whose bit t says "spike at step t" (the
//! input may also be one byte per neuron when the frame has at most 8 steps, [`Word`]).
//!
//! The trunk depends on nothing after it, so each output position is visited once per frame, in
//! chunks of up to eight steps (the bits of one raster byte). For a chunk, the taps (ky, kx, c) of
//! the position's receptive field whose input fires at some step of the chunk are collected (the
//! nonzero chunk bytes of each kernel row packed eight at a time, `crate::pack`); then for each
//! collected tap its weight row is added into the current of every step of the chunk, masked to
//! zero at the steps where the input is silent, the currents of all steps held in registers; then
//! the position's neurons advance through the chunk's steps in order. The masked adds run the same
//! integer additions as step by step plus additions of zero, and integer addition is associative
//! while nothing overflows, so the currents, hence the spikes, are exactly those of one step at a
//! time.
//!
//! Currents are i16 where the layer's worst case allows: a step's current of output channel o is a
//! sum of weights of distinct taps (inputs are spikes 0/1), so every partial sum lies within
//! `sum over taps |w[o]|`; when that is at most `i16::MAX` for every o (the bound is computed at
//! load), no i16 sum overflows and a 256-bit register adds sixteen channels; otherwise the layer
//! runs in i32 (eight channels per register). Channels are processed in blocks of one register
//! (padded with zero weights and a threshold no membrane reaches).
//!
//! A position whose receptive field holds the same rasters as its left or upper neighbour's
//! (uniform background) has the same currents, hence the same spikes: they are copied. Which
//! fields are such twins is read from per-row bit sets of the input positions that differ from the
//! one a stride to their left (or above), built once per frame ([`Twins`]).
//!
//! Counting follows the per-step definitions: synaptic ops are out channels per (input spike,
//! valid tap), i.e. the popcounts of the receptive fields times out channels, copies included.

mod classes;

use std::ops::{BitOr, BitXor};

use super::lane::Lane;
use crate::error::EngineError;
use crate::pack::{PACK_SLACK, pack_words};
use crate::simd::Simd;
use spikedrive_model::{ConvShape, Leak};

/// Most steps a raster holds.
pub(crate) const MAX_STEPS: usize = 64;

/// Steps of one chunk: the bits of one raster byte.
const CHUNK: usize = 8;

/// A raster: bit t says "spike at step t". A trunk's rasters are bytes in frames of up to 8
/// steps (an eighth of the memory of words: the trunk's layers are the network's largest) or u64
/// words.
pub(crate) trait Word:
    'static + Copy + Default + PartialEq + BitXor<Output = Self> + BitOr<Output = Self> + Into<u64>
{
    /// Steps a raster holds.
    const BITS: u32;

    /// The raster of `bits` (no bits at or above this type's width).
    fn from_bits(bits: u64) -> Self;

    /// A conv's input and output rasters of one frame, of this width.
    fn frame<'a>(input: &'a [Self], out: &'a mut [Self]) -> FrameRasters<'a>;

    /// Steps `first..first + 8` of eight rasters as the bytes of a word (raster k in byte k).
    fn chunk_bytes(rasters: &[Self; 8], first: usize) -> u64;

    /// Step `t` of eight rasters as the bytes of a word: byte k is 1 if raster k spikes then.
    fn step_bytes(rasters: &[Self; 8], t: usize) -> u64;
}

/// The lowest bit of each byte of a word.
const LOW_BITS: u64 = 0x0101_0101_0101_0101;

impl Word for u8 {
    const BITS: u32 = 8;

    #[inline(always)]
    fn from_bits(bits: u64) -> u8 {
        debug_assert!(bits >> 8 == 0, "a byte raster holds eight steps");
        bits as u8
    }

    fn frame<'a>(input: &'a [u8], out: &'a mut [u8]) -> FrameRasters<'a> {
        FrameRasters::Bytes(input, out)
    }

    /// A byte raster holds the frame's only chunk (`first` is 0): one load.
    #[inline(always)]
    fn chunk_bytes(rasters: &[u8; 8], first: usize) -> u64 {
        debug_assert_eq!(first, 0);
        u64::from_le_bytes(*rasters)
    }

    #[inline(always)]
    fn step_bytes(rasters: &[u8; 8], t: usize) -> u64 {
        u64::from_le_bytes(*rasters) >> t & LOW_BITS
    }
}

impl Word for u64 {
    const BITS: u32 = 64;

    #[inline(always)]
    fn from_bits(bits: u64) -> u64 {
        bits
    }

    fn frame<'a>(input: &'a [u64], out: &'a mut [u64]) -> FrameRasters<'a> {
        FrameRasters::Words(input, out)
    }

    #[inline(always)]
    fn chunk_bytes(rasters: &[u64; 8], first: usize) -> u64 {
        (rasters.iter().enumerate()).fold(0, |w, (k, &r)| w | (r >> first & 0xFF) << (8 * k))
    }

    #[inline(always)]
    fn step_bytes(rasters: &[u64; 8], t: usize) -> u64 {
        (rasters.iter().enumerate()).fold(0, |w, (k, &r)| w | (r >> t & 1) << (8 * k))
    }
}

/// The input and output rasters of a conv's frame, both of one width.
#[derive(Debug)]
pub(crate) enum FrameRasters<'a> {
    Bytes(&'a [u8], &'a mut [u8]),
    Words(&'a [u64], &'a mut [u64]),
}

/// A lane of a layer's currents (i16 or i32) with its table of step masks.
trait MaskLane: Lane {
    /// Row t: all ones if bit t of `byte` is set, else zero (a table: one operand per step).
    fn step_masks(byte: u8) -> &'static [Self; CHUNK];
}

macro_rules! mask_lane {
    ($t:ty) => {
        impl MaskLane for $t {
            #[inline(always)]
            fn step_masks(byte: u8) -> &'static [$t; CHUNK] {
                static MASKS: [[$t; CHUNK]; 256] = {
                    let mut table = [[0; CHUNK]; 256];
                    let mut byte = 0;
                    while byte < 256 {
                        let mut t = 0;
                        while t < CHUNK {
                            if byte >> t & 1 == 1 {
                                table[byte][t] = -1;
                            }
                            t += 1;
                        }
                        byte += 1;
                    }
                    table
                };
                &MASKS[usize::from(byte)]
            }
        }
    };
}

mask_lane!(i16);
mask_lane!(i32);

/// Channels per block: one 256-bit register of i16 or of i32 lanes.
const NARROW: usize = 16;
const WIDE: usize = 8;

/// The weight rows [ky][kx][in] of one layer, each padded to whole blocks of channels.
#[derive(Clone, Debug)]
enum Rows {
    /// i16 currents: the layer's bound fits.
    Narrow(Vec<[i16; NARROW]>),
    /// i32 currents.
    Wide(Vec<[i32; WIDE]>),
}

/// Sizes of one conv.
#[derive(Clone, Copy, Debug)]
struct Geometry {
    in_channels: usize,
    out_channels: usize,
    kernel: usize,
    stride: usize,
    input: [usize; 2],
    output: [usize; 2],
}

impl Geometry {
    /// Index of the first input raster of kernel row `ky` of the field of (ox, oy); the row is
    /// `kernel * in_channels` contiguous rasters.
    #[inline(always)]
    fn field_start(&self, ox: usize, oy: usize, ky: usize) -> usize {
        self.field_position(ox, oy, ky) * self.in_channels
    }

    /// The input position of the first tap of kernel row `ky` of the field of (ox, oy); the row
    /// is `kernel` consecutive positions.
    #[inline(always)]
    fn field_position(&self, ox: usize, oy: usize, ky: usize) -> usize {
        (ox * self.stride + ky) * self.input[1] + oy * self.stride
    }
}

/// The neurons of one conv, per padded channel.
#[derive(Clone, Debug)]
struct ConvNeurons {
    leak: Leak,
    shift: u32,
    bias: Vec<i32>,
    /// Padding channels get `i32::MAX`, above every membrane (< 2^30).
    threshold: Vec<i32>,
}

/// One trunk convolution with its neurons' parameters and scratch.
#[derive(Clone, Debug)]
pub(crate) struct RasterConv {
    simd: Simd,
    geometry: Geometry,
    rows: Rows,
    neurons: ConvNeurons,
    scratch: Scratch,
    /// A first conv's currents per pixel class ([`RasterConv::sum_by_class`]).
    classes: Option<ClassTable>,
}

/// The currents of every (tap, class) pair of a first conv summed per pixel class (`classes`):
/// `entries[(tap * classes + class) * pairs + p]` holds steps 2p and 2p + 1.
#[derive(Clone, Debug)]
struct ClassTable {
    classes: usize,
    /// The frame's steps, and registers per entry (steps / 2, rounded up).
    steps: usize,
    pairs: usize,
    entries: Vec<[i16; NARROW]>,
    /// The spikes of each class's trains.
    spikes: Vec<u32>,
}

/// Per-frame buffers of one conv.
#[derive(Clone, Debug)]
struct Scratch {
    /// The collected taps of one position's chunk: tap numbers in field order and their raster
    /// bytes (room for every tap of a field plus the packing slack).
    tap_index: Vec<u32>,
    tap_byte: Vec<u8>,
    /// Membranes of one position, per padded channel.
    membrane: Vec<i32>,
    /// Synaptic ops and output spikes of each position this frame (a twin's are copied).
    ops: Vec<u64>,
    spikes: Vec<u64>,
    twins: Twins,
}

impl RasterConv {
    /// From a PyTorch-layout weight [out, in, kh, kw], the bias and thresholds per out channel.
    pub(crate) fn new(
        (simd, leak, shift): (Simd, Leak, u32),
        shape: &ConvShape,
        weight: &[i8],
        bias: &[i32],
        threshold: &[i32],
    ) -> Result<RasterConv, EngineError> {
        let (ci, co, k) = (shape.in_channels, shape.out_channels, shape.kernel);
        let fan_in = ci * k * k;
        if !(1..=MAX_KERNEL).contains(&k) {
            return Err(EngineError::Unsupported {
                reason: format!(
                    "{}: kernel {k} (the integer engine's convs take sides 1 to {MAX_KERNEL})",
                    shape.name
                ),
            });
        }
        if u32::try_from(fan_in).is_err() {
            return Err(EngineError::Unsupported {
                reason: format!(
                    "{}: {fan_in} taps per receptive field (the integer engine numbers them in u32)",
                    shape.name
                ),
            });
        }
        // The largest |current| of a step, weight units: all taps of the heaviest channel.
        let bound = (0..co)
            .map(|o| {
                let w = &weight[o * fan_in..(o + 1) * fan_in];
                w.iter().map(|&w| i64::from(w).abs()).sum::<i64>()
            })
            .max()
            .unwrap_or(0);
        // Row of tap t = (ky * k + kx) * ci + c, channel o: weight [o][c][ky][kx].
        let w = |t: usize, o: usize| {
            let (tap, c) = (t / ci, t % ci);
            weight[(o * ci + c) * k * k + tap]
        };
        let (rows, lanes) = if bound <= i64::from(i16::MAX) {
            (Rows::Narrow(padded_rows(fan_in, co, w)), NARROW)
        } else {
            (Rows::Wide(padded_rows(fan_in, co, w)), WIDE)
        };
        let channels = co.div_ceil(lanes) * lanes;
        let pad = |v: &[i32], fill: i32| {
            let mut v = v.to_vec();
            v.resize(channels, fill);
            v
        };
        Ok(RasterConv {
            simd,
            geometry: Geometry {
                in_channels: ci,
                out_channels: co,
                kernel: k,
                stride: shape.stride,
                input: shape.input,
                output: shape.output,
            },
            rows,
            neurons: ConvNeurons {
                leak,
                shift,
                bias: pad(bias, 0),
                threshold: pad(threshold, i32::MAX),
            },
            scratch: Scratch {
                tap_index: vec![0; fan_in + PACK_SLACK],
                tap_byte: vec![0; fan_in + PACK_SLACK],
                membrane: vec![0; channels],
                ops: vec![0; shape.output[0] * shape.output[1]],
                spikes: vec![0; shape.output[0] * shape.output[1]],
                twins: Twins::new(shape.input, ci),
            },
            classes: None,
        })
    }

    /// Whether the layer's currents are i16 (its bound fits).
    #[cfg(test)]
    fn narrow(&self) -> bool {
        matches!(self.rows, Rows::Narrow(_))
    }

    /// Output neurons: positions x out channels.
    pub(crate) fn output_len(&self) -> usize {
        self.geometry.output[0] * self.geometry.output[1] * self.geometry.out_channels
    }

    simd_copies! {
        /// All `steps` (<= [`MAX_STEPS`], and at most the rasters' width) of the frame: input
        /// rasters ([first][second][in]) in, output rasters ([first][second][out], overwritten)
        /// out; returns the synaptic ops and the output spikes. `ids`, each input position's
        /// pixel class when the frame has them, lets a conv made to [`RasterConv::sum_by_class`]
        /// sum by class (same results).
        pub(crate) fn fire_frame(
            &mut self,
            rasters: FrameRasters<'_>,
            ids: Option<&[u16]>,
            steps: usize,
        ) -> (u64, u64) = fire_frame_avx2 => fire_frame_pass, by self.simd
    }

    #[inline(always)]
    fn fire_frame_pass(
        &mut self,
        rasters: FrameRasters<'_>,
        ids: Option<&[u16]>,
        steps: usize,
    ) -> (u64, u64) {
        match rasters {
            FrameRasters::Bytes(input, out) => self.frame_on(input, ids, steps, out),
            FrameRasters::Words(input, out) => self.frame_on(input, ids, steps, out),
        }
    }

    /// [`RasterConv::fire_frame`] on rasters of type `W`.
    #[inline(always)]
    fn frame_on<W: Word>(
        &mut self,
        input: &[W],
        ids: Option<&[u16]>,
        steps: usize,
        out: &mut [W],
    ) -> (u64, u64) {
        debug_assert!(
            steps <= W::BITS as usize,
            "{steps} steps in rasters of {}",
            W::BITS
        );
        // (No closure: it would not inherit the kernel copy's target features.)
        if let Some(ids) = ids
            && let Some(counts) = self.frame_by_class(ids, steps, out)
        {
            return counts;
        }
        let (g, simd) = (self.geometry, self.simd);
        let (neurons, scratch) = (&self.neurons, &mut self.scratch);
        // One copy per lane type and leak form (`Frame::run_with`).
        match &self.rows {
            Rows::Narrow(rows) => Frame {
                g,
                rows,
                neurons,
                simd,
            }
            .run_on_rasters(input, steps, out, scratch),
            Rows::Wide(rows) => Frame {
                g,
                rows,
                neurons,
                simd,
            }
            .run_on_rasters(input, steps, out, scratch),
        }
    }
}

/// Where a frame's receptive fields come from: [`Frame::run`] computes each position that is
/// not a twin by [`Fields::position`].
trait Fields<W: Word> {
    /// One position (ox, oy) of `frame` through all steps into its `out` rasters; returns its
    /// synaptic ops.
    fn position<A: MaskLane, const L: usize>(
        &self,
        frame: &Frame<'_, A, L>,
        at: (usize, usize),
        steps: usize,
        out: (&mut [W], &mut Scratch),
        leak: impl Fn(i32, i32) -> i32 + Copy,
    ) -> u64;
}

/// The fields of the input rasters.
struct Rasters<'a, W>(&'a [W]);

impl<W: Word> Fields<W> for Rasters<'_, W> {
    #[inline(always)]
    fn position<A: MaskLane, const L: usize>(
        &self,
        frame: &Frame<'_, A, L>,
        at: (usize, usize),
        steps: usize,
        (out, scratch): (&mut [W], &mut Scratch),
        leak: impl Fn(i32, i32) -> i32 + Copy,
    ) -> u64 {
        frame.position(self.0, at, steps, out, scratch, leak)
    }
}

/// `fan_in` rows of `co` channels (`w(row, channel)`), each padded with zeros to whole blocks of
/// `L` lanes: row r's block b is element `r * blocks + b`.
fn padded_rows<A: From<i8> + Default + Copy, const L: usize>(
    fan_in: usize,
    co: usize,
    w: impl Fn(usize, usize) -> i8,
) -> Vec<[A; L]> {
    let blocks = co.div_ceil(L);
    let mut rows = vec![[A::default(); L]; fan_in * blocks];
    for r in 0..fan_in {
        for o in 0..co {
            rows[r * blocks + o / L][o % L] = A::from(w(r, o));
        }
    }
    rows
}

/// One frame of one conv in lanes `A`, `L` per block, with the leak `leak(v, x)`.
struct Frame<'a, A, const L: usize> {
    g: Geometry,
    rows: &'a [[A; L]],
    neurons: &'a ConvNeurons,
    /// The copy of the tap packing to run.
    simd: Simd,
}

impl<A: MaskLane, const L: usize> Frame<'_, A, L> {
    /// `run` with the neurons' leak as a closure of its own form: the shift form is exact in i32
    /// as in `IntNeurons::update`.
    #[inline(always)]
    fn run_with<W: Word>(
        &self,
        fields: &impl Fields<W>,
        steps: usize,
        out: &mut [W],
        scratch: &mut Scratch,
    ) -> (u64, u64) {
        match self.neurons.leak {
            Leak::Shift(k) => self.run(fields, steps, out, scratch, move |v, x| v + ((x - v) >> k)),
            leak => self.run(fields, steps, out, scratch, move |v, x| leak.apply(v, x)),
        }
    }

    /// [`Frame::run_with`] on the input rasters, their twins found first.
    #[inline(always)]
    fn run_on_rasters<W: Word>(
        &self,
        input: &[W],
        steps: usize,
        out: &mut [W],
        scratch: &mut Scratch,
    ) -> (u64, u64) {
        scratch.twins.build(input, &self.g);
        self.run_with(&Rasters(input), steps, out, scratch)
    }

    /// Every position: copied from a twin or computed; returns the synaptic ops and the output
    /// spikes.
    #[inline(always)]
    fn run<W: Word, F: Fields<W>>(
        &self,
        fields: &F,
        steps: usize,
        out: &mut [W],
        scratch: &mut Scratch,
        leak: impl Fn(i32, i32) -> i32 + Copy,
    ) -> (u64, u64) {
        let (co, width) = (self.g.out_channels, self.g.output[1]);
        let (mut ops, mut spikes) = (0, 0);
        for ox in 0..self.g.output[0] {
            scratch.twins.begin_row(&self.g, ox);
            for oy in 0..width {
                let p = ox * width + oy;
                // The left neighbour, else the one above, when it saw the same rasters.
                let twin = if scratch.twins.left_twin(&self.g, oy) {
                    Some(p - 1)
                } else if scratch.twins.up_twin(&self.g, ox, oy) {
                    Some(p - width)
                } else {
                    None
                };
                (scratch.ops[p], scratch.spikes[p]) = match twin {
                    Some(q) => {
                        // The twin lies before p: disjoint halves, copied without a memmove call.
                        let (before, from_p) = out.split_at_mut(p * co);
                        for (o, &r) in from_p[..co].iter_mut().zip(&before[q * co..][..co]) {
                            *o = r;
                        }
                        (scratch.ops[q], scratch.spikes[q])
                    }
                    None => {
                        // Membranes at rest, outputs clear: the position's fields fill them.
                        let out = &mut out[p * co..(p + 1) * co];
                        out.fill(W::default());
                        scratch.membrane.fill(0);
                        let ops = fields.position(self, (ox, oy), steps, (out, scratch), leak);
                        (
                            ops,
                            out.iter().map(|&r| u64::from(r.into().count_ones())).sum(),
                        )
                    }
                };
                ops += scratch.ops[p];
                spikes += scratch.spikes[p];
            }
        }
        (ops, spikes)
    }

    /// One position through all steps into its `out` rasters; returns its synaptic ops.
    #[inline(always)]
    fn position<W: Word>(
        &self,
        input: &[W],
        (ox, oy): (usize, usize),
        steps: usize,
        out: &mut [W],
        scratch: &mut Scratch,
        leak: impl Fn(i32, i32) -> i32 + Copy,
    ) -> u64 {
        let taps = (&mut scratch.tap_index[..], &mut scratch.tap_byte[..]);
        let membrane = scratch.membrane.as_chunks_mut::<L>().0;
        let mut spikes = 0;
        for first in (0..steps).step_by(CHUNK) {
            let (n, chunk_spikes) =
                self.collect(input, (ox, oy), first, (&mut *taps.0, &mut *taps.1));
            spikes += chunk_spikes;
            let collected = (&taps.0[..n], &taps.1[..n]);
            let args = (collected, &mut *membrane, &mut *out, first, leak);
            match steps - first {
                1 => self.chunk::<W, 1>(args),
                2 => self.chunk::<W, 2>(args),
                3 => self.chunk::<W, 3>(args),
                4 => self.chunk::<W, 4>(args),
                5 => self.chunk::<W, 5>(args),
                6 => self.chunk::<W, 6>(args),
                7 => self.chunk::<W, 7>(args),
                _ => self.chunk::<W, 8>(args),
            }
        }
        spikes * self.g.out_channels as u64
    }

    /// Collects the taps of the field of (ox, oy) whose raster byte of the chunk from step
    /// `first` is nonzero into `taps` (tap numbers in field order, their bytes); returns how many
    /// and the chunk's spikes in the field.
    #[inline(always)]
    fn collect<W: Word>(
        &self,
        input: &[W],
        (ox, oy): (usize, usize),
        first: usize,
        (index, bytes): (&mut [u32], &mut [u8]),
    ) -> (usize, u64) {
        let row_len = self.g.kernel * self.g.in_channels;
        let word = |rasters: &[W; 8]| W::chunk_bytes(rasters, first);
        let mut n = 0;
        for ky in 0..self.g.kernel {
            let start = self.g.field_start(ox, oy, ky);
            let row = &input[start..start + row_len];
            let base = (ky * row_len) as u32;
            (n, _) = pack_words(self.simd, row, base, word, (&mut *index, &mut *bytes), n);
        }
        let spikes: u32 = bytes[..n].iter().map(|b| b.count_ones()).sum();
        (n, u64::from(spikes))
    }

    /// `S` steps from step `first` of one position: the collected taps in, membranes
    /// (per block) carried, spikes into bits `first..first + S` of `out`.
    #[inline(always)]
    #[allow(clippy::type_complexity)]
    fn chunk<W: Word, const S: usize>(
        &self,
        ((taps, bytes), membrane, out, first, leak): (
            (&[u32], &[u8]),
            &mut [[i32; L]],
            &mut [W],
            usize,
            impl Fn(i32, i32) -> i32,
        ),
    ) {
        let blocks = membrane.len();
        let bias = self.neurons.bias.as_chunks::<L>().0;
        let threshold = self.neurons.threshold.as_chunks::<L>().0;
        let shift = self.neurons.shift;
        for (b, v) in membrane.iter_mut().enumerate() {
            // Row t: this block's currents at step first + t, one register each.
            let mut current = [[A::default(); L]; S];
            for (&tap, &byte) in taps.iter().zip(bytes) {
                let w = &self.rows[tap as usize * blocks + b];
                let masks = A::step_masks(byte);
                for (current, &mask) in current.iter_mut().zip(masks) {
                    for (x, &w) in current.iter_mut().zip(w) {
                        *x = *x + (w & mask);
                    }
                }
            }
            let channels = out.len().saturating_sub(b * L).min(L);
            let params = (&bias[b], &threshold[b], shift);
            advance(
                &current,
                v,
                params,
                &leak,
                (&mut out[b * L..][..channels], first),
            );
        }
    }
}

/// A block of neurons' biases and thresholds, and the membrane shift.
type NeuronParams<'a, const L: usize> = (&'a [i32; L], &'a [i32; L], u32);

/// One block of `L` neurons through `S` steps from step `first`: row t of `current` their
/// currents at step first + t (weight units), membranes `v` carried over, spikes into bits
/// `first..first + S` of `out` (the block's channels, at most `L`).
#[inline(always)]
fn advance<A: Lane, W: Word, const L: usize, const S: usize>(
    current: &[[A; L]; S],
    v: &mut [i32; L],
    (bias, threshold, shift): NeuronParams<'_, L>,
    leak: impl Fn(i32, i32) -> i32,
    (out, first): (&mut [W], usize),
) {
    let mut fired = [0u8; L];
    for (t, current) in current.iter().enumerate() {
        for o in 0..L {
            let x = (current[o].widen() << shift) + bias[o];
            let u = leak(v[o], x);
            let fire = u >= threshold[o];
            v[o] = u - i32::from(fire) * threshold[o];
            fired[o] |= u8::from(fire) << t;
        }
    }
    for (o, &f) in out.iter_mut().zip(&fired) {
        *o = *o | W::from_bits(u64::from(f) << first);
    }
}

/// Which input positions differ from the one `stride` columns to their left (`left`) or `stride`
/// rows above (`up`): per input row one bit per position, in whole u64 words plus one of padding,
/// so that any run of up to [`MAX_KERNEL`] bits lies in two adjacent words. Bit y of row x's `up`
/// bits is position (x, y) against (x - stride, y); bit i of its `left` bits is (x, i + stride)
/// against (x, i), so that each row is one comparison of two runs of positions. Two horizontally
/// adjacent output fields are equal exactly when none of the later field's positions differs from
/// its left-hand partner: with the field's kernel rows ORed once per output row
/// ([`Twins::begin_row`]), one bit-range test per field.
///
/// Positions whose rasters fit a u32 (the encoder's three bytes) are compared by key.
#[derive(Clone, Debug)]
struct Twins {
    /// Words per input row.
    words: usize,
    left: Vec<u64>,
    up: Vec<u64>,
    /// The ORs of `left` and `up` over the kernel rows of the output row last begun.
    row_left: Vec<u64>,
    row_up: Vec<u64>,
    /// Per input position, its rasters in one u32 when they fit: equal exactly when the rasters
    /// are, one comparison instead of one per channel (allocated for inputs of
    /// [`KEYED_CHANNELS`] channels only).
    keys: Vec<u32>,
}

/// Channels of the inputs whose byte rasters are compared by key (the encoders' three).
const KEYED_CHANNELS: usize = 3;

/// The largest kernel side: a field row's bits must fit the window [`range_clear`] reads.
pub(crate) const MAX_KERNEL: usize = 64;

impl Twins {
    fn new(input: [usize; 2], in_channels: usize) -> Twins {
        let words = input[1].div_ceil(64) + 1;
        let keyed = in_channels == KEYED_CHANNELS;
        Twins {
            words,
            left: vec![0; input[0] * words],
            up: vec![0; input[0] * words],
            row_left: vec![0; words],
            row_up: vec![0; words],
            keys: vec![0; if keyed { input[0] * input[1] } else { 0 }],
        }
    }

    /// The bits of this frame's `input` rasters. The trunk's input widths have a copy each
    /// (the comparison of a position's rasters unrolled).
    #[inline(always)]
    fn build<W: Word>(&mut self, input: &[W], g: &Geometry) {
        match g.in_channels {
            KEYED_CHANNELS if W::BITS == 8 => self.build_keyed::<W, KEYED_CHANNELS>(input, g),
            3 => self.build_fixed::<W, 3>(input, g),
            8 => self.build_fixed::<W, 8>(input, g),
            16 => self.build_fixed::<W, 16>(input, g),
            _ => self.build_any(input, g),
        }
    }

    /// The bits of `CI` channels of rasters whose bits fit a key.
    #[inline(always)]
    fn build_keyed<W: Word, const CI: usize>(&mut self, input: &[W], g: &Geometry) {
        debug_assert!(CI as u32 * W::BITS <= u32::BITS);
        let mut keys = std::mem::take(&mut self.keys);
        for (k, position) in keys.iter_mut().zip(input.as_chunks::<CI>().0) {
            *k = key::<W>(position);
        }
        self.build_on(g, &keys, |a, b| a != b);
        self.keys = keys;
    }

    #[inline(always)]
    fn build_fixed<W: Word, const CI: usize>(&mut self, input: &[W], g: &Geometry) {
        self.build_on(g, input.as_chunks::<CI>().0, |a, b| differs(a, b));
    }

    /// The bits of the positions `positions` (one element each, row by row) with `differ`.
    #[inline(always)]
    fn build_on<P>(&mut self, g: &Geometry, positions: &[P], differ: impl Fn(&P, &P) -> bool) {
        self.build_with(
            g,
            |row: usize, partner: usize, n: usize, bits: &mut [u64]| {
                let (a, b) = (&positions[row..][..n], &positions[partner..][..n]);
                set_bits(bits, n, |i| differ(&a[i], &b[i]));
            },
        );
    }

    fn build_any<W: Word>(&mut self, input: &[W], g: &Geometry) {
        let ci = g.in_channels;
        let position = |p: usize| &input[p * ci..][..ci];
        self.build_with(
            g,
            |row: usize, partner: usize, n: usize, bits: &mut [u64]| {
                set_bits(bits, n, |i| {
                    differs(position(row + i), position(partner + i))
                });
            },
        );
    }

    /// The bits of every row, `compare(row, partner, n, bits)` setting bit i of `bits` to whether
    /// input positions `row + i` and `partner + i` differ, for i < n (the other bits clear).
    /// Bit i of a row's `left` bits compares column i + stride with column i; bit y of its `up`
    /// bits compares it with the row `stride` above (rows without one: clear).
    #[inline(always)]
    fn build_with(
        &mut self,
        g: &Geometry,
        mut compare: impl FnMut(usize, usize, usize, &mut [u64]),
    ) {
        let ([h, w], s, words) = (g.input, g.stride, self.words);
        for x in 0..h {
            let row = x * w;
            let (left, up) = (
                &mut self.left[x * words..][..words],
                &mut self.up[x * words..][..words],
            );
            compare(row + s, row, w.saturating_sub(s), left);
            if x >= s {
                compare(row, row - s * w, w, up);
            } else {
                up.fill(0);
            }
        }
    }

    /// ORs the bits of the kernel rows of output row `ox`, for [`Twins::left_twin`] and
    /// [`Twins::up_twin`] on its fields.
    #[inline(always)]
    fn begin_row(&mut self, g: &Geometry, ox: usize) {
        let words = self.words;
        self.row_left.fill(0);
        self.row_up.fill(0);
        for x in ox * g.stride..ox * g.stride + g.kernel {
            let (left, up) = (
                &self.left[x * words..][..words],
                &self.up[x * words..][..words],
            );
            for ((o, &l), (p, &u)) in self
                .row_left
                .iter_mut()
                .zip(left)
                .zip(self.row_up.iter_mut().zip(up))
            {
                *o |= l;
                *p |= u;
            }
        }
    }

    /// Whether the field of (ox, oy) equals that of (ox, oy - 1), `ox` the row last begun.
    #[inline(always)]
    fn left_twin(&self, g: &Geometry, oy: usize) -> bool {
        // Bit i of the left bits compares column i + stride with column i.
        oy > 0 && range_clear(&self.row_left, (oy - 1) * g.stride, g.kernel)
    }

    /// Whether the field of (ox, oy) equals that of (ox - 1, oy), `ox` the row last begun.
    #[inline(always)]
    fn up_twin(&self, g: &Geometry, ox: usize, oy: usize) -> bool {
        ox > 0 && range_clear(&self.row_up, oy * g.stride, g.kernel)
    }
}

/// Sets bit i of `bits` to `differ(i)` for i < n and clears the others, a word at a time.
#[inline(always)]
fn set_bits(bits: &mut [u64], n: usize, differ: impl Fn(usize) -> bool) {
    for (j, word) in bits.iter_mut().enumerate() {
        let (lo, hi) = (64 * j, n.min(64 * (j + 1)));
        let mut w = 0;
        for i in lo..hi {
            w |= u64::from(differ(i)) << (i - lo);
        }
        *word = w;
    }
}

/// Whether bits `start..start + len` (`len` <= [`MAX_KERNEL`]) of `bits` are all clear; the
/// word after the one holding `start` must exist.
#[inline(always)]
fn range_clear(bits: &[u64], start: usize, len: usize) -> bool {
    let (i, offset) = (start / 64, start % 64);
    // The two words' bits from `start` on; `<< 1 << 63 - offset` is 0 at offset 0.
    let window = bits[i] >> offset | bits[i + 1] << 1 << (63 - offset);
    debug_assert!((1..=MAX_KERNEL).contains(&len));
    window & (u64::MAX >> (64 - len)) == 0
}

/// The key of one position's rasters (channel c in bits `c * W::BITS..`; they must fit a u32).
#[inline(always)]
fn key<W: Word>(rasters: &[W]) -> u32 {
    // `checked_shl`: the copy for u64 rasters is never called, but compiled.
    let fold = |k: u32, &r: &W| k.checked_shl(W::BITS).unwrap_or(0) | r.into() as u32;
    rasters.iter().rev().fold(0, fold)
}

/// Whether two positions' rasters differ (branch-free).
#[inline(always)]
fn differs<W: Word>(a: &[W], b: &[W]) -> bool {
    a.iter()
        .zip(b)
        .fold(W::default(), |d, (&x, &y)| d | (x ^ y))
        != W::default()
}

/// The events of step `t` of a layer's rasters into (index, 1) pairs via `push`.
pub(crate) fn step_events<W: Word>(raster: &[W], t: usize, mut push: impl FnMut(u32)) {
    for (i, &r) in raster.iter().enumerate() {
        if r.into() >> t & 1 != 0 {
            push(i as u32);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(super) fn hash(seed: u64, i: usize) -> u64 {
        let mut z = seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z ^ (z >> 27)
    }

    pub(super) fn shape(ci: usize, co: usize, k: usize, s: usize, input: [usize; 2]) -> ConvShape {
        let out = |n: usize| (n - k) / s + 1;
        ConvShape {
            name: "c".into(),
            in_channels: ci,
            out_channels: co,
            kernel: k,
            stride: s,
            input,
            output: [out(input[0]), out(input[1])],
        }
    }

    /// Rasters of `steps` bits: position 0's repeated (a background) except islands of random
    /// rasters at about one position in `island`, so that some fields have twins and some not.
    fn rasters(shape: &ConvShape, steps: usize, seed: u64, island: u64) -> Vec<u64> {
        let all = u64::MAX >> (MAX_STEPS - steps);
        let ci = shape.in_channels;
        let random = |i: usize| match hash(seed, i) % 4 {
            0 => 0,
            1 => all,
            _ => hash(seed ^ 1, i) & all,
        };
        let background: Vec<u64> = (0..ci).map(random).collect();
        let positions = shape.input[0] * shape.input[1];
        (0..positions)
            .flat_map(|p| {
                let own = hash(seed ^ 2, p).is_multiple_of(island);
                (0..ci).map(move |c| (own, p * ci + c, c))
            })
            .map(|(own, i, c)| if own { random(i) } else { background[c] })
            .collect()
    }

    /// The oracle: per step, per output neuron, the sum of the weights of the taps firing at
    /// that step (i64), then the leak of `Leak::apply`, threshold and subtractive reset; the ops
    /// are one per (output neuron, firing tap).
    fn step_by_step(
        shape: &ConvShape,
        (weight, bias, threshold): (&[i8], &[i32], &[i32]),
        (leak, shift): (Leak, u32),
        input: &[u64],
        steps: usize,
    ) -> (Vec<u64>, u64) {
        let (ci, co, k, s) = (
            shape.in_channels,
            shape.out_channels,
            shape.kernel,
            shape.stride,
        );
        let [oh, ow] = shape.output;
        let mut out = vec![0u64; oh * ow * co];
        let mut membrane = vec![0i32; out.len()];
        let mut ops = 0;
        for t in 0..steps {
            for ox in 0..oh {
                for oy in 0..ow {
                    for o in 0..co {
                        let mut current = 0i64;
                        for c in 0..ci {
                            for ky in 0..k {
                                for kx in 0..k {
                                    let (x, y) = (ox * s + ky, oy * s + kx);
                                    let r = input[(x * shape.input[1] + y) * ci + c];
                                    if r >> t & 1 == 1 {
                                        current +=
                                            i64::from(weight[((o * ci + c) * k + ky) * k + kx]);
                                        ops += 1;
                                    }
                                }
                            }
                        }
                        let n = (ox * ow + oy) * co + o;
                        let x = i32::try_from((current << shift) + i64::from(bias[o])).unwrap();
                        let v = leak.apply(membrane[n], x);
                        let fire = v >= threshold[o];
                        membrane[n] = if fire { v - threshold[o] } else { v };
                        out[n] |= u64::from(fire) << t;
                    }
                }
            }
        }
        (out, ops)
    }

    /// Weights in ±127 (`heavy`: channel 0 all +127, the others of magnitude 100 and more, so
    /// that the sums leave i16), biases and thresholds that make the neurons fire sometimes.
    pub(super) fn parameters(
        shape: &ConvShape,
        seed: u64,
        heavy: bool,
    ) -> (Vec<i8>, Vec<i32>, Vec<i32>) {
        let (co, fan_in) = (
            shape.out_channels,
            shape.in_channels * shape.kernel * shape.kernel,
        );
        let weight = (0..co * fan_in)
            .map(|i| {
                let h = hash(seed, i);
                let magnitude = if heavy { 100 + h % 28 } else { h % 128 } as i8;
                match (heavy && i < fan_in, h >> 40 & 1) {
                    (true, _) => 127,
                    (false, 0) => magnitude,
                    (false, _) => -magnitude,
                }
            })
            .collect();
        let unit = (fan_in as i32 * 8) << 8;
        let bias = (0..co)
            .map(|o| (hash(seed ^ 3, o) % 512) as i32 - 256)
            .collect();
        let threshold = (0..co)
            .map(|o| 1 + (hash(seed ^ 4, o) % unit as u64) as i32)
            .collect();
        (weight, bias, threshold)
    }

    #[test]
    fn narrow_and_wide_layers_equal_step_by_step_for_every_copy() {
        // (ci, co, k, stride, input, heavy): widths that fill a block, pad one, or take several.
        for (ci, co, k, s, input, heavy) in [
            (3, 8, 7, 3, [23, 26], false),
            (8, 16, 5, 3, [17, 14], false),
            (16, 16, 3, 1, [8, 9], false),
            (2, 6, 3, 2, [9, 8], false),
            (4, 20, 3, 1, [7, 8], false),
            (16, 8, 5, 1, [8, 9], true),
            (16, 20, 5, 2, [9, 11], true),
        ] {
            let shape = shape(ci, co, k, s, input);
            let (weight, bias, threshold) = parameters(&shape, ci as u64 * 31 + co as u64, heavy);
            for (leak, steps, seed) in [
                (Leak::Shift(1), 5, 1),
                (Leak::Shift(0), 8, 2),
                (Leak::Multiplier(21_845), 13, 3),
                (Leak::Shift(2), 64, 4),
                (Leak::Shift(1), 1, 5),
            ] {
                let input = rasters(&shape, steps, seed, 6);
                let params = (&weight[..], &bias[..], &threshold[..]);
                let (want, want_ops) = step_by_step(&shape, params, (leak, 8), &input, steps);
                assert!(
                    want.iter().any(|&r| r != 0) && want.contains(&0),
                    "ci {ci} co {co}: the oracle's spikes test nothing"
                );
                for simd in Simd::available() {
                    let mut conv =
                        RasterConv::new((simd, leak, 8), &shape, &weight, &bias, &threshold)
                            .unwrap();
                    assert_eq!(conv.narrow(), !heavy, "ci {ci} co {co}: lane choice");
                    let what = format!("ci {ci} co {co} {leak:?} {steps} steps {simd:?}");
                    let want_spikes: u64 = want.iter().map(|r| u64::from(r.count_ones())).sum();
                    let check = |(out, (ops, spikes)): (Vec<u64>, (u64, u64)), width: &str| {
                        assert_eq!(out, want, "{what} {width}");
                        assert_eq!((ops, spikes), (want_ops, want_spikes), "{what} {width}");
                    };
                    // Outputs start as all ones: every bit must be written.
                    let mut out = vec![u64::MAX; conv.output_len()];
                    let counts = conv.fire_frame(u64::frame(&input, &mut out), None, steps);
                    check((out, counts), "words");
                    // Byte rasters too where they hold the steps.
                    if steps <= 8 {
                        let bytes: Vec<u8> = input.iter().map(|&r| r as u8).collect();
                        let mut out = vec![u8::MAX; conv.output_len()];
                        let counts = conv.fire_frame(u8::frame(&bytes, &mut out), None, steps);
                        check(
                            (out.iter().map(|&r| u64::from(r)).collect(), counts),
                            "bytes",
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn keys_tell_every_bit_of_every_channel_apart() {
        let position = [0x15u8, 0x2a, 0x3f];
        let mut seen = vec![key(&position)];
        for c in 0..3 {
            for bit in 0..8 {
                let mut other = position;
                other[c] ^= 1 << bit;
                seen.push(key(&other));
            }
        }
        seen.sort_unstable();
        seen.dedup();
        assert_eq!(seen.len(), 1 + 3 * 8);
    }

    #[test]
    fn twins_are_exactly_the_equal_fields() {
        for (ci, k, s, input, island) in [
            (3, 7, 3, [29, 32], 60),
            (8, 3, 2, [15, 13], 12),
            (16, 3, 1, [9, 10], 20),
            (5, 2, 1, [6, 7], 6),
            // Rows of several bit words: fields across the words' boundaries.
            (3, 5, 3, [14, 140], 40),
            (8, 7, 1, [9, 131], 30),
        ] {
            let shape = shape(ci, 4, k, s, input);
            let conv = RasterConv::new(
                (Simd::Portable, Leak::Shift(1), 8),
                &shape,
                &vec![1; 4 * ci * k * k],
                &[0; 4],
                &[1; 4],
            )
            .unwrap();
            let g = conv.geometry;
            let input = rasters(&shape, 5, ci as u64, island);
            let mut twins = Twins::new(shape.input, ci);
            twins.build(&input, &g);
            // The same rasters as bytes (three channels: compared by key).
            let bytes: Vec<u8> = input.iter().map(|&r| r as u8).collect();
            let mut byte_twins = Twins::new(shape.input, ci);
            byte_twins.build(&bytes, &g);
            let field = |ox: usize, oy: usize| {
                (0..k)
                    .flat_map(|ky| {
                        let start = g.field_start(ox, oy, ky);
                        input[start..start + k * ci].to_vec()
                    })
                    .collect::<Vec<_>>()
            };
            let (mut left, mut up) = (0, 0);
            for ox in 0..shape.output[0] {
                twins.begin_row(&g, ox);
                byte_twins.begin_row(&g, ox);
                for oy in 0..shape.output[1] {
                    let l = oy > 0 && field(ox, oy) == field(ox, oy - 1);
                    let u = ox > 0 && field(ox, oy) == field(ox - 1, oy);
                    for (twins, width) in [(&twins, "words"), (&byte_twins, "bytes")] {
                        let at = format!("ci {ci} ({ox}, {oy}) {width}");
                        assert_eq!(twins.left_twin(&g, oy), l, "{at} left");
                        assert_eq!(twins.up_twin(&g, ox, oy), u, "{at} up");
                    }
                    (left, up) = (left + usize::from(l), up + usize::from(u));
                }
            }
            let fields = shape.output[0] * shape.output[1];
            assert!(
                left > 0 && up > 0 && left < fields && up < fields,
                "ci {ci}: {left} left and {up} up twins of {fields} test nothing"
            );
        }
    }
}
