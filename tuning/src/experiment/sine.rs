//! The single sine test of the FO-KC paper (eq. 17; estimator derived in the
//! errata): `P(jω)` and `dP/dω` from one run at one frequency, open loop or
//! in closed loop around a P controller (the UR10 case).
//!
//! With an input `u = Re{U1 e^{jωt}}` from rest, `z(t) = 2 y(t) e^{−jωt}/U1`
//! has mean `P(jω)` over whole steady periods, and
//! `dP/dω = −j·[∫₀^{nT} (P − z) dt − (Ū1/U1)(P̄ − P)/(2jω)]`
//! (for `u = A sin ωt`, `U1 = −jA` and the last term is `Im P/ω`). `U1` is the
//! exact first harmonic of the held (staircase) input, so the hold's half-sample
//! delay is accounted for. In closed loop (`u = kp (r − y)`, `r = A sin ωt`)
//! the same estimator gives `T` and `T'` from `r` to `y`, and with the sampled
//! feedback `d = e^{−jωTs/2}`: `P = T/(kp(1 − T d))`, `P' = (T' + T² d')/(kp(1 − T d)²)`.

use super::envelope::{AbortReason, Envelope, Record, abort_with, check_sample};
use super::{Experiment, Progress, Stage, Step};
use crate::error::{Result, positive};
use num_complex::Complex64;
use serde::Serialize;
use std::f64::consts::PI;

/// Open or closed loop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "loop", rename_all = "kebab-case")]
pub enum SineMode {
    /// `u = u0 + A sin ωt`.
    Open,
    /// `u = u0 + kp (y0 + A sin ωt − y)`.
    Closed {
        /// Proportional gain of the loop the test runs in.
        kp: f64,
    },
}

/// Settings of a sine test.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SineSettings {
    /// Output at the operating point.
    pub u0: f64,
    /// Output-side operating point.
    pub y0: f64,
    /// Sine amplitude `A` (input in open loop, reference in closed loop).
    pub amplitude: f64,
    /// Frequency ω (rad/s).
    pub omega: f64,
    /// Open or closed loop.
    pub mode: SineMode,
    /// Whole periods in the run (the transient must have died out well before the end).
    pub periods: usize,
    /// Last whole periods averaged for `P(jω)`.
    pub measure_periods: usize,
    /// Limits.
    pub envelope: Envelope,
}

/// What a sine test measured.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SineResult {
    /// Frequency (rad/s).
    pub omega: f64,
    /// `P(jω)`: `[re, im]`.
    pub plant_response: [f64; 2],
    /// `dP/dω`: `[re, im]`.
    pub plant_slope: [f64; 2],
    /// Closed-loop `T(jω)` and `T'` when run in closed loop.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub closed_loop: Option<[[f64; 2]; 2]>,
    /// Samples.
    #[serde(skip)]
    pub record: Record,
}

impl SineResult {
    /// `P(jω)`.
    pub fn response(&self) -> Complex64 {
        Complex64::new(self.plant_response[0], self.plant_response[1])
    }
    /// `dP/dω`.
    pub fn slope(&self) -> Complex64 {
        Complex64::new(self.plant_slope[0], self.plant_slope[1])
    }
}

/// One sine test.
#[derive(Debug, Clone)]
pub struct SineTest {
    s: SineSettings,
    record: Record,
    /// The excitation (input or reference) at each sample.
    excitation: Vec<f64>,
    t0: Option<f64>,
    finished: bool,
}

