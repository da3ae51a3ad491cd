//! Event-driven convolution: for each input event, scatter-add the contiguous weight vectors of
//! its valid kernel taps into the output currents (accumulate-only; the counting is that of
//! docs/architecture.md §5).
//!
//! Layouts. Input and output maps are position-major with channels fastest: element (x, y, c) of
//! a map with second-axis size `w` and `ch` channels is at `(x * w + y) * ch + c` (x is the first
//! axis, the conv "height"). The file's weights [out, in, kh, kw] are re-laid out at load as
//! [kh][kw][in][out], so one tap of one event is one contiguous add over the output channels, and
//! one kernel row (ky) of one output's receptive field is a contiguous block of rows in the same
//! order as the input bytes it covers ([`raster`]). No padding; output size
//! `(in - k) / stride + 1` per axis.
//!
//! Counting. An input event at (x, y) reaches the output positions (ox, oy) with
//! `x = ox * s + ky`, `y = oy * s + kx` for some in-range tap (ky, kx); its fan-out is
//! `out_channels` times the number of such taps (exact at borders and with stride). The current of
//! each output is `bias + sum of value * weight` over its events in ascending input index, which is
//! the order a dense loop over (ky, kx, c) visits them.

pub(crate) mod raster;

use crate::error::EngineError;
use crate::events::{Events, IndexSplit, Scatter, add_row, add_rows_fixed};
use crate::tensors::expect_len;

/// Sizes of one unpadded square-kernel convolution over a map of `input` = [first, second].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct ConvShape {
    /// Input channels.
    pub(crate) in_channels: usize,
    /// Output channels.
    pub(crate) out_channels: usize,
    /// Kernel edge.
    pub(crate) kernel: usize,
    /// Stride on both axes.
    pub(crate) stride: usize,
    /// Input size [first, second].
    pub(crate) input: [usize; 2],
}

impl ConvShape {
    /// Output size [first, second], or `None` if the input is smaller than the kernel or a size is 0.
    pub(crate) fn output(&self) -> Option<[usize; 2]> {
        let out = |n: usize| {
            (self.kernel > 0 && self.stride > 0 && n >= self.kernel)
                .then(|| (n - self.kernel) / self.stride + 1)
        };
        Some([out(self.input[0])?, out(self.input[1])?])
    }

    /// Elements of the input map.
    pub(crate) fn input_len(&self) -> usize {
        self.input[0] * self.input[1] * self.in_channels
    }

    /// Dense multiply-accumulates of one application: outputs x in_channels x kernel².
    pub(crate) fn dense_macs(&self, output: [usize; 2]) -> u64 {
        (output[0] * output[1] * self.out_channels * self.in_channels * self.kernel * self.kernel)
            as u64
    }
}

/// Most events of one input position updated together (more are split into several groups).
const GROUP: usize = 16;

/// One valid kernel tap of an input position, both sides counted in rows of `out_channels` values
/// (weight row `kernel_offset + c` for input channel c; output row = output position), so the
/// fixed-width kernels index `[[f32; WIDTH]]` slices with one bounds check per row.
#[derive(Clone, Copy, Debug)]
struct Tap {
    /// (ky * kernel + kx) * in_channels.
    kernel_offset: u32,
    /// The tap's output position ox * output[1] + oy.
    out_row: u32,
}

/// A convolution ready for event-driven evaluation.
#[derive(Clone, Debug)]
pub(crate) struct EventConv {
    shape: ConvShape,
    output: [usize; 2],
    /// [kh][kw][in][out].
    weights: Vec<f32>,
    bias: Vec<f32>,
    /// Taps of input position p are `taps[tap_start[p]..tap_start[p + 1]]`.
    tap_start: Vec<u32>,
    taps: Vec<Tap>,
    /// Valid taps of each input position (`tap_start[p + 1] - tap_start[p]`).
    tap_counts: Vec<u32>,
    channel_split: IndexSplit,
}

