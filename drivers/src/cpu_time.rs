//! Test support: the CPU time this process uses, to catch a backend that
//! spins (a busy loop on a lost link) instead of sleeping.

use std::time::{Duration, Instant};

/// CPU seconds this process has used (all threads), from /proc/self/stat.
pub fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // After the command name in parentheses: state is field 3, utime 14, stime 15.
    let rest = stat.rfind(')').map_or("", |i| &stat[i + 2..]);
    let f: Vec<u64> = rest
        .split_whitespace()
        .map(|x| x.parse().unwrap_or(0))
        .collect();
    f.get(11)
        .zip(f.get(12))
        .map_or(0.0, |(u, s)| (u + s) as f64 / 100.0)
}

/// CPU seconds used over `secs` while `pump` runs every 5 ms.
pub fn cpu_over(secs: f64, mut pump: impl FnMut()) -> f64 {
    let c0 = cpu_seconds();
    let t0 = Instant::now();
    while t0.elapsed().as_secs_f64() < secs {
        pump();
        std::thread::sleep(Duration::from_millis(5));
    }
    cpu_seconds() - c0
}
