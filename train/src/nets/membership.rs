//! Triangular membership degrees computed on host, and their gradient w.r.t. the corners, for the
//! tape ([`super::tape`]) and the encoder-background pass ([`super::encoded_conv`]).

use tch::{Device, Tensor};

use super::scan::{Real, host, host_mut};

/// Pixels `[B, C, X, Y]` and corners `[C, N, 3]` as slices with their sizes (B, C, N, X*Y).
fn membership_sizes(pixels: &Tensor, corners: &Tensor) -> [usize; 4] {
    let (p, m) = (pixels.size(), corners.size());
    [p[0], p[1], m[1], p[2] * p[3]].map(|d| d as usize)
}

/// The degrees of [`super::surrogate::triangular`] with the same IEEE operations per value: `(p - a) /
/// (b - a)`, `(c - p) / (c - b)`, the smaller of the two, at least 0. Returns `[B, C*N, X, Y]`.
pub(super) fn triangular_degrees<R: Real>(pixels: &Tensor, corners: &Tensor) -> Tensor {
    let [b, c, n, xy] = membership_sizes(pixels, corners);
    let s = pixels.size();
    let mut out = Tensor::empty([s[0], s[1] * n as i64, s[2], s[3]], (R::KIND, Device::Cpu));
    let (p, m) = (host::<R>(pixels), host::<R>(corners));
    let o = host_mut::<R>(&mut out);
    let zero = R::of(0.0);
    for bi in 0..b {
        for ci in 0..c {
            let plane = &p[(bi * c + ci) * xy..][..xy];
            for ni in 0..n {
                let [lo, peak, hi] = corner(m, ci * n + ni);
                let (up, down) = (peak - lo, hi - peak);
                let out = &mut o[((bi * c + ci) * n + ni) * xy..][..xy];
                for (o, &v) in out.iter_mut().zip(plane) {
                    let (rise, fall) = ((v - lo) / up, (hi - v) / down);
                    // torch's minimum and clamp_min: `fall < rise ? fall : rise`, `d < 0 ? 0 : d`.
                    let degree = if fall < rise { fall } else { rise };
                    *o = if degree < zero { zero } else { degree };
                }
            }
        }
    }
    out
}

/// The corners (a, b, c) of membership function `k` (channel-major).
fn corner<R: Real>(m: &[R], k: usize) -> [R; 3] {
    [m[3 * k], m[3 * k + 1], m[3 * k + 2]]
}

/// The gradient w.r.t. the corners `[C, N, 3]` of the degrees' gradient `g` `[B, C*N, X, Y]`, by
/// autograd's rules for the ops of [`super::surrogate::triangular`]: `minimum` splits a tie in half,
/// `clamp_min(0)` passes the gradient where the degree before it is >= 0, a quotient `u / w` gives
/// `g / w` to `u` and `-g u / w^2` to `w`. Sums over batch and pixels are taken in f64.
pub(super) fn triangular_vjp<R: Real>(pixels: &Tensor, corners: &Tensor, g: &Tensor) -> Tensor {
    let [b, c, n, xy] = membership_sizes(pixels, corners);
    let (p, m, g) = (host::<R>(pixels), host::<R>(corners), host::<R>(g));
    let mut sums = vec![[0.0f64; 3]; c * n];
    for bi in 0..b {
        for ci in 0..c {
            let plane = &p[(bi * c + ci) * xy..][..xy];
            for ni in 0..n {
                let k = ci * n + ni;
                let [lo, peak, hi] = corner(m, k);
                let (up, down) = (peak - lo, hi - peak);
                let grads = &g[((bi * c + ci) * n + ni) * xy..][..xy];
                let sum = &mut sums[k];
                for (&v, &gv) in plane.iter().zip(grads) {
                    // The forward pass's values decide the branches; the products are in f64.
                    let (rise, fall) = ((v - lo) / up, (hi - v) / down);
                    let degree = if fall < rise { fall } else { rise };
                    if degree < R::of(0.0) || gv == R::of(0.0) {
                        continue;
                    }
                    let gv = gv.to_f64();
                    let share = if rise == fall { gv / 2.0 } else { gv };
                    if rise <= fall {
                        // rise = (v - a) / (b - a).
                        let (u, w) = ((v - lo).to_f64(), up.to_f64());
                        let (num, den) = (share / w, -share * u / (w * w));
                        sum[0] += -num - den;
                        sum[1] += den;
                    }
                    if fall <= rise {
                        // fall = (c - v) / (c - b).
                        let (u, w) = ((hi - v).to_f64(), down.to_f64());
                        let (num, den) = (share / w, -share * u / (w * w));
                        sum[2] += num + den;
                        sum[1] -= den;
                    }
                }
            }
        }
    }
    let flat: Vec<f64> = sums.into_iter().flatten().collect();
    Tensor::from_slice(&flat)
        .reshape(corners.size())
        .to_kind(R::KIND)
}
