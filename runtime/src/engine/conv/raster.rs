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
//! Output widths 4, 8, 16 and 32 have register-resident copies of the kernel; other widths run
//! step by step through the event scatter of [`EventConv::scatter`]. On x86-64 a second copy is
//! compiled for AVX2 (an 8-wide row in one register) and chosen at load when the CPU has it
//! ([`Kernel::detect`]); the baseline copy stays for every other CPU and in the tests.

use super::EventConv;
use crate::engine::events::Events;
use crate::engine::neuron::Lif;

/// Which compiled copy of the raster kernels runs, chosen once at load.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Kernel {
    /// The target's baseline instructions (SSE2 on x86-64, NEON on aarch64).
    Portable,
    /// x86-64 with AVX2, BMI1 and POPCNT.
    #[cfg(target_arch = "x86_64")]
    Avx2,
}

impl Kernel {
    /// The fastest copy this CPU runs.
    pub(crate) fn detect() -> Kernel {
        #[cfg(target_arch = "x86_64")]
        if is_x86_feature_detected!("avx2")
            && is_x86_feature_detected!("bmi1")
            && is_x86_feature_detected!("popcnt")
        {
            return Kernel::Avx2;
        }
        Kernel::Portable
    }
}

/// Most steps of one chunk: the bits of a raster byte.
pub(crate) const CHUNK_STEPS: usize = 8;

/// The kernel copy one layer runs and its scratch, allocated at load.
#[derive(Clone, Debug)]
pub(crate) struct ChunkScratch {
    kernel: Kernel,
    /// The receptive field's nonzero bytes: weight row and raster byte.
    rows: Vec<u32>,
    masks: Vec<u8>,
    /// Per-step path (widths without a register copy): one step's input events and current.
    events: Events,
    current: Vec<f32>,
}

/// The body of a kernel entry point, compiled once per [`Kernel`] by inlining into each.
macro_rules! chunk_entry {
    ($conv:expr, $input:expr, $steps:expr, $lif:expr, $membrane:expr, $out:expr, $scratch:expr) => {
        match $conv.shape.out_channels {
            4 => $conv.fire_rows::<4>($input, $steps, $lif, $membrane, $out, $scratch),
            8 => $conv.fire_rows::<8>($input, $steps, $lif, $membrane, $out, $scratch),
            16 => $conv.fire_rows::<16>($input, $steps, $lif, $membrane, $out, $scratch),
            32 => $conv.fire_rows::<32>($input, $steps, $lif, $membrane, $out, $scratch),
            _ => $conv.fire_steps($input, $steps, $lif, $membrane, $out, $scratch),
        }
    };
}

impl EventConv {
    /// Scratch for [`EventConv::fire_chunk`] on this layer, running `kernel`.
    pub(crate) fn chunk_scratch(&self, kernel: Kernel) -> ChunkScratch {
        let field = self.shape.kernel.pow(2) * self.shape.in_channels;
        let per_step = !matches!(self.shape.out_channels, 4 | 8 | 16 | 32);
        let (events, outputs) = if per_step {
            (self.shape.input_len(), self.output_len())
        } else {
            (0, 0)
        };
        ChunkScratch {
            kernel,
            rows: vec![0; field],
            masks: vec![0; field],
            events: Events::with_capacity(events),
            current: vec![0.0; outputs],
        }
    }

    /// Runs `steps` (1..=8) steps of this layer's binary LIF neurons `lif` on the input raster
    /// `input` (one byte per input element, bit j = spike at step j; bits at and above `steps`
    /// clear): `membrane` (one per output element) carries over from the previous chunk, and
    /// `out` receives the output raster (bit j = spike at step j, higher bits clear). Returns the
    /// synaptic ops: the fan-out of every input spike. Results equal `steps` rounds of
    /// [`EventConv::scatter`] of that step's events followed by [`Lif::update`].
    pub(crate) fn fire_chunk(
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
        match scratch.kernel {
            Kernel::Portable => chunk_entry!(self, input, steps, lif, membrane, out, scratch),
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `Kernel::Avx2` is only chosen by `Kernel::detect` on a CPU with AVX2, BMI1
            // and POPCNT, the features `fire_chunk_avx2` is compiled for.
            Kernel::Avx2 => unsafe {
                self.fire_chunk_avx2(input, steps, lif, membrane, out, scratch)
            },
        }
    }

