//! A trunk convolution of a quantized network and its integer LIF neurons over all steps of a
//! frame at once, on spike rasters: one u64 per neuron whose bit t says "spike at step t".
//!
//! The trunk depends on nothing after it, so each output position is visited once per frame:
//! for every tap (ky, kx, c) of its receptive field, the weight row of the tap is added into the
//! position's current of every step at which the input fires; then its neurons advance through
//! the steps in order (the same integer operations as step by step, so the same spikes; an input
//! that fires at every step adds its row once into a sum shared by all steps, which integer
//! addition allows in any order). A
//! position whose receptive field holds the same rasters as its left or upper neighbour's (uniform
//! background) has the same currents, hence the same spikes: they are copied.
//!
//! Counting follows the per-step definitions: synaptic ops are out channels per (input spike,
//! valid tap), i.e. the popcounts of the receptive fields times out channels, copies included.

use super::layer::add_row;
use crate::simd::Simd;
use spikedrive_model::{ConvShape, Leak};

/// Most steps a raster holds.
pub(crate) const MAX_STEPS: usize = 64;

/// One trunk convolution with its neurons' parameters and scratch.
#[derive(Clone, Debug)]
pub(crate) struct RasterConv {
    simd: Simd,
    leak: Leak,
    shift: u32,
    in_channels: usize,
    out_channels: usize,
    kernel: usize,
    stride: usize,
    input: [usize; 2],
    output: [usize; 2],
    /// [ky][kx][in][out].
    weights: Vec<i8>,
    bias: Vec<i32>,
    threshold: Vec<i32>,
    /// Sums of one position: [step][out], then one [out] row of the inputs that fire at every
    /// step (added to every step's); and its membranes [out].
    current: Vec<i32>,
    membrane: Vec<i32>,
    /// Synaptic ops of each position this frame.
    ops: Vec<u64>,
}

impl RasterConv {
    /// From a PyTorch-layout weight [out, in, kh, kw], the bias and thresholds per out channel.
    pub(crate) fn new(
        (simd, leak, shift): (Simd, Leak, u32),
        shape: &ConvShape,
        weight: &[i8],
        bias: &[i32],
        threshold: &[i32],
    ) -> RasterConv {
        let (ci, co, k) = (shape.in_channels, shape.out_channels, shape.kernel);
        let mut weights = vec![0; weight.len()];
        for o in 0..co {
            for c in 0..ci {
                for t in 0..k * k {
                    weights[(t * ci + c) * co + o] = weight[(o * ci + c) * k * k + t];
                }
            }
        }
        RasterConv {
            simd,
            leak,
            shift,
            in_channels: ci,
            out_channels: co,
            kernel: k,
            stride: shape.stride,
            input: shape.input,
            output: shape.output,
            weights,
            bias: bias.to_vec(),
            threshold: threshold.to_vec(),
            current: vec![0; (MAX_STEPS + 1) * co],
            membrane: vec![0; co],
            ops: vec![0; shape.output[0] * shape.output[1]],
        }
    }

    /// Output neurons: positions x out channels.
    pub(crate) fn output_len(&self) -> usize {
        self.output[0] * self.output[1] * self.out_channels
    }

    simd_copies! {
        /// All `steps` (<= [`MAX_STEPS`]) of the frame: input rasters ([first][second][in]) in,
        /// output rasters ([first][second][out], overwritten) out; returns the synaptic ops.
        pub(crate) fn fire_frame(&mut self, input: &[u64], steps: usize, out: &mut [u64]) -> u64
            = fire_frame_avx2 => fire_frame_pass, by self.simd
    }

