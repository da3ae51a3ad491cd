//! Input encoders: pixels in [0, 1] -> the first layer's input events, once per time step.
//!
//! - **Rate** (`rate`): element e of stream s (0 = BEV, 1 = pseudo-image) spikes at step t iff
//!   `u(seed, s, t, e) < p`, where `u` is the top 24 bits of the SplitMix64 output for counter
//!   `c = s * 2^40 + t * 2^32 + e`, divided by 2^24. That is: `z = seed + (c + 1) * 0x9E3779B97F4A7C15`
//!   (wrapping), then `z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9`, `z = (z ^ (z >> 27)) * 0x94D049BB133111EB`,
//!   `z ^= z >> 31`, `u = (z >> 40) / 2^24` (exact in f32). The draw depends only on (seed, s, t, e),
//!   so any implementation reproduces the same spikes in any order; `seed` is the frame's seed.
//! - **Membership** (`fuzzy`, `fuzzy-nodec`, `gauss`): each element p of input channel ch is
//!   expanded into N channels `ch * N + i` with degree `mu_i(p)` (computed once per frame), and
//!   each expanded element is an IF neuron: `v <- v + mu; if v >= th { spike; v <- v - th }`, v = 0
//!   at frame start, th = the manifest's `encoder.if_threshold` (1.0, docs/architecture.md §3).
//!   Triangular (a, b, c), paper §IV-A: 0 for p <= a, `(p - a) / (b - a)` for
//!   a < p <= b, `(c - p) / (c - b)` for b < p <= c, 0 for p > c. Gaussian (m, sigma, _):
//!   `exp(-((p - m) * (p - m)) / (2 * sigma * sigma))`. All in f32, in that order of operations.
//! - **Analog** (`analog-in`): the pixel values themselves, as graded events.
//!
//! Element e of a [first, second, channels] picture is `(x * second + y) * channels + ch`.

use crate::error::EngineError;
use crate::events::Events;
use crate::tensors::expect_len;
use spikedrive_model::{EncoderKind, check_membership};

/// SplitMix64's increment (Steele, Lea, Flood, "Fast splittable pseudorandom number generators",
/// OOPSLA 2014).
const GOLDEN_GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// The uniform draw in [0, 1) of the rate encoder for (seed, stream, step, element); see the
/// module doc. `step` must be below 256 and `element` below 2^32.
pub fn rate_uniform(seed: u64, stream: u64, step: u64, element: u64) -> f32 {
    let counter = (stream << 40) | (step << 32) | element;
    let mut z = seed.wrapping_add(counter.wrapping_add(1).wrapping_mul(GOLDEN_GAMMA));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 40) as f32 / (1u32 << 24) as f32
}

/// Multiplier of [`episode_frame_seed`]: the 64-bit FNV prime, so the seeds of two episodes' frames
/// stay apart for any realistic episode length (2^40 decisions).
const EPISODE_SEED_STRIDE: u64 = 0x100_0000_01B3;

/// The rate encoder's seed for decision `step` (0-based) of the episode on `episode_seed`:
/// `episode_seed * 0x100000001B3 + step`, wrapping. Evaluation (the training crate's and
/// `spikedrive eval`) and the HighwayEnv bridge (`tools/highway_bridge.py`, as the frame ids of one
/// stream per episode) all seed frames this way, so an episode's spikes depend on its own seed and
/// step alone, not on which episodes were driven before it.
pub fn episode_frame_seed(episode_seed: u64, step: u64) -> u64 {
    episode_seed
        .wrapping_mul(EPISODE_SEED_STRIDE)
        .wrapping_add(step)
}

/// Which membership function family a bank holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum MembershipKind {
    /// Triangles (a, b, c) with a < b < c.
    Triangular,
    /// Gaussians (mean, sigma > 0, unused).
    Gaussian,
}

/// N membership functions for each input channel, from a tensor [channels, N, 3].
#[derive(Clone, Debug)]
pub(crate) struct MembershipBank {
    kind: MembershipKind,
    count: usize,
    /// [channel][i] -> parameters.
    params: Vec<[f32; 3]>,
}

