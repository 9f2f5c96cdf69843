//! `fractune bench loop --axes N`: what the daemon costs as its axes grow.
//! N copies of the default config's servo (its real tick: controller,
//! simulator, telemetry, the setpoint stream) run in one process beside the
//! bare reference loop, after one axis alone beside it in the same
//! invocation: each axis's period error against the single axis's, and the
//! CPU the axes take per axis-second.

use crate::config::{LoopThreads, ReadyAxis};
use crate::rt::command::Active;
use crate::rt::stats::{TimingStats, TimingSummary};
use anyhow::{Result, anyhow};
use serde_json::{Value, json};

/// One phase: `axes` copies of `axis` for `ticks`, beside the bare loop.
struct Phase {
    per_axis: Vec<TimingSummary>,
    bare: TimingSummary,
    /// Process CPU over the phase, less the bare loop's own (s).
    cpu_s: f64,
}

/// CPU time so far on `clock` (`CLOCK_PROCESS_CPUTIME_ID`: the process,
/// `CLOCK_THREAD_CPUTIME_ID`: the calling thread), in seconds.
fn cpu_s(clock: libc::clockid_t) -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, exclusively borrowed timespec for the call's
    // duration, and both CPU-time clocks are always supported on Linux, so
    // the call only writes into `ts`.
    unsafe {
        libc::clock_gettime(clock, &mut ts);
    }
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

fn phase(
    axis: &ReadyAxis,
    daemon: &crate::config::DaemonConfig,
    axes: usize,
    rate: f64,
    ticks: u64,
) -> Result<Phase> {
    let prefix = format!("fractune-bench-axes-{}", std::process::id());
    let priority = daemon.loop_priority();
    let cpu0 = cpu_s(libc::CLOCK_PROCESS_CPUTIME_ID);
    let bare = std::thread::Builder::new()
        .name("bench-bare".into())
        .spawn(move || {
            let t = super::load::bare_loop(rate, ticks, priority, TimingStats::default());
            (t, cpu_s(libc::CLOCK_THREAD_CPUTIME_ID))
        })?;
    let copies: Vec<ReadyAxis> = (0..axes)
        .map(|i| {
            let mut a = axis.clone();
            a.config.name = format!("servo{i}");
            a
        })
        .collect();
    let mut handles = Vec::new();
    match daemon.loop_threads {
        LoopThreads::PerAxis => {
            for a in &copies {
                let active = Active::new(0, super::load::coefficients(a)?);
                handles.push(crate::rt::spawn(
                    a,
                    active,
                    None,
                    Some(ticks),
                    &prefix,
                    daemon,
                )?);
            }
        }
        LoopThreads::PerCore => {
            // As the supervisor deals them.
            let mut slots: Vec<Option<crate::rt::LoopHandle>> =
                copies.iter().map(|_| None).collect();
            for (mine, cpu) in crate::rt::deal(axes) {
                let mut group = Vec::new();
                for &i in &mine {
                    let active = Active::new(0, super::load::coefficients(&copies[i])?);
                    group.push((&copies[i], active, None));
                }
                let started = crate::rt::spawn_group(group, Some(ticks), &prefix, daemon, cpu)?;
                for (i, h) in mine.into_iter().zip(started) {
                    slots[i] = Some(h);
                }
            }
            handles.extend(slots.into_iter().flatten());
        }
    }
    let mut per_axis = Vec::new();
    for h in handles {
        let report = h
            .thread
            .join()
            .map_err(|_| anyhow!("a loop thread panicked"))?;
        per_axis.push(report.timing);
    }
    let (bare, bare_cpu) = bare.join().map_err(|_| anyhow!("the bare loop panicked"))?;
    Ok(Phase {
        per_axis,
        bare,
        cpu_s: cpu_s(libc::CLOCK_PROCESS_CPUTIME_ID) - cpu0 - bare_cpu,
    })
}

/// Runs one axis alone, then `axes` together, each phase `seconds` long.
pub(super) fn run(
    axis: &ReadyAxis,
    daemon: &crate::config::DaemonConfig,
    axes: usize,
    rate: f64,
    seconds: f64,
    load: usize,
) -> Result<Value> {
    let ticks = (seconds * rate).round() as u64;
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let busy = super::load::busy_threads(load, &stop)?;
    let single = phase(axis, daemon, 1, rate, ticks)?;
    let many = phase(axis, daemon, axes, rate, ticks)?;
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    for b in busy {
        let _ = b.join();
    }
    let single_p99 = single.per_axis[0].p99_us;
    let worst_p99 = many.per_axis.iter().map(|t| t.p99_us).fold(0.0, f64::max);
    let overruns: u64 = many.per_axis.iter().map(|t| t.overruns).sum();
    let per_axis: Vec<Value> = many
        .per_axis
        .iter()
        .map(|t| json!({"periods": t.periods, "p50_us": t.p50_us, "p99_us": t.p99_us, "max_us": t.max_us, "overruns": t.overruns, "skipped": t.skipped}))
        .collect();
    Ok(json!({
        "axes": axes,
        "rate_hz": rate,
        "seconds": seconds,
        "load_threads": load,
        "design": match daemon.loop_threads {
            LoopThreads::PerAxis => "one SCHED_FIFO thread per axis",
            LoopThreads::PerCore => "one SCHED_FIFO thread per CPU, its axes ticked in order",
        },
        "per_axis": per_axis,
        "worst_p99_us": worst_p99,
        "overruns": overruns,
        "reference_p99_us": many.bare.p99_us,
        "single_axis_p99_us": single_p99,
        "single_reference_p99_us": single.bare.p99_us,
        "worst_over_single_p99": if single_p99 > 0.0 { worst_p99 / single_p99 } else { f64::INFINITY },
        "cpu_s": many.cpu_s,
        "cpu_ms_per_axis_s": 1e3 * many.cpu_s / (axes as f64 * seconds),
        "single_cpu_ms_per_axis_s": 1e3 * single.cpu_s / seconds,
    }))
}
