//! A convolution and its LIF neurons over a chunk of up to eight time steps at once, driven by a
//! spike raster: one byte per input neuron whose bit j says "spike at step j of the chunk".
//!
//! The trunk's first layers see the same input positions fire at many steps (an empty
//! pseudo-image cell fires its first membership function every step), so re-enumerating taps and
//! re-loading output rows per step, as a per-step scatter does, repeats the same work T times.
//! Here each output position is visited once per chunk: its receptive field's nonzero raster
//! bytes are collected (one byte test per input neuron in the field), then for each step the
//! weight rows of that step's events are added to a current held in registers, in receptive-field
//! order (ky, kx, c) - ascending input index, the order of the module doc of [`super`] - and the
//! position's neurons advance one LIF step ([`Lif::advance`]) right away. A silent slot of a
//! collected byte adds its weight masked to +0.0, which can only turn a current of -0.0 into +0.0
//! (x + 0.0 == x for every other x), a difference no spike test, reset or later sum can see. When
//! every collected byte fires at every step of the chunk, the current is the same sum at each step
//! and is computed once.
//!
//! Sensor frames are mostly background, and so are the feature maps computed from them: a
//! position whose receptive field holds only copies of position 0's bytes takes the outcome of
//! the last such position when it starts the chunk from the same membranes ([`SharedField`]), and
//! the index writes such copies from a summary of position 0 instead of testing their bytes.
//!
//! The currents of a block of up to eight output channels are held as one row per step of the
//! chunk (one register each), and the kernel is compiled once per chunk length, so a 5-step chunk
//! adds 5 masked rows per collected byte, not 8. Output widths 4, 8, 16 and 32 have these
//! register-resident copies; other widths run step by step through the event scatter of
//! [`EventConv::scatter`]. On x86-64 a second copy is compiled for AVX2 (an 8-channel row in one
//! register), run when the engine's [`Simd`] choice says so; the portable copy runs on every
//! other CPU and in the tests beside it.

use super::EventConv;
use crate::events::Events;
use crate::neuron::Lif;
use crate::simd::Simd;

/// Most steps of one chunk: the bits of a raster byte.
pub(crate) const CHUNK_STEPS: usize = 8;

/// The kernel copy one layer runs and its scratch, allocated at load.
#[derive(Clone, Debug)]
pub(crate) struct ChunkScratch {
    simd: Simd,
    /// The input raster's nonzero bytes of this chunk.
    nonzero: NonzeroIndex,
    /// Per-step path (widths without a register copy): one step's input events and current.
    events: Events,
    current: Vec<f32>,
}

/// The nonzero bytes of an input raster in ascending order, with prefix counts per input
/// position, so that the nonzero bytes of any run of whole positions (one kernel row of one
/// receptive field) are one range of the list. Built once per chunk: each input byte is tested
/// once, not once per output it reaches. The counts also say which positions differ from a
/// reference position (the first), so a receptive field made only of copies of it is recognised
/// in `kernel` range lookups ([`EventConv::field_uniform`]).
#[derive(Clone, Debug)]
struct NonzeroIndex {
    /// Raster index and byte of each nonzero byte.
    index: Vec<u32>,
    masks: Vec<u8>,
    /// `before[p]` = (nonzero bytes before position p, bytes before position p that are neither
    /// 0 nor `full`, positions before p whose bytes differ from position 0's); one entry per
    /// position rather than per byte keeps the writes of a build `in_channels` times smaller.
    before: Vec<[u32; 3]>,
}

impl NonzeroIndex {
    /// An index of rasters of `len` bytes, `positions` positions of equal width.
    fn new(len: usize, positions: usize) -> NonzeroIndex {
        NonzeroIndex {
            index: vec![0; len],
            masks: vec![0; len],
            before: vec![[0; 3]; positions + 1],
        }
    }

