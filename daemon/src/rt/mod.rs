//! The fixed-rate control loops: one OS thread per axis, absolute deadlines,
//! no allocation, locking or I/O on the tick path.
//!
//! Each loop talks to its drive through `fractune_drivers::Drive`: the
//! embedded simulator, stepped in lock-step with the tick (it *is* the
//! plant), or a real drive (Modbus, CiA 402, raw CAN) meeting the loop in a
//! `ProcessImage` served by its backend thread. The supervisor ([`crate::supervisor`])
//! talks to each loop through [`command`] channels and [`AxisShared`] atomics.

mod axis_loop;
pub mod clock;
pub mod command;
mod loop_thread;
pub mod realtime;
pub mod stats;
pub mod stream;
pub mod systemd;
pub mod window;

use crate::config::ReadyAxis;
use crate::ipc::{self, Telemetry};
use axis_loop::AxisLoop;
use command::{Active, CHANNEL_DEPTH, Command, Event};
use serde::Serialize;
use stats::TimingSummary;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};

/// What an axis is doing, why it is safe, and its per-tick flags: defined
/// by the wire ([`crate::ipc::wire`]), which this layer reports in.
pub use crate::ipc::wire::{Fault, Mode, TickFlag};
pub use loop_thread::LoopThread;

/// What a loop reports when it stops.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LoopReport {
    /// Axis name.
    pub name: String,
    /// Ticks run.
    pub ticks: u64,
    /// Nominal rate (Hz).
    pub rate_hz: f64,
    /// Period timing.
    pub timing: TimingSummary,
    /// Setpoint.
    pub setpoint: f64,
    /// Last measurement.
    pub measurement: f64,
    /// Last output.
    pub output: f64,
    /// Mean |setpoint − measurement| over the last second.
    pub mean_abs_error_last_s: f64,
}

/// What a loop shares with the supervisor: plain atomics (f64 as bits), so
/// the tick never takes a lock.
#[derive(Debug)]
pub struct AxisShared {
    /// Loop rate (Hz).
    pub rate_hz: f64,
    /// Ticks so far (the watchdog's heartbeat).
    pub ticks: AtomicU64,
    /// Setpoint (written by the control service, read every tick).
    pub setpoint: AtomicU64,
    /// Last measurement.
    pub measurement: AtomicU64,
    /// Last output.
    pub output: AtomicU64,
    /// One of [`mode`].
    pub mode: AtomicU32,
    /// [`flag`] bits of the last tick.
    pub flags: AtomicU32,
    /// Id of the controller running.
    pub active_id: AtomicU64,
    /// Events the loop could not queue (should stay 0).
    pub lost_events: AtomicU64,
    /// Mean |setpoint − measurement| over the last second.
    pub mean_abs_error: AtomicU64,
    /// Mean output over the last second (NaN until a second has passed).
    pub mean_output: AtomicU64,
    /// Why the axis is in its safe state: a [`Fault`] word (read it with [`AxisShared::fault`]).
    pub fault: AtomicU32,
    /// Ticks that overran their deadline so far.
    pub overruns: AtomicU64,
    /// Deadlines skipped after overruns (the command was held over them).
    pub skipped: AtomicU64,
    /// Mean output over the latest whole second (NaN until then).
    pub settled_output: AtomicU64,
    /// Mean output over the whole second before it (NaN until then).
    pub previous_output: AtomicU64,
    /// Mean |Δy| between fresh samples over the last second.
    pub mean_abs_dy: AtomicU64,
    /// The drive was healthy on the last tick (fresh enough feedback, no
    /// fault reported): what a re-arm needs.
    pub healthy: AtomicBool,
    /// The drive reported a fault on the last tick with fresh feedback: a
    /// re-arm resets it ([`fractune_drivers::Drive::reset_fault`]).
    pub drive_faulted: AtomicBool,
    /// The drive's link health, as of the last tick.
    pub drive: DriveHealth,
    /// The running experiment's [`Progress`](fractune_tuning::experiment::Progress), packed.
    pub experiment_progress: AtomicU64,
    /// The loop's period-error histogram (the loop records, readers copy).
    pub period: Arc<stats::PeriodHistogram>,
    /// The setpoint stream's counters.
    pub stream: stream::StreamShared,
}