impl SineTest {
    /// A validated sine test.
    pub fn new(settings: SineSettings) -> Result<Self> {
        settings.envelope.validate()?;
        positive("amplitude", settings.amplitude)?;
        positive("omega", settings.omega)?;
        if settings.measure_periods == 0 || settings.measure_periods >= settings.periods {
            return Err(crate::error::TuningError::Invalid {
                what: "sine test",
                reason: format!(
                    "need 0 < measure_periods ({}) < periods ({})",
                    settings.measure_periods, settings.periods
                ),
            });
        }
        match settings.mode {
            SineMode::Open => {
                settings
                    .envelope
                    .admits("u0 + amplitude", settings.u0 + settings.amplitude)?;
                settings
                    .envelope
                    .admits("u0 - amplitude", settings.u0 - settings.amplitude)?;
            }
            SineMode::Closed { kp } => {
                positive("kp", kp)?;
                settings.envelope.admits("u0", settings.u0)?;
            }
        }
        Ok(SineTest {
            s: settings,
            record: Record::default(),
            excitation: Vec::new(),
            t0: None,
            finished: false,
        })
    }

    fn abort(&mut self, reason: AbortReason, t: f64) -> Step<SineResult> {
        abort_with(&mut self.finished, reason, t, &self.record)
    }

    /// The estimator of the module docs on the samples, up to `n` whole periods.
    fn estimate(&self) -> SineResult {
        let w = self.s.omega;
        let period = 2.0 * PI / w;
        let t0 = self.record.t[0];
        let end = t0 + self.s.periods as f64 * period;
        let t = &self.record.t;
        let rel: Vec<f64> = t.iter().map(|&x| x - t0).collect();
        let y: Vec<f64> = self.record.y.iter().map(|v| v - self.s.y0).collect();
        // Exact first harmonic of the held excitation over whole periods.
        let exc: Vec<f64> = match self.s.mode {
            SineMode::Open => self.record.u.iter().map(|v| v - self.s.u0).collect(),
            SineMode::Closed { .. } => self.excitation.clone(),
        };
        let mut x1 = Complex64::new(0.0, 0.0);
        for i in 0..t.len() {
            let a = rel[i];
            let b = if i + 1 < t.len() {
                rel[i + 1]
            } else {
                end - t0
            }
            .min(end - t0);
            if b <= a {
                continue;
            }
            let e = |x: f64| Complex64::from_polar(1.0, -w * x);
            x1 += exc[i] * (e(a) - e(b)) / Complex64::new(0.0, w);
        }
        x1 *= 2.0 / (end - t0);
        // z(t) = 2 y e^{−jωt}/X1; P = mean over the last periods; ∫(P − z).
        let z: Vec<Complex64> = rel
            .iter()
            .zip(&y)
            .map(|(&x, &v)| 2.0 * v * Complex64::from_polar(1.0, -w * x) / x1)
            .collect();
        let integrate_over = |from: f64, to: f64, f: &dyn Fn(usize) -> Complex64| {
            let mut acc = Complex64::new(0.0, 0.0);
            for i in 1..rel.len() {
                let (a, b) = (rel[i - 1].max(from), rel[i].min(to));
                if b <= a {
                    continue;
                }
                acc += 0.5 * (b - a) * (f(i - 1) + f(i));
            }
            acc
        };
        // Mean of z over each whole period (trapezoids on the samples inside it).
        let period_means: Vec<Complex64> = (0..self.s.periods)
            .map(|k| {
                let (a, b) = (k as f64 * period, (k + 1) as f64 * period);
                let lo = rel.partition_point(|&x| x < a).saturating_sub(1).max(1);
                let hi = (rel.partition_point(|&x| x <= b) + 1).min(rel.len());
                let mut acc = Complex64::new(0.0, 0.0);
                for i in lo..hi {
                    let (l, h) = (rel[i - 1].max(a), rel[i].min(b));
                    if h > l {
                        acc += 0.5 * (h - l) * (z[i - 1] + z[i]);
                    }
                }
                acc / period
            })
            .collect();
        let steady = SteadyState::fit(&period_means, self.s.measure_periods);
        let p = steady.p;
        let conj_ratio = x1.conj() / x1;
        let tail = conj_ratio * (p.conj() - p) / Complex64::new(0.0, 2.0 * w);
        // ∫₀^∞ (P − z): measured over the periods that carry a transient the
        // drift model does not describe, the drift's geometric sum after them
        // (none without a drift: beyond the transient, whole periods of P − z
        // are zero but for noise, which a longer integral only accumulates).
        let measured = integrate_over(0.0, steady.measured_periods as f64 * period, &|i| p - z[i]);
        let dp = Complex64::new(0.0, -1.0) * (measured + steady.remainder(period) - tail);
        match self.s.mode {
            SineMode::Open => SineResult {
                omega: w,
                plant_response: [p.re, p.im],
                plant_slope: [dp.re, dp.im],
                closed_loop: None,
                record: self.record.clone(),
            },
            SineMode::Closed { kp } => {
                let ts = (t[t.len() - 1] - t[0]) / (t.len() - 1) as f64;
                let d = Complex64::from_polar(1.0, -w * ts / 2.0);
                let dd = d * Complex64::new(0.0, -ts / 2.0);
                let (tt, dt) = (p, dp);
                let den = 1.0 - tt * d;
                let plant = tt / (kp * den);
                let slope = (dt + tt * tt * dd) / (kp * den * den);
                SineResult {
                    omega: w,
                    plant_response: [plant.re, plant.im],
                    plant_slope: [slope.re, slope.im],
                    closed_loop: Some([[tt.re, tt.im], [dt.re, dt.im]]),
                    record: self.record.clone(),
                }
            }
        }
    }
}