impl EventConv {
    /// Builds the layer from PyTorch-layout `weight` [out, in, k, k] and `bias` [out].
    /// Fails if the shape has an empty output or the tensors have the wrong length.
    pub(crate) fn new(
        name: &str,
        shape: ConvShape,
        weight: &[f32],
        bias: &[f32],
    ) -> Result<EventConv, EngineError> {
        let output = shape.output().ok_or_else(|| EngineError::Shape {
            layer: name.to_owned(),
            reason: format!(
                "input {:?} is smaller than kernel {}",
                shape.input, shape.kernel
            ),
        })?;
        let (ci, co, k) = (shape.in_channels, shape.out_channels, shape.kernel);
        expect_len(name, "weight", weight.len(), co * ci * k * k)?;
        expect_len(name, "bias", bias.len(), co)?;
        let mut weights = vec![0.0; weight.len()];
        for o in 0..co {
            for i in 0..ci {
                for t in 0..k * k {
                    weights[(t * ci + i) * co + o] = weight[(o * ci + i) * k * k + t];
                }
            }
        }
        let too_large = || EngineError::Shape {
            layer: name.to_owned(),
            reason: "map too large for u32 event indices".into(),
        };
        if output[0] * output[1] * co > u32::MAX as usize {
            return Err(too_large());
        }
        let channel_split = IndexSplit::new(ci, shape.input_len()).ok_or_else(too_large)?;
        let (tap_start, taps) = build_taps(&shape, output);
        let tap_counts = tap_start.windows(2).map(|w| w[1] - w[0]).collect();
        Ok(EventConv {
            shape,
            output,
            weights,
            bias: bias.to_vec(),
            tap_start,
            taps,
            tap_counts,
            channel_split,
        })
    }

    /// Output size [first, second].
    pub(crate) fn output(&self) -> [usize; 2] {
        self.output
    }

    /// Elements of the output map (positions x out_channels).
    pub(crate) fn output_len(&self) -> usize {
        self.output[0] * self.output[1] * self.shape.out_channels
    }

    /// Sets `current` (length [`EventConv::output_len`]) to the bias of every output.
    pub(crate) fn reset_current(&self, current: &mut [f32]) {
        for row in current.chunks_exact_mut(self.shape.out_channels) {
            row.copy_from_slice(&self.bias);
        }
    }

    /// Adds `value * weight` of every connection of every event into `current` and returns the
    /// number of connections touched (the events' total fan-out). Event indices must lie in the
    /// input map.
    pub(crate) fn scatter(&self, events: &Events, current: &mut [f32]) -> u64 {
        // Binary spikes add the weights without the (exact, but not free) multiply by 1.
        if events.all_unit() {
            self.scatter_width::<true>(events, current)
        } else {
            self.scatter_width::<false>(events, current)
        }
    }

    fn scatter_width<const UNIT: bool>(&self, events: &Events, current: &mut [f32]) -> u64 {
        // Common widths get a copy with the row length known at compile time (unrolled,
        // bounds checks hoisted); width 0 stands for "any".
        match self.shape.out_channels {
            4 => self.scatter_rows::<4, UNIT>(events, current),
            8 => self.scatter_rows::<8, UNIT>(events, current),
            16 => self.scatter_rows::<16, UNIT>(events, current),
            32 => self.scatter_rows::<32, UNIT>(events, current),
            _ => self.scatter_rows::<0, UNIT>(events, current),
        }
    }

    /// Each tap's output row is updated by all events of one input position in event order
    /// while it sits in registers, which keeps the per-row order of additions exactly that of one
    /// event at a time.
    fn scatter_rows<const WIDTH: usize, const UNIT: bool>(
        &self,
        events: &Events,
        current: &mut [f32],
    ) -> u64 {
        if WIDTH > 0 {
            // Rows of WIDTH values, split once per call rather than sliced (and checked) per tap.
            let weights = self.weights.as_chunks::<WIDTH>().0;
            let current = current.as_chunks_mut::<WIDTH>().0;
            self.for_each_position(events, |taps, rows, values| {
                if let (&[row], &[value]) = (rows, values) {
                    // One event at this position (the common case below ~50% firing): one row
                    // per tap, no loop over events.
                    for tap in taps {
                        let w =
                            std::iter::once((&weights[tap.kernel_offset as usize + row], value));
                        add_rows_fixed::<WIDTH, UNIT>(&mut current[tap.out_row as usize], w);
                    }
                    return;
                }
                for tap in taps {
                    let offset = tap.kernel_offset as usize;
                    let w = rows
                        .iter()
                        .zip(values)
                        .map(|(&r, &v)| (&weights[r + offset], v));
                    add_rows_fixed::<WIDTH, UNIT>(&mut current[tap.out_row as usize], w);
                }
            })
        } else {
            let co = self.shape.out_channels;
            self.for_each_position(events, |taps, rows, values| {
                for tap in taps {
                    let out = &mut current[tap.out_row as usize * co..][..co];
                    for (&r, &v) in rows.iter().zip(values) {
                        let w = &self.weights[(r + tap.kernel_offset as usize) * co..][..co];
                        add_row::<UNIT>(out, w, v);
                    }
                }
            })
        }
    }

