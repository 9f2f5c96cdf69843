//! One retune, off the loop: the request built from the axis's defaults and
//! the client's parameters (and refused if it leaves the envelope), and the
//! design job that runs on a worker thread when the experiment finishes:
//! design, check, discretise, judge the gate, write the stage's report.

use crate::config::ReadyAxis;
use crate::gate::door::{self, Candidate};
use crate::gate::{Evidence, Gate, judge};
use crate::ipc::control::TuneParams;
use crate::report;
use crate::report::stage::{FailedReport, GateRecord, StageReport, StageStatus, recorded};
use crate::supervisor::store::{self, AppliedController, ControllerEvent};
use fractune_tuning::Plant;
use fractune_tuning::autotune::{self, Finished, Method, Request};
use fractune_tuning::error::Compact;
use fractune_tuning::experiment::{Abort, Envelope};
use serde_json::Value;
use std::path::PathBuf;

/// Why a tune request is refused before anything runs: each variant carries
/// its figures and the bound it broke.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RequestError {
    /// No crossover given and none configured.
    #[error("axis `{axis}` has no tuning.wc_rad_s: give --wc")]
    NoCrossover {
        /// The axis.
        axis: String,
    },
    /// A crossover at or above half the Nyquist frequency (or not positive).
    #[error("wc {} rad/s must be positive and below half the Nyquist frequency ({max:.1} rad/s)", Compact(*wc))]
    Crossover {
        /// The crossover asked for (rad/s).
        wc: f64,
        /// Half the Nyquist frequency (rad/s).
        max: f64,
    },
    /// A phase margin outside (0, 90)°.
    #[error("pm {}° must be in (0, 90)", Compact(*pm))]
    PhaseMargin {
        /// The margin asked for (deg).
        pm: f64,
    },
    /// A zero or non-finite amplitude.
    #[error("amplitude {} must be finite and non-zero", Compact(*amplitude))]
    Amplitude {
        /// The amplitude asked for.
        amplitude: f64,
    },
    /// An amplitude above `safety.max_amplitude`.
    #[error("amplitude {} is above the envelope of axis `{axis}` (safety.max_amplitude {max})", Compact(*amplitude))]
    AboveEnvelope {
        /// The amplitude asked for.
        amplitude: f64,
        /// The axis.
        axis: String,
        /// `safety.max_amplitude`.
        max: f64,
    },
    /// The experiment's output would leave the axis's output limits.
    #[error("{what} {shown} would leave the {what} limits [{min}, {max}]")]
    OutsideLimits {
        /// `output`, or `reference` through the controller.
        what: &'static str,
        /// The output range it would span (`0.5000 ± 1`).
        shown: String,
        /// `output_min`.
        min: f64,
        /// `output_max`.
        max: f64,
    },
    /// The experiment's plan does not fit `safety.max_duration_s`.
    #[error("{0}")]
    Plan(fractune_tuning::TuningError),
    /// A step test on an axis whose experiments run through its controller.
    #[error(
        "axis `{axis}` runs its experiments through its controller (tuning.through_controller): a step test there identifies the closed loop, not the plant; use relay or sine"
    )]
    StepThroughController {
        /// The axis.
        axis: String,
    },
}

/// Why a design job staged nothing (the text goes to `failed.json`, the
/// status message and the log).
#[derive(Debug, thiserror::Error)]
pub enum DesignError {
    /// The experiment's samples could not be written (nothing else is tried).
    #[error("cannot keep the experiment's samples: {0}")]
    Samples(String),
    /// The pipeline found no design, or it fails its own check on the estimate.
    #[error("{0}")]
    Design(fractune_tuning::TuningError),
    /// The gate could not make its checks (the closed loop could not be run).
    #[error("the gate's checks: {0}")]
    Gate(String),
    /// The stage's report could not be written.
    #[error("the stage's report: {0}")]
    Report(String),
    /// No worker thread could be started for the job.
    #[error("cannot start the design job: {0}")]
    Spawn(String),
}

