//! One retune of one axis, as one state machine.
//!
//! [`Retune`] holds everything a retune touches: where it stands
//! ([`State`], each state carrying its data), the controller the loop runs
//! and its rollback target ([`Controllers`]), what last happened to them
//! ([`Outcome`]), the stage ids and the axis's store. Its transitions are
//! methods, called by the supervisor's dispatch (`supervisor::answer` for
//! requests, `AxisControl::on_event` for loop events) and tested here
//! without a daemon:
//!
//! ```text
//!            start            on_experiment_done        on_design(Ok)
//!   Idle ───────────▶ Running ──────────────────▶ Designing ─────────▶ Staged
//!    ▲ ▲                │ on_experiment_aborted      │ on_design(Err)    │ apply
//!    │ │                ▼                            ▼                   ▼
//!    │ │             Failed ◀────────────────────────┘               Installing
//!    │ │                                                   on_installed │ (window)
//!    │ └─────────────── on_validated / on_rolled_back ◀── Validating ◀──┘
//!    └────────────────────── on_installed (no window) ────────────────────┘
//! ```
//!
//! A fault while installing puts the stage back (`Staged`), a fault while
//! validating ends the window (`Idle`); a tune from `Idle`, `Staged` or
//! `Failed` starts over. Commands go to the loop through a [`LoopPort`]; a
//! command the loop does not take leaves the state as it was.

mod job;
#[cfg(test)]
mod tests;

pub use job::{
    ArmPartner, CoupledAt, DesignError, DesignJob, RequestError, Staged, record_abort, request,
    run_design,
};

use super::refusal::{NotStaged, Refusal};
use super::restore::{checked_for, coefficients_of};
use super::store::{self, AppliedController, ControllerEvent, Store};
use crate::config::ReadyAxis;
use crate::gate::door::Standing;
use crate::ipc::Notice;
use crate::ipc::control::{Outcome as WireOutcome, RetuneState, TuneParams};
use crate::present::margin_text;
use crate::report::validation::Trace;
use crate::rt::command::{Active, Command, RollbackReason, Validation};
use fractune_tuning::autotune::{AnyExperiment, Finished, Request};
use fractune_tuning::experiment::{Abort, Experiment};
use std::path::PathBuf;
use std::sync::mpsc::{SyncSender, TrySendError};
use std::time::Instant;

/// Where commands to the loop go.
pub trait LoopPort {
    /// Queues `command`; a full or closed queue hands it back.
    fn send(&mut self, command: Command) -> Result<(), Command>;
}

impl LoopPort for SyncSender<Command> {
    fn send(&mut self, command: Command) -> Result<(), Command> {
        self.try_send(command).map_err(|e| match e {
            TrySendError::Full(c) | TrySendError::Disconnected(c) => c,
        })
    }
}

/// Where an axis's retune stands.
#[derive(Debug)]
pub enum State {
    /// Nothing runs, nothing is staged.
    Idle,
    /// The loop runs experiment `id` in place of the controller.
    Running {
        /// Stage id.
        id: u64,
        /// What it runs.
        request: Box<Request>,
        /// The controller it runs through (`tuning.through_controller`),
        /// whose response turns the measured closed loop into the plant.
        through: Option<Box<fractune_tuning::discrete::DiscreteCoefficients>>,
        /// The model the design is checked on, when it depends on where the
        /// experiment started (an arm joint: linearised at the pose then),
        /// and how the gate names it.
        model: Option<Box<(fractune_tuning::Plant, String)>>,
        /// The coupled arm at the pose then, when the other joint runs here.
        coupled: Option<Box<CoupledAt>>,
        /// When it was requested.
        started: Instant,
    },
    /// The experiment finished; a worker designs from it.
    Designing {
        /// Stage id.
        id: u64,
        /// When the retune was requested.
        started: Instant,
    },
    /// A design waits for `apply` (whether the gate passed it is in it).
    Staged(Box<Staged>),
    /// An apply was sent to the loop and is not confirmed yet.
    Installing(Box<Staged>),
    /// The applied controller runs its validation window.
    Validating(ValidationWindow),
    /// The last retune failed.
    Failed {
        /// Stage id.
        id: u64,
        /// Why.
        message: String,
    },
}

