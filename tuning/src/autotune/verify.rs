//! A design checked on a plant: margins, the discrete loop's step (with and
//! without the output limits), and the integer baseline checked the same way.

use serde::Serialize;

use crate::auto_discrete as auto;
use crate::design::Relaxation;
use crate::discrete::{DiscreteCoefficients, Discretization, Section};
use crate::experiment::Record;
use crate::simulate::{SimulationSpec, StepMetrics, Trace, closed_loop};
use crate::{Controller, Plant, Result};

use super::design::{Design, ExperimentSummary, check_periods, step_spec, step_spec_over};
use super::loop_margins::LoopMargins;
use super::request::Request;

/// A controller checked on the true plant.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Verified {
    /// Margins on the true plant.
    #[serde(flatten)]
    pub margins: LoopMargins,
    /// Step metrics of the discrete loop on the true plant.
    pub step: StepMetrics,
}

/// One autotune run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Outcome {
    /// Experiment summary.
    pub experiment: ExperimentSummary,
    /// The designed controller.
    pub controller: Controller,
    /// Margins predicted from the estimate (point or model).
    pub predicted: LoopMargins,
    /// The same measured on the true simulated plant, plus its step metrics.
    pub verified: Verified,
    /// The discrete controller at the loop rate.
    pub discrete: Discretization,
    /// The integer baseline from the same experiment, verified the same way.
    pub baseline: Option<Baseline>,
    /// What the design relaxed to exist (empty: the method as published).
    pub relaxed: Vec<Relaxation>,
    /// Plain-language warnings.
    pub warnings: Vec<String>,
    /// The experiment's samples.
    #[serde(skip)]
    pub record: Record,
}

/// The integer baseline of an outcome.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Baseline {
    /// Rule used.
    pub rule: &'static str,
    /// Controller.
    pub controller: Controller,
    /// On the true plant.
    pub verified: Verified,
}

/// The unit-step run of `d` on `plant` (no output limits).
pub fn step_run(plant: &Plant, d: &Discretization, wc: f64) -> Result<Trace> {
    step_run_of(plant, (&d.sections, &d.fir, d.ts), wc)
}

/// [`step_run`] of the recurrence `(sections, fir, ts)` the loop runs (a
/// stored controller has those, not a whole [`Discretization`]).
pub fn step_run_of(
    plant: &Plant,
    (sections, fir, ts): (&[Section], &[f64], f64),
    wc: f64,
) -> Result<Trace> {
    let coeffs = DiscreteCoefficients::with_fir(
        sections.to_vec(),
        fir.to_vec(),
        ts,
        f64::NEG_INFINITY,
        f64::INFINITY,
    )?;
    closed_loop(plant, &coeffs, &step_spec(plant, wc))
}

/// Step metrics of `d` on `plant` for a step of `step` with the output
/// clamped to `[u_min, u_max]` (what the loop will really do, saturation and
/// anti-windup included), run over [`check_periods`]`(settling_periods)`
/// periods of 2π/ωc.
pub fn limited_step(
    plant: &Plant,
    d: &Discretization,
    wc: f64,
    step: f64,
    limits: (f64, f64),
    settling_periods: f64,
) -> Result<StepMetrics> {
    limited_step_of(
        plant,
        (&d.sections, &d.fir, d.ts),
        wc,
        step,
        limits,
        settling_periods,
    )
}

/// [`limited_step`] of the recurrence `(sections, fir, ts)` the loop runs.
pub fn limited_step_of(
    plant: &Plant,
    (sections, fir, ts): (&[Section], &[f64], f64),
    wc: f64,
    step: f64,
    (u_min, u_max): (f64, f64),
    settling_periods: f64,
) -> Result<StepMetrics> {
    let coeffs = DiscreteCoefficients::with_fir(sections.to_vec(), fir.to_vec(), ts, u_min, u_max)?;
    let spec = SimulationSpec {
        step,
        ..step_spec_over(plant, wc, check_periods(settling_periods))
    };
    Ok(closed_loop(plant, &coeffs, &spec)?.metrics)
}

/// `c` discretised at the loop rate and checked on `truth`.
fn verify(truth: &Plant, c: &Controller, ts: f64, wc: f64) -> Result<Verified> {
    let d = auto::select(c, ts, wc, None)?.chosen;
    let margins = LoopMargins::on(truth, c, wc)?;
    let step = step_run(truth, &d, wc)?.metrics;
    Ok(Verified { margins, step })
}

/// Checks a design on `truth` (the simulated plant, or a configured model):
/// margins, the discrete loop's step, and the integer baseline verified the
/// same way (a baseline that fails is a warning, not an error).
pub fn verify_design(req: &Request, d: Design, truth: &Plant) -> Result<Outcome> {
    let mut warnings = d.warnings;
    let margins = LoopMargins::on(truth, &d.controller, req.wc)?;
    let step = step_run(truth, &d.discrete, req.wc)
        .map_err(|e| {
            e.context(format!(
                "the discrete {:?} loop of {:?} on the true plant (PM {:?}° there, stable {:?}; {:?} order {} at {} s)",
                d.discrete.method,
                d.controller,
                margins.phase_margin_deg,
                margins.stable,
                d.discrete.method,
                d.discrete.order,
                d.discrete.ts
            ))
        })?
        .metrics;
    if margins.stable == Some(false) {
        warnings.push("the design is unstable on the true plant: do not apply".into());
    }
    let baseline = match d.baseline {
        Some((rule, c)) => match verify(truth, &c, req.ts, req.wc) {
            Ok(verified) => Some(Baseline {
                rule,
                controller: c,
                verified,
            }),
            Err(e) => {
                warnings.push(format!("baseline {rule} not verified: {e}"));
                None
            }
        },
        None => None,
    };
    Ok(Outcome {
        experiment: d.experiment,
        controller: d.controller,
        predicted: d.predicted,
        verified: Verified { margins, step },
        discrete: d.discrete,
        baseline,
        relaxed: d.relaxed,
        warnings,
        record: d.record,
    })
}

/// Overshoot (%) of the discrete loops of `c` on `truth` with its gain
/// scaled by each of `gains` (the iso-damping check of fo-kc section 5).
pub fn overshoot_over_gains(
    truth: &Plant,
    c: &Controller,
    ts: f64,
    wc: f64,
    gains: &[f64],
) -> Result<Vec<f64>> {
    let d = auto::select(c, ts, wc, None)?.chosen;
    gains
        .iter()
        .map(|&g| {
            let num: Vec<f64> = truth
                .numerator()
                .descending()
                .iter()
                .map(|v| v * g)
                .collect();
            let scaled = Plant::tf(&num, &truth.denominator().descending(), truth.delay())?;
            Ok(step_run(&scaled, &d, wc)?.metrics.overshoot_pct)
        })
        .collect()
}
