//! What clients ask: tune, apply, status (the reply every client reads),
//! the typed refusals, and the dispatch of one decoded request.

use super::*;

impl AxisControl {
    pub(super) fn send(&self, command: Command) -> Result<(), Refusal> {
        self.handle.commands.try_send(command).map_err(|_| {
            fail(
                control::Code::Failed,
                format!("the loop of `{}` is not taking commands", self.name()),
            )
        })
    }

    pub(super) fn tune(&mut self, p: &TuneParams) -> Result<String, Refusal> {
        use control::Code;
        let sh = &self.handle.shared;
        if let Retune::Running { id, .. } | Retune::Designing { id } = &self.retune {
            return Err(fail(
                Code::Busy,
                format!("retune #{id} of `{}` is still in progress", self.name()),
            ));
        }
        if sh.flags.load(Ordering::Relaxed) & flag::VALIDATING != 0 || self.installing.is_some() {
            return Err(fail(
                Code::Busy,
                format!("`{}` is validating an apply", self.name()),
            ));
        }
        if sh.mode.load(Ordering::Relaxed) != mode::CONTROLLER {
            return Err(fail(
                Code::Busy,
                format!("`{}` is not running its controller", self.name()),
            ));
        }
        let settle = self
            .axis
            .config
            .tuning
            .max_start_error
            .unwrap_or(0.1 * self.axis.config.safety.max_deviation);
        let (mean_e, mean_u) = (sh.mean_abs_error(), sh.mean_output());
        // The request is checked first: a bad --wc or --pm is the error to
        // report, not "not settled" (which waiting would never cure).
        // The operating point: the mean output and the setpoint (or measurement).
        let (request, u0, y0) = retune::request(
            &self.axis,
            p,
            mean_u,
            sh.measurement(),
            sh.setpoint(),
            sh.noise_sigma(),
        )
        .map_err(|m| fail(Code::Invalid, m))?;
        if !self.settled() {
            return Err(fail(
                Code::NotSettled,
                format!(
                    "`{}` is not settled (mean |e| {mean_e:.4} over the last second, at most {settle}; output drifting): wait, or raise tuning.max_start_error",
                    self.name()
                ),
            ));
        }
        let mut running = fractune_tuning::autotune::AnyExperiment::start(&request, u0, y0)
            .map_err(|e| fail(Code::Invalid, format!("{e:#}")))?;
        running.reserve((request.envelope.max_duration / request.ts).ceil() as usize + 16);
        let Some(id) = self.next_id else {
            return Err(fail(
                Code::Failed,
                format!(
                    "`{}` has used every stage id up to {}: move old stages out of the state dir",
                    self.name(),
                    super::store::MAX_STAGE_ID
                ),
            ));
        };
        self.send(Command::Experiment {
            id,
            running: Box::new(running),
        })?;
        self.next_id = Some(id + 1).filter(|&n| n <= super::store::MAX_STAGE_ID);
        let message = format!(
            "retune #{id} of `{}` started: {:?} at ωc {} rad/s, PM {}°, amplitude {} about u0 {:.4}",
            self.name(),
            request.method,
            request.wc,
            request.pm,
            request.amplitude,
            u0
        );
        tracing::info!(
            axis = self.name(),
            retune_id = id,
            event = "tune-started",
            "axis {}: {message}",
            self.name()
        );
        self.last_event = message.clone();
        let started = Instant::now();
        self.retune_started = Some(started);
        self.retune = Retune::Running {
            id,
            request,
            started,
        };
        Ok(message)
    }

    /// Whether an experiment may start: see [`rt::AxisShared::settled`]; the
    /// output may drift by 1 % of the experiment amplitude limit per second.
    pub(super) fn settled(&self) -> bool {
        let c = &self.axis.config;
        let settle = c
            .tuning
            .max_start_error
            .unwrap_or(0.1 * c.safety.max_deviation);
        self.handle
            .shared
            .settled(settle, 0.01 * c.safety.max_amplitude)
    }

