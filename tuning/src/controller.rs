//! Controllers: FO-PI, FO-PID, Monje's PI^λD^μ (relay paper eq. 1) and integer PID.
//!
//! The serialised form is the JSON/TOML controller object of `fractune design`
//! (`{"kind": "fo-pi", "kp", "ki", "lambda"}`, …).

use crate::error::{Result, TuningError, finite, in_closed_open, in_open, non_negative, positive};
use crate::frequency::{FrequencyResponse, jw_pow, jw_pow_derivative};
use num_complex::Complex64;
use serde::{Deserialize, Serialize};
use std::f64::consts::FRAC_PI_2;

/// A validated controller transfer function `C(s)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "ControllerSpec", into = "ControllerSpec")]
pub enum Controller {
    /// `kp (1 + ki s^-λ)` (fo-kc eq. 1, afopi eq. 18).
    FoPi {
        /// Proportional gain.
        kp: f64,
        /// Integral gain (multiplies `s^-λ` inside the bracket).
        ki: f64,
        /// Integration order λ ∈ (0, 2).
        lambda: f64,
    },
    /// `kp (1 + ki s^-λ + kd s^μ)`.
    FoPid {
        /// Proportional gain.
        kp: f64,
        /// Integral gain.
        ki: f64,
        /// Integration order λ ∈ (0, 2).
        lambda: f64,
        /// Derivative gain.
        kd: f64,
        /// Differentiation order μ ∈ [0, 2).
        mu: f64,
    },
    /// `k' ((λ1 s + 1)/s)^λ ((λ2 s + 1)/(x λ2 s + 1))^μ` (relay paper eq. 1, `k' = kc x^μ`).
    PiLambdaDMu {
        /// Overall gain `k' = kc·x^μ`.
        k_prime: f64,
        /// Pole/zero ratio of the lead part, `x ∈ (0, 1]`.
        x: f64,
        /// PI^λ zero time constant λ1 (s).
        lambda1: f64,
        /// PI order λ ∈ (0, 2).
        lambda: f64,
        /// Lead zero time constant λ2 (s).
        lambda2: f64,
        /// Lead order μ ∈ [0, 2).
        mu: f64,
    },
    /// Parallel PID with derivative filter: `kp + ki/s + kd s/(tf s + 1)`.
    Pid {
        /// Proportional gain.
        kp: f64,
        /// Integral gain (1/s).
        ki: f64,
        /// Derivative gain (s).
        kd: f64,
        /// Derivative filter time constant (s); 0 means an unfiltered derivative.
        tf: f64,
    },
}

/// The standard form `kp (1 + 1/(Ti s))^λ (1 + Td s/(1 + Td s/N))^μ` (relay paper eq. 12),
/// equivalent to [`Controller::PiLambdaDMu`] through eq. 13.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StandardForm {
    /// `kp = k'·λ1^λ` (eq. 13 expanded; the paper prints `k'/λ1^λ`, see errata).
    pub kp: f64,
    /// `Ti = λ1`.
    pub ti: f64,
    /// `Td = λ2 (1 − x)`.
    pub td: f64,
    /// `N = (1 − x)/x`.
    pub n: f64,
}

/// Serialised controller (the `controller` JSON object; also the controller TOML file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
#[allow(missing_docs)]
pub enum ControllerSpec {
    FoPi {
        kp: f64,
        ki: f64,
        lambda: f64,
    },
    FoPid {
        kp: f64,
        ki: f64,
        lambda: f64,
        kd: f64,
        mu: f64,
    },
    PiLambdaDMu {
        k_prime: f64,
        x: f64,
        lambda1: f64,
        lambda: f64,
        lambda2: f64,
        mu: f64,
        /// Derived; when present on input it must agree with the other keys.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        standard: Option<StandardForm>,
    },
    Pid {
        kp: f64,
        ki: f64,
        kd: f64,
        #[serde(default)]
        tf: f64,
    },
}

impl TryFrom<ControllerSpec> for Controller {
    type Error = TuningError;
    fn try_from(spec: ControllerSpec) -> Result<Self> {
        let c = match spec {
            ControllerSpec::FoPi { kp, ki, lambda } => Controller::FoPi { kp, ki, lambda },
            ControllerSpec::FoPid {
                kp,
                ki,
                lambda,
                kd,
                mu,
            } => Controller::FoPid {
                kp,
                ki,
                lambda,
                kd,
                mu,
            },
            ControllerSpec::PiLambdaDMu {
                k_prime,
                x,
                lambda1,
                lambda,
                lambda2,
                mu,
                standard,
            } => {
                let c = Controller::PiLambdaDMu {
                    k_prime,
                    x,
                    lambda1,
                    lambda,
                    lambda2,
                    mu,
                };
                c.validate()?;
                if let (Some(given), Some(derived)) = (standard, c.standard_form()) {
                    check_standard(&given, &derived)?;
                }
                c
            }
            ControllerSpec::Pid { kp, ki, kd, tf } => Controller::Pid { kp, ki, kd, tf },
        };
        c.validate()?;
        Ok(c)
    }
}

