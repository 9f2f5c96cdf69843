//! Monje–Vinagre auto-tuning of the PI^λ D^μ controller from relay data
//! (relay-autotuning-fo-pid.txt, section 3, eq. 1-13).

use crate::controller::Controller;
use crate::error::{Result, TuningError, finite, in_closed_open, in_open, positive};
use crate::frequency::FrequencyResponse;
use num_complex::Complex64;
use serde::Serialize;
use std::f64::consts::{FRAC_PI_2, PI};

/// Inputs of the relay PI^λD^μ design.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RelayFopidSpec {
    /// Gain crossover frequency ωc (rad/s).
    pub wc: f64,
    /// Phase margin φm (degrees).
    pub pm_deg: f64,
    /// Plant point `G(jωc)` from the relay test (eq. 4-5).
    pub plant_response: Complex64,
    /// Slope of the plant phase at ωc, `v = d arg G/dω` in rad/(rad/s)
    /// (the paper prints the unit as "deg/rad/sec"; the errata explain).
    pub phase_slope: f64,
    /// μ search step (section 3.3, step 2).
    pub mu_step: f64,
    /// Initial μ (the paper: 0.05).
    pub mu_start: f64,
    /// Smallest accepted x. The paper takes the first μ with x > 0 (`x_min = 0`);
    /// the default 1e-3 keeps the lead pole `1/(xλ2)` finite (N ≤ 999).
    pub x_min: f64,
    /// Largest high-frequency gain `|C(j∞)| = k'·λ1^λ·x^-μ` the design may
    /// have (infinite: the paper's rule). A finite bound picks the smallest μ
    /// whose exact solution (which meets |L| = 1 and the PM at ωc) keeps
    /// `|C(j∞)|` below it: noise and late samples then cannot kick the output
    /// by more than the bound × their size. When no μ meets it, the feasible
    /// μ with the smallest `|C(j∞)|` is returned and
    /// [`RelayFopidDesign::hf_bound_met`] says so.
    pub max_hf_gain: f64,
}

impl RelayFopidSpec {
    /// Spec with the defaults documented on each field.
    pub fn new(wc: f64, pm_deg: f64, plant_response: Complex64, phase_slope: f64) -> Self {
        Self {
            wc,
            pm_deg,
            plant_response,
            phase_slope,
            mu_step: 1e-3,
            mu_start: 0.05,
            x_min: 1e-3,
            max_hf_gain: f64::INFINITY,
        }
    }
}

/// Result of the relay PI^λD^μ design.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RelayFopidDesign {
    /// `k'((λ1 s + 1)/s)^λ ((λ2 s + 1)/(xλ2 s + 1))^μ` with `k' = 1`.
    pub controller: Controller,
    /// `G_flat(jωc) = G(jωc)·PI^λ(jωc)` (section 3.3).
    pub g_flat: [f64; 2],
    /// Design point `C'(jωc) = a1 + j b1` (eq. 10).
    pub design_point: [f64; 2],
    /// `|C(j∞)| = k'·λ1^λ·x^-μ`, the gain noise sees.
    pub hf_gain: f64,
    /// Whether `hf_gain` is within [`RelayFopidSpec::max_hf_gain`].
    pub hf_bound_met: bool,
}