    /// Installs the staged design (`expected`: only if it is that stage).
    pub(super) fn apply(&mut self, expected: Option<u64>) -> Result<String, Refusal> {
        use control::Code;
        if self.installing.is_some() {
            return Err(fail(Code::Busy, "an apply is already in progress".into()));
        }
        // An apply is a decision about a design the operator has seen: with
        // nothing staged it is refused now, whatever runs or will stage.
        let staged = match std::mem::replace(&mut self.retune, Retune::Idle) {
            Retune::Staged(s) => s,
            other => {
                let why = match &other {
                    Retune::Running { id, .. } => format!(
                        "nothing is staged on `{}`: retune #{id} is still running its experiment (apply once it is staged and you have read `fractune ctl report {}`)",
                        self.name(),
                        self.name()
                    ),
                    Retune::Designing { id } => format!(
                        "nothing is staged on `{}`: retune #{id} is still being designed",
                        self.name()
                    ),
                    Retune::Failed { id, .. } => format!(
                        "nothing is staged on `{}`: retune #{id} failed",
                        self.name()
                    ),
                    _ => format!("nothing is staged on `{}`", self.name()),
                };
                self.retune = other;
                return Err(fail(Code::NothingStaged, why));
            }
        };
        if let Some(want) = expected
            && want != staged.id
        {
            let m = format!(
                "#{want} is not staged on `{}` (#{} is): read its report, then apply it",
                self.name(),
                staged.id
            );
            self.retune = Retune::Staged(staged);
            return Err(fail(Code::NothingStaged, m));
        }
        if !staged.gate.passed {
            let m = format!(
                "#{} refused by the gate: {}",
                staged.id,
                staged.gate.reasons.join("; ")
            );
            self.outcome = Outcome {
                code: control::outcome::REFUSED,
                id: staged.id,
            };
            self.last_event = m.clone();
            self.retune = Retune::Staged(staged);
            return Err(fail(Code::Refused, m));
        }
        let coefficients = match coefficients_of(&staged.applied, &self.axis) {
            Ok((c, _)) => c,
            Err(e) => {
                self.retune = Retune::Staged(staged);
                return Err(fail(Code::Failed, e));
            }
        };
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
        if let Err(e) = self.send(Command::Install {
            active: Active::new(staged.id, coefficients),
            validation,
        }) {
            self.retune = Retune::Staged(staged);
            return Err(e);
        }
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
            code: control::outcome::APPLYING,
            id: staged.id,
        };
        self.last_event = m.clone();
        self.installing = Some(staged);
        Ok(m)
    }

    pub(super) fn status(&self, message: String) -> control::Response {
        let sh = &self.handle.shared;
        let drive = sh.drive.load();
        let none = (f64::NAN, f64::NAN, f64::NAN);
        let progress = match &self.retune {
            Retune::Running { .. } => {
                Progress::unpack(sh.experiment_progress.load(Ordering::Relaxed))
            }
            _ => Progress::default(),
        };
        let (retune, stage_id, elapsed, (pm, gm, gm_down), gate_ok) = match &self.retune {
            Retune::Idle => (control::retune::IDLE, 0, 0.0, none, false),
            Retune::Running { id, started, .. } => (
                control::retune::RUNNING,
                *id,
                started.elapsed().as_secs_f64(),
                none,
                false,
            ),
            Retune::Designing { id } => (control::retune::DESIGNING, *id, 0.0, none, false),
            Retune::Staged(s) => (
                control::retune::STAGED,
                s.id,
                0.0,
                (
                    s.gate.phase_margin_deg.unwrap_or(f64::NAN),
                    s.gate.gain_margin_db.unwrap_or(f64::NAN),
                    s.gate.gain_decrease_margin_db.unwrap_or(f64::NAN),
                ),
                s.gate.passed,
            ),
            Retune::Failed { id, .. } => (control::retune::FAILED, *id, 0.0, none, false),
        };
        let fault = sh.fault.load(Ordering::Relaxed);
        let message = if message.is_empty() && fault != 0 {
            format!(
                "safe state: {} (`fractune ctl rearm {}` once healthy)",
                fault_text(fault, &drive),
                self.name()
            )
        } else if message.is_empty() {
            match &self.retune {
                _ if !self.last_event.is_empty() => self.last_event.clone(),
                Retune::Failed { message, .. } => message.clone(),
                Retune::Staged(s) if !s.gate.passed => {
                    format!("gate: {}", s.gate.reasons.join("; "))
                }
                _ => format!(
                    "running controller #{} (no event since the start)",
                    self.current.id
                ),
            }
        } else {
            message
        };
        let mut flags = sh.flags.load(Ordering::Relaxed) & flag::VALIDATING;
        if gate_ok {
            flags |= control::flags::GATE_PASSED;
        }
        if self.previous.is_some() {
            flags |= control::flags::CAN_ROLL_BACK;
        }
        let standing = self.standing.wire();
        if self.settled() {
            flags |= control::flags::SETTLED;
        }
        control::Response {
            code: control::Code::Ok.wire(),
            retune,
            flags,
            stage_id,
            elapsed_s: elapsed,
            staged_pm_deg: pm,
            staged_gm_db: gm,
            staged_gm_decrease_db: gm_down,
            outcome: self.outcome.code,
            persisted: u32::from(self.persisted),
            outcome_id: self.outcome.id,
            planned_s: match &self.retune {
                Retune::Running { request, .. } => request.plan().duration_s,
                _ => f64::NAN,
            },
            experiment_stage: u32::from(progress.stage as u8),
            experiment_done: progress.done,
            experiment_total: progress.total,
            validations_passed: self.validations.passed,
            validation_rollbacks: self.validations.rolled_back,
            last_retune_s: self.last_retune_s.unwrap_or(f64::NAN),
            checked: standing,
            message: control::pack(&message),
            ..sh.loop_status()
        }
    }
}

