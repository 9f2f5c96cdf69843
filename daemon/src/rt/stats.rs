//! Loop timing as telemetry: a preallocated histogram of the period error
//! (1 µs bins), overrun count, maxima. Recording never allocates.

use serde::Serialize;

const BINS: usize = 5000;

/// Period-error histogram and counters.
#[derive(Debug, Clone)]
pub struct TimingStats {
    bins: Box<[u64; BINS + 1]>,
    count: u64,
    max_error_ns: u64,
    overruns: u64,
    skipped: u64,
    last_overrun_tick: Option<u64>,
}

/// Summary of [`TimingStats`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TimingSummary {
    /// Periods measured.
    pub periods: u64,
    /// Median |period − nominal| (µs).
    pub p50_us: f64,
    /// 99th percentile (µs).
    pub p99_us: f64,
    /// Maximum (µs).
    pub max_us: f64,
    /// Ticks whose work ended past the next deadline.
    pub overruns: u64,
    /// Deadlines skipped after those overruns (the command held over them).
    pub skipped: u64,
    /// Tick index of the last overrun.
    pub last_overrun_tick: Option<u64>,
}

impl Default for TimingStats {
    fn default() -> Self {
        TimingStats {
            bins: Box::new([0; BINS + 1]),
            count: 0,
            max_error_ns: 0,
            overruns: 0,
            skipped: 0,
            last_overrun_tick: None,
        }
    }
}

impl TimingStats {
    /// Records one period's absolute error (ns).
    #[inline]
    pub fn record_period(&mut self, error_ns: u64) {
        let bin = ((error_ns / 1000) as usize).min(BINS);
        self.bins[bin] += 1;
        self.count += 1;
        self.max_error_ns = self.max_error_ns.max(error_ns);
    }

    /// Records an overrun at tick `tick` that skipped `skipped` deadlines.
    #[inline]
    pub fn record_overrun(&mut self, tick: u64, skipped: u64) {
        self.overruns += 1;
        self.skipped += skipped;
        self.last_overrun_tick = Some(tick);
    }

    fn percentile_us(&self, q: f64) -> f64 {
        if self.count == 0 {
            return 0.0;
        }
        let target = (q * self.count as f64).ceil().max(1.0) as u64;
        let mut seen = 0;
        for (i, &c) in self.bins.iter().enumerate() {
            seen += c;
            if seen >= target {
                return (i + 1) as f64;
            }
        }
        BINS as f64
    }

    /// The summary.
    pub fn summary(&self) -> TimingSummary {
        TimingSummary {
            periods: self.count,
            p50_us: self.percentile_us(0.5),
            p99_us: self.percentile_us(0.99),
            max_us: self.max_error_ns as f64 / 1000.0,
            overruns: self.overruns,
            skipped: self.skipped,
            last_overrun_tick: self.last_overrun_tick,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_from_bins() {
        let mut s = TimingStats::default();
        for i in 0..100u64 {
            s.record_period(i * 1000 + 500);
        }
        let m = s.summary();
        assert_eq!(m.periods, 100);
        assert_eq!(m.p50_us, 50.0);
        assert_eq!(m.p99_us, 99.0);
        assert!((m.max_us - 99.5).abs() < 1e-9);
    }
}
