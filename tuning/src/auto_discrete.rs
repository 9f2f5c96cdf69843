//! `--method auto`: every method and order of [`crate::discrete`], ranked by
//! in-band error against the exact `C(jω)`; with a plant, the best few are
//! also compared in closed loop ([`crate::simulate`]) against the
//! near-continuous FO loop and the closest loop wins. It sits above both, so
//! that `simulate` builds on `discrete` and nothing builds back.

use crate::controller::Controller;
use crate::discrete::{
    AL_ALAOUI, BandError, DiscreteCoefficients, Discretization, DiscretizeSpec, Method, band,
    discretize, structure_response,
};
use crate::error::{Result, TuningError};
use crate::frequency::FrequencyResponse as _;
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
    /// The controller integrates and this approximation does not (a finite
    /// DC gain: a constant load leaves a standing error); ranked last.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub loses_integral_action: bool,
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
    select_orders(c, ts, wc, check, ORDERS)
}

/// [`select`] over the approximation orders `orders` only (a user who asks
/// for an order gets that order, the method still chosen).
pub fn select_orders(
    c: &Controller,
    ts: f64,
    wc: f64,
    check: Option<LoopCheck<'_>>,
    orders: std::ops::RangeInclusive<usize>,
) -> Result<AutoChoice> {
    let mut results: Vec<Discretization> = Vec::new();
    let mut last_err = None;
    let mut attempt = |spec: DiscretizeSpec| match discretize(c, &spec) {
        Ok(d) if d.band_error.score().is_finite() => results.push(d),
        Ok(_) => {}
        Err(e) => last_err = Some(e),
    };
    let base = DiscretizeSpec::oustaloup(ts, wc, 2);
    for order in orders {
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
    // A candidate that loses the controller's integral action (a fitted
    // fractional integrator with a finite DC gain: a gravity-loaded joint
    // then rests off its setpoint by load / C(1)) goes last, whatever its
    // band error; so does one that rings above the band (a pole near z = −1
    // gives it a gain at Nyquist far above the controller's own and amplifies
    // noise there). Then the best score first; among equal scores the lower
    // order.
    let loses: Vec<bool> = results
        .iter()
        .map(|d| loses_integral_action(c, d, wc))
        .collect();
    let rings: Vec<bool> = results.iter().map(|d| rings_above_band(c, d, wc)).collect();
    let mut order: Vec<usize> = (0..results.len()).collect();
    order.sort_by(|&i, &j| {
        let (a, b) = (&results[i], &results[j]);
        loses[i]
            .cmp(&loses[j])
            .then(rings[i].cmp(&rings[j]))
            .then(a.band_error.score().total_cmp(&b.band_error.score()))
            .then(a.order.cmp(&b.order))
    });
    let mut slots: Vec<Option<Discretization>> = results.into_iter().map(Some).collect();
    let mut results: Vec<Discretization> = Vec::with_capacity(order.len());
    let mut tried: Vec<Tried> = Vec::with_capacity(order.len());
    for i in order {
        if let Some(d) = slots[i].take() {
            tried.push(Tried {
                method: d.method,
                order: d.order,
                alpha: d.alpha,
                band_error: d.band_error,
                closed_loop_mse: None,
                loses_integral_action: loses[i],
            });
            results.push(d);
        }
    }
    let Some(check) = check else {
        let chosen = results.swap_remove(0);
        return Ok(AutoChoice {
            chosen,
            closed_loop_mse: None,
            tried,
        });
    };
    let reference = match continuous_reference(check.plant, c, wc, ts, check.u_limits, &check.run) {
        Ok(r) => r,
        // No continuous simulation of this controller's form: the band
        // error alone decides, as without a plant.
        Err(TuningError::NotApplicable { .. }) => {
            return Ok(AutoChoice {
                chosen: results.swap_remove(0),
                closed_loop_mse: None,
                tried,
            });
        }
        Err(e) => return Err(e),
    };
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

/// Whether `c` integrates ([`Controller::integrates`]) and `d` does not: its
/// DC gain is finite and within 10⁶ of `|C(jωc)|` (a pole at `z = 1`, which
/// Oustaloup keeps as the integer part of `s^-λ` and NRTF as the operator it
/// divides by, gives an infinite one; CFE of an integral order below 0.5,
/// the refined filter, whose zero at `s = 0` cancels the integrator, and a
/// finite Grünwald–Letnikov memory a finite one). Such a loop under a
/// constant load `u0` rests at the error `u0 / C(1)` instead of 0.
pub fn loses_integral_action(c: &Controller, d: &Discretization, wc: f64) -> bool {
    if !c.integrates() {
        return false;
    }
    let iir: f64 = d.sections.iter().map(|s| s.dc_gain()).product();
    let dc = if d.sections.is_empty() { 0.0 } else { iir } + d.fir.iter().sum::<f64>();
    dc.is_finite() && dc.abs() < 1e6 * c.response(wc).norm()
}

/// Whether `d`'s gain anywhere between the band's upper edge and Nyquist is
/// more than 3 × the largest |C(jω)| there (the continuous controller's own
/// high-frequency gain, for a lead its |C(j∞)|): a discretisation that does
/// so (a fitted pole near z = −1) turns measurement noise into output noise
/// the design never had.
pub fn rings_above_band(c: &Controller, d: &Discretization, wc: f64) -> bool {
    let ts = d.ts;
    let [_, hi] = band(wc, ts);
    let nyquist = std::f64::consts::PI / ts;
    if hi >= nyquist {
        return false;
    }
    let (mut own, mut peak) = (0.0f64, 0.0f64);
    for i in 0..=60 {
        let w = hi * (0.999 * nyquist / hi).powf(f64::from(i) / 60.0);
        own = own.max(c.response(w).norm());
        peak = peak.max(structure_response(&d.sections, &d.fir, w, ts).norm());
    }
    own.is_finite() && peak > 3.0 * own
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

    /// A relay design for a servo behind a 100 Hz Modbus link (λ 1.53,
    /// x 0.0011): the best-scoring NRTF fit puts a pole at z ≈ −0.99 and a
    /// gain of ~25 000 at Nyquist (the continuous controller's is ~570); the
    /// choice must not ring.
    #[test]
    fn the_choice_does_not_ring_at_nyquist() {
        let c = Controller::PiLambdaDMu {
            k_prime: 1.0,
            x: 0.0010926345143949215,
            lambda1: 0.10869565217391305,
            lambda: 1.5265755453444094,
            lambda2: 8.449060315761386,
            mu: 1.4260000000000002,
        };
        let choice = select(&c, 0.01, 9.2, None).expect("auto");
        assert!(
            !rings_above_band(&c, &choice.chosen, 9.2),
            "{:?} order {} rings",
            choice.chosen.method,
            choice.chosen.order
        );
        let peak = (1..=200)
            .map(|i| std::f64::consts::PI / 0.01 * f64::from(i) / 200.0 * 0.999)
            .map(|w| {
                super::structure_response(&choice.chosen.sections, &choice.chosen.fir, w, 0.01)
                    .norm()
            })
            .fold(0.0, f64::max);
        assert!(peak < 3000.0, "peak gain {peak}");
    }

    /// An integrating controller, fractional order as low as 0.1, is run
    /// with its integral action: held bumplessly at a load `u0` with zero
    /// error, it stays at `u0` (a finite DC gain would walk it off to rest
    /// at the error `u0 / C(1)`), whatever the gain's scale or sign.
    #[test]
    fn the_choice_keeps_the_integral_action_of_an_integrating_controller() {
        let designs = [
            // The arm's joint-1 FOPID of `optimize robot2link` (λ 0.1).
            Controller::FoPid {
                kp: 4999.988404034513,
                ki: 0.998804,
                lambda: 0.1,
                kd: 0.0398164,
                mu: 0.7,
            },
            Controller::FoPi {
                kp: 0.4,
                ki: 4.0,
                lambda: 0.3,
            },
            Controller::FoPi {
                kp: 2.0,
                ki: 1.5,
                lambda: 0.88,
            },
        ];
        for c in &designs {
            for scale in [1.0, -1e-3, 1e3] {
                let c = c.scaled(scale);
                let choice = select(&c, 0.001, 20.0, None).expect("auto");
                let d = &choice.chosen;
                assert!(
                    !loses_integral_action(&c, d, 20.0),
                    "{c:?}: {:?} order {}",
                    d.method,
                    d.order
                );
                let coeffs =
                    DiscreteCoefficients::new(d.sections.clone(), 0.001, f64::MIN, f64::MAX)
                        .expect("coefficients");
                let u0 = 17.0 * scale;
                let mut state = coeffs.bumpless_state(u0, 0.0);
                let mut u = u0;
                for _ in 0..5000 {
                    u = coeffs.process(&mut state, 0.0);
                }
                assert!(
                    (u - u0).abs() <= 1e-6 * u0.abs(),
                    "{c:?}: held {u0}, after 5 s at zero error {u} ({:?} order {})",
                    d.method,
                    d.order
                );
            }
        }
        // The ones that lose it are said so, and ranked after every one that does not.
        let c = designs[0].clone();
        let choice = select(&c, 0.001, 20.0, None).expect("auto");
        let first_losing = choice
            .tried
            .iter()
            .position(|t| t.loses_integral_action)
            .expect("a direct fit loses it");
        assert!(
            choice.tried[first_losing..]
                .iter()
                .all(|t| t.loses_integral_action)
        );
        // CFE splits s^-0.1 at the nearest integer, 0: a finite DC gain.
        assert!(
            choice
                .tried
                .iter()
                .any(|t| t.method == Method::Cfe && t.loses_integral_action)
        );
        // NRTF fits C·w and divides by w exactly: it integrates.
        assert!(
            choice
                .tried
                .iter()
                .any(|t| t.method == Method::Nrtf && !t.loses_integral_action)
        );
    }
}
