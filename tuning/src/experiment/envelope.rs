//! The safety envelope every experiment enforces, and what an abort carries.

use crate::error::{Result, TuningError, finite, positive};
use serde::Serialize;

/// Limits an experiment must stay within.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Envelope {
    /// Lowest output the experiment may command.
    pub u_min: f64,
    /// Highest output the experiment may command.
    pub u_max: f64,
    /// Largest `|y − y0|` allowed.
    pub max_deviation: f64,
    /// Longest run (s).
    pub max_duration: f64,
}

impl Envelope {
    /// Checks the limits (`u_min < u_max`, positive deviation and duration).
    pub fn validate(&self) -> Result<()> {
        finite("u_min", self.u_min)?;
        finite("u_max", self.u_max)?;
        if self.u_min >= self.u_max {
            return Err(TuningError::Invalid {
                what: "experiment envelope",
                reason: format!("u_min {} must be below u_max {}", self.u_min, self.u_max),
            });
        }
        positive("max_deviation", self.max_deviation)?;
        positive("max_duration", self.max_duration)?;
        Ok(())
    }

    /// Checks that a planned output lies within the limits (at construction).
    pub fn admits(&self, name: &'static str, u: f64) -> Result<()> {
        if u < self.u_min || u > self.u_max || !u.is_finite() {
            return Err(TuningError::OutOfRange {
                name,
                value: u,
                expected: "an output within [u_min, u_max] of the envelope",
            });
        }
        Ok(())
    }
}

/// Why an experiment stopped early.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "reason", rename_all = "kebab-case")]
pub enum AbortReason {
    /// The commanded output would leave `[u_min, u_max]`.
    OutputLimit {
        /// The output that was refused.
        u: f64,
    },
    /// `|y − y0|` exceeded the maximum deviation.
    Deviation {
        /// The measured output.
        y: f64,
        /// `y − y0`.
        deviation: f64,
    },
    /// The maximum duration passed.
    Timeout {
        /// Elapsed time (s).
        elapsed: f64,
    },
    /// No stable limit cycle within the allotted time.
    NoOscillation {
        /// Periods seen.
        periods: usize,
    },
    /// The output did not settle within the allotted time.
    NotSettled {
        /// Elapsed time (s).
        elapsed: f64,
    },
    /// A sample was NaN or infinite.
    BadSample {
        /// The sample.
        y: f64,
    },
    /// Time did not increase.
    BadTime {
        /// The previous time.
        previous: f64,
        /// The offending time.
        t: f64,
    },
    /// The relay search cannot reach the target frequency.
    Unreachable {
        /// Why.
        detail: String,
    },
}

/// Samples of a run: time, applied output, measured output.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Record {
    /// Times (s).
    pub t: Vec<f64>,
    /// Output applied from each sample on.
    pub u: Vec<f64>,
    /// Measured output.
    pub y: Vec<f64>,
}

impl Record {
    /// Appends one sample.
    pub fn push(&mut self, t: f64, u: f64, y: f64) {
        self.t.push(t);
        self.u.push(u);
        self.y.push(y);
    }
    /// Makes room for `additional` more samples, so that pushing them never allocates.
    pub fn reserve(&mut self, additional: usize) {
        self.t.reserve(additional);
        self.u.reserve(additional);
        self.y.reserve(additional);
    }
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.t.len()
    }
    /// Whether no sample was recorded.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }
    /// Duration covered (s).
    pub fn duration(&self) -> f64 {
        match (self.t.first(), self.t.last()) {
            (Some(a), Some(b)) => b - a,
            _ => 0.0,
        }
    }
}

/// An abort: the reason, when, and the samples so far.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Abort {
    /// Why.
    #[serde(flatten)]
    pub reason: AbortReason,
    /// Time of the sample that caused it (s).
    pub at: f64,
    /// Every sample up to and including that one.
    #[serde(skip)]
    pub record: Record,
}

/// Ends an experiment: marks it finished and returns the abort with the record so far.
pub(crate) fn abort_with<R>(
    finished: &mut bool,
    reason: AbortReason,
    t: f64,
    record: &Record,
) -> super::Step<R> {
    *finished = true;
    super::Step::Aborted(Abort {
        reason,
        at: t,
        record: record.clone(),
    })
}

/// The per-sample checks shared by all experiments: time, finiteness,
/// deviation, duration. Returns the reason for the first violation.
pub(crate) fn check_sample(
    env: &Envelope,
    t0: Option<f64>,
    last_t: Option<f64>,
    y0: f64,
    t: f64,
    y: f64,
) -> Option<AbortReason> {
    if let Some(prev) = last_t
        && (t <= prev || t.is_nan())
    {
        return Some(AbortReason::BadTime { previous: prev, t });
    }
    if !t.is_finite() {
        return Some(AbortReason::BadTime {
            previous: last_t.unwrap_or(f64::NAN),
            t,
        });
    }
    if !y.is_finite() {
        return Some(AbortReason::BadSample { y });
    }
    if (y - y0).abs() > env.max_deviation {
        return Some(AbortReason::Deviation {
            y,
            deviation: y - y0,
        });
    }
    if let Some(start) = t0
        && t - start > env.max_duration
    {
        return Some(AbortReason::Timeout { elapsed: t - start });
    }
    None
}