impl MembershipBank {
    /// Reads `channels * count` parameter triples, valid by the model format's rule
    /// ([`spikedrive_model::check_membership`]).
    pub(crate) fn new(
        name: &str,
        kind: MembershipKind,
        channels: usize,
        count: usize,
        tensor: &[f32],
    ) -> Result<MembershipBank, EngineError> {
        expect_len(name, "mf", tensor.len(), channels * count * 3)?;
        let format_kind = match kind {
            MembershipKind::Triangular => EncoderKind::Triangular,
            MembershipKind::Gaussian => EncoderKind::Gaussian,
        };
        check_membership(format_kind, count, tensor).map_err(|reason| EngineError::Shape {
            layer: name.to_owned(),
            reason,
        })?;
        let params: Vec<[f32; 3]> = tensor.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
        Ok(MembershipBank {
            kind,
            count,
            params,
        })
    }

    /// Functions per input channel (N).
    pub(crate) fn count(&self) -> usize {
        self.count
    }

    /// Degree of membership of `p` in function `i` of input channel `ch`.
    pub(crate) fn degree(&self, ch: usize, i: usize, p: f32) -> f32 {
        let [a, b, c] = self.params[ch * self.count + i];
        match self.kind {
            MembershipKind::Triangular => {
                if p <= a || p > c {
                    0.0
                } else if p <= b {
                    (p - a) / (b - a)
                } else {
                    (c - p) / (c - b)
                }
            }
            MembershipKind::Gaussian => {
                let d = p - a;
                (-(d * d) / (2.0 * b * b)).exp()
            }
        }
    }
}

/// How one modality's pixels become the first layer's input.
#[derive(Clone, Debug)]
pub(crate) enum Encoding {
    /// Pixels as graded events (no neurons).
    Analog,
    /// Bernoulli rate code on the given stream (0 = BEV, 1 = pseudo-image).
    Rate {
        /// The stream number s of the module doc.
        stream: u64,
    },
    /// Membership functions into IF neurons with the given threshold.
    Membership(MembershipBank, f32),
}

/// Per-frame state of one modality's encoder, preallocated at load.
#[derive(Clone, Debug)]
pub(crate) struct InputEncoder {
    encoding: Encoding,
    channels: usize,
    /// Input picture, values in [0, 1], [pixels][channels].
    pixels: Vec<f32>,
    /// Membership degrees [pixels][channels * N] (membership only).
    degrees: Vec<f32>,
    /// IF membranes (membership; its length is the neuron count for every spiking encoding).
    membrane: Vec<f32>,
    /// Membership: the spikes of recently seen pixel values in a frame of one chunk.
    memo: SpikeMemo,
}

/// Direct-mapped cache of the spike bytes of a pixel value's N (at most 5) membership neurons
/// over a whole frame of one chunk, keyed by (channel, value bits, steps). The bytes are a
/// function of the key alone (the neurons start at rest every frame and the parameters are
/// fixed at load), so
/// entries stay valid across frames; a pixel whose value was seen before (the BEV has at most
/// 256 grey levels; a pseudo-image repeats each ray's value along its shadow) copies N bytes
/// instead of computing N degrees and N IF trajectories.
#[derive(Clone, Debug)]
struct SpikeMemo {
    keys: Vec<u64>,
    /// [slot][N].
    bytes: Vec<u8>,
}

impl SpikeMemo {
    /// Slots (a power of two).
    const SLOTS: usize = 1024;
    /// No key: keys hold `steps` (<= 8) in bits 56..60.
    const EMPTY: u64 = u64::MAX;

    fn new(n: usize) -> SpikeMemo {
        SpikeMemo {
            keys: vec![SpikeMemo::EMPTY; if n == 0 { 0 } else { SpikeMemo::SLOTS }],
            bytes: vec![0; SpikeMemo::SLOTS * n],
        }
    }

    fn key(ch: usize, p: f32, steps: usize) -> u64 {
        u64::from(p.to_bits()) | (ch as u64) << 32 | (steps as u64) << 56
    }

    /// The slot of `key` (Fibonacci hashing: the top bits of a multiply).
    fn slot(key: u64) -> usize {
        (key.wrapping_mul(GOLDEN_GAMMA) >> (64 - SpikeMemo::SLOTS.trailing_zeros())) as usize
    }
}

