//! The supervisor: starts the loops with their persisted controllers, serves
//! the control service, turns loop events into stages, applies, rollbacks and
//! persisted history, notifies clients, and feeds the systemd watchdog.
//!
//! It runs on the main thread and never blocks on a loop: it polls its
//! channels and the control server every 5 ms. Design jobs (seconds of
//! numerics and file writes) run on worker threads.

pub mod gate;
pub mod retune;
pub mod store;

use crate::config::{DaemonConfig, ReadyAxis};
use crate::ipc::control::{ControlRequest, TuneParams};
use crate::ipc::{self, control, event};
use crate::report::margin_text;
use crate::rt::command::{Active, Command, Event, RollbackReason, Validation};
use crate::rt::{self, LoopHandle, LoopReport, flag, mode, systemd};
use anyhow::Result;
use fractune_tuning::discrete::DiscreteCoefficients;
use fractune_tuning::discrete::auto;
use fractune_tuning::experiment::{Experiment, Progress};
use retune::{DesignJob, Staged};
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};
use store::{AppliedController, Store};

/// Where an axis's retune stands.
#[derive(Debug)]
enum Retune {
    Idle,
    Running {
        id: u64,
        request: fractune_tuning::autotune::Request,
        started: Instant,
    },
    Designing {
        id: u64,
    },
    Staged(Box<Staged>),
    Failed {
        id: u64,
        message: String,
    },
}

/// The supervisor's view of one axis.
struct AxisControl {
    axis: ReadyAxis,
    handle: LoopHandle,
    store: Store,
    /// The controller the loop runs (as stored).
    current: AppliedController,
    /// The loop's rollback target.
    previous: Option<AppliedController>,
    retune: Retune,
    /// An apply sent to the loop and not yet confirmed.
    installing: Option<Box<Staged>>,
    next_id: u64,
    /// Directory of the newest stage (for `report`).
    last_stage: Option<PathBuf>,
    /// What last happened to the controller (`control::outcome`) and its id.
    outcome: (u32, u64),
    /// The controller the loop runs is on disk (a restart runs it).
    persisted: bool,
    /// The last event, in words (`status.message` when nothing else is said).
    last_event: String,
    /// `[daemon] keep_stages`.
    keep_stages: usize,
    /// Applied controllers that passed / failed their validation window.
    validations: (u64, u64),
    /// When the retune in progress was requested.
    retune_started: Option<Instant>,
    /// How long the last retune took, request to stage or failure (s).
    last_retune_s: Option<f64>,
    /// The validation window running: the applied id, its start, what the
    /// loop did in it so far (sampled each supervisor cycle, for the page).
    validation: Option<(u64, Instant, crate::report::validation::Trace)>,
}

/// A design job's answer.
struct DesignDone {
    axis: usize,
    id: u64,
    result: Result<Staged, String>,
}

/// The stored form of the configured controller (id 0).
fn configured(axis: &ReadyAxis) -> AppliedController {
    AppliedController {
        id: 0,
        applied_unix_s: 0.0,
        event: "config".into(),
        controller: axis.config.controller.clone(),
        wc_rad_s: axis.wc_rad_s,
        ts: axis.discrete.ts,
        method: format!("{:?}", axis.discrete.method),
        sections: axis.discrete.sections.clone(),
        fir: axis.discrete.fir.clone(),
    }
}