/// A stage file that could not be written or serialised.
fn report_error(e: &dyn std::fmt::Display) -> DesignError {
    DesignError::Report(format!("{e:#}"))
}

/// The full experiment request for `axis`, or why it is refused.
/// `(u0, y_measured, setpoint)` is the operating point now; `noise_sigma`
/// is the measurement noise the loop sees (a real drive's sets the relay
/// hysteresis, 3σ, unless configured).
pub fn request(
    axis: &ReadyAxis,
    p: &TuneParams,
    u0: f64,
    y_measured: f64,
    setpoint: f64,
    noise_sigma: f64,
) -> Result<(Request, f64, f64), RequestError> {
    let c = &axis.config;
    let t = &c.tuning;
    let method = p.method.unwrap_or(t.method);
    let wc = p
        .wc_rad_s
        .or(t.wc_rad_s)
        .ok_or_else(|| RequestError::NoCrossover {
            axis: c.name.clone(),
        })?;
    let ts = 1.0 / c.rate_hz;
    let max_wc = 0.5 * std::f64::consts::PI / ts;
    if !(wc.is_finite() && wc > 0.0 && wc < max_wc) {
        return Err(RequestError::Crossover { wc, max: max_wc });
    }
    let pm = p.pm_deg.unwrap_or(t.pm_deg);
    if !(pm > 0.0 && pm < 90.0) {
        return Err(RequestError::PhaseMargin { pm });
    }
    let s = &c.safety;
    let through = t.through_controller;
    if through && method == Method::Step {
        return Err(RequestError::StepThroughController {
            axis: c.name.clone(),
        });
    }
    let (limit, _) = t.amplitude_limit(s);
    // Through the controller the excitation is a reference offset: a tenth
    // of the deviation allowed (the loop's |T| near ωc can exceed 1).
    let default_amplitude = if through { 0.1 * limit } else { 0.5 * limit };
    let amplitude = p.amplitude.or(t.amplitude).unwrap_or(default_amplitude);
    if !(amplitude.is_finite() && amplitude != 0.0) {
        return Err(RequestError::Amplitude { amplitude });
    }
    if amplitude.abs() > limit {
        return Err(RequestError::AboveEnvelope {
            amplitude,
            axis: c.name.clone(),
            max: limit,
        });
    }
    // The experiment may move the output by max_amplitude about u0, within
    // the limits; through the controller, the reference by max_deviation
    // about the setpoint, within the setpoint limits.
    let (u0, out_min, out_max) = if through {
        (
            setpoint,
            c.setpoint_min.unwrap_or(f64::NEG_INFINITY),
            c.setpoint_max.unwrap_or(f64::INFINITY),
        )
    } else {
        (u0, c.output_min, c.output_max)
    };
    let envelope = Envelope {
        u_min: (u0 - limit).max(out_min),
        u_max: (u0 + limit).min(out_max),
        max_deviation: s.max_deviation,
        max_duration: s.max_duration_s.unwrap_or(f64::INFINITY),
    };
    // A step moves the output one way; a relay or a sine both ways.
    let (lo, hi, shown) = if method == Method::Step {
        let to = u0 + amplitude;
        (to.min(u0), to.max(u0), format!("{u0:.4} + {amplitude}"))
    } else {
        (
            u0 - amplitude.abs(),
            u0 + amplitude.abs(),
            format!("{u0:.4} ± {}", amplitude.abs()),
        )
    };
    if hi > envelope.u_max || lo < envelope.u_min {
        return Err(RequestError::OutsideLimits {
            what: if through { "reference" } else { "output" },
            shown,
            min: out_min,
            max: out_max,
        });
    }
    let noise_sigma = match c.drive {
        crate::config::DriveConfig::Sim { noise_sigma, .. } => noise_sigma,
        _ if noise_sigma.is_finite() => noise_sigma,
        _ => 0.0,
    };
    let sine_kp = t.sine_kp.or(axis
        .plant
        .as_ref()
        .and_then(|p| (p.integrators() > 0).then_some(1.0)));
    let mut req = Request {
        method,
        wc,
        pm,
        ts,
        amplitude,
        hysteresis: t.hysteresis.unwrap_or(3.0 * noise_sigma),
        envelope,
        sine_kp: if method == Method::Sine && !through {
            sine_kp
        } else {
            None
        },
        through_controller: through,
        sine_periods: t.sine_periods,
        settle_window: t.settle_window_s,
        noise_sigma,
        output_span: c.output_max - c.output_min,
    };
    // The plan: refused up front if `max_duration_s` cannot hold it; without
    // the key, the plan × 1.5 is the limit.
    match s.max_duration_s {
        Some(_) => {
            req.check_plan("safety.max_duration_s")
                .map_err(RequestError::Plan)?;
        }
        None => req.envelope.max_duration = autotune::PLAN_MARGIN * req.plan().duration_s,
    }
    // Relay and closed-loop sine work about the setpoint; open-loop tests about where y is.
    let closed = method == Method::Relay || req.sine_kp.is_some() || through;
    let y0 = if closed { setpoint } else { y_measured };
    Ok((req, u0, y0))
}