    /// Calls `apply(taps, rows, values)` for each run of up to [`GROUP`] consecutive events of
    /// one input position (index = position * in_channels + c, so they are adjacent): the
    /// position's valid taps, the channel c of each event (its weight row relative to a tap's
    /// `kernel_offset`) and the event values. Returns the connections touched.
    #[inline(always)]
    fn for_each_position(
        &self,
        events: &Events,
        mut apply: impl FnMut(&[Tap], &[usize], &[f32]),
    ) -> u64 {
        let (index, value) = (events.indices(), events.values());
        let mut rows = [0usize; GROUP];
        let mut touched = 0u64;
        let mut i = 0;
        while i < index.len() {
            let (pos, c) = self.channel_split.split(index[i]);
            rows[0] = c;
            let mut n = 1;
            while n < GROUP && i + n < index.len() {
                let (p, c) = self.channel_split.split(index[i + n]);
                if p != pos {
                    break;
                }
                rows[n] = c;
                n += 1;
            }
            let taps = &self.taps[self.tap_start[pos] as usize..self.tap_start[pos + 1] as usize];
            apply(taps, &rows[..n], &value[i..i + n]);
            touched += (taps.len() * self.shape.out_channels * n) as u64;
            i += n;
        }
        touched
    }

    /// Fan-out of one input element at position (x, y): out_channels x valid taps.
    #[cfg(test)]
    pub(crate) fn fan_out(&self, x: usize, y: usize) -> u64 {
        u64::from(self.tap_counts[x * self.shape.input[1] + y]) * self.shape.out_channels as u64
    }
}

/// For each input position, the taps (ky, kx) that land on an output position.
fn build_taps(shape: &ConvShape, output: [usize; 2]) -> (Vec<u32>, Vec<Tap>) {
    let (k, s) = (shape.kernel, shape.stride);
    let mut tap_start = Vec::with_capacity(shape.input[0] * shape.input[1] + 1);
    let mut taps = Vec::new();
    for x in 0..shape.input[0] {
        for y in 0..shape.input[1] {
            tap_start.push(taps.len() as u32);
            for ky in 0..k {
                let Some(ox) = tap_position(x, ky, s, output[0]) else {
                    continue;
                };
                for kx in 0..k {
                    let Some(oy) = tap_position(y, kx, s, output[1]) else {
                        continue;
                    };
                    taps.push(Tap {
                        kernel_offset: ((ky * k + kx) * shape.in_channels) as u32,
                        out_row: (ox * output[1] + oy) as u32,
                    });
                }
            }
        }
    }
    tap_start.push(taps.len() as u32);
    (tap_start, taps)
}

/// The output coordinate that input coordinate `i` reaches through kernel offset `k`, if any.
fn tap_position(i: usize, k: usize, stride: usize, out: usize) -> Option<usize> {
    let d = i.checked_sub(k)?;
    (d % stride == 0 && d / stride < out).then_some(d / stride)
}

