//! The supervisor: starts the loops with their persisted controllers, serves
//! the control service, turns loop events into stages, applies, rollbacks and
//! persisted history, notifies clients, and feeds the systemd watchdog.
//!
//! It runs on the main thread and never blocks on a loop: it polls its
//! channels and the control server every 5 ms. Design jobs (seconds of
//! numerics and file writes) run on worker threads.

mod coupling;
mod ports;
mod refusal;
mod restore;
pub mod retune;
mod status;
pub mod store;

use ports::{Notifier, control_server, notifier};
pub use refusal::{NotStaged, Refusal};
use restore::restore;
pub use restore::{StoredError, check_stored_shape, verify_stored};
use retune::{Controllers, OperatingPoint, Retune, Staged};
use status::fault_text;

use crate::config::{DaemonConfig, ReadyAxis};
use crate::gate::door::Standing;
use crate::ipc::control::ControlRequest;
use crate::ipc::{self, Notice, control};
use crate::rt::command::{Active, Event};
use crate::rt::{self, LoopHandle, LoopReport, Mode, TickFlag, systemd};
use anyhow::Result;
use std::sync::atomic::Ordering;
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};
use store::Store;

/// The supervisor's view of one axis: its loop and its retune.
struct AxisControl {
    handle: LoopHandle,
    retune: Retune,
}

/// A design job's answer.
struct DesignDone {
    axis: usize,
    id: u64,
    result: Result<Staged, retune::DesignError>,
}

/// Starts every axis's loop (`[daemon] loop_threads`): each on a thread of
/// its own, or the axes of one rate on one thread per CPU, in their order
/// (an axis pinned to a CPU keeps a thread of its own). The handles in the
/// axes' order.
fn spawn_loops(
    axes: &[ReadyAxis],
    controllers: Vec<(Box<Active>, Option<Box<Active>>)>,
    duration_s: Option<f64>,
    prefix: &str,
    daemon: &DaemonConfig,
) -> Result<Vec<rt::LoopHandle>> {
    let ticks = |a: &ReadyAxis| duration_s.map(|d| (d * a.config.rate_hz).round() as u64);
    let mut handles: Vec<Option<rt::LoopHandle>> = axes.iter().map(|_| None).collect();
    let mut groups: Vec<(u64, Vec<usize>)> = Vec::new();
    let mut starts: Vec<Option<rt::Start<'_>>> = axes
        .iter()
        .zip(controllers)
        .map(|(a, (active, previous))| Some((a, active, previous)))
        .collect();
    for (i, a) in axes.iter().enumerate() {
        let alone =
            daemon.loop_threads == crate::config::LoopThreads::PerAxis || a.config.cpu.is_some();
        if alone {
            let (axis, active, previous) = starts[i].take().expect("once");
            handles[i] = Some(rt::spawn(axis, active, previous, ticks(a), prefix, daemon)?);
            continue;
        }
        let rate = a.config.rate_hz.to_bits();
        match groups.iter_mut().find(|(r, _)| *r == rate) {
            Some((_, members)) => members.push(i),
            None => groups.push((rate, vec![i])),
        }
    }
    for (_, members) in groups {
        for (dealt, cpu) in rt::deal(members.len()) {
            let mine: Vec<usize> = dealt.into_iter().map(|k| members[k]).collect();
            let group: Vec<rt::Start<'_>> = mine
                .iter()
                .map(|&i| starts[i].take().expect("once"))
                .collect();
            let n = ticks(&axes[mine[0]]);
            for (i, h) in mine
                .iter()
                .zip(rt::spawn_group(group, n, prefix, daemon, cpu)?)
            {
                handles[*i] = Some(h);
            }
        }
    }
    Ok(handles
        .into_iter()
        .map(|h| h.expect("every axis started"))
        .collect())
}

