//! One relay test: relay feedback with an artificial delay after the relay
//! (relay paper Fig. 1, eq. 4-5), run until its limit cycle repeats.

use super::super::envelope::{AbortReason, Envelope, Record, abort_with, check_sample};
use super::super::{Experiment, Step};
use crate::error::{Result, TuningError, non_negative, positive};
use num_complex::Complex64;
use serde::Serialize;
use std::f64::consts::PI;

/// Settings of one relay test.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RelaySettings {
    /// Output at the operating point (the relay switches around it).
    pub u0: f64,
    /// Output-side operating point: the relay compares `y` with it.
    pub y0: f64,
    /// Relay amplitude `d`.
    pub amplitude: f64,
    /// Hysteresis `ε` (switch at `e > ε` / `e < −ε`).
    pub hysteresis: f64,
    /// Artificial delay `θ` after the relay (s).
    pub theta: f64,
    /// Periods to wait before the convergence check.
    pub min_periods: usize,
    /// Whole periods compared for convergence and used for the estimates.
    pub check_periods: usize,
    /// Relative spread allowed between those periods (amplitude: twice this).
    pub tolerance: f64,
    /// Time allowed to reach a converged limit cycle, per test (s).
    pub oscillation_timeout: f64,
    /// Limits.
    pub envelope: Envelope,
}

impl RelaySettings {
    /// Defaults around an operating point: 6 periods to settle, 4 compared, 1 %.
    pub fn new(u0: f64, y0: f64, amplitude: f64, envelope: Envelope) -> Self {
        RelaySettings {
            u0,
            y0,
            amplitude,
            hysteresis: 0.0,
            theta: 0.0,
            min_periods: 3,
            check_periods: 2,
            tolerance: 0.01,
            oscillation_timeout: envelope.max_duration,
            envelope,
        }
    }

    fn validate(&self) -> Result<()> {
        self.envelope.validate()?;
        positive("amplitude", self.amplitude)?;
        non_negative("hysteresis", self.hysteresis)?;
        non_negative("theta", self.theta)?;
        positive("tolerance", self.tolerance)?;
        positive("oscillation_timeout", self.oscillation_timeout)?;
        if self.check_periods < 2 {
            return Err(TuningError::OutOfRange {
                name: "check_periods",
                value: self.check_periods as f64,
                expected: ">= 2",
            });
        }
        self.envelope
            .admits("u0 + amplitude", self.u0 + self.amplitude)?;
        self.envelope
            .admits("u0 - amplitude", self.u0 - self.amplitude)?;
        Ok(())
    }
}

/// The plant point a converged relay test measured.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RelayResult {
    /// Artificial delay used (s).
    pub theta: f64,
    /// Oscillation frequency (rad/s).
    pub omega: f64,
    /// Oscillation period (s).
    pub period: f64,
    /// Half peak-to-peak amplitude `a` of `y`.
    pub amplitude: f64,
    /// `G(jω)` by the describing function (eq. 4-5, with hysteresis): `[re, im]`.
    pub describing_function: [f64; 2],
    /// `G(jω)` as the first-harmonic ratio `Y1/U1` of the recorded signals: `[re, im]`.
    pub harmonic: [f64; 2],
    /// Periods observed in this test.
    pub periods: usize,
    /// Time at which the test converged (s).
    pub converged_at: f64,
}

impl RelayResult {
    /// `G(jω)` from the first-harmonic ratio (the accurate estimate).
    pub fn plant_response(&self) -> Complex64 {
        Complex64::new(self.harmonic[0], self.harmonic[1])
    }
    /// Ultimate gain `Ku = 4d/(πa)` (meaningful at `θ = 0`).
    pub fn ultimate_gain(&self, relay_amplitude: f64) -> f64 {
        4.0 * relay_amplitude / (PI * self.amplitude)
    }
}

/// Running mean, spread, minimum and maximum.
#[derive(Debug, Clone, Copy)]
struct Spread {
    sum: f64,
    sum_sq: f64,
    n: usize,
    lo: f64,
    hi: f64,
}

impl Default for Spread {
    fn default() -> Self {
        Spread {
            sum: 0.0,
            sum_sq: 0.0,
            n: 0,
            lo: f64::INFINITY,
            hi: f64::NEG_INFINITY,
        }
    }
}

impl Spread {
    fn add(&mut self, x: f64) {
        self.sum += x;
        self.sum_sq += x * x;
        self.n += 1;
        self.lo = self.lo.min(x);
        self.hi = self.hi.max(x);
    }
    fn mean(&self) -> f64 {
        self.sum / self.n.max(1) as f64
    }
    /// Variance of the mean (sample variance / n).
    fn mean_variance(&self) -> f64 {
        if self.n < 2 {
            return 0.0;
        }
        let n = self.n as f64;
        let var = ((self.sum_sq - self.sum * self.sum / n) / (n - 1.0)).max(0.0);
        var / n
    }
    /// Twice the standard error of the difference of two windows' means.
    fn agreement(&self, other: &Spread) -> f64 {
        2.0 * (self.mean_variance() + other.mean_variance()).sqrt()
    }
    /// (max − min) / |mean|.
    fn relative(&self) -> f64 {
        (self.hi - self.lo) / self.mean().abs().max(f64::MIN_POSITIVE)
    }
}

