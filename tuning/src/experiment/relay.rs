//! Relay feedback with an artificial delay after the relay (relay paper
//! Fig. 1, eq. 4-5), and the search over the delay that places the limit
//! cycle at a target frequency (section 2), with two extra tests around it
//! for the phase slope.

use super::envelope::{AbortReason, Envelope, Record, abort_with, check_sample};
use super::{Experiment, Progress, Stage, Step};
use crate::error::{Result, TuningError, non_negative, positive};
use crate::frequency::wrap_pi;
use num_complex::Complex64;
use serde::Serialize;
use std::f64::consts::PI;

/// What one relay test says of the plant's phase: at the frequency it
/// oscillated at (`omega`), the plant phase `φ` (rad) and the loop phase `ψ`
/// (rad) there.
#[derive(Debug, Clone, Copy, PartialEq)]
struct PhasePoint {
    omega: f64,
    plant_phase: f64,
    loop_phase: f64,
}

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
    fn retarget(&mut self, theta: f64, t: f64) {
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

    fn delayed_state(&self, t: f64) -> f64 {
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

    fn advance(&mut self, t: f64, y: f64) -> Step<RelayResult> {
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

/// Settings of the delay search.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RelaySearchSettings {
    /// The relay (its `theta` is ignored: the search sets it).
    pub relay: RelaySettings,
    /// Target frequency ωc (rad/s).
    pub target: f64,
    /// Relative frequency tolerance of the test that meets the target
    /// (default 0.01; `G(jωc)` is interpolated to ωc exactly anyway).
    pub tolerance: f64,
    /// Most relay tests in the search (default 12).
    pub max_tests: usize,
    /// Relative frequency offset of the two slope tests (default 0.1).
    pub slope_span: f64,
}

impl RelaySearchSettings {
    /// Defaults for a target frequency.
    pub fn new(relay: RelaySettings, target: f64) -> Self {
        RelaySearchSettings {
            relay,
            target,
            tolerance: 0.01,
            max_tests: 12,
            slope_span: 0.1,
        }
    }
}

/// Result of a delay search.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RelaySearchResult {
    /// Target frequency (rad/s).
    pub target: f64,
    /// Every converged test in order (θ = 0 first: the classic ultimate point).
    pub tests: Vec<RelayResult>,
    /// Index in `tests` of the test that met the target.
    pub at_target: usize,
    /// `G(jωc)` at exactly the target, interpolated from the tests around it: `[re, im]`.
    pub plant_response: [f64; 2],
    /// Phase slope `d arg G/dω` at ωc (rad per rad/s) from the two slope tests.
    pub phase_slope: f64,
    /// Ultimate gain and period from the θ = 0 test.
    pub ultimate: [f64; 2],
    /// All samples of the search.
    #[serde(skip)]
    pub record: Record,
}

impl RelaySearchResult {
    /// `G(jωc)`.
    pub fn plant_point(&self) -> Complex64 {
        Complex64::new(self.plant_response[0], self.plant_response[1])
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    Search,
    SlopeLow,
    SlopeHigh,
}

/// The θ search of section 2 (`θn = θn−1 + (ωc − ωn−1)/(ωn−1 − ωn−2)·(θn−1 − θn−2)`)
/// followed by two tests at `ωc(1 ± span)` for the phase slope, as one experiment.
#[derive(Debug, Clone)]
pub struct RelaySearch {
    s: RelaySearchSettings,
    test: RelayTest,
    tests: Vec<RelayResult>,
    phase: Phase,
    at_target: usize,
    finished: bool,
}

impl RelaySearch {
    /// A validated search.
    pub fn new(settings: RelaySearchSettings) -> Result<Self> {
        positive("target", settings.target)?;
        positive("tolerance", settings.tolerance)?;
        positive("slope_span", settings.slope_span)?;
        let test = RelayTest::new(RelaySettings {
            theta: 0.0,
            ..settings.relay
        })?;
        Ok(RelaySearch {
            s: settings,
            test,
            tests: Vec::new(),
            phase: Phase::Search,
            at_target: 0,
            finished: false,
        })
    }

    fn abort(&mut self, reason: AbortReason, t: f64) -> Step<RelaySearchResult> {
        abort_with(&mut self.finished, reason, t, self.test.record())
    }

    /// Next θ after a converged test, or the final result.
    fn next(&mut self, r: RelayResult, t: f64) -> std::result::Result<Option<f64>, AbortReason> {
        let wc = self.s.target;
        self.tests.push(r);
        let n = self.tests.len();
        match self.phase {
            Phase::Search => {
                if (r.omega - wc).abs() <= self.s.tolerance * wc {
                    self.at_target = n - 1;
                    return Ok(self.slope_tests());
                }
                if n == 1 {
                    if wc > r.omega {
                        return Err(AbortReason::Unreachable {
                            detail: format!(
                                "target {wc} rad/s is above the relay oscillation at θ = 0 ({:.4} rad/s): it needs phase lead, not delay",
                                r.omega
                            ),
                        });
                    }
                    // First guess: the phase rises by up to 90° from ω0 down
                    // to 0, taken at 60 %: a test above ωc is shorter than one
                    // below, and the phase curve corrects it in one step.
                    return Ok(Some(0.6 * (1.0 - wc / r.omega) * 0.5 * PI / wc));
                }
                // A sampled relay delays by whole samples: once the bracket is
                // narrower than a sample, the nearest test is as close as the
                // target can be reached (G(jωc) is interpolated to ωc anyway).
                if let Some(k) = self.resolution_limited() {
                    self.at_target = k;
                    return Ok(self.slope_tests());
                }
                if n >= self.s.max_tests {
                    return Err(AbortReason::Unreachable {
                        detail: format!(
                            "{n} relay tests did not reach {wc} rad/s within {} % (last {:.4} rad/s)",
                            100.0 * self.s.tolerance,
                            r.omega
                        ),
                    });
                }
                Ok(Some(self.search_theta()))
            }
            Phase::SlopeLow => {
                self.phase = Phase::SlopeHigh;
                if self.covered(1.0) {
                    return Ok(None);
                }
                Ok(Some(self.slope_theta(1.0)))
            }
            Phase::SlopeHigh => {
                let _ = t;
                Ok(None)
            }
        }
    }

    /// The test nearest the target when the tightest bracket of it is
    /// narrower than 1.5 samples in θ and that test is within 15 % of ωc. The
    /// bracket is the closest pair in θ of a test above ωc and one below (a
    /// sampled relay gives one frequency for a range of delays, so several
    /// tests can share a frequency: the one nearest the other side counts).
    fn resolution_limited(&self) -> Option<usize> {
        let wc = self.s.target;
        let dt = self.sample_period();
        let gap = self
            .tests
            .iter()
            .filter(|a| a.omega > wc)
            .flat_map(|a| {
                self.tests
                    .iter()
                    .filter(|b| b.omega < wc)
                    .map(move |b| (a.theta - b.theta).abs())
            })
            .fold(f64::INFINITY, f64::min);
        if gap > 1.5 * dt {
            return None;
        }
        let (k, best) = self
            .tests
            .iter()
            .enumerate()
            .min_by(|a, b| (a.1.omega - wc).abs().total_cmp(&(b.1.omega - wc).abs()))?;
        // The cycle's frequency moves in whole samples of its period: at a
        // coarse rate the nearest reachable one can be several per cent off;
        // the tests on both sides still give G(jωc) by interpolation.
        ((best.omega - wc).abs() <= 0.15 * wc).then_some(k)
    }

    /// The sampling period of the record.
    fn sample_period(&self) -> f64 {
        let r = self.test.record();
        r.duration() / (r.len().max(2) - 1) as f64
    }

    /// The next delay of the search: the phase-curve step; where it would
    /// repeat a delay already tried (a sampled relay delays by whole
    /// samples, so the phase curve can keep pointing at one), the secant /
    /// regula falsi; where that repeats one too, one sample from the last
    /// towards the target (so the bracket closes to a sample, and the
    /// resolution limit ends the search).
    fn search_theta(&self) -> f64 {
        let dt = self.sample_period();
        let tried = |theta: f64| {
            self.tests
                .iter()
                .any(|t| (t.theta - theta).abs() < 0.5 * dt)
        };
        if let Some(theta) = self.phase_theta().filter(|&t| !tried(t)) {
            return theta;
        }
        let secant = self.next_theta();
        if !tried(secant) {
            return secant;
        }
        let last = self.tests[self.tests.len() - 1];
        let towards = if last.omega > self.s.target {
            1.0
        } else {
            -1.0
        };
        let mut theta = last.theta;
        while tried(theta) && theta >= 0.0 {
            theta += towards * dt;
        }
        theta.max(0.0)
    }

    /// The plant phase `arg G(jω_n)` each test measured (its first-harmonic
    /// ratio), on the branch continuous with the loop phase at which it
    /// oscillated, `ψ_n = arg G(jω_n) − ω_n θ_n ∈ (−2π, 0]` (−π less the
    /// hysteresis lag).
    fn phase_points(&self) -> Vec<PhasePoint> {
        self.tests
            .iter()
            .map(|t| {
                let raw = t.plant_response().arg() - t.omega * t.theta;
                let psi = wrap_pi(raw + PI) - PI;
                PhasePoint {
                    omega: t.omega,
                    plant_phase: psi + t.omega * t.theta,
                    loop_phase: psi,
                }
            })
            .collect()
    }

    /// The next delay from the plant's phase curve as the tests measured it:
    /// the oscillation moves to ωc at `θ = (φ(ωc) − ψ)/ωc`, with `φ(ωc)`
    /// interpolated through the (up to three) tests nearest ωc and `ψ` that
    /// of the nearest. The phase curve is smooth where `ω(θ)` is not, so this
    /// lands within a few per cent in one step where the secant in `(θ, ω)`
    /// creeps. `None` with fewer than two distinct frequencies or a delay
    /// that is not positive and finite.
    fn phase_theta(&self) -> Option<f64> {
        let wc = self.s.target;
        let mut pts = self.phase_points();
        pts.sort_by(|a, b| (a.omega - wc).abs().total_cmp(&(b.omega - wc).abs()));
        let mut near: Vec<PhasePoint> = Vec::new();
        for p in pts {
            if near.len() < 3 && near.iter().all(|q| (q.omega - p.omega).abs() > 1e-6 * wc) {
                near.push(p);
            }
        }
        let phi = match near.as_slice() {
            [a, b, c] => lagrange(
                &[a.omega, b.omega, c.omega],
                &[a.plant_phase, b.plant_phase, c.plant_phase],
                wc,
            ),
            [a, b] => {
                a.plant_phase
                    + (wc - a.omega) / (b.omega - a.omega) * (b.plant_phase - a.plant_phase)
            }
            _ => return None,
        };
        let theta = (phi - near[0].loop_phase) / wc;
        (theta.is_finite() && theta > 0.0).then_some(theta)
    }

    /// The next delay of the search: the secant through the last two tests;
    /// when that is undefined (a sampled cycle's frequency moves in steps, so
    /// two delays can give the same one) or leaves the tightest bracket of
    /// the target found so far, regula falsi inside that bracket, kept off
    /// its ends; with no bracket yet, 1.5× (or half) the delay.
    fn next_theta(&self) -> f64 {
        let wc = self.s.target;
        let n = self.tests.len();
        let (a, b) = (self.tests[n - 2], self.tests[n - 1]);
        let secant = (b.omega != a.omega)
            .then(|| b.theta + (wc - b.omega) / (b.omega - a.omega) * (b.theta - a.theta))
            .filter(|t| t.is_finite())
            .map(|t| t.max(0.0));
        let above = self
            .tests
            .iter()
            .filter(|t| t.omega > wc)
            .min_by(|a, b| a.omega.total_cmp(&b.omega));
        let below = self
            .tests
            .iter()
            .filter(|t| t.omega < wc)
            .max_by(|a, b| a.omega.total_cmp(&b.omega));
        if let (Some(a), Some(b)) = (above, below) {
            let (lo, hi) = (a.theta.min(b.theta), a.theta.max(b.theta));
            let margin = 0.1 * (hi - lo);
            if let Some(t) = secant.filter(|t| *t > lo && *t < hi) {
                return t;
            }
            let theta = a.theta + (wc - a.omega) / (b.omega - a.omega) * (b.theta - a.theta);
            return theta.clamp(lo + margin, hi - margin);
        }
        secant.unwrap_or(if b.omega > wc {
            1.5 * b.theta.max(a.theta)
        } else {
            0.5 * b.theta.min(a.theta)
        })
    }

    /// Whether a search test already lies on `side` of ωc (−1 below, +1
    /// above), between 3 % and 2.5 × `slope_span` from it: the phase slope
    /// needs no extra test there.
    fn covered(&self, side: f64) -> bool {
        let wc = self.s.target;
        self.tests.iter().any(|t| {
            let d = side * (t.omega - wc) / wc;
            d >= 0.03 && d <= 2.5 * self.s.slope_span
        })
    }

    /// The slope tests still needed once a test met the target: the low one,
    /// else the high one, else none (the search tests cover both sides).
    fn slope_tests(&mut self) -> Option<f64> {
        if !self.covered(-1.0) {
            self.phase = Phase::SlopeLow;
            return Some(self.slope_theta(-1.0));
        }
        self.phase = Phase::SlopeHigh;
        (!self.covered(1.0)).then(|| self.slope_theta(1.0))
    }

    /// θ for a test at `ωc(1 + side·span)`, from the local dθ/dω of the search.
    fn slope_theta(&self, side: f64) -> f64 {
        let k = self.at_target;
        let target = &self.tests[k];
        // Local dθ/dω from the two search tests nearest the target.
        let mut near: Vec<&RelayResult> = self.tests[..=k].iter().collect();
        near.sort_by(|a, b| {
            (a.omega - target.omega)
                .abs()
                .total_cmp(&(b.omega - target.omega).abs())
        });
        let dtheta_dw = match near.get(1) {
            Some(o) if o.omega != target.omega => {
                (o.theta - target.theta) / (o.omega - target.omega)
            }
            _ => -1.0 / (target.omega * target.omega),
        };
        let dw = side * self.s.slope_span * self.s.target;
        (target.theta + dtheta_dw * dw).max(0.0)
    }

    /// The result: `G(jωc)` interpolated from the test at the target and the
    /// two slope tests, in `(ln |G|, arg G)`, quadratically through three
    /// distinct frequencies. A sampled relay's cycle moves in steps, so two
    /// tests can land on one frequency: then the nearest other tests of
    /// distinct frequency stand in, and with only two (one) distinct
    /// frequencies the interpolation is linear (the point itself).
    fn finish(&self) -> RelaySearchResult {
        let k = self.at_target;
        let n = self.tests.len();
        let mid = self.tests[k];
        let g = |r: &RelayResult| r.plant_response();
        let distinct = |a: f64, b: f64| (a - b).abs() > 1e-6 * self.s.target;
        // The slope tests first, then every other test nearest the target.
        let mut order: Vec<RelayResult> = vec![self.tests[n - 2], self.tests[n - 1]];
        let mut rest: Vec<RelayResult> = self.tests.clone();
        rest.sort_by(|a, b| {
            (a.omega - self.s.target)
                .abs()
                .total_cmp(&(b.omega - self.s.target).abs())
        });
        order.extend(rest);
        let mut pts = vec![mid];
        for r in order {
            if pts.len() == 3 {
                break;
            }
            if pts.iter().all(|p| distinct(p.omega, r.omega)) {
                pts.push(r);
            }
        }
        let phase_of = |r: &RelayResult| g(&mid).arg() + wrap_pi(g(r).arg() - g(&mid).arg());
        let (p, slope) = match pts.as_slice() {
            [a, b, c] => {
                let w = [a.omega, b.omega, c.omega];
                let ln_mag = [g(a).norm().ln(), g(b).norm().ln(), g(c).norm().ln()];
                let phase = [phase_of(a), phase_of(b), phase_of(c)];
                let at = lagrange(&w, &ln_mag, self.s.target);
                let ph = lagrange(&w, &phase, self.s.target);
                // The slope of the same parabola at ωc.
                let slope = lagrange_slope(&w, &phase, self.s.target);
                (Complex64::from_polar(at.exp(), ph), slope)
            }
            [a, b] => {
                let f = (self.s.target - a.omega) / (b.omega - a.omega);
                let ln = g(a).norm().ln() + f * (g(b).norm().ln() - g(a).norm().ln());
                let ph = phase_of(a) + f * (phase_of(b) - phase_of(a));
                let slope = (phase_of(b) - phase_of(a)) / (b.omega - a.omega);
                (Complex64::from_polar(ln.exp(), ph), slope)
            }
            _ => (g(&mid), 0.0),
        };
        let first = self.tests[0];
        RelaySearchResult {
            target: self.s.target,
            tests: self.tests.clone(),
            at_target: k,
            plant_response: [p.re, p.im],
            phase_slope: slope,
            ultimate: [first.ultimate_gain(self.s.relay.amplitude), first.period],
            record: self.test.record().clone(),
        }
    }
}

/// The derivative at `at` of the parabola through three points.
fn lagrange_slope(x: &[f64], y: &[f64], at: f64) -> f64 {
    (0..3)
        .map(|i| {
            let (j, k) = ((i + 1) % 3, (i + 2) % 3);
            y[i] * ((at - x[j]) + (at - x[k])) / ((x[i] - x[j]) * (x[i] - x[k]))
        })
        .sum()
}

/// Quadratic Lagrange interpolation through three points.
fn lagrange(x: &[f64], y: &[f64], at: f64) -> f64 {
    (0..3)
        .map(|i| {
            let mut l = y[i];
            for j in 0..3 {
                if j != i {
                    l *= (at - x[j]) / (x[i] - x[j]);
                }
            }
            l
        })
        .sum()
}

impl Experiment for RelaySearch {
    type Result = RelaySearchResult;
    fn step(&mut self, t: f64, y: f64) -> Step<RelaySearchResult> {
        if self.finished {
            return Step::Output(self.s.relay.u0);
        }
        match self.test.advance(t, y) {
            Step::Output(u) => Step::Output(u),
            Step::Aborted(a) => {
                self.finished = true;
                Step::Aborted(a)
            }
            Step::Done(r) => match self.next(r, t) {
                Err(reason) => self.abort(reason, t),
                Ok(None) => {
                    self.finished = true;
                    Step::Done(self.finish())
                }
                Ok(Some(theta)) => {
                    self.test.retarget(theta, t);
                    // Keep driving the plant this sample with the new delay.
                    let u = self.s.relay.u0 + self.s.relay.amplitude * self.test.delayed_state(t);
                    Step::Output(u)
                }
            },
        }
    }
    fn safe_output(&self) -> f64 {
        self.s.relay.u0
    }
    fn reserve(&mut self, samples: usize) {
        self.test.reserve(samples);
        self.tests.reserve(self.s.max_tests + 2);
    }
    fn progress(&self) -> Progress {
        if self.finished {
            return Progress::default();
        }
        let n = self.tests.len() as u32;
        match self.phase {
            // Test k (the one running) of at most max_tests.
            Phase::Search => Progress {
                stage: Stage::RelaySearch,
                done: n,
                total: self.s.max_tests as u32,
            },
            Phase::SlopeLow | Phase::SlopeHigh => Progress {
                stage: Stage::RelaySlope,
                done: n.saturating_sub(self.at_target as u32 + 1),
                total: 2,
            },
        }
    }
}
