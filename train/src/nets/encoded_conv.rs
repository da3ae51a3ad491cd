//! A membership encoder (triangular or Gaussian fuzzy sets) and the trunk's first convolution in
//! one pass over the pixels that differ from the frames' background.
//!
//! Most pixels of a frame share one value (the road's grey in the BEV, the free cells of the
//! pseudo-image; docs/training.md, "Throughput"), and the encoder gives every pixel of one value the
//! same membership degrees and IF spikes. With `v_bg` one value per input channel and `bg[t, c]`
//! the spikes of a pixel of that value, the convolution of the spikes `S` is
//! `conv(S) = conv(bg) + conv(S - bg)`: the first term is one value per step and output channel
//! (no padding: every window lies inside the frame), the second a sum over the pixels that differ
//! from `v_bg` (the events), each adding one kernel column per tap and differing spike. The result
//! is exact whatever the background (it is each channel's most common value among sampled pixels);
//! only the number of events depends on the choice. The gradients split the same way:
//! - weights: `dW[o, c, ki, kj] = sum_t bg[t, c] G[t, o]` plus the events' terms, with `G[t, o]`
//!   the output gradient summed over step t's frames and positions;
//! - membership parameters: each event pixel's spike gradient is gathered from the output gradient
//!   and goes through the IF encoder's transpose; all the background pixels together get the whole
//!   plane's spike gradient (`sum_o G[t, o]` times the kernel's sum) less the events', through the
//!   background's IF transpose once. Those degree gradients meet the degrees, which libtorch
//!   computed for the event pixels and the background value only, on the graph.
//!
//! Degrees and spikes are computed by the same code as the dense encoder (the membership
//! function's libtorch ops, [`scan::scan`] with [`scan::IntegrateFire`]); the convolution's sums
//! run in another order.

use std::collections::HashMap;

use tch::{Device, Tensor, nn};

use super::scan::{self, Real, by_kind, host, host_mut};

/// The first convolution's output and, where a gradient was asked for, what the gradient needs.
pub(crate) struct EncodedConv {
    /// `[T, B, O, OH, OW]`.
    pub(crate) output: Tensor,
    grad: Option<State>,
}

/// The forward pass's events and spikes, kept for [`EncodedConv::gradients`].
struct State {
    sizes: Sizes,
    /// The background's membership degrees `[1, C', 1, 1]` (on the graph of the membership
    /// parameters), spikes and IF gains `[T, C']`.
    background: Encoded,
    /// Each event pixel's (frame, row, column), and its degrees `[E, C', 1, 1]`, spikes and gains
    /// `[T, E * C']`.
    events: Vec<[u32; 3]>,
    encoded: Encoded,
    weight: Tensor,
}

/// Membership degrees of some pixels, on the graph where the membership parameters need a
/// gradient, and their IF spikes and (for a gradient) gains `[T, pixels * C']`.
struct Encoded {
    degrees: Tensor,
    spikes: Tensor,
    gains: Option<Tensor>,
}

/// Membership degrees `[K, C N, 1, 1]` of pixels `[K, C, 1, 1]` for parameters `[C, N, 3]`
/// (`surrogate::triangular`, `surrogate::gaussian`).
pub(crate) type Membership = fn(&Tensor, &Tensor) -> Tensor;

/// Sizes: frames, steps, input channels C and membership functions N (C' = C N spike channels),
/// output channels, frame, kernel, stride and output size (no padding, dilation 1, one group).
#[derive(Clone, Copy)]
struct Sizes {
    steps: usize,
    batch: usize,
    channels: usize,
    spike_channels: usize,
    outputs: usize,
    size: [usize; 2],
    kernel: [usize; 2],
    stride: usize,
    out: [usize; 2],
}

impl Sizes {
    fn out_plane(&self) -> usize {
        self.out[0] * self.out[1]
    }