    /// [`EventConv::fire_chunk`] compiled for AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,bmi1,popcnt")]
    fn fire_chunk_avx2(
        &self,
        input: &[u8],
        steps: usize,
        lif: &Lif,
        membrane: &mut [f32],
        out: &mut [u8],
        scratch: &mut ChunkScratch,
    ) -> u64 {
        chunk_entry!(self, input, steps, lif, membrane, out, scratch)
    }

    /// The fan-out of every spike of `input`: per input position, its spikes over all steps and
    /// channels times its valid taps, times the output channels.
    #[inline(always)]
    fn raster_fan_out(&self, input: &[u8]) -> u64 {
        let ci = self.shape.in_channels;
        let taps = self.tap_start.windows(2).map(|w| w[1] - w[0]);
        let reached: u64 = input
            .chunks_exact(ci)
            .zip(taps)
            .map(|(bytes, taps)| {
                let spikes: u32 = bytes.iter().map(|b| b.count_ones()).sum();
                u64::from(spikes * taps)
            })
            .sum();
        reached * self.shape.out_channels as u64
    }

    /// The register-resident kernel for `CO` output channels: every output position once.
    #[inline(always)]
    fn fire_rows<const CO: usize>(
        &self,
        input: &[u8],
        steps: usize,
        lif: &Lif,
        membrane: &mut [f32],
        out: &mut [u8],
        scratch: &mut ChunkScratch,
    ) -> u64 {
        let weights = self.weights.as_chunks::<CO>().0;
        let bias: &[f32; CO] = self.bias.as_chunks::<CO>().0.first().expect("CO outputs");
        let membrane = membrane.as_chunks_mut::<CO>().0;
        let out = out.as_chunks_mut::<CO>().0;
        let full = ((1u16 << steps) - 1) as u8;
        for (o, (v, bits)) in membrane.iter_mut().zip(out.iter_mut()).enumerate() {
            let (n, varying) = self.collect_field(input, o, full, scratch);
            let (rows, masks) = (&scratch.rows[..n], &scratch.masks[..n]);
            *bits = [0; CO];
            if !varying {
                // Every collected byte fires at every step: one sum serves all steps.
                let mut current = *bias;
                for &r in rows {
                    add_masked(&mut current, &weights[r as usize], u32::MAX);
                }
                for t in 0..steps {
                    fire_lanes(lif, v, &current, bits, t);
                }
                continue;
            }
            for t in 0..steps {
                let mut current = *bias;
                for (&r, &m) in rows.iter().zip(masks) {
                    // All ones if this byte fires at step t, else zero.
                    let mask = 0u32.wrapping_sub(u32::from(m >> t) & 1);
                    add_masked(&mut current, &weights[r as usize], mask);
                }
                fire_lanes(lif, v, &current, bits, t);
            }
        }
        self.raster_fan_out(input)
    }

    /// Collects the nonzero input bytes of output position `o`'s receptive field into
    /// `scratch.rows` / `scratch.masks` in (ky, kx, c) order; returns their number and whether one
    /// of them is neither 0 nor `full` (silent at some step of the chunk).
    #[inline(always)]
    fn collect_field(
        &self,
        input: &[u8],
        o: usize,
        full: u8,
        scratch: &mut ChunkScratch,
    ) -> (usize, bool) {
        let (k, s, ci) = (self.shape.kernel, self.shape.stride, self.shape.in_channels);
        let (ox, oy) = (o / self.output[1], o % self.output[1]);
        let span = k * ci;
        let (rows, masks) = (&mut scratch.rows[..], &mut scratch.masks[..]);
        let (mut n, mut varying) = (0, false);
        for ky in 0..k {
            // Kernel row ky covers `span` consecutive input bytes and weight rows.
            let start = ((ox * s + ky) * self.shape.input[1] + oy * s) * ci;
            let first_row = (ky * span) as u32;
            for (j, &m) in input[start..start + span].iter().enumerate() {
                // Branch-free: always write, advance only past a nonzero byte.
                rows[n] = first_row + j as u32;
                masks[n] = m;
                n += usize::from(m != 0);
                varying |= (m != 0) & (m != full);
            }
        }
        (n, varying)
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
            scratch.events.push_raster_step(input, t as u32, 0);
            self.reset_current(&mut scratch.current);
            touched += self.scatter(&scratch.events, &mut scratch.current);
            lif.update_raster(membrane, &scratch.current, out, t);
        }
        touched
    }
}

