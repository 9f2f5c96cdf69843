//! `fractune sim-drive`: a simulated drive (a plant of the library, stepped
//! on its own clock) served as a real peer: a Modbus TCP server, a Modbus RTU
//! server on a serial port or a fresh pty, a CiA 402 node or a raw-frame
//! peer on a CAN interface. Fault injection flags make it
//! misbehave on cue for tests and demos. Prints one JSON line when it
//! serves (the bound addresses, the pty path), then runs until SIGTERM/SIGINT
//! or `--duration`.

use crate::files::load_plant;
use anyhow::{Context, Result, bail};
use clap::Args;
use fractune_drivers::modbus::server;
use fractune_drivers::sim::arm_drive::ArmPeers;
use fractune_drivers::sim::peer::{Faults, ModbusPeer, PeerState, PlantThread};
use fractune_drivers::sim::{SimOptions, Window};
use std::io::Write as _;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// `fractune sim-drive`.
#[derive(Debug, Args)]
pub struct SimDriveArgs {
    /// Plant: a built-in name (servo, vtol, ur10-joint) or a plant file; or
    /// `arm2`, the multilink paper's two-link arm as two drives — joint 1 at
    /// `--node-id`/`--unit-id`, joint 2 at the next id — each taking its
    /// joint torque (N·m) and answering its absolute joint angle (rad).
    #[arg(long)]
    pub plant: String,
    /// `arm2`: the joint angles it starts at rest at (rad; default the
    /// paper's start pose, (500, 320) mm).
    #[arg(long, value_name = "B1,B2", value_parser = parse_pose)]
    pub start: Option<[f64; 2]>,
    /// Serve Modbus TCP on this address (port 0: any free port, printed).
    #[arg(long, value_name = "HOST:PORT")]
    pub modbus_tcp: Option<String>,
    /// Serve Modbus RTU on this serial port, or on a new pty (`pty`, or
    /// `pty:LINK` to also make the symlink LINK to it).
    #[arg(long, value_name = "PATH|pty[:LINK]")]
    pub modbus_rtu: Option<String>,
    /// Be a CiA 402 node on this CAN interface.
    #[arg(long, value_name = "IFACE")]
    pub can: Option<String>,
    /// Its CANopen node id.
    #[arg(long, default_value_t = 1)]
    pub node_id: u8,
    /// Be a raw-frame drive on this CAN interface (command 0x201, feedback
    /// 0x181: i32 little-endian × 10⁻⁴ at byte 0).
    #[arg(long, value_name = "IFACE")]
    pub can_raw: Option<String>,
    /// Stop the CANopen heartbeat from this time on (s).
    #[arg(long, value_parser = super::parse_finite)]
    pub stop_heartbeat: Option<f64>,
    /// Baud rate of `--modbus-rtu` on a real port.
    #[arg(long, default_value_t = 115_200)]
    pub baud: u32,
    /// Modbus unit id it answers to.
    #[arg(long, default_value_t = 1)]
    pub unit_id: u8,
    /// Plant integration period (ms).
    #[arg(long, default_value_t = 1.0, value_parser = super::parse_finite)]
    pub period_ms: f64,
    /// SCHED_FIFO priority of the simulated drive's threads (0, the default:
    /// normal scheduling). A drive's own hardware is not slowed down by a
    /// busy host; give the stand-in e.g. 70 where its host is loaded
    /// (refused without privileges, with one warning).
    #[arg(long, default_value_t = 0)]
    pub realtime_priority: i32,
    /// Measurement noise σ.
    #[arg(long, default_value_t = 0.0, value_parser = super::parse_finite)]
    pub noise_sigma: f64,
    /// Noise seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Answer nothing from START for DURATION seconds (`START:DURATION`).
    #[arg(long, value_name = "START:DURATION", value_parser = parse_window)]
    pub silent: Option<Window>,
    /// Be in fault from START for DURATION seconds (status bit; plant input zero).
    #[arg(long, value_name = "START:DURATION", value_parser = parse_window)]
    pub fault: Option<Window>,
    /// Drop every N-th request unanswered.
    #[arg(long, default_value_t = 0)]
    pub drop_every: u32,
    /// Delay every reply (ms).
    #[arg(long, default_value_t = 0.0, value_parser = super::parse_finite)]
    pub delay_ms: f64,
    /// Stop after this many seconds (default: until SIGTERM/SIGINT).
    #[arg(long, value_parser = super::parse_finite)]
    pub duration: Option<f64>,
}

/// Parses `START:DURATION` (seconds, start ≥ 0, duration > 0).
fn parse_window(s: &str) -> Result<Window, String> {
    let (a, d) = s
        .split_once(':')
        .ok_or_else(|| format!("`{s}` is not START:DURATION"))?;
    let a = super::parse_finite(a)?;
    let d = super::parse_finite(d)?;
    if a < 0.0 || d <= 0.0 {
        return Err(format!("`{s}`: need start ≥ 0 and duration > 0"));
    }
    Ok(Window {
        start_s: a,
        duration_s: d,
    })
}

