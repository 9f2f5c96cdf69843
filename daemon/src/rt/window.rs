//! A sliding mean over the last second of ticks, O(1) per tick, no allocation
//! after construction (the running sum is recomputed exactly once per wrap,
//! so rounding never accumulates).

/// Mean of the last `len` values pushed.
#[derive(Debug, Clone)]
pub struct SlidingMean {
    ring: Vec<f64>,
    sum: f64,
    next: usize,
    filled: usize,
    /// Mean of the window as it was at its last wrap (NaN before the first).
    last_wrap: f64,
    /// The same at the wrap before (NaN before the second).
    prev_wrap: f64,
}

impl SlidingMean {
    /// A window of `len` values (at least one).
    pub fn new(len: usize) -> Self {
        SlidingMean {
            ring: vec![0.0; len.max(1)],
            sum: 0.0,
            next: 0,
            filled: 0,
            last_wrap: f64::NAN,
            prev_wrap: f64::NAN,
        }
    }

    /// Adds `x`, dropping the oldest value once full.
    #[inline]
    pub fn push(&mut self, x: f64) {
        self.sum += x - self.ring[self.next];
        self.ring[self.next] = x;
        self.next += 1;
        if self.next == self.ring.len() {
            self.next = 0;
            self.sum = self.ring.iter().sum();
        }
        self.filled = (self.filled + 1).min(self.ring.len());
        if self.next == 0 {
            self.prev_wrap = self.last_wrap;
            self.last_wrap = self.mean();
        }
    }

    /// The means of the last two whole windows `(previous, latest)`: two
    /// disjoint consecutive windows to compare (NaN until there are two).
    pub fn wrap_means(&self) -> (f64, f64) {
        (self.prev_wrap, self.last_wrap)
    }

    /// Mean of the values in the window (0 before the first push).
    pub fn mean(&self) -> f64 {
        if self.filled == 0 {
            0.0
        } else {
            self.sum / self.filled as f64
        }
    }

    /// Whether the window is full.
    pub fn is_full(&self) -> bool {
        self.filled == self.ring.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn means_the_last_values_exactly() {
        let mut w = SlidingMean::new(4);
        assert_eq!(w.mean(), 0.0);
        w.push(1.0);
        w.push(3.0);
        assert_eq!(w.mean(), 2.0);
        assert!(!w.is_full());
        for x in [10.0, 10.0, 10.0, 10.0, 2.0] {
            w.push(x);
        }
        assert!(w.is_full());
        assert_eq!(w.mean(), 8.0);
        for k in 0..100_000 {
            w.push(1e6 + f64::from(k % 7));
        }
        let exact = (99_996..100_000)
            .map(|k| 1e6 + f64::from(k % 7))
            .sum::<f64>()
            / 4.0;
        assert!((w.mean() - exact).abs() < 1e-6);
    }
}