    /// The (tap, output index) pairs through which coordinate `y` of axis `a` reaches an output:
    /// `y = stride * i + tap`.
    fn taps(self, a: usize, y: usize) -> impl Iterator<Item = (usize, usize)> {
        let (stride, kernel, out) = (self.stride, self.kernel[a], self.out[a]);
        (y % stride..kernel.min(y + 1))
            .step_by(stride)
            .map(move |k| (k, (y - k) / stride))
            .filter(move |&(_, i)| i < out)
    }

    /// Every (output column offset, weight column offset) an event at (y, x) touches, for
    /// [`Sizes::taps`] on both axes, into `out` (cleared first).
    fn windows_into(self, [y, x]: [usize; 2], out: &mut Vec<(usize, usize)>) {
        out.clear();
        out.extend(self.windows(y, x));
    }

    fn windows(self, y: usize, x: usize) -> impl Iterator<Item = (usize, usize)> {
        let s = self;
        s.taps(0, y).flat_map(move |(ki, i)| {
            s.taps(1, x).map(move |(kj, j)| {
                let at = (i * s.out[1] + j) * s.outputs;
                let tap = (ki * s.kernel[1] + kj) * s.outputs;
                (at, tap)
            })
        })
    }
}

/// The membership encoder (`membership` with parameters `corners` `[C, N, 3]`, `steps` IF steps) of
/// `pixels` `[B, C, X, Y]` followed by the convolution `conv` of stride `stride`; keeps what the
/// gradients need when `grad` is set. CPU tensors of one element type (f32 or f64).
pub(crate) fn forward(
    pixels: &Tensor,
    (membership, corners): (Membership, &Tensor),
    (conv, stride): (&nn::Conv2D, i64),
    steps: i64,
    grad: bool,
) -> EncodedConv {
    let (ps, cs, ws) = (pixels.size(), corners.size(), conv.ws.size());
    assert!(
        ps.len() == 4 && cs.len() == 3 && ws.len() == 4 && ws[1] == cs[0] * cs[1],
        "pixels [B, C, X, Y], corners [C, N, 3], weight [O, C N, KH, KW]"
    );
    let size = [ps[2] as usize, ps[3] as usize];
    let kernel = [ws[2] as usize, ws[3] as usize];
    let stride = stride as usize;
    let sizes = Sizes {
        steps: steps as usize,
        batch: ps[0] as usize,
        channels: ps[1] as usize,
        spike_channels: ws[1] as usize,
        outputs: ws[0] as usize,
        size,
        kernel,
        stride,
        out: [0, 1].map(|a| (size[a] - kernel[a]) / stride + 1),
    };
    let pixels = pixels.detach().contiguous();
    let weight = conv.ws.detach().contiguous();
    let bias = conv.bs.as_ref().map(|b| b.detach().contiguous());
    let encoder = |values: &Tensor| encode(values, (membership, corners), steps, grad);
    let args: Args = (&pixels, &encoder, &weight, bias.as_ref());
    by_kind(
        &pixels,
        || typed::<f32>(args, sizes, grad),
        || typed::<f64>(args, sizes, grad),
    )
}

type Args<'a> = (
    &'a Tensor,
    &'a dyn Fn(&Tensor) -> Encoded,
    &'a Tensor,
    Option<&'a Tensor>,
);

fn typed<R: Real>((pixels, encoder, weight, bias): Args, s: Sizes, grad: bool) -> EncodedConv {
    let px = host::<R>(pixels);
    let bg_values = background_values(px, &s);
    let background = encoder(&Tensor::from_slice(&bg_values).reshape([1, s.channels as i64, 1, 1]));
    let events = event_pixels(px, &bg_values, &s);
    let encoded = encoder(&event_values(px, &events, &s));
    let w = host::<R>(weight);
    let wt = taps_last(w, &s);
    let (bg, sp) = (host::<R>(&background.spikes), host::<R>(&encoded.spikes));
    // [T * B, OH, OW, O]: bias and background, then every differing spike's kernel columns.
    let block = s.out_plane() * s.outputs;
    let mut acc = vec![R::of(0.0); s.steps * s.batch * block];
    let base = background_term(w, bias.map(host::<R>), bg, &s);
    for (img, out) in acc.chunks_exact_mut(block).enumerate() {
        let t = img / s.batch;
        for column in out.chunks_exact_mut(s.outputs) {
            column.copy_from_slice(&base[t * s.outputs..][..s.outputs]);
        }
    }
    let ev = Events {
        pixels: &events,
        spikes: sp,
        background: bg,
    };
    add_events(&mut acc, ev, &wt, &s);
    let dims = [s.steps, s.batch, s.outputs, s.out[0], s.out[1]].map(|d| d as i64);
    let mut output = Tensor::empty(dims, (R::KIND, Device::Cpu));
    transpose_blocks(&acc, [s.out_plane(), s.outputs], host_mut::<R>(&mut output));
    let grad = grad.then(|| State {
        sizes: s,
        background,
        events,
        encoded,
        weight: weight.shallow_clone(),
    });
    EncodedConv { output, grad }
}