/// Runtime coefficients of a stored controller at the axis's rate and limits;
/// re-discretised if the rate changed since it was stored.
fn coefficients_of(
    a: &AppliedController,
    axis: &ReadyAxis,
) -> Result<(DiscreteCoefficients, Option<String>), String> {
    let ts = 1.0 / axis.config.rate_hz;
    let limits = (axis.config.output_min, axis.config.output_max);
    if (a.ts - ts).abs() <= 1e-9 * ts {
        return DiscreteCoefficients::with_fir(
            a.sections.clone(),
            a.fir.clone(),
            ts,
            limits.0,
            limits.1,
        )
        .map(|c| (c, None))
        .map_err(|e| e.to_string());
    }
    let d = auto::select(&a.controller, ts, a.wc_rad_s, None)
        .map_err(|e| format!("cannot re-discretise at {} Hz: {e}", axis.config.rate_hz))?
        .chosen;
    let c = DiscreteCoefficients::with_fir(d.sections, d.fir, ts, limits.0, limits.1)
        .map_err(|e| e.to_string())?;
    Ok((
        c,
        Some(format!(
            "stored at Ts = {} s, re-discretised for {} Hz",
            a.ts, axis.config.rate_hz
        )),
    ))
}

/// The structural checks of a stored controller, before its response is
/// compared: a valid controller, a positive `ts` and `wc_rad_s` below the
/// Nyquist frequency, finite coefficients, at most 64 sections and 4096 FIR
/// taps (a discretisation has far fewer; a file with more is not ours).
pub fn check_stored_shape(a: &AppliedController) -> Result<(), String> {
    if !(a.ts.is_finite() && a.ts > 0.0 && a.wc_rad_s.is_finite() && a.wc_rad_s > 0.0) {
        return Err(format!(
            "ts {} s and wc_rad_s {} must be positive",
            a.ts, a.wc_rad_s
        ));
    }
    if a.wc_rad_s >= std::f64::consts::PI / a.ts {
        return Err(format!(
            "wc_rad_s {} is not below the Nyquist frequency π/ts",
            a.wc_rad_s
        ));
    }
    a.controller
        .validate()
        .map_err(|e| format!("its controller: {e}"))?;
    if a.sections.is_empty() && a.fir.is_empty() {
        return Err("no sections and no FIR taps".into());
    }
    if a.sections.len() > 64 || a.fir.len() > 4096 {
        return Err(format!(
            "{} sections and {} FIR taps: more than a discretisation has (64 / 4096)",
            a.sections.len(),
            a.fir.len()
        ));
    }
    let coefficients = a.sections.iter().flat_map(|s| s.b.iter().chain(&s.a));
    if !coefficients.chain(&a.fir).all(|c| c.is_finite()) {
        return Err("a coefficient is not finite".into());
    }
    Ok(())
}

/// Checks a stored controller: its sections must be what its controller
/// discretises to. Their in-band response against the exact `C(jω)` must be
/// within the error of a fresh discretisation at the same `Ts` and ωc
/// (1.5 × its error + 2 % in magnitude, + 2° in phase): a file whose
/// sections were edited, or belong to another controller, is refused.
pub fn verify_stored(a: &AppliedController) -> Result<(), String> {
    check_stored_shape(a)?;
    let fresh = auto::select(&a.controller, a.ts, a.wc_rad_s, None)
        .map_err(|e| format!("its controller cannot be discretised: {e}"))?
        .chosen
        .band_error;
    let stored =
        fractune_tuning::discrete::band_error(&a.controller, &a.sections, &a.fir, a.ts, a.wc_rad_s);
    let (mag_tol, ph_tol) = (
        1.5 * fresh.max_rel_mag + 0.02,
        1.5 * fresh.max_phase_deg + 2.0,
    );
    if !(stored.max_rel_mag <= mag_tol && stored.max_phase_deg <= ph_tol) {
        return Err(format!(
            "its sections do not discretise its controller: in-band error {:.1} % / {:.1}° (a fresh discretisation: {:.1} % / {:.1}°)",
            100.0 * stored.max_rel_mag,
            stored.max_phase_deg,
            100.0 * fresh.max_rel_mag,
            fresh.max_phase_deg
        ));
    }
    Ok(())
}

