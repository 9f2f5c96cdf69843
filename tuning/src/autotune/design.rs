//! From a finished experiment to a checked, discretised design: the
//! estimates each experiment yields, the method each feeds, its fall-backs,
//! and the check on the estimate.

use serde::Serialize;

use crate::auto_discrete::{self as auto, LoopCheck};
use crate::design::{
    AfopiSpec, FoKcSpec, PidType, Relaxation, RelayFopidSpec, afopi, astrom_hagglund_pi,
    flat_fo_pi, fo_kc, fopid_family, loop_phase_slope, relay_fopid, simc, ziegler_nichols,
};
use crate::discrete::Discretization;
use crate::experiment::{Record, RelayResult, SineMode};
use crate::frequency::{FrequencyResponse, phase_slope};
use crate::identify::{self, IdentifyOptions, Quality, identify};
use crate::{Controller, Plant, PlantSpec, Result, TuningError};
use num_complex::Complex64;

use super::experiment::Finished;
use super::loop_margins::LoopMargins;
use super::request::{Method, Request};
use crate::simulate::SimulationSpec;

/// What an experiment estimated, by experiment (serialised without a tag:
/// the experiment's `kind` sits beside it).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum Estimates {
    /// Relay search.
    Relay(RelayEstimates),
    /// Sine test.
    Sine(SineEstimates),
    /// Step test and identification.
    Step(StepEstimates),
}

/// The relay search's estimates (relay eq. 1-4).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RelayEstimates {
    /// `P(jω)` at the target frequency as `[re, im]`.
    pub plant_response: [f64; 2],
    /// The plant's phase slope `s = d∠P/d ln ω` there.
    pub phase_slope: f64,
    /// The oscillation frequency of the test at the target (rad/s).
    pub omega: f64,
    /// The artificial delay of that test (s).
    pub theta: f64,
    /// The ultimate point (delay-free relay test).
    pub ultimate: Ultimate,
    /// Every relay test of the search.
    pub tests: Vec<RelayResult>,
}

/// The ultimate gain and period (for the Ziegler–Nichols baseline).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Ultimate {
    /// Ultimate gain.
    pub ku: f64,
    /// Ultimate period (s).
    pub tu: f64,
}

/// The sine test's estimates (fo-kc eq. 9-10).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SineEstimates {
    /// `P(jω)` as `[re, im]`.
    pub plant_response: [f64; 2],
    /// `dP/dω` as `[re, im]`.
    pub plant_slope: [f64; 2],
    /// The test frequency (rad/s).
    pub omega: f64,
    /// Open or closed loop.
    pub mode: SineMode,
}

/// The step test's identified model (afopi eq. 1-8).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StepEstimates {
    /// The model.
    pub model: PlantSpec,
    /// How it was identified.
    pub method: identify::Method,
    /// Its mean squared error on the record.
    pub mse: f64,
    /// Its coefficient of determination.
    pub r2: f64,
    /// The data's quality figures and warnings.
    pub quality: Quality,
    /// When the step response settled (s after the step).
    pub settled_after: f64,
}