/// The event pixels with their spikes `[T, E * C']` and the background's `[T, C']`.
#[derive(Clone, Copy)]
struct Events<'a, R> {
    pixels: &'a [[u32; 3]],
    spikes: &'a [R],
    background: &'a [R],
}

/// Adds every differing spike's kernel columns to `acc` `[T * B, OH, OW, O]` (`wt`: the weights
/// `[C', KH, KW, O]`).
fn add_events<R: Real>(acc: &mut [R], events: Events<R>, wt: &[R], s: &Sizes) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: this CPU has AVX2, the only feature the copy is compiled for.
        unsafe { add_events_avx2(acc, events, wt, s) };
        return;
    }
    add_events_loops(acc, events, wt, s);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn add_events_avx2<R: Real>(acc: &mut [R], events: Events<R>, wt: &[R], s: &Sizes) {
    add_events_loops(acc, events, wt, s);
}

#[inline(always)]
fn add_events_loops<R: Real>(acc: &mut [R], ev: Events<R>, wt: &[R], s: &Sizes) {
    let (events, sp, bg) = (ev.pixels, ev.spikes, ev.background);
    let (cc, o, block) = (s.spike_channels, s.outputs, s.out_plane() * s.outputs);
    let plane = wt.len() / cc;
    let n = events.len();
    let mut windows = Vec::new();
    for (e, &[b, y, x]) in events.iter().enumerate() {
        s.windows_into([y as usize, x as usize], &mut windows);
        for t in 0..s.steps {
            let out = &mut acc[(t * s.batch + b as usize) * block..][..block];
            for c in 0..cc {
                let d = sp[(t * n + e) * cc + c] - bg[t * cc + c];
                if d == R::of(0.0) {
                    continue;
                }
                let wc = &wt[c * plane..][..plane];
                for &(at, tap) in &windows {
                    for (dst, &w) in out[at..][..o].iter_mut().zip(&wc[tap..][..o]) {
                        *dst = *dst + d * w;
                    }
                }
            }
        }
    }
}

/// Degrees (by libtorch, as the dense encoder computes them) and IF spikes of pixels `[K, C, 1, 1]`.
fn encode(
    values: &Tensor,
    (membership, params): (Membership, &Tensor),
    steps: i64,
    grad: bool,
) -> Encoded {
    let degrees = membership(values, params);
    let flat = degrees.detach().contiguous().flatten(0, -1);
    let out = scan::by_kind(
        &flat,
        || scan::scan::<f32>(&flat, steps, true, grad, scan::IntegrateFire),
        || scan::scan::<f64>(&flat, steps, true, grad, scan::IntegrateFire),
    );
    Encoded {
        degrees,
        spikes: out.spikes,
        gains: out.coefficients.map(|(gain, _)| gain),
    }
}

/// Pixels per sample of [`background_values`].
const SAMPLE_EVERY: usize = 31;

