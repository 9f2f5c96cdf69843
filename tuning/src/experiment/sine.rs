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
use super::{Experiment, Step};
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
        let m_start = end - t0 - self.s.measure_periods as f64 * period;
        let integrate = |from: f64, f: &dyn Fn(usize) -> Complex64| {
            let mut acc = Complex64::new(0.0, 0.0);
            for i in 1..rel.len() {
                let (a, b) = (rel[i - 1].max(from), rel[i].min(end - t0));
                if b <= a {
                    continue;
                }
                acc += 0.5 * (b - a) * (f(i - 1) + f(i));
            }
            acc
        };
        let p = integrate(m_start, &|i| z[i]) / (end - t0 - m_start);
        let conj_ratio = x1.conj() / x1;
        let tail = conj_ratio * (p.conj() - p) / Complex64::new(0.0, 2.0 * w);
        let dp = Complex64::new(0.0, -1.0) * (integrate(0.0, &|i| p - z[i]) - tail);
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
}