/// Parses `B1,B2` (two finite angles, rad).
fn parse_pose(s: &str) -> Result<[f64; 2], String> {
    let (a, b) = s
        .split_once(',')
        .ok_or_else(|| format!("`{s}` is not B1,B2"))?;
    Ok([
        super::parse_finite(a.trim())?,
        super::parse_finite(b.trim())?,
    ])
}

/// What `sim-drive` steps: held while it serves, stopped when dropped.
enum Stepped {
    /// One plant's thread behind one peer state.
    Plant { _thread: PlantThread },
    /// The arm's thread behind its joints' peer states.
    Arm { _arm: ArmPeers },
}

/// Starts what `a` asks for behind its peer states (one per drive).
fn start_plant(a: &SimDriveArgs, faults: Faults) -> Result<(Stepped, Vec<Arc<PeerState>>)> {
    let period = Duration::from_secs_f64(a.period_ms * 1e-3);
    if a.plant == crate::config::ARM_PLANT {
        if a.can_raw.is_some() {
            bail!(
                "--plant arm2 is two drives: serve it with --can (two CiA 402 nodes) or Modbus (two unit ids), not --can-raw"
            );
        }
        if a.node_id > 126 || a.unit_id > 246 || a.unit_id == 0 {
            bail!(
                "--plant arm2 takes two ids from --node-id {} (at most 126) and --unit-id {} (1-246)",
                a.node_id,
                a.unit_id
            );
        }
        let parameters = fractune_drivers::sim::arm::ArmParameters::default();
        let start = match a.start {
            Some(p) => p,
            None => parameters
                .inverse([0.5, 0.32], 1.0)
                .context("the paper's start pose")?,
        };
        let states = vec![PeerState::new(faults), PeerState::new(faults)];
        let arm = ArmPeers::spawn(
            fractune_drivers::sim::arm_drive::ArmSettings {
                parameters,
                start,
                period: period.as_secs_f64(),
                noise_sigma: a.noise_sigma,
                seed: a.seed,
            },
            [Arc::clone(&states[0]), Arc::clone(&states[1])],
        )?;
        return Ok((Stepped::Arm { _arm: arm }, states));
    }
    if a.start.is_some() {
        bail!("--start is the arm's start pose: only with --plant arm2");
    }
    let plant = load_plant(&a.plant)?;
    let state = PeerState::new(faults);
    let thread = PlantThread::spawn(
        &plant,
        period,
        SimOptions {
            noise_sigma: a.noise_sigma,
            seed: a.seed,
            ..SimOptions::default()
        },
        Arc::clone(&state),
    )?;
    Ok((Stepped::Plant { _thread: thread }, vec![state]))
}

/// Runs `fractune sim-drive`.
pub fn run(a: SimDriveArgs) -> Result<()> {
    if !(0.0..=10_000.0).contains(&a.delay_ms) {
        bail!(
            "--delay-ms {} must be in [0, 10000] ms",
            fractune_tuning::error::Compact(a.delay_ms)
        );
    }
    if let Some(d) = a.duration
        && !(d > 0.0 && d <= 1e7)
    {
        bail!(
            "--duration {} must be in (0, 1e7] s",
            fractune_tuning::error::Compact(d)
        );
    }
    if a.modbus_tcp.is_none() && a.modbus_rtu.is_none() && a.can.is_none() && a.can_raw.is_none() {
        bail!(
            "sim-drive serves nothing: give --modbus-tcp HOST:PORT, --modbus-rtu PATH|pty, --can IFACE or --can-raw IFACE"
        );
    }
    if !(a.period_ms > 0.0 && a.period_ms <= 100.0) {
        bail!("--period-ms {} must be in (0, 100]", a.period_ms);
    }
    if !(0..=99).contains(&a.realtime_priority) {
        bail!(
            "--realtime-priority {} must be in 0..=99",
            a.realtime_priority
        );
    }
    if a.realtime_priority > 0 {
        // Before any thread starts: the plant clock and the servers inherit it.
        crate::rt::realtime::apply_to_current_thread(
            "sim-drive",
            crate::rt::realtime::ThreadSettings {
                priority: Some(a.realtime_priority),
                cpu: None,
            },
        );
    }
    if a.delay_ms < 0.0 {
        bail!("--delay-ms {} must be non-negative", a.delay_ms);
    }
    let faults = Faults {
        silent: a.silent,
        fault: a.fault,
        drop_every: a.drop_every,
        delay: Duration::from_secs_f64(a.delay_ms * 1e-3),
        heartbeat_stop: a.stop_heartbeat,
    };
    let (_stepped, states) = start_plant(&a, faults)?;
    crate::rt::systemd::install_signal_handlers();
    let runtime =
        fractune_drivers::runtime::current_thread().context("cannot start the runtime")?;
    runtime.block_on(serve(&a, states))
}

