//! The differentiable spiking primitives: Heaviside spikes with the arctangent surrogate gradient,
//! binary and ternary LIF neurons, the IF encoder neuron, and the triangular / Gaussian membership
//! functions of the fuzzy encoder. Every function works on a leading time axis `[T, ...]` and computes
//! exactly the per-step maths of the runtime engine (docs/architecture.md §3, spiking rules):
//! `v <- v + (x - v) * (1 / tau_m)` (the reciprocal, as the engine computes it), fire at `v >= +thr` (and, ternary, at `v <= thr_neg`), subtractive reset,
//! membranes start at 0 for every frame.

use std::f64::consts::PI;
use tch::Tensor;

/// Slope of the arctangent surrogate: spikingjelly's `ATan` default (alpha = 2), the surrogate the
/// paper names (paper §VI-C "arctangent surrogate gradients").
pub const ATAN_ALPHA: f64 = 2.0;

/// Neuron constants shared by every LIF of a network (paper §VI-C: tau_m 2, thresholds (1.0, -4)).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LifParams {
    /// Membrane time constant tau_m (> 0).
    pub tau_m: f64,
    /// Positive threshold; a spike of +1 is emitted at `v >= threshold`.
    pub threshold: f64,
    /// Negative threshold of ternary neurons (< 0); a spike of -1 is emitted at `v <= threshold_neg`.
    pub threshold_neg: f64,
}

/// `H(x) = [x >= 0]` in the forward pass; the gradient is that of `atan(pi/2 alpha x)/pi + 1/2`, i.e.
/// `alpha/2 / (1 + (pi/2 alpha x)^2)`. The forward value is exactly 0.0 or 1.0.
///
/// The surrogate enters as `(x - x.detach()) * g` with the derivative `g` computed off the graph:
/// the first factor is exactly zero, so the forward value is the Heaviside step's, and its gradient
/// is `g`. That costs a few multiplies and adds where building `atan` into the graph costs a
/// transcendental forward and its derivative backward (the profile's largest item). Off the graph
/// (target network, acting, evaluation: no input requires a gradient) only the step is computed.
pub fn spike(x: &Tensor) -> Tensor {
    let hard = x.ge(0.0).to_kind(x.kind());
    if !x.requires_grad() {
        return hard;
    }
    let k = PI / 2.0 * ATAN_ALPHA;
    let g = tch::no_grad(|| {
        let kx = x.detach() * k;
        ((&kx * &kx) + 1.0).reciprocal() * (ATAN_ALPHA / 2.0)
    });
    hard + (x - x.detach()) * g
}

/// Binary LIF over the time axis: `x` is `[T, ...]` input current; returns the spikes `[T, ...]` in
/// {0, 1}. `scale` multiplies the input before integration (the attention score scale s_att; 1.0
/// elsewhere).
pub fn lif(x: &Tensor, p: &LifParams, scale: f64) -> Tensor {
    let inputs = per_step(x);
    let mut v = inputs[0].zeros_like();
    let mut out = Vec::with_capacity(inputs.len());
    for xt in &inputs {
        let xt = scaled(xt, scale);
        v = &v + (xt - &v) * (1.0 / p.tau_m);
        let s = spike(&(&v - p.threshold));
        v = &v - &s * p.threshold;
        out.push(s);
    }
    Tensor::stack(&out, 0)
}

/// Ternary LIF over the time axis (one membrane): +1 at `v >= threshold` (`v -= threshold`), -1 at
/// `v <= threshold_neg` (`v -= threshold_neg`); returns spikes in {-1, 0, 1}.
pub fn ternary_lif(x: &Tensor, p: &LifParams) -> Tensor {
    let inputs = per_step(x);
    let mut v = inputs[0].zeros_like();
    let mut out = Vec::with_capacity(inputs.len());
    for xt in &inputs {
        v = &v + (xt - &v) * (1.0 / p.tau_m);
        let pos = spike(&(&v - p.threshold));
        let neg = spike(&(-&v + p.threshold_neg));
        v = &v - &pos * p.threshold + &neg * (-p.threshold_neg);
        out.push(pos - neg);
    }
    Tensor::stack(&out, 0)
}