    /// Indexes `input` (length as at construction), positions of `ci` bytes with `taps[p]` valid
    /// taps each; `full` is the byte of a neuron firing at every step. Returns the spikes times
    /// their taps (the fan-out over the output channels). The trunk's widths have a copy each
    /// (the per-byte loop unrolled).
    #[inline(always)]
    fn build(&mut self, input: &[u8], ci: usize, taps: &[u32], full: u8) -> u64 {
        match ci {
            3 => self.build_fixed::<3>(input, taps, full),
            8 => self.build_fixed::<8>(input, taps, full),
            16 => self.build_fixed::<16>(input, taps, full),
            _ => self.build_any(input, ci, taps, full),
        }
    }

    /// `as_chunks` with the width a constant, which drops the slice length checks that the same
    /// loop over `chunks_exact(ci)` keeps even with `ci` constant-propagated (the instruction
    /// counts are in docs/bench/README.md), so the scaffold of [`NonzeroIndex::build_any`] is
    /// written twice.
    #[inline(always)]
    fn build_fixed<const CI: usize>(&mut self, input: &[u8], taps: &[u32], full: u8) -> u64 {
        let positions = input.as_chunks::<CI>().0;
        let reference = positions.first().copied().unwrap_or([0; CI]);
        let summary = Reference::of(&reference, full);
        let mut counts = BuildCounts::new(full);
        // Local slices: a byte store through `self.masks` could otherwise alias the vectors'
        // own pointers and lengths, which would then be reloaded for every byte.
        let (index, masks) = (&mut self.index[..], &mut self.masks[..]);
        for (p, ((bytes, before), &taps)) in
            positions.iter().zip(&mut self.before).zip(taps).enumerate()
        {
            *before = counts.totals();
            if *bytes == reference {
                counts.reference_copy(p * CI, taps, &summary, index, masks);
            } else {
                counts.differing += 1;
                counts.position(p * CI, bytes, taps, index, masks);
            }
        }
        self.before[input.len() / CI] = counts.totals();
        counts.reached
    }

    fn build_any(&mut self, input: &[u8], ci: usize, taps: &[u32], full: u8) -> u64 {
        let reference = &input[..ci.min(input.len())];
        let mut counts = BuildCounts::new(full);
        let (index, masks) = (&mut self.index[..], &mut self.masks[..]);
        let positions = input.chunks_exact(ci).zip(&mut self.before);
        for (p, ((bytes, before), &taps)) in positions.zip(taps).enumerate() {
            *before = counts.totals();
            counts.differing += u32::from(bytes != reference);
            counts.position(p * ci, bytes, taps, index, masks);
        }
        self.before[input.len() / ci] = counts.totals();
        counts.reached
    }

    /// The list positions of the nonzero bytes of input positions `start..end`, and how many of
    /// them are neither 0 nor `full`.
    #[inline(always)]
    fn range(&self, start: usize, end: usize) -> (std::ops::Range<usize>, u32) {
        let ([lo, p0, _], [hi, p1, _]) = (self.before[start], self.before[end]);
        (lo as usize..hi as usize, p1 - p0)
    }

    /// True when input positions `start..end` all hold position 0's bytes.
    #[inline(always)]
    fn all_reference(&self, start: usize, end: usize) -> bool {
        self.before[start][2] == self.before[end][2]
    }
}

/// Running totals of a [`NonzeroIndex`] build.
struct BuildCounts {
    /// The byte of a neuron firing at every step.
    full: u8,
    /// Nonzero bytes so far.
    n: u32,
    /// Nonzero bytes so far that are not `full`.
    partial: u32,
    /// Positions so far whose bytes differ from position 0's.
    differing: u32,
    /// Spikes times taps so far.
    reached: u64,
}

/// Position 0's bytes as a fixed-width build writes them, so that each copy of them is indexed
/// without testing its bytes again (most positions of a sensor frame are background): its
/// nonzero bytes' offsets and values first (the rest zero), and its counts.
struct Reference<const CI: usize> {
    offsets: [u32; CI],
    masks: [u8; CI],
    nonzero: u32,
    partial: u32,
    spikes: u32,
}

impl<const CI: usize> Reference<CI> {
    fn of(bytes: &[u8; CI], full: u8) -> Reference<CI> {
        let mut r = Reference {
            offsets: [0; CI],
            masks: [0; CI],
            nonzero: 0,
            partial: 0,
            spikes: 0,
        };
        for (c, &m) in bytes.iter().enumerate().filter(|&(_, &m)| m != 0) {
            let at = r.nonzero as usize;
            (r.offsets[at], r.masks[at]) = (c as u32, m);
            r.nonzero += 1;
            r.partial += u32::from(m != full);
            r.spikes += m.count_ones();
        }
        r
    }
}