    #[inline(always)]
    fn fire_frame_pass(&mut self, input: &[u64], steps: usize, out: &mut [u64]) -> u64 {
        let (co, width) = (self.out_channels, self.output[1]);
        let mut ops = 0;
        for ox in 0..self.output[0] {
            for oy in 0..width {
                let p = ox * width + oy;
                // The left neighbour, else the one above, when it saw the same rasters.
                let twin = [(oy > 0, p.wrapping_sub(1)), (ox > 0, p.wrapping_sub(width))]
                    .into_iter()
                    .find(|&(exists, q)| {
                        exists && self.same_field(input, (ox, oy), (q / width, q % width))
                    });
                self.ops[p] = match twin {
                    Some((_, q)) => {
                        // A few values: a loop, not a call to memmove.
                        for o in 0..co {
                            out[p * co + o] = out[q * co + o];
                        }
                        self.ops[q]
                    }
                    None => self.position(input, (ox, oy), steps, &mut out[p * co..(p + 1) * co]),
                };
                ops += self.ops[p];
            }
        }
        ops
    }

    /// The input rasters of kernel row `ky` of the field of (ox, oy): k x in contiguous values.
    #[inline(always)]
    fn field_row<'a>(&self, input: &'a [u64], ox: usize, oy: usize, ky: usize) -> &'a [u64] {
        let start = self.field_start(ox, oy, ky);
        &input[start..start + self.kernel * self.in_channels]
    }

    /// Index of the first input raster of [`RasterConv::field_row`].
    #[inline(always)]
    fn field_start(&self, ox: usize, oy: usize, ky: usize) -> usize {
        ((ox * self.stride + ky) * self.input[1] + oy * self.stride) * self.in_channels
    }

    /// Whether positions `a` and `b` see the same rasters.
    #[inline(always)]
    fn same_field(&self, input: &[u64], a: (usize, usize), b: (usize, usize)) -> bool {
        (0..self.kernel)
            .all(|ky| self.field_row(input, a.0, a.1, ky) == self.field_row(input, b.0, b.1, ky))
    }

    /// One position through all steps into its `out` rasters; returns its synaptic ops.
    #[inline(always)]
    fn position(
        &mut self,
        input: &[u64],
        (ox, oy): (usize, usize),
        steps: usize,
        out: &mut [u64],
    ) -> u64 {
        let (ci, co, k) = (self.in_channels, self.out_channels, self.kernel);
        // Taken out for the loop (a move, no allocation) so the field lookups can borrow self.
        let mut scratch = std::mem::take(&mut self.current);
        let (current, every) = scratch[..(steps + 1) * co].split_at_mut(steps * co);
        current.fill(0);
        every.fill(0);
        let all_steps = u64::MAX >> (MAX_STEPS - steps);
        let mut spikes = 0;
        for ky in 0..k {
            let row = self.field_row(input, ox, oy, ky);
            for (i, &raster) in row.iter().enumerate() {
                if raster == 0 {
                    continue;
                }
                spikes += u64::from(raster.count_ones());
                let w = &self.weights[(ky * k * ci + i) * co..][..co];
                if raster == all_steps {
                    // Fires at every step (common in uniform background): one add for all.
                    add_row(every, w, 1);
                    continue;
                }
                let mut bits = raster;
                while bits != 0 {
                    let t = bits.trailing_zeros() as usize;
                    bits &= bits - 1;
                    add_row(&mut current[t * co..][..co], w, 1);
                }
            }
        }
        self.membrane.fill(0);
        out.fill(0);
        for t in 0..steps {
            for o in 0..co {
                let x = ((current[t * co + o] + every[o]) << self.shift) + self.bias[o];
                let v = self.leak.apply(self.membrane[o], x);
                let fire = v >= self.threshold[o];
                self.membrane[o] = if fire { v - self.threshold[o] } else { v };
                out[o] |= u64::from(fire) << t;
            }
        }
        self.current = scratch;
        spikes * co as u64
    }
}

/// The events of step `t` of a layer's rasters into (index, 1) pairs via `push`.
pub(crate) fn step_events(raster: &[u64], t: usize, mut push: impl FnMut(u32)) {
    for (i, &r) in raster.iter().enumerate() {
        if r >> t & 1 != 0 {
            push(i as u32);
        }
    }
}

/// Spikes of a layer's rasters over the frame.
pub(crate) fn raster_spikes(raster: &[u64]) -> u64 {
    raster.iter().map(|r| u64::from(r.count_ones())).sum()
}
