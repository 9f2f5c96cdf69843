//! Plant models: FOPDT, SOPDT and rational transfer functions with dead time.
//!
//! The serialised form ([`PlantSpec`]) is the plant-file format of
//! `configs/plants/*.toml`; a [`Plant`] is a validated model ready to evaluate.

use crate::error::{Result, TuningError, finite, non_negative, positive};
use crate::frequency::FrequencyResponse;
use crate::poly::Polynomial;
use num_complex::Complex64;
use serde::{Deserialize, Serialize};

/// Plant description as written in a plant file (`kind = "fopdt" | "sopdt" | "tf"`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum PlantSpec {
    /// `k e^{-delay·s} / (tau·s + 1)`.
    Fopdt {
        /// Static gain.
        k: f64,
        /// Time constant (s).
        tau: f64,
        /// Dead time (s).
        #[serde(default)]
        delay: f64,
    },
    /// Second order plus dead time, either `k/((tau1 s+1)(tau2 s+1))` or
    /// `k wn²/(s² + 2 zeta wn s + wn²)` (afopi eq. 5), times `e^{-delay·s}`.
    Sopdt {
        /// Static gain.
        k: f64,
        /// First time constant (s), with `tau2`.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        tau1: Option<f64>,
        /// Second time constant (s), with `tau1`.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        tau2: Option<f64>,
        /// Natural frequency (rad/s), with `zeta`.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        wn: Option<f64>,
        /// Damping ratio, with `wn`.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        zeta: Option<f64>,
        /// Dead time (s).
        #[serde(default)]
        delay: f64,
    },
    /// `num(s)/den(s) · e^{-delay·s}`, coefficients in descending powers of `s`.
    Tf {
        /// Numerator coefficients, highest power first.
        num: Vec<f64>,
        /// Denominator coefficients, highest power first (trailing zeros are integrators).
        den: Vec<f64>,
        /// Dead time (s).
        #[serde(default)]
        delay: f64,
    },
}

/// A validated linear plant `N(s)/D(s)·e^{-τs}`.
///
/// Its phase is tracked continuously (from the roots of `N` and `D` plus the
/// exact `-ωτ`), so margins and stability checks never depend on unwrapping.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "PlantSpec", into = "PlantSpec")]
pub struct Plant {
    spec: PlantSpec,
    num: Polynomial,
    den: Polynomial,
    delay: f64,
    zeros: Vec<Complex64>,
    poles: Vec<Complex64>,
    /// `arg(lead(N)/lead(D))`: 0 or π.
    lead_phase: f64,
}

impl TryFrom<PlantSpec> for Plant {
    type Error = TuningError;
    fn try_from(spec: PlantSpec) -> Result<Self> {
        Plant::new(spec)
    }
}

impl From<Plant> for PlantSpec {
    fn from(p: Plant) -> Self {
        p.spec
    }
}

impl Plant {
    /// Validates a plant description.
    pub fn new(spec: PlantSpec) -> Result<Self> {
        let (num, den, delay) = match &spec {
            PlantSpec::Fopdt { k, tau, delay } => {
                nonzero_gain(*k)?;
                positive("tau", *tau)?;
                (
                    Polynomial::from_descending(&[*k]),
                    Polynomial::from_descending(&[*tau, 1.0]),
                    *delay,
                )
            }
            PlantSpec::Sopdt {
                k,
                tau1,
                tau2,
                wn,
                zeta,
                delay,
            } => {
                nonzero_gain(*k)?;
                let den = match (tau1, tau2, wn, zeta) {
                    (Some(t1), Some(t2), None, None) => {
                        positive("tau1", *t1)?;
                        positive("tau2", *t2)?;
                        Polynomial::from_descending(&[t1 * t2, t1 + t2, 1.0])
                    }
                    (None, None, Some(wn), Some(z)) => {
                        positive("wn", *wn)?;
                        non_negative("zeta", *z)?;
                        // Scaled so that den(0) = 1, like the tau form.
                        Polynomial::from_descending(&[1.0 / (wn * wn), 2.0 * z / wn, 1.0])
                    }
                    _ => {
                        return Err(TuningError::Invalid {
                            what: "sopdt plant",
                            reason: "give either `tau1` and `tau2`, or `wn` and `zeta` (not both, not one)"
                                .into(),
                        });
                    }
                };
                (Polynomial::from_descending(&[*k]), den, *delay)
            }
            PlantSpec::Tf { num, den, delay } => {
                for &c in num {
                    finite("num", c)?;
                }
                for &c in den {
                    finite("den", c)?;
                }
                let n = Polynomial::from_descending(num);
                let d = Polynomial::from_descending(den);
                if num.is_empty() || n.is_zero() {
                    return Err(TuningError::Invalid {
                        what: "tf plant",
                        reason: "`num` must have a non-zero coefficient".into(),
                    });
                }
                if den.is_empty() || d.is_zero() {
                    return Err(TuningError::Invalid {
                        what: "tf plant",
                        reason: "`den` must have a non-zero coefficient".into(),
                    });
                }
                if n.degree() > d.degree() {
                    return Err(TuningError::Invalid {
                        what: "tf plant",
                        reason: format!(
                            "improper: `num` has degree {} above `den` degree {}",
                            n.degree(),
                            d.degree()
                        ),
                    });
                }
                (n, d, *delay)
            }
        };
        non_negative("delay", delay)?;
        let zeros = num.roots()?;
        let poles = den.roots()?;
        let lead_phase = if num.leading() / den.leading() < 0.0 {
            std::f64::consts::PI
        } else {
            0.0
        };
        Ok(Self {
            spec,
            num,
            den,
            delay,
            zeros,
            poles,
            lead_phase,
        })
    }

