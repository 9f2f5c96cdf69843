//! `fractune bench loop`: the daemon's loop thread (absolute `clock_nanosleep`
//! deadlines, the real tick: controller, simulator, telemetry) against a
//! `tokio::time::interval` loop doing the same controller work, run side by
//! side in one process so both see the same machine.

use super::output::print_json;
use crate::config::{DEFAULT_CONFIG, load};
use crate::rt::clock;
use crate::rt::command::Active;
use crate::rt::stats::{TimingStats, TimingSummary};
use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use fractune_drivers::sim::{SimOptions, SimulatedAxis};
use serde_json::{Map, json};

/// `fractune bench`.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// What to measure.
    #[command(subcommand)]
    pub what: BenchCommand,
}

/// Benchmarks.
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Period error of the daemon's loop thread against a tokio interval loop.
    Loop(LoopArgs),
    /// A loop against real transports (CAN, Modbus TCP) with simulated peers:
    /// period error and round trip per axis.
    Drive(super::bench_drive::DriveArgs),
}

/// `fractune bench loop`.
#[derive(Debug, Args)]
pub struct LoopArgs {
    /// Loop rate (Hz).
    #[arg(long, default_value_t = 1000.0, value_parser = super::parse_finite)]
    pub rate: f64,
    /// Duration of each loop (s).
    #[arg(long, default_value_t = 10.0, value_parser = super::parse_finite)]
    pub seconds: f64,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Runs `fractune bench`.
pub fn run(a: BenchArgs) -> Result<()> {
    match a.what {
        BenchCommand::Loop(l) => bench_loop(&l),
        BenchCommand::Drive(d) => super::bench_drive::run(&d),
    }
}

fn bench_loop(a: &LoopArgs) -> Result<()> {
    if !(a.rate > 0.0 && a.rate <= 20_000.0) {
        bail!("--rate {} must be in (0, 20000] Hz", a.rate);
    }
    if !(a.seconds > 0.0 && a.seconds <= 3600.0) {
        bail!("--seconds {} must be in (0, 3600]", a.seconds);
    }
    // The default config's servo axis at the requested rate.
    let text = DEFAULT_CONFIG.replacen("rate_hz = 1000.0", &format!("rate_hz = {:?}", a.rate), 1);
    let loaded = load(&text, "built-in sim.toml").context("the benchmark axis")?;
    let axis = loaded.axes[0].clone();
    let ticks = (a.seconds * a.rate).round() as u64;
    let prefix = format!("fractune-bench-{}", std::process::id());
    let daemon = loaded.daemon.clone();
    let active = Active::new(0, coefficients(&axis)?);
    let tokio_axis = axis.clone();
    let tokio_rate = a.rate;
    let tokio_thread = std::thread::Builder::new()
        .name("bench-tokio".into())
        .spawn(move || tokio_loop(&tokio_axis, tokio_rate, ticks))?;
    let handle = crate::rt::spawn(&axis, active, None, Some(ticks), &prefix, &daemon)?;
    let report = handle
        .thread
        .join()
        .map_err(|_| anyhow::anyhow!("the loop thread panicked"))?;
    let tokio = tokio_thread
        .join()
        .map_err(|_| anyhow::anyhow!("the tokio loop panicked"))??;
    let d = report.timing;
    let ratio = |t: f64, d: f64| if d > 0.0 { t / d } else { f64::INFINITY };
    let mut out = Map::new();
    out.insert("rate_hz".into(), json!(a.rate));
    out.insert("seconds".into(), json!(a.seconds));
    out.insert("daemon_loop".into(), json!(d));
    out.insert("tokio_interval".into(), json!(tokio));
    out.insert(
        "tokio_over_daemon".into(),
        json!({"p50": ratio(tokio.p50_us, d.p50_us), "p99": ratio(tokio.p99_us, d.p99_us),
               "max": ratio(tokio.max_us, d.max_us)}),
    );
    if a.json {
        return print_json(&out);
    }
    for (name, t) in [("daemon loop", d), ("tokio interval", tokio)] {
        println!(
            "{name:<15} {} periods at {} Hz: period error p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs, {} overruns",
            t.periods, a.rate, t.p50_us, t.p99_us, t.max_us, t.overruns
        );
    }
    println!(
        "tokio / daemon: p50 ×{:.1}, p99 ×{:.1}",
        ratio(tokio.p50_us, d.p50_us),
        ratio(tokio.p99_us, d.p99_us)
    );
    Ok(())
}

fn coefficients(
    axis: &crate::config::ReadyAxis,
) -> Result<fractune_tuning::discrete::DiscreteCoefficients> {
    Ok(fractune_tuning::discrete::DiscreteCoefficients::with_fir(
        axis.discrete.sections.clone(),
        axis.discrete.fir.clone(),
        axis.discrete.ts,
        axis.config.output_min,
        axis.config.output_max,
    )?)
}

/// The same controller and simulator work on a `tokio::time::interval`.
fn tokio_loop(axis: &crate::config::ReadyAxis, rate: f64, ticks: u64) -> Result<TimingSummary> {
    let coeffs = coefficients(axis)?;
    let mut state = coeffs.zero_state();
    let plant = axis.plant.as_ref().ok_or_else(|| {
        anyhow::anyhow!(
            "axis `{}` has no plant to simulate: `bench loop` runs on simulated axes",
            axis.config.name
        )
    })?;
    let mut sim = SimulatedAxis::new(plant, 1.0 / rate, SimOptions::default())?;
    let period_ns = (1e9 / rate).round() as u64;
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_time()
        .build()?;
    let setpoint = axis.config.setpoint;
    Ok(runtime.block_on(async move {
        let mut stats = TimingStats::default();
        let mut interval = tokio::time::interval(std::time::Duration::from_nanos(period_ns));
        interval.tick().await;
        let mut last = clock::now_ns();
        for k in 0..ticks {
            let y = sim.measure();
            let u = coeffs.process(&mut state, setpoint - y);
            sim.apply(u);
            let deadline = last + period_ns;
            if clock::now_ns() > deadline {
                stats.record_overrun(k, 0);
            }
            interval.tick().await;
            let now = clock::now_ns();
            stats.record_period(now.abs_diff(last + period_ns));
            last = now;
        }
        stats.summary()
    }))
}
