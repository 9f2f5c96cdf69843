//! The autotune pipeline: experiment (a sans-IO state machine) → estimate →
//! design → check on the estimate → discretise at the loop rate → verify on
//! the true plant. `fractune autotune` drives the experiment against a
//! simulated axis ([`drive`]); the daemon runs the same state machines in its
//! loops against live drives and the rest of the pipeline on a worker thread.

pub mod plot;
pub mod report;

use anyhow::{Context, Result, anyhow, bail};
use fractune_drivers::sim::SimulatedAxis;
use fractune_tuning::TuningError;
use fractune_tuning::design::{
    AfopiSpec, FoKcSpec, PidType, Relaxation, RelayFopidSpec, afopi, astrom_hagglund_pi,
    flat_fo_pi, fo_kc, relay_fopid, simc, ziegler_nichols,
};
use fractune_tuning::discrete::auto::{self, LoopCheck};
use fractune_tuning::discrete::{DiscreteCoefficients, Discretization};
use fractune_tuning::experiment::{
    Abort, Envelope, Experiment, Progress, Record, RelaySearch, RelaySearchResult,
    RelaySearchSettings, RelaySettings, SineMode, SineResult, SineSettings, SineTest, Step,
    StepSettings, StepTest, StepTestResult,
};
use fractune_tuning::frequency::{FrequencyResponse, phase_slope};
use fractune_tuning::identify::{Identification, IdentifyOptions, identify};
use fractune_tuning::simulate::{SimulationSpec, StepMetrics, closed_loop};
use fractune_tuning::{Controller, MarginOptions, Plant, analyze};
use num_complex::Complex64;
use serde::{Deserialize, Serialize};

/// Which experiment (and so which design method) to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// Relay search → Monje–Vinagre PI^λD^μ (baseline: Ziegler–Nichols PID).
    Relay,
    /// Sine test → FO-KC FO-PI (baseline: Åström–Hägglund PI).
    Sine,
    /// Step test → identification → AFOPI FO-PI (baseline: SIMC).
    Step,
}

/// What the user asked for.
#[derive(Debug, Clone, Copy)]
pub struct Request {
    /// Experiment and design method.
    pub method: Method,
    /// Crossover (rad/s).
    pub wc: f64,
    /// Phase margin (deg).
    pub pm: f64,
    /// Loop (and experiment) sampling period (s).
    pub ts: f64,
    /// Excitation: relay amplitude, sine amplitude or step size.
    pub amplitude: f64,
    /// Relay hysteresis (output units).
    pub hysteresis: f64,
    /// Experiment limits.
    pub envelope: Envelope,
    /// Sine test in closed loop around this P gain (`None`: open loop).
    pub sine_kp: Option<f64>,
    /// Whole periods of the sine test.
    pub sine_periods: usize,
    /// Trailing flat window that ends a step test (s).
    pub settle_window: f64,
    /// Measurement noise σ the loop sees (0: none measured).
    pub noise_sigma: f64,
    /// The output range `u_max − u_min` of the axis.
    pub output_span: f64,
}

/// The step test's baseline before the step (s).
pub const STEP_BASELINE_S: f64 = 0.5;

/// A practical controller's noise gain: measurement noise σ times the
/// controller's high-frequency gain may move the output by at most this share
/// of the output span.
pub const NOISE_SHARE: f64 = 0.05;
/// … and its high-frequency gain is at most this many times its gain at ωc
/// (a derivative filter N of 20, the top of the usual 2-20), whatever the noise.
pub const HF_RATIO: f64 = 20.0;

/// The relay search's budget in periods of ωc (it takes 14-18 on the papers'
/// plants: `tuning/tests/experiments`).
pub const RELAY_PLAN_PERIODS: f64 = 20.0;
/// A planned experiment may run this much longer than its plan before the
/// envelope stops it (the default `max_duration` is the plan times this).
pub const PLAN_MARGIN: f64 = 1.5;