/// Per input channel, the most common value among every `SAMPLE_EVERY`-th pixel of the batch (the
/// smallest on a tie, so the choice does not depend on hashing).
fn background_values<R: Real>(px: &[R], s: &Sizes) -> Vec<R> {
    let plane = s.size[0] * s.size[1];
    (0..s.channels)
        .map(|c| {
            let mut counts: HashMap<u64, usize> = HashMap::new();
            for b in 0..s.batch {
                let p = &px[(b * s.channels + c) * plane..][..plane];
                for &v in p.iter().step_by(SAMPLE_EVERY) {
                    *counts.entry(v.to_f64().to_bits()).or_default() += 1;
                }
            }
            let best = counts.into_iter().max_by(|a, b| {
                a.1.cmp(&b.1)
                    .then(f64::from_bits(b.0).total_cmp(&f64::from_bits(a.0)))
            });
            R::of(best.map_or(0.0, |(bits, _)| f64::from_bits(bits)))
        })
        .collect()
}

/// (frame, row, column) of every pixel where some channel differs from its background value.
fn event_pixels<R: Real>(px: &[R], bg: &[R], s: &Sizes) -> Vec<[u32; 3]> {
    let (plane, width) = (s.size[0] * s.size[1], s.size[1]);
    let mut events = Vec::new();
    for b in 0..s.batch {
        let frame = &px[b * s.channels * plane..][..s.channels * plane];
        for p in 0..plane {
            if (0..s.channels).any(|c| frame[c * plane + p] != bg[c]) {
                events.push([b, p / width, p % width].map(|v| v as u32));
            }
        }
    }
    events
}

/// The event pixels' values `[E, C, 1, 1]`.
fn event_values<R: Real>(px: &[R], events: &[[u32; 3]], s: &Sizes) -> Tensor {
    let (plane, width) = (s.size[0] * s.size[1], s.size[1]);
    let mut v = Vec::with_capacity(events.len() * s.channels);
    for &[b, y, x] in events {
        for c in 0..s.channels {
            v.push(px[(b as usize * s.channels + c) * plane + y as usize * width + x as usize]);
        }
    }
    Tensor::from_slice(&v).reshape([events.len() as i64, s.channels as i64, 1, 1])
}

/// The weights `[O, C', KH, KW]` as `[C', KH, KW, O]`.
fn taps_last<R: Real>(w: &[R], s: &Sizes) -> Vec<R> {
    let mut wt = vec![R::of(0.0); w.len()];
    transpose_blocks(w, [s.outputs, w.len() / s.outputs], &mut wt);
    wt
}

/// `sum_{ki, kj} w[o, c, ki, kj]` as `[O, C']`.
fn kernel_sums<R: Real>(w: &[R], s: &Sizes) -> Vec<R> {
    let taps = s.kernel[0] * s.kernel[1];
    w.chunks_exact(taps)
        .map(|k| k.iter().fold(R::of(0.0), |a, &v| a + v))
        .collect()
}

/// Per step and output channel, `bias[o] + sum_c bg[t, c] sum_{ki, kj} w[o, c, ki, kj]`, `[T, O]`.
fn background_term<R: Real>(w: &[R], bias: Option<&[R]>, bg: &[R], s: &Sizes) -> Vec<R> {
    let sums = kernel_sums(w, s);
    let cc = s.spike_channels;
    let mut base = vec![R::of(0.0); s.steps * s.outputs];
    for t in 0..s.steps {
        for o in 0..s.outputs {
            let mut v = bias.map_or(R::of(0.0), |b| b[o]);
            for c in 0..cc {
                v = v + bg[t * cc + c] * sums[o * cc + c];
            }
            base[t * s.outputs + o] = v;
        }
    }
    base
}

impl EncodedConv {
    /// For the gradient `g` `[T, B, O, OH, OW]` of the output: the gradients of the weights
    /// `[O, C', KH, KW]` and the bias `[O]`, and a scalar on the graph of the membership parameters
    /// whose gradient is theirs (the degrees against their gradients).
    pub(crate) fn gradients(&self, g: &Tensor) -> [Tensor; 3] {
        let state = self
            .grad
            .as_ref()
            .expect("an encoded convolution run for a gradient");
        let g = g.contiguous();
        by_kind(&g, || state.typed::<f32>(&g), || state.typed::<f64>(&g))
    }
}