/// Integrate-and-fire encoder neuron driven by the same current every step (no leak): `v += x`, fire
/// 1.0 at `v >= 1`, `v -= 1`. `x` has no time axis; returns `[steps, ...]`.
pub fn if_encode(x: &Tensor, steps: i64) -> Tensor {
    let mut v = x.zeros_like();
    let mut out = Vec::with_capacity(steps as usize);
    for _ in 0..steps {
        v = &v + x;
        let s = spike(&(&v - 1.0));
        v = &v - &s;
        out.push(s);
    }
    Tensor::stack(&out, 0)
}

/// Triangular membership degrees. `p` is `[B, C, X, Y]` in [0, 1]; `mf` is `[C, N, 3]` holding
/// (a, b, c) with a < b < c. Returns `[B, C*N, X, Y]`, channel `c*N + n` for MF n of channel c:
/// `max(0, min((p - a)/(b - a), (c - p)/(c - b)))` (1 at b, 0 outside (a, c)).
pub fn triangular(p: &Tensor, mf: &Tensor) -> Tensor {
    let (a, b, c) = mf_columns(mf);
    let p = p.unsqueeze(2);
    let rise = (&p - &a) / (&b - &a);
    let fall = (&c - &p) / (&c - &b);
    flatten_mf(&rise.minimum(&fall).clamp_min(0.0))
}

/// Gaussian membership degrees `exp(-(p - mean)^2 / (2 sigma^2))`; `mf` is `[C, N, 3]` holding
/// (mean, sigma, 0). Shapes as [`triangular`].
pub fn gaussian(p: &Tensor, mf: &Tensor) -> Tensor {
    let (mean, sigma, _) = mf_columns(mf);
    let p = p.unsqueeze(2);
    let d = &p - &mean;
    flatten_mf(&(-(&d * &d) / (&sigma * &sigma * 2.0)).exp())
}

/// Keeps every triangle ordered, `a + gap <= b <= c - gap`, after an optimiser step, so that it stays
/// a valid triangle (a < b < c, docs/architecture.md §3). Moves b first into `[a + gap, ...]`, then c
/// into `[b + gap, ...]`.
pub fn order_triangles(mf: &mut Tensor, gap: f64) {
    tch::no_grad(|| {
        let a = mf.select(2, 0);
        let b = mf.select(2, 1).maximum(&(&a + gap));
        let c = mf.select(2, 2).maximum(&(&b + gap));
        mf.copy_(&Tensor::stack(&[a, b, c], 2));
    });
}

/// Keeps every Gaussian width at least `floor` (sigma -> 0 would divide by zero).
pub fn floor_sigma(mf: &mut Tensor, floor: f64) {
    tch::no_grad(|| {
        let mut sigma = mf.select(2, 1);
        let _ = sigma.clamp_min_(floor);
    });
}

/// The steps of `[T, ...]` as T views. One `unbind` rather than T `select`s: the backward of a
/// `select` writes its gradient into a zero tensor of the whole `[T, ...]` input, so T of them cost T
/// full-size fills and adds where `unbind`'s backward is a single `stack`.
fn per_step(x: &Tensor) -> Vec<Tensor> {
    x.unbind(0)
}

fn scaled(x: &Tensor, scale: f64) -> Tensor {
    if scale == 1.0 {
        x.shallow_clone()
    } else {
        x * scale
    }
}

/// Splits `[C, N, 3]` into three `[1, C, N, 1, 1]` columns that broadcast against `[B, C, 1, X, Y]`.
fn mf_columns(mf: &Tensor) -> (Tensor, Tensor, Tensor) {
    let col = |i: i64| mf.select(2, i).unsqueeze(0).unsqueeze(-1).unsqueeze(-1);
    (col(0), col(1), col(2))
}

