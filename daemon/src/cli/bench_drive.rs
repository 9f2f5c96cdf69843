//! `fractune bench drive`: a loop at a fixed rate against real transports,
//! each axis with its simulated drive served as a real peer in this process
//! (CiA 402 nodes on a CAN interface, Modbus TCP servers on loopback). Per
//! axis: the period error of the loop thread (absolute deadlines, as in the
//! daemon) and the round trip the loop sees, from writing a command to the
//! fresh feedback of that exchange (CAN: RPDO + SYNC → TPDO; Modbus: write
//! the command, read the feedback), and the ticks whose feedback missed the
//! period.

use super::output::print_json;
use crate::rt::clock;
use crate::rt::stats::{TimingStats, TimingSummary};
use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use fractune_drivers::Drive;
use fractune_drivers::can::cia402::Mode;
use fractune_drivers::can::master::Cia402Settings;
use fractune_drivers::modbus::{LinkSettings, Register, Table, Transport};
use fractune_drivers::sim::SimOptions;
use fractune_drivers::sim::can_peer::{self, TORQUE_SCALE};
use fractune_drivers::sim::peer::{Faults, ModbusPeer, PeerState, PlantThread, address};
use serde::Serialize;
use serde_json::{Map, json};
use std::sync::Arc;
use std::time::Duration;

/// Transports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum BenchTransport {
    /// CiA 402 over SocketCAN.
    Can,
    /// Modbus TCP on loopback.
    ModbusTcp,
}

