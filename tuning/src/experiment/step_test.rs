//! The open-loop step test of the AFOPI toolbox: a baseline, a step of given
//! size, and a record until the output has settled; the record goes to
//! [`crate::identify::identify`].

use super::envelope::{AbortReason, Envelope, Record, abort_with, check_sample};
use super::{Experiment, Progress, Stage, Step};
use crate::error::{Result, TuningError, non_negative, positive};
use serde::Serialize;

/// Settings of a step test.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StepSettings {
    /// Output at the operating point (before the step).
    pub u0: f64,
    /// Output-side operating point (for the deviation limit).
    pub y0: f64,
    /// Step size `Δu` (signed).
    pub step: f64,
    /// Baseline recorded before the step (s).
    pub pre_step: f64,
    /// Length of the trailing window that must be flat to call it settled (s).
    pub settle_window: f64,
    /// Shortest time after the step before settling is checked (s).
    pub min_duration: f64,
    /// Time after the step allowed to settle (s); then the test aborts `NotSettled`.
    pub settle_timeout: f64,
    /// Limits.
    pub envelope: Envelope,
    /// After the response settled, step back to `u0` and wait (open loop)
    /// until the output is back at its baseline before finishing, so that a
    /// controller taking over finds the plant at the operating point rather
    /// than one step away (a live retune). The record for identification is
    /// the step up only; the return is bounded by 1.5 × the settling time of
    /// the step up plus one settle window, and by the envelope's maximum
    /// duration (either ends the test with its result: the data is complete).
    pub return_to_start: bool,
}

/// A finished step test.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StepTestResult {
    /// Time of the step (s).
    pub step_time: f64,
    /// Step size.
    pub step: f64,
    /// Time from the step to the settling verdict (s).
    pub settled_after: f64,
    /// Time the return to the operating point took (s; 0 without one).
    pub returned_after: f64,
    /// The record (`t, u, y`), ready for identification.
    #[serde(skip)]
    pub record: Record,
}

/// One step test.
#[derive(Debug, Clone)]
pub struct StepTest {
    s: StepSettings,
    record: Record,
    t0: Option<f64>,
    finished: bool,
    last_check: f64,
    /// The step up has settled and the output is back at `u0`.
    returning: Option<Returning>,
}

/// The return phase of a step test (see [`StepSettings::return_to_start`]).
#[derive(Debug, Clone, Copy)]
struct Returning {
    /// Time the output went back to `u0`.
    since: f64,
    /// Samples of the step up (the identification record).
    up_samples: usize,
    /// Time from the step to its settling.
    settled_after: f64,
    /// Mean output before the step and the settled change.
    base: f64,
    change: f64,
}

impl StepTest {
    /// A validated step test.
    pub fn new(settings: StepSettings) -> Result<Self> {
        settings.envelope.validate()?;
        if settings.step == 0.0 || !settings.step.is_finite() {
            return Err(TuningError::OutOfRange {
                name: "step",
                value: settings.step,
                expected: "a non-zero finite step",
            });
        }
        non_negative("pre_step", settings.pre_step)?;
        positive("settle_window", settings.settle_window)?;
        non_negative("min_duration", settings.min_duration)?;
        positive("settle_timeout", settings.settle_timeout)?;
        settings.envelope.admits("u0", settings.u0)?;
        settings
            .envelope
            .admits("u0 + step", settings.u0 + settings.step)?;
        Ok(StepTest {
            s: settings,
            record: Record::default(),
            t0: None,
            finished: false,
            last_check: f64::NEG_INFINITY,
            returning: None,
        })
    }

    fn abort(&mut self, reason: AbortReason, t: f64) -> Step<StepTestResult> {
        abort_with(&mut self.finished, reason, t, &self.record)
    }

    /// The baseline's samples (before the step) and their standard deviation
    /// (0 with fewer than five).
    fn baseline(&self, step_time: f64) -> (&[f64], f64) {
        let r = &self.record;
        let pre = &r.y[..r.t.partition_point(|&x| x < step_time)];
        let sigma = if pre.len() >= 5 {
            let m = pre.iter().sum::<f64>() / pre.len() as f64;
            (pre.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (pre.len() - 1) as f64).sqrt()
        } else {
            0.0
        };
        (pre, sigma)
    }

    /// Settled: the trailing window's block means stay within a 4 % range of
    /// the change (plus their noise), and the change is above the noise.
    fn settled(&self, step_time: f64, t: f64) -> bool {
        let r = &self.record;
        let (pre, sigma) = self.baseline(step_time);
        let base = if pre.is_empty() {
            r.y[0]
        } else {
            pre.iter().sum::<f64>() / pre.len() as f64
        };
        let w0 = r.t.partition_point(|&x| x < t - self.s.settle_window);
        let window = &r.y[w0..];
        if window.len() < 10 {
            return false;
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        // Ten block means must lie in a ±2 % band of the change (plus their
        // noise): a slow drift and an oscillation both fail it.
        let blocks = 10;
        let len = window.len() / blocks;
        let means: Vec<f64> = window.chunks(len).take(blocks).map(mean).collect();
        let (lo, hi) = means
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
                (a.min(x), b.max(x))
            });
        let change = (mean(window) - base).abs();
        let noise = 6.0 * sigma / (len as f64).sqrt();
        change > 5.0 * sigma && hi - lo <= 0.04 * change + noise
    }
}

