//! The differentiable spiking primitives: Heaviside spikes with the arctangent surrogate gradient,
//! binary and ternary LIF neurons, the IF encoder neuron, and the triangular / Gaussian membership
//! functions of the fuzzy encoder. Every function works on a leading time axis `[T, ...]` and computes
//! exactly the per-step maths of the runtime engine (docs/architecture.md §3, spiking rules):
//! `v <- v + (x - v) * (1 / tau_m)` (the reciprocal, as the engine computes it), fire at `v >= +thr`
//! (and, ternary, at `v <= thr_neg`), subtractive reset, membranes start at 0 for every frame.
//!
//! The neurons' recurrences run off the graph ([`super::scan`]); the graph holds only the linear
//! map of the surrogate derivative, `spikes + gain * d` where `d` is zero in value and carries the
//! input's gradient (with `z = x - x.detach()`: `d = z` for a spike or the IF encoder, whose
//! derivative is diagonal; `d_t = z_t + carry_{t-1} d_{t-1}` for a LIF). The forward values are
//! exactly the spikes and the gradients those of the chain rule through every op of the recurrence:
//! membrane, leak, spike surrogate and reset. Tensors on another device (CUDA) take the per-op
//! formulation ([`per_op`]), which computes the same spikes and gradients on the device.

use tch::Tensor;

pub use super::scan::ATAN_ALPHA;
use super::scan::{self, Heaviside, IntegrateFire, Leaky, Real, Scan};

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
/// `alpha/2 / (1 + (pi/2 alpha x)^2)`. The forward value is exactly 0.0 or 1.0. Off the graph
/// (no gradient required) only the step is computed.
pub fn spike(x: &Tensor) -> Tensor {
    if !on_host(x) {
        return per_op::spike(x);
    }
    let s = scan::by_kind(
        x,
        || run::<f32>(x, 1, true, Heaviside),
        || run::<f64>(x, 1, true, Heaviside),
    );
    diagonal(x, s).squeeze_dim(0)
}

/// Binary LIF over the time axis: `x` is `[T, ...]` input current; returns the spikes `[T, ...]` in
/// {0, 1}. `scale` multiplies the input before integration (the attention score scale s_att; 1.0
/// elsewhere).
pub fn lif(x: &Tensor, p: &LifParams, scale: f64) -> Tensor {
    leaky(x, p, scale, false)
}

/// Ternary LIF over the time axis (one membrane): +1 at `v >= threshold` (`v -= threshold`), -1 at
/// `v <= threshold_neg` (`v -= threshold_neg`); returns spikes in {-1, 0, 1}.
pub fn ternary_lif(x: &Tensor, p: &LifParams) -> Tensor {
    leaky(x, p, 1.0, true)
}

/// Integrate-and-fire encoder neuron driven by the same current every step (no leak): `v += x`, fire
/// 1.0 at `v >= 1`, `v -= 1`. `x` has no time axis; returns `[steps, ...]`.
pub fn if_encode(x: &Tensor, steps: i64) -> Tensor {
    if !on_host(x) {
        return per_op::if_encode(x, steps);
    }
    diagonal(x, if_scan(x, steps))
}

/// The IF encoder's scan of [`if_encode`] (host tensors): spikes and, where `x` requires a
/// gradient, the gain of its diagonal tangent.
pub(crate) fn if_scan(x: &Tensor, steps: i64) -> Scan {
    scan::by_kind(
        x,
        || run::<f32>(x, steps, true, IntegrateFire),
        || run::<f64>(x, steps, true, IntegrateFire),
    )
}

/// [`scan::scan`] with the gradient flag of `x`.
fn run<R: Real>(x: &Tensor, steps: i64, constant: bool, neuron: impl scan::Neuron<R>) -> Scan {
    scan::scan(x, steps, constant, x.requires_grad(), neuron)
}

/// Whether `x` is in host memory, where the scans run; elsewhere (CUDA) the per-op formulation keeps
/// the work on the device.
pub(crate) fn on_host(x: &Tensor) -> bool {
    x.device() == tch::Device::Cpu
}