fn check_standard(given: &StandardForm, derived: &StandardForm) -> Result<()> {
    let pairs = [
        ("standard.kp", given.kp, derived.kp),
        ("standard.ti", given.ti, derived.ti),
        ("standard.td", given.td, derived.td),
        ("standard.n", given.n, derived.n),
    ];
    for (name, g, d) in pairs {
        let agrees = (g - d).abs() <= 1e-6 * d.abs().max(1e-12);
        if !agrees {
            return Err(TuningError::Invalid {
                what: "pi-lambda-d-mu controller",
                reason: format!(
                    "`{name}` = {g} disagrees with the value {d} implied by k_prime, x, lambda1, lambda, lambda2, mu (drop `standard` or fix it)"
                ),
            });
        }
    }
    Ok(())
}

impl From<Controller> for ControllerSpec {
    fn from(c: Controller) -> Self {
        let standard = c.standard_form();
        match c {
            Controller::FoPi { kp, ki, lambda } => ControllerSpec::FoPi { kp, ki, lambda },
            Controller::FoPid {
                kp,
                ki,
                lambda,
                kd,
                mu,
            } => ControllerSpec::FoPid {
                kp,
                ki,
                lambda,
                kd,
                mu,
            },
            Controller::PiLambdaDMu {
                k_prime,
                x,
                lambda1,
                lambda,
                lambda2,
                mu,
            } => ControllerSpec::PiLambdaDMu {
                k_prime,
                x,
                lambda1,
                lambda,
                lambda2,
                mu,
                standard,
            },
            Controller::Pid { kp, ki, kd, tf } => ControllerSpec::Pid { kp, ki, kd, tf },
        }
    }
}

fn nonzero(name: &'static str, v: f64) -> Result<f64> {
    finite(name, v)?;
    if v == 0.0 {
        Err(TuningError::OutOfRange {
            name,
            value: v,
            expected: "non-zero",
        })
    } else {
        Ok(v)
    }
}

/// `C(s) = Cn(s)/Cd(s)` split into factors analytic in the open right half
/// plane, with their growth orders as `|s| → ∞`. Used by the stability checks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FactorPair {
    /// `Cn(jω)`.
    pub num: Complex64,
    /// `Cd(jω)`.
    pub den: Complex64,
}

impl Controller {
    /// Checks every parameter's range, naming the first offending key.
    pub fn validate(&self) -> Result<()> {
        match *self {
            Controller::FoPi { kp, ki, lambda } => {
                nonzero("kp", kp)?;
                non_negative("ki", ki)?;
                in_open("lambda", lambda, 0.0, 2.0, "0 < lambda < 2")?;
            }
            Controller::FoPid {
                kp,
                ki,
                lambda,
                kd,
                mu,
            } => {
                nonzero("kp", kp)?;
                non_negative("ki", ki)?;
                in_open("lambda", lambda, 0.0, 2.0, "0 < lambda < 2")?;
                non_negative("kd", kd)?;
                in_closed_open("mu", mu, 0.0, 2.0, "0 <= mu < 2")?;
            }
            Controller::PiLambdaDMu {
                k_prime,
                x,
                lambda1,
                lambda,
                lambda2,
                mu,
            } => {
                nonzero("k_prime", k_prime)?;
                in_open("x", x, 0.0, 1.0 + 1e-12, "0 < x <= 1")?;
                positive("lambda1", lambda1)?;
                in_open("lambda", lambda, 0.0, 2.0, "0 < lambda < 2")?;
                positive("lambda2", lambda2)?;
                in_closed_open("mu", mu, 0.0, 2.0, "0 <= mu < 2")?;
            }
            Controller::Pid { kp, ki, kd, tf } => {
                finite("kp", kp)?;
                finite("ki", ki)?;
                finite("kd", kd)?;
                non_negative("tf", tf)?;
                if kp == 0.0 && ki == 0.0 && kd == 0.0 {
                    return Err(TuningError::Invalid {
                        what: "pid controller",
                        reason: "kp, ki and kd are all zero".into(),
                    });
                }
            }
        }
        Ok(())
    }