/// A validation window running after an apply: what the loop did in it.
#[derive(Debug)]
pub struct ValidationWindow {
    /// The applied controller's id.
    pub id: u64,
    /// When it was installed.
    pub start: Instant,
    /// y, setpoint and u sampled each supervisor cycle, for the page.
    pub trace: Trace,
}

/// What last happened to an axis's controller, and to which.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Outcome {
    /// What happened.
    pub code: WireOutcome,
    /// The controller (retune) id it is about.
    pub id: u64,
}

/// How the validation windows of an axis's applies ended.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Validations {
    /// Applied controllers that passed their window.
    pub passed: u64,
    /// Applied controllers the window rolled back.
    pub rolled_back: u64,
}

/// The controller the loop runs, its rollback target, and what a restart runs.
#[derive(Debug, Clone)]
pub struct Controllers {
    /// The controller the loop runs (as stored).
    pub current: AppliedController,
    /// How it got through the door.
    pub standing: Standing,
    /// The loop's rollback target, and how it got through the door.
    pub previous: Option<(AppliedController, Standing)>,
    /// The id a restart would run now (what `applied.json` holds).
    pub persisted_id: u64,
    /// The controller the loop runs is on disk (a restart runs it).
    pub persisted: bool,
}

/// What the loop sees of an axis when a tune is asked for.
#[derive(Debug, Clone, Copy)]
pub struct OperatingPoint {
    /// Mean output over the last second.
    pub mean_output: f64,
    /// Mean |e| over the last second.
    pub mean_abs_error: f64,
    /// Latest measurement.
    pub measurement: f64,
    /// Setpoint.
    pub setpoint: f64,
    /// Measurement noise the loop estimates (σ).
    pub noise_sigma: f64,
    /// The loop is settled ([`crate::rt::AxisShared::settled`]).
    pub settled: bool,
    /// The loop runs its controller (not an experiment, not the safe state).
    pub controller_running: bool,
    /// The loop's own validation flag is up.
    pub validating: bool,
    /// The loop follows a setpoint stream.
    pub following: bool,
}

/// The retune's part of a status reply.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RetuneView {
    /// Where the retune stands on the wire.
    pub code: RetuneState,
    /// The stage it is about (0: none).
    pub stage_id: u64,
    /// Seconds the running experiment has run.
    pub elapsed_s: f64,
    /// The staged design's phase margin, gain margin and gain decrease
    /// margin (NaN: none).
    pub margins: (f64, f64, f64),
    /// The staged design passes the gate.
    pub gate_passed: bool,
    /// The running experiment's planned duration (NaN: none running).
    pub planned_s: f64,
}

/// One axis's retune: its state and everything its transitions change.
pub struct Retune {
    axis: ReadyAxis,
    store: Store,
    state: State,
    controllers: Controllers,
    /// The next stage id (`None`: every id up to [`store::MAX_STAGE_ID`] is used).
    next_id: Option<u64>,
    outcome: Outcome,
    validations: Validations,
    /// How long the last retune took, request to stage or failure (s).
    last_retune_s: Option<f64>,
    /// Directory of the newest stage (for `report`).
    last_stage: Option<PathBuf>,
    /// The last event, in words (`status.message` when nothing else is said).
    last_event: String,
    /// `[daemon] keep_stages`.
    keep_stages: usize,
    /// Why the supervisor aborts the running experiment (a coupled axis
    /// left its envelope): the failure names it instead of "on request".
    abort_because: Option<String>,
}

impl Retune {
    /// An idle retune of `axis` running `controllers`; `next_id` from
    /// [`Store::next_id`]; `note` what the start found (empty: nothing).
    pub fn new(
        axis: ReadyAxis,
        store: Store,
        controllers: Controllers,
        next_id: Option<u64>,
        keep_stages: usize,
        note: String,
    ) -> Self {
        Retune {
            axis,
            store,
            state: State::Idle,
            controllers,
            next_id,
            outcome: Outcome {
                code: WireOutcome::None,
                id: 0,
            },
            validations: Validations::default(),
            last_retune_s: None,
            last_stage: None,
            last_event: note,
            keep_stages,
            abort_because: None,
        }
    }

    fn name(&self) -> &str {
        &self.axis.config.name
    }

    /// The axis.
    pub fn axis(&self) -> &ReadyAxis {
        &self.axis
    }

