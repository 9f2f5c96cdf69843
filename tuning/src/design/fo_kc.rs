//! FO-KC auto-tuning of an FO-PI from one plant point and its slope
//! (fo-kc-autotuning-ur10.txt, eq. 1-8).

use super::relay_fopid::Relaxation;
use crate::controller::Controller;
use crate::error::{Result, TuningError, finite, frequency, in_open};
use crate::frequency::FrequencyResponse;
use crate::numeric::{golden_min, illinois};
use num_complex::Complex64;
use serde::Serialize;
use std::f64::consts::FRAC_PI_2;

/// How `dC/dω` at `ωc` is obtained (fo-kc section 2 computes it "numerically").
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ControllerDerivative {
    /// Exact `dC/dω = −kp·ki·(λ/ω)(jωc)^−λ` (default).
    Analytic,
    /// Central difference with step `relative_step·ωc`; 0.1 reproduces the
    /// published 28.71 / 6.44 (errata).
    Numeric {
        /// Step as a fraction of ωc.
        relative_step: f64,
    },
}

/// Inputs of the FO-KC method.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FoKcSpec {
    /// Gain crossover frequency ωc (rad/s).
    pub wc: f64,
    /// Phase margin (degrees), 0 < PM < 90.
    pub pm_deg: f64,
    /// Plant frequency response `P(jωc)` (eq. 18).
    pub plant_response: Complex64,
    /// Plant slope `dP/dω` at ωc (eq. 19).
    pub plant_slope: Complex64,
    /// Controller derivative option.
    pub derivative: ControllerDerivative,
    /// Coarse λ grid step before the local refinement.
    pub lambda_step: f64,
}

impl FoKcSpec {
    /// Spec with the analytic derivative and a 1e-3 λ grid.
    pub fn new(wc: f64, pm_deg: f64, plant_response: Complex64, plant_slope: Complex64) -> Self {
        Self {
            wc,
            pm_deg,
            plant_response,
            plant_slope,
            derivative: ControllerDerivative::Analytic,
            lambda_step: 1e-3,
        }
    }
}

/// Result of the FO-KC design.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FoKcDesign {
    /// The FO-PI `kp(1 + ki s^-λ)`.
    pub controller: Controller,
    /// Forbidden-region centre on the negative real axis, `−1/cos PM` (eq. 2).
    pub forbidden_center: f64,
    /// Forbidden-region radius `sqrt(C² − 1)` (eq. 2).
    pub forbidden_radius: f64,
    /// Border slope `cot(90° − PM)` (eq. 4).
    pub border_slope: f64,
    /// Loop slope `Im(dL/dω)/Re(dL/dω)` at ωc for the chosen λ (eq. 5-6).
    pub loop_slope: f64,
    /// `|border − loop|` (eq. 3), minimised over λ.
    pub slope_error: f64,
    /// `C(jωc) = L/P = a + jb` (eq. 7).
    pub controller_point: [f64; 2],
    /// What the design gave up (empty: the loop is tangent to the forbidden
    /// region's border, eq. 3 met exactly). PM and |L| = 1 at ωc hold either way.
    pub relaxed: Vec<Relaxation>,
}

struct Candidate {
    kp: f64,
    ki: f64,
    slope: f64,
}