impl State {
    fn typed<R: Real>(&self, g: &Tensor) -> [Tensor; 3] {
        let s = &self.sizes;
        let (gt, sums) = channels_last_with_sums(host::<R>(g), s);
        let w = host::<R>(&self.weight);
        let wt = taps_last(w, s);
        let bg = host::<R>(&self.background.spikes);
        let mut dw = background_weight_grad(bg, &sums, wt.len(), s);
        let input = EventGradients {
            events: Events {
                pixels: &self.events,
                spikes: host::<R>(&self.encoded.spikes),
                background: bg,
            },
            gain: host::<R>(gains(&self.encoded)),
            gt: &gt,
            wt: &wt,
            sizes: s,
        };
        let (event_grad, event_sums) = event_gradients(input, &mut dw);
        let bg_grad = background_spike_grad(
            (&sums, &event_sums),
            &kernel_sums(w, s),
            host::<R>(gains(&self.background)),
            s,
        );
        let against =
            |e: &Encoded, grad: &[R]| e.degrees.flatten(0, -1).dot(&Tensor::from_slice(grad));
        let membership = against(&self.encoded, &event_grad) + against(&self.background, &bg_grad);
        let mut weight = Tensor::empty(self.weight.size(), (R::KIND, Device::Cpu));
        let taps = dw.len() / s.outputs;
        transpose_blocks(&dw, [taps, s.outputs], host_mut::<R>(&mut weight));
        let mut bias = vec![R::of(0.0); s.outputs];
        for step in sums.chunks_exact(s.outputs) {
            for (b, &v) in bias.iter_mut().zip(step) {
                *b = *b + v;
            }
        }
        [weight, Tensor::from_slice(&bias), membership]
    }
}

/// The IF gains of a forward pass run for a gradient.
fn gains(e: &Encoded) -> &Tensor {
    e.gains
        .as_ref()
        .expect("gains where a gradient is asked for")
}

/// The output gradient `g` `[T * B, O, OH, OW]` as `[T * B, OH, OW, O]`, and per step its sum over
/// frames and positions, `[T, O]`.
fn channels_last_with_sums<R: Real>(g: &[R], s: &Sizes) -> (Vec<R>, Vec<R>) {
    let block = s.out_plane() * s.outputs;
    let mut gt = vec![R::of(0.0); g.len()];
    transpose_blocks(g, [s.outputs, s.out_plane()], &mut gt);
    let mut sums = vec![R::of(0.0); s.steps * s.outputs];
    for (img, gi) in gt.chunks_exact(block).enumerate() {
        let sum = &mut sums[img / s.batch * s.outputs..][..s.outputs];
        for column in gi.chunks_exact(s.outputs) {
            for (a, &v) in sum.iter_mut().zip(column) {
                *a = *a + v;
            }
        }
    }
    (gt, sums)
}

/// The background's part of the weights' gradient, `[C', KH, KW, O]` (`len` values): every tap of
/// a spike channel gets, per step the background fires it, that step's output gradient sum.
fn background_weight_grad<R: Real>(bg: &[R], sums: &[R], len: usize, s: &Sizes) -> Vec<R> {
    let cc = s.spike_channels;
    let plane = len / cc;
    let mut dw = vec![R::of(0.0); len];
    for (t, step) in sums.chunks_exact(s.outputs).enumerate() {
        for c in 0..cc {
            let on = bg[t * cc + c];
            for tap in dw[c * plane..][..plane].chunks_exact_mut(s.outputs) {
                for (d, &v) in tap.iter_mut().zip(step) {
                    *d = *d + on * v;
                }
            }
        }
    }
    dw
}