/// What a fault code means, with the drive's EMCY code where it sent one.
pub(super) fn fault_text(code: u32, drive: &fractune_drivers::Health) -> String {
    let emcy = drive.emcy;
    match code {
        1 if !drive.connected => {
            "no fresh feedback within safety.comm_timeout_ms (the drive link is down)".into()
        }
        1 => "no fresh feedback within safety.comm_timeout_ms".into(),
        2 if emcy != 0 => {
            let e = fractune_drivers::can::cia402::Emcy {
                code: emcy,
                register: 0,
                vendor: [0; 5],
            };
            format!(
                "the drive reports a fault (EMCY {emcy:#06x}: {})",
                e.class()
            )
        }
        2 => "the drive reports a fault".into(),
        crate::rt::WAITING_FOR_DRIVE => {
            let (last, errors) = (drive.last_error, drive.errors);
            if errors == 0 {
                "waiting for the drive's first feedback (it starts by itself)".into()
            } else {
                // Why it does not come: a refused configuration, timeouts, …
                format!(
                    "waiting for the drive's first feedback: {errors} failed exchanges, the last: {}",
                    last.describe()
                )
            }
        }
        _ => "unknown fault".into(),
    }
}

/// A number for a message: plain when moderate, in exponent form when huge
/// or tiny (a 300-digit number would crowd the fixed-size reply out).
pub(super) fn short(v: f64) -> String {
    if v != 0.0 && (v.abs() >= 1e6 || v.abs() < 1e-4) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

/// A refused request: its reply code and why.
#[derive(Debug)]
pub(super) struct Refusal {
    code: control::Code,
    message: String,
}

pub(super) fn fail(code: control::Code, message: String) -> Refusal {
    Refusal { code, message }
}

impl Refusal {
    fn reply(self) -> control::Response {
        control::Response {
            code: self.code.wire(),
            message: control::pack(&self.message),
            ..control::Response::default()
        }
    }
}

/// Answers one request: decoded once ([`ControlRequest`]), then checked
/// against the axis; every refusal is a typed code with a message.
pub(super) fn answer(req: &control::Request, controls: &mut [AxisControl]) -> control::Response {
    use control::Code;
    let req = match ControlRequest::try_from(req) {
        Ok(r) => r,
        Err(control::Malformed(m)) => return fail(Code::Invalid, m).reply(),
    };
    let names: Vec<&str> = controls.iter().map(|c| c.name()).collect();
    let Some(axis) = req.axis().map(str::to_string) else {
        return control::Response {
            message: control::pack(&names.join(",")),
            ..control::Response::default()
        };
    };
    let Some(c) = controls.iter_mut().find(|c| c.axis.config.name == axis) else {
        let names: Vec<&str> = controls.iter().map(|c| c.name()).collect();
        return fail(
            Code::UnknownAxis,
            format!("unknown axis `{axis}` (axes: {})", names.join(", ")),
        )
        .reply();
    };
    let done = match req {
        // (A list was answered above: it names no axis.)
        ControlRequest::List | ControlRequest::Status(_) => Ok(String::new()),
        ControlRequest::Setpoint(_, value) => {
            let [lo, hi] = c.axis.setpoint_range;
            if !value.is_finite() {
                Err(fail(
                    Code::Invalid,
                    format!("setpoint {value} is not finite"),
                ))
            } else if !(lo..=hi).contains(&value) {
                Err(fail(
                    Code::Invalid,
                    format!(
                        "setpoint {} is outside [{lo}, {hi}] (setpoint_min / setpoint_max of `{axis}`)",
                        short(value)
                    ),
                ))
            } else if matches!(c.retune, Retune::Running { .. }) {
                Err(fail(
                    Code::Busy,
                    format!("an experiment runs on `{axis}`: abort it first"),
                ))
            } else {
                c.handle
                    .shared
                    .setpoint
                    .store(value.to_bits(), Ordering::Relaxed);
                Ok(String::new())
            }
        }
        ControlRequest::Tune(_, params) => c.tune(&params),
        ControlRequest::Abort(_) => match &c.retune {
            Retune::Running { id, .. } => {
                let id = *id;
                c.send(Command::Abort)
                    .map(|()| format!("aborting retune #{id}"))
            }
            _ => Err(fail(
                Code::Nothing,
                format!("no experiment runs on `{axis}`"),
            )),
        },
        ControlRequest::Apply(_, expected) => c.apply(expected),
        ControlRequest::Rollback(_) => match &c.previous {
            Some((p, _)) if c.installing.is_none() => {
                let to = p.id;
                c.send(Command::Rollback)
                    .map(|()| format!("rolling back to #{to}"))
            }
            Some(_) => Err(fail(Code::Busy, "an apply is in progress".into())),
            None => Err(fail(
                Code::Nothing,
                format!("`{axis}` has no previous controller"),
            )),
        },
        ControlRequest::Rearm(_) => {
            let drive = c.handle.shared.drive.load();
            if matches!(
                c.handle.shared.fault.load(Ordering::Relaxed),
                0 | crate::rt::WAITING_FOR_DRIVE
            ) {
                Err(fail(
                    Code::Nothing,
                    format!("`{axis}` is not in its safe state"),
                ))
            } else if c.handle.shared.drive_faulted.load(Ordering::Relaxed) && drive.connected {
                // The drive latched a fault: the re-arm is the operator's
                // fault reset; the loop re-arms once the drive is healthy.
                c.send(Command::Rearm)
                    .map(|()| format!("resetting the drive's fault, then re-arming `{axis}`"))
            } else if !c.handle.shared.healthy.load(Ordering::Relaxed) || !drive.connected {
                let why = if drive.connected {
                    "its feedback is stale".to_string()
                } else {
                    format!("not connected, last error: {}", drive.last_error.describe())
                };
                Err(fail(
                    Code::Busy,
                    format!("`{axis}`: the drive is not healthy ({why}): re-arm once it is back"),
                ))
            } else {
                c.send(Command::Rearm)
                    .map(|()| format!("re-arming `{axis}`"))
            }
        }
        ControlRequest::Report(_) => match &c.last_stage {
            Some(dir) => Ok(dir.display().to_string()),
            None => Err(fail(
                Code::Nothing,
                format!("no retune of `{axis}` since the daemon started"),
            )),
        },
    };
    match done {
        Ok(m) => c.status(m),
        Err(r) => r.reply(),
    }
}