    /// `k e^{-delay s}/(tau s + 1)`.
    pub fn fopdt(k: f64, tau: f64, delay: f64) -> Result<Self> {
        Self::new(PlantSpec::Fopdt { k, tau, delay })
    }

    /// `k e^{-delay s}/((tau1 s+1)(tau2 s+1))`.
    pub fn sopdt_tau(k: f64, tau1: f64, tau2: f64, delay: f64) -> Result<Self> {
        Self::new(PlantSpec::Sopdt {
            k,
            tau1: Some(tau1),
            tau2: Some(tau2),
            wn: None,
            zeta: None,
            delay,
        })
    }

    /// `k wn² e^{-delay s}/(s² + 2 zeta wn s + wn²)`.
    pub fn sopdt_wn(k: f64, wn: f64, zeta: f64, delay: f64) -> Result<Self> {
        Self::new(PlantSpec::Sopdt {
            k,
            tau1: None,
            tau2: None,
            wn: Some(wn),
            zeta: Some(zeta),
            delay,
        })
    }

    /// `num(s)/den(s) e^{-delay s}`, descending coefficients.
    pub fn tf(num: &[f64], den: &[f64], delay: f64) -> Result<Self> {
        Self::new(PlantSpec::Tf {
            num: num.to_vec(),
            den: den.to_vec(),
            delay,
        })
    }

    /// The description this plant was built from.
    pub fn spec(&self) -> &PlantSpec {
        &self.spec
    }
    /// Numerator `N(s)`.
    pub fn numerator(&self) -> &Polynomial {
        &self.num
    }
    /// Denominator `D(s)`.
    pub fn denominator(&self) -> &Polynomial {
        &self.den
    }
    /// Dead time τ (s).
    pub fn delay(&self) -> f64 {
        self.delay
    }
    /// Zeros (roots of `N`).
    pub fn zeros(&self) -> &[Complex64] {
        &self.zeros
    }
    /// Poles (roots of `D`).
    pub fn poles(&self) -> &[Complex64] {
        &self.poles
    }
    /// Number of poles at the origin (integrators).
    pub fn integrators(&self) -> usize {
        self.den.zero_root_multiplicity()
    }
    /// Relative degree `deg D − deg N`.
    pub fn relative_degree(&self) -> usize {
        self.den.degree() - self.num.degree()
    }
    /// The sign of the plant's gain: of the ratio of the lowest-order
    /// non-zero coefficients of numerator and denominator (so an integrator
    /// or a zero at the origin has the sign of its gain too); `1.0` or `-1.0`.
    pub fn gain_sign(&self) -> f64 {
        let lowest = |c: &[f64]| c.iter().copied().find(|v| *v != 0.0).unwrap_or(1.0);
        let r = lowest(self.num.ascending()) / lowest(self.den.ascending());
        if r < 0.0 { -1.0 } else { 1.0 }
    }
    /// Static gain `N(0)/D(0)`; infinite with integrators.
    pub fn dc_gain(&self) -> f64 {
        let n0 = self.num.ascending()[0];
        let d0 = self.den.ascending()[0];
        n0 / d0
    }

    /// The delay-free rational part `N(jω)/D(jω)`.
    pub fn rational_response(&self, w: f64) -> Complex64 {
        let (n, _) = self.num.eval_jw(w);
        let (d, _) = self.den.eval_jw(w);
        n / d
    }