    /// Where it stands.
    pub fn state(&self) -> &State {
        &self.state
    }

    /// The controllers the loop holds.
    pub fn controllers(&self) -> &Controllers {
        &self.controllers
    }

    /// What last happened to the controller.
    pub fn outcome(&self) -> Outcome {
        self.outcome
    }

    /// How the validation windows ended.
    pub fn validations(&self) -> Validations {
        self.validations
    }

    /// How long the last retune took (s).
    pub fn last_retune_s(&self) -> Option<f64> {
        self.last_retune_s
    }

    /// The last event, in words.
    pub fn last_event(&self) -> &str {
        &self.last_event
    }

    /// Says what happened outside a retune (a fault, a re-arm).
    pub fn note(&mut self, event: String) {
        self.last_event = event;
    }

    /// Whether an experiment owns the output (a setpoint change waits).
    pub fn experiment_running(&self) -> bool {
        matches!(self.state, State::Running { .. })
    }

    /// Starts an experiment from `params` at `at`: refused while another
    /// retune or an apply is in progress, outside the envelope, or before
    /// the loop settled.
    pub fn start(
        &mut self,
        params: &TuneParams,
        at: OperatingPoint,
        port: &mut impl LoopPort,
    ) -> Result<String, Refusal> {
        self.start_beside(params, at, None, port)
    }

    /// [`start`](Self::start) on an arm joint whose other joint, `partner`,
    /// runs on this daemon: the design will also be checked on the coupled
    /// arm at the pose both stand at now.
    pub fn start_beside(
        &mut self,
        params: &TuneParams,
        at: OperatingPoint,
        partner: Option<ArmPartner>,
        port: &mut impl LoopPort,
    ) -> Result<String, Refusal> {
        let axis = self.name().to_string();
        match &self.state {
            State::Running { id, .. } | State::Designing { id, .. } => {
                return Err(Refusal::InProgress { axis, id: *id });
            }
            State::Installing(_) | State::Validating(_) => {
                return Err(Refusal::Validating { axis });
            }
            _ if at.validating => return Err(Refusal::Validating { axis }),
            _ if !at.controller_running => return Err(Refusal::NotRunningController { axis }),
            _ if at.following => return Err(Refusal::Following { axis }),
            _ => {}
        }
        // The request is checked first: a bad --wc or --pm is the error to
        // report, not "not settled" (which waiting would never cure).
        let (request, u0, y0) = request(
            &self.axis,
            params,
            at.mean_output,
            at.measurement,
            at.setpoint,
            at.noise_sigma,
        )
        .map_err(Refusal::BadRequest)?;
        if !at.settled {
            return Err(Refusal::NotSettled {
                axis,
                mean_error: at.mean_abs_error,
                limit: self.axis.config.start_error_limit(),
            });
        }
        let mut running = AnyExperiment::start(&request, u0, y0).map_err(Refusal::Experiment)?;
        let through = if request.through_controller {
            let (coefficients, _) = coefficients_of(&self.controllers.current, &self.axis)
                .map_err(|e| {
                    Refusal::Experiment(fractune_tuning::TuningError::Invalid {
                        what: "the running controller an experiment would run through",
                        reason: e.to_string(),
                    })
                })?;
            Some(Box::new(coefficients))
        } else {
            None
        };
        running.reserve((request.envelope.max_duration / request.ts).ceil() as usize + 16);
        let Some(id) = self.next_id else {
            return Err(Refusal::IdsExhausted {
                axis,
                max: store::MAX_STAGE_ID,
            });
        };
        port.send(Command::Experiment {
            id,
            running: Box::new(running),
        })
        .map_err(|_| Refusal::LoopNotTaking { axis: axis.clone() })?;
        self.next_id = Some(id + 1).filter(|&n| n <= store::MAX_STAGE_ID);
        let message = format!(
            "retune #{id} of `{axis}` started: {:?} at ωc {} rad/s, PM {}°, amplitude {} about u0 {:.4}",
            request.method, request.wc, request.pm, request.amplitude, u0
        );
        tracing::info!(
            axis = axis.as_str(),
            retune_id = id,
            event = "tune-started",
            "axis {axis}: {message}"
        );
        self.last_event = message.clone();
        self.abort_because = None;
        self.state = State::Running {
            id,
            request: Box::new(request),
            through,
            model: self.model_at(at.measurement).map(Box::new),
            coupled: partner
                .and_then(|p| self.coupled_at(at.measurement, p))
                .map(Box::new),
            started: Instant::now(),
        };
        Ok(message)
    }