    /// Whether `C` has integral action: `|C(jω)| → ∞` as `ω → 0` (an
    /// integral term of any order λ > 0 with a non-zero gain), so that the
    /// loop rejects a constant load (gravity, friction) with no standing error.
    pub fn integrates(&self) -> bool {
        match *self {
            Controller::FoPi { ki, .. } | Controller::FoPid { ki, .. } => ki != 0.0,
            Controller::PiLambdaDMu { .. } => true,
            Controller::Pid { ki, .. } => ki != 0.0,
        }
    }

    /// `k·C(s)`: the same controller with its overall gain scaled by `k`
    /// (`kp`, `k'`, or every gain of the PID), its orders and time
    /// constants unchanged (a plant scaled by `1/k` gives the same loop).
    pub fn scaled(&self, k: f64) -> Controller {
        let mut c = self.clone();
        match &mut c {
            Controller::FoPi { kp, .. } | Controller::FoPid { kp, .. } => *kp *= k,
            Controller::PiLambdaDMu { k_prime, .. } => *k_prime *= k,
            Controller::Pid { kp, ki, kd, .. } => {
                *kp *= k;
                *ki *= k;
                *kd *= k;
            }
        }
        c
    }

    /// The JSON `kind` string.
    pub fn kind(&self) -> &'static str {
        match self {
            Controller::FoPi { .. } => "fo-pi",
            Controller::FoPid { .. } => "fo-pid",
            Controller::PiLambdaDMu { .. } => "pi-lambda-d-mu",
            Controller::Pid { .. } => "pid",
        }
    }

    /// Standard-form parameters (relay paper eq. 12-13), for `PiLambdaDMu` only.
    pub fn standard_form(&self) -> Option<StandardForm> {
        match *self {
            Controller::PiLambdaDMu {
                k_prime,
                x,
                lambda1,
                lambda,
                lambda2,
                ..
            } => Some(StandardForm {
                kp: k_prime * lambda1.powf(lambda),
                ti: lambda1,
                td: lambda2 * (1.0 - x),
                n: (1.0 - x) / x,
            }),
            _ => None,
        }
    }

    /// Factors `Cn(jω)`, `Cd(jω)` with `C = Cn/Cd`, both analytic in `Re s > 0`.
    pub fn factors(&self, w: f64) -> FactorPair {
        let one = Complex64::new(1.0, 0.0);
        let s = Complex64::new(0.0, w);
        match *self {
            // Without integral action (ki = 0) the common factor s^λ would
            // put a spurious closed-loop root at the origin: a pure gain.
            Controller::FoPi { kp, ki: 0.0, .. } => FactorPair {
                num: one * kp,
                den: one,
            },
            Controller::FoPi { kp, ki, lambda } => {
                let sl = jw_pow(w, lambda);
                FactorPair {
                    num: (sl + ki) * kp,
                    den: sl,
                }
            }
            Controller::FoPid {
                kp,
                ki,
                lambda,
                kd,
                mu,
            } => {
                let sl = jw_pow(w, lambda);
                FactorPair {
                    num: (sl + ki + jw_pow(w, lambda + mu) * kd) * kp,
                    den: sl,
                }
            }
            Controller::PiLambdaDMu {
                k_prime,
                x,
                lambda1,
                lambda,
                lambda2,
                mu,
            } => FactorPair {
                num: (s * lambda1 + one).powf(lambda) * (s * lambda2 + one).powf(mu) * k_prime,
                den: jw_pow(w, lambda) * (s * (x * lambda2) + one).powf(mu),
            },
            // Without integral action the factor s would put a spurious
            // closed-loop root at the origin: leave it out.
            Controller::Pid { kp, ki, kd, tf } => {
                if ki == 0.0 {
                    FactorPair {
                        num: s * (kd + kp * tf) + kp,
                        den: s * tf + one,
                    }
                } else {
                    FactorPair {
                        num: s * s * (kd + kp * tf) + s * (kp + ki * tf) + ki,
                        den: s * (s * tf + one),
                    }
                }
            }
        }
    }

    /// Growth orders `(order of Cn, order of Cd)` as `|s| → ∞`.
    pub fn factor_orders(&self) -> (f64, f64) {
        match *self {
            Controller::FoPi { ki: 0.0, .. } => (0.0, 0.0),
            Controller::FoPi { lambda, .. } => (lambda, lambda),
            Controller::FoPid { lambda, kd, mu, .. } => {
                (if kd > 0.0 { lambda + mu } else { lambda }, lambda)
            }
            Controller::PiLambdaDMu { lambda, mu, .. } => (lambda + mu, lambda + mu),
            Controller::Pid { kp, ki, kd, tf } => {
                let integral = if ki == 0.0 { 0.0 } else { 1.0 };
                let num = if kd + kp * tf != 0.0 {
                    1.0 + integral
                } else if kp + ki * tf != 0.0 {
                    integral
                } else {
                    0.0
                };
                (num, integral + if tf > 0.0 { 1.0 } else { 0.0 })
            }
        }
    }
}