/// A drive's link health in atomics (see `fractune_drivers::Health`).
#[derive(Debug, Default)]
pub struct DriveHealth {
    /// The backend talks to its drive.
    pub connected: AtomicBool,
    /// Feedback samples delivered.
    pub samples: AtomicU64,
    /// Failed exchanges.
    pub errors: AtomicU64,
    /// Of those, protocol exceptions and malformed replies.
    pub exceptions: AtomicU64,
    /// Times the link was established.
    pub connects: AtomicU64,
    /// Code of the latest failure (`LinkError::code`).
    pub last_error: AtomicU32,
    /// The drive's state word (a CiA 402 statusword).
    pub status: AtomicU32,
    /// The last EMCY code (0: none).
    pub emcy: AtomicU32,
}

impl DriveHealth {
    fn store(&self, h: &fractune_drivers::Health) {
        self.connected.store(h.connected, Ordering::Relaxed);
        self.samples.store(h.samples, Ordering::Relaxed);
        self.errors.store(h.errors, Ordering::Relaxed);
        self.exceptions.store(h.exceptions, Ordering::Relaxed);
        self.connects.store(h.connects, Ordering::Relaxed);
        self.last_error
            .store(h.last_error.code(), Ordering::Relaxed);
        self.status.store(h.status, Ordering::Relaxed);
        self.emcy.store(u32::from(h.emcy), Ordering::Relaxed);
    }

    /// The health as of the last tick, as the drivers' one type.
    pub fn load(&self) -> fractune_drivers::Health {
        fractune_drivers::Health {
            connected: self.connected.load(Ordering::Relaxed),
            samples: self.samples.load(Ordering::Relaxed),
            errors: self.errors.load(Ordering::Relaxed),
            exceptions: self.exceptions.load(Ordering::Relaxed),
            connects: self.connects.load(Ordering::Relaxed),
            last_error: fractune_drivers::LinkError::from_code(
                self.last_error.load(Ordering::Relaxed),
            ),
            status: self.status.load(Ordering::Relaxed),
            emcy: self.emcy.load(Ordering::Relaxed) as u16,
        }
    }
}

