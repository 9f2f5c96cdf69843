//! The fixed-rate control loops: one OS thread per axis, absolute deadlines,
//! no allocation, locking or I/O on the tick path.
//!
//! Today the drive is the embedded simulator, stepped in lock-step with the
//! tick (it *is* the plant); the drivers issue puts real drives behind a
//! process image served by I/O tasks.

pub mod clock;
pub mod realtime;
pub mod stats;
pub mod systemd;

use crate::config::ReadyAxis;
use crate::ipc::{self, Telemetry, control};
use fractune_drivers::sim::{SimOptions, SimulatedAxis};
use fractune_tuning::discrete::{DiscreteCoefficients, DiscreteState};
use serde::Serialize;
use stats::{TimingStats, TimingSummary};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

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
    /// Axis name.
    pub name: String,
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
}

impl AxisShared {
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
}

/// One axis's loop state. Everything the tick touches is allocated here.
struct AxisLoop {
    name: String,
    period_ns: u64,
    rate_hz: f64,
    coefficients: DiscreteCoefficients,
    state: DiscreteState,
    sim: SimulatedAxis,
    setpoint: f64,
    slew_per_tick: f64,
    output: f64,
    measurement: f64,
    stats: TimingStats,
    /// Ring of |e| over the last second.
    errors: Vec<f64>,
    /// Output applied when the loop stops.
    safe_output: f64,
}

impl AxisLoop {
    fn new(axis: &ReadyAxis) -> anyhow::Result<Self> {
        let c = &axis.config;
        let ts = 1.0 / c.rate_hz;
        let crate::config::DriveConfig::Sim {
            noise_sigma, seed, ..
        } = c.drive;
        let sim = SimulatedAxis::new(
            &axis.plant,
            ts,
            SimOptions {
                noise_sigma,
                seed,
                u_min: c.output_min,
                u_max: c.output_max,
                ..SimOptions::default()
            },
        )?;
        let output = c.safety.safe_output;
        Ok(AxisLoop {
            name: c.name.clone(),
            period_ns: (1e9 / c.rate_hz).round() as u64,
            rate_hz: c.rate_hz,
            // From rest: the state that holds the safe output with zero error (a
            // bumpless state for the current error would hide a large offset).
            state: axis.coefficients.bumpless_state(output, 0.0),
            coefficients: axis.coefficients.clone(),
            sim,
            setpoint: c.setpoint,
            slew_per_tick: c.slew_per_s.map_or(f64::INFINITY, |s| s * ts),
            output,
            measurement: 0.0,
            stats: TimingStats::default(),
            errors: vec![0.0; (c.rate_hz.round() as usize).max(1)],
            safe_output: c.safety.safe_output,
        })
    }

    /// One tick: measure, control, slew-limit, clamp (in the controller), apply.
    #[inline]
    fn tick(&mut self, k: u64) {
        let y = self.sim.measure();
        let e = self.setpoint - y;
        let u = self.coefficients.process(&mut self.state, e);
        let u = u.clamp(
            self.output - self.slew_per_tick,
            self.output + self.slew_per_tick,
        );
        self.sim.apply(u);
        self.output = u;
        self.measurement = y;
        let n = self.errors.len();
        self.errors[(k as usize) % n] = e.abs();
    }