/// How long an experiment is expected to take, known before it starts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Plan {
    /// Expected duration (s).
    pub duration_s: f64,
    /// How it was reckoned, in words.
    #[serde(skip)]
    pub basis: &'static str,
}

impl Request {
    /// The experiment's plan from ωc (relay, sine) or the step test's
    /// settling estimate: relay [`RELAY_PLAN_PERIODS`] periods of ωc; sine
    /// `sine_periods` periods; step: the baseline, then the step up and the
    /// return each settling in `max(settle_window, 10/ωc)` (a plant whose
    /// loop crosses over at ωc settles open loop within ~10/ωc) plus a settle
    /// window.
    pub fn plan(&self) -> Plan {
        let period = 2.0 * std::f64::consts::PI / self.wc;
        match self.method {
            Method::Relay => Plan {
                duration_s: RELAY_PLAN_PERIODS * period,
                basis: "relay search: 20 periods of ωc",
            },
            Method::Sine => Plan {
                duration_s: self.sine_periods as f64 * period,
                basis: "sine test: sine_periods periods of ωc",
            },
            Method::Step => {
                let settle = self.settle_window.max(10.0 / self.wc) + self.settle_window;
                Plan {
                    duration_s: STEP_BASELINE_S + 2.0 * settle,
                    basis: "step test: baseline, step up and return, each max(settle window, 10/ωc) + a settle window",
                }
            }
        }
    }

    /// Refuses an envelope whose `max_duration` cannot hold the plan, with
    /// the figures (`what` names the limit for the user: a flag or a key).
    pub fn check_plan(&self, what: &str) -> Result<Plan> {
        let plan = self.plan();
        if self.envelope.max_duration < plan.duration_s {
            let method = match self.method {
                Method::Relay => "relay",
                Method::Sine => "sine",
                Method::Step => "step",
            };
            bail!(
                "the {method} experiment needs ≈ {:.0} s at ωc = {} rad/s ({}); {what} is {}",
                plan.duration_s,
                self.wc,
                plan.basis,
                self.envelope.max_duration
            );
        }
        Ok(plan)
    }

    /// The largest high-frequency gain a design may have (see
    /// [`NOISE_SHARE`], [`HF_RATIO`]) where the controller's gain at ωc is
    /// `gain_at_wc` (`1/|G(jωc)|` for a design that puts |L(jωc)| = 1).
    pub fn max_hf_gain(&self, gain_at_wc: f64) -> f64 {
        let by_noise = if self.noise_sigma > 0.0 {
            NOISE_SHARE * self.output_span / self.noise_sigma
        } else {
            f64::INFINITY
        };
        by_noise.min(HF_RATIO * gain_at_wc)
    }
}

/// Margins of a loop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LoopMargins {
    /// Phase margin (deg).
    pub phase_margin_deg: Option<f64>,
    /// Gain crossover (rad/s).
    pub gain_crossover: Option<f64>,
    /// Gain margin (dB): how far the loop gain may rise, over the phase
    /// crossovers with `|L| < 1` (the convention of
    /// [`fractune_tuning::margins`]); `+∞` without one (JSON `"infinite"`),
    /// `None` when unknown (a one-point design without a model).
    #[serde(serialize_with = "opt_margin_db")]
    pub gain_margin_db: Option<f64>,
    /// Gain decrease margin (dB): how far it may fall, over the phase
    /// crossovers with `|L| > 1` (a conditionally stable loop); same encoding.
    #[serde(serialize_with = "opt_margin_db")]
    pub gain_decrease_margin_db: Option<f64>,
    /// Closed-loop stable (with a model only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stable: Option<bool>,
    /// `|L(jωc)|` when only the measured point is known.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub loop_magnitude_at_wc: Option<f64>,
}

/// A controller checked on the true plant.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Verified {
    /// Margins on the true plant.
    #[serde(flatten)]
    pub margins: LoopMargins,
    /// Step metrics of the discrete loop on the true plant.
    pub step: StepMetrics,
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
    pub estimates: serde_json::Value,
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