impl AxisShared {
    fn new(axis: &ReadyAxis, active_id: u64, period: Arc<stats::PeriodHistogram>) -> Self {
        AxisShared {
            rate_hz: axis.config.rate_hz,
            ticks: AtomicU64::new(0),
            setpoint: AtomicU64::new(axis.config.setpoint.to_bits()),
            measurement: AtomicU64::new(0f64.to_bits()),
            output: AtomicU64::new(axis.config.safety.safe_output.to_bits()),
            mode: AtomicU32::new(Mode::Controller.wire()),
            flags: AtomicU32::new(0),
            active_id: AtomicU64::new(active_id),
            lost_events: AtomicU64::new(0),
            mean_abs_error: AtomicU64::new(0f64.to_bits()),
            mean_output: AtomicU64::new(f64::NAN.to_bits()),
            fault: AtomicU32::new(0),
            overruns: AtomicU64::new(0),
            skipped: AtomicU64::new(0),
            settled_output: AtomicU64::new(f64::NAN.to_bits()),
            previous_output: AtomicU64::new(f64::NAN.to_bits()),
            mean_abs_dy: AtomicU64::new(0f64.to_bits()),
            healthy: AtomicBool::new(false),
            drive_faulted: AtomicBool::new(false),
            drive: DriveHealth::default(),
            experiment_progress: AtomicU64::new(0),
            period,
            stream: stream::StreamShared::default(),
        }
    }
    /// The loop's part of a status reply: counters, values, drive health,
    /// period timing (the supervisor adds the retune state).
    pub fn loop_status(&self) -> crate::ipc::control::Response {
        let drive = self.drive.load();
        let period = self.period.snapshot();
        crate::ipc::control::Response {
            mode: self.mode.load(Ordering::Relaxed),
            ticks: self.ticks.load(Ordering::Relaxed),
            setpoint: self.setpoint(),
            measurement: self.measurement(),
            output: self.output(),
            rate_hz: self.rate_hz,
            controller: crate::ipc::wire::ControllerStatus {
                active_id: self.active_id.load(Ordering::Relaxed),
                ..Default::default()
            },
            drive: crate::ipc::wire::DriveStatus {
                samples: drive.samples,
                errors: drive.errors,
                exceptions: drive.exceptions,
                connects: drive.connects,
                connected: u32::from(drive.connected),
                last_error: drive.last_error.code(),
                status: drive.status,
                emcy: u32::from(drive.emcy),
            },
            timing: crate::ipc::wire::TimingStatus {
                periods: period.count(),
                overruns: self.overruns.load(Ordering::Relaxed),
                skipped: self.skipped.load(Ordering::Relaxed),
                p50_us: period.percentile_us(0.5),
                p99_us: period.percentile_us(0.99),
                max_us: period.max_ns as f64 / 1000.0,
            },
            stream: self.stream_status(),
            ..Default::default()
        }
    }
    /// The stream's part of a status reply.
    pub fn stream_status(&self) -> crate::ipc::wire::StreamStatus {
        let s = &self.stream;
        let n = |a: &AtomicU64| a.load(Ordering::Relaxed);
        let task = |a: &AtomicU64| {
            if n(&s.task_samples) == 0 {
                f64::NAN
            } else {
                Self::load(a)
            }
        };
        crate::ipc::wire::StreamStatus {
            received: n(&s.received),
            applied: n(&s.applied),
            late: n(&s.late),
            lost: n(&s.lost),
            out_of_order: n(&s.out_of_order),
            out_of_range: n(&s.out_of_range),
            held: n(&s.held),
            error_ticks: n(&s.error_ticks),
            mse: s.mse(),
            max_error: Self::load(&s.max_error),
            task_mse_x: task(&s.task_mse_x),
            task_mse_y: task(&s.task_mse_y),
            task_samples: n(&s.task_samples),
            state: s.state().wire(),
            reserved: 0,
        }
    }
    fn load(v: &AtomicU64) -> f64 {
        f64::from_bits(v.load(Ordering::Relaxed))
    }
    /// Current setpoint.
    pub fn setpoint(&self) -> f64 {
        Self::load(&self.setpoint)
    }
    /// Last measurement.
    pub fn measurement(&self) -> f64 {
        Self::load(&self.measurement)
    }
    /// Last output.
    pub fn output(&self) -> f64 {
        Self::load(&self.output)
    }
    /// Mean |e| over the last second.
    pub fn mean_abs_error(&self) -> f64 {
        Self::load(&self.mean_abs_error)
    }
    /// Why the axis holds its safe output (`Fault::None`: it does not).
    pub fn fault(&self) -> Fault {
        // Only the loop stores it, and only `Fault` words.
        Fault::from_wire(self.fault.load(Ordering::Relaxed)).unwrap_or(Fault::DriveFault)
    }

    /// The measurement noise σ of a settled loop, from the mean |Δy| over
    /// the last second (σ = mean |Δy| · √π / 2 for white Gaussian noise; a
    /// slow transient adds almost nothing, unlike mean |e|).
    pub fn noise_sigma(&self) -> f64 {
        Self::load(&self.mean_abs_dy) * std::f64::consts::PI.sqrt() / 2.0
    }
    /// Mean output over the last second (NaN during the first second).
    pub fn mean_output(&self) -> f64 {
        Self::load(&self.mean_output)
    }
    /// Whether the loop is settled enough to start an experiment: mean |e|
    /// over the last second at most `max_error`, and the mean output steady
    /// within `max_drift` over the last two whole seconds and the sliding one.
    pub fn settled(&self, max_error: f64, max_drift: f64) -> bool {
        let u = self.mean_output();
        let (latest, previous) = (
            Self::load(&self.settled_output),
            Self::load(&self.previous_output),
        );
        self.fault.load(Ordering::Relaxed) == 0
            && self.mean_abs_error() <= max_error
            && (u - latest).abs() <= max_drift
            && (latest - previous).abs() <= max_drift
    }
}