/// Relay PI^λD^μ design.
///
/// 1. PI^λ cancels the plant phase slope with `λ1 = 1/ωc` (eq. 7-9),
///    `λ = −v(1 + (λ1ωc)²)/λ1`.
/// 2. PD^μ meets `|F| = 1`, `arg F = −π + φm` at ωc with the smallest μ whose
///    lead solution (eq. 10-11) has `x ≥ x_min`; `(a1 + jb1)^{1/μ}` is taken
///    with phase `arg(C')/μ ∈ (0, π/2)` (errata).
pub fn relay_fopid(spec: &RelayFopidSpec) -> Result<RelayFopidDesign> {
    positive("wc", spec.wc)?;
    in_open("pm", spec.pm_deg, 0.0, 180.0, "0 < pm < 180 degrees")?;
    finite("plant_response.re", spec.plant_response.re)?;
    finite("plant_response.im", spec.plant_response.im)?;
    finite("phase_slope", spec.phase_slope)?;
    in_open("mu_step", spec.mu_step, 0.0, 0.5, "0 < mu_step < 0.5")?;
    in_open("mu_start", spec.mu_start, 0.0, 2.0, "0 < mu_start < 2")?;
    in_closed_open("x_min", spec.x_min, 0.0, 1.0, "0 <= x_min < 1")?;
    if spec.max_hf_gain.is_nan() || spec.max_hf_gain <= 0.0 {
        return Err(TuningError::OutOfRange {
            name: "max_hf_gain",
            value: spec.max_hf_gain,
            expected: "a positive bound (infinite: none)",
        });
    }
    if spec.plant_response.norm() == 0.0 {
        return Err(TuningError::OutOfRange {
            name: "plant_response",
            value: 0.0,
            expected: "non-zero",
        });
    }
    let wc = spec.wc;
    let v = spec.phase_slope;
    let lambda1 = 1.0 / wc;
    let lambda = -v * (1.0 + (lambda1 * wc).powi(2)) / lambda1;
    if !(lambda > 0.0 && lambda < 2.0) {
        return Err(TuningError::Infeasible {
            method: "relay-fopid",
            reason: format!(
                "cancelling the plant phase slope {v} rad/(rad/s) needs lambda = {lambda:.4}, outside (0, 2)"
            ),
        });
    }
    let pi_part = Controller::PiLambdaDMu {
        k_prime: 1.0,
        x: 1.0,
        lambda1,
        lambda,
        lambda2: 1.0,
        mu: 0.0,
    };
    let g_flat = spec.plant_response * pi_part.response(wc);
    let target = Complex64::from_polar(1.0, -PI + spec.pm_deg.to_radians());
    let c_prime = target / g_flat;
    let phi = c_prime.arg();
    if phi.is_nan() || phi <= 0.0 {
        return Err(TuningError::Infeasible {
            method: "relay-fopid",
            reason: format!(
                "the lead part must add {:.2}° at ωc; a lead compensator adds phase in (0°, 180°)",
                phi.to_degrees()
            ),
        });
    }
    let mag = c_prime.norm();
    let n = ((2.0 - spec.mu_start) / spec.mu_step).floor() as usize;
    let pi_hf = lambda1.powf(lambda);
    // The smallest high-frequency gain met so far, when none meets the bound.
    let mut best: Option<RelayFopidDesign> = None;
    for i in 0..=n {
        let mu = spec.mu_start + i as f64 * spec.mu_step;
        if mu >= 2.0 {
            break;
        }
        let arg = phi / mu;
        if !(arg > 0.0 && arg < FRAC_PI_2) {
            continue;
        }
        let ab = Complex64::from_polar(mag.powf(1.0 / mu), arg);
        let (a, b) = (ab.re, ab.im);
        let q = a * (a - 1.0) + b * b;
        let x = (a - 1.0) / q;
        let lambda2 = q / (b * wc);
        if x >= spec.x_min && x > 0.0 && x < 1.0 && lambda2 > 0.0 && lambda2.is_finite() {
            let hf_gain = pi_hf * x.powf(-mu);
            let design = RelayFopidDesign {
                controller: Controller::PiLambdaDMu {
                    k_prime: 1.0,
                    x,
                    lambda1,
                    lambda,
                    lambda2,
                    mu,
                },
                g_flat: [g_flat.re, g_flat.im],
                design_point: [c_prime.re, c_prime.im],
                hf_gain,
                hf_bound_met: hf_gain <= spec.max_hf_gain,
            };
            if design.hf_bound_met {
                return Ok(design);
            }
            if best.as_ref().is_none_or(|b| hf_gain < b.hf_gain) {
                best = Some(design);
            }
        }
    }
    if let Some(b) = best {
        return Ok(b);
    }
    Err(TuningError::Infeasible {
        method: "relay-fopid",
        reason: format!(
            "no mu in [{}, 2) gives a lead compensator with x >= {} for the design point {:.4} {:+.4}j",
            spec.mu_start, spec.x_min, c_prime.re, c_prime.im
        ),
    })
}