/// `fractune bench drive`.
#[derive(Debug, Args)]
pub struct DriveArgs {
    /// Transport.
    #[arg(long, value_enum)]
    pub transport: BenchTransport,
    /// Loop rate (Hz).
    #[arg(long, default_value_t = 1000.0, value_parser = super::parse_finite)]
    pub rate: f64,
    /// Axes (each its own loop thread, drive and peer).
    #[arg(long, default_value_t = 1)]
    pub axes: u8,
    /// Duration (s).
    #[arg(long, default_value_t = 5.0, value_parser = super::parse_finite)]
    pub seconds: f64,
    /// CAN interface (`--transport can`).
    #[arg(long, default_value = "vcan0")]
    pub interface: String,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// One axis's figures.
#[derive(Debug, Clone, Serialize)]
struct AxisFigures {
    period_error: TimingSummary,
    round_trip_p50_us: f64,
    round_trip_p99_us: f64,
    round_trip_max_us: f64,
    /// Ticks whose feedback did not arrive within 0.8 period.
    missed: u64,
    ticks: u64,
    /// Feedback samples the drive delivered during the run.
    samples: u64,
}

/// Runs `fractune bench drive`.
pub fn run(a: &DriveArgs) -> Result<()> {
    if !(a.rate > 0.0 && a.rate <= 5000.0) {
        bail!("--rate {} must be in (0, 5000] Hz", a.rate);
    }
    if !(a.seconds > 0.0 && a.seconds <= 600.0) {
        bail!("--seconds {} must be in (0, 600]", a.seconds);
    }
    if a.axes == 0 || a.axes > 8 {
        bail!("--axes {} must be in 1..=8", a.axes);
    }
    let period = Duration::from_secs_f64(1.0 / a.rate);
    let plant = fractune_tuning::Plant::fopdt(1.0, 0.05, 0.0)?;
    let mut keep = Vec::new();
    let mut drives: Vec<Box<dyn Drive>> = Vec::new();
    for i in 0..a.axes {
        let state = PeerState::new(Faults::default());
        keep.push(PlantThread::spawn(
            &plant,
            Duration::from_millis(1),
            SimOptions::default(),
            Arc::clone(&state),
        )?);
        drives.push(match a.transport {
            BenchTransport::Can => {
                let node = 11 + i;
                serve(format!("node {node}"), {
                    let (iface, state) = (a.interface.clone(), Arc::clone(&state));
                    move || async move {
                        let sock = fractune_drivers::can::open(&iface)?;
                        can_peer::serve_cia402(sock, state, node).await?;
                        Ok(())
                    }
                });
                Box::new(fractune_drivers::can::master::start(Cia402Settings {
                    interface: a.interface.clone(),
                    node,
                    mode: Mode::Torque,
                    feedback: Mode::Torque.own_feedback(),
                    sync: true,
                    period,
                    heartbeat_ms: 100,
                    master_heartbeat_ms: 100,
                    master_node: 127,
                    sdo_timeout: Duration::from_millis(500),
                    command_scale: TORQUE_SCALE,
                    feedback_scale: TORQUE_SCALE,
                })?)
            }
            BenchTransport::ModbusTcp => {
                let listener = std::net::TcpListener::bind("127.0.0.1:0")?;
                let at = listener.local_addr()?;
                let peer = ModbusPeer::new(Arc::clone(&state), 1);
                serve(format!("modbus {at}"), move || async move {
                    fractune_drivers::modbus::server::serve_tcp(listener, peer).await?;
                    Ok(())
                });
                let f32_at = Register::f32;
                Box::new(fractune_drivers::modbus::start(LinkSettings {
                    transport: Transport::Tcp(at),
                    unit_id: 1,
                    period,
                    timeout: Duration::from_millis(50),
                    feedback_every: 1,
                    feedback: f32_at(Table::Input, address::FEEDBACK_F32),
                    command: f32_at(Table::Holding, address::COMMAND_F32),
                    status: None,
                    enable_coil: Some(address::ENABLE_COIL),
                })?)
            }
        });
    }
    // Until every drive delivers feedback (configuration, connection).
    let t0 = std::time::Instant::now();
    for d in &mut drives {
        while !d.read().fresh {
            d.write(0.1);
            std::thread::sleep(period);
            if t0.elapsed() > Duration::from_secs(20) {
                bail!("a drive gave no feedback within 20 s: {:?}", d.health());
            }
        }
    }
    let ticks = (a.seconds * a.rate).round() as u64;
    let rate = a.rate;
    let threads: Vec<_> = drives
        .into_iter()
        .enumerate()
        .map(|(i, d)| {
            std::thread::Builder::new()
                .name(format!("bench-axis-{i}"))
                .spawn(move || measure(d, rate, ticks))
        })
        .collect::<std::io::Result<_>>()?;
    let figures: Vec<AxisFigures> = threads
        .into_iter()
        .map(|t| {
            t.join()
                .map_err(|_| anyhow::anyhow!("an axis thread panicked"))
        })
        .collect::<Result<_>>()?;
    drop(keep);
    let mut out = Map::new();
    out.insert("transport".into(), json!(format!("{:?}", a.transport)));
    out.insert("rate_hz".into(), json!(a.rate));
    out.insert("axes".into(), json!(figures));
    if a.json {
        return print_json(&out);
    }
    for (i, f) in figures.iter().enumerate() {
        println!(
            "axis {i}: {} ticks at {} Hz: period error p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs; round trip p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs; {} missed",
            f.ticks,
            a.rate,
            f.period_error.p50_us,
            f.period_error.p99_us,
            f.period_error.max_us,
            f.round_trip_p50_us,
            f.round_trip_p99_us,
            f.round_trip_max_us,
            f.missed
        );
    }
    Ok(())
}

/// Runs a peer on its own runtime thread (errors are printed: the bench's
/// drives then report no feedback).
fn serve<F, Fut>(what: String, f: F)
where
    F: FnOnce() -> Fut + Send + 'static,
    Fut: std::future::Future<Output = Result<()>>,
{
    let name = what.clone();
    let started = fractune_drivers::runtime::spawn_on_own_thread(&name, move || async move {
        if let Err(e) = f().await.context(what) {
            eprintln!("{e:#}");
        }
    });
    if let Err(e) = started {
        eprintln!("{name}: {e}");
    }
}

/// The loop: at each absolute deadline write a command and wait (polling)
/// for the fresh feedback of that exchange.
fn measure(mut drive: Box<dyn Drive>, rate: f64, ticks: u64) -> AxisFigures {
    let period_ns = (1e9 / rate).round() as u64;
    let mut stats = TimingStats::default();
    let mut rtt: Vec<u64> = Vec::with_capacity(ticks as usize);
    let mut missed = 0;
    let samples0 = drive.health().samples;
    let start = clock::now_ns() + period_ns;
    clock::sleep_until(start);
    let mut last = start;
    for k in 0..ticks {
        // A late sample of an earlier exchange must not count as this one's.
        let _ = drive.read();
        let t = clock::now_ns();
        // A small square wave, so every exchange carries a change.
        drive.write(if (k / 50) % 2 == 0 { 0.1 } else { -0.1 });
        let budget = t + period_ns * 8 / 10;
        loop {
            if drive.read().fresh {
                rtt.push(clock::now_ns() - t);
                break;
            }
            let now = clock::now_ns();
            if now > budget {
                missed += 1;
                break;
            }
            // Yield for the first 100 µs (a sleep's ~50 µs timer slack would
            // blur a fast link's figure), then sleep (a slow link must not
            // starve its own backend of the CPU).
            if now - t < 100_000 {
                std::thread::yield_now();
            } else {
                std::thread::sleep(Duration::from_micros(20));
            }
        }
        let deadline = start + (k + 1) * period_ns;
        if clock::now_ns() > deadline {
            stats.record_overrun(k, 0);
        }
        clock::sleep_until(deadline);
        let now = clock::now_ns();
        stats.record_period(now.abs_diff(last + period_ns));
        last = now;
    }
    rtt.sort_unstable();
    let pct = |p: f64| {
        rtt.get(((rtt.len() as f64 - 1.0) * p).round() as usize)
            .map_or(f64::NAN, |&v| v as f64 / 1e3)
    };
    AxisFigures {
        period_error: stats.summary(),
        round_trip_p50_us: pct(0.5),
        round_trip_p99_us: pct(0.99),
        round_trip_max_us: rtt.last().map_or(f64::NAN, |&v| v as f64 / 1e3),
        missed,
        ticks,
        samples: drive.health().samples - samples0,
    }
}