/// A design ready for `apply`.
#[derive(Debug, Clone)]
pub struct Staged {
    /// Stage id.
    pub id: u64,
    /// What will be stored when applied.
    pub applied: AppliedController,
    /// The gate's verdict.
    pub gate: Gate,
    /// The model it was checked on when the axis has none of its own (the
    /// identified model of a step test): stored with it, so that a restart
    /// can check it again.
    pub identified: Option<Plant>,
}

/// The other joint of an arm, as it stood when an experiment on this joint
/// started.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmPartner {
    /// Its axis.
    pub axis: String,
    /// Its angle then (rad).
    pub angle: f64,
    /// The controller it runs.
    pub controller: fractune_tuning::Controller,
}

/// The coupled arm a joint's design is also checked on: both joints
/// linearised at the pose the experiment started from (the off-diagonal
/// inertia included), the other joint under its running controller.
#[derive(Debug, Clone, PartialEq)]
pub struct CoupledAt {
    /// The arm's name.
    pub arm: String,
    /// Which joint the design is for (0: joint 1).
    pub joint: usize,
    /// Both joints' angles then (rad).
    pub pose: [f64; 2],
    /// The linearisation there.
    pub linear: fractune_tuning::optimize::commensurate::LinearArm,
    /// The other joint.
    pub partner: ArmPartner,
}

impl CoupledAt {
    /// The gate's check of `design` for joint [`joint`](Self::joint) on the
    /// coupled arm: stable, or refused naming the pose and the roots.
    pub fn check(&self, design: &fractune_tuning::Controller, gate: &mut Gate) {
        let mut pair = [design, &self.partner.controller];
        if self.joint == 1 {
            pair.swap(0, 1);
        }
        let name = format!(
            "stability of arm `{}` at its pose (β1 = {:.4}, β2 = {:.4} rad), coupled, `{}` under its running controller",
            self.arm, self.pose[0], self.pose[1], self.partner.axis
        );
        let found = fractune_tuning::optimize::coupled::coupled_stability(&self.linear, pair);
        let (value, failure) = match found {
            Ok(s) if s.stable => (format!("stable (distance {:.3})", s.distance), None),
            Ok(s) => (
                format!("{} root(s) in the right half-plane", s.unstable_roots),
                Some(format!(
                    "on arm `{}` linearised at its pose (β1 = {:.4}, β2 = {:.4} rad) with `{}` under its running controller, the coupled closed loop has {} root(s) in the right half-plane",
                    self.arm, self.pose[0], self.pose[1], self.partner.axis, s.unstable_roots
                )),
            ),
            Err(e) => (
                "undecided".into(),
                Some(format!(
                    "the coupled arm at its pose (β1 = {:.4}, β2 = {:.4} rad): {e}",
                    self.pose[0], self.pose[1]
                )),
            ),
        };
        gate.add_check(&name, value, "stable".into(), failure);
    }
}

