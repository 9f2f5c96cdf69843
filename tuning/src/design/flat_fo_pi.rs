//! An FO-PI from one measured point and the phase slope there: the fallback
//! when a relay test's point admits no PI^λD^μ (relay paper, section 3) or a
//! sine test's none by FO-KC.
//!
//! For each order λ, `kp` and `ki` meet `|L(jωc)| = 1` and the phase margin
//! exactly (afopi eq. 21-23, the errata's robust form); the order is the one
//! that flattens the loop phase best at ωc, `d arg L/dω = v + Im(C'/C) → 0`
//! (the iso-damping condition the relay method's PI^λ meets by eq. 7-9, and
//! FO-KC's tangency with the forbidden region approximates).

use super::afopi::gains;
use crate::controller::Controller;
use crate::error::{Result, TuningError, finite, frequency, in_open};
use crate::frequency::{FrequencyResponse, wrap_pi};
use crate::numeric::golden_min;
use num_complex::Complex64;
use serde::Serialize;
use std::f64::consts::PI;

/// The design.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FlatFoPiDesign {
    /// The FO-PI `kp(1 + ki s^-λ)`.
    pub controller: Controller,
    /// Loop phase slope left at ωc, `d arg L/dω` (rad per rad/s; 0: flat).
    pub residual_phase_slope: f64,
    /// The plant's phase slope at ωc.
    pub plant_phase_slope: f64,
}

/// The FO-PI meeting the PM at ωc whose loop phase is flattest there.
///
/// # Errors
/// [`TuningError::Infeasible`] when the point needs phase lead (an FO-PI only
/// lags), naming the largest phase margin an FO-PI reaches at this ωc.
pub fn flat_fo_pi(
    wc: f64,
    pm_deg: f64,
    plant_response: Complex64,
    phase_slope: f64,
) -> Result<FlatFoPiDesign> {
    frequency("wc", wc)?;
    in_open("pm", pm_deg, 0.0, 180.0, "0 < pm < 180 degrees")?;
    finite("plant_response.re", plant_response.re)?;
    finite("plant_response.im", plant_response.im)?;
    finite("phase_slope", phase_slope)?;
    if plant_response.norm() == 0.0 {
        return Err(TuningError::OutOfRange {
            name: "plant_response",
            value: 0.0,
            expected: "non-zero",
        });
    }
    // The lag the FO-PI must give at ωc.
    let theta = wrap_pi(PI - pm_deg.to_radians() + plant_response.arg());
    if theta.is_nan() || theta <= 0.0 {
        return Err(TuningError::Infeasible {
            method: "fo-pi",
            reason: format!(
                "the point needs {:.1}° of phase lead at ωc = {wc}; an FO-PI only lags: the largest phase margin it reaches here is {:.1}°",
                -theta.to_degrees(),
                pm_deg + theta.to_degrees()
            ),
        });
    }
    let at = |lambda: f64| {
        let (kp, ki) = gains(lambda, theta, wc, plant_response.norm())?;
        let c = Controller::FoPi { kp, ki, lambda };
        let slope = phase_slope + (c.derivative(wc) / c.response(wc)).im;
        Some((c, slope))
    };
    let cost = |lambda: f64| at(lambda).map_or(f64::INFINITY, |(_, s)| s.abs());
    // λ must exceed 2θ/π for the lag; scan, then refine the best cell.
    let lo = (2.0 * theta / PI).max(0.0) + 1e-6;
    let hi = 1.999;
    if lo >= hi {
        return Err(TuningError::Infeasible {
            method: "fo-pi",
            reason: format!(
                "the FO-PI must lag {:.1}° at ωc = {wc}, more than the 180° of order 2",
                theta.to_degrees()
            ),
        });
    }
    let n = 400;
    let grid: Vec<f64> = (0..=n)
        .map(|i| lo + (hi - lo) * f64::from(i) / f64::from(n))
        .collect();
    let (i, _) = grid
        .iter()
        .map(|&l| cost(l))
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .ok_or_else(|| TuningError::Numerical {
            what: "fo-pi",
            reason: "empty order grid".into(),
        })?;
    let lambda = golden_min(
        cost,
        grid[i.saturating_sub(1)],
        grid[(i + 1).min(n as usize)],
        1e-10,
    );
    let (controller, residual) = at(lambda).ok_or_else(|| TuningError::Numerical {
        what: "fo-pi",
        reason: format!("the refined order {lambda} left the feasible set"),
    })?;
    Ok(FlatFoPiDesign {
        controller,
        residual_phase_slope: residual,
        plant_phase_slope: phase_slope,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::Plant;

    #[test]
    fn meets_the_point_and_flattens_the_phase() {
        let plant = Plant::tf(&[1.0], &[1.0, 3.0, 3.0, 1.0], 0.2).expect("plant");
        let wc = 0.4;
        let g = plant.response(wc);
        let v = crate::frequency::phase_slope(g, plant.derivative(wc));
        let d = flat_fo_pi(wc, 60.0, g, v).expect("design");
        let l = d.controller.response(wc) * g;
        assert!((l.norm() - 1.0).abs() < 1e-9, "|L| {}", l.norm());
        assert!((180.0 + l.arg().to_degrees() - 60.0).abs() < 1e-7);
        assert!(d.residual_phase_slope.abs() < v.abs(), "{d:?}");
        // A point that needs lead is refused with the largest reachable PM.
        let e = flat_fo_pi(wc, 170.0, g, v).expect_err("lead").to_string();
        assert!(e.contains("largest phase margin"), "{e}");
    }
}
