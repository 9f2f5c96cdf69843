//! The search over the relay's delay that places the limit cycle at a
//! target frequency (relay paper section 2), with two extra tests around it
//! for the phase slope.

use super::super::envelope::{AbortReason, Record, abort_with};
use super::super::{Experiment, Progress, Stage, Step};
use super::test::{RelayResult, RelaySettings, RelayTest};
use crate::error::{Result, positive};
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
    /// The first test's delay (default 0: the classic ultimate point). A
    /// relay on a closed loop (through the controller) has no useful
    /// ultimate point: it starts at `π/ωc`, where a loop of phase ≈ 0 at
    /// ωc would oscillate.
    pub initial_theta: f64,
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
            initial_theta: 0.0,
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
        if !(settings.initial_theta.is_finite() && settings.initial_theta >= 0.0) {
            return Err(crate::error::TuningError::OutOfRange {
                name: "initial_theta",
                value: settings.initial_theta,
                expected: "finite and ≥ 0",
            });
        }
        let test = RelayTest::new(RelaySettings {
            theta: settings.initial_theta,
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
                if n == 1 && self.s.initial_theta > 0.0 {
                    // One point of the phase curve: the delay that puts
                    // the loop phase of this test at ωc, the curve taken flat.
                    let p = self.phase_points()[0];
                    let theta = (p.plant_phase - p.loop_phase) / wc;
                    return Ok(Some(if theta.is_finite() && theta > 0.0 {
                        theta
                    } else {
                        0.5 * r.theta
                    }));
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
                self.within_a_period(self.search_theta()).map(Some)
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

    /// `theta`, if it is a delay the target can need: under one period of
    /// ωc (the phase condition is modulo 2π, and an open-loop plant needs
    /// `(π + arg G(jωc))/ωc`, less). A search that asks for more has tests
    /// whose frequency does not follow the delay — a closed loop with a
    /// resonance locks the relay onto it — and ends with that said, not
    /// after the envelope's whole duration.
    fn within_a_period(&self, theta: f64) -> std::result::Result<f64, AbortReason> {
        let wc = self.s.target;
        if theta <= std::f64::consts::TAU / wc {
            return Ok(theta);
        }
        let seen: Vec<String> = self
            .tests
            .iter()
            .map(|t| format!("{:.2} rad/s at θ = {:.4} s", t.omega, t.theta))
            .collect();
        Err(AbortReason::Unreachable {
            detail: format!(
                "the relay's oscillation does not follow its delay towards {wc} rad/s ({}; the next would need θ = {theta:.3} s, beyond one period 2π/ωc = {:.3} s): a lightly damped closed loop locks the relay onto its resonance — use the sine test",
                seen.join(", "),
                std::f64::consts::TAU / wc
            ),
        })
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
        let (p, slope) = interpolate_at_target(&self.tests, self.at_target, self.s.target);
        let first = self.tests[0];
        RelaySearchResult {
            target: self.s.target,
            tests: self.tests.clone(),
            at_target: self.at_target,
            plant_response: [p.re, p.im],
            phase_slope: slope,
            ultimate: [first.ultimate_gain(self.s.relay.amplitude), first.period],
            record: self.test.record().clone(),
        }
    }
}

/// `G(jωc)` and the phase slope at `target` from the tests (see
/// [`RelaySearch`]'s result): quadratic in `(ln |G|, arg G)` through the test
/// at the target and the two nearest other frequencies (the slope tests
/// first), linear with two, the point itself with one.
pub(crate) fn interpolate_at_target(
    tests: &[RelayResult],
    at_target: usize,
    target: f64,
) -> (Complex64, f64) {
    let k = at_target;
    let n = tests.len();
    let mid = tests[k];
    let g = |r: &RelayResult| r.plant_response();
    let distinct = |a: f64, b: f64| (a - b).abs() > 1e-6 * target;
    // The slope tests first, then every other test nearest the target.
    let mut order: Vec<RelayResult> = vec![tests[n - 2], tests[n - 1]];
    let mut rest: Vec<RelayResult> = tests.to_vec();
    rest.sort_by(|a, b| {
        (a.omega - target)
            .abs()
            .total_cmp(&(b.omega - target).abs())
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
    match pts.as_slice() {
        [a, b, c] => {
            let w = [a.omega, b.omega, c.omega];
            let ln_mag = [g(a).norm().ln(), g(b).norm().ln(), g(c).norm().ln()];
            let phase = [phase_of(a), phase_of(b), phase_of(c)];
            let at = lagrange(&w, &ln_mag, target);
            let ph = lagrange(&w, &phase, target);
            // The slope of the same parabola at ωc.
            let slope = lagrange_slope(&w, &phase, target);
            (Complex64::from_polar(at.exp(), ph), slope)
        }
        [a, b] => {
            let f = (target - a.omega) / (b.omega - a.omega);
            let ln = g(a).norm().ln() + f * (g(b).norm().ln() - g(a).norm().ln());
            let ph = phase_of(a) + f * (phase_of(b) - phase_of(a));
            let slope = (phase_of(b) - phase_of(a)) / (b.omega - a.omega);
            (Complex64::from_polar(ln.exp(), ph), slope)
        }
        _ => (g(&mid), 0.0),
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
