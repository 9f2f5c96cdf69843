//! Exact fractional frequency-response primitives.
//!
//! Everything here evaluates on the positive imaginary axis `s = jω`, `ω > 0`,
//! on the principal Riemann sheet: `(jω)^α = ω^α e^{jαπ/2}` for any real `α`.

use num_complex::Complex64;
use std::f64::consts::FRAC_PI_2;

/// `(jω)^α` on the principal branch, for `ω > 0` and any real `α`.
///
/// This is the branch that makes `s^α` analytic in the right half plane, the
/// one all four papers use (e.g. afopi eq. 21, fo-kc eq. 8).
#[inline]
pub fn jw_pow(w: f64, alpha: f64) -> Complex64 {
    Complex64::from_polar(w.powf(alpha), alpha * FRAC_PI_2)
}

/// `d/dω (jω)^α = (α/ω)(jω)^α`.
#[inline]
pub fn jw_pow_derivative(w: f64, alpha: f64) -> Complex64 {
    jw_pow(w, alpha) * (alpha / w)
}

/// A linear element with an exact frequency response and its derivative.
pub trait FrequencyResponse {
    /// `G(jω)` for `ω > 0`.
    fn response(&self, w: f64) -> Complex64;
    /// `dG(jω)/dω` (the derivative with respect to the real frequency).
    fn derivative(&self, w: f64) -> Complex64;
}

/// Phase slope `d arg G(jω) / dω = Im(G'/G)` in rad/(rad/s).
pub fn phase_slope(g: Complex64, dg: Complex64) -> f64 {
    (dg / g).im
}

/// Brings an angle to `(-π, π]`.
pub fn wrap_pi(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let mut r = a.rem_euclid(two_pi);
    if r > std::f64::consts::PI {
        r -= two_pi;
    }
    r
}

/// Returns the branch `a + 2πk` nearest to `reference`.
pub fn nearest_branch(a: f64, reference: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    a + two_pi * ((reference - a) / two_pi).round()
}

/// Log-spaced frequencies from `lo` to `hi` inclusive, `n ≥ 2` points.
pub fn logspace(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    let n = n.max(2);
    let (a, b) = (lo.ln(), hi.ln());
    (0..n)
        .map(|i| (a + (b - a) * i as f64 / (n - 1) as f64).exp())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jw_pow_matches_integer_powers() {
        let w = 2.5;
        let j = Complex64::new(0.0, 1.0);
        for k in -3..=3 {
            let exact = (j * w).powi(k);
            assert!((jw_pow(w, k as f64) - exact).norm() < 1e-12 * exact.norm());
        }
    }

    #[test]
    fn jw_pow_half_squares_to_jw() {
        let w = 0.3;
        let h = jw_pow(w, 0.5);
        assert!((h * h - Complex64::new(0.0, w)).norm() < 1e-14);
    }

    #[test]
    fn derivative_matches_finite_difference() {
        for &a in &[-1.3, -0.5, 0.7, 1.9] {
            let w = 1.7;
            let h = 1e-6;
            let fd = (jw_pow(w + h, a) - jw_pow(w - h, a)) / (2.0 * h);
            assert!((jw_pow_derivative(w, a) - fd).norm() < 1e-7);
        }
    }

    #[test]
    fn phases_wrap_into_the_principal_branch() {
        assert!((wrap_pi(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
        assert!((nearest_branch(0.1, 6.3) - (0.1 + std::f64::consts::TAU)).abs() < 1e-12);
    }
}