/// The spike gradient of all background pixels together, through the IF transpose (`gains` the
/// background's `[T, C']`), `[C']`: per step, the whole plane's spike gradient (the output
/// gradient sums `[T, O]` against the kernel sums `[O, C']`) less the events' (`[T, C']`).
fn background_spike_grad<R: Real>(
    (sums, event_sums): (&[R], &[R]),
    ksum: &[R],
    gains: &[R],
    s: &Sizes,
) -> Vec<R> {
    let cc = s.spike_channels;
    let mut grad = vec![R::of(0.0); cc];
    for (t, step) in sums.chunks_exact(s.outputs).enumerate() {
        for (c, gc) in grad.iter_mut().enumerate() {
            let plane_sum = step
                .iter()
                .enumerate()
                .fold(R::of(0.0), |a, (o, &v)| a + v * ksum[o * cc + c]);
            let rest = plane_sum - event_sums[t * cc + c];
            *gc = *gc + gains[t * cc + c] * rest;
        }
    }
    grad
}

/// What the events' gradients read: the events, their IF gains `[T, E * C']`, the output gradient
/// `gt` `[T * B, OH, OW, O]` and the weights `wt` `[C', KH, KW, O]`.
#[derive(Clone, Copy)]
struct EventGradients<'a, R> {
    events: Events<'a, R>,
    gain: &'a [R],
    gt: &'a [R],
    wt: &'a [R],
    sizes: &'a Sizes,
}

/// The events' part of the weights' gradient (added to `dw` `[C', KH, KW, O]`) and, per event
/// pixel and spike channel, the spike gradient through the IF transpose, `[E, C']`; also, per step
/// and spike channel, the events' spike gradient summed, `[T, C']`.
fn event_gradients<R: Real>(input: EventGradients<R>, dw: &mut [R]) -> (Vec<R>, Vec<R>) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: this CPU has AVX2 and FMA, the only features the copy is compiled for.
        return unsafe { event_gradients_avx2(input, dw) };
    }
    event_gradients_loops(input, dw)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn event_gradients_avx2<R: Real>(input: EventGradients<R>, dw: &mut [R]) -> (Vec<R>, Vec<R>) {
    event_gradients_loops(input, dw)
}

#[inline(always)]
fn event_gradients_loops<R: Real>(input: EventGradients<R>, dw: &mut [R]) -> (Vec<R>, Vec<R>) {
    let EventGradients {
        events,
        gain,
        gt,
        wt,
        sizes: s,
    } = input;
    let (cc, o, block) = (s.spike_channels, s.outputs, s.out_plane() * s.outputs);
    let (sp, bg) = (events.spikes, events.background);
    let events = events.pixels;
    let plane = wt.len() / cc;
    let n = events.len();
    let mut event_grad = vec![R::of(0.0); n * cc];
    let mut event_sums = vec![R::of(0.0); s.steps * cc];
    let mut windows = Vec::new();
    let mut acc = vec![R::of(0.0); o];
    for (e, &[b, y, x]) in events.iter().enumerate() {
        s.windows_into([y as usize, x as usize], &mut windows);
        for t in 0..s.steps {
            let gi = &gt[(t * s.batch + b as usize) * block..][..block];
            for c in 0..cc {
                let wc = &wt[c * plane..][..plane];
                acc.fill(R::of(0.0));
                for &(at, tap) in &windows {
                    for ((a, &gv), &w) in acc.iter_mut().zip(&gi[at..][..o]).zip(&wc[tap..][..o]) {
                        *a = gv.mul_add(w, *a);
                    }
                }
                let spike_grad = acc.iter().fold(R::of(0.0), |a, &v| a + v);
                let k = (t * n + e) * cc + c;
                event_grad[e * cc + c] = event_grad[e * cc + c] + gain[k] * spike_grad;
                event_sums[t * cc + c] = event_sums[t * cc + c] + spike_grad;
                let d = sp[k] - bg[t * cc + c];
                if d == R::of(0.0) {
                    continue;
                }
                let dwc = &mut dw[c * plane..][..plane];
                for &(at, tap) in &windows {
                    for (dst, &gv) in dwc[tap..][..o].iter_mut().zip(&gi[at..][..o]) {
                        *dst = *dst + d * gv;
                    }
                }
            }
        }
    }
    (event_grad, event_sums)
}

