//! The fixed-point membership encoder of a quantized model: pixels in units of 2^-16, triangular
//! degrees in the same units, and IF neurons that integrate them.
//!
//! Per frame, pixel p (BEV byte b: `round(b * bev_input_scale * 2^16)` from a table made at
//! load; pseudo-image value v: `round(v * lidar_input_scale * 2^16)`, the one conversion from
//! the sensor's f32) and triangle (a, b, c) in the same units give the degree
//! `((p - a) << 16) / (b - a)` for a < p <= b, `((c - p) << 16) / (c - b)` for b < p <= c, else 0
//! (integer division rounding toward zero, in i64). Each step every IF neuron does
//! `v += degree; if v >= if_threshold { spike; v -= if_threshold }`.

use super::layer::Spikes;

/// One modality's encoder with its per-frame state.
#[derive(Clone, Debug)]
pub(crate) struct IntEncoder {
    /// Membership functions per channel (N).
    count: usize,
    channels: usize,
    /// Triangles [channel][function] as (a, b, c), units of 2^-16.
    triangles: Vec<[i64; 3]>,
    threshold: i32,
    /// This frame's pixels in units of 2^-16.
    pub(crate) pixels: Vec<i32>,
    degrees: Vec<i32>,
    membrane: Vec<i32>,
    pub(crate) out: Spikes,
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
        let neurons = elements * count;
        IntEncoder {
            count,
            channels,
            triangles: mf
                .chunks_exact(3)
                .map(|p| [p[0], p[1], p[2]].map(i64::from))
                .collect(),
            threshold,
            pixels: vec![0; elements],
            degrees: vec![0; neurons],
            membrane: vec![0; neurons],
            out: Spikes::with_capacity(neurons),
        }
    }

    /// IF neurons (= the first conv's input elements).
    pub(crate) fn neurons(&self) -> usize {
        self.membrane.len()
    }

    /// Degrees of this frame's pixels and IF membranes to 0; returns the degrees computed.
    pub(crate) fn begin_frame(&mut self) -> u64 {
        let n = self.count;
        for (e, &p) in self.pixels.iter().enumerate() {
            let ch = e % self.channels;
            for i in 0..n {
                self.degrees[e * n + i] = degree(self.triangles[ch * n + i], i64::from(p));
            }
        }
        self.membrane.fill(0);
        self.degrees.len() as u64
    }

    /// One step of every IF neuron into [`IntEncoder::out`]; returns the spikes.
    pub(crate) fn step(&mut self) -> u64 {
        self.out.clear();
        let th = self.threshold;
        for (i, (v, &d)) in self.membrane.iter_mut().zip(&self.degrees).enumerate() {
            // v < th <= 2^30 and d <= 2^16: no overflow.
            *v += d;
            if *v >= th {
                *v -= th;
                self.out.push(i as u32, 1);
            }
        }
        self.out.len() as u64
    }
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

    #[test]
    fn if_neurons_fire_at_the_threshold_with_subtractive_reset() {
        let one = 1 << 16;
        // One pixel, one function; the degree is 3/4 of the threshold.
        let mut enc = IntEncoder::new(1, 1, 1, &[0, 4, 8], one);
        enc.pixels[0] = 3;
        enc.begin_frame();
        let fired: Vec<u64> = (0..4).map(|_| enc.step()).collect();
        assert_eq!(fired, [0, 1, 1, 1]);
    }
}