/// Drives `exp` against `axis` until it finishes (or `max_samples`).
pub fn drive<E: Experiment>(
    exp: &mut E,
    axis: &mut SimulatedAxis,
    max_samples: usize,
    progress: &mut dyn FnMut(f64, Progress),
) -> Result<E::Result> {
    for k in 0..max_samples {
        let t = axis.time();
        if k % 1000 == 0 {
            progress(t, exp.progress());
        }
        let y = axis.measure();
        match exp.step(t, y) {
            Step::Output(u) => axis.apply(u),
            Step::Done(r) => {
                axis.apply(exp.safe_output());
                return Ok(r);
            }
            Step::Aborted(a) => {
                axis.apply(exp.safe_output());
                return Err(abort_error(&a));
            }
        }
    }
    bail!("experiment still running after {max_samples} samples")
}

fn abort_error(a: &Abort) -> anyhow::Error {
    let reason = serde_json::to_value(&a.reason)
        .map(|v| v.to_string())
        .unwrap_or_else(|_| format!("{:?}", a.reason));
    anyhow!(
        "experiment aborted at t = {:.4} s after {} samples: {reason}",
        a.at,
        a.record.len()
    )
}

/// A margin in dB as JSON: the number, `"infinite"` (no crossover of that
/// kind; never `null`), or `null` only when it is unknown.
pub fn margin_value(v: Option<f64>) -> serde_json::Value {
    match v {
        Some(x) if x.is_finite() => serde_json::json!(x),
        Some(x) if x > 0.0 => serde_json::json!("infinite"),
        Some(_) => serde_json::json!("-infinite"),
        None => serde_json::Value::Null,
    }
}

/// A margin for people: `21.35 dB`, `infinite`, or `unknown`.
pub fn margin_text(v: Option<f64>) -> String {
    v.map_or_else(|| "unknown".into(), fractune_tuning::margins::margin_text)
}

/// Serialises an optional margin as [`margin_value`] does.
pub fn opt_margin_db<S: serde::Serializer>(
    v: &Option<f64>,
    s: S,
) -> std::result::Result<S::Ok, S::Error> {
    serde::Serialize::serialize(&margin_value(*v), s)
}

fn margins_on(plant: &Plant, c: &Controller, wc: f64) -> Result<LoopMargins> {
    let an = analyze(plant, c, &MarginOptions::around(wc, 3.0))?;
    Ok(LoopMargins {
        phase_margin_deg: an.margins.phase_margin_deg,
        gain_crossover: an.margins.gain_crossover,
        gain_margin_db: Some(an.margins.gain_margin_db),
        gain_decrease_margin_db: Some(an.margins.gain_decrease_margin_db),
        stable: Some(an.stable),
        loop_magnitude_at_wc: None,
    })
}

/// Margins known from one measured point: `L(jωc) = C(jωc)·P̂(jωc)`.
fn margins_at_point(c: &Controller, p: Complex64, wc: f64) -> LoopMargins {
    let l = c.response(wc) * p;
    LoopMargins {
        phase_margin_deg: Some(180.0 + l.arg().to_degrees()),
        gain_crossover: Some(wc),
        gain_margin_db: None,
        gain_decrease_margin_db: None,
        stable: None,
        loop_magnitude_at_wc: Some(l.norm()),
    }
}

/// The unit-step run of `d` on `plant` (no output limits).
pub fn step_run(
    plant: &Plant,
    d: &Discretization,
    wc: f64,
) -> Result<fractune_tuning::simulate::Trace> {
    let coeffs = DiscreteCoefficients::with_fir(
        d.sections.clone(),
        d.fir.clone(),
        d.ts,
        f64::NEG_INFINITY,
        f64::INFINITY,
    )?;
    Ok(closed_loop(plant, &coeffs, &step_spec(plant, wc))?)
}

