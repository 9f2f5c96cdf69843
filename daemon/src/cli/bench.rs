//! `fractune bench loop`: the daemon's loop thread (absolute `clock_nanosleep`
//! deadlines, the real tick: controller, simulator, telemetry) against a
//! `tokio::time::interval` loop doing the same controller work, run side by
//! side in one process so both see the same machine.

use super::load::{bare_loop, coefficients};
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

/// `--threads` of `bench loop`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ThreadsArg {
    /// One thread per axis.
    PerAxis,
    /// One thread per CPU.
    PerCore,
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
    /// milliseconds beside the loops, in alternate one-second segments: the
    /// loops' period errors with and without the scrape, from the same run.
    #[arg(long, value_name = "MS", value_parser = super::parse_positive)]
    pub scrape: Option<f64>,
    /// Run N copies of the servo in one process (after one alone, in the
    /// same invocation) beside the bare reference loop: each axis's period
    /// error against the single axis's, and the CPU per axis-second.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..=256), conflicts_with = "scrape")]
    pub axes: Option<u32>,
    /// With --axes: how the loops are put on threads (`[daemon]
    /// loop_threads`): `per-axis`, or `per-core` (the axes on one thread
    /// per CPU, ticked in order each period).
    #[arg(long, value_enum, default_value = "per-axis", requires = "axes")]
    pub threads: ThreadsArg,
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
    if let Some(n) = a.axes {
        let mut daemon = loaded.daemon.clone();
        daemon.loop_threads = match a.threads {
            ThreadsArg::PerAxis => crate::config::LoopThreads::PerAxis,
            ThreadsArg::PerCore => crate::config::LoopThreads::PerCore,
        };
        let v = super::bench_axes::run(&axis, &daemon, n as usize, a.rate, a.seconds, a.load)?;
        if a.json {
            println!("{v}");
            return Ok(());
        }
        println!(
            "{n} axes at {} Hz, {} s, {} busy thread(s): worst axis p99 {:.0} µs (one axis alone {:.0} µs: ×{:.2}; bare loop {:.0} µs), {} overruns, {:.1} ms CPU per axis-second",
            a.rate,
            a.seconds,
            a.load,
            v["worst_p99_us"].as_f64().unwrap_or(f64::NAN),
            v["single_axis_p99_us"].as_f64().unwrap_or(f64::NAN),
            v["worst_over_single_p99"].as_f64().unwrap_or(f64::NAN),
            v["reference_p99_us"].as_f64().unwrap_or(f64::NAN),
            v["overruns"],
            v["cpu_ms_per_axis_s"].as_f64().unwrap_or(f64::NAN)
        );
        return Ok(());
    }
    let quiet = measure(a, &axis, &loaded.daemon, a.scrape)?;
    let mut out = quiet.json(a);
    out.insert(
        "realtime_priority".into(),
        json!(loaded.daemon.loop_priority()),
    );
    if let Some(seg) = &quiet.segments {
        let (q, s) = (&seg.daemon[0], &seg.daemon[1]);
        out.insert(
            "scrape".into(),
            json!({
                "every_ms": a.scrape,
                "scrapes": quiet.scrapes,
                "segment_s": SEGMENT_S,
                "daemon_quiet": q.summary(), "daemon_scraped": s.summary(),
                "bare_quiet": seg.bare[0].summary(), "bare_scraped": seg.bare[1].summary(),
                "scraped_over_quiet": {"p50": ratio(s.percentile_us(0.5), q.percentile_us(0.5)),
                                        "p99": ratio(s.percentile_us(0.99), q.percentile_us(0.99))},
            }),
        );
    }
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
    if let (Some(ms), Some(seg)) = (a.scrape, &quiet.segments) {
        let (q, s) = (&seg.daemon[0], &seg.daemon[1]);
        println!(
            "scrape every {ms} ms in alternate {SEGMENT_S} s segments ({} scrapes): daemon p99 {:.0} µs without / {:.0} µs with (×{:.2}); bare loop p99 {:.0} / {:.0} µs",
            quiet.scrapes,
            q.percentile_us(0.99),
            s.percentile_us(0.99),
            ratio(s.percentile_us(0.99), q.percentile_us(0.99)),
            seg.bare[0].percentile_us(0.99),
            seg.bare[1].percentile_us(0.99)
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
    /// With a scrape: the period errors of the quiet (0) and scraped (1) segments.
    segments: Option<Segments>,
}

/// Length of the alternate quiet / scraped segments (s).
const SEGMENT_S: f64 = 1.0;

/// Period-error bins of the daemon and bare loops, split by segment kind.
struct Segments {
    daemon: [Bins; 2],
    bare: [Bins; 2],
}

/// A histogram's bins summed over segments.
#[derive(Clone)]
struct Bins(crate::rt::stats::PeriodSnapshot);

impl Bins {
    fn empty(like: &crate::rt::stats::PeriodSnapshot) -> Self {
        Bins(crate::rt::stats::PeriodSnapshot {
            bins: vec![0; like.bins.len()],
            sum_ns: 0,
            max_ns: 0,
        })
    }
    /// Adds what `now` counted since `before`.
    fn add(
        &mut self,
        now: &crate::rt::stats::PeriodSnapshot,
        before: &crate::rt::stats::PeriodSnapshot,
    ) {
        for ((acc, n), b) in self.0.bins.iter_mut().zip(&now.bins).zip(&before.bins) {
            *acc += n - b;
        }
    }
    fn percentile_us(&self, q: f64) -> f64 {
        self.0.percentile_us(q)
    }
    fn summary(&self) -> serde_json::Value {
        json!({"periods": self.0.count(), "p50_us": self.percentile_us(0.5),
               "p99_us": self.percentile_us(0.99), "p999_us": self.percentile_us(0.999)})
    }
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
    let busy = super::load::busy_threads(a.load, &stop)?;
    // The machine's own limit, measured in the same run: a bare
    // clock_nanosleep loop with no work, at the loops' priority.
    let bare_priority = daemon.loop_priority();
    let bare_rate = a.rate;
    let bare_stats = TimingStats::default();
    let bare_hist = bare_stats.histogram();
    let bare_thread = std::thread::Builder::new()
        .name("bench-bare".into())
        .spawn(move || bare_loop(bare_rate, ticks, bare_priority, bare_stats))?;
    let tokio_axis = axis.clone();
    let tokio_rate = a.rate;
    let tokio_thread = std::thread::Builder::new()
        .name("bench-tokio".into())
        .spawn(move || tokio_loop(&tokio_axis, tokio_rate, ticks))?;
    let handle = crate::rt::spawn(axis, active, None, Some(ticks), &prefix, daemon)?;
    let scrapes = Arc::new(AtomicU64::new(0));
    let finished = Arc::new(AtomicBool::new(false));
    let mut conductor = None;
    let mut helpers = Vec::new();
    if let Some(ms) = scrape_ms {
        let board = Arc::new(crate::metrics::Board::default());
        let server = crate::metrics::serve("127.0.0.1:0".parse()?, Arc::clone(&board))?;
        let scraping = Arc::new(AtomicBool::new(false));
        let (shared, name) = (Arc::clone(&handle.shared), axis.config.name.clone());
        let (done, count, on) = (
            Arc::clone(&finished),
            Arc::clone(&scrapes),
            Arc::clone(&scraping),
        );
        let every = std::time::Duration::from_secs_f64(ms * 1e-3);
        // As a daemon with metrics on: the board refreshed every 100 ms and
        // a scrape every `ms`, during the scraped segments only.
        helpers.push(
            std::thread::Builder::new()
                .name("bench-scrape".into())
                .spawn(move || {
                    let mut last_board =
                        std::time::Instant::now() - std::time::Duration::from_secs(1);
                    while !done.load(Ordering::Relaxed) {
                        if on.load(Ordering::Relaxed) {
                            if last_board.elapsed() >= std::time::Duration::from_millis(100) {
                                board.publish(0, &name, shared.loop_status(), &shared.period);
                                last_board = std::time::Instant::now();
                            }
                            if scrape(server.addr).is_ok() {
                                count.fetch_add(1, Ordering::Relaxed);
                            }
                        }
                        std::thread::sleep(every);
                    }
                })?,
        );
        let (done, daemon_hist) = (Arc::clone(&finished), Arc::clone(&handle.shared.period));
        let bare_hist = Arc::clone(&bare_hist);
        conductor = Some(
            std::thread::Builder::new()
                .name("bench-segments".into())
                .spawn(move || {
                    let (mut d0, mut b0) = (daemon_hist.snapshot(), bare_hist.snapshot());
                    let mut seg = Segments {
                        daemon: [Bins::empty(&d0), Bins::empty(&d0)],
                        bare: [Bins::empty(&b0), Bins::empty(&b0)],
                    };
                    let mut kind = 0;
                    while !done.load(Ordering::Relaxed) {
                        std::thread::sleep(std::time::Duration::from_secs_f64(SEGMENT_S));
                        let (d1, b1) = (daemon_hist.snapshot(), bare_hist.snapshot());
                        seg.daemon[kind].add(&d1, &d0);
                        seg.bare[kind].add(&b1, &b0);
                        (d0, b0) = (d1, b1);
                        kind = 1 - kind;
                        scraping.store(kind == 1, Ordering::Relaxed);
                    }
                    seg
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
    finished.store(true, Ordering::Relaxed);
    let segments = match conductor {
        Some(c) => Some(
            c.join()
                .map_err(|_| anyhow::anyhow!("the segment thread panicked"))?,
        ),
        None => None,
    };
    stop.store(true, Ordering::Relaxed);
    for b in busy.into_iter().chain(helpers) {
        let _ = b.join();
    }
    Ok(Run {
        daemon: report.timing,
        tokio,
        bare,
        scrapes: scrapes.load(Ordering::Relaxed),
        segments,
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