impl Scatter for EventConv {
    fn reset_current(&self, current: &mut [f32]) {
        EventConv::reset_current(self, current)
    }
    fn scatter(&self, events: &Events, current: &mut [f32]) -> u64 {
        EventConv::scatter(self, events, current)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The dense oracle: direct convolution visiting (ky, kx, c) in order.
    fn dense(shape: &ConvShape, w: &[f32], b: &[f32], x: &[f32]) -> Vec<f32> {
        let out = shape.output().unwrap();
        let (ci, co, k, s) = (
            shape.in_channels,
            shape.out_channels,
            shape.kernel,
            shape.stride,
        );
        let mut y = vec![0.0; out[0] * out[1] * co];
        for ox in 0..out[0] {
            for oy in 0..out[1] {
                for o in 0..co {
                    let mut acc = b[o];
                    for ky in 0..k {
                        for kx in 0..k {
                            for c in 0..ci {
                                let xi = ((ox * s + ky) * shape.input[1] + oy * s + kx) * ci + c;
                                acc += w[((o * ci + c) * k + ky) * k + kx] * x[xi];
                            }
                        }
                    }
                    y[(ox * out[1] + oy) * co + o] = acc;
                }
            }
        }
        y
    }

    fn events_of(x: &[f32]) -> Events {
        let mut ev = Events::with_capacity(x.len());
        for (i, &v) in x.iter().enumerate() {
            if v != 0.0 {
                ev.push(i as u32, v);
            }
        }
        ev
    }

    fn pseudo(n: usize, seed: u32) -> Vec<f32> {
        (0..n)
            .map(|i| ((i as u32).wrapping_mul(2_654_435_761) ^ seed) % 1000)
            .map(|v| v as f32 / 1000.0 - 0.5)
            .collect()
    }

    fn shape(ci: usize, co: usize, k: usize, s: usize, input: [usize; 2]) -> ConvShape {
        ConvShape {
            in_channels: ci,
            out_channels: co,
            kernel: k,
            stride: s,
            input,
        }
    }

    #[test]
    fn kernel_larger_than_input_is_rejected() {
        let sh = shape(1, 1, 3, 1, [2, 5]);
        assert!(matches!(
            EventConv::new("c", sh, &[0.0; 9], &[0.0]),
            Err(EngineError::Shape { .. })
        ));
    }

    #[test]
    fn wrong_weight_length_is_rejected() {
        let sh = shape(1, 2, 3, 1, [4, 4]);
        assert!(EventConv::new("c", sh, &[0.0; 9], &[0.0; 2]).is_err());
    }

    #[test]
    fn no_events_leave_the_bias() {
        let sh = shape(2, 3, 3, 2, [7, 5]);
        let conv = EventConv::new("c", sh, &pseudo(54, 1), &[1.0, 2.0, 3.0]).unwrap();
        let mut cur = vec![0.0; conv.output_len()];
        conv.reset_current(&mut cur);
        assert_eq!(conv.scatter(&Events::with_capacity(0), &mut cur), 0);
        assert_eq!(&cur[3..6], &[1.0, 2.0, 3.0]);
    }

    #[test]
    fn corner_fan_out_is_one_tap_and_interior_is_full_kernel_at_stride_one() {
        let conv = EventConv::new("c", shape(1, 4, 3, 1, [6, 6]), &[0.0; 36], &[0.0; 4]).unwrap();
        assert_eq!(conv.fan_out(0, 0), 4);
        assert_eq!(conv.fan_out(5, 5), 4);
        assert_eq!(conv.fan_out(0, 2), 4 * 3);
        assert_eq!(conv.fan_out(3, 3), 4 * 9);
    }

    #[test]
    fn strided_fan_out_counts_only_aligned_taps() {
        // k 5, s 3, input 11 -> output 3; x = 4 is reached by (ox 0, ky 4) and (ox 1, ky 1).
        let conv = EventConv::new("c", shape(1, 2, 5, 3, [11, 11]), &[0.0; 50], &[0.0; 2]).unwrap();
        assert_eq!(conv.output(), [3, 3]);
        assert_eq!(conv.fan_out(4, 4), 2 * 2 * 2);
        assert_eq!(conv.fan_out(10, 10), 2);
        // Windows start at 0, 3, 6: x = 0 is only in the first and y = 10 only in the last.
        assert_eq!(conv.fan_out(0, 10), 2);
    }

    #[test]
    fn scatter_equals_dense_bit_for_bit() {
        for (sh, density) in [
            (shape(3, 4, 5, 3, [13, 11]), 3),
            (shape(2, 5, 3, 2, [9, 8]), 2),
            (shape(1, 2, 3, 1, [5, 7]), 1),
        ] {
            let out = sh.output().unwrap();
            let n_w = sh.out_channels * sh.in_channels * sh.kernel * sh.kernel;
            let (w, b) = (pseudo(n_w, 7), pseudo(sh.out_channels, 9));
            let x: Vec<f32> = (0..sh.input_len())
                .map(|i| [0.0, 1.0, -1.0, 2.0][(i * 7 % 11) % (density + 1)])
                .collect();
            let conv = EventConv::new("c", sh, &w, &b).unwrap();
            let mut cur = vec![0.0; conv.output_len()];
            conv.reset_current(&mut cur);
            let touched = conv.scatter(&events_of(&x), &mut cur);
            assert_eq!(cur, dense(&sh, &w, &b, &x));
            let expected: u64 = (0..sh.input[0] * sh.input[1])
                .map(|p| {
                    (0..sh.in_channels)
                        .filter(|&c| x[p * sh.in_channels + c] != 0.0)
                        .count() as u64
                        * conv.fan_out(p / sh.input[1], p % sh.input[1])
                })
                .sum();
            assert_eq!(touched, expected);
            assert_eq!(out, conv.output());
        }
    }

    #[test]
    fn all_inputs_touch_every_dense_connection() {
        let sh = shape(2, 3, 3, 2, [9, 9]);
        let conv = EventConv::new("c", sh, &[0.5; 54], &[0.0; 3]).unwrap();
        let mut cur = vec![0.0; conv.output_len()];
        let touched = conv.scatter(&events_of(&vec![1.0; sh.input_len()]), &mut cur);
        assert_eq!(touched, sh.dense_macs(conv.output()));
    }
}
