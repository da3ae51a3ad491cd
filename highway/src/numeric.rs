//! Small numeric helpers with HighwayEnv's exact semantics (`highway_env/utils.py`): `not_zero`,
//! `wrap_to_pi` with floor modulo, `lmap` with its evaluation order, and numpy-style `clip`.

use std::f64::consts::PI;

/// Magnitude below which `not_zero` substitutes ±eps (`utils.not_zero`, its `eps` default).
const NOT_ZERO_EPS: f64 = 1e-2;

/// `utils.not_zero`: `x` if |x| > 0.01, else 0.01 with the sign of `x` (0 counts as positive).
pub(crate) fn not_zero(x: f64) -> f64 {
    if x.abs() > NOT_ZERO_EPS {
        x
    } else if x >= 0.0 {
        NOT_ZERO_EPS
    } else {
        -NOT_ZERO_EPS
    }
}

/// `utils.wrap_to_pi`: ((x + π) mod 2π) − π with numpy's floor modulo (remainder in [0, 2π)).
pub(crate) fn wrap_to_pi(x: f64) -> f64 {
    let two_pi = 2.0 * PI;
    let mut m = (x + PI) % two_pi;
    // numpy's float remainder takes the divisor's sign; fmod (Rust `%`) takes the dividend's.
    if m != 0.0 && m < 0.0 {
        m += two_pi;
    }
    m - PI
}

/// `utils.lmap`: maps `v` from range `x` to range `y`, evaluated as `y0 + (v - x0) * (y1 - y0) / (x1 - x0)`.
pub(crate) fn lmap(v: f64, x: [f64; 2], y: [f64; 2]) -> f64 {
    y[0] + (v - x[0]) * (y[1] - y[0]) / (x[1] - x[0])
}

/// `np.clip(x, lo, hi)` for scalars with lo <= hi: `min(max(x, lo), hi)`.
pub(crate) fn clip(x: f64, lo: f64, hi: f64) -> f64 {
    x.max(lo).min(hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn not_zero_edges() {
        assert_eq!(not_zero(0.0), 0.01);
        assert_eq!(not_zero(-0.0), 0.01);
        assert_eq!(not_zero(0.01), 0.01);
        assert_eq!(not_zero(-0.005), -0.01);
        assert_eq!(not_zero(-0.02), -0.02);
        assert_eq!(not_zero(25.0), 25.0);
    }

    #[test]
    fn wrap_to_pi_uses_floor_modulo() {
        assert_eq!(wrap_to_pi(0.0), 0.0);
        assert!((wrap_to_pi(-0.1) + 0.1).abs() < 1e-15);
        assert!((wrap_to_pi(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-12);
        assert!((wrap_to_pi(-3.0 * PI / 2.0) - PI / 2.0).abs() < 1e-12);
        // π maps to −π (the interval is [−π, π)).
        assert_eq!(wrap_to_pi(PI), -PI);
    }

    #[test]
    fn lmap_and_clip() {
        assert_eq!(lmap(25.0, [20.0, 30.0], [0.0, 1.0]), 0.5);
        assert_eq!(lmap(-1.0, [-1.0, 0.5], [0.0, 1.0]), 0.0);
        assert_eq!(clip(2.0, 0.0, 1.0), 1.0);
        assert_eq!(clip(-2.0, 0.0, 1.0), 0.0);
        assert_eq!(clip(0.25, 0.0, 1.0), 0.25);
    }
}
