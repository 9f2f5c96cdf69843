//! What a status reply says about an axis, and the requests that touch the
//! loop rather than the retune: a setpoint and a re-arm.

use super::{AxisControl, Refusal};
use crate::ipc::control;
use crate::ipc::control::StatusFlag;
use crate::ipc::wire::{ControllerStatus, RetuneStatus};
use crate::rt::command::Command;
use crate::rt::{Fault, TickFlag};
use fractune_tuning::experiment::Progress;
use std::sync::atomic::Ordering;

impl AxisControl {
    /// The status reply: the loop's figures, the retune's view, and
    /// `message` (empty: what the axis last did).
    pub(super) fn status(&self, message: String) -> control::Response {
        let sh = &self.handle.shared;
        let r = &self.retune;
        let drive = sh.drive.load();
        let view = r.view();
        let progress = if r.experiment_running() {
            Progress::unpack(sh.experiment_progress.load(Ordering::Relaxed))
        } else {
            Progress::default()
        };
        let fault = sh.fault();
        let message = if message.is_empty() && fault != Fault::None {
            format!(
                "safe state: {} (`fractune ctl rearm {}` once healthy)",
                fault_text(fault, &drive),
                self.name()
            )
        } else if message.is_empty() {
            r.message()
        } else {
            message
        };
        let validating = TickFlag::Validating.is_set(sh.flags.load(Ordering::Relaxed));
        let flags = StatusFlag::Validating.put(0, validating);
        let flags = StatusFlag::GatePassed.put(flags, view.gate_passed);
        let flags = StatusFlag::CanRollBack.put(flags, r.controllers().previous.is_some());
        let flags = StatusFlag::Settled.put(flags, self.settled());
        let (outcome, validations) = (r.outcome(), r.validations());
        let looped = sh.loop_status();
        control::Response {
            code: control::Code::Ok.wire(),
            flags,
            retune: RetuneStatus {
                state: view.code.wire(),
                experiment_stage: u32::from(progress.stage as u8),
                stage_id: view.stage_id,
                elapsed_s: view.elapsed_s,
                planned_s: view.planned_s,
                experiment_done: progress.done,
                experiment_total: progress.total,
                staged_pm_deg: view.margins.0,
                staged_gm_db: view.margins.1,
                staged_gm_decrease_db: view.margins.2,
                last_retune_s: r.last_retune_s().unwrap_or(f64::NAN),
            },
            controller: ControllerStatus {
                outcome: outcome.code.wire(),
                persisted: u32::from(r.controllers().persisted),
                outcome_id: outcome.id,
                validations_passed: validations.passed,
                validation_rollbacks: validations.rolled_back,
                checked: r.controllers().standing.wire().wire(),
                ..looped.controller
            },
            message: control::pack(&message),
            ..looped
        }
    }

    /// Sets the setpoint: finite, within the axis's range, and not while an
    /// experiment owns the output.
    pub(super) fn setpoint(&mut self, value: f64) -> Result<String, Refusal> {
        let axis = self.retune.axis();
        let [lo, hi] = axis.setpoint_range;
        if !value.is_finite() {
            Err(Refusal::SetpointNotFinite { value })
        } else if !(lo..=hi).contains(&value) {
            Err(Refusal::SetpointOutside {
                axis: axis.config.name.clone(),
                value,
                lo,
                hi,
            })
        } else if self.retune.experiment_running() {
            Err(Refusal::ExperimentRunning {
                axis: axis.config.name.clone(),
            })
        } else {
            self.handle
                .shared
                .setpoint
                .store(value.to_bits(), Ordering::Relaxed);
            Ok(String::new())
        }
    }

    /// Leaves the safe state: a latched drive fault is reset first; refused
    /// while the link is down or the feedback stale.
    pub(super) fn rearm(&mut self) -> Result<String, Refusal> {
        let sh = &self.handle.shared;
        let axis = self.name().to_string();
        let drive = sh.drive.load();
        if matches!(sh.fault(), Fault::None | Fault::WaitingForDrive) {
            return Err(Refusal::NotInSafeState { axis });
        }
        let message = if sh.drive_faulted.load(Ordering::Relaxed) && drive.connected {
            // The drive latched a fault: the re-arm is the operator's
            // fault reset; the loop re-arms once the drive is healthy.
            format!("resetting the drive's fault, then re-arming `{axis}`")
        } else if !sh.healthy.load(Ordering::Relaxed) || !drive.connected {
            let why = if drive.connected {
                "its feedback is stale".to_string()
            } else {
                format!("not connected, last error: {}", drive.last_error.describe())
            };
            return Err(Refusal::DriveNotHealthy { axis, why });
        } else {
            format!("re-arming `{axis}`")
        };
        super::retune::LoopPort::send(&mut self.handle.commands, Command::Rearm)
            .map_err(|_| Refusal::LoopNotTaking { axis })?;
        Ok(message)
    }
}

/// What a fault code means, with the drive's EMCY code where it sent one.
pub(super) fn fault_text(fault: Fault, drive: &fractune_drivers::Health) -> String {
    let emcy = drive.emcy;
    match fault {
        Fault::None => "no fault".into(),
        Fault::StaleFeedback if !drive.connected => {
            "no fresh feedback within safety.comm_timeout_ms (the drive link is down)".into()
        }
        Fault::StaleFeedback => "no fresh feedback within safety.comm_timeout_ms".into(),
        Fault::DriveFault if emcy != 0 => {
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
        Fault::DriveFault => "the drive reports a fault".into(),
        Fault::WaitingForDrive => {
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
    }
}