    /// The coupled arm at the pose this joint (at `angle`) and `partner`
    /// stand at; `None` when this axis drives no arm joint.
    fn coupled_at(&self, angle: f64, partner: ArmPartner) -> Option<CoupledAt> {
        let (arm, joint, p) = self.axis.arm_joint()?;
        let mut pose = [angle; 2];
        pose[1 - joint] = partner.angle;
        Some(CoupledAt {
            arm: arm.to_string(),
            joint,
            pose,
            linear: fractune_tuning::optimize::commensurate::LinearArm {
                inertia: p.inertia(pose),
                damping: p.damping,
                stiffness: p.gravity_stiffness(pose),
            },
            partner,
        })
    }

    /// The model a design from an experiment starting at `measurement` is
    /// checked on where it depends on the pose: an arm joint linearised at
    /// the angle it stands at (`1/(D_kk s² + c_k s + ∂G_k/∂β_k)`, eq. 13a,
    /// 13c; the diagonal terms depend on that joint's angle alone), named
    /// with it. `None`: the axis's own model.
    fn model_at(&self, measurement: f64) -> Option<(fractune_tuning::Plant, String)> {
        let (arm, joint, parameters) = self.axis.arm_joint()?;
        let model = crate::config::joint_model(&parameters, joint, measurement).ok()?;
        Some((
            model,
            format!(
                "joint {} of arm `{arm}` linearised at its pose when the experiment started (β{} = {measurement:.4} rad)",
                joint + 1,
                joint + 1
            ),
        ))
    }

    /// Asks the loop to stop the running experiment (it answers with
    /// `ExperimentAborted`).
    pub fn abort(&mut self, port: &mut impl LoopPort) -> Result<String, Refusal> {
        let State::Running { id, .. } = self.state else {
            return Err(Refusal::NoExperiment {
                axis: self.name().into(),
            });
        };
        port.send(Command::Abort)
            .map_err(|_| Refusal::LoopNotTaking {
                axis: self.name().into(),
            })?;
        Ok(format!("aborting retune #{id}"))
    }

    /// Aborts the running experiment because of something outside it
    /// (`why`, e.g. a coupled axis left its envelope): the failure says so.
    /// Nothing if no experiment runs or an abort is already on its way.
    pub fn abort_because(&mut self, why: String, port: &mut impl LoopPort) {
        if !matches!(self.state, State::Running { .. }) || self.abort_because.is_some() {
            return;
        }
        if port.send(Command::Abort).is_ok() {
            tracing::warn!(
                axis = self.name(),
                "axis {}: aborting its experiment: {why}",
                self.name()
            );
            self.abort_because = Some(why);
        }
    }

    /// Experiment `id` finished: the design job to run off the supervisor
    /// thread (`None`: no experiment of that id was running).
    pub fn on_experiment_done(&mut self, id: u64, finished: Finished) -> Option<DesignJob> {
        self.abort_because = None;
        let State::Running {
            id: running,
            started,
            ..
        } = self.state
        else {
            tracing::warn!(
                "axis {}: experiment #{id} finished unexpectedly",
                self.name()
            );
            return None;
        };
        if running != id {
            tracing::warn!(
                "axis {}: experiment #{id} finished, #{running} runs",
                self.name()
            );
            return None;
        }
        let State::Running {
            request,
            through,
            model,
            coupled,
            ..
        } = std::mem::replace(&mut self.state, State::Designing { id, started })
        else {
            unreachable!("matched above")
        };
        let (plant, plant_source) = match model {
            Some(m) => (Some(m.0), m.1),
            None => (
                self.axis.plant.clone(),
                crate::gate::door::model_of(&self.axis)
                    .map_or("configured model", |(_, what)| what)
                    .to_string(),
            ),
        };
        Some(DesignJob {
            id,
            request: *request,
            through: through.map(|c| *c),
            finished,
            plant,
            plant_source,
            apply: self.axis.config.apply.clone(),
            u_limits: (self.axis.config.output_min, self.axis.config.output_max),
            dir: self.store.stage_dir(id),
            coupled: coupled.map(|c| *c),
        })
    }