/// Runs every axis on its loop thread (one per axis, or one per CPU for
/// `[daemon] loop_threads = "per-core"`) for `duration_s` (forever if `None`,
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
    let mut prepared = Vec::new();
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
        let controllers = Controllers {
            persisted_id: current.id,
            standing: admitted.standing,
            current,
            previous: start.previous.map(|(p, adm)| (p, adm.standing)),
            persisted: true,
        };
        prepared.push((
            (active, previous_active),
            Retune::new(
                axis.clone(),
                store,
                controllers,
                next_id,
                daemon.keep_stages,
                last_event,
            ),
        ));
    }
    let (controllers, retunes): (Vec<_>, Vec<_>) = prepared.into_iter().unzip();
    let handles = spawn_loops(axes, controllers, duration_s, prefix, daemon)?;
    let mut controls: Vec<AxisControl> = handles
        .into_iter()
        .zip(retunes)
        .map(|(handle, retune)| AxisControl { handle, retune })
        .collect();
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
            .map(|c| notifier(node, prefix, c.name()))
            .collect(),
        None => controls.iter().map(|_| None).collect(),
    };
    let notify = |i: usize, notice: Notice| {
        if let Some((_, n)) = &notifiers[i] {
            let _ = n.notify_with_custom_event_id(iceoryx2::prelude::EventId::new(notice.id()));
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
    let mut coupling = coupling::Coupling::of(controls);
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
            notify(done.axis, c.retune.on_design(done.id, done.result));
        }
        for c in controls.iter_mut() {
            let sh = &c.handle.shared;
            c.retune
                .sample(sh.setpoint(), sh.measurement(), sh.output());
        }
        coupling.watch(controls);
        coupling.track(controls);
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
        &self.retune.axis().config.name
    }

    /// What the loop sees now, for a tune request.
    fn operating_point(&self) -> OperatingPoint {
        let sh = &self.handle.shared;
        OperatingPoint {
            mean_output: sh.mean_output(),
            mean_abs_error: sh.mean_abs_error(),
            measurement: sh.measurement(),
            setpoint: sh.setpoint(),
            noise_sigma: sh.noise_sigma(),
            settled: self.settled(),
            controller_running: sh.mode.load(Ordering::Relaxed) == Mode::Controller.wire(),
            validating: TickFlag::Validating.is_set(sh.flags.load(Ordering::Relaxed)),
            following: sh.stream.state() == crate::rt::stream::StreamState::Following,
        }
    }

    /// Whether an experiment may start: see [`rt::AxisShared::settled`]; the
    /// output may drift by 1 % of the experiment amplitude limit per second.
    fn settled(&self) -> bool {
        let c = &self.retune.axis().config;
        self.handle
            .shared
            .settled(c.start_error_limit(), 0.01 * c.safety.max_amplitude)
    }

    /// Handles one loop event; returns the IPC event to notify, if any.
    fn on_event(
        &mut self,
        ev: Event,
        index: usize,
        done: &mpsc::Sender<DesignDone>,
    ) -> Option<Notice> {
        let r = &mut self.retune;
        match ev {
            Event::ExperimentDone {
                id,
                running,
                result,
            } => {
                drop(running);
                let job = r.on_experiment_done(id, result)?;
                self.spawn_design(job, index, done)
            }
            Event::ExperimentAborted {
                id,
                running,
                abort,
                fault,
            } => {
                drop(running);
                r.on_experiment_aborted(id, abort.as_ref(), fault);
                Some(Notice::Failed)
            }
            Event::Installed { id } => r.on_installed(id).then_some(Notice::Applied),
            Event::Validated { id } => {
                r.on_validated(id);
                Some(Notice::Validated)
            }
            Event::RolledBack { from, to, reason } => r
                .on_rolled_back(from, to, reason)
                .then_some(Notice::RolledBack),
            Event::Retired(active) => {
                drop(active);
                None
            }
            Event::Fault { reason } => {
                let why = fault_text(reason.fault(), &self.handle.shared.drive.load());
                tracing::warn!(
                    axis = self.name(),
                    event = "safe-state",
                    "axis {}: safe state ({why}): output {}",
                    self.name(),
                    self.retune.axis().config.safety.safe_output
                );
                self.retune.on_fault(why);
                Some(Notice::Fault)
            }
            Event::Rearmed => {
                tracing::info!(
                    axis = self.name(),
                    event = "rearmed",
                    "axis {}: re-armed, the controller runs again",
                    self.name()
                );
                let id = self.retune.controllers().current.id;
                self.retune
                    .note(format!("re-armed: controller #{id} runs again"));
                Some(Notice::Rearmed)
            }
            Event::Refused { why, command } => {
                tracing::warn!("axis {}: the loop refused a command: {why}", self.name());
                self.retune.on_refused(why, &command)
            }
        }
    }

    /// Runs a design job on a worker thread; its answer comes back on `done`.
    fn spawn_design(
        &mut self,
        job: retune::DesignJob,
        index: usize,
        done: &mpsc::Sender<DesignDone>,
    ) -> Option<Notice> {
        let (id, tx) = (job.id, done.clone());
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
        match spawned {
            Ok(_) => None,
            Err(e) => Some(
                self.retune
                    .on_design(id, Err(retune::DesignError::Spawn(e.to_string()))),
            ),
        }
    }
}