/// Step metrics of `d` on `plant` for a step of `step` with the output
/// clamped to `[u_min, u_max]` (what the loop will really do, saturation and
/// anti-windup included).
pub fn limited_step(
    plant: &Plant,
    d: &Discretization,
    wc: f64,
    step: f64,
    (u_min, u_max): (f64, f64),
) -> Result<StepMetrics> {
    let coeffs =
        DiscreteCoefficients::with_fir(d.sections.clone(), d.fir.clone(), d.ts, u_min, u_max)?;
    let spec = SimulationSpec {
        step,
        ..step_spec(plant, wc)
    };
    Ok(closed_loop(plant, &coeffs, &spec)?.metrics)
}

/// Step metrics of `d` on `plant` for a unit step.
fn step_on(plant: &Plant, d: &Discretization, wc: f64) -> Result<StepMetrics> {
    Ok(step_run(plant, d, wc)?.metrics)
}

fn step_spec(plant: &Plant, wc: f64) -> SimulationSpec {
    SimulationSpec {
        step: 1.0,
        duration: 8.0 * std::f64::consts::TAU / wc + 5.0 * plant.delay(),
        noise_sigma: 0.0,
        seed: 1,
    }
}

/// Discretises at the loop rate (`auto`), checking the loop on `model` when known.
fn discretise(c: &Controller, ts: f64, wc: f64, model: Option<&Plant>) -> Result<Discretization> {
    let check = model.map(|p| LoopCheck {
        plant: p,
        u_limits: (f64::NEG_INFINITY, f64::INFINITY),
        run: step_spec(p, wc),
    });
    Ok(auto::select(c, ts, wc, check)?.chosen)
}

fn verify(truth: &Plant, c: &Controller, ts: f64, wc: f64) -> Result<(Verified, Discretization)> {
    let d = discretise(c, ts, wc, None)?;
    let margins = margins_on(truth, c, wc)?;
    let step = step_on(truth, &d, wc)?;
    Ok((Verified { margins, step }, d))
}

/// Refuses designs whose estimate-based check fails.
fn check_prediction(p: &LoopMargins, pm_spec: f64) -> Result<()> {
    if p.stable == Some(false) {
        bail!("refused: the design is unstable on the identified model");
    }
    match p.phase_margin_deg {
        Some(pm) if pm > 0.0 && (pm - pm_spec).abs() < 15.0 => Ok(()),
        Some(pm) => bail!(
            "refused: predicted phase margin {pm:.2}° (specified {pm_spec}°) on the estimated data"
        ),
        None => bail!("refused: no gain crossover on the estimated data"),
    }
}

/// One of the three experiments, ready to be fed samples (by [`drive`]
/// offline, or by the daemon's loop thread in place of the controller).
#[derive(Debug, Clone)]
// The loop holds it boxed; the variants' sizes do not matter.
#[allow(clippy::large_enum_variant)]
pub enum Running {
    /// Relay search (`relay-autotuning-fo-pid` section 3).
    Relay(RelaySearch),
    /// Sine test (`fo-kc-autotuning-ur10` section 3).
    Sine(SineTest),
    /// Step test (`afopi-step-identification` section 2).
    Step(StepTest),
}

/// What a finished experiment found.
#[derive(Debug, Clone)]
pub enum Finished {
    /// Relay search result.
    Relay(RelaySearchResult),
    /// Sine test result.
    Sine(SineResult),
    /// Step test result.
    Step(StepTestResult),
}