    /// Continuous phase (rad) of `P(jω)` for `ω > 0`, including `-ωτ`.
    ///
    /// Each factor `(jω − r)` contributes a branch of `arg` that is continuous
    /// in ω (roots in the right half plane use the `(0, 2π)` branch), so the
    /// sum never jumps by 2π, whatever the resonances or the dead time.
    pub fn phase(&self, w: f64) -> f64 {
        self.rational_phase(w) - w * self.delay
    }

    /// Continuous phase of the delay-free rational part: the exact
    /// `arg(N/D)(jω)` on the branch that the root factors select.
    pub fn rational_phase(&self, w: f64) -> f64 {
        crate::frequency::nearest_branch(self.rational_response(w).arg(), self.root_phase(w))
    }

    /// Sum of the root-factor arguments (continuous; accurate to the roots).
    fn root_phase(&self, w: f64) -> f64 {
        let factor = |r: &Complex64| {
            let re = -r.re;
            let im = w - r.im;
            let a = im.atan2(re);
            if re < 0.0 && a < 0.0 {
                a + std::f64::consts::TAU
            } else {
                a
            }
        };
        self.lead_phase + self.zeros.iter().map(factor).sum::<f64>()
            - self.poles.iter().map(factor).sum::<f64>()
    }
}

fn nonzero_gain(k: f64) -> Result<f64> {
    finite("k", k)?;
    if k == 0.0 {
        return Err(TuningError::OutOfRange {
            name: "k",
            value: k,
            expected: "non-zero",
        });
    }
    Ok(k)
}

impl FrequencyResponse for Plant {
    fn response(&self, w: f64) -> Complex64 {
        self.rational_response(w) * Complex64::from_polar(1.0, -w * self.delay)
    }

    fn derivative(&self, w: f64) -> Complex64 {
        let (n, dn) = self.num.eval_jw(w);
        let (d, dd) = self.den.eval_jw(w);
        let e = Complex64::from_polar(1.0, -w * self.delay);
        let r = n / d;
        ((dn * d - n * dd) / (d * d) - Complex64::new(0.0, self.delay) * r) * e
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frequency::wrap_pi;

    #[test]
    fn the_sopdt_forms_give_one_response() {
        let a = Plant::sopdt_wn(
            4.27,
            1.0 / 0.1817f64.sqrt(),
            0.1449 / (2.0 * 0.1817f64.sqrt()),
            0.8,
        )
        .expect("plant");
        let b = Plant::tf(&[4.27], &[0.1817, 0.1449, 1.0], 0.8).expect("plant");
        for &w in &[0.01, 0.4, 2.3, 10.0] {
            assert!((a.response(w) - b.response(w)).norm() < 1e-12);
        }
    }

    #[test]
    fn derivative_matches_finite_difference() {
        let p = Plant::tf(&[0.55], &[0.6, 1.0, 0.0], 0.05).expect("plant");
        for &w in &[0.3, 2.3, 9.0] {
            let h = 1e-6 * w;
            let fd = (p.response(w + h) - p.response(w - h)) / (2.0 * h);
            assert!((p.derivative(w) - fd).norm() < 1e-6 * p.derivative(w).norm());
        }
    }

    #[test]
    fn continuous_phase_is_consistent_with_response() {
        // Lightly damped, RHP zero, integrator, delay: the hard cases.
        let p = Plant::tf(&[-1.0, 2.0], &[1.0, 0.02, 1.0, 0.0], 0.3).expect("plant");
        let mut prev = p.phase(1e-3);
        let mut w = 1e-3;
        while w < 1e3 {
            let ph = p.phase(w);
            assert!((wrap_pi(ph - p.response(w).arg())).abs() < 1e-9, "w={w}");
            // continuity: no 2π jumps between close points (delay step tiny here)
            assert!((ph - prev).abs() < 1.0, "jump at w={w}");
            prev = ph;
            w *= 1.0005;
        }
    }

    #[test]
    fn rejects_bad_specs_with_names() {
        let e = Plant::fopdt(1.0, -2.0, 0.0).expect_err("must be rejected");
        assert!(e.to_string().contains("`tau`"), "{e}");
        let e = Plant::fopdt(f64::NAN, 2.0, 0.0).expect_err("must be rejected");
        assert!(e.to_string().contains("`k`"), "{e}");
        let e = Plant::tf(&[1.0, 0.0, 0.0], &[1.0, 1.0], 0.0).expect_err("must be rejected");
        assert!(e.to_string().contains("improper"), "{e}");
        let e = Plant::new(PlantSpec::Sopdt {
            k: 1.0,
            tau1: Some(1.0),
            tau2: None,
            wn: Some(1.0),
            zeta: None,
            delay: 0.0,
        })
        .expect_err("must be rejected");
        assert!(e.to_string().contains("either"), "{e}");
    }
}