impl FrequencyResponse for Controller {
    fn response(&self, w: f64) -> Complex64 {
        match *self {
            Controller::FoPi { kp, ki, lambda } => (jw_pow(w, -lambda) * ki + 1.0) * kp,
            Controller::FoPid {
                kp,
                ki,
                lambda,
                kd,
                mu,
            } => (jw_pow(w, -lambda) * ki + jw_pow(w, mu) * kd + 1.0) * kp,
            Controller::PiLambdaDMu {
                k_prime,
                x,
                lambda1,
                lambda,
                lambda2,
                mu,
            } => {
                let (ln_b1, ln_b2) = pild_logs(w, x, lambda1, lambda2);
                (ln_b1 * lambda + ln_b2 * mu).exp() * k_prime
            }
            Controller::Pid { kp, ki, kd, tf } => {
                let s = Complex64::new(0.0, w);
                s.inv() * ki + s * kd / (s * tf + 1.0) + kp
            }
        }
    }

    fn derivative(&self, w: f64) -> Complex64 {
        let j = Complex64::new(0.0, 1.0);
        match *self {
            Controller::FoPi { kp, ki, lambda } => jw_pow_derivative(w, -lambda) * (kp * ki),
            Controller::FoPid {
                kp,
                ki,
                lambda,
                kd,
                mu,
            } => (jw_pow_derivative(w, -lambda) * ki + jw_pow_derivative(w, mu) * kd) * kp,
            Controller::PiLambdaDMu {
                x,
                lambda1,
                lambda,
                lambda2,
                mu,
                ..
            } => {
                // d ln B1/dω = jλ1/(1 + jλ1ω) − 1/ω ; d ln B2/dω = jλ2/(1+jλ2ω) − jxλ2/(1+jxλ2ω)
                let d1 = j * lambda1 / (j * lambda1 * w + 1.0) - 1.0 / w;
                let d2 = j * lambda2 / (j * lambda2 * w + 1.0)
                    - j * (x * lambda2) / (j * x * lambda2 * w + 1.0);
                self.response(w) * (d1 * lambda + d2 * mu)
            }
            Controller::Pid { ki, kd, tf, .. } => {
                let s = j * w;
                // d/dω [ki/(jω)] = j ki/ω² ; d/dω [kd jω/(1 + tf jω)] = j kd/(1 + tf jω)²
                j * ki / (w * w) + j * kd / ((s * tf + 1.0) * (s * tf + 1.0))
            }
        }
    }
}