/// The controller a restart runs, and the one before it (the rollback target).
fn restore(axis: &ReadyAxis, store: &Store) -> (AppliedController, Option<AppliedController>) {
    let name = &axis.config.name;
    let restored = store.restore(&verify_stored);
    for w in &restored.warnings {
        tracing::warn!("axis {name}: {w}");
    }
    let Some(current) = restored.applied else {
        return (configured(axis), None);
    };
    match coefficients_of(&current, axis) {
        Ok((_, note)) => {
            if let Some(n) = note {
                tracing::warn!("axis {name}: {n}");
            }
            tracing::info!(
                "axis {name}: running the applied controller #{} ({})",
                current.id,
                current.event
            );
            let previous = store
                .rollback_target()
                .map(|p| p.unwrap_or_else(|| configured(axis)))
                .filter(|p| p.id == 0 || verify_stored(p).is_ok())
                .filter(|p| coefficients_of(p, axis).is_ok());
            (current, previous)
        }
        Err(e) => {
            tracing::warn!(
                "axis {name}: the applied controller #{} is unusable ({e}); running the configured one",
                current.id
            );
            (configured(axis), None)
        }
    }
}

fn active_of(a: &AppliedController, axis: &ReadyAxis) -> Option<Box<Active>> {
    coefficients_of(a, axis)
        .ok()
        .map(|(c, _)| Active::new(a.id, c))
}

/// Runs every axis on its own thread for `duration_s` (forever if `None`,
/// until SIGTERM/SIGINT), with the controllers persisted in the state dir.
pub fn run(
    axes: &[ReadyAxis],
    duration_s: Option<f64>,
    prefix: &str,
    daemon: &DaemonConfig,
    on_ready: impl FnOnce(),
) -> Result<Vec<LoopReport>> {
    let stale = ipc::cleanup_dead_nodes();
    if stale > 0 {
        tracing::info!("removed the stale IPC resources of {stale} dead node(s)");
    }
    // One daemon per state dir and per IPC prefix: two would drive the same axes.
    let _lock = store::lock_state_dir(&daemon.state_dir)?;
    if ipc::control::servers(prefix)? > 0 {
        anyhow::bail!(
            "another fractune daemon serves IPC prefix `{prefix}`: stop it, or give this one another [daemon] ipc_prefix"
        );
    }
    if daemon.lock_memory {
        rt::realtime::lock_memory();
    }
    rt::realtime::prioritise_backends(daemon.loop_priority());
    let mut controls = Vec::new();
    for axis in axes {
        let store = Store::new(&daemon.state_dir, &axis.config.name);
        let (current, previous) = restore(axis, &store);
        let active = active_of(&current, axis)
            .ok_or_else(|| anyhow::anyhow!("axis {}: no usable controller", axis.config.name))?;
        let previous_active = previous.as_ref().and_then(|p| active_of(p, axis));
        let ticks = duration_s.map(|d| (d * axis.config.rate_hz).round() as u64);
        let handle = rt::spawn(axis, active, previous_active, ticks, prefix, daemon)?;
        controls.push(AxisControl {
            axis: axis.clone(),
            handle,
            next_id: store.next_id(),
            store,
            current,
            previous,
            retune: Retune::Idle,
            installing: None,
            last_stage: None,
            outcome: (control::outcome::NONE, 0),
            persisted: true,
            last_event: String::new(),
            keep_stages: daemon.keep_stages,
            validations: (0, 0),
            retune_started: None,
            last_retune_s: None,
            validation: None,
        });
    }
    // Metrics before READY: a taken port fails the start, naming it.
    let board = match daemon.metrics_addr {
        Some(addr) => {
            let board = Arc::new(crate::metrics::Board::default());
            crate::metrics::serve(addr, Arc::clone(&board))?;
            Some(board)
        }
        None => None,
    };
    // Up: the state dir is ours and the loops run (a refused second daemon
    // never gets here, so it prints no banner).
    on_ready();
    supervise(&mut controls, prefix, board.as_deref());
    controls
        .into_iter()
        .map(|c| {
            c.handle
                .thread
                .join()
                .map_err(|_| anyhow::anyhow!("a loop thread panicked"))
        })
        .collect()
}