/// Period and amplitude statistics of a window of periods.
struct WindowStats {
    period: Spread,
    amplitude: Spread,
}

/// One relay test at a fixed delay.
#[derive(Debug, Clone)]
pub struct RelayTest {
    s: RelaySettings,
    record: Record,
    /// Relay state ±1 and its switching history `(t, state)` for the delay line.
    state: f64,
    switches: Vec<(f64, f64)>,
    /// Times of −→+ switches of the undelayed relay since this test began.
    ups: Vec<f64>,
    t0: Option<f64>,
    test_start: f64,
    finished: bool,
}

impl RelayTest {
    /// A validated relay test.
    pub fn new(settings: RelaySettings) -> Result<Self> {
        settings.validate()?;
        Ok(RelayTest {
            s: settings,
            record: Record::default(),
            state: 1.0,
            switches: Vec::new(),
            ups: Vec::new(),
            t0: None,
            test_start: f64::NEG_INFINITY,
            finished: false,
        })
    }

    /// Continues the same oscillation with a new delay: measurements restart,
    /// the relay state, its history and the record carry on.
    pub(super) fn retarget(&mut self, theta: f64, t: f64) {
        self.s.theta = theta;
        self.ups.clear();
        // For the first θ after the switch the output replays the previous
        // test's switches: periods counted then would measure the old
        // oscillation under the new delay's name (on a lag whose first guess
        // is long, the "converged" replay sent the next θ to 2 400 s).
        self.test_start = t + theta;
        self.finished = false;
    }

    /// The samples so far.
    pub fn record(&self) -> &Record {
        &self.record
    }

    pub(super) fn delayed_state(&self, t: f64) -> f64 {
        let Some(start) = self.t0 else { return 0.0 };
        let tau = t - self.s.theta;
        if tau < start {
            return 0.0;
        }
        // Last switch at or before tau; the relay starts at +1.
        let i = self.switches.partition_point(|(ts, _)| *ts <= tau);
        if i == 0 { 1.0 } else { self.switches[i - 1].1 }
    }

    fn abort(&mut self, reason: AbortReason, t: f64) -> Step<RelayResult> {
        abort_with(&mut self.finished, reason, t, &self.record)
    }