    /// Experiment `id` aborted (on request, on its envelope, or because the
    /// axis went to its safe state): recorded in its stage, and the retune failed.
    pub fn on_experiment_aborted(&mut self, id: u64, abort: Option<&Abort>, fault: bool) {
        let dir = self.store.stage_dir(id);
        let because = self.abort_because.take();
        let message = match &self.state {
            State::Running { request, .. } => {
                record_abort(id, request, abort, fault, because.as_deref(), &dir)
            }
            _ => "experiment aborted".into(),
        };
        tracing::info!(
            axis = self.name(),
            retune_id = id,
            event = "aborted",
            "axis {}: retune #{id}: {message}",
            self.name()
        );
        self.last_stage = Some(dir);
        self.last_event = format!("retune #{id} failed: {message}");
        self.fail(id, message);
    }

    /// The design job of `id` answered: staged (whatever the gate said) or
    /// failed; old stages are pruned.
    pub fn on_design(&mut self, id: u64, result: Result<Staged, DesignError>) -> Notice {
        self.last_stage = Some(self.store.stage_dir(id));
        let event = match result {
            Ok(staged) => {
                let gate = &staged.gate;
                tracing::info!(
                    axis = self.name(),
                    retune_id = id,
                    event = "staged",
                    gate_passed = gate.passed,
                    "axis {}: retune #{id} staged (gate {}{})",
                    self.name(),
                    if gate.passed { "passed" } else { "refused: " },
                    gate.reasons.join("; ")
                );
                self.last_event = if gate.passed {
                    format!("retune #{id} staged; the gate passed it")
                } else {
                    format!(
                        "retune #{id} staged; the gate refuses it: {}",
                        gate.reasons.join("; ")
                    )
                };
                self.end_timing();
                self.state = State::Staged(Box::new(staged));
                Notice::Staged
            }
            Err(e) => {
                let message = e.to_string();
                tracing::info!(
                    axis = self.name(),
                    retune_id = id,
                    event = "failed",
                    "axis {}: retune #{id} failed: {message}",
                    self.name()
                );
                self.last_event = format!("retune #{id} failed: {message}");
                self.fail(id, message);
                Notice::Failed
            }
        };
        self.prune_stages();
        event
    }

    /// Sends the staged design to the loop (`expected`: only if it is that
    /// stage): refused unless one is staged and the gate passed it.
    pub fn apply(
        &mut self,
        expected: Option<u64>,
        port: &mut impl LoopPort,
    ) -> Result<String, Refusal> {
        let axis = self.name().to_string();
        // An apply is a decision about a design the operator has seen: with
        // nothing staged it is refused now, whatever runs or will stage.
        let staged = match &self.state {
            State::Staged(s) => s,
            State::Installing(_) => return Err(Refusal::ApplyInProgress),
            other => {
                let why = match other {
                    State::Running { id, .. } => NotStaged::Running(*id),
                    State::Designing { id, .. } => NotStaged::Designing(*id),
                    State::Failed { id, .. } => NotStaged::Failed(*id),
                    _ => NotStaged::Nothing,
                };
                return Err(Refusal::NothingStaged { axis, why });
            }
        };
        if let Some(want) = expected
            && want != staged.id
        {
            return Err(Refusal::WrongStage {
                axis,
                want,
                staged: staged.id,
            });
        }
        if !staged.gate.passed {
            let refusal = Refusal::GateRefused {
                id: staged.id,
                reasons: staged.gate.reasons.clone(),
            };
            self.outcome = Outcome {
                code: WireOutcome::Refused,
                id: staged.id,
            };
            self.last_event = refusal.to_string();
            return Err(refusal);
        }
        let coefficients = coefficients_of(&staged.applied, &self.axis)
            .map_err(|e| Refusal::NotInstallable {
                reason: e.to_string(),
            })?
            .0;
        let a = &self.axis.config.apply;
        let validation = (a.validation_s > 0.0).then(|| {
            let max_error = a.max_error.unwrap_or(f64::INFINITY);
            Validation {
                ticks: (a.validation_s * self.axis.config.rate_hz).ceil() as u64,
                max_error,
                max_oscillations: a.max_oscillations,
                band: a.oscillation_band.unwrap_or(max_error / 4.0),
            }
        });
        port.send(Command::Install {
            active: Active::new(staged.id, coefficients),
            validation,
        })
        .map_err(|_| Refusal::LoopNotTaking { axis })?;
        let m = format!(
            "applying #{} (PM {:.1}°, GM {}, gain decrease margin {}{})",
            staged.id,
            staged.gate.phase_margin_deg.unwrap_or(f64::NAN),
            margin_text(staged.gate.gain_margin_db),
            margin_text(staged.gate.gain_decrease_margin_db),
            validation.map_or(String::new(), |v| format!(
                ", validating for {} ticks",
                v.ticks
            ))
        );
        self.outcome = Outcome {
            code: WireOutcome::Applying,
            id: staged.id,
        };
        self.last_event = m.clone();
        let State::Staged(staged) = std::mem::replace(&mut self.state, State::Idle) else {
            unreachable!("matched above")
        };
        self.state = State::Installing(staged);
        Ok(m)
    }