type IpcService = iceoryx2::prelude::ipc::Service;
type Server =
    iceoryx2::port::server::Server<IpcService, control::Request, (), control::Response, ()>;
type ServerPorts = (
    iceoryx2::node::Node<IpcService>,
    iceoryx2::service::port_factory::request_response::PortFactory<
        IpcService,
        control::Request,
        (),
        control::Response,
        (),
    >,
    Server,
);
type Notifier = (
    iceoryx2::service::port_factory::event::PortFactory<IpcService>,
    iceoryx2::port::notifier::Notifier<IpcService>,
);

fn control_server(prefix: &str) -> Option<ServerPorts> {
    let made = ipc::with_retry("control service", || -> Result<ServerPorts> {
        let node = ipc::node("fractune-daemon")?;
        let svc = control::service(&node, prefix)?;
        let server = svc
            .server_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("control server: {e:?}"))?;
        Ok((node, svc, server))
    });
    made.map_err(|e| tracing::warn!("no control service: {e:#}"))
        .ok()
}

fn notifier(node: &iceoryx2::node::Node<IpcService>, prefix: &str, axis: &str) -> Option<Notifier> {
    let made = (|| -> Result<Notifier> {
        let svc = ipc::events(node, prefix, axis)?;
        let n = svc
            .notifier_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("notifier: {e:?}"))?;
        Ok((svc, n))
    })();
    made.map_err(|e| tracing::warn!("axis {axis}: no events: {e:#}"))
        .ok()
}

/// Serves requests, handles loop events and design results, and tells
/// systemd READY, WATCHDOG (while every loop ticks) and STOPPING.
fn supervise(controls: &mut [AxisControl], prefix: &str, board: Option<&crate::metrics::Board>) {
    let server = control_server(prefix);
    let notifiers: Vec<Option<Notifier>> = match &server {
        Some((node, _, _)) => controls
            .iter()
            .map(|c| notifier(node, prefix, &c.axis.config.name))
            .collect(),
        None => controls.iter().map(|_| None).collect(),
    };
    let notify = |i: usize, id: usize| {
        if let Some((_, n)) = &notifiers[i] {
            let _ = n.notify_with_custom_event_id(iceoryx2::prelude::EventId::new(id));
        }
    };
    let (done_tx, done_rx) = mpsc::channel::<DesignDone>();
    let publish = |controls: &[AxisControl]| {
        if let Some(board) = board {
            for (i, c) in controls.iter().enumerate() {
                board.publish(
                    i,
                    c.name(),
                    c.status(String::new()),
                    &c.handle.shared.period,
                );
            }
        }
    };
    // Every axis is on the board before READY: a first scrape sees them all.
    publish(controls);
    systemd::notify("READY=1");
    let ticks = |c: &[AxisControl]| -> Vec<u64> {
        c.iter()
            .map(|a| a.handle.shared.ticks.load(Ordering::Relaxed))
            .collect()
    };
    let mut last = ticks(controls);
    let overruns = |c: &[AxisControl]| -> Vec<u64> {
        c.iter()
            .map(|a| a.handle.shared.overruns.load(Ordering::Relaxed))
            .collect()
    };
    let mut last_overruns = overruns(controls);
    // Overrun warnings: at most one per axis per 10 s, never one per tick.
    let mut warned_overruns = overruns(controls);
    let mut last_warning = Instant::now();
    let mut last_beat = Instant::now();
    let mut last_board = Instant::now();
    while !controls.iter().all(|c| c.handle.thread.is_finished()) {
        std::thread::sleep(Duration::from_millis(5));
        if let Some((_, _, server)) = &server {
            while let Ok(Some(active)) = server.receive() {
                let req: control::Request = *active;
                let _ = active.send_copy(answer(&req, controls));
            }
        }
        for (i, c) in controls.iter_mut().enumerate() {
            while let Ok(ev) = c.handle.events.try_recv() {
                if let Some(id) = c.on_event(ev, i, &done_tx) {
                    notify(i, id);
                }
            }
        }
        while let Ok(done) = done_rx.try_recv() {
            let c = &mut controls[done.axis];
            notify(done.axis, c.on_design(done.id, done.result));
        }
        for c in controls.iter_mut() {
            c.sample_validation();
        }
        // The metrics board: every axis's status, at most 100 ms old.
        if last_board.elapsed() >= Duration::from_millis(100) {
            last_board = Instant::now();
            publish(controls);
        }
        if last_beat.elapsed() >= Duration::from_millis(200) {
            last_beat = Instant::now();
            let now = ticks(controls);
            let all_alive = controls.iter().all(|c| !c.handle.thread.is_finished());
            let healthy = controls
                .iter()
                .all(|c| c.handle.shared.fault.load(Ordering::Relaxed) == 0);
            let late = overruns(controls);
            // Deadlines met: at most 10 % of this window's ticks overran.
            let on_time = now
                .iter()
                .zip(&last)
                .zip(late.iter().zip(&last_overruns))
                .all(|((n, l), (o, lo))| n > l && 10 * (o - lo) <= n - l);
            // WATCHDOG only while every loop ticks on time and every drive is healthy.
            if all_alive && healthy && on_time {
                systemd::notify("WATCHDOG=1");
            }
            if last_warning.elapsed() >= Duration::from_secs(10) {
                for (i, c) in controls.iter().enumerate() {
                    let new = late[i] - warned_overruns[i];
                    if new > 0 {
                        tracing::warn!(
                            axis = c.name(),
                            event = "overruns",
                            overruns = new,
                            "axis {}: {new} tick(s) overran their deadline in the last {:.0} s",
                            c.name(),
                            last_warning.elapsed().as_secs_f64()
                        );
                    }
                }
                warned_overruns = late.clone();
                last_warning = Instant::now();
            }
            last = now;
            last_overruns = late;
        }
    }
    systemd::notify("STOPPING=1");
}