/// The steady state of the period means of `z` (`z̄_k`): `P`, and a slow
/// drift `z̄_k = P + D r^(k−k0)` when one is measurable above the noise (a
/// slow closed-loop or plant mode that a run of whole periods cannot wait
/// out: a sine from rest into the UR10's P loop leaves a drift with a time
/// constant of 6 periods).
#[derive(Debug, Clone, Copy)]
struct SteadyState {
    p: Complex64,
    /// `(D, r, k0)` of the drift.
    drift: Option<(Complex64, f64, usize)>,
    /// Periods from the start whose integral of `P − z` is taken from the
    /// samples; the drift model covers the rest.
    measured_periods: usize,
}

impl SteadyState {
    fn fit(means: &[Complex64], measure: usize) -> Self {
        let n = means.len();
        let plain = |measure: usize| {
            let m = measure.clamp(1, n);
            means[n - m..].iter().sum::<Complex64>() / m as f64
        };
        // Too short to separate a drift from the transient: the plain mean.
        if n < 6 {
            return SteadyState {
                p: plain(measure),
                drift: None,
                measured_periods: n,
            };
        }
        // Noise of one period mean, from second differences of the later
        // half (Var(Δ²) = 6σ² for white noise; a slow drift hardly enters).
        let half = &means[n / 2..];
        let d2: Vec<f64> = half
            .windows(3)
            .map(|w| (w[2] - 2.0 * w[1] + w[0]).norm_sqr())
            .collect();
        let sigma = (d2.iter().sum::<f64>() / (6.0 * d2.len().max(1) as f64)).sqrt();
        let floor = 3.0 * sigma + 1e-9 * means[n - 1].norm();
        // The drift: z̄_k = P + D r^(k−k0) for k ≥ k0 (the first period holds
        // the start from rest), r by a scan of the residual with P and D
        // solved linearly for each r (variable projection: unbiased under
        // noise, unlike a ratio of noisy differences).
        let k0 = 1;
        let tail = &means[k0..];
        let linear = |r: f64| {
            let (mut s00, mut s01, mut s11) = (0.0, 0.0, 0.0);
            let (mut b0, mut b1) = (Complex64::new(0.0, 0.0), Complex64::new(0.0, 0.0));
            let mut g = 1.0;
            for m in tail {
                s00 += 1.0;
                s01 += g;
                s11 += g * g;
                b0 += m;
                b1 += m * g;
                g *= r;
            }
            let det = s00 * s11 - s01 * s01;
            let p = (b0 * s11 - b1 * s01) / det;
            let d = (b1 * s00 - b0 * s01) / det;
            let mut g = 1.0;
            let mut sse = 0.0;
            for m in tail {
                sse += (m - p - d * g).norm_sqr();
                g *= r;
            }
            (p, d, sse)
        };
        let r = crate::numeric::golden_min(|r| linear(r).2, 0.0, 0.995, 1e-6);
        let (p, d, _) = linear(r);
        let drift_size = d.norm() * (1.0 - r.powi((n - 1 - k0) as i32));
        if !(r > 1e-3 && r < 0.99 && drift_size > 2.0 * floor) {
            let p = plain(measure);
            return SteadyState {
                p,
                drift: None,
                measured_periods: transient_periods(means, p, floor),
            };
        }
        // The recorded periods are integrated from the samples (the drift
        // model's error, amplified by 1/(1 − r), would cost more than their
        // noise); the model covers only what is left after the record.
        SteadyState {
            p,
            drift: Some((d, r, k0)),
            measured_periods: n,
        }
    }