    /// The loop runs the applied controller `id`: persisted (with what it
    /// was checked for), its validation window opened. `false`: no apply of
    /// that id was in progress.
    pub fn on_installed(&mut self, id: u64) -> bool {
        let staged = match std::mem::replace(&mut self.state, State::Idle) {
            State::Installing(s) if s.id == id => s,
            other => {
                self.state = other;
                return false;
            }
        };
        let window_s = self.axis.config.apply.validation_s;
        let validating = window_s > 0.0;
        if validating {
            self.state = State::Validating(ValidationWindow {
                id,
                start: Instant::now(),
                trace: Trace::default(),
            });
        }
        // What it was checked for goes with it: a restart checks it
        // against the config it then runs.
        let standing = Standing::Passed {
            basis: staged.gate.basis.clone(),
        };
        let mut applied = staged.applied;
        applied.checked_for = Some(checked_for(
            &self.axis,
            &standing,
            staged.identified.as_ref(),
        ));
        let c = &mut self.controllers;
        let before = (
            std::mem::replace(&mut c.current, applied.clone()),
            std::mem::replace(&mut c.standing, standing),
        );
        c.previous = Some(before);
        match self.persist(applied, ControllerEvent::Apply) {
            Ok(()) => {
                self.outcome = Outcome {
                    code: WireOutcome::Applied,
                    id,
                };
                self.last_event = if validating {
                    format!("applied #{id}; validating for {window_s} s")
                } else {
                    format!("applied #{id}")
                };
            }
            Err(e) => {
                self.last_event = format!(
                    "applied #{id} but NOT persisted ({e}): a restart would run #{}",
                    self.controllers.persisted_id
                );
                tracing::error!("axis {}: {}", self.name(), self.last_event);
            }
        }
        tracing::info!(
            axis = self.name(),
            retune_id = id,
            event = "applied",
            "axis {}: applied #{id}",
            self.name()
        );
        true
    }

    /// Samples the validation window running, if any.
    pub fn sample(&mut self, setpoint: f64, measurement: f64, output: f64) {
        if let State::Validating(w) = &mut self.state {
            let t = w.start.elapsed().as_secs_f64();
            w.trace.push(t, setpoint, measurement, output);
        }
    }

    /// Controller `id` passed its validation window.
    pub fn on_validated(&mut self, id: u64) {
        tracing::info!(
            axis = self.name(),
            retune_id = id,
            event = "validated",
            "axis {}: #{id} passed its validation window",
            self.name()
        );
        self.validations.passed += 1;
        self.end_window(id, "validated", String::new());
        if self.outcome.id == id && self.outcome.code == WireOutcome::Applied {
            self.outcome = Outcome {
                code: WireOutcome::Validated,
                id,
            };
        }
        self.last_event = format!(
            "#{id} passed its validation window ({} s)",
            self.axis.config.apply.validation_s
        );
    }

    /// Asks the loop to go back to the previous controller (it answers with
    /// `RolledBack`).
    pub fn rollback(&mut self, port: &mut impl LoopPort) -> Result<String, Refusal> {
        let axis = self.name().to_string();
        match &self.controllers.previous {
            Some(_) if matches!(self.state, State::Installing(_)) => {
                Err(Refusal::RollbackDuringApply)
            }
            Some((p, _)) => {
                let to = p.id;
                port.send(Command::Rollback)
                    .map_err(|_| Refusal::LoopNotTaking { axis })?;
                Ok(format!("rolling back to #{to}"))
            }
            None => Err(Refusal::NoPrevious { axis }),
        }
    }

