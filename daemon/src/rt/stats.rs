//! Loop timing as telemetry: a preallocated histogram of the period error
//! (1 µs bins), overrun count, maxima. Recording never allocates and never
//! locks; the histogram is shared with the supervisor (status, metrics).

use serde::Serialize;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

/// 1 µs bins up to 5 ms; the last bin holds everything beyond.
const BINS: usize = 5000;

/// The period-error histogram: written by one thread (the loop), read by
/// any. A record is a relaxed load and store per counter (plain moves on
/// x86-64 and AArch64; no lock, no read-modify-write), so the tick pays what
/// a private array would. A reader may see a record half done (a bin counted,
/// the sum not yet): [`PeriodHistogram::snapshot`] derives the count from the
/// bins so that its buckets are always consistent.
#[derive(Debug)]
pub struct PeriodHistogram {
    bins: Box<[AtomicU64]>,
    sum_ns: AtomicU64,
    max_ns: AtomicU64,
}

/// A reader's copy of a [`PeriodHistogram`].
#[derive(Debug, Clone, PartialEq)]
pub struct PeriodSnapshot {
    /// Periods per 1 µs bin (the last: 5 ms and beyond).
    pub bins: Vec<u64>,
    /// Sum of the errors (ns).
    pub sum_ns: u64,
    /// Largest error (ns).
    pub max_ns: u64,
}

impl Default for PeriodHistogram {
    fn default() -> Self {
        PeriodHistogram {
            bins: (0..=BINS).map(|_| AtomicU64::new(0)).collect(),
            sum_ns: AtomicU64::new(0),
            max_ns: AtomicU64::new(0),
        }
    }
}

/// Adds `by` to a counter only this thread writes.
#[inline]
fn bump(c: &AtomicU64, by: u64) {
    c.store(
        c.load(Ordering::Relaxed).wrapping_add(by),
        Ordering::Relaxed,
    );
}

impl PeriodHistogram {
    /// Records one period's absolute error (ns). Only one thread may record.
    #[inline]
    pub fn record(&self, error_ns: u64) {
        let bin = ((error_ns / 1000) as usize).min(BINS);
        bump(&self.bins[bin], 1);
        bump(&self.sum_ns, error_ns);
        if error_ns > self.max_ns.load(Ordering::Relaxed) {
            self.max_ns.store(error_ns, Ordering::Relaxed);
        }
    }

    /// A copy of the counters as they are now.
    pub fn snapshot(&self) -> PeriodSnapshot {
        PeriodSnapshot {
            bins: self
                .bins
                .iter()
                .map(|b| b.load(Ordering::Relaxed))
                .collect(),
            sum_ns: self.sum_ns.load(Ordering::Relaxed),
            max_ns: self.max_ns.load(Ordering::Relaxed),
        }
    }
}

impl PeriodSnapshot {
    /// Periods recorded.
    pub fn count(&self) -> u64 {
        self.bins.iter().sum()
    }

    /// The `q` quantile (µs): the upper edge of the bin that holds it (0
    /// when nothing was recorded).
    pub fn percentile_us(&self, q: f64) -> f64 {
        let count = self.count();
        if count == 0 {
            return 0.0;
        }
        let target = (q * count as f64).ceil().max(1.0) as u64;
        let mut seen = 0;
        for (i, &c) in self.bins.iter().enumerate() {
            seen += c;
            if seen >= target {
                return (i + 1) as f64;
            }
        }
        BINS as f64
    }

    /// Cumulative counts at each upper bound (µs, ascending, each at most
    /// 5000): periods whose error is below it, as a Prometheus histogram's
    /// `le` buckets count them (bins are 1 µs wide, so the bound is exact).
    pub fn cumulative_below_us(&self, bounds_us: &[u64]) -> Vec<u64> {
        let mut out = Vec::with_capacity(bounds_us.len());
        let mut seen = 0;
        let mut next = 0usize;
        for &b in bounds_us {
            let end = (b as usize).min(BINS);
            while next < end {
                seen += self.bins[next];
                next += 1;
            }
            out.push(seen);
        }
        out
    }
}

/// Period-error histogram and counters.
#[derive(Debug, Clone)]
pub struct TimingStats {
    period: Arc<PeriodHistogram>,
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
            period: Arc::new(PeriodHistogram::default()),
            overruns: 0,
            skipped: 0,
            last_overrun_tick: None,
        }
    }
}

impl TimingStats {
    /// Records one period's absolute error (ns).
    #[inline]
    pub fn record_period(&self, error_ns: u64) {
        self.period.record(error_ns);
    }

    /// The period histogram, for readers on other threads.
    pub fn histogram(&self) -> Arc<PeriodHistogram> {
        Arc::clone(&self.period)
    }

    /// Records deadlines skipped because another axis of its thread overran.
    #[inline]
    pub fn record_skipped(&mut self, skipped: u64) {
        self.skipped += skipped;
    }

    /// Records an overrun at tick `tick` that skipped `skipped` deadlines.
    #[inline]
    pub fn record_overrun(&mut self, tick: u64, skipped: u64) {
        self.overruns += 1;
        self.skipped += skipped;
        self.last_overrun_tick = Some(tick);
    }

    /// The summary.
    pub fn summary(&self) -> TimingSummary {
        let period = self.period.snapshot();
        TimingSummary {
            periods: period.count(),
            p50_us: period.percentile_us(0.5),
            p99_us: period.percentile_us(0.99),
            max_us: period.max_ns as f64 / 1000.0,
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
    fn the_percentiles_are_read_from_the_histogram_bins() {
        let s = TimingStats::default();
        for i in 0..100u64 {
            s.record_period(i * 1000 + 500);
        }
        let m = s.summary();
        assert_eq!(m.periods, 100);
        assert_eq!(m.p50_us, 50.0);
        assert_eq!(m.p99_us, 99.0);
        assert!((m.max_us - 99.5).abs() < 1e-9);
    }

    #[test]
    fn buckets_count_what_lies_below_their_bound() {
        let h = PeriodHistogram::default();
        for ns in [500, 1_500, 1_999, 2_000, 9_000, 7_000_000] {
            h.record(ns);
        }
        let s = h.snapshot();
        assert_eq!(s.count(), 6);
        assert_eq!(
            s.cumulative_below_us(&[1, 2, 5, 10, 5000]),
            vec![1, 3, 4, 5, 5]
        );
        assert_eq!(s.sum_ns, 500 + 1_500 + 1_999 + 2_000 + 9_000 + 7_000_000);
        assert_eq!(s.max_ns, 7_000_000);
    }
}