impl InputEncoder {
    /// An encoder for pictures of `elements` values (positions x `channels`).
    pub(crate) fn new(encoding: Encoding, elements: usize, channels: usize) -> InputEncoder {
        let expanded = elements * expansion(&encoding);
        let neurons = if matches!(encoding, Encoding::Analog) {
            0
        } else {
            expanded
        };
        InputEncoder {
            channels,
            pixels: vec![0.0; elements],
            degrees: vec![
                0.0;
                if matches!(encoding, Encoding::Membership(..)) {
                    expanded
                } else {
                    0
                }
            ],
            membrane: vec![0.0; neurons],
            memo: SpikeMemo::new(if let Encoding::Membership(bank, _) = &encoding {
                bank.count()
            } else {
                0
            }),
            encoding,
        }
    }

    /// Elements of the encoded map (the first conv's input).
    pub(crate) fn output_len(&self) -> usize {
        self.pixels.len() * expansion(&self.encoding)
    }

    /// Encoder neurons (0 for analog).
    pub(crate) fn neurons(&self) -> usize {
        self.membrane.len()
    }

    /// The picture of the current frame, [pixels][channels], values in [0, 1].
    pub(crate) fn pixels_mut(&mut self) -> &mut [f32] {
        &mut self.pixels
    }

    /// Starts a frame on the picture in [`InputEncoder::pixels_mut`]. Returns the
    /// multiply-accumulates of the frame's membership degrees (one per degree; they are computed
    /// by the first [`InputEncoder::encode_chunk`], as are the IF membranes' starts at 0).
    pub(crate) fn begin_frame(&mut self) -> u64 {
        self.degrees.len() as u64
    }

    /// The previous pixel of element `e`'s channel if it holds the same value, bit for bit:
    /// its membership neurons then see the same degrees and, from the same start, follow the
    /// same IF trajectory, so their spikes are copied instead of computed (pictures are mostly
    /// uniform stretches: road, empty LiDAR cells). The degrees and membranes of such a repeating
    /// pixel are not kept at all: the pixels do not change within a frame, so in every chunk the
    /// same pixels repeat and only the first of each run is ever read.
    #[inline(always)]
    fn repeats(&self, e: usize) -> Option<usize> {
        let prev = e.checked_sub(self.channels)?;
        (self.pixels[prev].to_bits() == self.pixels[e].to_bits()).then_some(prev)
    }

    /// The events of an `analog` encoder: the nonzero pixels with their values, into `out`
    /// (cleared first). Other encodings emit nothing here ([`InputEncoder::encode_chunk`]).
    pub(crate) fn analog_events(&self, out: &mut Events) {
        out.clear();
        if matches!(self.encoding, Encoding::Analog) {
            for (e, &p) in self.pixels.iter().enumerate() {
                if p != 0.0 {
                    out.push(e as u32, p);
                }
            }
        }
    }

    /// Spikes of steps `t0 .. t0 + steps` (`steps` <= 8, `t0 + steps` <= 256) into `raster`, one
    /// byte per element of [`InputEncoder::output_len`] with bit j = a spike at step `t0 + j`
    /// (other bits clear). Chunks must follow each other from `t0 = 0` within a frame (the IF
    /// membranes carry over); `last` says that no chunk of this frame follows, so the IF state
    /// is not stored (a frame of at most 8 steps keeps none). Returns the neuron updates done;
    /// an `analog` encoder has no neurons, leaves `raster` silent and returns 0.
    pub(crate) fn encode_chunk(
        &mut self,
        seed: u64,
        t0: usize,
        steps: usize,
        last: bool,
        raster: &mut [u8],
    ) -> u64 {
        assert!(
            steps <= 8 && raster.len() == self.output_len(),
            "encoder raster does not fit"
        );
        match &self.encoding {
            Encoding::Analog => {
                raster.fill(0);
                return 0;
            }
            Encoding::Rate { stream } => {
                raster.fill(0);
                for t in 0..steps {
                    let step = (t0 + t) as u64;
                    for (e, (&p, r)) in self.pixels.iter().zip(raster.iter_mut()).enumerate() {
                        *r |= u8::from(rate_uniform(seed, *stream, step, e as u64) < p) << t;
                    }
                }
            }
            Encoding::Membership(bank, _) => match (t0 == 0, last) {
                (true, true) => match bank.count() {
                    1 => self.membership_once::<1>(steps, raster),
                    2 => self.membership_once::<2>(steps, raster),
                    3 => self.membership_once::<3>(steps, raster),
                    4 => self.membership_once::<4>(steps, raster),
                    5 => self.membership_once::<5>(steps, raster),
                    _ => self.membership_chunk::<true, false>(steps, raster),
                },
                (true, false) => self.membership_chunk::<true, true>(steps, raster),
                (false, true) => self.membership_chunk::<false, false>(steps, raster),
                (false, false) => self.membership_chunk::<false, true>(steps, raster),
            },
        }
        (raster.len() * steps) as u64
    }

