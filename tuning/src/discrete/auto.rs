//! `--method auto`: every method and order, ranked by in-band error against
//! the exact `C(jω)`; with a plant, the best few are also compared in closed
//! loop against the near-continuous FO loop and the closest loop wins.

use super::{
    AL_ALAOUI, BandError, DiscreteCoefficients, Discretization, DiscretizeSpec, Method, discretize,
};
use crate::controller::Controller;
use crate::error::{Result, TuningError};
use crate::plant::Plant;
use crate::simulate::{SimulationSpec, closed_loop, continuous_reference, output_mse};
use serde::Serialize;

/// One approximation the search tried.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Tried {
    /// Method.
    pub method: Method,
    /// Order (memory length for GL).
    pub order: usize,
    /// Operator parameter (CFE, NRTF).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub alpha: Option<f64>,
    /// Band error.
    pub band_error: BandError,
    /// Closed-loop output MSE against the continuous loop (with a plant, top candidates only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub closed_loop_mse: Option<f64>,
}

/// The selection and everything that was compared.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AutoChoice {
    /// The chosen discretisation.
    pub chosen: Discretization,
    /// Its closed-loop MSE against the continuous loop, when a plant was given.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub closed_loop_mse: Option<f64>,
    /// All candidates, best band score first.
    pub tried: Vec<Tried>,
}

/// Orders searched for the IIR methods.
pub const ORDERS: std::ops::RangeInclusive<usize> = 2..=8;
/// How many of the best band scores are checked in closed loop.
const CLOSED_LOOP_CHECKS: usize = 3;

/// Closed-loop check settings for [`select`].
#[derive(Debug, Clone, Copy)]
pub struct LoopCheck<'a> {
    /// The plant.
    pub plant: &'a Plant,
    /// Output limits of the controller.
    pub u_limits: (f64, f64),
    /// Step run.
    pub run: SimulationSpec,
}

/// Tries every method and order at `ts`, `wc`; returns the best.
///
/// # Errors
/// When no method applies (e.g. a filtered PID has no power-of-s form for
/// the direct methods and Oustaloup), the last method's error.
pub fn select(
    c: &Controller,
    ts: f64,
    wc: f64,
    check: Option<LoopCheck<'_>>,
) -> Result<AutoChoice> {
    let mut results: Vec<Discretization> = Vec::new();
    let mut last_err = None;
    let mut attempt = |spec: DiscretizeSpec| match discretize(c, &spec) {
        Ok(d) if d.band_error.score().is_finite() => results.push(d),
        Ok(_) => {}
        Err(e) => last_err = Some(e),
    };
    let base = DiscretizeSpec::oustaloup(ts, wc, 2);
    for order in ORDERS {
        attempt(DiscretizeSpec { order, ..base });
        attempt(DiscretizeSpec {
            order,
            method: Method::RefinedOustaloup,
            ..base
        });
        for alpha in [AL_ALAOUI, 1.0] {
            attempt(DiscretizeSpec {
                order,
                method: Method::Cfe,
                alpha: Some(alpha),
                ..base
            });
        }
        attempt(DiscretizeSpec {
            order,
            method: Method::Nrtf,
            ..base
        });
    }
    attempt(DiscretizeSpec {
        method: Method::Gl,
        ..base
    });
    if results.is_empty() {
        return Err(last_err.unwrap_or(TuningError::NotApplicable {
            test: "discretisation",
            reason: "no method applies".into(),
        }));
    }
    // Best score first; among equal scores the lower order.
    results.sort_by(|a, b| {
        a.band_error
            .score()
            .total_cmp(&b.band_error.score())
            .then(a.order.cmp(&b.order))
    });
    let mut tried: Vec<Tried> = results
        .iter()
        .map(|d| Tried {
            method: d.method,
            order: d.order,
            alpha: d.alpha,
            band_error: d.band_error,
            closed_loop_mse: None,
        })
        .collect();
    let Some(check) = check else {
        let chosen = results.swap_remove(0);
        return Ok(AutoChoice {
            chosen,
            closed_loop_mse: None,
            tried,
        });
    };
    let reference = continuous_reference(check.plant, c, wc, ts, check.u_limits, &check.run)?;
    let mut best: Option<(usize, f64)> = None;
    for (i, d) in results.iter().enumerate().take(CLOSED_LOOP_CHECKS) {
        let coeffs = DiscreteCoefficients::with_fir(
            d.sections.clone(),
            d.fir.clone(),
            ts,
            check.u_limits.0,
            check.u_limits.1,
        )?;
        // A diverging loop is simply not a candidate.
        let Ok(run) = closed_loop(check.plant, &coeffs, &check.run) else {
            continue;
        };
        let mse = output_mse(&run, &reference);
        tried[i].closed_loop_mse = Some(mse);
        if best.is_none_or(|(_, m)| mse < m) {
            best = Some((i, mse));
        }
    }
    let (i, mse) = best.ok_or_else(|| TuningError::Numerical {
        what: "discretisation",
        reason: "every candidate's closed loop diverged at this sampling period".into(),
    })?;
    Ok(AutoChoice {
        chosen: results.swap_remove(i),
        closed_loop_mse: Some(mse),
        tried,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auto_beats_every_single_method_default() {
        let c = Controller::FoPi {
            kp: 0.0025,
            ki: 38.3771,
            lambda: 0.932,
        };
        let choice = select(&c, 0.0065, 0.4, None).expect("auto");
        let oustaloup5 = discretize(&c, &DiscretizeSpec::oustaloup(0.0065, 0.4, 5)).expect("o5");
        assert!(choice.chosen.band_error.score() <= oustaloup5.band_error.score());
        assert!(choice.tried.len() > 20);
    }
}