/// FO-KC design (eq. 2-8, eq. 8 read as `kp = x/sin(λπ/2)`, see errata).
pub fn fo_kc(spec: &FoKcSpec) -> Result<FoKcDesign> {
    frequency("wc", spec.wc)?;
    in_open("pm", spec.pm_deg, 0.0, 90.0, "0 < pm < 90 degrees")?;
    finite("plant_response.re", spec.plant_response.re)?;
    finite("plant_response.im", spec.plant_response.im)?;
    finite("plant_slope.re", spec.plant_slope.re)?;
    finite("plant_slope.im", spec.plant_slope.im)?;
    // At most 1e6 grid points over (0, 2): a finer step is counted before
    // anything is allocated and refused.
    if !(spec.lambda_step >= 2e-6 && spec.lambda_step < 0.5) {
        return Err(TuningError::OutOfRange {
            name: "lambda_step",
            value: spec.lambda_step,
            expected: "2e-6 ≤ lambda_step < 0.5 (at most 1e6 orders over (0, 2); the paper's figures need 1e-4)",
        });
    }
    if spec.plant_response.norm() == 0.0 {
        return Err(TuningError::OutOfRange {
            name: "plant_response",
            value: 0.0,
            expected: "non-zero",
        });
    }
    if let ControllerDerivative::Numeric { relative_step } = spec.derivative {
        in_open(
            "relative_step",
            relative_step,
            0.0,
            1.0,
            "0 < relative_step < 1",
        )?;
    }
    let pm = spec.pm_deg.to_radians();
    let center = 1.0 / pm.cos();
    let radius = (center * center - 1.0).sqrt();
    let alpha = FRAC_PI_2 - pm;
    let border = alpha.cos() / alpha.sin();
    let target = Complex64::from_polar(1.0, -std::f64::consts::PI + pm);
    let c_point = target / spec.plant_response;
    let (a, b) = (c_point.re, c_point.im);
    let wc = spec.wc;

    let candidate = |lambda: f64| -> Option<Candidate> {
        let (s, c) = (lambda * FRAC_PI_2).sin_cos();
        let x = a * s + b * c;
        let kp = x / s;
        let ki = -b / (wc.powf(-lambda) * x);
        if !(kp > 0.0 && ki > 0.0 && kp.is_finite() && ki.is_finite()) {
            return None;
        }
        let ctrl = Controller::FoPi { kp, ki, lambda };
        let dc = match spec.derivative {
            ControllerDerivative::Analytic => ctrl.derivative(wc),
            ControllerDerivative::Numeric { relative_step } => {
                let h = relative_step * wc;
                (ctrl.response(wc + h) - ctrl.response(wc - h)) / (2.0 * h)
            }
        };
        // eq. 5: dL/dω = P·dC/dω + C·dP/dω
        let dl = spec.plant_response * dc + ctrl.response(wc) * spec.plant_slope;
        Some(Candidate {
            kp,
            ki,
            slope: dl.im / dl.re,
        })
    };
    let err = |lambda: f64| candidate(lambda).map(|c| c.slope - border);

    // Coarse sweep over (0, 2).
    let n = (2.0 / spec.lambda_step).floor() as usize;
    let mut best: Option<(usize, f64)> = None;
    let mut values = Vec::with_capacity(n);
    for i in 1..n {
        let lambda = i as f64 * spec.lambda_step;
        let e = err(lambda);
        values.push(e);
        if let Some(e) = e
            && e.is_finite()
            && best.is_none_or(|(_, b)| e.abs() < b)
        {
            best = Some((i, e.abs()));
        }
    }
    let Some((ib, _)) = best else {
        return Err(TuningError::Infeasible {
            method: "fo-kc",
            reason: format!(
                "no lambda in (0, 2) gives kp > 0 and ki > 0 for C(jωc) = {a:.6} {b:+.6}j; the plant point needs phase lead an FO-PI cannot give"
            ),
        });
    };
    // Local refinement: a root of the signed error if it changes sign next to
    // the best grid point, else a golden-section minimum of |error|.
    let lam = |i: usize| i as f64 * spec.lambda_step;
    let at = |i: usize| values.get(i.wrapping_sub(1)).copied().flatten();
    let e0 = at(ib).unwrap_or(f64::NAN);
    let mut lambda = lam(ib);
    let mut refined = false;
    for j in [ib.wrapping_sub(1), ib + 1] {
        if let Some(ej) = at(j)
            && ej.signum() != e0.signum()
        {
            let (lo, hi) = if j < ib {
                (lam(j), lam(ib))
            } else {
                (lam(ib), lam(j))
            };
            lambda = illinois(|l| err(l).unwrap_or(f64::NAN), lo, hi, 1e-14);
            refined = true;
            break;
        }
    }
    if !refined && at(ib.wrapping_sub(1)).is_some() && at(ib + 1).is_some() {
        lambda = golden_min(
            |l| err(l).map_or(f64::INFINITY, f64::abs),
            lam(ib - 1),
            lam(ib + 1),
            1e-12,
        );
    }
    let c = candidate(lambda).ok_or_else(|| TuningError::Numerical {
        what: "fo-kc",
        reason: format!("refined lambda {lambda} left the feasible set"),
    })?;
    let mut relaxed = Vec::new();
    if !refined {
        relaxed.push(Relaxation {
            what: "tangency",
            detail: format!(
                "no λ in (0, 2) makes the loop tangent to the forbidden region (eq. 3): the closest, λ = {lambda:.4}, leaves the loop slope {:.4} against the border's {border:.4}",
                c.slope
            ),
        });
    }
    Ok(FoKcDesign {
        controller: Controller::FoPi {
            kp: c.kp,
            ki: c.ki,
            lambda,
        },
        forbidden_center: -center,
        forbidden_radius: radius,
        border_slope: border,
        loop_slope: c.slope,
        slope_error: (c.slope - border).abs(),
        controller_point: [a, b],
        relaxed,
    })
}
