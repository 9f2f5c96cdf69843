//! Real polynomials in `s`, evaluated on `jω`, and their roots.

use crate::error::{Result, TuningError};
use nalgebra::DMatrix;
use num_complex::Complex64;

/// A real polynomial `c₀ + c₁ s + … + cₙ sⁿ` (stored in ascending powers).
///
/// Plant files write coefficients in *descending* powers (`num = [0.55]`,
/// `den = [0.6, 1, 0]`); use [`Polynomial::from_descending`] for those.
#[derive(Debug, Clone, PartialEq)]
pub struct Polynomial {
    ascending: Vec<f64>,
}

impl Polynomial {
    /// From coefficients in descending powers of `s`; leading zeros are dropped.
    pub fn from_descending(coeffs: &[f64]) -> Self {
        let mut ascending: Vec<f64> = coeffs.iter().rev().copied().collect();
        while ascending.len() > 1 && ascending.last() == Some(&0.0) {
            ascending.pop();
        }
        Self { ascending }
    }

    /// From coefficients in ascending powers of `s`; trailing zeros are dropped.
    pub fn from_ascending(coeffs: Vec<f64>) -> Self {
        let mut ascending = coeffs;
        while ascending.len() > 1 && ascending.last() == Some(&0.0) {
            ascending.pop();
        }
        Self { ascending }
    }

    /// Coefficients in ascending powers.
    pub fn ascending(&self) -> &[f64] {
        &self.ascending
    }

    /// Coefficients in descending powers.
    pub fn descending(&self) -> Vec<f64> {
        self.ascending.iter().rev().copied().collect()
    }

    /// Degree (0 for a constant, including the zero polynomial).
    pub fn degree(&self) -> usize {
        self.ascending.len() - 1
    }

    /// Leading coefficient.
    pub fn leading(&self) -> f64 {
        *self.ascending.last().unwrap_or(&0.0)
    }

    /// Whether every coefficient is zero.
    pub fn is_zero(&self) -> bool {
        self.ascending.iter().all(|&c| c == 0.0)
    }

    /// Multiplicity of the root at `s = 0` (number of trailing-power zeros).
    pub fn zero_root_multiplicity(&self) -> usize {
        self.ascending.iter().take_while(|&&c| c == 0.0).count()
    }

    /// `p(s)` at a complex point (Horner).
    pub fn eval(&self, s: Complex64) -> Complex64 {
        self.ascending
            .iter()
            .rev()
            .fold(Complex64::new(0.0, 0.0), |acc, &c| acc * s + c)
    }

    /// `(p(jω), d p(jω)/dω)`, in one Horner pass.
    ///
    /// `d/dω p(jω) = j·p'(jω)`.
    pub fn eval_jw(&self, w: f64) -> (Complex64, Complex64) {
        let s = Complex64::new(0.0, w);
        let mut p = Complex64::new(0.0, 0.0);
        let mut dp = Complex64::new(0.0, 0.0);
        for &c in self.ascending.iter().rev() {
            dp = dp * s + p;
            p = p * s + c;
        }
        (p, dp * Complex64::new(0.0, 1.0))
    }

    /// All complex roots, from the companion matrix eigenvalues polished by
    /// Newton's method. Roots at the origin are returned exactly.
    pub fn roots(&self) -> Result<Vec<Complex64>> {
        if self.is_zero() {
            return Err(TuningError::Invalid {
                what: "polynomial",
                reason: "the zero polynomial has no finite root set".into(),
            });
        }
        let z = self.zero_root_multiplicity();
        let core = &self.ascending[z..];
        let n = core.len() - 1;
        let mut roots = vec![Complex64::new(0.0, 0.0); z];
        if n == 0 {
            return Ok(roots);
        }
        let lead = core[n];
        let mut companion = DMatrix::<f64>::zeros(n, n);
        for i in 0..n {
            companion[(0, i)] = -core[n - 1 - i] / lead;
            if i + 1 < n {
                companion[(i + 1, i)] = 1.0;
            }
        }
        let core_poly = Polynomial {
            ascending: core.to_vec(),
        };
        // A bounded QR iteration: the unbounded one can cycle forever on
        // badly scaled companions; then fall back to Aberth's iteration.
        let eig: Vec<Complex64> =
            match nalgebra::linalg::Schur::try_new(companion, f64::EPSILON, 20_000) {
                Some(schur) => schur.complex_eigenvalues().iter().copied().collect(),
                None => core_poly.aberth(n)?,
            };
        let deriv = core_poly.derivative();
        for r in eig.iter() {
            let mut x = *r;
            for _ in 0..8 {
                let d = deriv.eval(x);
                if d.norm() == 0.0 {
                    break;
                }
                let step = core_poly.eval(x) / d;
                if !step.re.is_finite() || !step.im.is_finite() {
                    break;
                }
                x -= step;
                if step.norm() <= 1e-15 * x.norm().max(1e-300) {
                    break;
                }
            }
            // Keep the polished value only if it did not wander off.
            let polished_better = core_poly.eval(x).norm() <= core_poly.eval(*r).norm();
            roots.push(if polished_better { x } else { *r });
        }
        if roots.iter().any(|r| !r.re.is_finite() || !r.im.is_finite()) {
            return Err(TuningError::Numerical {
                what: "polynomial roots",
                reason: "eigenvalue computation returned a non-finite root".into(),
            });
        }
        Ok(roots)
    }

