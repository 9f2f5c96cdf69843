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
    /// The retune walk (tune → apply → validation) on every axis, N rounds,
    /// under CPU load: applies validated, |Δy| and |Δu| at the swaps, |e|
    /// after the experiments, overruns.
    Retune(super::bench_retune::RetuneArgs),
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
    /// Busy threads (spinning, normal scheduling, pinned round-robin to the
    /// CPUs) beside the loops for the whole run: a loaded cell controller.
    #[arg(long, default_value_t = 0)]
    pub load: usize,
    /// Scrape the metrics endpoint (`/metrics`, as Prometheus does) every MS
    /// milliseconds beside the loops: the run is made twice, without and with
    /// the scrape, and the two daemon loops compared.
    #[arg(long, value_name = "MS", value_parser = super::parse_positive)]
    pub scrape: Option<f64>,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Runs `fractune bench`.
pub fn run(a: BenchArgs) -> Result<()> {
    match a.what {
        BenchCommand::Loop(l) => bench_loop(&l),
        BenchCommand::Drive(d) => super::bench_drive::run(&d),
        BenchCommand::Retune(r) => super::bench_retune::run(&r),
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
    let quiet = measure(a, &axis, &loaded.daemon, None)?;
    let mut out = quiet.json(a);
    out.insert(
        "realtime_priority".into(),
        json!(loaded.daemon.loop_priority()),
    );
    let scraped = match a.scrape {
        Some(ms) => {
            let run = measure(a, &axis, &loaded.daemon, Some(ms))?;
            out.insert("scraped".into(), serde_json::Value::Object(run.json(a)));
            out.insert("scrape_ms".into(), json!(ms));
            out.insert("scrapes".into(), json!(run.scrapes));
            let (q, s) = (quiet.daemon, run.daemon);
            out.insert(
                "scraped_over_quiet".into(),
                json!({"p50": ratio(s.p50_us, q.p50_us), "p99": ratio(s.p99_us, q.p99_us),
                       "max": ratio(s.max_us, q.max_us)}),
            );
            Some((ms, run))
        }
        None => None,
    };
    let daemon = &loaded.daemon;
    let (d, tokio, bare) = (quiet.daemon, quiet.tokio, quiet.bare);
    if a.json {
        return print_json(&out);
    }
    println!(
        "{} busy thread(s) beside the loops; loops at SCHED_FIFO {}",
        a.load,
        daemon
            .loop_priority()
            .map_or("off".to_string(), |p| p.to_string())
    );
    for (name, t) in [
        ("daemon loop", d),
        ("tokio interval", tokio),
        ("bare loop", bare),
    ] {
        println!(
            "{name:<15} {} periods at {} Hz: period error p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs, {} overruns",
            t.periods, a.rate, t.p50_us, t.p99_us, t.max_us, t.overruns
        );
    }
    println!(
        "tokio / daemon: p50 ×{:.1}, p99 ×{:.1}; daemon / bare: p99 ×{:.2}",
        ratio(tokio.p50_us, d.p50_us),
        ratio(tokio.p99_us, d.p99_us),
        ratio(d.p99_us, bare.p99_us)
    );
    if let Some((ms, run)) = scraped {
        let s = run.daemon;
        println!(
            "with a scrape every {ms} ms ({} scrapes): daemon loop p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs (bare p99 {:.1} µs); scraped / quiet p99 ×{:.2}, daemon / bare p99 ×{:.2}",
            run.scrapes,
            s.p50_us,
            s.p99_us,
            s.max_us,
            run.bare.p99_us,
            ratio(s.p99_us, d.p99_us),
            ratio(s.p99_us, run.bare.p99_us)
        );
    }
    Ok(())
}

fn ratio(t: f64, d: f64) -> f64 {
    if d > 0.0 { t / d } else { f64::INFINITY }
}

/// One run of the three loops side by side.
struct Run {
    daemon: TimingSummary,
    tokio: TimingSummary,
    bare: TimingSummary,
    /// Scrapes of `/metrics` completed beside the loops.
    scrapes: u64,
}

impl Run {
    fn json(&self, a: &LoopArgs) -> Map<String, serde_json::Value> {
        let (d, tokio, bare) = (self.daemon, self.tokio, self.bare);
        let mut out = Map::new();
        out.insert("rate_hz".into(), json!(a.rate));
        out.insert("seconds".into(), json!(a.seconds));
        out.insert("daemon_loop".into(), json!(d));
        out.insert("tokio_interval".into(), json!(tokio));
        out.insert("bare_loop".into(), json!(bare));
        out.insert("load_threads".into(), json!(a.load));
        out.insert(
            "daemon_over_bare".into(),
            json!({"p50": ratio(d.p50_us, bare.p50_us), "p99": ratio(d.p99_us, bare.p99_us),
                   "max": ratio(d.max_us, bare.max_us)}),
        );
        out.insert(
            "tokio_over_daemon".into(),
            json!({"p50": ratio(tokio.p50_us, d.p50_us), "p99": ratio(tokio.p99_us, d.p99_us),
                   "max": ratio(tokio.max_us, d.max_us)}),
        );
        out
    }
}

/// The daemon loop, the tokio loop and the bare loop for `a.seconds`, with
/// `a.load` busy threads; with `scrape_ms`, the metrics endpoint serves the
/// loop's status (refreshed every 100 ms, as the supervisor does) and a
/// client fetches `/metrics` every `scrape_ms`.
fn measure(
    a: &LoopArgs,
    axis: &crate::config::ReadyAxis,
    daemon: &crate::config::DaemonConfig,
    scrape_ms: Option<f64>,
) -> Result<Run> {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
    let ticks = (a.seconds * a.rate).round() as u64;
    let prefix = format!("fractune-bench-{}", std::process::id());
    let active = Active::new(0, coefficients(axis)?);
    let stop = Arc::new(AtomicBool::new(false));
    let busy = busy_threads(a.load, &stop)?;
    // The machine's own limit, measured in the same run: a bare
    // clock_nanosleep loop with no work, at the loops' priority.
    let bare_priority = daemon.loop_priority();
    let bare_rate = a.rate;
    let bare_thread = std::thread::Builder::new()
        .name("bench-bare".into())
        .spawn(move || bare_loop(bare_rate, ticks, bare_priority))?;
    let tokio_axis = axis.clone();
    let tokio_rate = a.rate;
    let tokio_thread = std::thread::Builder::new()
        .name("bench-tokio".into())
        .spawn(move || tokio_loop(&tokio_axis, tokio_rate, ticks))?;
    let handle = crate::rt::spawn(axis, active, None, Some(ticks), &prefix, daemon)?;
    let scrapes = Arc::new(AtomicU64::new(0));
    let mut helpers = Vec::new();
    if let Some(ms) = scrape_ms {
        let board = Arc::new(crate::metrics::Board::default());
        let server = crate::metrics::serve("127.0.0.1:0".parse()?, Arc::clone(&board))?;
        let (shared, name) = (Arc::clone(&handle.shared), axis.config.name.clone());
        let done = Arc::clone(&stop);
        helpers.push(
            std::thread::Builder::new()
                .name("bench-board".into())
                .spawn(move || {
                    while !done.load(Ordering::Relaxed) {
                        board.publish(0, &name, shared.loop_status(), &shared.period);
                        std::thread::sleep(std::time::Duration::from_millis(100));
                    }
                })?,
        );
        let (done, count) = (Arc::clone(&stop), Arc::clone(&scrapes));
        let every = std::time::Duration::from_secs_f64(ms * 1e-3);
        helpers.push(
            std::thread::Builder::new()
                .name("bench-scrape".into())
                .spawn(move || {
                    while !done.load(Ordering::Relaxed) {
                        if scrape(server.addr).is_ok() {
                            count.fetch_add(1, Ordering::Relaxed);
                        }
                        std::thread::sleep(every);
                    }
                })?,
        );
    }
    let report = handle
        .thread
        .join()
        .map_err(|_| anyhow::anyhow!("the loop thread panicked"))?;
    let tokio = tokio_thread
        .join()
        .map_err(|_| anyhow::anyhow!("the tokio loop panicked"))??;
    let bare = bare_thread
        .join()
        .map_err(|_| anyhow::anyhow!("the bare loop panicked"))?;
    stop.store(true, Ordering::Relaxed);
    for b in busy.into_iter().chain(helpers) {
        let _ = b.join();
    }
    Ok(Run {
        daemon: report.timing,
        tokio,
        bare,
        scrapes: scrapes.load(Ordering::Relaxed),
    })
}

/// One `GET /metrics` as Prometheus makes it, read to the end.
fn scrape(addr: std::net::SocketAddr) -> std::io::Result<usize> {
    use std::io::{Read as _, Write as _};
    let mut s = std::net::TcpStream::connect_timeout(&addr, std::time::Duration::from_secs(1))?;
    s.set_read_timeout(Some(std::time::Duration::from_secs(2)))?;
    s.write_all(
        b"GET /metrics HTTP/1.0\r\nAccept: application/openmetrics-text;version=1.0.0\r\n\r\n",
    )?;
    let mut body = Vec::with_capacity(16 * 1024);
    s.read_to_end(&mut body)
}

/// `n` threads spinning until `stop`, pinned round-robin to the CPUs.
pub(super) fn busy_threads(
    n: usize,
    stop: &std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> Result<Vec<std::thread::JoinHandle<()>>> {
    let cpus = std::thread::available_parallelism().map_or(1, usize::from);
    (0..n)
        .map(|i| {
            let stop = std::sync::Arc::clone(stop);
            std::thread::Builder::new()
                .name(format!("bench-busy-{i}"))
                .spawn(move || {
                    crate::rt::realtime::apply_to_current_thread(
                        "bench-busy",
                        crate::rt::realtime::ThreadSettings {
                            priority: None,
                            cpu: Some(i % cpus),
                        },
                    );
                    let mut x = 0u64;
                    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                        x = std::hint::black_box(x.wrapping_add(1));
                    }
                })
                .map_err(anyhow::Error::from)
        })
        .collect()
}

/// A loop with no work: `clock_nanosleep` to absolute deadlines, the period
/// error of each wake-up (what `../shared/tools/loopref.c` measures).
fn bare_loop(rate: f64, ticks: u64, priority: Option<i32>) -> TimingSummary {
    crate::rt::realtime::apply_to_current_thread(
        "bench-bare",
        crate::rt::realtime::ThreadSettings {
            priority,
            cpu: None,
        },
    );
    let period_ns = (1e9 / rate).round() as u64;
    let stats = TimingStats::default();
    let start = clock::now_ns();
    let mut last = start;
    for k in 0..ticks {
        let deadline = start + (k + 1) * period_ns;
        clock::sleep_until(deadline);
        let now = clock::now_ns();
        stats.record_period(now.abs_diff(last + period_ns));
        last = now;
    }
    stats.summary()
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
    let runtime = fractune_drivers::runtime::current_thread()?;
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
