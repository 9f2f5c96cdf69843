//! CPU load for the benchmarks: busy threads pinned to every core (a cell
//! controller is never idle), shared by `bench loop` and `bench retune`.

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