    /// Aberth–Ehrlich simultaneous iteration for the `n` roots of a
    /// polynomial without roots at the origin (the fallback of [`Self::roots`]).
    fn aberth(&self, n: usize) -> Result<Vec<Complex64>> {
        let c = &self.ascending;
        // Start on a circle of the Cauchy-bound-free radius |c0/cn|^{1/n}, rotated off the axes.
        let radius = (c[0].abs() / c[n].abs()).powf(1.0 / n as f64).max(1e-300);
        let mut z: Vec<Complex64> = (0..n)
            .map(|k| {
                Complex64::from_polar(
                    radius,
                    (2.0 * std::f64::consts::PI * k as f64 + 0.7) / n as f64,
                )
            })
            .collect();
        let deriv = self.derivative();
        for _ in 0..2000 {
            let mut worst: f64 = 0.0;
            for i in 0..n {
                let p = self.eval(z[i]);
                let d = deriv.eval(z[i]);
                if p.norm() == 0.0 {
                    continue;
                }
                let ratio = p / d;
                let sum: Complex64 = (0..n)
                    .filter(|&j| j != i)
                    .map(|j| (z[i] - z[j]).inv())
                    .sum();
                let w = ratio / (1.0 - ratio * sum);
                if w.re.is_finite() && w.im.is_finite() {
                    z[i] -= w;
                    worst = worst.max(w.norm() / z[i].norm().max(1e-300));
                }
            }
            if worst < 1e-14 {
                return Ok(z);
            }
        }
        Err(TuningError::Numerical {
            what: "polynomial roots",
            reason: format!("neither QR nor Aberth's iteration converged (degree {n})"),
        })
    }

    /// The derivative polynomial `p'(s)`.
    pub fn derivative(&self) -> Self {
        if self.ascending.len() <= 1 {
            return Self {
                ascending: vec![0.0],
            };
        }
        Self::from_ascending(
            self.ascending
                .iter()
                .enumerate()
                .skip(1)
                .map(|(k, &c)| k as f64 * c)
                .collect(),
        )
    }
}

/// Coefficient convolution: the product of two polynomials given in the
/// same power order (ascending or descending, in `s` or in `z⁻¹`).
pub fn convolve(p: &[f64], q: &[f64]) -> Vec<f64> {
    if p.is_empty() || q.is_empty() {
        return Vec::new();
    }
    let mut out = vec![0.0; p.len() + q.len() - 1];
    for (i, x) in p.iter().enumerate() {
        for (j, y) in q.iter().enumerate() {
            out[i + j] += x * y;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn descending_round_trip_and_eval() {
        let p = Polynomial::from_descending(&[0.6, 1.0, 0.0]);
        assert_eq!(p.degree(), 2);
        assert_eq!(p.zero_root_multiplicity(), 1);
        let (v, dv) = p.eval_jw(2.0);
        // 0.6 (2j)^2 + 2j = -2.4 + 2j ; d/dω = j(1.2 s + 1) at s=2j = j(1 + 2.4j) = -2.4 + j
        assert!((v - Complex64::new(-2.4, 2.0)).norm() < 1e-12);
        assert!((dv - Complex64::new(-2.4, 1.0)).norm() < 1e-12);
    }

    #[test]
    fn roots_of_known_polynomial() {
        // (s + 1)(s^2 + 0.2 s + 4) s
        let p = Polynomial::from_descending(&[1.0, 1.2, 4.2, 4.0, 0.0]);
        let mut r = p.roots().expect("roots");
        r.sort_by(|a, b| a.re.total_cmp(&b.re).then(a.im.total_cmp(&b.im)));
        assert_eq!(r.len(), 4);
        assert!((r[0] - Complex64::new(-1.0, 0.0)).norm() < 1e-12);
        let im = (4.0f64 - 0.01).sqrt();
        assert!((r[1] - Complex64::new(-0.1, -im)).norm() < 1e-12);
        assert!((r[2] - Complex64::new(-0.1, im)).norm() < 1e-12);
        assert!(r[3].norm() == 0.0);
    }
}