    /// The IF neurons of a membership encoder over one chunk, one pixel at a time: a pixel that
    /// repeats its predecessor copies its spikes, any other computes its degrees (`FIRST`: the
    /// frame's first chunk, membranes start at 0) or reads them with its membranes, and stores
    /// both for the next chunk when `KEEP`.
    fn membership_chunk<const FIRST: bool, const KEEP: bool>(
        &mut self,
        steps: usize,
        raster: &mut [u8],
    ) {
        let Encoding::Membership(bank, threshold) = &self.encoding else {
            unreachable!("called for membership encoders only");
        };
        let (n, threshold) = (bank.count(), *threshold);
        let mut ch = 0;
        for e in 0..self.pixels.len() {
            let row = e * n;
            if let Some(prev) = self.repeats(e) {
                copy_back(raster, prev * n, row, n);
            } else {
                let p = self.pixels[e];
                for i in 0..n {
                    let (x, mut v) = if FIRST {
                        (bank.degree(ch, i, p), 0.0)
                    } else {
                        (self.degrees[row + i], self.membrane[row + i])
                    };
                    raster[row + i] = integrate_and_fire(&mut v, x, threshold, steps);
                    if KEEP {
                        self.degrees[row + i] = x;
                        self.membrane[row + i] = v;
                    }
                }
            }
            // The channel of the next element, without a division.
            ch = if ch + 1 == self.channels { 0 } else { ch + 1 };
        }
    }

    /// A frame of one chunk: each pixel's spikes are those of the last pixel if it has the same
    /// key (channel, value), else the [`SpikeMemo`]'s, computed on a miss. `N` functions per
    /// channel, so a pixel's bytes are one fixed-size copy.
    fn membership_once<const N: usize>(&mut self, steps: usize, raster: &mut [u8]) {
        let Encoding::Membership(bank, threshold) = &self.encoding else {
            unreachable!("called for membership encoders only");
        };
        let threshold = *threshold;
        let (keys, memo) = (&mut self.memo.keys, self.memo.bytes.as_chunks_mut::<N>().0);
        let (mut last_key, mut last) = (SpikeMemo::EMPTY, [0u8; N]);
        let mut ch = 0;
        for (&p, row) in self.pixels.iter().zip(raster.as_chunks_mut::<N>().0) {
            let key = SpikeMemo::key(ch, p, steps);
            if key != last_key {
                let slot = SpikeMemo::slot(key);
                if keys[slot] != key {
                    for (i, byte) in memo[slot].iter_mut().enumerate() {
                        let x = bank.degree(ch, i, p);
                        *byte = integrate_and_fire(&mut 0.0, x, threshold, steps);
                    }
                    keys[slot] = key;
                }
                (last_key, last) = (key, memo[slot]);
            }
            *row = last;
            ch = if ch + 1 == self.channels { 0 } else { ch + 1 };
        }
    }
}

fn expansion(encoding: &Encoding) -> usize {
    match encoding {
        Encoding::Membership(bank, _) => bank.count(),
        Encoding::Analog | Encoding::Rate { .. } => 1,
    }
}

/// Copies `buf[from..from + n]` to `buf[to..to + n]` (`from + n <= to`); a loop, as `n` is a
/// handful of values and a `memmove` call costs more than the copy.
#[inline(always)]
fn copy_back<T: Copy>(buf: &mut [T], from: usize, to: usize, n: usize) {
    let (head, tail) = buf.split_at_mut(to);
    for (d, &s) in tail[..n].iter_mut().zip(&head[from..from + n]) {
        *d = s;
    }
}

