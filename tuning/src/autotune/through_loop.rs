//! Experiments run *through the running controller*: the excitation is the
//! loop's reference, not its output, so a plant that open loop would run
//! away (an unstable or integrating joint, one pushed by its neighbours) is
//! held by its controller throughout, and the end of the experiment is no
//! handover at all.
//!
//! What such an experiment measures is the closed loop `T = Y/R` from the
//! reference's held (staircase) first harmonic to the output's. The loop is
//! sampled: `e_k = r_k − y_k`, `u = C(z) e` held over the period, so with the
//! hold's harmonic factor `H(ω) = (1 − e^{−jωTs})/(jωTs)` and the recurrence's
//! response `C = C(e^{jωTs})` (both known exactly):
//!
//! `T = P C / (1 + P H C)` against the staircase's harmonic (the sine test's
//! estimator, FO-KC eq. 17), so `P = T / (C (1 − T H))`, and
//! `P' = (T' D − T D') / D²` with `D = C (1 − T H)`,
//! `D' = C' (1 − T H) − C (T' H + T H')`. The relay test's first-harmonic
//! ratio (relay paper eq. 4-5) takes the samples' harmonic instead, so open
//! loop it measures the plant with its hold, `G = P H`; through the loop its
//! `T = G C / (1 + G C)` gives the same `G = T / (C (1 − T))`. Either way the
//! designs get the point and slope an open-loop test would have measured.
//! A step test through the loop identifies the closed loop, not the plant,
//! and is refused.

use num_complex::Complex64;

use super::experiment::Finished;
use crate::discrete::DiscreteCoefficients;
use crate::experiment::relay::interpolate_at_target;
use crate::experiment::{RelayResult, SineResult};
use crate::{Result, TuningError};

/// The running controller an experiment was run through.
#[derive(Debug, Clone, Copy)]
pub struct ThroughLoop<'a> {
    controller: &'a DiscreteCoefficients,
}

impl<'a> ThroughLoop<'a> {
    /// Through `controller` (its sampling period is the loop's).
    pub fn new(controller: &'a DiscreteCoefficients) -> Self {
        ThroughLoop { controller }
    }

    /// The hold's first-harmonic factor `H(ω)`.
    fn hold(&self, w: f64) -> Complex64 {
        let x = w * self.controller.ts();
        if x.abs() < 1e-9 {
            return Complex64::new(1.0, 0.0);
        }
        (1.0 - Complex64::from_polar(1.0, -x)) / Complex64::new(0.0, x)
    }

    /// `P(jω)` from the closed loop's `T(jω)` (against the staircase's
    /// harmonic), or why it cannot be had (the controller has no gain
    /// there, or `T H = 1`: the loop's own pole).
    pub fn plant_at(&self, w: f64, t: Complex64) -> Result<Complex64> {
        self.invert(w, t, self.hold(w))
    }

    /// `t / (C (1 − t·hold))`.
    fn invert(&self, w: f64, t: Complex64, hold: Complex64) -> Result<Complex64> {
        let den = self.controller.response(w) * (1.0 - t * hold);
        let p = t / den;
        if !(p.re.is_finite() && p.im.is_finite()) || den.norm() < 1e-300 {
            return Err(TuningError::Numerical {
                what: "the plant through the controller",
                reason: format!("T(j{w:.4}) = {t:.4} gives no plant point (C(1 − TH) = {den:.3e})"),
            });
        }
        Ok(p)
    }

    /// `P(jω)` and `dP/dω` from `T(jω)` and `dT/dω`.
    pub fn plant_and_slope(
        &self,
        w: f64,
        t: Complex64,
        dt: Complex64,
    ) -> Result<(Complex64, Complex64)> {
        let p = self.plant_at(w, t)?;
        let h = 1e-5 * w.max(1e-9);
        let c = self.controller.response(w);
        let dc = (self.controller.response(w + h) - self.controller.response(w - h)) / (2.0 * h);
        let hw = self.hold(w);
        let dh = (self.hold(w + h) - self.hold(w - h)) / (2.0 * h);
        let d = c * (1.0 - t * hw);
        let dd = dc * (1.0 - t * hw) - c * (dt * hw + t * dh);
        Ok((p, (dt * d - t * dd) / (d * d)))
    }

    fn relay_test(&self, r: &RelayResult) -> Result<RelayResult> {
        let to_plant = |v: [f64; 2]| -> Result<[f64; 2]> {
            let one = Complex64::new(1.0, 0.0);
            let p = self.invert(r.omega, Complex64::new(v[0], v[1]), one)?;
            Ok([p.re, p.im])
        };
        Ok(RelayResult {
            describing_function: to_plant(r.describing_function)?,
            harmonic: to_plant(r.harmonic)?,
            ..*r
        })
    }

    /// The plant-side result of an experiment run through the controller:
    /// every relay test's point converted and `P(jωc)`, the phase slope
    /// interpolated from them as the search does; the sine test's `P`, `P'`
    /// (its `T`, `T'` kept as `closed_loop`). The ultimate point becomes the
    /// plant's gain `1/|P|` at the delay-free test's frequency (the
    /// Ziegler–Nichols baseline's input; the loop oscillated at `arg T = −π`,
    /// not at the plant's crossing).
    pub fn plant_side(&self, finished: Finished) -> Result<Finished> {
        match finished {
            Finished::Relay(mut r) => {
                r.tests = r
                    .tests
                    .iter()
                    .map(|t| self.relay_test(t))
                    .collect::<Result<_>>()?;
                let (p, slope) = interpolate_at_target(&r.tests, r.at_target, r.target);
                r.plant_response = [p.re, p.im];
                r.phase_slope = slope;
                let first = r.tests[0];
                r.ultimate = [1.0 / first.plant_response().norm(), first.period];
                Ok(Finished::Relay(r))
            }
            Finished::Sine(r) => {
                let t = r.response();
                let dt = r.slope();
                let (p, dp) = self.plant_and_slope(r.omega, t, dt)?;
                Ok(Finished::Sine(SineResult {
                    plant_response: [p.re, p.im],
                    plant_slope: [dp.re, dp.im],
                    closed_loop: Some([[t.re, t.im], [dt.re, dt.im]]),
                    ..r
                }))
            }
            Finished::Step(_) => Err(step_through_loop()),
        }
    }
}

/// Why a step test does not run through the controller.
pub fn step_through_loop() -> TuningError {
    TuningError::Invalid {
        what: "experiment through the controller",
        reason: "a step test through the running controller identifies the closed loop, not the plant: use relay or sine".into(),
    }
}