/// A design from a finished experiment: everything known without the true
/// plant (what the daemon stages for a live drive).
#[derive(Debug, Clone)]
pub struct Design {
    /// Experiment summary.
    pub experiment: ExperimentSummary,
    /// The designed controller.
    pub controller: Controller,
    /// Margins predicted from the estimate (point or model).
    pub predicted: LoopMargins,
    /// The discrete controller at the loop rate.
    pub discrete: Discretization,
    /// The integer baseline rule and controller from the same experiment.
    pub baseline: Option<(&'static str, Controller)>,
    /// The model the experiment identified (step test), if any.
    pub model: Option<Plant>,
    /// What the design relaxed to exist.
    pub relaxed: Vec<Relaxation>,
    /// Plain-language warnings.
    pub warnings: Vec<String>,
    /// The experiment's samples.
    pub record: Record,
}

/// What one experiment's branch of [`design()`] produces.
struct Designed {
    estimates: Estimates,
    controller: Controller,
    predicted: LoopMargins,
    baseline: Option<(&'static str, Controller)>,
    model: Option<Plant>,
    record: Record,
}

/// Estimates, designs, checks on the estimate and discretises at `req.ts`:
/// relay → PI^λD^μ (relay eq. 5-13, an FO-PI where the point admits none);
/// sine → FO-KC FO-PI (fo-kc eq. 1-8, PI^λD^μ where the point needs lead);
/// step → identification and AFOPI (afopi eq. 18-24, PI^λD^μ on the model
/// where no FO-PI stabilises). Refused when the estimate's own margins miss
/// the specified PM by 15° or more, or show an unstable loop.
pub fn design(req: &Request, finished: Finished) -> Result<Design> {
    design_on(req, finished, None)
}

/// [`design()`], where the axis has a model the design must be stable on
/// (the gate checks it there): a relay or sine design that is not is
/// replaced by the FOPID through the same measured point (multilink eq. 14,
/// [`fopid_family`]) that is stable on the model, preferring one within
/// the high-frequency gain limit, then the flattest loop phase at ωc (the
/// relay method's iso-damping aim), said as a relaxation.
pub fn design_on(
    req: &Request,
    finished: Finished,
    model: Option<ModelCheck<'_>>,
) -> Result<Design> {
    let mut warnings = Vec::new();
    let mut relaxed = Vec::new();
    let d = match finished {
        Finished::Relay(r) => from_relay(req, r, model, &mut relaxed)?,
        Finished::Sine(r) => from_sine(req, r, model, &mut relaxed)?,
        Finished::Step(r) => from_step(req, r, &mut relaxed, &mut warnings)?,
    };
    check_prediction(&d.predicted, req.pm)?;
    for r in &relaxed {
        warnings.push(format!("relaxed {}: {}", r.what, r.detail));
    }
    let check = d.model.as_ref().map(|p| LoopCheck {
        plant: p,
        u_limits: (f64::NEG_INFINITY, f64::INFINITY),
        run: step_spec(p, req.wc),
    });
    let discrete = auto::select(&d.controller, req.ts, req.wc, check)?.chosen;
    Ok(Design {
        experiment: ExperimentSummary {
            kind: req.method,
            duration_s: d.record.duration(),
            samples: d.record.len(),
            estimates: d.estimates,
        },
        controller: d.controller,
        predicted: d.predicted,
        discrete,
        baseline: d.baseline,
        model: d.model,
        relaxed,
        warnings,
        record: d.record,
    })
}

fn from_relay(
    req: &Request,
    r: crate::experiment::RelaySearchResult,
    model: Option<ModelCheck<'_>>,
    relaxed: &mut Vec<Relaxation>,
) -> Result<Designed> {
    let spec = RelayFopidSpec {
        max_hf_gain: req.max_hf_gain(1.0 / r.plant_point().norm()),
        ..RelayFopidSpec::new(req.wc, req.pm, r.plant_point(), r.phase_slope)
    };
    let designed = match relay_fopid(&spec) {
        Ok(design) => {
            relaxed.extend(design.relaxed.iter().cloned());
            Ok(design.controller)
        }
        // The relay point supports an FO-PI where it admits no PI^λD^μ.
        Err(TuningError::Infeasible { reason, .. }) => {
            flat_fo_pi(req.wc, req.pm, r.plant_point(), r.phase_slope)
                .map_err(|e| {
                    e.context(format!(
                        "no PI^λD^μ for the relay point ({reason}), and no FO-PI either"
                    ))
                })
                .map(|fo_pi| {
                    relaxed.push(Relaxation {
                        what: "method",
                        detail: format!(
                            "FO-PI at the relay point (flat-phase order, loop phase slope {:.4} left of the plant's {:.4}): the relay method has no PI^λD^μ here ({reason})",
                            fo_pi.residual_phase_slope, fo_pi.plant_phase_slope
                        ),
                    });
                    fo_pi.controller
                })
        }
        Err(e) => Err(e),
    };
    let point = (r.plant_point(), r.phase_slope);
    let controller = match designed {
        Ok(c) => stable_on_model(model, req, c, point, relaxed)?,
        Err(e) => or_on_model(model, req, point, e, relaxed)?,
    };
    let predicted = LoopMargins::at_point(&controller, r.plant_point(), req.wc);
    let zn = ziegler_nichols(r.ultimate[0], r.ultimate[1], PidType::Pid, 10.0)?;
    let at = &r.tests[r.at_target];
    Ok(Designed {
        estimates: Estimates::Relay(RelayEstimates {
            plant_response: r.plant_response,
            phase_slope: r.phase_slope,
            omega: at.omega,
            theta: at.theta,
            ultimate: Ultimate {
                ku: r.ultimate[0],
                tu: r.ultimate[1],
            },
            tests: r.tests,
        }),
        controller,
        predicted,
        baseline: Some(("ziegler-nichols", zn)),
        model: None,
        record: r.record,
    })
}

fn from_sine(
    req: &Request,
    r: crate::experiment::SineResult,
    model: Option<ModelCheck<'_>>,
    relaxed: &mut Vec<Relaxation>,
) -> Result<Designed> {
    let designed = match fo_kc(&FoKcSpec::new(req.wc, req.pm, r.response(), r.slope())) {
        Ok(design) => {
            relaxed.extend(design.relaxed.iter().cloned());
            Ok(design.controller)
        }
        // A point that needs phase lead has no FO-PI: the relay method's
        // PI^λD^μ on the same point and phase slope.
        Err(TuningError::Infeasible { reason, .. }) => {
            let slope = phase_slope(r.response(), r.slope());
            let spec = RelayFopidSpec {
                max_hf_gain: req.max_hf_gain(1.0 / r.response().norm()),
                ..RelayFopidSpec::new(req.wc, req.pm, r.response(), slope)
            };
            relay_fopid(&spec)
                .map_err(|e| {
                    e.context(format!(
                        "no FO-PI by FO-KC for the sine point ({reason}), and no PI^λD^μ either"
                    ))
                })
                .map(|design| {
                    relaxed.push(Relaxation {
                        what: "method",
                        detail: format!(
                            "PI^λD^μ (relay method) on the sine test's point: FO-KC has no FO-PI here ({reason})"
                        ),
                    });
                    relaxed.extend(design.relaxed.iter().cloned());
                    design.controller
                })
        }
        Err(e) => Err(e),
    };
    let point = (r.response(), phase_slope(r.response(), r.slope()));
    let controller = match designed {
        Ok(c) => stable_on_model(model, req, c, point, relaxed)?,
        Err(e) => or_on_model(model, req, point, e, relaxed)?,
    };
    let predicted = LoopMargins::at_point(&controller, r.response(), req.wc);
    // The baseline is a comparison, not a precondition: a point that needs
    // lead has no PI either.
    let pi = astrom_hagglund_pi(r.response(), req.wc, req.pm).ok();
    Ok(Designed {
        estimates: Estimates::Sine(SineEstimates {
            plant_response: r.plant_response,
            plant_slope: r.plant_slope,
            omega: r.omega,
            mode: req
                .sine_kp
                .map_or(SineMode::Open, |kp| SineMode::Closed { kp }),
        }),
        controller,
        predicted,
        baseline: pi.map(|pi| ("astrom-hagglund-pi", pi)),
        model: None,
        record: r.record,
    })
}

fn from_step(
    req: &Request,
    r: crate::experiment::StepTestResult,
    relaxed: &mut Vec<Relaxation>,
    warnings: &mut Vec<String>,
) -> Result<Designed> {
    let id = identify(
        &r.record.t,
        &r.record.u,
        &r.record.y,
        &IdentifyOptions::default(),
    )
    .map_err(|e| e.context("identification of the step record"))?;
    warnings.extend(id.quality.warnings.iter().cloned());
    let model = Plant::new(id.plant_spec())?;
    let controller = model_design(&model, req, relaxed)?;
    let predicted = LoopMargins::on(&model, &controller, req.wc)?;
    let baseline = simc(&model, None, 10.0).ok().map(|c| ("simc", c));
    Ok(Designed {
        estimates: Estimates::Step(StepEstimates {
            model: id.plant_spec(),
            method: id.method,
            mse: id.mse,
            r2: id.r2,
            quality: id.quality,
            settled_after: r.settled_after,
        }),
        controller,
        predicted,
        baseline,
        model: Some(model),
        record: r.record,
    })
}

/// The design on an identified model: AFOPI (afopi eq. 18-24); where no
/// FO-PI stabilises the loop at ωc, the relay method's PI^λD^μ on the
/// model's point and exact phase slope, checked stable on the model. When
/// neither exists the error names the highest ωc at which AFOPI has a
/// stabilising FO-PI for the same PM.
fn model_design(model: &Plant, req: &Request, relaxed: &mut Vec<Relaxation>) -> Result<Controller> {
    let afopi_error = match afopi(model, &AfopiSpec::new(req.wc, req.pm)) {
        Ok(d) => return Ok(d.controller),
        Err(e @ (TuningError::Infeasible { .. } | TuningError::NoStabilisingSolution { .. })) => e,
        Err(e) => return Err(e),
    };
    let g = model.response(req.wc);
    let spec = RelayFopidSpec {
        max_hf_gain: req.max_hf_gain(1.0 / g.norm()),
        ..RelayFopidSpec::new(req.wc, req.pm, g, phase_slope(g, model.derivative(req.wc)))
    };
    if let Ok(d) = relay_fopid(&spec)
        && LoopMargins::on(model, &d.controller, req.wc)?.stable == Some(true)
    {
        relaxed.push(Relaxation {
            what: "method",
            detail: format!(
                "PI^λD^μ (relay method) on the identified model: AFOPI has no FO-PI here ({afopi_error})"
            ),
        });
        relaxed.extend(d.relaxed);
        return Ok(d.controller);
    }
    // Nothing meets the spec at ωc: name the highest ωc that works.
    let highest = (1..=90)
        .map(|k| req.wc * 0.95f64.powi(k))
        .find(|&w| afopi(model, &AfopiSpec::new(w, req.pm)).is_ok());
    let reason = match highest {
        Some(w) => format!(
            "no controller meets PM {}° at ωc = {} rad/s on the identified model ({afopi_error}; the relay method's PI^λD^μ is not stable there either): the highest ωc with a stabilising FO-PI at this PM is {w:.4} rad/s",
            req.pm, req.wc
        ),
        None => format!(
            "no controller meets PM {}° at ωc = {} rad/s on the identified model ({afopi_error}), nor at any ωc down to {:.4} rad/s",
            req.pm,
            req.wc,
            req.wc * 0.95f64.powi(90)
        ),
    };
    Err(TuningError::NoController { reason })
}

/// `c` if the model (when there is one) finds its loop stable, else the
/// FOPID through the measured point `(g, d∠g/dω)` that is (see
/// [`design_on`]), or why none is.
fn stable_on_model(
    model: Option<ModelCheck<'_>>,
    req: &Request,
    c: Controller,
    point: (Complex64, f64),
    relaxed: &mut Vec<Relaxation>,
) -> Result<Controller> {
    let Some(m) = model else { return Ok(c) };
    let first = LoopMargins::on(m.plant, &c, req.wc)?;
    if first.stable != Some(false) {
        return Ok(c);
    }
    let why = match first.unstable_poles {
        Some(n) => format!("the {} was unstable there ({n} RHP poles)", c.kind()),
        None => format!("the {} was unstable there", c.kind()),
    };
    family_on_model(m, req, point, &why, relaxed)
}

/// The method's design failed (`e`): with a model, the FOPID through the
/// point that is stable on it (see [`design_on`]); without, `e`.
fn or_on_model(
    model: Option<ModelCheck<'_>>,
    req: &Request,
    point: (Complex64, f64),
    e: TuningError,
    relaxed: &mut Vec<Relaxation>,
) -> Result<Controller> {
    match model {
        Some(m) => family_on_model(
            m,
            req,
            point,
            &format!("the method has no design there ({e})"),
            relaxed,
        )
        .map_err(|_| e),
        None => Err(e),
    }
}

/// The best FOPID through the measured point `(g, d∠g/dω)` that is stable
/// on `m` (see [`design_on`]); `why` says why the method's own design is not used.
fn family_on_model(
    m: ModelCheck<'_>,
    req: &Request,
    (g, plant_slope): (Complex64, f64),
    why: &str,
    relaxed: &mut Vec<Relaxation>,
) -> Result<Controller> {
    let hf_limit = req.max_hf_gain(1.0 / g.norm());
    let band_hi = crate::discrete::band(req.wc, req.ts)[1];
    // Ranked by: within the HF limit, its step on the model (the gate's, with
    // the output limits) settles within the gate's bound, the least
    // overshoot, the flattest loop phase at ωc.
    let mut best: Option<(Rank, Controller)> = None;
    for cand in fopid_family(req.wc, req.pm, g) {
        if !LoopMargins::on(m.plant, &cand, req.wc).is_ok_and(|x| x.stable == Some(true)) {
            continue;
        }
        let Ok(step) = model_step(m, &cand, req) else {
            continue;
        };
        let rank = Rank {
            within: cand.response(band_hi).norm() <= hf_limit,
            settles: step
                .settling_time
                .is_some_and(|t| t <= m.settling_periods * std::f64::consts::TAU / req.wc),
            overshoot: -step.overshoot_pct,
            flat: -loop_phase_slope(&cand, req.wc, plant_slope).abs(),
        };
        if best.as_ref().is_none_or(|(r, _)| rank.better_than(r)) {
            best = Some((rank, cand));
        }
    }
    let Some((Rank { within, flat, .. }, chosen)) = best else {
        return Err(TuningError::NoController {
            reason: format!(
                "{why}, and no FOPID through the measured point (λ 0.5-1, μ 0.5-1.2) is stable on the axis's model"
            ),
        });
    };
    relaxed.push(Relaxation {
        what: "structure",
        detail: format!(
            "FOPID kp(1 + ki s^-λ + kd s^μ) through the measured point, stable on the axis's model, loop phase slope {:.4} rad/(rad/s) at ωc: {why}",
            -flat
        ),
    });
    if !within {
        relaxed.push(Relaxation {
            what: "hf_gain",
            detail: format!(
                "no stable FOPID through the point keeps its gain at {band_hi:.0} rad/s within {hf_limit:.4e}: the best stable one is used"
            ),
        });
    }
    Ok(chosen)
}

/// How a candidate of [`stable_on_model`] ranks (larger is better, in order).
#[derive(Debug, Clone, Copy)]
struct Rank {
    within: bool,
    settles: bool,
    overshoot: f64,
    flat: f64,
}

impl Rank {
    fn better_than(&self, o: &Rank) -> bool {
        (self.within, self.settles)
            .cmp(&(o.within, o.settles))
            .then(self.overshoot.total_cmp(&o.overshoot))
            .then(self.flat.total_cmp(&o.flat))
            .is_gt()
    }
}

/// The gate's step of `c` on the model at the loop rate, with its step size
/// and output limits (Oustaloup N = 4 at ωc: enough to rank candidates; the
/// chosen one is discretised as any design).
fn model_step(
    m: ModelCheck<'_>,
    c: &Controller,
    req: &Request,
) -> Result<crate::simulate::StepMetrics> {
    use crate::discrete::{DiscreteCoefficients, DiscretizeSpec, discretize};
    let d = discretize(c, &DiscretizeSpec::oustaloup(req.ts, req.wc, 4))?;
    let (u_min, u_max) = m.u_limits;
    let k = DiscreteCoefficients::with_fir(d.sections, d.fir, req.ts, u_min, u_max)?;
    let spec = SimulationSpec {
        step: m.step,
        ..step_spec_over(m.plant, req.wc, check_periods(m.settling_periods))
    };
    Ok(crate::simulate::closed_loop(m.plant, &k, &spec)?.metrics)
}

/// The model a design must pass on (the gate's): the plant, and its step
/// check's size and output limits.
#[derive(Debug, Clone, Copy)]
pub struct ModelCheck<'a> {
    /// The model.
    pub plant: &'a Plant,
    /// The step the gate runs on it.
    pub step: f64,
    /// The output limits of that step.
    pub u_limits: (f64, f64),
    /// The gate's settling bound in periods of 2π/ωc (the step runs
    /// [`check_periods`] of them).
    pub settling_periods: f64,
}

/// Refuses designs whose estimate-based check fails: unstable on the
/// identified model, no crossover, or a phase margin 15° or more from the
/// specification.
fn check_prediction(p: &LoopMargins, pm_spec: f64) -> Result<()> {
    if p.stable == Some(false) {
        return Err(TuningError::Refused {
            reason: "the design is unstable on the identified model".into(),
        });
    }
    match p.phase_margin_deg {
        Some(pm) if pm > 0.0 && (pm - pm_spec).abs() < 15.0 => Ok(()),
        Some(pm) => Err(TuningError::Refused {
            reason: format!(
                "predicted phase margin {pm:.2}° (specified {pm_spec}°) on the estimated data"
            ),
        }),
        None => Err(TuningError::Refused {
            reason: "no gain crossover on the estimated data".into(),
        }),
    }
}

/// What the experiment found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ExperimentSummary {
    /// `relay`, `sine`, `step`.
    pub kind: Method,
    /// Duration (s).
    pub duration_s: f64,
    /// Samples recorded.
    pub samples: usize,
    /// Method-specific estimates.
    pub estimates: Estimates,
}

/// The closed-loop run that checks a design: a unit step over 8 periods of
/// ωc plus 5 dead times.
pub(super) fn step_spec(plant: &Plant, wc: f64) -> SimulationSpec {
    step_spec_over(plant, wc, 8.0)
}

/// [`step_spec`] over `periods` periods of 2π/ωc (plus 5 dead times).
pub(super) fn step_spec_over(plant: &Plant, wc: f64, periods: f64) -> SimulationSpec {
    SimulationSpec {
        step: 1.0,
        duration: periods * std::f64::consts::TAU / wc + 5.0 * plant.delay(),
        noise_sigma: 0.0,
        seed: 1,
    }
}

/// How many periods of 2π/ωc the gate's limited step runs for a settling
/// bound of `settling_periods`: 8, or 2 beyond a longer bound, so that a
/// step allowed to settle in N periods is run long enough to be seen to
/// settle and stay.
pub fn check_periods(settling_periods: f64) -> f64 {
    if settling_periods.is_finite() {
        (settling_periods + 2.0).max(8.0)
    } else {
        8.0
    }
}