    /// `∫ (P − z) dt` over the periods after `measured_periods`, to infinity,
    /// from the drift model.
    fn remainder(&self, period: f64) -> Complex64 {
        match self.drift {
            Some((d, r, k0)) => {
                let k1 = self.measured_periods.max(k0);
                -period * d * r.powi((k1 - k0) as i32) / (1.0 - r)
            }
            None => Complex64::new(0.0, 0.0),
        }
    }
}

/// Whole periods from the start that carry the transient: those before the
/// first two consecutive periods whose mean of `z` is within `floor` (the
/// noise of a period mean) of `P`.
fn transient_periods(means: &[Complex64], p: Complex64, floor: f64) -> usize {
    let off: Vec<f64> = means.iter().map(|m| (m - p).norm()).collect();
    first_quiet(&off, floor)
}

/// The first index from which two consecutive values are within `floor`
/// (the length when there is none): a transient has ended there, and a
/// later value beyond `floor` is noise, not a reason to integrate it.
fn first_quiet(off: &[f64], floor: f64) -> usize {
    off.windows(2)
        .position(|w| w[0] <= floor && w[1] <= floor)
        .unwrap_or(off.len())
}

impl Experiment for SineTest {
    type Result = SineResult;
    fn step(&mut self, t: f64, y: f64) -> Step<SineResult> {
        if self.finished {
            return Step::Output(self.s.u0);
        }
        let last = self.record.t.last().copied();
        if let Some(reason) = check_sample(&self.s.envelope, self.t0, last, self.s.y0, t, y) {
            return self.abort(reason, t);
        }
        let t0 = *self.t0.get_or_insert(t);
        let period = 2.0 * PI / self.s.omega;
        if t - t0 >= self.s.periods as f64 * period {
            self.record.push(t, self.s.u0, y);
            self.excitation.push(0.0);
            self.finished = true;
            return Step::Done(self.estimate());
        }
        let sine = self.s.amplitude * (self.s.omega * (t - t0)).sin();
        let u = match self.s.mode {
            SineMode::Open => self.s.u0 + sine,
            SineMode::Closed { kp } => self.s.u0 + kp * (self.s.y0 + sine - y),
        };
        if u < self.s.envelope.u_min || u > self.s.envelope.u_max {
            self.record.push(t, self.s.u0, y);
            self.excitation.push(sine);
            return self.abort(AbortReason::OutputLimit { u }, t);
        }
        self.record.push(t, u, y);
        self.excitation.push(sine);
        Step::Output(u)
    }
    fn safe_output(&self) -> f64 {
        self.s.u0
    }
    fn reserve(&mut self, samples: usize) {
        self.record.reserve(samples);
        if matches!(self.s.mode, SineMode::Closed { .. }) {
            self.excitation.reserve(samples);
        }
    }
    fn progress(&self) -> Progress {
        if self.finished {
            return Progress::default();
        }
        let elapsed = match (self.t0, self.record.t.last()) {
            (Some(t0), Some(&t)) => t - t0,
            _ => 0.0,
        };
        Progress {
            stage: Stage::Sine,
            done: (elapsed * self.s.omega / (2.0 * PI)).floor() as u32,
            total: self.s.periods as u32,
        }
    }
}