    fn run(
        mut self,
        ticks: Option<u64>,
        prefix: &str,
        shared: &AxisShared,
        rt: realtime::ThreadSettings,
    ) -> LoopReport {
        realtime::apply_to_current_thread(&self.name, rt);
        // iceoryx2 ports are !Send: created here, on the loop's own thread.
        let ipc = telemetry_publisher(prefix, &self.name);
        let start = clock::now_ns();
        let mut last = start;
        let mut k = 0u64;
        while ticks.is_none_or(|n| k < n) && !systemd::SHUTDOWN.load(Ordering::Relaxed) {
            let deadline = start + (k + 1) * self.period_ns;
            self.setpoint = shared.setpoint();
            self.tick(k);
            shared
                .measurement
                .store(self.measurement.to_bits(), Ordering::Relaxed);
            shared
                .output
                .store(self.output.to_bits(), Ordering::Relaxed);
            k += 1;
            let done = clock::now_ns();
            let late = done > deadline;
            if late {
                self.stats.record_overrun(k);
            }
            if let Some((_, _, publisher)) = &ipc {
                let sample = Telemetry {
                    time_ns: done,
                    seq: k,
                    setpoint: self.setpoint,
                    measurement: self.measurement,
                    output: self.output,
                    error: self.setpoint - self.measurement,
                    mode: 0,
                    flags: u32::from(late) << 1,
                };
                // A full or absent subscriber never blocks the loop.
                let _ = publisher.send_copy(sample);
            }
            clock::sleep_until(deadline);
            let now = clock::now_ns();
            self.stats
                .record_period(now.abs_diff(last + self.period_ns));
            last = now;
            shared.ticks.store(k, Ordering::Relaxed);
        }
        // Stopping: the drive gets its safe output.
        self.sim.apply(self.safe_output);
        self.output = self.safe_output;
        shared
            .output
            .store(self.output.to_bits(), Ordering::Relaxed);
        let n = (k as usize).min(self.errors.len()).max(1);
        LoopReport {
            name: self.name,
            ticks: k,
            rate_hz: self.rate_hz,
            timing: self.stats.summary(),
            setpoint: self.setpoint,
            measurement: self.measurement,
            output: self.output,
            mean_abs_error_last_s: self.errors.iter().take(n).sum::<f64>() / n as f64,
        }
    }
}

type TelemetryPorts = (
    iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>,
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<
        iceoryx2::prelude::ipc::Service,
        Telemetry,
        (),
    >,
    iceoryx2::port::publisher::Publisher<iceoryx2::prelude::ipc::Service, Telemetry, ()>,
);

/// The axis's telemetry publisher, or `None` (with a warning) if IPC is unavailable.
fn telemetry_publisher(prefix: &str, axis: &str) -> Option<TelemetryPorts> {
    let made = (|| -> anyhow::Result<TelemetryPorts> {
        let node = ipc::node(&format!("fractune-loop-{axis}"))?;
        let service = ipc::telemetry(&node, prefix, axis)?;
        let publisher = service
            .publisher_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("telemetry publisher: {e:?}"))?;
        Ok((node, service, publisher))
    })();
    match made {
        Ok(p) => Some(p),
        Err(e) => {
            eprintln!("warning: axis {axis}: no telemetry: {e:#}");
            None
        }
    }
}

/// Tells systemd READY once the loops run, WATCHDOG while every loop keeps
/// ticking, STOPPING at the end; serves the control service meanwhile.
fn supervise<T>(handles: &[std::thread::JoinHandle<T>], shared: &[Arc<AxisShared>], prefix: &str) {
    let server = control_server(prefix);
    systemd::notify("READY=1");
    let ticks = |s: &[Arc<AxisShared>]| -> Vec<u64> {
        s.iter().map(|a| a.ticks.load(Ordering::Relaxed)).collect()
    };
    let mut last = ticks(shared);
    let mut last_beat = std::time::Instant::now();
    while !handles.iter().all(|h| h.is_finished()) {
        std::thread::sleep(std::time::Duration::from_millis(5));
        if let Some((_, _, server)) = &server {
            serve(server, shared);
        }
        if last_beat.elapsed() >= std::time::Duration::from_millis(200) {
            last_beat = std::time::Instant::now();
            let now = ticks(shared);
            let all_alive = handles.iter().all(|h| !h.is_finished());
            if all_alive && now.iter().zip(&last).all(|(n, l)| n > l) {
                systemd::notify("WATCHDOG=1");
            }
            last = now;
        }
    }
    systemd::notify("STOPPING=1");
}

type ControlPorts = (
    iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>,
    iceoryx2::service::port_factory::request_response::PortFactory<
        iceoryx2::prelude::ipc::Service,
        control::Request,
        (),
        control::Response,
        (),
    >,
    iceoryx2::port::server::Server<
        iceoryx2::prelude::ipc::Service,
        control::Request,
        (),
        control::Response,
        (),
    >,
);

