//! Monje–Vinagre auto-tuning of the PI^λ D^μ controller from relay data
//! (relay-autotuning-fo-pid.txt, section 3, eq. 1-13).

use crate::controller::Controller;
use crate::error::{Result, TuningError, finite, frequency, in_closed_open, in_open};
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
    /// What the design relaxed to exist at all (empty: the method as
    /// published). The PM and |L| = 1 at ωc are met either way.
    pub relaxed: Vec<Relaxation>,
}

/// One part of a design's method given up, and by how much.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Relaxation {
    /// What was relaxed (`phase_slope`, `hf_gain`).
    pub what: &'static str,
    /// The figures, in words.
    pub detail: String,
}

/// The PI^λ order range a relaxed design may clamp to.
const LAMBDA_RANGE: (f64, f64) = (0.05, 1.95);

/// Relay PI^λD^μ design.
///
/// 1. PI^λ cancels the plant phase slope with `λ1 = 1/ωc` (eq. 7-9),
///    `λ = −v(1 + (λ1ωc)²)/λ1`.
/// 2. PD^μ meets `|F| = 1`, `arg F = −π + φm` at ωc with the smallest μ whose
///    lead solution (eq. 10-11) has `x ≥ x_min`; `(a1 + jb1)^{1/μ}` is taken
///    with phase `arg(C')/μ ∈ (0, π/2)` (errata).
pub fn relay_fopid(spec: &RelayFopidSpec) -> Result<RelayFopidDesign> {
    frequency("wc", spec.wc)?;
    in_open("pm", spec.pm_deg, 0.0, 180.0, "0 < pm < 180 degrees")?;
    finite("plant_response.re", spec.plant_response.re)?;
    finite("plant_response.im", spec.plant_response.im)?;
    finite("phase_slope", spec.phase_slope)?;
    // At most 1e6 orders between mu_start and 2: a finer step would loop
    // for ever.
    if !(spec.mu_step >= 2e-6 && spec.mu_step < 0.5) {
        return Err(TuningError::OutOfRange {
            name: "mu_step",
            value: spec.mu_step,
            expected: "2e-6 ≤ mu_step < 0.5 (at most 1e6 orders below 2)",
        });
    }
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
    let exact = -v * (1.0 + (lambda1 * wc).powi(2)) / lambda1;
    let mut relaxed = Vec::new();
    // Eq. 9 cancels the plant's phase slope exactly; a plant with more lag
    // slope than a PI of order 2 can cancel (or a rising phase) gets the
    // nearest order that exists, and the design still meets the PM at ωc:
    // only the flatness (the iso-damping) is partial.
    let lambda = exact.clamp(LAMBDA_RANGE.0, LAMBDA_RANGE.1);
    if !exact.is_finite() {
        return Err(TuningError::Infeasible {
            method: "relay-fopid",
            reason: format!("the plant phase slope {v} rad/(rad/s) gives no PI order"),
        });
    }
    // A PI^λ only raises the phase slope: a plant whose phase already rises
    // at ωc would need λ < 0, which is no PI^λ.
    if exact <= 0.0 {
        return Err(TuningError::Infeasible {
            method: "relay-fopid",
            reason: format!(
                "the plant phase rises at ωc (slope {v:+.4} rad/(rad/s)): cancelling it needs λ = {exact:.3} ≤ 0, and a PI^λ only adds rising phase"
            ),
        });
    }
    if lambda != exact {
        relaxed.push(Relaxation {
            what: "phase_slope",
            detail: format!(
                "phase slope cancelled {:.0} %: λ clamped at {lambda} (exact cancellation needs {exact:.3}, outside (0, 2))",
                100.0 * lambda / exact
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
                relaxed: relaxed.clone(),
            };
            if design.hf_bound_met {
                return Ok(design);
            }
            if best.as_ref().is_none_or(|b| hf_gain < b.hf_gain) {
                best = Some(design);
            }
        }
    }
    if let Some(mut b) = best {
        b.relaxed.push(Relaxation {
            what: "hf_gain",
            detail: format!(
                "no lead order keeps |C(j∞)| within {:.1}: the smallest is {:.1}",
                spec.max_hf_gain, b.hf_gain
            ),
        });
        return Ok(b);
    }
    // With k' = 1 the lead must supply the magnitude too, and a lead's gain
    // is at least 1: a design point inside the unit circle (a plant with too
    // much gain for its PI^λ at ωc) has no such lead. Free the gain: the lead
    // gives the phase at its own maximum (μ per 70° at most), k' the rest.
    if let Some(mut d) = free_gain_lead(phi, mag, wc, lambda1, lambda, spec.x_min) {
        d.g_flat = [g_flat.re, g_flat.im];
        d.design_point = [c_prime.re, c_prime.im];
        d.hf_bound_met = d.hf_gain <= spec.max_hf_gain;
        d.relaxed = relaxed;
        if let Controller::PiLambdaDMu { k_prime, .. } = d.controller {
            d.relaxed.push(Relaxation {
                what: "gain",
                detail: format!(
                    "k' = {k_prime:.4} instead of 1: no lead with k' = 1 reaches the design point {:.4} {:+.4}j (|C'| = {mag:.4})",
                    c_prime.re, c_prime.im
                ),
            });
        }
        return Ok(d);
    }
    Err(TuningError::Infeasible {
        method: "relay-fopid",
        reason: format!(
            "no mu in [{}, 2) gives a lead compensator with x >= {} for the design point {:.4} {:+.4}j",
            spec.mu_start, spec.x_min, c_prime.re, c_prime.im
        ),
    })
}

/// The lead `((λ2 s + 1)/(xλ2 s + 1))^μ` that adds phase `phi` at ωc at its
/// own phase maximum (`λ2 = 1/(ωc √x)`), with μ the smallest order that needs
/// at most 70° a unit, and the gain `k'` that makes |C(jωc)| = `mag`.
fn free_gain_lead(
    phi: f64,
    mag: f64,
    wc: f64,
    lambda1: f64,
    lambda: f64,
    x_min: f64,
) -> Option<RelayFopidDesign> {
    let per_unit_max = 70f64.to_radians();
    let mu = (phi / per_unit_max).max(1.0);
    if !(phi > 0.0 && mu < 2.0 && mag > 0.0 && mag.is_finite()) {
        return None;
    }
    let s = (phi / mu).sin();
    let x = (1.0 - s) / (1.0 + s);
    if !(x >= x_min && x > 0.0 && x < 1.0) {
        return None;
    }
    let lambda2 = 1.0 / (wc * x.sqrt());
    // |lead(jωc)| at the maximum is x^{-μ/2}.
    let k_prime = mag * x.powf(mu / 2.0);
    Some(RelayFopidDesign {
        controller: Controller::PiLambdaDMu {
            k_prime,
            x,
            lambda1,
            lambda,
            lambda2,
            mu,
        },
        g_flat: [0.0; 2],
        design_point: [0.0; 2],
        hf_gain: k_prime * lambda1.powf(lambda) * x.powf(-mu),
        hf_bound_met: true,
        relaxed: Vec::new(),
    })
}