fn flatten_mf(x: &Tensor) -> Tensor {
    let s = x.size();
    x.reshape([s[0], s[1] * s[2], s[3], s[4]])
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Kind;

    const P: LifParams = LifParams {
        tau_m: 2.0,
        threshold: 1.0,
        threshold_neg: -4.0,
    };

    fn t1(v: &[f64]) -> Tensor {
        Tensor::from_slice(v).reshape([v.len() as i64, 1])
    }

    fn values(t: &Tensor) -> Vec<f64> {
        Vec::<f64>::try_from(t.flatten(0, -1)).unwrap()
    }

    #[test]
    fn spike_fires_at_exactly_zero_and_is_binary() {
        let x = Tensor::from_slice(&[-1e-7f64, 0.0, 1e-7, -3.0, 3.0]);
        assert_eq!(values(&spike(&x)), vec![0.0, 1.0, 1.0, 0.0, 1.0]);
    }

    #[test]
    fn lif_zero_input_never_fires() {
        assert_eq!(values(&lif(&t1(&[0.0; 4]), &P, 1.0)), vec![0.0; 4]);
    }

    #[test]
    fn lif_constant_input_follows_the_update_rule() {
        // x = 2: v = 1 -> spike, v = 0; repeats every step.
        assert_eq!(values(&lif(&t1(&[2.0; 3]), &P, 1.0)), vec![1.0; 3]);
        // x = 1: v = 0.5, 0.75, 0.875, ... never reaches 1.
        assert_eq!(values(&lif(&t1(&[1.0; 5]), &P, 1.0)), vec![0.0; 5]);
        // x = 1.5: v = 0.75, 1.125 -> spike (v = 0.125), 0.8125, 1.15625 -> spike.
        assert_eq!(
            values(&lif(&t1(&[1.5; 4]), &P, 1.0)),
            vec![0.0, 1.0, 0.0, 1.0]
        );
    }

    #[test]
    fn lif_scale_folds_into_the_input() {
        // Scores of 8 scaled by 0.25 act as current 2.
        assert_eq!(values(&lif(&t1(&[8.0; 2]), &P, 0.25)), vec![1.0, 1.0]);
    }

    #[test]
    fn ternary_lif_emits_both_signs_and_resets() {
        // x = -9: v = -4.5 -> -1 (v = -0.5); v = -4.75 -> -1.
        assert_eq!(values(&ternary_lif(&t1(&[-9.0; 2]), &P)), vec![-1.0, -1.0]);
        assert_eq!(values(&ternary_lif(&t1(&[2.0, -7.0]), &P)), vec![1.0, 0.0]);
    }

    #[test]
    fn if_encoder_fires_at_the_rate_of_its_input() {
        let x = Tensor::from_slice(&[0.0f64, 0.4, 1.0]);
        let s = if_encode(&x, 5);
        assert_eq!(
            values(&s.sum_dim_intlist(0, false, Kind::Double)),
            vec![0.0, 2.0, 5.0]
        );
    }

    #[test]
    fn triangular_peaks_at_b_and_vanishes_outside() {
        let mf = Tensor::from_slice(&[0.0f64, 0.5, 1.0]).reshape([1, 1, 3]);
        let p =
            Tensor::from_slice(&[-0.1f64, 0.0, 0.25, 0.5, 0.75, 1.0, 1.2]).reshape([1, 1, 1, 7]);
        let mu = values(&triangular(&p, &mf));
        assert_eq!(mu, vec![0.0, 0.0, 0.5, 1.0, 0.5, 0.0, 0.0]);
    }

    #[test]
    fn triangular_orders_channels_channel_major() {
        let tri = [-0.5f64, 0.0, 0.5, 0.0, 0.5, 1.0, 0.5, 1.0, 1.5];
        let mf = Tensor::from_slice(&[tri, tri].concat()).reshape([2, 3, 3]);
        let p = Tensor::from_slice(&[0.0f64, 1.0]).reshape([1, 2, 1, 1]);
        assert_eq!(
            values(&triangular(&p, &mf)),
            vec![1.0, 0.0, 0.0, 0.0, 0.0, 1.0]
        );
    }

    #[test]
    fn gaussian_is_one_at_the_mean() {
        let mf = Tensor::from_slice(&[0.5f64, 0.25, 0.0]).reshape([1, 1, 3]);
        let p = Tensor::from_slice(&[0.5f64, 0.75]).reshape([1, 1, 1, 2]);
        let mu = values(&gaussian(&p, &mf));
        assert_eq!(mu[0], 1.0);
        assert!((mu[1] - (-0.5f64).exp()).abs() < 1e-12);
    }

    #[test]
    fn order_triangles_restores_a_lt_b_lt_c() {
        let mut mf = Tensor::from_slice(&[0.5f64, 0.2, 0.1]).reshape([1, 1, 3]);
        order_triangles(&mut mf, 0.01);
        let v = values(&mf);
        assert!(v[0] < v[1] && v[1] < v[2], "{v:?}");
    }
}