impl AxisControl {
    fn name(&self) -> &str {
        &self.axis.config.name
    }

    /// Handles one loop event; returns the IPC event to notify, if any.
    fn on_event(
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
                    plant_source: match self.axis.config.drive {
                        crate::config::DriveConfig::Sim { .. } => "simulated plant",
                        _ => "configured model",
                    },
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
                    self.validation = Some((id, Instant::now(), Default::default()));
                }
                match self.store.save(staged.applied.clone(), "apply") {
                    Ok(saved) => {
                        self.previous = Some(std::mem::replace(&mut self.current, saved));
                        self.persisted = true;
                        self.outcome = (control::outcome::APPLIED, id);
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
                        self.previous =
                            Some(std::mem::replace(&mut self.current, staged.applied.clone()));
                        self.persisted = false;
                        self.outcome = (control::outcome::NOT_PERSISTED, id);
                        self.last_event = format!(
                            "applied #{id} but NOT persisted ({e:#}): a restart would run #{}",
                            self.previous.as_ref().map_or(0, |p| p.id)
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
                self.validations.0 += 1;
                self.write_validation(id, "validated", String::new());
                if self.outcome.1 == id && self.outcome.0 == control::outcome::APPLIED {
                    self.outcome = (control::outcome::VALIDATED, id);
                }
                self.last_event = format!(
                    "#{id} passed its validation window ({} s)",
                    self.axis.config.apply.validation_s
                );
                Some(event::VALIDATED)
            }
            Event::RolledBack { from, to, reason } => {
                let back = self.previous.take()?;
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
                    self.validations.1 += 1;
                    ("validation-rollback", control::outcome::VALIDATION_ROLLBACK)
                };
                debug_assert_eq!(back.id, to);
                self.write_validation(from, event_name, what.clone());
                self.outcome = (code, from);
                self.last_event = format!("{what}: #{from} → #{to}");
                match self.store.save(back.clone(), event_name) {
                    Ok(saved) => {
                        self.current = saved;
                        self.persisted = true;
                    }
                    Err(e) => {
                        self.current = back;
                        self.persisted = false;
                        self.outcome = (control::outcome::NOT_PERSISTED, to);
                        self.last_event = format!(
                            "{what}: #{from} → #{to}, NOT persisted ({e:#}): a restart would run #{from}"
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
                            self.outcome = (control::outcome::REFUSED, staged.id);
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
    fn prune_stages(&self) {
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
    fn on_design(&mut self, id: u64, result: Result<Staged, String>) -> usize {
        let event = self.on_design_result(id, result);
        self.prune_stages();
        event
    }

    fn on_design_result(&mut self, id: u64, result: Result<Staged, String>) -> usize {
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

    fn send(&self, command: Command) -> Result<(), Refusal> {
        self.handle.commands.try_send(command).map_err(|_| {
            fail(
                control::code::FAILED,
                format!("the loop of `{}` is not taking commands", self.name()),
            )
        })
    }

    fn tune(&mut self, p: &TuneParams) -> Result<String, Refusal> {
        use control::code;
        let sh = &self.handle.shared;
        if let Retune::Running { id, .. } | Retune::Designing { id } = &self.retune {
            return Err(fail(
                code::BUSY,
                format!("retune #{id} of `{}` is still in progress", self.name()),
            ));
        }
        if sh.flags.load(Ordering::Relaxed) & flag::VALIDATING != 0 || self.installing.is_some() {
            return Err(fail(
                code::BUSY,
                format!("`{}` is validating an apply", self.name()),
            ));
        }
        if sh.mode.load(Ordering::Relaxed) != mode::CONTROLLER {
            return Err(fail(
                code::BUSY,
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
        .map_err(|m| fail(code::INVALID, m))?;
        if !self.settled() {
            return Err(fail(
                code::NOT_SETTLED,
                format!(
                    "`{}` is not settled (mean |e| {mean_e:.4} over the last second, at most {settle}; output drifting): wait, or raise tuning.max_start_error",
                    self.name()
                ),
            ));
        }
        let mut running = fractune_tuning::autotune::AnyExperiment::start(&request, u0, y0)
            .map_err(|e| fail(code::INVALID, format!("{e:#}")))?;
        running.reserve((request.envelope.max_duration / request.ts).ceil() as usize + 16);
        let id = self.next_id;
        self.send(Command::Experiment {
            id,
            running: Box::new(running),
        })?;
        self.next_id += 1;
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
    fn settled(&self) -> bool {
        let c = &self.axis.config;
        let settle = c
            .tuning
            .max_start_error
            .unwrap_or(0.1 * c.safety.max_deviation);
        self.handle
            .shared
            .settled(settle, 0.01 * c.safety.max_amplitude)
    }

    fn apply(&mut self) -> Result<String, Refusal> {
        use control::code;
        if self.installing.is_some() {
            return Err(fail(code::BUSY, "an apply is already in progress".into()));
        }
        let staged = match std::mem::replace(&mut self.retune, Retune::Idle) {
            Retune::Staged(s) => s,
            other => {
                self.retune = other;
                return Err(fail(
                    code::NOTHING,
                    format!("nothing is staged on `{}`", self.name()),
                ));
            }
        };
        if !staged.gate.passed {
            let m = format!(
                "#{} refused by the gate: {}",
                staged.id,
                staged.gate.reasons.join("; ")
            );
            self.outcome = (control::outcome::REFUSED, staged.id);
            self.last_event = m.clone();
            self.retune = Retune::Staged(staged);
            return Err(fail(code::REFUSED, m));
        }
        let coefficients = match coefficients_of(&staged.applied, &self.axis) {
            Ok((c, _)) => c,
            Err(e) => {
                self.retune = Retune::Staged(staged);
                return Err(fail(code::FAILED, e));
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
        self.outcome = (control::outcome::APPLYING, staged.id);
        self.last_event = m.clone();
        self.installing = Some(staged);
        Ok(m)
    }

    /// Samples the validation window running, if any.
    fn sample_validation(&mut self) {
        if let Some((_, start, trace)) = &mut self.validation {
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
    fn write_validation(&mut self, id: u64, outcome: &'static str, reason: String) {
        let Some((window_id, _, trace)) = self.validation.take() else {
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
    fn retune_ended(&mut self) {
        if let Some(t) = self.retune_started.take() {
            self.last_retune_s = Some(t.elapsed().as_secs_f64());
        }
    }

    fn status(&self, message: String) -> control::Response {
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
        if self.settled() {
            flags |= control::flags::SETTLED;
        }
        control::Response {
            code: control::code::OK,
            retune,
            flags,
            stage_id,
            elapsed_s: elapsed,
            staged_pm_deg: pm,
            staged_gm_db: gm,
            staged_gm_decrease_db: gm_down,
            outcome: self.outcome.0,
            persisted: u32::from(self.persisted),
            outcome_id: self.outcome.1,
            planned_s: match &self.retune {
                Retune::Running { request, .. } => request.plan().duration_s,
                _ => f64::NAN,
            },
            experiment_stage: u32::from(progress.stage as u8),
            experiment_done: progress.done,
            experiment_total: progress.total,
            validations_passed: self.validations.0,
            validation_rollbacks: self.validations.1,
            last_retune_s: self.last_retune_s.unwrap_or(f64::NAN),
            message: control::pack(&message),
            ..sh.loop_status()
        }
    }
}

/// What a fault code means, with the drive's EMCY code where it sent one.
fn fault_text(code: u32, drive: &fractune_drivers::Health) -> String {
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
fn short(v: f64) -> String {
    if v != 0.0 && (v.abs() >= 1e6 || v.abs() < 1e-4) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

/// A refused request: its reply code and why.
#[derive(Debug)]
struct Refusal {
    code: u32,
    message: String,
}

fn fail(code: u32, message: String) -> Refusal {
    Refusal { code, message }
}

impl Refusal {
    fn reply(self) -> control::Response {
        control::Response {
            code: self.code,
            message: control::pack(&self.message),
            ..control::Response::default()
        }
    }
}

/// Answers one request: decoded once ([`ControlRequest`]), then checked
/// against the axis; every refusal is a typed code with a message.
fn answer(req: &control::Request, controls: &mut [AxisControl]) -> control::Response {
    use control::code;
    let req = match ControlRequest::try_from(req) {
        Ok(r) => r,
        Err(control::Malformed(m)) => return fail(code::INVALID, m).reply(),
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
            code::UNKNOWN_AXIS,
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
                    code::INVALID,
                    format!("setpoint {value} is not finite"),
                ))
            } else if !(lo..=hi).contains(&value) {
                Err(fail(
                    code::INVALID,
                    format!(
                        "setpoint {} is outside [{lo}, {hi}] (setpoint_min / setpoint_max of `{axis}`)",
                        short(value)
                    ),
                ))
            } else if matches!(c.retune, Retune::Running { .. }) {
                Err(fail(
                    code::BUSY,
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
                code::NOTHING,
                format!("no experiment runs on `{axis}`"),
            )),
        },
        ControlRequest::Apply(_) => c.apply(),
        ControlRequest::Rollback(_) => match &c.previous {
            Some(p) if c.installing.is_none() => {
                let to = p.id;
                c.send(Command::Rollback)
                    .map(|()| format!("rolling back to #{to}"))
            }
            Some(_) => Err(fail(code::BUSY, "an apply is in progress".into())),
            None => Err(fail(
                code::NOTHING,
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
                    code::NOTHING,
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
                    code::BUSY,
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
                code::NOTHING,
                format!("no retune of `{axis}` since the daemon started"),
            )),
        },
    };
    match done {
        Ok(m) => c.status(m),
        Err(r) => r.reply(),
    }
}