/// A finished experiment to design from.
pub struct DesignJob {
    /// Stage id.
    pub id: u64,
    /// The request it ran.
    pub request: Request,
    /// The controller it ran through (`None`: it drove the output).
    pub through: Option<fractune_tuning::discrete::DiscreteCoefficients>,
    /// What it found (through a controller: the closed loop's response).
    pub finished: Finished,
    /// The plant the gate checks on (the simulated drive's, or a real
    /// drive's configured model); none: the identified model, if any.
    pub plant: Option<Plant>,
    /// What `plant` is, for the report (`simulated plant`, `configured model`).
    pub plant_source: String,
    /// The axis (gate settings).
    pub apply: crate::config::ApplyConfig,
    /// The axis's output limits.
    pub u_limits: (f64, f64),
    /// Stage directory.
    pub dir: PathBuf,
    /// The coupled arm the design is also checked on (an arm joint whose
    /// other joint runs on this daemon).
    pub coupled: Option<CoupledAt>,
}

/// Designs, verifies and writes the stage (`report.json`, `experiment.csv`,
/// SVG plots); a failure leaves `failed.json` and the samples.
pub fn run_design(job: DesignJob) -> Result<Staged, DesignError> {
    let DesignJob {
        id,
        request,
        through,
        finished,
        plant,
        plant_source,
        apply,
        u_limits,
        dir,
        coupled,
    } = job;
    // The samples first: whatever happens next, they are kept.
    if let Err(e) = report::write_samples(&dir, finished.record()) {
        return Err(DesignError::Samples(format!("{e:#}")));
    }
    let fail = |e: DesignError| {
        write_failed(
            &dir,
            &FailedReport::new(id, &e.to_string(), report::request_json(&request)),
        );
        e
    };
    // Through the controller the experiment measured the closed loop: the
    // plant's point (and slope) from it and the controller's known response.
    let finished = match &through {
        Some(c) => autotune::ThroughLoop::new(c)
            .plant_side(finished)
            .map_err(|e| fail(DesignError::Design(e)))?,
        None => finished,
    };
    let check = plant.as_ref().map(|plant| autotune::ModelCheck {
        plant,
        step: apply.check_step,
        u_limits,
        settling_periods: apply.max_settling_periods,
    });
    let design =
        autotune::design_on(&request, finished, check).map_err(|e| fail(DesignError::Design(e)))?;
    let (plant, checked_on, identified) = match (plant, &design.model) {
        (Some(p), _) => (p, plant_source.as_str(), None),
        (None, Some(m)) => (m.clone(), "identified model", Some(m.clone())),
        (None, None) => return stage_unchecked(id, &request, design, &apply, &dir, fail),
    };
    let outcome = autotune::verify_design(&request, design, &plant)
        .map_err(|e| fail(DesignError::Design(e)))?;
    // The door's checks on the model (the axis's own, else the identified
    // one, which is then the design's own prediction).
    let predicted = identified.is_none().then_some(&outcome.predicted);
    let mut gate = door::examine(
        &apply,
        (&plant, checked_on),
        &Candidate::of(&outcome.controller, request.wc, &outcome.discrete),
        predicted,
        request.noise_sigma,
        u_limits,
    )
    .map_err(|e| fail(DesignError::Gate(e)))?;
    if let Some(coupled) = &coupled {
        coupled.check(&outcome.controller, &mut gate);
    }
    let discrete =
        report::discrete_json(&outcome.discrete, request.wc).map_err(|e| fail(report_error(&e)))?;
    let stage = StageReport {
        id: Some(id),
        status: Some(StageStatus::Staged),
        method: Some(request.method),
        request: Some(report::request_json(&request)),
        gate: Some(GateRecord::of(&gate).map_err(|e| fail(report_error(&e)))?),
        checked_on: Some(Some(checked_on.to_string())),
        discrete: Some(Value::Object(discrete)),
        ..StageReport::of(&outcome).map_err(|e| fail(report_error(&e)))?
    };
    report::write(&dir, &stage, &outcome, &plant, request.pm)
        .map_err(|e| fail(report_error(&e)))?;
    Ok(Staged {
        id,
        applied: applied_of(id, &request, &outcome.controller, &outcome.discrete),
        gate,
        identified,
    })
}