/// `(ln B1, ln B2)` for `B1 = (λ1 jω + 1)/(jω)`, `B2 = (λ2 jω + 1)/(xλ2 jω + 1)`,
/// with the continuous arguments `atan(λ1ω) − π/2` and `atan(λ2ω) − atan(xλ2ω)`
/// (relay paper eq. 6 for the PI part).
fn pild_logs(w: f64, x: f64, lambda1: f64, lambda2: f64) -> (Complex64, Complex64) {
    let a1 = lambda1 * w;
    let b1 = Complex64::new(0.5 * (1.0 + a1 * a1).ln() - w.ln(), a1.atan() - FRAC_PI_2);
    let a2 = lambda2 * w;
    let c2 = x * a2;
    let b2 = Complex64::new(
        0.5 * ((1.0 + a2 * a2).ln() - (1.0 + c2 * c2).ln()),
        a2.atan() - c2.atan(),
    );
    (b1, b2)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn all() -> Vec<Controller> {
        vec![
            Controller::FoPi {
                kp: 28.71,
                ki: 6.44,
                lambda: 0.85,
            },
            Controller::FoPid {
                kp: 2.0,
                ki: 0.7,
                lambda: 1.2,
                kd: 0.3,
                mu: 0.6,
            },
            Controller::PiLambdaDMu {
                k_prime: 1.0,
                x: 0.00099,
                lambda1: 0.4348,
                lambda: 1.1803,
                lambda2: 3.7282,
                mu: 1.158,
            },
            Controller::Pid {
                kp: 22.1,
                ki: 40.2,
                kd: 3.04,
                tf: 0.01,
            },
        ]
    }

    /// `C.scaled(k)` is `k·C` at every frequency, for every kind and sign.
    #[test]
    fn a_scaled_controller_is_the_controller_times_k() {
        let kinds = [
            Controller::FoPi {
                kp: 0.4,
                ki: 3.0,
                lambda: 0.8,
            },
            Controller::FoPid {
                kp: 2.0,
                ki: 0.5,
                lambda: 1.2,
                kd: 0.1,
                mu: 0.7,
            },
            Controller::PiLambdaDMu {
                k_prime: 1.0,
                x: 0.007,
                lambda1: 0.43,
                lambda: 1.16,
                lambda2: 3.6,
                mu: 1.19,
            },
            Controller::Pid {
                kp: 2.0,
                ki: 3.0,
                kd: 0.1,
                tf: 0.005,
            },
        ];
        for c in &kinds {
            for k in [-1.0, 1e-3, 250.0] {
                let s = c.scaled(k);
                for w in [1e-3, 0.7, 20.0, 3e3] {
                    let (a, b) = (s.response(w), c.response(w) * k);
                    assert!(
                        (a - b).norm() <= 1e-12 * b.norm(),
                        "{c:?} × {k} at {w}: {a} vs {b}"
                    );
                }
            }
        }
    }

    #[test]
    fn derivatives_match_finite_differences() {
        for c in all() {
            for &w in &[0.05, 1.0, 2.3, 15.7, 80.0] {
                let h = 1e-6 * w;
                let fd = (c.response(w + h) - c.response(w - h)) / (2.0 * h);
                let an = c.derivative(w);
                assert!(
                    (an - fd).norm() <= 1e-6 * an.norm().max(1e-9),
                    "{} at {w}: {an} vs {fd}",
                    c.kind()
                );
            }
        }
    }

    #[test]
    fn the_root_factors_reproduce_the_plant_response() {
        for c in all() {
            for &w in &[0.01, 0.7, 5.0, 300.0] {
                let f = c.factors(w);
                let r = c.response(w);
                assert!((f.num / f.den - r).norm() < 1e-9 * r.norm(), "{}", c.kind());
            }
        }
    }

    #[test]
    fn pild_matches_power_form() {
        let c = &all()[2];
        if let Controller::PiLambdaDMu {
            x,
            lambda1,
            lambda,
            lambda2,
            mu,
            ..
        } = *c
        {
            let w = 2.3;
            let s = Complex64::new(0.0, w);
            let direct = ((s * lambda1 + 1.0) / s).powf(lambda)
                * ((s * lambda2 + 1.0) / (s * x * lambda2 + 1.0)).powf(mu);
            assert!((direct - c.response(w)).norm() < 1e-12 * direct.norm());
        }
    }

    #[test]
    fn json_round_trip_and_standard_form() {
        for c in all() {
            let j = serde_json_like(&c);
            let back: Controller = serde_json::from_str(&j).expect("parse");
            assert_eq!(back, c);
        }
        let c = &all()[2];
        let st = c.standard_form().expect("standard");
        assert!((st.n - (1.0 - 0.00099) / 0.00099).abs() < 1e-9);
        assert!((st.kp - 0.4348f64.powf(1.1803)).abs() < 1e-12);
    }

    fn serde_json_like(c: &Controller) -> String {
        serde_json::to_string(c).expect("serialise")
    }

    #[test]
    fn rejects_out_of_range_and_inconsistent_standard() {
        let e: std::result::Result<Controller, _> =
            serde_json::from_str(r#"{"kind":"fo-pi","kp":1,"ki":1,"lambda":2.5}"#);
        assert!(
            e.expect_err("must be rejected")
                .to_string()
                .contains("lambda")
        );
        let e: std::result::Result<Controller, _> =
            serde_json::from_str(r#"{"kind":"fo-pi","kp":1,"ki":1,"lambda":0.5,"mu":1}"#);
        assert!(e.expect_err("must be rejected").to_string().contains("mu"));
        let bad = r#"{"kind":"pi-lambda-d-mu","k_prime":1,"x":0.01,"lambda1":0.4,"lambda":1.1,"lambda2":3.0,"mu":1.1,
            "standard":{"kp":9,"ti":0.4,"td":2.97,"n":99}}"#;
        let e: std::result::Result<Controller, _> = serde_json::from_str(bad);
        assert!(
            e.expect_err("must be rejected")
                .to_string()
                .contains("standard.kp")
        );
    }
}
