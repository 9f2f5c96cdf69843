//! `fractune bench retune`: the README's retune walk (`ctl tune --wait`, then
//! `ctl apply --wait`) on every axis of a configuration, N rounds in a row,
//! with busy threads on every core, against the real daemon binary over its
//! real IPC; the loops' telemetry is recorded meanwhile and judged per axis:
//! applies validated / tried, the largest |Δy| at a swap, the largest |e| after
//! an experiment, the largest per-tick |Δu| at a swap, overruns.

use super::output::print_json;
use crate::config::load;
use crate::ipc::wire::{Mode, TickFlag};
use crate::ipc::{self, Telemetry};
use anyhow::{Context, Result, anyhow, bail};
use clap::Args;
use serde::Serialize;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// `fractune bench retune`.
#[derive(Debug, Args)]
pub struct RetuneArgs {
    /// The configuration whose axes are walked (default: the built-in sim.toml).
    #[arg(long)]
    pub config: Option<String>,
    /// Walks per axis.
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
    /// Busy threads beside the daemon (spinning, pinned round-robin to the CPUs).
    #[arg(long, default_value_t = 2)]
    pub load: usize,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// One telemetry sample kept for the verdict.
#[derive(Debug, Clone, Copy)]
struct Sample {
    seq: u64,
    y: f64,
    u: f64,
    e: f64,
    mode: u32,
    validating: bool,
}

/// What one axis's walks did.
#[derive(Debug, Clone, Serialize)]
pub struct AxisFigures {
    /// Axis name.
    pub axis: String,
    /// Applies tried.
    pub applies_tried: usize,
    /// Applies whose validation window passed (or that had none and ran).
    pub applies_validated: usize,
    /// Largest push of y away from the setpoint by a swap: over the 10 s after
    /// it, `|0.1 s mean of y − setpoint| − |1 s mean before − setpoint|`.
    pub max_swap_dy: f64,
    /// Largest per-tick |Δu| in the 10 s after a swap.
    pub max_swap_du: f64,
    /// Largest |e| in the 10 s after an experiment ended.
    pub max_error_after_experiment: f64,
    /// Ticks that overran their deadline over the whole run.
    pub overruns: u64,
    /// Telemetry samples seen.
    pub samples: usize,
    /// Failures met (a retune or apply that did not end validated).
    pub failures: Vec<String>,
}

/// Runs `fractune bench retune`.
pub fn run(a: &RetuneArgs) -> Result<()> {
    if a.rounds == 0 || a.rounds > 100 {
        bail!("--rounds {} must be in 1..=100", a.rounds);
    }
    let (text, source) = crate::config::source(a.config.as_deref())?;
    let loaded = load(&text, &source)?;
    let axes: Vec<(String, f64)> = loaded
        .axes
        .iter()
        .map(|x| (x.config.name.clone(), x.config.rate_hz))
        .collect();
    // A private state dir and IPC prefix: the bench never touches a running daemon's.
    let dir = std::env::temp_dir().join(format!("fractune-bench-retune-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let prefix = format!("fractune-bench-retune-{}", std::process::id());
    let mut doc: toml::Table = text.parse().context("the configuration")?;
    let daemon = doc
        .entry("daemon")
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    if let toml::Value::Table(t) = daemon {
        t.insert("ipc_prefix".into(), prefix.clone().into());
        t.insert(
            "state_dir".into(),
            dir.join("state").display().to_string().into(),
        );
    }
    let cfg = dir.join("bench.toml");
    std::fs::write(&cfg, toml::to_string(&doc)?)?;
    let exe = std::env::current_exe().context("the fractune binary")?;
    let stop = Arc::new(AtomicBool::new(false));
    let busy = super::load::busy_threads(a.load, &stop)?;
    let mut child = std::process::Command::new(&exe)
        .args(["run", "--config"])
        .arg(&cfg)
        .arg("--json")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .context("start the daemon")?;
    let outcome = walk_all(a, &exe, &prefix, &axes);
    let _ = std::process::Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    let _ = child.wait();
    stop.store(true, Ordering::Relaxed);
    for b in busy {
        let _ = b.join();
    }
    let _ = std::fs::remove_dir_all(&dir);
    let figures = outcome?;
    if a.json {
        let mut out = serde_json::Map::new();
        out.insert("rounds".into(), a.rounds.into());
        out.insert("load_threads".into(), a.load.into());
        out.insert("axes".into(), serde_json::to_value(&figures)?);
        return print_json(&out);
    }
    println!("{} round(s) per axis, {} busy thread(s)", a.rounds, a.load);
    for f in &figures {
        println!(
            "{:<10} applies validated {}/{}, max |Δy| at a swap {:.4}, max |Δu| per tick at a swap {:.4}, max |e| after an experiment {:.4}, {} overruns{}",
            f.axis,
            f.applies_validated,
            f.applies_tried,
            f.max_swap_dy,
            f.max_swap_du,
            f.max_error_after_experiment,
            f.overruns,
            if f.failures.is_empty() {
                String::new()
            } else {
                format!("; failures: {}", f.failures.join("; "))
            }
        );
    }
    Ok(())
}

/// Waits for the daemon, records telemetry, runs the walks, judges them.
fn walk_all(
    a: &RetuneArgs,
    exe: &std::path::Path,
    prefix: &str,
    axes: &[(String, f64)],
) -> Result<Vec<AxisFigures>> {
    let start = Instant::now();
    while crate::ipc::control::call(
        prefix,
        crate::ipc::control::Request::new(crate::ipc::control::Kind::List, ""),
        Duration::from_secs(1),
    )
    .is_err()
    {
        if start.elapsed() > Duration::from_secs(30) {
            bail!("the daemon did not answer within 30 s");
        }
    }
    let recording = Arc::new(AtomicBool::new(true));
    let recorders: Vec<_> = axes
        .iter()
        .map(|(axis, _)| {
            let (prefix, axis, on) = (prefix.to_string(), axis.clone(), Arc::clone(&recording));
            std::thread::spawn(move || record(&prefix, &axis, &on))
        })
        .collect();
    let failures: Vec<Arc<Mutex<Vec<String>>>> = axes.iter().map(|_| Arc::default()).collect();
    let mut validated = vec![0usize; axes.len()];
    for _ in 0..a.rounds {
        let walks: Vec<_> = axes
            .iter()
            .map(|(axis, _)| {
                let (exe, prefix, axis) = (exe.to_path_buf(), prefix.to_string(), axis.clone());
                std::thread::spawn(move || walk(&exe, &prefix, &axis))
            })
            .collect();
        for (i, w) in walks.into_iter().enumerate() {
            match w.join().map_err(|_| anyhow!("a walk panicked"))? {
                Ok(()) => validated[i] += 1,
                Err(e) => failures[i].lock().map_err(|_| anyhow!("lock"))?.push(e),
            }
        }
    }
    recording.store(false, Ordering::Relaxed);
    let mut out = Vec::new();
    for (i, ((axis, rate), rec)) in axes.iter().zip(recorders).enumerate() {
        let samples = rec.join().map_err(|_| anyhow!("a recorder panicked"))??;
        let status = crate::ipc::control::call(
            prefix,
            crate::ipc::control::Request::new(crate::ipc::control::Kind::Status, axis),
            Duration::from_secs(3),
        )?;
        let rate = rate.round().max(10.0) as usize;
        let (dy, du) = swaps(&samples, rate);
        out.push(AxisFigures {
            axis: axis.clone(),
            applies_tried: a.rounds,
            applies_validated: validated[i],
            max_swap_dy: dy,
            max_swap_du: du,
            max_error_after_experiment: after_experiments(&samples, rate),
            overruns: status.timing.overruns,
            samples: samples.len(),
            failures: std::mem::take(&mut *failures[i].lock().map_err(|_| anyhow!("lock"))?),
        });
    }
    Ok(out)
}

/// `ctl tune AXIS --wait`, then `ctl apply AXIS --wait`: Ok when validated.
fn walk(exe: &std::path::Path, prefix: &str, axis: &str) -> Result<(), String> {
    for args in [
        ["tune", axis, "--wait", "--timeout", "900"],
        ["apply", axis, "--wait", "--timeout", "600"],
    ] {
        let out = std::process::Command::new(exe)
            .arg("ctl")
            .args(args)
            .args(["--prefix", prefix])
            .output()
            .map_err(|e| format!("ctl {}: {e}", args[0]))?;
        if !out.status.success() {
            return Err(format!(
                "ctl {} {axis}: {}",
                args[0],
                String::from_utf8_lossy(&out.stderr).trim()
            ));
        }
    }
    Ok(())
}

/// Every telemetry sample of `axis` until `on` goes false.
fn record(prefix: &str, axis: &str, on: &AtomicBool) -> Result<Vec<Sample>> {
    let node = ipc::node(&format!("fractune-bench-rec-{}-{axis}", std::process::id()))?;
    let service = ipc::telemetry(&node, prefix, axis)?;
    let sub = service
        .subscriber_builder()
        .buffer_size(ipc::TELEMETRY_BUFFER)
        .create()
        .map_err(|e| anyhow!("telemetry subscriber: {e:?}"))?;
    let mut out = Vec::new();
    while on.load(Ordering::Relaxed) {
        while let Some(sample) = sub.receive().map_err(|e| anyhow!("receive: {e:?}"))? {
            let s: &Telemetry = &sample;
            out.push(Sample {
                seq: s.seq,
                y: s.measurement,
                u: s.output,
                e: s.error,
                mode: s.mode,
                validating: TickFlag::Validating.is_set(s.flags),
            });
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok(out)
}

fn mean_y(s: &[Sample]) -> f64 {
    s.iter().map(|p| p.y).sum::<f64>() / s.len().max(1) as f64
}

/// How far each apply (VALIDATING rising) pushed y from the setpoint within
/// 10 s: the largest `|0.1 s block mean − sp| − |mean over the second before
/// − sp|` (a loop still converging is not a bump), and the largest per-tick |Δu|.
fn swaps(s: &[Sample], rate: usize) -> (f64, f64) {
    let mut dy: f64 = 0.0;
    let mut du: f64 = 0.0;
    for i in (1..s.len()).filter(|&i| s[i].validating && !s[i - 1].validating) {
        let sp = s[i].y + s[i].e;
        let off = (mean_y(&s[i.saturating_sub(rate)..i]) - sp).abs();
        let after = &s[i..(i + 10 * rate).min(s.len())];
        for c in after.chunks(rate / 10).filter(|c| c.len() == rate / 10) {
            dy = dy.max((mean_y(c) - sp).abs() - off);
        }
        for w in after.windows(2).filter(|w| w[1].seq == w[0].seq + 1) {
            du = du.max((w[1].u - w[0].u).abs());
        }
    }
    (dy, du)
}

/// The largest |e| within 10 s of each experiment's end.
fn after_experiments(s: &[Sample], rate: usize) -> f64 {
    (1..s.len())
        .filter(|&i| s[i - 1].mode == Mode::Experiment.wire() && s[i].mode != s[i - 1].mode)
        .flat_map(|i| s[i..(i + 10 * rate).min(s.len())].iter().map(|p| p.e.abs()))
        .fold(0.0, f64::max)
}
