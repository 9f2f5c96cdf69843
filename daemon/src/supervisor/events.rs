//! What the supervisor does with what happens: loop events (experiment
//! done or aborted, installed, validated, rolled back, fault, re-armed,
//! refused), design results, stage pruning and the validation window's record.

use super::*;

impl AxisControl {
    /// Handles one loop event; returns the IPC event to notify, if any.
    pub(super) fn on_event(
        &mut self,
        ev: Event,
        index: usize,
        done: &mpsc::Sender<DesignDone>,
    ) -> Option<usize> {
        match ev {
            Event::ExperimentDone {
                id,
                running,
                result,
            } => {
                drop(running);
                let Retune::Running { request, .. } =
                    std::mem::replace(&mut self.retune, Retune::Designing { id })
                else {
                    tracing::warn!(
                        "axis {}: experiment #{id} finished unexpectedly",
                        self.name()
                    );
                    return None;
                };
                let job = DesignJob {
                    id,
                    request,
                    finished: result,
                    plant: self.axis.plant.clone(),
                    plant_source: crate::gate::door::model_of(&self.axis)
                        .map_or("configured model", |(_, what)| what),
                    apply: self.axis.config.apply.clone(),
                    u_limits: (self.axis.config.output_min, self.axis.config.output_max),
                    dir: self.store.stage_dir(id),
                };
                let tx = done.clone();
                let spawned = std::thread::Builder::new()
                    .name(format!("design-{}", self.name()))
                    .spawn(move || {
                        let result = retune::run_design(job);
                        let _ = tx.send(DesignDone {
                            axis: index,
                            id,
                            result,
                        });
                    });
                if let Err(e) = spawned {
                    self.retune_ended();
                    self.retune = Retune::Failed {
                        id,
                        message: format!("cannot start the design job: {e}"),
                    };
                    return Some(event::FAILED);
                }
                None
            }
            Event::ExperimentAborted {
                id,
                running,
                abort,
                fault,
            } => {
                drop(running);
                let dir = self.store.stage_dir(id);
                let message = match &self.retune {
                    Retune::Running { request, .. } => {
                        retune::record_abort(id, request, abort.as_ref(), fault, &dir)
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
                self.retune_ended();
                self.retune = Retune::Failed { id, message };
                Some(event::FAILED)
            }
            Event::Installed { id } => {
                let staged = self.installing.take().filter(|s| s.id == id)?;
                let validating = self.axis.config.apply.validation_s > 0.0;
                if validating {
                    self.validation = Some(ValidationWindow {
                        id,
                        start: Instant::now(),
                        trace: Default::default(),
                    });
                }
                // What it was checked for goes with it: a restart checks it
                // against the config it then runs.
                let standing = Standing::Passed {
                    basis: staged.gate.basis.clone(),
                };
                let mut applied = staged.applied.clone();
                applied.checked_for = Some(checked_for(
                    &self.axis,
                    &standing,
                    staged.identified.as_ref(),
                ));
                let before = (
                    std::mem::replace(&mut self.current, applied.clone()),
                    std::mem::replace(&mut self.standing, standing),
                );
                self.previous = Some(before);
                match self.store.save(applied, "apply") {
                    Ok(saved) => {
                        self.current = saved;
                        self.persisted_id = id;
                        self.persisted = true;
                        self.outcome = Outcome {
                            code: control::outcome::APPLIED,
                            id,
                        };
                        self.last_event = if validating {
                            format!(
                                "applied #{id}; validating for {} s",
                                self.axis.config.apply.validation_s
                            )
                        } else {
                            format!("applied #{id}")
                        };
                    }
                    Err(e) => {
                        self.persisted = false;
                        self.outcome = Outcome {
                            code: control::outcome::NOT_PERSISTED,
                            id,
                        };
                        self.last_event = format!(
                            "applied #{id} but NOT persisted ({e:#}): a restart would run #{}",
                            self.persisted_id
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
                Some(event::APPLIED)
            }
            Event::Validated { id } => {
                tracing::info!(
                    axis = self.name(),
                    retune_id = id,
                    event = "validated",
                    "axis {}: #{id} passed its validation window",
                    self.name()
                );
                self.validations.passed += 1;
                self.write_validation(id, "validated", String::new());
                if self.outcome.id == id && self.outcome.code == control::outcome::APPLIED {
                    self.outcome = Outcome {
                        code: control::outcome::VALIDATED,
                        id,
                    };
                }
                self.last_event = format!(
                    "#{id} passed its validation window ({} s)",
                    self.axis.config.apply.validation_s
                );
                Some(event::VALIDATED)
            }
            Event::RolledBack { from, to, reason } => {
                let (back, back_standing) = self.previous.take()?;
                let what = match reason {
                    RollbackReason::Requested => "rollback".to_string(),
                    RollbackReason::Error { error, limit } => format!(
                        "validation-rollback (error {error:.4} beyond apply.max_error {limit})"
                    ),
                    RollbackReason::Oscillation { crossings, limit } => format!(
                        "validation-rollback (error oscillated: {crossings} sign changes, apply.max_oscillations {limit})"
                    ),
                };
                let (event_name, code) = if reason == RollbackReason::Requested {
                    ("rollback", control::outcome::ROLLED_BACK)
                } else {
                    self.validations.rolled_back += 1;
                    ("validation-rollback", control::outcome::VALIDATION_ROLLBACK)
                };
                debug_assert_eq!(back.id, to);
                self.write_validation(from, event_name, what.clone());
                self.outcome = Outcome { code, id: from };
                self.last_event = format!("{what}: #{from} → #{to}");
                self.standing = back_standing;
                match self.store.save(back.clone(), event_name) {
                    Ok(saved) => {
                        self.current = saved;
                        self.persisted_id = to;
                        self.persisted = true;
                    }
                    Err(e) => {
                        self.current = back;
                        self.persisted = self.persisted_id == to;
                        self.outcome = Outcome {
                            code: control::outcome::NOT_PERSISTED,
                            id: to,
                        };
                        self.last_event = format!(
                            "{what}: #{from} → #{to}, NOT persisted ({e:#}): a restart would run #{}",
                            self.persisted_id
                        );
                        tracing::error!("axis {}: {}", self.name(), self.last_event);
                    }
                }
                tracing::info!(
                    axis = self.name(),
                    retune_id = from,
                    event = event_name,
                    "axis {}: {what}: #{from} → #{to}",
                    self.name()
                );
                Some(event::ROLLED_BACK)
            }
            Event::Retired(active) => {
                drop(active);
                None
            }
            Event::Fault { reason } => {
                // The loop ends a validation window in its safe state.
                self.validation = None;
                tracing::warn!(
                    axis = self.name(),
                    event = "safe-state",
                    "axis {}: safe state ({}): output {}",
                    self.name(),
                    fault_text(reason.code(), &self.handle.shared.drive.load()),
                    self.axis.config.safety.safe_output
                );
                self.last_event = format!(
                    "safe state: {}",
                    fault_text(reason.code(), &self.handle.shared.drive.load())
                );
                if let Some(staged) = self.installing.take() {
                    tracing::warn!("axis {}: the apply in progress is cancelled", self.name());
                    self.last_event += &format!("; the apply of #{} was cancelled", staged.id);
                    self.retune = Retune::Staged(staged);
                }
                Some(event::FAULT)
            }
            Event::Rearmed => {
                tracing::info!(
                    axis = self.name(),
                    event = "rearmed",
                    "axis {}: re-armed, the controller runs again",
                    self.name()
                );
                self.last_event = format!("re-armed: controller #{} runs again", self.current.id);
                Some(event::REARMED)
            }
            Event::Refused { why, command } => {
                tracing::warn!("axis {}: the loop refused a command: {why}", self.name());
                match command {
                    Command::Experiment { id, .. } => {
                        self.retune_ended();
                        self.retune = Retune::Failed {
                            id,
                            message: format!("refused by the loop: {why}"),
                        };
                        Some(event::FAILED)
                    }
                    Command::Install { .. } => {
                        self.last_event = format!("the loop refused the apply: {why}");
                        if let Some(staged) = self.installing.take() {
                            self.outcome = Outcome {
                                code: control::outcome::REFUSED,
                                id: staged.id,
                            };
                            self.retune = Retune::Staged(staged);
                        }
                        Some(event::FAILED)
                    }
                    Command::Abort | Command::Rollback | Command::Rearm => None,
                }
            }
        }
    }

    /// Keeps `[daemon] keep_stages` stages: the newest, the staged one and
    /// the running controller's.
    pub(super) fn prune_stages(&self) {
        let mut protect = vec![self.current.id];
        if let Retune::Staged(s) = &self.retune {
            protect.push(s.id);
        }
        let removed = self.store.prune_stages(self.keep_stages, &protect);
        if removed > 0 {
            tracing::debug!("axis {}: pruned {removed} old stage(s)", self.name());
        }
    }

    /// Handles a design job's answer; returns the IPC event to notify.
    pub(super) fn on_design(&mut self, id: u64, result: Result<Staged, String>) -> usize {
        let event = self.on_design_result(id, result);
        self.prune_stages();
        event
    }

    pub(super) fn on_design_result(&mut self, id: u64, result: Result<Staged, String>) -> usize {
        self.last_stage = Some(self.store.stage_dir(id));
        self.retune_ended();
        match result {
            Ok(staged) => {
                tracing::info!(
                    axis = self.name(),
                    retune_id = id,
                    event = "staged",
                    gate_passed = staged.gate.passed,
                    "axis {}: retune #{id} staged (gate {}{})",
                    self.name(),
                    if staged.gate.passed {
                        "passed"
                    } else {
                        "refused: "
                    },
                    staged.gate.reasons.join("; ")
                );
                self.last_event = if staged.gate.passed {
                    format!("retune #{id} staged; the gate passed it")
                } else {
                    format!(
                        "retune #{id} staged; the gate refuses it: {}",
                        staged.gate.reasons.join("; ")
                    )
                };
                self.retune = Retune::Staged(Box::new(staged));
                event::STAGED
            }
            Err(message) => {
                tracing::info!(
                    axis = self.name(),
                    retune_id = id,
                    event = "failed",
                    "axis {}: retune #{id} failed: {message}",
                    self.name()
                );
                self.last_event = format!("retune #{id} failed: {message}");
                self.retune = Retune::Failed { id, message };
                event::FAILED
            }
        }
    }

    /// Samples the validation window running, if any.
    pub(super) fn sample_validation(&mut self) {
        if let Some(ValidationWindow { start, trace, .. }) = &mut self.validation {
            let sh = &self.handle.shared;
            trace.push(
                start.elapsed().as_secs_f64(),
                sh.setpoint(),
                sh.measurement(),
                sh.output(),
            );
        }
    }

    /// The validation window of `id` ended (`outcome`): its files and the
    /// stage's page, written off the supervisor thread.
    pub(super) fn write_validation(&mut self, id: u64, outcome: &'static str, reason: String) {
        let Some(ValidationWindow {
            id: window_id,
            trace,
            ..
        }) = self.validation.take()
        else {
            return;
        };
        if window_id != id {
            return;
        }
        let dir = self.store.stage_dir(id);
        let window_s = self.axis.config.apply.validation_s;
        let axis = self.name().to_string();
        let spawned = std::thread::Builder::new()
            .name(format!("report-{axis}"))
            .spawn(move || {
                if let Err(e) =
                    crate::report::validation::write(&dir, &trace, outcome, &reason, window_s)
                {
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

    /// A retune ended (staged, failed or aborted): its duration.
    pub(super) fn retune_ended(&mut self) {
        if let Some(t) = self.retune_started.take() {
            self.last_retune_s = Some(t.elapsed().as_secs_f64());
        }
    }
}