impl BuildCounts {
    fn new(full: u8) -> BuildCounts {
        BuildCounts {
            full,
            n: 0,
            partial: 0,
            differing: 0,
            reached: 0,
        }
    }

    /// The prefix counts of the positions indexed so far (`NonzeroIndex::before`).
    fn totals(&self) -> [u32; 3] {
        [self.n, self.partial, self.differing]
    }

    /// Indexes a position (with `taps` valid taps) that holds position 0's bytes, the first at
    /// raster index `first`: all `CI` slots are written (a fixed-width copy; the slots past its
    /// nonzero bytes are overwritten by the next position), and the counts advance by its own.
    #[inline(always)]
    fn reference_copy<const CI: usize>(
        &mut self,
        first: usize,
        taps: u32,
        reference: &Reference<CI>,
        index: &mut [u32],
        masks: &mut [u8],
    ) {
        // `n` counts the nonzero bytes before this position, so `n + CI` <= its end <= the length.
        let at = self.n as usize;
        let slots = index[at..][..CI].iter_mut().zip(&reference.offsets);
        for (i, &c) in slots {
            *i = first as u32 + c;
        }
        masks[at..][..CI].copy_from_slice(&reference.masks);
        self.n += reference.nonzero;
        self.partial += reference.partial;
        self.reached += u64::from(reference.spikes * taps);
    }

    /// Indexes the bytes of one position (with `taps` valid taps), the first at raster index
    /// `first`.
    #[inline(always)]
    fn position(
        &mut self,
        first: usize,
        bytes: &[u8],
        taps: u32,
        index: &mut [u32],
        masks: &mut [u8],
    ) {
        let mut spikes = 0;
        for (c, &m) in bytes.iter().enumerate() {
            // Branch-free: always write, advance only past a nonzero byte.
            let at = self.n as usize;
            index[at] = (first + c) as u32;
            masks[at] = m;
            self.n += u32::from(m != 0);
            self.partial += u32::from((m != 0) & (m != self.full));
            spikes += m.count_ones();
        }
        self.reached += u64::from(spikes * taps);
    }
}

/// The body of [`EventConv::fire_chunk`], compiled into each of its copies: one copy
/// of [`EventConv::fire_rows`] per register width and chunk length (the step count fixes how many
/// step rows the currents hold, so silent lanes of a short chunk cost nothing).
macro_rules! chunk_entry {
    ($conv:expr, $steps:expr, $args:tt) => {{
        let (input, lif, membrane, out, scratch) = $args;
        let co = $conv.shape.out_channels;
        if !matches!(co, 4 | 8 | 16 | 32) {
            return $conv.fire_steps(input, $steps, lif, membrane, out, scratch);
        }
        let full = ((1u16 << $steps) - 1) as u8;
        let reached =
            scratch
                .nonzero
                .build(input, $conv.shape.in_channels, &$conv.tap_counts, full);
        let args = (lif, membrane, out, scratch);
        match co {
            4 => by_steps!($conv, 4, 4, $steps, args),
            8 => by_steps!($conv, 8, 8, $steps, args),
            16 => by_steps!($conv, 16, 8, $steps, args),
            _ => by_steps!($conv, 32, 8, $steps, args),
        }
        reached * co as u64
    }};
}

/// [`EventConv::fire_rows`] for `CO` channels in blocks of `CB`, chunk length `$steps` (1..=8).
macro_rules! by_steps {
    ($conv:expr, $co:literal, $cb:literal, $steps:expr, $args:tt) => {{
        let (lif, membrane, out, scratch) = $args;
        match $steps {
            1 => $conv.fire_rows::<$co, $cb, 1>(lif, membrane, out, scratch),
            2 => $conv.fire_rows::<$co, $cb, 2>(lif, membrane, out, scratch),
            3 => $conv.fire_rows::<$co, $cb, 3>(lif, membrane, out, scratch),
            4 => $conv.fire_rows::<$co, $cb, 4>(lif, membrane, out, scratch),
            5 => $conv.fire_rows::<$co, $cb, 5>(lif, membrane, out, scratch),
            6 => $conv.fire_rows::<$co, $cb, 6>(lif, membrane, out, scratch),
            7 => $conv.fire_rows::<$co, $cb, 7>(lif, membrane, out, scratch),
            _ => $conv.fire_rows::<$co, $cb, 8>(lif, membrane, out, scratch),
        }
    }};
}