async fn serve(a: &SimDriveArgs, states: Vec<Arc<PeerState>>) -> Result<()> {
    let mut ready = serde_json::Map::new();
    ready.insert("plant".into(), a.plant.clone().into());
    ready.insert("unit_id".into(), a.unit_id.into());
    // One unit id and node id per drive, from the given ones up.
    let units: Vec<(Arc<PeerState>, u8)> = states
        .iter()
        .zip(a.unit_id..)
        .map(|(s, id)| (Arc::clone(s), id))
        .collect();
    let nodes: Vec<(Arc<PeerState>, u8)> = states
        .iter()
        .zip(a.node_id..)
        .map(|(s, id)| (Arc::clone(s), id))
        .collect();
    let peer = || ModbusPeer::units(units.clone()).context("distinct unit ids");
    if states.len() > 1 {
        ready.insert(
            "unit_ids".into(),
            units.iter().map(|(_, id)| *id).collect::<Vec<_>>().into(),
        );
    }
    let mut tasks = Vec::new();
    if let Some(address) = &a.modbus_tcp {
        let listener = std::net::TcpListener::bind(address)
            .with_context(|| format!("--modbus-tcp {address}: cannot listen"))?;
        let bound = listener.local_addr()?;
        ready.insert("modbus_tcp".into(), bound.to_string().into());
        tasks.push((
            "modbus-tcp",
            tokio::spawn(server::serve_tcp(listener, peer()?)),
        ));
    }
    // Held while serving: the pty's slave end (so the master never hangs up).
    let mut _slave = None;
    if let Some(spec) = &a.modbus_rtu {
        let peer = peer()?;
        let port = if let Some(link) = spec.strip_prefix("pty") {
            let (master, slave, path) = server::pty_pair()?;
            _slave = Some(slave);
            if let Some(link) = link.strip_prefix(':') {
                let _ = std::fs::remove_file(link);
                std::os::unix::fs::symlink(&path, link).with_context(|| {
                    format!("--modbus-rtu {spec}: cannot link {link} to {path}")
                })?;
            }
            ready.insert("modbus_rtu".into(), path.into());
            master
        } else {
            let port = server::open_port(spec, a.baud).context("--modbus-rtu")?;
            ready.insert("modbus_rtu".into(), spec.clone().into());
            port
        };
        tasks.push(("modbus-rtu", tokio::spawn(server::serve_rtu(port, peer))));
    }
    if let Some(iface) = &a.can {
        ready.insert("can".into(), iface.clone().into());
        ready.insert("node_id".into(), a.node_id.into());
        if nodes.len() > 1 {
            ready.insert(
                "node_ids".into(),
                nodes.iter().map(|(_, id)| *id).collect::<Vec<_>>().into(),
            );
        }
        // One node per drive, each on its own socket of the interface.
        for (state, node) in nodes.iter().cloned() {
            let sock = fractune_drivers::can::open(iface).context("--can")?;
            tasks.push((
                "CiA 402 node",
                tokio::spawn(async move {
                    fractune_drivers::sim::can_peer::serve_cia402(sock, state, node)
                        .await
                        .map_err(std::io::Error::other)
                }),
            ));
        }
    }
    if let Some(iface) = &a.can_raw {
        let sock = fractune_drivers::can::open(iface).context("--can-raw")?;
        ready.insert("can_raw".into(), iface.clone().into());
        let state = Arc::clone(&states[0]);
        tasks.push((
            "raw CAN peer",
            tokio::spawn(async move {
                fractune_drivers::sim::can_peer::serve_raw(sock, state)
                    .await
                    .map_err(std::io::Error::other)
            }),
        ));
    }
    {
        let mut out = std::io::stdout().lock();
        writeln!(out, "{}", serde_json::Value::Object(ready))?;
        out.flush()?;
    }
    let start = Instant::now();
    let until = a.duration.map(Duration::from_secs_f64);
    loop {
        tokio::time::sleep(Duration::from_millis(20)).await;
        if crate::rt::systemd::SHUTDOWN.load(std::sync::atomic::Ordering::Relaxed)
            || until.is_some_and(|d| start.elapsed() >= d)
        {
            return Ok(());
        }
        for (name, task) in &mut tasks {
            if task.is_finished() {
                return match task.await {
                    Ok(Ok(())) => Err(anyhow::anyhow!("the {name} server stopped")),
                    Ok(Err(e)) => Err(anyhow::anyhow!("the {name} server failed: {e}")),
                    Err(e) => Err(anyhow::anyhow!("the {name} server panicked: {e}")),
                };
            }
        }
    }
}