    /// The loop went back from `from` to `to`: persisted, the window (if it
    /// was `from`'s) closed. `false`: there was no rollback target.
    pub fn on_rolled_back(&mut self, from: u64, to: u64, reason: RollbackReason) -> bool {
        let Some((back, back_standing)) = self.controllers.previous.take() else {
            return false;
        };
        let what = match reason {
            RollbackReason::Requested => "rollback".to_string(),
            RollbackReason::Error { error, limit } => {
                format!("validation-rollback (error {error:.4} beyond apply.max_error {limit})")
            }
            RollbackReason::Oscillation { crossings, limit } => format!(
                "validation-rollback (error oscillated: {crossings} sign changes, apply.max_oscillations {limit})"
            ),
        };
        let (event, code) = if reason == RollbackReason::Requested {
            (ControllerEvent::Rollback, WireOutcome::RolledBack)
        } else {
            self.validations.rolled_back += 1;
            (
                ControllerEvent::ValidationRollback,
                WireOutcome::ValidationRollback,
            )
        };
        let event_name = event.name();
        debug_assert_eq!(back.id, to);
        self.end_window(from, event_name, what.clone());
        self.outcome = Outcome { code, id: from };
        self.last_event = format!("{what}: #{from} → #{to}");
        self.controllers.standing = back_standing;
        if let Err(e) = self.persist(back, event) {
            self.last_event = format!(
                "{what}: #{from} → #{to}, NOT persisted ({e}): a restart would run #{}",
                self.controllers.persisted_id
            );
            tracing::error!("axis {}: {}", self.name(), self.last_event);
        }
        tracing::info!(
            axis = self.name(),
            retune_id = from,
            event = event_name,
            "axis {}: {what}: #{from} → #{to}",
            self.name()
        );
        true
    }

    /// Makes `a` (put in place by `event`) the running controller and stores
    /// it: a restart then runs it. If the store fails the loop still runs it,
    /// the outcome is `not-persisted` and the error comes back for the
    /// event's message.
    fn persist(&mut self, a: AppliedController, event: ControllerEvent) -> Result<(), String> {
        let id = a.id;
        let c = &mut self.controllers;
        match self.store.save(a.clone(), event) {
            Ok(saved) => {
                c.current = saved;
                c.persisted_id = id;
                c.persisted = true;
                Ok(())
            }
            Err(e) => {
                c.current = a;
                c.persisted = c.persisted_id == id;
                self.outcome = Outcome {
                    code: WireOutcome::NotPersisted,
                    id,
                };
                Err(format!("{e:#}"))
            }
        }
    }

    /// The axis went to its safe state (`why` in words): a validation window
    /// ends there, an apply in progress is cancelled and its stage kept.
    pub fn on_fault(&mut self, why: String) {
        self.last_event = format!("safe state: {why}");
        match std::mem::replace(&mut self.state, State::Idle) {
            State::Validating(_) => {}
            State::Installing(staged) => {
                tracing::warn!("axis {}: the apply in progress is cancelled", self.name());
                self.last_event += &format!("; the apply of #{} was cancelled", staged.id);
                self.state = State::Staged(staged);
            }
            other => self.state = other,
        }
    }

    /// The loop handed `command` back (`why`): the retune it started failed,
    /// or the apply it carried goes back to its stage. Returns the IPC event.
    pub fn on_refused(&mut self, why: &str, command: &Command) -> Option<Notice> {
        match command {
            Command::Experiment { id, .. } => {
                self.fail(*id, format!("refused by the loop: {why}"));
                Some(Notice::Failed)
            }
            Command::Install { .. } => {
                self.last_event = format!("the loop refused the apply: {why}");
                if let State::Installing(_) = self.state {
                    let State::Installing(staged) = std::mem::replace(&mut self.state, State::Idle)
                    else {
                        unreachable!("matched above")
                    };
                    self.outcome = Outcome {
                        code: WireOutcome::Refused,
                        id: staged.id,
                    };
                    self.state = State::Staged(staged);
                }
                Some(Notice::Failed)
            }
            Command::Abort | Command::Rollback | Command::Rearm => None,
        }
    }