fn applied_of(
    id: u64,
    request: &Request,
    controller: &fractune_tuning::Controller,
    d: &fractune_tuning::discrete::Discretization,
) -> AppliedController {
    AppliedController {
        id,
        applied_unix_s: 0.0,
        event: ControllerEvent::Apply,
        controller: controller.clone(),
        wc_rad_s: request.wc,
        ts: d.ts,
        method: d.method,
        sections: d.sections.clone(),
        fir: d.fir.clone(),
        checked_for: None,
    }
}

/// A design with no plant or model to check it on (a real drive without a
/// configured model, a one-point experiment): staged with what the data
/// predict, and the gate refuses an unknown gain margin unless allowed.
fn stage_unchecked(
    id: u64,
    request: &Request,
    design: autotune::Design,
    apply: &crate::config::ApplyConfig,
    dir: &std::path::Path,
    fail: impl Fn(DesignError) -> DesignError,
) -> Result<Staged, DesignError> {
    let gate = judge(
        apply,
        Evidence::Experiment {
            predicted: &design.predicted,
            on: None,
        },
        None,
        None,
    );
    let discrete = crate::report::discrete_json(&design.discrete, request.wc)
        .map_err(|e| fail(report_error(&e)))?;
    let stage = StageReport {
        id: Some(id),
        status: Some(StageStatus::Staged),
        method: Some(request.method),
        request: Some(report::request_json(request)),
        gate: Some(GateRecord::of(&gate).map_err(|e| fail(report_error(&e)))?),
        checked_on: Some(None),
        discrete: Some(Value::Object(discrete)),
        experiment: Some(recorded(&design.experiment).map_err(|e| fail(report_error(&e)))?),
        controller: Some(design.controller.clone()),
        predicted: Some(recorded(&design.predicted).map_err(|e| fail(report_error(&e)))?),
        relaxed: recorded(&design.relaxed).map_err(|e| fail(report_error(&e)))?,
        warnings: design.warnings.clone(),
        ..StageReport::default()
    };
    let text = serde_json::to_string_pretty(&stage).map_err(|e| fail(report_error(&e)))?;
    store::write_atomic(&dir.join("report.json"), text.as_bytes())
        .map_err(|e| fail(report_error(&e)))?;
    report::html::write(dir).map_err(|e| fail(report_error(&e)))?;
    Ok(Staged {
        id,
        applied: applied_of(id, request, &design.controller, &design.discrete),
        gate,
        identified: None,
    })
}

/// Records an aborted experiment: `failed.json` (reason) and its samples.
pub fn record_abort(
    id: u64,
    request: &Request,
    abort: Option<&Abort>,
    fault: bool,
    because: Option<&str>,
    dir: &std::path::Path,
) -> String {
    let message = match abort {
        _ if fault => "experiment aborted: the axis went to its safe state".to_string(),
        None if because.is_some() => {
            format!("experiment aborted: {}", because.unwrap_or_default())
        }
        Some(a) => {
            let reason = serde_json::to_value(&a.reason).unwrap_or(Value::Null);
            format!(
                "experiment aborted at t = {:.3} s after {} samples: {reason}",
                a.at,
                a.record.len()
            )
        }
        None => "experiment aborted on request".to_string(),
    };
    if let Some(a) = abort {
        let _ = report::write_samples(dir, &a.record);
    }
    write_failed(
        dir,
        &FailedReport::new(id, &message, report::request_json(request)),
    );
    message
}

/// Writes `failed.json` and the stage's page (best effort: the failure
/// itself is what the caller reports).
fn write_failed(dir: &std::path::Path, failed: &FailedReport) {
    if let Ok(text) = serde_json::to_string(failed) {
        let _ = store::write_atomic(&dir.join("failed.json"), text.as_bytes());
    }
    let _ = report::html::write(dir);
}