impl EventConv {
    /// Scratch for [`EventConv::fire_chunk`] on this layer, running the copy `simd` selects.
    pub(crate) fn chunk_scratch(&self, simd: Simd) -> ChunkScratch {
        let per_step = !matches!(self.shape.out_channels, 4 | 8 | 16 | 32);
        let (events, outputs, indexed) = if per_step {
            (self.shape.input_len(), self.output_len(), 0)
        } else {
            (0, 0, self.shape.input_len())
        };
        ChunkScratch {
            simd,
            nonzero: NonzeroIndex::new(indexed, indexed / self.shape.in_channels),
            events: Events::with_capacity(events),
            current: vec![0.0; outputs],
        }
    }

    simd_copies! {
        /// Runs `steps` (1..=8) steps of this layer's binary LIF neurons `lif` on the input raster
        /// `input` (one byte per input element, bit j = spike at step j; bits at and above `steps`
        /// clear): `membrane` (one per output element) carries over from the previous chunk, and
        /// `out` receives the output raster (bit j = spike at step j, higher bits clear). Returns
        /// the synaptic ops: the fan-out of every input spike. Results equal `steps` rounds of
        /// [`EventConv::scatter`] of that step's events followed by [`Lif::update`]. Runs the copy
        /// `scratch` was made for.
        pub(crate) fn fire_chunk(
            &self,
            input: &[u8],
            steps: usize,
            lif: &Lif,
            membrane: &mut [f32],
            out: &mut [u8],
            scratch: &mut ChunkScratch,
        ) -> u64 = fire_chunk_avx2 => chunk_pass, by scratch.simd
    }

    /// The loop of [`EventConv::fire_chunk`], inlined into each of its copies.
    #[inline(always)]
    fn chunk_pass(
        &self,
        input: &[u8],
        steps: usize,
        lif: &Lif,
        membrane: &mut [f32],
        out: &mut [u8],
        scratch: &mut ChunkScratch,
    ) -> u64 {
        assert!(
            (1..=CHUNK_STEPS).contains(&steps)
                && input.len() == self.shape.input_len()
                && membrane.len() == self.output_len()
                && out.len() == self.output_len(),
            "chunk buffers do not fit the layer"
        );
        chunk_entry!(self, steps, (input, lif, membrane, out, scratch))
    }

    /// The register-resident kernel for `CO` output channels, in blocks of `CB` (CO / CB
    /// blocks), over a chunk of `S` steps: every output position once, from the input raster's
    /// index in `scratch` (built for this chunk). Positions whose field holds only copies of
    /// position 0's bytes share one computation ([`SharedField`]).
    #[inline(always)]
    fn fire_rows<const CO: usize, const CB: usize, const S: usize>(
        &self,
        lif: &Lif,
        membrane: &mut [f32],
        out: &mut [u8],
        scratch: &ChunkScratch,
    ) {
        let index = &scratch.nonzero;
        let membrane = membrane.as_chunks_mut::<CO>().0;
        let out = out.as_chunks_mut::<CO>().0;
        let mut shared: Option<SharedField<CO>> = None;
        let fields = membrane
            .iter_mut()
            .zip(out.iter_mut())
            .zip(self.field_origins());
        for ((v, bits), o) in fields {
            let uniform = self.field_uniform(index, o);
            if let Some(done) = shared.as_ref().filter(|s| uniform && s.starts_from(v)) {
                (*v, *bits) = (done.end, done.bits);
                continue;
            }
            let start = *v;
            self.fire_position::<CO, CB, S>(lif, index, o, v, bits);
            if uniform {
                shared = Some(SharedField {
                    start,
                    end: *v,
                    bits: *bits,
                });
            }
        }
    }