impl Running {
    /// The experiment of `req` around the operating point `(u0, y0)`: the
    /// output it holds and the measurement it oscillates or steps about.
    pub fn start(req: &Request, u0: f64, y0: f64) -> Result<Self> {
        Ok(match req.method {
            Method::Relay => {
                let relay = RelaySettings {
                    hysteresis: req.hysteresis,
                    ..RelaySettings::new(u0, y0, req.amplitude, req.envelope)
                };
                Running::Relay(RelaySearch::new(RelaySearchSettings::new(relay, req.wc))?)
            }
            Method::Sine => Running::Sine(SineTest::new(SineSettings {
                u0,
                y0,
                amplitude: req.amplitude,
                omega: req.wc,
                mode: req
                    .sine_kp
                    .map_or(SineMode::Open, |kp| SineMode::Closed { kp }),
                periods: req.sine_periods,
                measure_periods: (req.sine_periods / 2).max(2),
                envelope: req.envelope,
            })?),
            Method::Step => Running::Step(StepTest::new(StepSettings {
                u0,
                y0,
                step: req.amplitude,
                pre_step: STEP_BASELINE_S,
                settle_window: req.settle_window,
                min_duration: req.settle_window,
                settle_timeout: req.envelope.max_duration,
                envelope: req.envelope,
                // A controller takes over at the end (live): hand the plant
                // back at its operating point, not one step away.
                return_to_start: true,
            })?),
        })
    }
}

impl Finished {
    /// The experiment's samples.
    pub fn record(&self) -> &Record {
        match self {
            Finished::Relay(r) => &r.record,
            Finished::Sine(r) => &r.record,
            Finished::Step(r) => &r.record,
        }
    }
}

impl Experiment for Running {
    type Result = Finished;

    #[inline]
    fn step(&mut self, t: f64, y: f64) -> Step<Finished> {
        fn map<R>(s: Step<R>, f: impl FnOnce(R) -> Finished) -> Step<Finished> {
            match s {
                Step::Output(u) => Step::Output(u),
                Step::Done(r) => Step::Done(f(r)),
                Step::Aborted(a) => Step::Aborted(a),
            }
        }
        match self {
            Running::Relay(e) => map(e.step(t, y), Finished::Relay),
            Running::Sine(e) => map(e.step(t, y), Finished::Sine),
            Running::Step(e) => map(e.step(t, y), Finished::Step),
        }
    }

    fn safe_output(&self) -> f64 {
        match self {
            Running::Relay(e) => e.safe_output(),
            Running::Sine(e) => e.safe_output(),
            Running::Step(e) => e.safe_output(),
        }
    }

    fn reserve(&mut self, samples: usize) {
        match self {
            Running::Relay(e) => e.reserve(samples),
            Running::Sine(e) => e.reserve(samples),
            Running::Step(e) => e.reserve(samples),
        }
    }