fn control_server(prefix: &str) -> Option<ControlPorts> {
    let made = (|| -> anyhow::Result<ControlPorts> {
        let node = ipc::node("fractune-daemon")?;
        let svc = control::service(&node, prefix)?;
        let server = svc
            .server_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("control server: {e:?}"))?;
        Ok((node, svc, server))
    })();
    match made {
        Ok(p) => Some(p),
        Err(e) => {
            eprintln!("warning: no control service: {e:#}");
            None
        }
    }
}

/// Answers every pending request: validated, a typed code and a message each.
fn serve(
    server: &iceoryx2::port::server::Server<
        iceoryx2::prelude::ipc::Service,
        control::Request,
        (),
        control::Response,
        (),
    >,
    shared: &[Arc<AxisShared>],
) {
    while let Ok(Some(active)) = server.receive() {
        let req: control::Request = *active;
        let _ = active.send_copy(answer(&req, shared));
    }
}

fn answer(req: &control::Request, shared: &[Arc<AxisShared>]) -> control::Response {
    use control::{Response, code, kind, pack, unpack};
    let names: Vec<&str> = shared.iter().map(|a| a.name.as_str()).collect();
    let fail = |c: u32, m: String| Response {
        code: c,
        message: pack(&m),
        ..Response::default()
    };
    if req.kind == kind::LIST {
        return Response {
            message: pack(&names.join(",")),
            ..Response::default()
        };
    }
    let axis = unpack(&req.axis);
    let Some(a) = shared.iter().find(|a| a.name == axis) else {
        return fail(
            code::UNKNOWN_AXIS,
            format!("unknown axis `{axis}` (axes: {})", names.join(", ")),
        );
    };
    match req.kind {
        kind::STATUS => {}
        kind::SETPOINT => {
            if !req.value.is_finite() {
                return fail(
                    code::INVALID,
                    format!("setpoint {} is not finite", req.value),
                );
            }
            a.setpoint.store(req.value.to_bits(), Ordering::Relaxed);
        }
        other => return fail(code::INVALID, format!("unknown request kind {other}")),
    }
    Response {
        code: code::OK,
        mode: 0,
        ticks: a.ticks.load(Ordering::Relaxed),
        setpoint: a.setpoint(),
        measurement: a.measurement(),
        output: a.output(),
        rate_hz: a.rate_hz,
        message: pack(&axis),
    }
}

/// Runs every axis on its own thread for `duration_s` (forever if `None`, until
/// SIGTERM/SIGINT sets [`systemd::SHUTDOWN`]),
/// publishing telemetry under `prefix`.
pub fn run(
    axes: &[ReadyAxis],
    duration_s: Option<f64>,
    prefix: &str,
    daemon: &crate::config::DaemonConfig,
) -> anyhow::Result<Vec<LoopReport>> {
    ipc::cleanup_dead_nodes();
    if daemon.lock_memory {
        realtime::lock_memory();
    }
    let mut handles = Vec::new();
    let mut shared = Vec::new();
    for axis in axes {
        let lp = AxisLoop::new(axis)?;
        let ticks = duration_s.map(|d| (d * axis.config.rate_hz).round() as u64);
        let name = format!("loop-{}", axis.config.name);
        let prefix = prefix.to_string();
        let rt = realtime::ThreadSettings {
            priority: daemon.realtime_priority,
            cpu: axis.config.cpu,
        };
        let state = Arc::new(AxisShared {
            name: axis.config.name.clone(),
            rate_hz: axis.config.rate_hz,
            ticks: AtomicU64::new(0),
            setpoint: AtomicU64::new(axis.config.setpoint.to_bits()),
            measurement: AtomicU64::new(0f64.to_bits()),
            output: AtomicU64::new(axis.config.safety.safe_output.to_bits()),
        });
        shared.push(Arc::clone(&state));
        handles.push(
            std::thread::Builder::new()
                .name(name)
                .spawn(move || lp.run(ticks, &prefix, &state, rt))?,
        );
    }
    supervise(&handles, &shared, prefix);
    handles
        .into_iter()
        .map(|h| {
            h.join()
                .map_err(|_| anyhow::anyhow!("a loop thread panicked"))
        })
        .collect()
}
