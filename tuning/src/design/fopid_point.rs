//! The FOPID `kp (1 + ki s^−λ + kd s^μ)` (the multilink paper's controller,
//! eq. 14) through one measured point: for fixed orders λ, μ and the
//! integral's share `r` of the proportional action at ωc (`ki = r ωc^λ`),
//! `C(jωc) = K (1 + r e^{−jλπ/2}) + D (jωc)^μ` with `K = kp`, `D = kp kd` is
//! linear in `(K, D)`: the phase margin and crossover of the spec fix them
//! in closed form. [`fopid_family`] walks a grid of orders and shares and
//! keeps those with `kp > 0`, `kd ≥ 0`: the candidates a design checked on a
//! model chooses from where the relay method's PI^λD^μ, shaped by the phase
//! slope alone, is unstable on it (a joint held against gravity needs a
//! proportional stiffness the PI^λD^μ's small-λ low band lacks).

use num_complex::Complex64;
use std::f64::consts::PI;

use crate::error::{Result, TuningError, finite, positive};
use crate::{Controller, FrequencyResponse};

/// The FOPID of orders `lambda`, `mu` and integral share `share` that puts
/// `L(jωc) = −e^{j pm}` for the plant point `g = P(jωc)`.
pub fn fopid_at_point(
    wc: f64,
    pm_deg: f64,
    g: Complex64,
    lambda: f64,
    mu: f64,
    share: f64,
) -> Result<Controller> {
    positive("wc", wc)?;
    finite("pm_deg", pm_deg)?;
    finite("g.re", g.re)?;
    finite("g.im", g.im)?;
    if g.norm() == 0.0 {
        return Err(TuningError::Invalid {
            what: "plant point",
            reason: "P(jωc) = 0".into(),
        });
    }
    let target = Complex64::from_polar(1.0 / g.norm(), -PI + pm_deg.to_radians() - g.arg());
    let a = 1.0 + Complex64::from_polar(share, -lambda * PI / 2.0);
    let b = Complex64::from_polar(wc.powf(mu), mu * PI / 2.0);
    let det = a.re * b.im - a.im * b.re;
    if det.abs() < 1e-12 * a.norm() * b.norm() {
        return Err(TuningError::Infeasible {
            method: "FOPID at the point",
            reason: format!("orders λ {lambda}, μ {mu} give dependent terms at ωc"),
        });
    }
    let k = (target.re * b.im - target.im * b.re) / det;
    let d = (a.re * target.im - a.im * target.re) / det;
    if !(k > 0.0 && d >= 0.0) {
        return Err(TuningError::Infeasible {
            method: "FOPID at the point",
            reason: format!(
                "λ {lambda}, μ {mu}, share {share}: kp {k:.4}, kp·kd {d:.4} (both must be positive)"
            ),
        });
    }
    let c = Controller::FoPid {
        kp: k,
        ki: share * wc.powf(lambda),
        lambda,
        kd: d / k,
        mu,
    };
    c.validate()?;
    Ok(c)
}

/// The FOPIDs through the point over λ ∈ {1, 0.9, …, 0.5}, μ ∈ {0.5, 0.6,
/// …, 1.2} and shares {0.1, 0.25, 0.5}, each with `(λ, μ, share)`; the
/// orders the point admits (a lead of `pm − 180° − ∠P` needs `μ` high
/// enough to give it). Both signs of the controller: the point alone cannot
/// tell `P` from `−P` turned by 180°, so each design for `−g` comes negated
/// (`kp < 0`) beside those for `g`, and the model the caller checks them on
/// decides (a negated plant keeps only the negated ones).
pub fn fopid_family(wc: f64, pm_deg: f64, g: Complex64) -> Vec<Controller> {
    let mut out = Vec::new();
    for sign in [1.0, -1.0] {
        for l in 0..6 {
            let lambda = 1.0 - 0.1 * l as f64;
            for m in 0..8 {
                let mu = 0.5 + 0.1 * m as f64;
                for share in [0.1, 0.25, 0.5] {
                    if let Ok(Controller::FoPid {
                        kp,
                        ki,
                        lambda,
                        kd,
                        mu,
                    }) = fopid_at_point(wc, pm_deg, g * sign, lambda, mu, share)
                    {
                        out.push(Controller::FoPid {
                            kp: kp * sign,
                            ki,
                            lambda,
                            kd,
                            mu,
                        });
                    }
                }
            }
        }
    }
    out
}

/// The loop's phase slope `d∠L/dω` at ωc for `c` and the plant's `plant_slope`.
pub fn loop_phase_slope(c: &Controller, wc: f64, plant_slope: f64) -> f64 {
    plant_slope + (c.derivative(wc) / c.response(wc)).im
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Through the point exactly: |L(jωc)| = 1 and ∠L = −180° + PM.
    #[test]
    fn the_fopid_meets_the_point() {
        let g = Complex64::new(-9.5e-4, -9e-6);
        for (l, m, r) in [(1.0, 1.0, 0.25), (0.7, 0.9, 0.1), (0.5, 1.2, 0.5)] {
            let c = fopid_at_point(20.0, 60.0, g, l, m, r).expect("design");
            let lw = c.response(20.0) * g;
            assert!((lw.norm() - 1.0).abs() < 1e-9, "{lw}");
            assert!((lw.arg().to_degrees() - (-120.0)).abs() < 1e-7, "{lw}");
        }
        // A lead of 60° cannot come from μ = 0.5 (45° at most).
        assert!(fopid_at_point(20.0, 60.0, g, 1.0, 0.5, 0.1).is_err());
    }

    /// The family of −P's point is the family of P's negated, and every
    /// design meets the point of its own sign (C·P for kp > 0, C·(−P) for
    /// the negated ones).
    #[test]
    fn the_family_of_a_negated_point_is_the_family_negated() {
        let g = Complex64::new(-9.5e-4, -9e-6);
        let family = fopid_family(20.0, 60.0, g);
        let negated = fopid_family(20.0, 60.0, -g);
        assert_eq!(family.len(), negated.len());
        let kp = |c: &Controller| match *c {
            Controller::FoPid { kp, .. } => kp,
            _ => panic!("not a FOPID"),
        };
        let (pos, neg) = (
            family.iter().filter(|c| kp(c) > 0.0).count(),
            family.iter().filter(|c| kp(c) < 0.0).count(),
        );
        // This point asks for a positive controller, its negation for a
        // negative one: the same designs, negated.
        assert!(pos > 0 && neg == 0, "{pos} {neg}");
        assert!(negated.iter().all(|c| kp(c) < 0.0));
        for c in &family {
            let sign = kp(c).signum();
            let lw = c.response(20.0) * g * sign;
            assert!((lw.norm() - 1.0).abs() < 1e-9, "{lw}");
            assert!((lw.arg().to_degrees() + 120.0).abs() < 1e-7, "{lw}");
            // …and its negation is in the family of −g.
            let ki = |c: &Controller| match *c {
                Controller::FoPid { ki, .. } => ki,
                _ => panic!("not a FOPID"),
            };
            assert!(negated.iter().any(|d| {
                (kp(c) + kp(d)).abs() < 1e-9 * kp(c).abs() && (ki(c) - ki(d)).abs() < 1e-12
            }));
        }
    }
}