fn leaky(x: &Tensor, p: &LifParams, scale: f64, ternary: bool) -> Tensor {
    if !on_host(x) {
        return per_op::leaky(x, p, scale, ternary);
    }
    let s = leaky_scan(x, p, scale, ternary);
    let Some((gain, carry)) = s.coefficients else {
        return s.spikes;
    };
    let z = (x - x.detach()).unbind(0);
    let carry = carry.unbind(0);
    let mut d: Vec<Tensor> = Vec::with_capacity(z.len());
    for (t, zt) in z.iter().enumerate() {
        d.push(match t {
            0 => zt.shallow_clone(),
            _ => zt.addcmul(&carry[t - 1], &d[t - 1]),
        });
    }
    s.spikes.addcmul(&gain, &Tensor::stack(&d, 0))
}

/// The scan of a (ternary) LIF population of [`lif`] / [`ternary_lif`] over host tensors `[T, ...]`:
/// spikes and, where `x` requires a gradient, the coefficients of its tangent.
pub(crate) fn leaky_scan(x: &Tensor, p: &LifParams, scale: f64, ternary: bool) -> Scan {
    fn neuron<R: Real, const TERNARY: bool>(p: &LifParams, scale: f64) -> Leaky<R, TERNARY> {
        Leaky {
            beta: R::of(1.0 / p.tau_m),
            scale: R::of(scale),
            threshold: R::of(p.threshold),
            threshold_neg: R::of(p.threshold_neg),
        }
    }
    fn typed<R: Real>(x: &Tensor, p: &LifParams, scale: f64, ternary: bool) -> Scan {
        let steps = x.size()[0];
        match ternary {
            true => run(x, steps, false, neuron::<R, true>(p, scale)),
            false => run(x, steps, false, neuron::<R, false>(p, scale)),
        }
    }
    scan::by_kind(
        x,
        || typed::<f32>(x, p, scale, ternary),
        || typed::<f64>(x, p, scale, ternary),
    )
}