/// `current += w & mask` lane by lane (`mask` all ones: add `w`; zero: add +0.0).
#[inline(always)]
fn add_masked<const CO: usize>(current: &mut [f32; CO], w: &[f32; CO], mask: u32) {
    for (c, &w) in current.iter_mut().zip(w) {
        *c += f32::from_bits(w.to_bits() & mask);
    }
}

/// One LIF step of the `CO` neurons of one position with input `current`, spikes into bit `t`.
#[inline(always)]
fn fire_lanes<const CO: usize>(
    lif: &Lif,
    v: &mut [f32; CO],
    current: &[f32; CO],
    bits: &mut [u8; CO],
    t: usize,
) {
    for ((v, &x), b) in v.iter_mut().zip(current).zip(bits.iter_mut()) {
        *b |= u8::from(lif.advance(v, x) > 0) << t;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::conv::ConvShape;

    /// Every kernel this CPU runs.
    fn kernels() -> Vec<Kernel> {
        let mut all = vec![Kernel::Portable];
        if Kernel::detect() != Kernel::Portable {
            all.push(Kernel::detect());
        }
        all
    }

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
            ev.push_raster_step(input, t as u32, 0);
            conv.reset_current(&mut current);
            touched += conv.scatter(&ev, &mut current);
            lif.update(v, &current, &mut flags);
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
            (4, 1, 3, 1, [5, 6]),
            (32, 2, 2, 2, [6, 4]),
            (6, 3, 3, 2, [7, 7]),
        ] {
            let shape = ConvShape {
                in_channels: ci,
                out_channels: co,
                kernel: k,
                stride: s,
                input,
            };
            let conv =
                EventConv::new("c", shape, &pseudo(co * ci * k * k, 3), &pseudo(co, 5)).unwrap();
            for kernel in kernels() {
                let mut scratch = conv.chunk_scratch(kernel);
                let (mut v, mut want_v) =
                    (vec![0.0; conv.output_len()], vec![0.0; conv.output_len()]);
                // Two chunks, so the membranes carry over; the second one is constant-only.
                for (steps, seed) in [(5, 11), (8, 0)] {
                    let mut input = raster(shape.input_len(), steps, seed);
                    if seed == 0 {
                        input
                            .iter_mut()
                            .for_each(|b| *b = if *b == 0 { 0 } else { 0xFF });
                    }
                    let mut out = vec![0u8; conv.output_len()];
                    let touched =
                        conv.fire_chunk(&input, steps, &lif, &mut v, &mut out, &mut scratch);
                    let (want, want_touched) = per_step(&conv, &lif, &input, steps, &mut want_v);
                    assert_eq!(out, want, "width {co}, {kernel:?}, {steps} steps");
                    assert_eq!(v, want_v, "width {co}, {kernel:?}");
                    assert_eq!(touched, want_touched, "width {co}, {kernel:?}");
                    assert!(
                        out.iter().any(|&b| b != 0),
                        "width {co}: silent layer tests nothing"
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
        for kernel in kernels() {
            let mut v = vec![0.0; conv.output_len()];
            let mut out = vec![0xAA; conv.output_len()];
            let input = vec![0u8; shape.input_len()];
            let touched = conv.fire_chunk(
                &input,
                1,
                &lif,
                &mut v,
                &mut out,
                &mut conv.chunk_scratch(kernel),
            );
            assert_eq!(touched, 0);
            // Bias 3: v = 1.5, fires and keeps 0.5; bias 0 stays silent at 0.
            assert_eq!(&out[..4], &[1, 0, 1, 0]);
            assert_eq!(&v[..4], &[0.5, 0.0, 0.5, 0.0]);
        }
    }
}