/// Every block of `rows * cols` values of `src`, a `[rows, cols]` matrix, into `dst` as
/// `[cols, rows]`.
fn transpose_blocks<R: Real>(src: &[R], [rows, cols]: [usize; 2], dst: &mut [R]) {
    for (from, to) in src
        .chunks_exact(rows * cols)
        .zip(dst.chunks_exact_mut(rows * cols))
    {
        for (r, row) in from.chunks_exact(cols).enumerate() {
            for (c, &v) in row.iter().enumerate() {
                to[c * rows + r] = v;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use tch::{Kind, nn::Module};

    use super::*;
    use crate::nets::surrogate;

    /// The encoded pass's output and gradients (weights, bias, membership parameters) for
    /// `pixels`, and the dense path's (libtorch's membership function, IF encoder, convolution),
    /// in f64.
    fn both(pixels: &Tensor, membership: Membership, params: &[f64]) -> ([Tensor; 4], [Tensor; 4]) {
        tch::manual_seed(1);
        let mut vs = nn::VarStore::new(Device::Cpu);
        let cfg = nn::ConvConfig {
            stride: 2,
            ..Default::default()
        };
        let conv = nn::conv2d(vs.root(), 6, 4, 3, cfg);
        vs.double();
        let mut mf = Tensor::from_slice(params)
            .reshape([1, 3, 3])
            .repeat([2, 1, 1])
            .set_requires_grad(true);
        let steps = 4;
        let spikes = surrogate::if_encode(&membership(pixels, &mf), steps);
        let s = spikes.size();
        let dense = conv.forward(&spikes.reshape([s[0] * s[1], s[2], s[3], s[4]]));
        let dense = dense.reshape([s[0], s[1], -1, dense.size()[2], dense.size()[3]]);
        let g = Tensor::randn(dense.size(), (Kind::Double, Device::Cpu));
        (&dense * &g).sum(Kind::Double).backward();
        let grads = |t: &Tensor| t.grad().detach().copy();
        let bias = conv.bs.as_ref().unwrap();
        let want = [dense.detach(), grads(&conv.ws), grads(bias), grads(&mf)];
        mf.zero_grad();
        let fused = forward(pixels, (membership, &mf), (&conv, 2), steps, true);
        let [dw, db, term] = fused.gradients(&g);
        term.backward();
        ([fused.output, dw, db, grads(&mf)], want)
    }

    fn check(pixels: Tensor, what: &str) {
        let triangles = [-0.5, 0.0, 0.5, 0.0, 0.5, 1.0, 0.5, 1.0, 1.5];
        let gaussians = [0.0, 0.3, 0.0, 0.5, 0.2, 0.0, 1.0, 0.4, 0.0];
        for (kind, membership, params) in [
            (
                "triangular",
                surrogate::triangular as Membership,
                &triangles,
            ),
            ("gaussian", surrogate::gaussian, &gaussians),
        ] {
            let (got, want) = both(&pixels, membership, params);
            for (i, (g, w)) in got.iter().zip(&want).enumerate() {
                let err = (g - w).abs().max().double_value(&[]);
                let scale = w.abs().max().double_value(&[]).max(1e-3);
                assert!(
                    err <= 1e-10 * scale,
                    "{what}, {kind}: part {i} off by {err} of {scale}"
                );
            }
        }
    }

    #[test]
    fn frames_of_one_value_and_frames_of_many_give_the_dense_results() {
        let opts = (Kind::Double, Device::Cpu);
        // Every pixel the background (no events), two channels.
        check(Tensor::full([3, 2, 9, 11], 100.0 / 255.0, opts), "uniform");
        // Every pixel its own value (all events).
        check(Tensor::rand([3, 2, 9, 11], opts), "random");
        // A background with some other values, and channels with different backgrounds.
        let mask = Tensor::rand([3, 2, 9, 11], opts)
            .lt(0.2)
            .to_kind(Kind::Double);
        let bg = Tensor::from_slice(&[0.0, 0.4]).reshape([1, 2, 1, 1]);
        check(
            &bg * (1.0 - &mask) + Tensor::rand([3, 2, 9, 11], opts) * &mask,
            "mixed",
        );
    }
}