    /// Where the newest stage's report is.
    pub fn report(&self) -> Result<String, Refusal> {
        self.last_stage
            .as_ref()
            .map(|d| d.display().to_string())
            .ok_or_else(|| Refusal::NoReport {
                axis: self.name().into(),
            })
    }

    /// The retune's part of a status reply.
    pub fn view(&self) -> RetuneView {
        let none = (f64::NAN, f64::NAN, f64::NAN);
        let (code, stage_id, elapsed_s, margins, gate_passed) = match &self.state {
            State::Idle | State::Installing(_) | State::Validating(_) => {
                (RetuneState::Idle, 0, 0.0, none, false)
            }
            State::Running { id, started, .. } => (
                RetuneState::Running,
                *id,
                started.elapsed().as_secs_f64(),
                none,
                false,
            ),
            State::Designing { id, .. } => (RetuneState::Designing, *id, 0.0, none, false),
            State::Staged(s) => (
                RetuneState::Staged,
                s.id,
                0.0,
                (
                    s.gate.phase_margin_deg.unwrap_or(f64::NAN),
                    s.gate.gain_margin_db.unwrap_or(f64::NAN),
                    s.gate.gain_decrease_margin_db.unwrap_or(f64::NAN),
                ),
                s.gate.passed,
            ),
            State::Failed { id, .. } => (RetuneState::Failed, *id, 0.0, none, false),
        };
        RetuneView {
            code,
            stage_id,
            elapsed_s,
            margins,
            gate_passed,
            planned_s: match &self.state {
                State::Running { request, .. } => request.plan().duration_s,
                _ => f64::NAN,
            },
        }
    }

    /// What the status says when nothing else is said.
    pub fn message(&self) -> String {
        match &self.state {
            _ if !self.last_event.is_empty() => self.last_event.clone(),
            State::Failed { message, .. } => message.clone(),
            State::Staged(s) if !s.gate.passed => format!("gate: {}", s.gate.reasons.join("; ")),
            _ => format!(
                "running controller #{} (no event since the start)",
                self.controllers.current.id
            ),
        }
    }

    /// The retune `id` failed (`message`): the request-to-failure time is kept.
    fn fail(&mut self, id: u64, message: String) {
        self.end_timing();
        self.state = State::Failed { id, message };
    }

    /// A retune ended (staged or failed): how long it took from its request.
    fn end_timing(&mut self) {
        if let State::Running { started, .. } | State::Designing { started, .. } = self.state {
            self.last_retune_s = Some(started.elapsed().as_secs_f64());
        }
    }

    /// Keeps `[daemon] keep_stages` stages: the newest, the staged one and
    /// the running controller's.
    fn prune_stages(&self) {
        let mut protect = vec![self.controllers.current.id];
        if let State::Staged(s) = &self.state {
            protect.push(s.id);
        }
        let removed = self.store.prune_stages(self.keep_stages, &protect);
        if removed > 0 {
            tracing::debug!("axis {}: pruned {removed} old stage(s)", self.name());
        }
    }

    /// The validation window of `id` ended (`outcome`): back to idle, and
    /// its files and the stage's page written off the supervisor thread.
    fn end_window(&mut self, id: u64, outcome: &'static str, reason: String) {
        let window = match std::mem::replace(&mut self.state, State::Idle) {
            State::Validating(w) if w.id == id => w,
            other => {
                self.state = other;
                return;
            }
        };
        let dir = self.store.stage_dir(id);
        let window_s = self.axis.config.apply.validation_s;
        let axis = self.name().to_string();
        let spawned = std::thread::Builder::new()
            .name(format!("report-{axis}"))
            .spawn(move || {
                if let Err(e) = crate::report::validation::write(
                    &dir,
                    &window.trace,
                    outcome,
                    &reason,
                    window_s,
                ) {
                    tracing::warn!(
                        axis = axis.as_str(),
                        "axis {axis}: the validation report of #{id}: {e:#}"
                    );
                }
            });
        if let Err(e) = spawned {
            tracing::warn!(
                "axis {}: no thread for the validation report: {e}",
                self.name()
            );
        }
    }
}
