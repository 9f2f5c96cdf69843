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

/// Samples over which [`recurrence_defect`] compares the two forms.
const RECURRENCE_CHECK_SAMPLES: usize = 20_000;
/// The largest departure from the sections' impulse response, relative to
/// its peak, at which the recurrence is still published.
const RECURRENCE_TOLERANCE: f64 = 1e-3;

/// Why the expanded recurrence must not be run, if it must not: its impulse
/// response in f64 departs from the sections' by more than
/// [`RECURRENCE_TOLERANCE`] of their peak within [`RECURRENCE_CHECK_SAMPLES`]
/// samples, or grows without bound. Expanding a cascade with poles
/// clustered near z = 1 into one polynomial moves its roots by far more
/// than the coefficients' rounding (the AFOPI paper's eq. 28 FO-PI at
/// 0.268 ms gets a root at |z| = 1.19 and grows to 1e295 in 4 000 samples).
pub fn recurrence_defect(rec: &Recurrence, sections: &[Section]) -> Option<String> {
    let n = RECURRENCE_CHECK_SAMPLES;
    // The sections' impulse response (direct form II transposed).
    let mut states = vec![[0.0f64; 2]; sections.len()];
    let mut peak = 0.0f64;
    let mut reference = Vec::with_capacity(n);
    for k in 0..n {
        let mut x = if k == 0 { 1.0 } else { 0.0 };
        for (s, st) in sections.iter().zip(states.iter_mut()) {
            let y = s.b[0] * x + st[0];
            st[0] = s.b[1] * x - s.a[0] * y + st[1];
            st[1] = s.b[2] * x - s.a[1] * y;
            x = y;
        }
        peak = peak.max(x.abs());
        reference.push(x);
    }
    // The recurrence's, c(k) = Σ aᵢ ε(k−i) − Σ bᵢ c(k−i), on the same impulse.
    let mut out = vec![0.0f64; n];
    let peak = peak.max(f64::MIN_POSITIVE);
    let (mut worst, mut at) = (0.0f64, 0);
    for k in 0..n {
        let mut c = rec.a.get(k).copied().unwrap_or(0.0);
        for (i, b) in rec.b.iter().enumerate() {
            if let Some(j) = k.checked_sub(i + 1) {
                c -= b * out[j];
            }
        }
        out[k] = c;
        let dev = (c - reference[k]).abs();
        if !dev.is_finite() || dev > 1e6 * peak {
            return Some(format!(
                "expanded into one polynomial of degree {} the recurrence is unstable in f64: its impulse response reaches {:.3e} by sample {k} where the sections' stays below {peak:.3e}; run the sections",
                rec.b.len(),
                c
            ));
        }
        if dev > worst {
            (worst, at) = (dev, k);
        }
    }
    (worst > RECURRENCE_TOLERANCE * peak).then(|| {
        format!(
            "expanded into one polynomial of degree {} the recurrence departs from the sections by {:.2} % of their peak response (sample {at} of {n}): its coefficients do not carry the poles near z = 1 in f64; run the sections",
            rec.b.len(),
            100.0 * worst / peak
        )
    })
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
