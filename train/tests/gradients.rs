//! Gradient checks on tiny inputs, in f64: the arctangent surrogate of the spike function and the
//! learnable membership functions (triangular w.r.t. p, a, b, c; Gaussian w.r.t. p, mean, sigma)
//! against central finite differences.

use std::f64::consts::PI;

use spikedrive_train::nets::surrogate::{ATAN_ALPHA, LifParams, gaussian, lif, spike, triangular};
use tch::{Kind, Tensor};

const H: f64 = 1e-6;
const TOL: f64 = 1e-6;

fn values(t: &Tensor) -> Vec<f64> {
    Vec::<f64>::try_from(t.flatten(0, -1)).unwrap()
}

/// The function whose derivative the surrogate is: atan(pi/2 alpha x)/pi + 1/2.
fn surrogate(x: f64) -> f64 {
    (PI / 2.0 * ATAN_ALPHA * x).atan() / PI + 0.5
}

#[test]
fn spike_gradient_is_the_arctangent_surrogate() {
    let xs = [-2.0, -0.3, -1e-3, 0.0, 1e-3, 0.25, 1.7];
    let x = Tensor::from_slice(&xs).set_requires_grad(true);
    spike(&x).sum(Kind::Double).backward();
    for (xi, g) in xs.iter().zip(values(&x.grad())) {
        let fd = (surrogate(xi + H) - surrogate(xi - H)) / (2.0 * H);
        assert!(
            (g - fd).abs() < TOL,
            "x = {xi}: autograd {g}, finite difference {fd}"
        );
    }
}

#[test]
fn lif_gradient_flows_through_the_membrane_over_time() {
    // One neuron, two steps, input x each step; below threshold no spike: out = s_2 where
    // v_1 = x / 2, v_2 = v_1 + (x - v_1)/2 = 3x/4, so d out / dx = surrogate'(3x/4 - 1) * 3/4 (+ the
    // first step's spike, surrogate'(x/2 - 1) * 1/2, through the sum).
    let p = LifParams {
        tau_m: 2.0,
        threshold: 1.0,
        threshold_neg: -4.0,
    };
    let x0 = 0.6;
    let x = Tensor::from_slice(&[x0]).set_requires_grad(true);
    let input = Tensor::stack(&[x.shallow_clone(), x.shallow_clone()], 0);
    lif(&input, &p, 1.0).sum(Kind::Double).backward();
    let got = values(&x.grad())[0];
    let d = |u: f64| (surrogate(u + H) - surrogate(u - H)) / (2.0 * H);
    // Below threshold the reset term is zero in the forward pass, and its gradient is the spike's
    // gradient times the threshold, subtracted from v_1 before step 2.
    let s1 = d(x0 / 2.0 - 1.0) * 0.5;
    let v1_grad = 0.5 - s1; // d(v_1 - s_1)/dx
    let v2_grad = v1_grad + (1.0 - v1_grad) * 0.5;
    let want = s1 + d(0.75 * x0 - 1.0) * v2_grad;
    assert!(
        (got - want).abs() < TOL,
        "autograd {got}, chain rule with finite differences {want}"
    );
}

/// Central finite difference of `f` w.r.t. element `i` of `params`.
fn fd(params: &[f64], i: usize, f: &dyn Fn(&[f64]) -> f64) -> f64 {
    let (mut up, mut down) = (params.to_vec(), params.to_vec());
    up[i] += H;
    down[i] -= H;
    (f(&up) - f(&down)) / (2.0 * H)
}

/// Checks d/d(p, mf) of sum(w * mu) at interior points (away from the kinks) against finite
/// differences; `mf_fn` computes the degrees.
fn check_mf(mf: [f64; 3], ps: &[f64], mf_fn: fn(&Tensor, &Tensor) -> Tensor) {
    let weights: Vec<f64> = (0..ps.len()).map(|i| 1.0 + i as f64).collect();
    let w = Tensor::from_slice(&weights);
    let eval = |p: &[f64], m: &[f64]| {
        let pt = Tensor::from_slice(p).reshape([1, 1, 1, p.len() as i64]);
        let mt = Tensor::from_slice(m).reshape([1, 1, 3]);
        (mf_fn(&pt, &mt).flatten(0, -1) * &w)
            .sum(Kind::Double)
            .double_value(&[])
    };
    let p = Tensor::from_slice(ps)
        .reshape([1, 1, 1, ps.len() as i64])
        .set_requires_grad(true);
    let m = Tensor::from_slice(&mf)
        .reshape([1, 1, 3])
        .set_requires_grad(true);
    (mf_fn(&p, &m).flatten(0, -1) * &w)
        .sum(Kind::Double)
        .backward();
    let gp = values(&p.grad());
    for (i, g) in gp.iter().enumerate() {
        let want = fd(ps, i, &|q| eval(q, &mf));
        assert!(
            (g - want).abs() < TOL,
            "d/dp[{i}]: autograd {g}, finite difference {want}"
        );
    }
    let gm = values(&m.grad());
    for (i, name) in ["a|mean", "b|sigma", "c"]
        .iter()
        .enumerate()
        .take(if mf[2] == 0.0 { 2 } else { 3 })
    {
        let want = fd(&mf, i, &|q| eval(ps, q));
        assert!(
            (gm[i] - want).abs() < TOL,
            "d/d{name}: autograd {}, finite difference {want}",
            gm[i]
        );
    }
}

#[test]
fn triangular_gradients_match_finite_differences() {
    // Points on the rising edge, the falling edge, and outside (zero gradient).
    check_mf(
        [0.1, 0.45, 0.8],
        &[0.2, 0.3, 0.6, 0.7, 0.9, 0.05],
        triangular,
    );
}

#[test]
fn gaussian_gradients_match_finite_differences() {
    check_mf([0.4, 0.2, 0.0], &[0.0, 0.3, 0.5, 0.9], gaussian);
}