/// `spikes + gain * (x - x.detach())` for a population whose tangent is diagonal in its (time-free)
/// input `x`; the spikes alone off the graph.
fn diagonal(x: &Tensor, s: Scan) -> Tensor {
    match s.coefficients {
        None => s.spikes,
        Some((gain, _)) => s.spikes.addcmul(&gain, &(x - x.detach()).unsqueeze(0)),
    }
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

/// Splits `[C, N, 3]` into three `[1, C, N, 1, 1]` columns that broadcast against `[B, C, 1, X, Y]`.
fn mf_columns(mf: &Tensor) -> (Tensor, Tensor, Tensor) {
    let col = |i: i64| mf.select(2, i).unsqueeze(0).unsqueeze(-1).unsqueeze(-1);
    (col(0), col(1), col(2))
}

fn flatten_mf(x: &Tensor) -> Tensor {
    let s = x.size();
    x.reshape([s[0], s[1] * s[2], s[3], s[4]])
}

/// The per-op autograd formulation of the neurons: each step's membrane update, spike and reset as
/// graph nodes, the surrogate as `atan` itself. It runs where the tensors are not on the CPU (the
/// scans work on host memory), and the unit tests check the scans against it.
/// The per-op formulation: every step's membrane update, spike (with the arctangent surrogate on
/// the graph) and reset as tensor ops.
pub(crate) mod per_op {
    use std::f64::consts::PI;

    use tch::Tensor;

    use super::{ATAN_ALPHA, LifParams};

    pub(super) fn spike(x: &Tensor) -> Tensor {
        let hard = x.ge(0.0).to_kind(x.kind());
        let smooth = (x * (PI / 2.0 * ATAN_ALPHA)).atan() / PI + 0.5;
        hard + (&smooth - smooth.detach())
    }

    pub(crate) fn leaky(x: &Tensor, p: &LifParams, scale: f64, ternary: bool) -> Tensor {
        let mut v = x.get(0).zeros_like();
        let mut out = vec![];
        for xt in x.unbind(0) {
            let xt = if scale == 1.0 { xt } else { xt * scale };
            v = &v + (xt - &v) * (1.0 / p.tau_m);
            let pos = spike(&(&v - p.threshold));
            if ternary {
                let neg = spike(&(-&v + p.threshold_neg));
                v = &v - &pos * p.threshold + &neg * (-p.threshold_neg);
                out.push(pos - neg);
            } else {
                v = &v - &pos * p.threshold;
                out.push(pos);
            }
        }
        Tensor::stack(&out, 0)
    }

    pub(crate) fn if_encode(x: &Tensor, steps: i64) -> Tensor {
        let mut v = x.zeros_like();
        let mut out = vec![];
        for _ in 0..steps {
            v = &v + x;
            let s = spike(&(&v - 1.0));
            v = &v - &s;
            out.push(s);
        }
        Tensor::stack(&out, 0)
    }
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

    /// Uniform values in [lo, hi) of `kind`, seeded.
    fn uniform(shape: &[i64], lo: f64, hi: f64, kind: Kind, seed: u64) -> Tensor {
        let mut rng = crate::rng::Rng::new(seed);
        let n = shape.iter().product::<i64>() as usize;
        let v: Vec<f64> = (0..n).map(|_| lo + (hi - lo) * rng.uniform()).collect();
        Tensor::from_slice(&v).reshape(shape).to_kind(kind)
    }

    #[test]
    fn scans_give_exactly_the_reference_spikes() {
        for kind in [Kind::Float, Kind::Double] {
            let x = uniform(&[5, 3000], -10.0, 10.0, kind, 1);
            for (scale, ternary) in [(1.0, false), (0.5, false), (1.0, true)] {
                let got = lif_or_ternary(&x, scale, ternary);
                let want = per_op::leaky(&x, &P, scale, ternary);
                assert!(got.equal(&want), "{kind:?} scale {scale} ternary {ternary}");
            }
            let mu = uniform(&[3000], 0.0, 1.0, kind, 2);
            assert!(
                if_encode(&mu, 5).equal(&per_op::if_encode(&mu, 5)),
                "{kind:?} IF"
            );
        }
    }

    fn lif_or_ternary(x: &Tensor, scale: f64, ternary: bool) -> Tensor {
        if ternary {
            ternary_lif(x, &P)
        } else {
            lif(x, &P, scale)
        }
    }

    /// An IF encoder (membership degrees, steps) and a LIF (input, scale, ternary) under test.
    type EncodeFn<'a> = &'a dyn Fn(&Tensor, i64) -> Tensor;
    type LeakyFn<'a> = &'a dyn Fn(&Tensor, f64, bool) -> Tensor;

    /// A tiny spiking net in f64 of every neuron kind: IF encoder -> linear -> LIF -> linear ->
    /// ternary LIF -> linear -> scaled LIF; returns a weighted sum of its spikes and the gradients
    /// w.r.t. the input and the three weights.
    fn tiny_net(encode: EncodeFn, leaky: LeakyFn) -> (f64, Vec<Tensor>) {
        let leaf = |t: Tensor| t.set_requires_grad(true);
        let p = leaf(uniform(&[4, 6], 0.0, 1.0, Kind::Double, 3));
        let w1 = leaf(uniform(&[6, 9], -0.6, 1.4, Kind::Double, 4));
        let w2 = leaf(uniform(&[9, 8], -2.0, 2.0, Kind::Double, 5));
        let w3 = leaf(uniform(&[8, 7], -1.0, 3.0, Kind::Double, 6));
        let e = encode(&p, 5);
        let h1 = leaky(&e.matmul(&w1), 1.0, false);
        let h2 = leaky(&h1.matmul(&w2), 1.0, true);
        let h3 = leaky(&h2.matmul(&w3), 0.5, false);
        let r1 = uniform(&[5, 4, 8], -1.0, 1.0, Kind::Double, 7);
        let r2 = uniform(&[5, 4, 7], -1.0, 1.0, Kind::Double, 8);
        let loss = (h2 * r1).sum(Kind::Double) + (h3 * r2).sum(Kind::Double);
        loss.backward();
        let active = |t: &Tensor| t.abs().sum(Kind::Double).double_value(&[]);
        assert!(
            active(&e) > 0.0 && active(&h1) > 0.0,
            "the tiny net is silent"
        );
        (
            loss.double_value(&[]),
            [p, w1, w2, w3].iter().map(|t| t.grad()).collect(),
        )
    }

    #[test]
    fn scans_give_the_reference_gradients_through_a_tiny_net() {
        let (loss, grads) = tiny_net(&if_encode, &lif_or_ternary);
        let (want_loss, want) = tiny_net(&per_op::if_encode, &|x, s, t| per_op::leaky(x, &P, s, t));
        assert_eq!(loss, want_loss);
        for (i, (g, w)) in grads.iter().zip(&want).enumerate() {
            let scale = w.abs().max().double_value(&[]);
            let err = (g - w).abs().max().double_value(&[]);
            assert!(scale > 1e-3, "gradient {i} vanishes ({scale})");
            assert!(
                err <= 1e-12 * scale.max(1.0),
                "gradient {i}: max error {err} of {scale}"
            );
        }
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
