//! The supervisor: starts the loops with their persisted controllers, serves
//! the control service, turns loop events into stages, applies, rollbacks and
//! persisted history, notifies clients, and feeds the systemd watchdog.
//!
//! It runs on the main thread and never blocks on a loop: it polls its
//! channels and the control server every 5 ms. Design jobs (seconds of
//! numerics and file writes) run on worker threads.

mod events;
mod ports;
mod requests;
mod restore;
pub mod retune;
pub mod store;

use ports::{Notifier, control_server, notifier};
use requests::{answer, fault_text};
pub use restore::{check_stored_shape, verify_stored};
use restore::{checked_for, coefficients_of, restore};

use crate::config::{DaemonConfig, ReadyAxis};
use crate::gate::door::Standing;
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
    /// How it got through the door.
    standing: Standing,
    /// The loop's rollback target, and how it got through the door.
    previous: Option<(AppliedController, Standing)>,
    /// The id a restart would run now (what `applied.json` holds).
    persisted_id: u64,
    retune: Retune,
    /// An apply sent to the loop and not yet confirmed.
    installing: Option<Box<Staged>>,
    /// The next stage id (`None`: every id up to `store::MAX_STAGE_ID` is used).
    next_id: Option<u64>,
    /// Directory of the newest stage (for `report`).
    last_stage: Option<PathBuf>,
    /// What last happened to the controller (`control::outcome`) and its id.
    outcome: Outcome,
    /// The controller the loop runs is on disk (a restart runs it).
    persisted: bool,
    /// The last event, in words (`status.message` when nothing else is said).
    last_event: String,
    /// `[daemon] keep_stages`.
    keep_stages: usize,
    /// Applied controllers that passed / failed their validation window.
    validations: Validations,
    /// When the retune in progress was requested.
    retune_started: Option<Instant>,
    /// How long the last retune took, request to stage or failure (s).
    last_retune_s: Option<f64>,
    /// The validation window running: the applied id, its start, what the
    /// loop did in it so far (sampled each supervisor cycle, for the page).
    validation: Option<ValidationWindow>,
}

/// What last happened to an axis's controller, and to which.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Outcome {
    /// One of `control::outcome`.
    code: u32,
    /// The controller (retune) id it is about.
    id: u64,
}

/// A validation window running after an apply: what the loop did in it.
struct ValidationWindow {
    /// The applied controller's id.
    id: u64,
    /// When it was installed.
    start: Instant,
    /// y, setpoint and u sampled each supervisor cycle, for the page.
    trace: crate::report::validation::Trace,
}

/// How the validation windows of an axis's applies ended.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct Validations {
    /// Applied controllers that passed their window.
    passed: u64,
    /// Applied controllers the window rolled back.
    rolled_back: u64,
}

/// A design job's answer.
struct DesignDone {
    axis: usize,
    id: u64,
    result: Result<Staged, String>,
}

/// Runs every axis on its own thread for `duration_s` (forever if `None`,
/// until SIGTERM/SIGINT), with the controllers persisted in the state dir;
/// `configured` is how each axis's configured controller got through the
/// door ([`crate::gate::door::admit_configured_all`]).
pub fn run(
    axes: &[ReadyAxis],
    configured: &[Standing],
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
    for (axis, configured) in axes.iter().zip(configured) {
        let name = &axis.config.name;
        let store = Store::new(&daemon.state_dir, name);
        let start = restore(axis, &store, configured)
            .map_err(|e| anyhow::anyhow!("axis {name}: no usable controller: {e}"))?;
        for n in &start.notes {
            tracing::warn!(axis = name.as_str(), "axis {name}: {n}");
        }
        let (current, admitted) = start.current;
        tracing::info!(
            axis = name.as_str(),
            "axis {name}: running controller #{} ({}; {})",
            current.id,
            current.event,
            admitted.standing.describe()
        );
        let active = Active::new(current.id, admitted.coefficients);
        let previous_active = start
            .previous
            .as_ref()
            .map(|(p, adm)| Active::new(p.id, adm.coefficients.clone()));
        let ticks = duration_s.map(|d| (d * axis.config.rate_hz).round() as u64);
        let handle = rt::spawn(axis, active, previous_active, ticks, prefix, daemon)?;
        let (next_id, beyond) = store.next_id();
        for id in beyond {
            tracing::warn!(
                axis = name.as_str(),
                "axis {name}: stage or history id {id} is beyond the largest stage id {}: ignored (never reused or wrapped)",
                store::MAX_STAGE_ID
            );
        }
        let last_event = if start.notes.is_empty() {
            String::new()
        } else {
            format!(
                "started with #{} ({}): {}",
                current.id,
                admitted.standing.describe(),
                start.notes.join("; ")
            )
        };
        controls.push(AxisControl {
            axis: axis.clone(),
            handle,
            next_id,
            store,
            persisted_id: current.id,
            standing: admitted.standing,
            current,
            previous: start.previous.map(|(p, adm)| (p, adm.standing)),
            retune: Retune::Idle,
            installing: None,
            last_stage: None,
            outcome: Outcome {
                code: control::outcome::NONE,
                id: 0,
            },
            persisted: true,
            last_event,
            keep_stages: daemon.keep_stages,
            validations: Validations::default(),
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
}