    /// Mean period and half peak-to-peak amplitude of `y` over the periods
    /// between `ups[a..=b]`, with their relative spreads (no allocation).
    fn window_stats(&self, a: usize, b: usize) -> WindowStats {
        let mut p = Spread::default();
        let mut amp = Spread::default();
        for w in self.ups[a..=b].windows(2) {
            p.add(w[1] - w[0]);
            let i = self.record.t.partition_point(|&x| x < w[0]);
            let j = self.record.t.partition_point(|&x| x < w[1]);
            let (lo, hi) = self.record.y[i..j.max(i + 1)]
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(p, q), &v| {
                    (p.min(v), q.max(v))
                });
            amp.add(0.5 * (hi - lo));
        }
        WindowStats {
            period: p,
            amplitude: amp,
        }
    }

    /// Estimates over the last `check_periods` whole periods, if converged.
    ///
    /// Converged means: the periods and amplitudes of the last
    /// `check_periods` agree within the tolerance (plus a sample or two of
    /// period jitter: the relay switches on samples); or, when a biased
    /// operating point makes the sampled cycle beat, or a real link's timing
    /// jitter makes it wander, the means of the last two disjoint windows
    /// agree (within the tolerance plus twice the standard error of their
    /// difference) and no period is off by more than 5 % (plus two samples).
    fn converged(&self, t: f64) -> Option<RelayResult> {
        let n = self.ups.len();
        let m = self.s.check_periods;
        if n < (self.s.min_periods + 1).max(m + 1) {
            return None;
        }
        let (ta, tb) = (self.ups[n - m - 1], self.ups[n - 1]);
        let first = self.record.t.partition_point(|&x| x < ta);
        let last = self.record.t.partition_point(|&x| x < tb);
        if last <= first + 4 {
            return None;
        }
        let dt = (tb - ta) / (last - first) as f64;
        let now = self.window_stats(n - m - 1, n - 1);
        let (mean, amp) = (now.period.mean(), now.amplitude.mean());
        if amp <= 0.0 {
            return None;
        }
        let tol = self.s.tolerance;
        let steady =
            now.period.relative() <= tol + 2.0 * dt / mean && now.amplitude.relative() <= 2.0 * tol;
        // Two windows that agree show convergence by themselves: the earlier
        // one may reach into the settling periods.
        let beating = n > (2 * m).max(self.s.min_periods) + 1 && {
            let before = self.window_stats(n - 2 * m - 1, n - m - 1);
            (before.period.mean() - mean).abs()
                <= 0.5 * tol * mean + dt / m as f64 + before.period.agreement(&now.period)
                && (before.amplitude.mean() - amp).abs()
                    <= tol * amp + before.amplitude.agreement(&now.amplitude)
                && now.period.relative() <= 0.05 + 4.0 * dt / mean
                && now.amplitude.relative() <= 0.1
        };
        if !(steady || beating) {
            return None;
        }
        let ts = &self.record.t[first..last];
        let ys = &self.record.y[first..last];
        let us = &self.record.u[first..last];
        let omega = 2.0 * PI / mean;
        let y1 = first_harmonic(ts, ys, omega, ta, tb);
        let u1 = first_harmonic(ts, us, omega, ta, tb);
        let harmonic = y1 / u1;
        let lag = (self.s.hysteresis / amp).min(1.0).asin();
        let df = Complex64::from_polar(
            PI * amp / (4.0 * self.s.amplitude),
            -PI + omega * self.s.theta + lag,
        );
        Some(RelayResult {
            theta: self.s.theta,
            omega,
            period: mean,
            amplitude: amp,
            describing_function: [df.re, df.im],
            harmonic: [harmonic.re, harmonic.im],
            periods: n - 1,
            converged_at: t,
        })
    }

    pub(super) fn advance(&mut self, t: f64, y: f64) -> Step<RelayResult> {
        if self.finished {
            return Step::Output(self.s.u0);
        }
        let last_t = self.record.t.last().copied();
        if let Some(reason) = check_sample(&self.s.envelope, self.t0, last_t, self.s.y0, t, y) {
            return self.abort(reason, t);
        }
        if self.t0.is_none() {
            self.t0 = Some(t);
            if self.test_start == f64::NEG_INFINITY {
                self.test_start = t;
            }
        }
        if t - self.test_start > self.s.oscillation_timeout {
            let periods = self.ups.len().saturating_sub(1);
            return self.abort(AbortReason::NoOscillation { periods }, t);
        }
        // Relay with hysteresis on e = y0 − y.
        let e = self.s.y0 - y;
        let next = if e > self.s.hysteresis {
            1.0
        } else if e < -self.s.hysteresis {
            -1.0
        } else {
            self.state
        };
        let mut new_period = false;
        if next != self.state || self.switches.is_empty() {
            if next > self.state && t >= self.test_start {
                self.ups.push(t);
                new_period = true;
            }
            self.state = next;
            self.switches.push((t, next));
        }
        let u = self.s.u0 + self.s.amplitude * self.delayed_state(t);
        if u < self.s.envelope.u_min || u > self.s.envelope.u_max {
            self.record.push(t, self.s.u0, y);
            return self.abort(AbortReason::OutputLimit { u }, t);
        }
        self.record.push(t, u, y);
        // A period ends only at an up-switch: check convergence there only.
        let verdict = if new_period { self.converged(t) } else { None };
        match verdict {
            Some(r) => {
                self.finished = true;
                Step::Done(r)
            }
            None => Step::Output(u),
        }
    }
}

impl Experiment for RelayTest {
    type Result = RelayResult;
    fn step(&mut self, t: f64, y: f64) -> Step<RelayResult> {
        self.advance(t, y)
    }
    fn safe_output(&self) -> f64 {
        self.s.u0
    }
    fn reserve(&mut self, samples: usize) {
        self.record.reserve(samples);
        // Room for a switch every 8 samples: a limit cycle faster than 16
        // samples per period is unusable anyway (and then merely reallocates).
        self.switches.reserve(samples / 8 + 16);
        self.ups.reserve(samples / 16 + 16);
    }
}

/// `(2/T) ∫_{ta}^{tb} (x − x̄) e^{−jωt} dt` by the trapezoid rule.
fn first_harmonic(t: &[f64], x: &[f64], omega: f64, ta: f64, tb: f64) -> Complex64 {
    let mean = x.iter().sum::<f64>() / x.len() as f64;
    let mut acc = Complex64::new(0.0, 0.0);
    for i in 1..t.len() {
        let h = t[i] - t[i - 1];
        let a = (x[i - 1] - mean) * Complex64::from_polar(1.0, -omega * t[i - 1]);
        let b = (x[i] - mean) * Complex64::from_polar(1.0, -omega * t[i]);
        acc += 0.5 * h * (a + b);
    }
    acc * (2.0 / (tb - ta))
}