/// The other joint of the arm `axis` drives, as it stands now: its axis,
/// angle and running controller (`None`: not an arm joint, or the other
/// joint is not on this daemon).
fn arm_partner(controls: &[AxisControl], axis: &str) -> Option<retune::ArmPartner> {
    let own = controls.iter().find(|c| c.name() == axis)?;
    let (arm, joint, _) = own.retune.axis().arm_joint()?;
    let other = controls.iter().find(|c| {
        c.name() != axis
            && c.retune
                .axis()
                .arm_joint()
                .is_some_and(|(a, j, _)| a == arm && j != joint)
    })?;
    Some(retune::ArmPartner {
        axis: other.name().to_string(),
        angle: other.handle.shared.measurement(),
        controller: other.retune.controllers().current.controller.clone(),
    })
}

/// Answers one request: decoded once ([`ControlRequest`]), then dispatched
/// to the axis's retune or loop; every refusal is a typed [`Refusal`].
fn answer(req: &control::Request, controls: &mut [AxisControl]) -> control::Response {
    let req = match ControlRequest::try_from(req) {
        Ok(r) => r,
        Err(control::Malformed(m)) => return Refusal::Malformed(m).reply(),
    };
    let names: Vec<String> = controls.iter().map(|c| c.name().to_string()).collect();
    let Some(axis) = req.axis() else {
        return control::Response {
            message: control::pack(&names.join(",")),
            ..control::Response::default()
        };
    };
    // A tune on an arm joint: the other joint as it stands now, if it runs
    // here (the design is also checked on the coupled arm at this pose).
    let partner = match &req {
        ControlRequest::Tune(..) => arm_partner(controls, axis),
        _ => None,
    };
    let Some(c) = controls.iter_mut().find(|c| c.name() == axis) else {
        return Refusal::UnknownAxis {
            axis: axis.to_string(),
            known: names,
        }
        .reply();
    };
    let done = match &req {
        // (A list was answered above: it names no axis.)
        ControlRequest::List | ControlRequest::Status(_) => Ok(String::new()),
        ControlRequest::Setpoint(_, value) => c.setpoint(*value),
        ControlRequest::Tune(_, params) => {
            let at = c.operating_point();
            c.retune
                .start_beside(params, at, partner, &mut c.handle.commands)
        }
        ControlRequest::Abort(_) => c.retune.abort(&mut c.handle.commands),
        ControlRequest::Apply(_, expected) => c.retune.apply(*expected, &mut c.handle.commands),
        ControlRequest::Rollback(_) => c.retune.rollback(&mut c.handle.commands),
        ControlRequest::Rearm(_) => c.rearm(),
        ControlRequest::Report(_) => c.retune.report(),
    };
    match done {
        Ok(m) => c.status(m),
        Err(r) => r.reply(),
    }
}