    /// One chunk of the output position whose field starts at input position `o`: its membranes
    /// `v` advance `S` steps and `bits` receive its spikes.
    #[inline(always)]
    fn fire_position<const CO: usize, const CB: usize, const S: usize>(
        &self,
        lif: &Lif,
        index: &NonzeroIndex,
        o: usize,
        v: &mut [f32; CO],
        bits: &mut [u8; CO],
    ) {
        // A block's step masks are one row of 8 lanes ([`step_masks`]).
        const { assert!(CB <= 8, "a channel block is at most 8 lanes") };
        let rows = self.weights.as_chunks::<CO>().0;
        let blocks = self.weights.as_chunks::<CB>().0;
        let bias: &[f32; CO] = self.bias.as_chunks::<CO>().0.first().expect("CO outputs");
        *bits = [0; CO];
        if !self.field_varies(index, o) {
            // Every nonzero byte of the field fires at every step: one sum serves all steps.
            let mut current = *bias;
            self.for_each_in_field(index, o, |r, _| add_row(&mut current, &rows[r]));
            for t in 0..S {
                for ((v, &x), b) in v.iter_mut().zip(&current).zip(bits.iter_mut()) {
                    *b |= u8::from(lif.advance(v, x) > 0) << t;
                }
            }
            return;
        }
        for (block, bias) in bias.as_chunks::<CB>().0.iter().enumerate() {
            // The currents of this block's channels at every step of the chunk: row t holds
            // the CB channels at step t, one register each.
            let mut current: [[f32; CB]; S] = [*bias; S];
            self.for_each_in_field(index, o, |r, m| {
                let w = &blocks[r * (CO / CB) + block];
                for (current, mask) in current.iter_mut().zip(step_masks(m)) {
                    for ((x, &w), &mask) in current.iter_mut().zip(w).zip(mask) {
                        *x += f32::from_bits(w.to_bits() & mask);
                    }
                }
            });
            let (v, bits) = (&mut v[block * CB..][..CB], &mut bits[block * CB..][..CB]);
            for (t, current) in current.iter().enumerate() {
                for ((v, &x), b) in v.iter_mut().zip(current).zip(bits.iter_mut()) {
                    *b |= u8::from(lif.advance(v, x) > 0) << t;
                }
            }
        }
    }

    /// True when every position of the receptive field starting at input position `o` holds
    /// position 0's bytes.
    #[inline(always)]
    fn field_uniform(&self, index: &NonzeroIndex, o: usize) -> bool {
        let k = self.shape.kernel;
        (0..k).all(|ky| {
            let start = self.field_row_start(o, ky);
            index.all_reference(start, start + k)
        })
    }

    /// True when some nonzero byte of the receptive field starting at input position `o` is
    /// silent at some step of the chunk.
    #[inline(always)]
    fn field_varies(&self, index: &NonzeroIndex, o: usize) -> bool {
        let k = self.shape.kernel;
        (0..k).any(|ky| {
            let start = self.field_row_start(o, ky);
            index.range(start, start + k).1 != 0
        })
    }

    /// Calls `add(weight row, raster byte)` for each nonzero byte of the receptive field
    /// starting at input position `o`, in (ky, kx, c) order.
    #[inline(always)]
    fn for_each_in_field(&self, index: &NonzeroIndex, o: usize, mut add: impl FnMut(usize, u8)) {
        let (k, ci) = (self.shape.kernel, self.shape.in_channels);
        for ky in 0..k {
            // Kernel row ky covers k consecutive input positions: k * ci bytes and weight rows.
            let position = self.field_row_start(o, ky);
            let (range, _) = index.range(position, position + k);
            let (start, first_row) = (position * ci, ky * k * ci);
            for (&e, &m) in index.index[range.clone()].iter().zip(&index.masks[range]) {
                add(first_row + e as usize - start, m);
            }
        }
    }

    /// The input position of the first tap of kernel row `ky` of the field starting at `o`.
    #[inline(always)]
    fn field_row_start(&self, o: usize, ky: usize) -> usize {
        o + ky * self.shape.input[1]
    }