impl AxisShared {
    /// Publishes what tick just did for the supervisor and the metrics:
    /// the measurement, output, mode (from the loop's phase), controller,
    /// drive health and the sliding means a retune starts from.
    #[inline]
    fn publish(&self, lp: &AxisLoop) {
        let store = |a: &AtomicU64, v: f64| a.store(v.to_bits(), Ordering::Relaxed);
        store(&self.measurement, lp.measurement);
        store(&self.output, lp.output);
        self.mode.store(lp.mode().wire(), Ordering::Relaxed);
        self.active_id.store(lp.active_id(), Ordering::Relaxed);
        self.drive.store(&lp.drive_health());
        store(&self.mean_abs_dy, lp.abs_dy.mean());
        store(&self.mean_abs_error, lp.abs_error.mean());
        let (previous, latest) = lp.mean_output.wrap_means();
        store(&self.settled_output, latest);
        store(&self.previous_output, previous);
        let mean = if lp.mean_output.is_full() {
            lp.mean_output.mean()
        } else {
            f64::NAN
        };
        store(&self.mean_output, mean);
    }
}

type Node = iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>;
type PubSub<T> = iceoryx2::service::port_factory::publish_subscribe::PortFactory<
    iceoryx2::prelude::ipc::Service,
    T,
    (),
>;

/// An axis's iceoryx2 ports, on one node made on the thread that ticks it
/// (iceoryx2 ports are `!Send`): its telemetry publisher and its setpoint
/// subscriber, each `None` (with a warning) when it could not be made — the
/// loop runs without it. Fields drop in order: the ports before the node.
pub(super) struct LoopPorts {
    pub(super) telemetry: Option<(
        PubSub<Telemetry>,
        iceoryx2::port::publisher::Publisher<iceoryx2::prelude::ipc::Service, Telemetry, ()>,
    )>,
    pub(super) setpoints: Option<(
        PubSub<ipc::SetpointSample>,
        iceoryx2::port::subscriber::Subscriber<
            iceoryx2::prelude::ipc::Service,
            ipc::SetpointSample,
            (),
        >,
    )>,
    _node: Option<Node>,
}

impl LoopPorts {
    /// The ports of `axis` under `prefix`.
    pub(super) fn of(prefix: &str, axis: &str) -> Self {
        let node = match ipc::with_retry("the loop's node", || {
            ipc::node(&format!("fractune-loop-{axis}"))
        }) {
            Ok(n) => n,
            Err(e) => {
                tracing::warn!("axis {axis}: no telemetry and no setpoint stream: {e:#}");
                return LoopPorts {
                    telemetry: None,
                    setpoints: None,
                    _node: None,
                };
            }
        };
        let telemetry = ipc::with_retry("telemetry", || -> anyhow::Result<_> {
            let service = ipc::telemetry(&node, prefix, axis)?;
            let publisher = service
                .publisher_builder()
                .create()
                .map_err(|e| anyhow::anyhow!("telemetry publisher: {e:?}"))?;
            Ok((service, publisher))
        })
        .map_err(|e| tracing::warn!("axis {axis}: no telemetry: {e:#}"))
        .ok();
        let setpoints = ipc::with_retry("setpoint stream", || -> anyhow::Result<_> {
            let service = ipc::setpoints(&node, prefix, axis)?;
            let subscriber = service
                .subscriber_builder()
                .buffer_size(ipc::SETPOINT_BUFFER)
                .create()
                .map_err(|e| anyhow::anyhow!("setpoint subscriber: {e:?}"))?;
            Ok((service, subscriber))
        })
        .map_err(|e| tracing::warn!("axis {axis}: no setpoint stream: {e:#}"))
        .ok();
        LoopPorts {
            telemetry,
            setpoints,
            _node: Some(node),
        }
    }
}

/// The supervisor's end of one loop.
pub struct LoopHandle {
    /// The loop's atomics.
    pub shared: Arc<AxisShared>,
    /// Commands to the loop.
    pub commands: SyncSender<Command>,
    /// Events from the loop.
    pub events: Receiver<Event>,
    /// The thread that ticks it (alone, or with the other axes of its group).
    pub thread: LoopThread,
}

/// One axis to start: its config, the controller it runs and its rollback target.
pub type Start<'a> = (&'a ReadyAxis, Box<Active>, Option<Box<Active>>);

