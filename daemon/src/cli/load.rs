//! CPU load for the benchmarks: busy threads pinned to every core (a cell
//! controller is never idle), shared by `bench loop` and `bench retune`; the
//! bare reference loop (the machine's own timing limit) and the benchmark
//! axis's controller.

use crate::rt::clock;
use crate::rt::stats::{TimingStats, TimingSummary};
use anyhow::Result;

/// `n` threads spinning until `stop`, pinned round-robin to the CPUs.
pub fn busy_threads(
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
pub fn bare_loop(
    rate: f64,
    ticks: u64,
    priority: Option<i32>,
    stats: TimingStats,
) -> TimingSummary {
    crate::rt::realtime::apply_to_current_thread(
        "bench-bare",
        crate::rt::realtime::ThreadSettings {
            priority,
            cpu: None,
        },
    );
    let period_ns = (1e9 / rate).round() as u64;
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

/// The axis's discrete controller with its output limits.
pub fn coefficients(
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
