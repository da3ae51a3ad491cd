//! Leaky integrate-and-fire neurons, binary and ternary (docs/architecture.md §3, spiking rules).
//!
//! One step of one neuron with input current `x` (already summed for this step):
//! ```text
//! v <- v + (x - v) * beta                      beta = 1 / tau_m, rounded once to f32
//! if v >= theta        { emit +1; v <- v - theta }        theta = +1.0 (score neurons: 1 / s_att)
//! else if v <= theta_n { emit -1; v <- v - theta_n }      ternary only, theta_n = -4.0
//! ```
//! Every membrane starts at 0 for each frame. Binary neurons are ternary neurons whose negative
//! threshold is -infinity. The step runs in two passes: a branch-free update over the whole layer
//! that the compiler vectorises, then a scan of the spike flags that emits events.

use crate::events::Events;
use crate::simd::Simd;

/// Parameters of one population of LIF neurons.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Lif {
    /// Leak factor 1 / tau_m.
    pub(crate) beta: f32,
    /// Positive threshold (> 0).
    pub(crate) threshold: f32,
    /// Negative threshold (< 0); `f32::NEG_INFINITY` for binary neurons.
    pub(crate) threshold_neg: f32,
}

impl Lif {
    /// Binary neurons with time constant `tau_m` (>= 1) and threshold `threshold` (> 0).
    pub(crate) fn binary(tau_m: f64, threshold: f64) -> Lif {
        Lif {
            beta: (1.0 / tau_m) as f32,
            threshold: threshold as f32,
            threshold_neg: f32::NEG_INFINITY,
        }
    }

    /// Ternary neurons: as [`Lif::binary`] plus a negative threshold `threshold_neg` (< 0).
    pub(crate) fn ternary(tau_m: f64, threshold: f64, threshold_neg: f64) -> Lif {
        Lif {
            threshold_neg: threshold_neg as f32,
            ..Lif::binary(tau_m, threshold)
        }
    }

    simd_copies! {
        /// Advances every neuron by one step with inputs `x` and writes its output (-1, 0, +1) to
        /// `flags`, in the copy `simd` selects. `v`, `x` and `flags` must have the same length.
        pub(crate) fn update[X: Copy + Into<f32>](
            &self,
            simd: Simd,
            v: &mut [f32],
            x: &[X],
            flags: &mut [i8],
        ) = update_avx2 => update_checked
    }

    /// The length check and loop of [`Lif::update`], inlined into each of its copies.
    #[inline(always)]
    fn update_checked<X: Copy + Into<f32>>(&self, v: &mut [f32], x: &[X], flags: &mut [i8]) {
        assert!(
            v.len() == x.len() && v.len() == flags.len(),
            "LIF buffers of different lengths"
        );
        self.update_pass(v, x, flags);
    }

    /// The loop of [`Lif::update`] without its length check, inlined into the copies of the
    /// kernels that run it on buffers of one length (8 neurons per instruction with AVX2 instead
    /// of 4; the same IEEE operations, so the same results).
    #[inline(always)]
    pub(crate) fn update_pass<X: Copy + Into<f32>>(
        &self,
        v: &mut [f32],
        x: &[X],
        flags: &mut [i8],
    ) {
        for ((v, &x), f) in v.iter_mut().zip(x).zip(flags.iter_mut()) {
            *f = self.advance(v, x.into());
        }
    }

    /// [`Lif::update`] of binary neurons writing the spikes into bit `step` (< 8) of `raster`
    /// (one byte per neuron, other bits kept). `v`, `x` and `raster` must have the same length.
    pub(crate) fn update_raster(&self, v: &mut [f32], x: &[f32], raster: &mut [u8], step: usize) {
        assert!(
            v.len() == x.len() && v.len() == raster.len() && step < 8,
            "LIF raster buffers of different lengths"
        );
        for ((v, &x), r) in v.iter_mut().zip(x).zip(raster.iter_mut()) {
            *r |= u8::from(self.advance(v, x) > 0) << step;
        }
    }

    /// One step of one neuron: updates the membrane `v` with input `x` and returns its output
    /// (-1, 0, +1). Every LIF population of the engine runs exactly this arithmetic.
    #[inline(always)]
    pub(crate) fn advance(&self, v: &mut f32, x: f32) -> i8 {
        let vn = *v + (x - *v) * self.beta;
        let pos = vn >= self.threshold;
        let neg = vn <= self.threshold_neg;
        // A select of the reset, then one subtraction: branch-free, so loops vectorise.
        // `vn - 0.0 == vn` for every vn (-0.0 included), so silent neurons are unchanged.
        let reset = if pos {
            self.threshold
        } else if neg {
            self.threshold_neg
        } else {
            0.0
        };
        *v = vn - reset;
        // theta > 0 > theta_n, so at most one of the two holds.
        i8::from(pos) - i8::from(neg)
    }