/// `steps` steps of one IF neuron with subtractive reset (docs/architecture.md §3) and input
/// `x`; returns its spikes, bit t = step t.
#[inline(always)]
fn integrate_and_fire(v: &mut f32, x: f32, threshold: f32, steps: usize) -> u8 {
    let mut spikes = 0;
    for t in 0..steps {
        let vn = *v + x;
        let spike = vn >= threshold;
        *v = if spike { vn - threshold } else { vn };
        spikes |= u8::from(spike) << t;
    }
    spikes
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper_triangles() -> MembershipBank {
        // paper §IV-A worked example: (0, .2, .4), (.3, .5, .7), (.6, .8, 1).
        let t = [0.0, 0.2, 0.4, 0.3, 0.5, 0.7, 0.6, 0.8, 1.0];
        MembershipBank::new("mf", MembershipKind::Triangular, 1, 3, &t).unwrap()
    }

    #[test]
    fn triangles_out_of_order_and_bad_sigmas_are_rejected() {
        assert!(
            MembershipBank::new("mf", MembershipKind::Triangular, 1, 1, &[0.5, 0.2, 0.9]).is_err()
        );
        assert!(
            MembershipBank::new(
                "mf",
                MembershipKind::Triangular,
                1,
                1,
                &[f32::NAN, 0.2, 0.9]
            )
            .is_err()
        );
        assert!(
            MembershipBank::new("mf", MembershipKind::Triangular, 1, 1, &[0.5, 0.5, 0.5]).is_err(),
            "degenerate triangles are refused as the loader refuses them"
        );
        assert!(
            MembershipBank::new("mf", MembershipKind::Gaussian, 1, 1, &[0.5, 0.0, 0.0]).is_err()
        );
        assert!(
            MembershipBank::new("mf", MembershipKind::Gaussian, 1, 2, &[0.5, 0.1, 0.0]).is_err()
        );
    }

    #[test]
    fn triangles_match_the_papers_worked_example() {
        let bank = paper_triangles();
        let close = |a: f32, b: f32| (a - b).abs() < 1e-6;
        let d = |p| [0, 1, 2].map(|i| bank.degree(0, i, p));
        let [a, b, c] = d(0.35);
        assert!(close(a, 0.25) && close(b, 0.25) && c == 0.0);
        let [a, b, c] = d(0.75);
        assert!(a == 0.0 && b == 0.0 && close(c, 0.75));
        // Edges: 0 at a and beyond c, 1 at b.
        assert_eq!(d(0.0)[0], 0.0);
        assert_eq!(d(0.2)[0], 1.0);
        assert_eq!(d(1.0)[2], 0.0);
    }

    #[test]
    fn gaussian_is_one_at_the_mean() {
        let bank =
            MembershipBank::new("mf", MembershipKind::Gaussian, 1, 1, &[0.5, 0.1, 0.0]).unwrap();
        assert_eq!(bank.degree(0, 0, 0.5), 1.0);
        assert!((bank.degree(0, 0, 0.6) - (-0.5f32).exp()).abs() < 1e-6);
    }

    #[test]
    fn rate_draws_are_reproducible_and_uniform() {
        assert_eq!(rate_uniform(7, 0, 3, 11), rate_uniform(7, 0, 3, 11));
        assert_ne!(rate_uniform(7, 0, 3, 11), rate_uniform(8, 0, 3, 11));
        assert_ne!(rate_uniform(7, 0, 3, 11), rate_uniform(7, 1, 3, 11));
        let n = 20_000;
        let mean = (0..n).map(|e| rate_uniform(1, 0, 0, e) as f64).sum::<f64>() / n as f64;
        assert!((mean - 0.5).abs() < 0.01, "mean {mean}");
        assert!((0..n).all(|e| (0.0..1.0).contains(&rate_uniform(2, 1, 4, e))));
    }

    #[test]
    fn rate_code_extremes_are_exact() {
        let mut enc = InputEncoder::new(Encoding::Rate { stream: 0 }, 4, 1);
        enc.pixels_mut().copy_from_slice(&[0.0, 1.0, 0.0, 1.0]);
        enc.begin_frame();
        let mut raster = [0xAAu8; 4];
        assert_eq!(enc.encode_chunk(99, 0, 5, true, &mut raster), 20);
        assert_eq!(raster, [0, 0x1F, 0, 0x1F]);
    }

    #[test]
    fn rate_chunks_draw_the_steps_they_cover() {
        let mut enc = InputEncoder::new(Encoding::Rate { stream: 1 }, 64, 1);
        enc.pixels_mut().fill(0.5);
        let mut raster = [0u8; 64];
        enc.encode_chunk(3, 8, 2, true, &mut raster);
        for (e, &r) in raster.iter().enumerate() {
            let want = |t: u64| u8::from(rate_uniform(3, 1, t, e as u64) < 0.5);
            assert_eq!(r, want(8) | want(9) << 1, "element {e}");
        }
    }

    #[test]
    fn if_encoder_fires_at_the_rate_of_the_degree_across_chunks() {
        let mut enc = InputEncoder::new(Encoding::Membership(paper_triangles(), 1.0), 1, 1);
        enc.pixels_mut()[0] = 0.35; // degrees 0.25, 0.25, 0
        assert_eq!(enc.begin_frame(), 3);
        let mut raster = [0u8; 3];
        let mut spikes = [0; 3];
        // Nine steps (chunks of 8 and 1) give two spikes whether 0.25 rounds up or down in f32.
        for (t0, steps) in [(0, 8), (8, 1)] {
            assert_eq!(
                enc.encode_chunk(0, t0, steps, t0 > 0, &mut raster),
                3 * steps as u64
            );
            for (s, r) in spikes.iter_mut().zip(raster) {
                *s += r.count_ones();
            }
        }
        assert_eq!(spikes, [2, 2, 0]);
    }

    #[test]
    fn memoised_spikes_equal_computed_ones_across_frames_and_collisions() {
        // 3000 pixels of 1500 values (more than the memo's slots, so slots are evicted and
        // reused), two channels, and runs of equal values; frames of 5 and then 3 steps.
        let (pixels, channels) = (3000, 2);
        let bank = MembershipBank::new(
            "mf",
            MembershipKind::Triangular,
            2,
            3,
            &[
                0.0, 0.2, 0.4, 0.3, 0.5, 0.7, 0.6, 0.8, 1.0, 0.0, 0.3, 0.6, 0.2, 0.5, 0.8, 0.4,
                0.7, 1.0,
            ],
        )
        .unwrap();
        let mut memo = InputEncoder::new(Encoding::Membership(bank.clone(), 1.0), pixels, channels);
        let mut direct = InputEncoder::new(Encoding::Membership(bank, 1.0), pixels, channels);
        let picture: Vec<f32> = (0..pixels)
            .map(|e| ((e / 2 * 7919) % 1500) as f32 / 1500.0)
            .collect();
        for steps in [5, 5, 3] {
            let (mut a, mut b) = (vec![0u8; pixels * 3], vec![0u8; pixels * 3]);
            for (enc, raster, last) in [(&mut memo, &mut a, true), (&mut direct, &mut b, false)] {
                enc.pixels_mut().copy_from_slice(&picture);
                enc.begin_frame();
                enc.encode_chunk(0, 0, steps, last, raster);
            }
            assert_eq!(a, b, "{steps} steps");
            assert!(a.iter().any(|&r| r != 0 && r != (1 << steps) - 1));
        }
    }

    #[test]
    fn analog_events_are_the_nonzero_pixels() {
        let mut enc = InputEncoder::new(Encoding::Analog, 3, 1);
        enc.pixels_mut().copy_from_slice(&[0.0, 0.5, 0.25]);
        assert_eq!(enc.begin_frame(), 0);
        let mut ev = Events::with_capacity(3);
        enc.analog_events(&mut ev);
        assert_eq!(
            (ev.indices(), ev.values()),
            (&[1u32, 2][..], &[0.5f32, 0.25][..])
        );
        let mut raster = [1u8; 3];
        assert_eq!(enc.encode_chunk(0, 0, 4, true, &mut raster), 0);
        assert_eq!(raster, [0; 3]);
    }
}