    /// The input position of each output position's first tap (its receptive field's origin),
    /// in output order.
    fn field_origins(&self) -> impl Iterator<Item = usize> {
        let (s, w) = (self.shape.stride, self.shape.input[1]);
        let columns = self.output[1];
        (0..self.output[0]).flat_map(move |ox| (0..columns).map(move |oy| ox * s * w + oy * s))
    }

    /// Widths without a register copy: `steps` rounds of scatter and LIF update.
    fn fire_steps(
        &self,
        input: &[u8],
        steps: usize,
        lif: &Lif,
        membrane: &mut [f32],
        out: &mut [u8],
        scratch: &mut ChunkScratch,
    ) -> u64 {
        out.fill(0);
        let mut touched = 0;
        for t in 0..steps {
            scratch.events.clear();
            scratch
                .events
                .push_raster_step(scratch.simd, input, t as u32, 0);
            self.reset_current(&mut scratch.current);
            touched += self.scatter(&scratch.events, &mut scratch.current);
            lif.update_raster(membrane, &scratch.current, out, t);
        }
        touched
    }
}

/// The chunk of one output position whose receptive field holds only copies of position 0's
/// bytes. Another such position (every field is a whole k x k window: no padding) sees the same
/// weight rows under the same bytes in the same order, so its currents are the same at every
/// step; if it also starts the chunk from the same membranes, bit for bit, it ends with the same
/// membranes and spikes, which are copied instead of computed. Sensor frames are mostly
/// background (empty pseudo-image cells, plain road), and a layer's outputs over uniform fields
/// are themselves uniform, so on simulator frames most positions of the first convs share, and
/// many of the later convs' (the shares are in docs/bench/README.md). The op counts are those of
/// the event-driven definition all the same (every input spike's fan-out,
/// [`NonzeroIndex::build`]): sharing is this CPU's shortcut, not a change to what the network
/// computes.
struct SharedField<const CO: usize> {
    start: [f32; CO],
    end: [f32; CO],
    bits: [u8; CO],
}

impl<const CO: usize> SharedField<CO> {
    /// True when membranes `v` equal this chunk's starting membranes bit for bit.
    #[inline(always)]
    fn starts_from(&self, v: &[f32; CO]) -> bool {
        self.start
            .iter()
            .zip(v)
            .all(|(a, b)| a.to_bits() == b.to_bits())
    }
}

/// `current += w` lane by lane.
#[inline(always)]
fn add_row<const CO: usize>(current: &mut [f32; CO], w: &[f32; CO]) {
    for (c, &w) in current.iter_mut().zip(w) {
        *c += w;
    }
}

