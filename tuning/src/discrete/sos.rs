//! Second-order sections and the direct-form recurrence (afopi eq. 26-28).

use crate::poly::convolve;
use num_complex::Complex64;
use serde::{Deserialize, Serialize};

/// One section `(b0 + b1 z⁻¹ + b2 z⁻²)/(1 + a1 z⁻¹ + a2 z⁻²)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Section {
    /// Numerator `[b0, b1, b2]`.
    pub b: [f64; 3],
    /// Denominator `[a1, a2]` (a0 = 1).
    pub a: [f64; 2],
}

impl Section {
    /// `[b0, b1, b2, a1, a2]`, the JSON row.
    pub fn row(&self) -> [f64; 5] {
        [self.b[0], self.b[1], self.b[2], self.a[0], self.a[1]]
    }

    /// `H(e^{jθ})` with `θ = ω·Ts`.
    pub fn response(&self, theta: f64) -> Complex64 {
        let z1 = Complex64::from_polar(1.0, -theta);
        let z2 = z1 * z1;
        (z1 * self.b[1] + z2 * self.b[2] + self.b[0]) / (z1 * self.a[0] + z2 * self.a[1] + 1.0)
    }

    /// `H(1)` (DC gain); infinite for a pole at z = 1.
    pub fn dc_gain(&self) -> f64 {
        (self.b[0] + self.b[1] + self.b[2]) / (1.0 + self.a[0] + self.a[1])
    }
}

/// Direct-form recurrence coefficients of eq. 28:
/// `c(k) = Σ aᵢ ε(k−i) − Σ bᵢ c(k−i)`, `a = [a0..aN]`, `b = [b1..bN]`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Recurrence {
    /// Numerator (error) coefficients a0..aN.
    pub a: Vec<f64>,
    /// Denominator (past output) coefficients b1..bN.
    pub b: Vec<f64>,
}

/// Expands a cascade into the eq. 28 recurrence (ill-conditioned for poles
/// near z = 1: run the sections, publish this for users who want it).
pub fn recurrence(sections: &[Section]) -> Recurrence {
    let mut num = vec![1.0];
    let mut den = vec![1.0];
    for s in sections {
        num = convolve(&num, &s.b);
        den = convolve(&den, &[1.0, s.a[0], s.a[1]]);
    }
    while num.len() > 1 && num.last() == Some(&0.0) && den.last() == Some(&0.0) {
        num.pop();
        den.pop();
    }
    Recurrence {
        a: num,
        b: den[1..].to_vec(),
    }
}