    /// [`Lif::update`] followed by one event per spike, indexed `base + neuron`, appended to `out`.
    /// Returns the number of spikes.
    pub(crate) fn step<X: Copy + Into<f32>>(
        &self,
        simd: Simd,
        v: &mut [f32],
        x: &[X],
        flags: &mut [i8],
        base: u32,
        out: &mut Events,
    ) -> u64 {
        let before = out.len();
        self.update(simd, v, x, flags);
        out.push_flags(simd, flags, base);
        (out.len() - before) as u64
    }

    /// One step with zero input for every neuron of `v`, without spike checks: exactly the
    /// arithmetic of [`Lif::update`] with `x = 0`. Valid only where no neuron can reach a
    /// threshold by leaking, i.e. `theta_n < v < theta` holds for all of `v`.
    pub(crate) fn leak(&self, v: &mut [f32]) {
        for v in v.iter_mut() {
            *v += (0.0 - *v) * self.beta;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_copy_equals_the_portable_one_bit_for_bit() {
        let lif = Lif::ternary(2.0, 1.0, -4.0);
        // Currents across both thresholds, -0.0 included; 37 neurons: a vector tail too.
        let x: Vec<f32> = (0..37)
            .map(|i| (i as f32 - 18.0) * 0.6)
            .chain([-0.0])
            .collect();
        let v0: Vec<f32> = (0..x.len()).map(|i| (i % 5) as f32 * 0.3 - 0.6).collect();
        let run = |simd| {
            let (mut v, mut flags) = (v0.clone(), vec![0i8; x.len()]);
            lif.update(simd, &mut v, &x, &mut flags);
            (v.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), flags)
        };
        let portable = run(Simd::Portable);
        assert!(portable.1.contains(&1) && portable.1.contains(&-1));
        for simd in Simd::available() {
            assert_eq!(run(simd), portable, "{simd:?}");
        }
    }

    fn paper_binary() -> Lif {
        // paper §VI-C: tau_m = 2, thresholds (1.0, -4).
        Lif::binary(2.0, 1.0)
    }

    #[test]
    fn empty_layer_is_a_no_op() {
        let mut ev = Events::with_capacity(0);
        assert_eq!(
            paper_binary().step::<f32>(Simd::Portable, &mut [], &[], &mut [], 0, &mut ev),
            0
        );
    }

    #[test]
    fn binary_lif_integrates_fires_and_resets_subtractively() {
        let lif = paper_binary();
        let (mut v, mut f) = ([0.0f32], [0i8]);
        // 0 -> 0.75 -> 1.125 (spike, 0.125) -> 0.8125.
        let mut seen = Vec::new();
        for _ in 0..3 {
            lif.update(Simd::Portable, &mut v, &[1.5f32], &mut f);
            seen.push((v[0], f[0]));
        }
        assert_eq!(seen, vec![(0.75, 0), (0.125, 1), (0.8125, 0)]);
    }

    #[test]
    fn binary_lif_never_fires_negative() {
        let lif = paper_binary();
        let (mut v, mut f) = ([0.0f32], [0i8]);
        for _ in 0..10 {
            lif.update(Simd::Portable, &mut v, &[-100.0f32], &mut f);
            assert_eq!(f[0], 0);
        }
    }

    #[test]
    fn ternary_lif_emits_both_signs_at_asymmetric_thresholds() {
        let lif = Lif::ternary(2.0, 1.0, -4.0);
        let (mut v, mut f) = ([0.0f32, 0.0], [0i8; 2]);
        lif.update(Simd::Portable, &mut v, &[2.0f32, -8.0], &mut f);
        assert_eq!(f, [1, -1]);
        assert_eq!(v, [0.0, 0.0]);
        // -6 alone gives -3: above -4, no spike.
        lif.update(Simd::Portable, &mut v, &[0.0f32, -6.0], &mut f);
        assert_eq!((f, v[1]), ([0, 0], -3.0));
    }

    #[test]
    fn step_emits_events_at_base_offset() {
        let lif = paper_binary();
        let mut v = [0.0f32; 10];
        let mut f = [0i8; 10];
        let mut x = [0i8; 10];
        x[3] = 4;
        x[9] = 2;
        let mut ev = Events::with_capacity(10);
        assert_eq!(lif.step(Simd::Portable, &mut v, &x, &mut f, 50, &mut ev), 2);
        assert_eq!(ev.indices(), &[53, 59]);
    }

    #[test]
    fn leak_equals_update_with_zero_input() {
        let lif = Lif::binary(3.0, 1.0);
        let mut a = [0.9f32, -2.5, 0.3];
        let mut b = a;
        lif.leak(&mut a);
        lif.update(Simd::Portable, &mut b, &[0.0f32; 3], &mut [0; 3]);
        assert_eq!(a, b);
    }
}