/// Row t: eight lanes of all ones if `byte` has bit t set, else of zeros. A silent step then
/// adds the weight masked to +0.0 (see the module doc). A table (64 KiB, of which a frame touches
/// the few rows of the byte values it holds): each step's mask is one register-wide operand that
/// the `and` reads from memory, where a table of one lane per step needs a broadcast per step.
#[inline(always)]
fn step_masks(byte: u8) -> &'static [[u32; 8]; CHUNK_STEPS] {
    static MASKS: [[[u32; 8]; CHUNK_STEPS]; 256] = {
        let mut table = [[[0; 8]; CHUNK_STEPS]; 256];
        let mut byte = 0;
        while byte < 256 {
            let mut t = 0;
            while t < CHUNK_STEPS {
                if byte >> t & 1 == 1 {
                    table[byte][t] = [u32::MAX; 8];
                }
                t += 1;
            }
            byte += 1;
        }
        table
    };
    &MASKS[usize::from(byte)]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::conv::ConvShape;

    fn pseudo(n: usize, seed: u32) -> Vec<f32> {
        (0..n)
            .map(|i| ((i as u32).wrapping_mul(2_654_435_761) ^ seed) % 1000)
            .map(|v| v as f32 / 250.0 - 1.5)
            .collect()
    }

    /// Raster bytes of `steps` bits: mostly silent, some constant (every step), some mixed.
    fn raster(n: usize, steps: usize, seed: u32) -> Vec<u8> {
        let full = ((1u16 << steps) - 1) as u8;
        (0..n as u32)
            .map(|i| match (i.wrapping_mul(2_246_822_519) ^ seed) % 7 {
                0..=2 => 0,
                3 | 4 => full,
                r => (i.wrapping_mul(3_266_489_917) >> (r * 3)) as u8 & full,
            })
            .collect()
    }

    /// A conv of these sizes with weights and biases from `seed`.
    fn conv(co: usize, ci: usize, k: usize, s: usize, input: [usize; 2], seed: u32) -> EventConv {
        let shape = ConvShape {
            in_channels: ci,
            out_channels: co,
            kernel: k,
            stride: s,
            input,
        };
        let (w, b) = (pseudo(co * ci * k * k, seed), pseudo(co, seed + 2));
        EventConv::new("c", shape, &w, &b).unwrap()
    }

    /// The oracle: per step, scatter of that step's events and a LIF update.
    fn per_step(
        conv: &EventConv,
        lif: &Lif,
        input: &[u8],
        steps: usize,
        v: &mut [f32],
    ) -> (Vec<u8>, u64) {
        let mut out = vec![0u8; conv.output_len()];
        let (mut current, mut flags) = (vec![0.0; out.len()], vec![0i8; out.len()]);
        let mut touched = 0;
        for t in 0..steps {
            let mut ev = Events::with_capacity(input.len());
            ev.push_raster_step(Simd::Portable, input, t as u32, 0);
            conv.reset_current(&mut current);
            touched += conv.scatter(&ev, &mut current);
            lif.update(Simd::Portable, v, &current, &mut flags);
            for (o, &f) in out.iter_mut().zip(&flags) {
                *o |= u8::from(f > 0) << t;
            }
        }
        (out, touched)
    }

    #[test]
    fn chunk_equals_step_by_step_for_every_width_and_kernel() {
        let lif = Lif::binary(2.0, 1.0);
        for (co, ci, k, s, input) in [
            (8, 3, 7, 3, [23, 20]),
            (16, 8, 3, 2, [9, 11]),
            (16, 16, 3, 1, [6, 7]),
            (4, 1, 3, 1, [5, 6]),
            (32, 2, 2, 2, [6, 4]),
            (6, 3, 3, 2, [7, 7]),
        ] {
            let conv = conv(co, ci, k, s, input, 3);
            let shape = conv.shape;
            for simd in Simd::available() {
                let mut run = AgainstOracle::new(&conv, simd);
                // Chunks of several lengths (each has its own kernel copy), so the membranes carry
                // over; the seed-0 one is constant-only.
                for (steps, seed) in [(5, 11), (8, 0), (1, 13), (3, 17), (7, 19), (2, 23)] {
                    let mut input = raster(shape.input_len(), steps, seed);
                    if seed == 0 {
                        input
                            .iter_mut()
                            .for_each(|b| *b = if *b == 0 { 0 } else { 0xFF });
                    }
                    let what = format!("width {co}, {simd:?}, {steps} steps");
                    let out = run.chunk(&conv, &lif, &input, steps, &what);
                    assert!(
                        out.iter().any(|&b| b != 0),
                        "width {co}: silent layer tests nothing"
                    );
                }
            }
        }
    }

    /// One copy of the kernel run chunk after chunk beside the oracle, each with its own membranes.
    struct AgainstOracle {
        scratch: ChunkScratch,
        v: Vec<f32>,
        want_v: Vec<f32>,
    }

    impl AgainstOracle {
        fn new(conv: &EventConv, simd: Simd) -> AgainstOracle {
            AgainstOracle {
                scratch: conv.chunk_scratch(simd),
                v: vec![0.0; conv.output_len()],
                want_v: vec![0.0; conv.output_len()],
            }
        }

        /// Runs one chunk through [`EventConv::fire_chunk`] and [`per_step`] and asserts the same
        /// spikes, membranes and synaptic ops; returns the spikes.
        fn chunk(
            &mut self,
            conv: &EventConv,
            lif: &Lif,
            input: &[u8],
            steps: usize,
            what: &str,
        ) -> Vec<u8> {
            let mut out = vec![0u8; conv.output_len()];
            let touched =
                conv.fire_chunk(input, steps, lif, &mut self.v, &mut out, &mut self.scratch);
            let (want, want_touched) = per_step(conv, lif, input, steps, &mut self.want_v);
            assert_eq!(out, want, "{what}");
            assert_eq!(self.v, self.want_v, "{what}");
            assert_eq!(touched, want_touched, "{what}");
            out
        }
    }

    /// A background raster: position 0's bytes (`reference`) repeated, except islands of
    /// [`raster`] bytes at about one position in `island`.
    fn background(
        shape: &ConvShape,
        reference: &[u8],
        steps: usize,
        seed: u32,
        island: u32,
    ) -> Vec<u8> {
        let ci = shape.in_channels;
        let noise = raster(shape.input_len(), steps, seed);
        let mut input = reference.repeat(shape.input_len() / ci);
        for (p, bytes) in input.chunks_exact_mut(ci).enumerate().skip(1) {
            if ((p as u32 ^ seed).wrapping_mul(2_654_435_761) >> 13).is_multiple_of(island) {
                bytes.copy_from_slice(&noise[p * ci..][..ci]);
            }
        }
        input
    }

    /// Fields made only of position 0's bytes share one computation; the results must equal the
    /// step-by-step oracle whether or not their membranes agree at the start of a chunk (later
    /// chunks start from membranes that islands made different), for backgrounds that fire at
    /// every step, at some steps, and never.
    #[test]
    fn uniform_fields_equal_step_by_step() {
        let lif = Lif::binary(2.0, 1.0);
        // Islands at about one position in `island`, so that some fields but not all hold one.
        for (co, ci, k, s, input, island) in [
            (8, 3, 5, 3, [26, 29], 80),
            (16, 8, 3, 2, [13, 11], 25),
            (16, 16, 3, 1, [10, 9], 40),
        ] {
            let conv = conv(co, ci, k, s, input, 7);
            let shape = conv.shape;
            for simd in Simd::available() {
                let mut run = AgainstOracle::new(&conv, simd);
                for (steps, seed, background_byte) in
                    [(5, 3, 0x1F), (8, 5, 0x5A), (3, 7, 0), (6, 9, 0x21)]
                {
                    let full = ((1u16 << steps) - 1) as u8;
                    let mut reference = vec![0u8; ci];
                    reference[0] = full;
                    reference[ci - 1] = background_byte & full;
                    let input = background(&shape, &reference, steps, seed, island);
                    let what = format!("width {co}, {simd:?}, {steps} steps");
                    run.chunk(&conv, &lif, &input, steps, &what);
                    let uniform = conv
                        .field_origins()
                        .filter(|&o| conv.field_uniform(&run.scratch.nonzero, o))
                        .count();
                    assert!(
                        uniform * 4 >= conv.output_len() / co && uniform < conv.output_len() / co,
                        "width {co} ci {ci} steps {steps}: {uniform} of {} uniform fields do not test sharing",
                        conv.output_len() / co
                    );
                }
            }
        }
    }

    #[test]
    fn silent_input_leaves_only_the_bias() {
        let shape = ConvShape {
            in_channels: 2,
            out_channels: 4,
            kernel: 3,
            stride: 1,
            input: [4, 4],
        };
        let conv = EventConv::new("c", shape, &[9.0; 72], &[3.0, 0.0, 3.0, 0.0]).unwrap();
        let lif = Lif::binary(2.0, 1.0);
        for simd in Simd::available() {
            let mut v = vec![0.0; conv.output_len()];
            let mut out = vec![0xAA; conv.output_len()];
            let input = vec![0u8; shape.input_len()];
            let touched = conv.fire_chunk(
                &input,
                1,
                &lif,
                &mut v,
                &mut out,
                &mut conv.chunk_scratch(simd),
            );
            assert_eq!(touched, 0);
            // Bias 3: v = 1.5, fires and keeps 0.5; bias 0 stays silent at 0.
            assert_eq!(&out[..4], &[1, 0, 1, 0]);
            assert_eq!(&v[..4], &[0.5, 0.0, 0.5, 0.0]);
        }
    }
}