    fn progress(&self) -> Progress {
        match self {
            Running::Relay(e) => e.progress(),
            Running::Sine(e) => e.progress(),
            Running::Step(e) => e.progress(),
        }
    }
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

/// The design on an identified model: AFOPI (afopi eq. 18-24); where no
/// FO-PI stabilises the loop at ωc, the relay method's PI^λD^μ on the
/// model's point and exact phase slope, checked stable on the model. When
/// neither exists the error names the highest ωc at which AFOPI has a
/// stabilising FO-PI for the same PM.
fn model_design(model: &Plant, req: &Request, relaxed: &mut Vec<Relaxation>) -> Result<Controller> {
    let afopi_error = match afopi(model, &AfopiSpec::new(req.wc, req.pm)) {
        Ok(d) => return Ok(d.controller),
        Err(e @ (TuningError::Infeasible { .. } | TuningError::NoStabilisingSolution { .. })) => e,
        Err(e) => return Err(e.into()),
    };
    let g = model.response(req.wc);
    let spec = RelayFopidSpec {
        max_hf_gain: req.max_hf_gain(1.0 / g.norm()),
        ..RelayFopidSpec::new(req.wc, req.pm, g, phase_slope(g, model.derivative(req.wc)))
    };
    if let Ok(d) = relay_fopid(&spec)
        && margins_on(model, &d.controller, req.wc)?.stable == Some(true)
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
    match highest {
        Some(w) => bail!(
            "no controller meets PM {}° at ωc = {} rad/s on the identified model ({afopi_error}; the relay method's PI^λD^μ is not stable there either): the highest ωc with a stabilising FO-PI at this PM is {w:.4} rad/s",
            req.pm,
            req.wc
        ),
        None => bail!(
            "no controller meets PM {}° at ωc = {} rad/s on the identified model ({afopi_error}), nor at any ωc down to {:.4} rad/s",
            req.pm,
            req.wc,
            req.wc * 0.95f64.powi(90)
        ),
    }
}

/// Estimates, designs, checks on the estimate and discretises at `req.ts`.
pub fn design(req: &Request, finished: Finished) -> Result<Design> {
    let mut warnings = Vec::new();
    let mut relaxed = Vec::new();
    let (estimates, controller, predicted, baseline, model, record) = match finished {
        Finished::Relay(r) => {
            let spec = RelayFopidSpec {
                max_hf_gain: req.max_hf_gain(1.0 / r.plant_point().norm()),
                ..RelayFopidSpec::new(req.wc, req.pm, r.plant_point(), r.phase_slope)
            };
            let controller = match relay_fopid(&spec) {
                Ok(design) => {
                    relaxed.extend(design.relaxed.iter().cloned());
                    design.controller
                }
                // The relay point supports an FO-PI where it admits no PI^λD^μ.
                Err(TuningError::Infeasible { reason, .. }) => {
                    let fo_pi = flat_fo_pi(req.wc, req.pm, r.plant_point(), r.phase_slope)
                        .with_context(|| {
                            format!(
                                "no PI^λD^μ for the relay point ({reason}), and no FO-PI either"
                            )
                        })?;
                    relaxed.push(Relaxation {
                        what: "method",
                        detail: format!(
                            "FO-PI at the relay point (flat-phase order, loop phase slope {:.4} left of the plant's {:.4}): the relay method has no PI^λD^μ here ({reason})",
                            fo_pi.residual_phase_slope, fo_pi.plant_phase_slope
                        ),
                    });
                    fo_pi.controller
                }
                Err(e) => return Err(e.into()),
            };
            let predicted = margins_at_point(&controller, r.plant_point(), req.wc);
            let zn = ziegler_nichols(r.ultimate[0], r.ultimate[1], PidType::Pid, 10.0)?;
            let estimates = serde_json::json!({
                "plant_response": r.plant_response,
                "phase_slope": r.phase_slope,
                "omega": r.tests[r.at_target].omega,
                "theta": r.tests[r.at_target].theta,
                "ultimate": {"ku": r.ultimate[0], "tu": r.ultimate[1]},
                "tests": r.tests,
            });
            (
                estimates,
                controller,
                predicted,
                Some(("ziegler-nichols", zn)),
                None,
                r.record,
            )
        }
        Finished::Sine(r) => {
            let controller = match fo_kc(&FoKcSpec::new(req.wc, req.pm, r.response(), r.slope())) {
                Ok(design) => {
                    relaxed.extend(design.relaxed.iter().cloned());
                    design.controller
                }
                // A point that needs phase lead has no FO-PI: the relay
                // method's PI^λD^μ on the same point and phase slope.
                Err(TuningError::Infeasible { reason, .. }) => {
                    let slope = phase_slope(r.response(), r.slope());
                    let spec = RelayFopidSpec {
                        max_hf_gain: req.max_hf_gain(1.0 / r.response().norm()),
                        ..RelayFopidSpec::new(req.wc, req.pm, r.response(), slope)
                    };
                    let design = relay_fopid(&spec).with_context(|| {
                        format!(
                            "no FO-PI by FO-KC for the sine point ({reason}), and no PI^λD^μ either"
                        )
                    })?;
                    relaxed.push(Relaxation {
                        what: "method",
                        detail: format!(
                            "PI^λD^μ (relay method) on the sine test's point: FO-KC has no FO-PI here ({reason})"
                        ),
                    });
                    relaxed.extend(design.relaxed.iter().cloned());
                    design.controller
                }
                Err(e) => return Err(e.into()),
            };
            let predicted = margins_at_point(&controller, r.response(), req.wc);
            // The baseline is a comparison, not a precondition: a point that
            // needs lead has no PI either.
            let pi = astrom_hagglund_pi(r.response(), req.wc, req.pm).ok();
            let estimates = serde_json::json!({
                "plant_response": r.plant_response,
                "plant_slope": r.plant_slope,
                "omega": r.omega,
                "mode": req.sine_kp.map_or(SineMode::Open, |kp| SineMode::Closed { kp }),
            });
            (
                estimates,
                controller,
                predicted,
                pi.map(|pi| ("astrom-hagglund-pi", pi)),
                None,
                r.record,
            )
        }
        Finished::Step(r) => {
            let id: Identification = identify(
                &r.record.t,
                &r.record.u,
                &r.record.y,
                &IdentifyOptions::default(),
            )
            .context("identification of the step record")?;
            warnings.extend(id.quality.warnings.iter().cloned());
            let model = Plant::new(id.plant_spec())?;
            let controller = model_design(&model, req, &mut relaxed)?;
            let predicted = margins_on(&model, &controller, req.wc)?;
            let baseline = simc(&model, None, 10.0).ok().map(|c| ("simc", c));
            let estimates = serde_json::json!({
                "model": id.plant_spec(),
                "method": id.method,
                "mse": id.mse,
                "r2": id.r2,
                "quality": id.quality,
                "settled_after": r.settled_after,
            });
            (
                estimates,
                controller,
                predicted,
                baseline,
                Some(model),
                r.record,
            )
        }
    };
    check_prediction(&predicted, req.pm)?;
    for r in &relaxed {
        warnings.push(format!("relaxed {}: {}", r.what, r.detail));
    }
    let discrete = discretise(&controller, req.ts, req.wc, model.as_ref())?;
    Ok(Design {
        experiment: ExperimentSummary {
            kind: req.method,
            duration_s: record.duration(),
            samples: record.len(),
            estimates,
        },
        controller,
        predicted,
        discrete,
        baseline,
        model,
        relaxed,
        warnings,
        record,
    })
}

/// Checks a design on `truth` (the simulated plant): margins, the discrete
/// loop's step, and the integer baseline verified the same way.
pub fn verify_design(req: &Request, d: Design, truth: &Plant) -> Result<Outcome> {
    let mut warnings = d.warnings;
    let margins = margins_on(truth, &d.controller, req.wc)?;
    let step = step_on(truth, &d.discrete, req.wc).with_context(|| {
        format!(
            "the discrete {:?} loop of {:?} on the true plant (PM {:?}° there, stable {:?}; {:?} order {} at {} s)",
            d.discrete.method, d.controller, margins.phase_margin_deg, margins.stable, d.discrete.method, d.discrete.order, d.discrete.ts
        )
    })?;
    if margins.stable == Some(false) {
        warnings.push("the design is unstable on the true plant: do not apply".into());
    }
    let baseline = match d.baseline {
        Some((rule, c)) => match verify(truth, &c, req.ts, req.wc) {
            Ok((verified, _)) => Some(Baseline {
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

/// Runs one autotune on `truth` (simulated as `axis`, from rest);
/// `progress` sees the simulated time and the experiment's progress.
pub fn autotune(
    req: &Request,
    truth: &Plant,
    axis: &mut SimulatedAxis,
    progress: &mut dyn FnMut(f64, Progress),
) -> Result<Outcome> {
    let max_samples = (req.envelope.max_duration / req.ts).ceil() as usize + 10;
    let mut running = Running::start(req, 0.0, 0.0)?;
    let finished = drive(&mut running, axis, max_samples, progress)?;
    verify_design(req, design(req, finished)?, truth)
}

/// Overshoot (%) of the discrete loops of `c` on `truth` with its gain scaled by each of `gains`.
pub fn overshoot_over_gains(
    truth: &Plant,
    c: &Controller,
    ts: f64,
    wc: f64,
    gains: &[f64],
) -> Result<Vec<f64>> {
    let d = discretise(c, ts, wc, None)?;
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
            Ok(step_on(&scaled, &d, wc)?.overshoot_pct)
        })
        .collect()
}