/// Starts the loop of `axis` running `active` (for `ticks` ticks, forever if
/// `None`, until SIGTERM/SIGINT sets [`systemd::SHUTDOWN`]), publishing
/// telemetry under `prefix`, on a thread of its own.
pub fn spawn(
    axis: &ReadyAxis,
    active: Box<Active>,
    previous: Option<Box<Active>>,
    ticks: Option<u64>,
    prefix: &str,
    daemon: &crate::config::DaemonConfig,
) -> anyhow::Result<LoopHandle> {
    let cpu = axis.config.cpu;
    let mut handles = spawn_group(vec![(axis, active, previous)], ticks, prefix, daemon, cpu)?;
    Ok(handles.remove(0))
}

/// How `n` axes of one rate are dealt onto loop threads: round-robin onto
/// `min(CPUs, n)` threads (axis `i` on thread `i mod threads`, in order),
/// each pinned to its own CPU when there is more than one; per thread, its
/// axes' indices and its CPU.
pub fn deal(n: usize) -> Vec<(Vec<usize>, Option<usize>)> {
    let cpus = std::thread::available_parallelism().map_or(1, |c| c.get());
    let threads = cpus.min(n);
    (0..threads)
        .map(|t| {
            (
                (t..n).step_by(threads).collect(),
                (threads > 1).then_some(t),
            )
        })
        .collect()
}

/// Starts the loops of `axes` (one rate) on one thread that ticks them in
/// this order every period (`cpu`: the CPU it is pinned to).
pub fn spawn_group(
    axes: Vec<Start<'_>>,
    ticks: Option<u64>,
    prefix: &str,
    daemon: &crate::config::DaemonConfig,
    cpu: Option<usize>,
) -> anyhow::Result<Vec<LoopHandle>> {
    let mut loops = Vec::new();
    let mut ends = Vec::new();
    for (axis, active, previous) in axes {
        let (command_tx, command_rx) = sync_channel(CHANNEL_DEPTH);
        let (event_tx, event_rx) = sync_channel(CHANNEL_DEPTH);
        let drive = axis
            .backend
            .open()
            .map_err(|e| anyhow::anyhow!("axis `{}`: its drive: {e}", axis.config.name))?;
        let active_id = active.id;
        let lp = AxisLoop::new(axis, drive, active, previous, command_rx, event_tx)?;
        let shared = Arc::new(AxisShared::new(axis, active_id, lp.stats.histogram()));
        ends.push((Arc::clone(&shared), command_tx, event_rx));
        loops.push((lp, shared));
    }
    if let Some(w) = loops
        .windows(2)
        .find(|w| w[0].0.period_ns != w[1].0.period_ns)
    {
        anyhow::bail!(
            "axes `{}` and `{}` run at different rates: one loop thread ticks one rate",
            w[0].0.name,
            w[1].0.name
        );
    }
    let name = match loops.as_slice() {
        [(lp, _)] => format!("loop-{}", lp.name),
        [(first, _), ..] => format!("loops-{}+{}", first.name, loops.len() - 1),
        [] => return Ok(Vec::new()),
    };
    let prefix = prefix.to_string();
    let rt = realtime::ThreadSettings {
        priority: daemon.loop_priority(),
        cpu,
    };
    let count = loops.len();
    // What the thread runs, for its warnings: the axes, not the thread.
    let names: Vec<&str> = loops.iter().map(|(lp, _)| lp.name.as_str()).collect();
    let who = match names.as_slice() {
        [one] => format!("axis {one}"),
        many => format!("axes {}", many.join(", ")),
    };
    let thread = std::thread::Builder::new().name(name).spawn(move || {
        loop_thread::run_group(
            &who,
            || {
                loops
                    .into_iter()
                    .map(|(lp, shared)| loop_thread::Member::new(lp, shared, &prefix))
                    .collect()
            },
            ticks,
            rt,
        )
    })?;
    Ok(ends
        .into_iter()
        .zip(LoopThread::of(thread, count))
        .map(|((shared, commands, events), thread)| LoopHandle {
            shared,
            commands,
            events,
            thread,
        })
        .collect())
}