impl StepTest {
    /// The mean output before the step and that of the last settle window.
    fn base_and_level(&self, step_time: f64, t: f64) -> (f64, f64) {
        let r = &self.record;
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
        let pre_end = r.t.partition_point(|&x| x < step_time);
        let base = if pre_end == 0 {
            r.y[0]
        } else {
            mean(&r.y[..pre_end])
        };
        let w0 = r.t.partition_point(|&x| x < t - self.s.settle_window);
        (base, mean(&r.y[w0..]))
    }

    /// The return phase's sample: done once the last settle window's mean is
    /// back within 5 % of the change from the baseline, or at its time bound.
    fn returning(&mut self, ret: Returning, t: f64, y: f64) -> Step<StepTestResult> {
        let last = self.record.t.last().copied();
        match check_sample(&self.s.envelope, self.t0, last, self.s.y0, t, y) {
            Some(AbortReason::Timeout { .. }) => return self.finish(ret, t),
            Some(reason) => return self.abort(reason, t),
            None => {}
        }
        self.record.push(t, self.s.u0, y);
        let back_for = t - ret.since;
        let due = back_for - self.last_check >= 0.1 * self.s.settle_window;
        if due {
            self.last_check = back_for;
            if back_for >= self.s.settle_window && self.back(ret, t) {
                return self.finish(ret, t);
            }
        }
        if back_for > 1.5 * ret.settled_after + self.s.settle_window {
            return self.finish(ret, t);
        }
        Step::Output(self.s.u0)
    }

    /// Back at the operating point: over the last settle window the block
    /// means lie within ±1.5 % of the change of the baseline (plus their
    /// noise), so the plant is neither away nor still ringing.
    fn back(&self, ret: Returning, t: f64) -> bool {
        let r = &self.record;
        let w0 = r.t.partition_point(|&x| x < t - self.s.settle_window);
        let window = &r.y[w0..];
        let blocks = 10;
        if window.len() < 2 * blocks {
            return false;
        }
        let len = window.len() / blocks;
        let (_, sigma) = self.baseline(self.t0.unwrap_or(t) + self.s.pre_step);
        let noise = 6.0 * sigma / (len as f64).sqrt();
        window.chunks(len).take(blocks).all(|b| {
            let m = b.iter().sum::<f64>() / b.len() as f64;
            (m - ret.base).abs() <= 0.015 * ret.change + noise
        })
    }

    fn finish(&mut self, ret: Returning, t: f64) -> Step<StepTestResult> {
        self.finished = true;
        let n = ret.up_samples;
        let r = &self.record;
        let record = Record {
            t: r.t[..n].to_vec(),
            u: r.u[..n].to_vec(),
            y: r.y[..n].to_vec(),
        };
        Step::Done(StepTestResult {
            step_time: self.t0.unwrap_or(t) + self.s.pre_step,
            step: self.s.step,
            settled_after: ret.settled_after,
            returned_after: t - ret.since,
            record,
        })
    }
}

impl Experiment for StepTest {
    type Result = StepTestResult;
    fn step(&mut self, t: f64, y: f64) -> Step<StepTestResult> {
        if self.finished {
            return Step::Output(self.s.u0);
        }
        if let Some(ret) = self.returning {
            return self.returning(ret, t, y);
        }
        let last = self.record.t.last().copied();
        if let Some(reason) = check_sample(&self.s.envelope, self.t0, last, self.s.y0, t, y) {
            return self.abort(reason, t);
        }
        let t0 = *self.t0.get_or_insert(t);
        let step_time = t0 + self.s.pre_step;
        let u = if t >= step_time {
            self.s.u0 + self.s.step
        } else {
            self.s.u0
        };
        self.record.push(t, u, y);
        let after = t - step_time;
        // The settling check costs a window; run it every tenth of a window.
        let due = after - self.last_check >= 0.1 * self.s.settle_window;
        if due {
            self.last_check = after;
        }
        if due
            && after >= self.s.min_duration.max(self.s.settle_window)
            && self.settled(step_time, t)
        {
            if self.s.return_to_start {
                let (base, level) = self.base_and_level(step_time, t);
                self.returning = Some(Returning {
                    since: t,
                    up_samples: self.record.len(),
                    settled_after: after,
                    base,
                    change: (level - base).abs(),
                });
                self.last_check = 0.0;
                return Step::Output(self.s.u0);
            }
            self.finished = true;
            return Step::Done(StepTestResult {
                step_time,
                step: self.s.step,
                settled_after: after,
                returned_after: 0.0,
                record: self.record.clone(),
            });
        }
        if after > self.s.settle_timeout {
            return self.abort(AbortReason::NotSettled { elapsed: after }, t);
        }
        Step::Output(u)
    }
    fn safe_output(&self) -> f64 {
        self.s.u0
    }
    fn reserve(&mut self, samples: usize) {
        self.record.reserve(samples);
    }
    fn progress(&self) -> Progress {
        let stage = match (self.finished, self.returning) {
            (true, _) => Stage::None,
            (false, None) => Stage::StepUp,
            (false, Some(_)) => Stage::StepReturn,
        };
        Progress {
            stage,
            done: 0,
            total: 0,
        }
    }
}
