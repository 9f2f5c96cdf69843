//! The one error type of `fractune-tuning`.

use thiserror::Error;

/// A number as people read it in an error: `0.8`, `1e300`, `1.5e-9`
/// (never 300 digits).
pub struct Compact(pub f64);

impl std::fmt::Display for Compact {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let v = self.0;
        if v != 0.0 && v.is_finite() && !(1e-4..1e7).contains(&v.abs()) {
            write!(f, "{v:e}")
        } else {
            write!(f, "{v}")
        }
    }
}

/// Everything that can go wrong in design, analysis and identification.
///
/// Variants carry the offending parameter and its value so that a caller can
/// report *what* and *where* without parsing text.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum TuningError {
    /// A parameter is NaN or infinite.
    #[error("parameter `{name}` must be finite, got {value}")]
    NonFinite {
        /// Parameter name as the user spells it.
        name: &'static str,
        /// The offending value.
        value: f64,
    },
    /// A parameter is outside its admissible range.
    #[error("parameter `{name}` = {} is out of range: {expected}", Compact(*.value))]
    OutOfRange {
        /// Parameter name as the user spells it.
        name: &'static str,
        /// The offending value.
        value: f64,
        /// Human-readable admissible range.
        expected: &'static str,
    },
    /// A model or controller description is inconsistent.
    #[error("invalid {what}: {reason}")]
    Invalid {
        /// What was being built (e.g. "plant", "controller").
        what: &'static str,
        /// Why it is rejected.
        reason: String,
    },
    /// The design specification cannot be met by this controller structure.
    #[error("infeasible specification for {method}: {reason}")]
    Infeasible {
        /// Design method name.
        method: &'static str,
        /// Why no controller exists.
        reason: String,
    },
    /// AFOPI: the gain margin is ≤ 0 dB for every fractional order tried
    /// (afopi paper, section 3, after eq. 24).
    #[error(
        "no stabilising FO-PI: the best gain margin over lambda in [{lambda_min}, {lambda_max}] is {best_gm_db:.3} dB (needs > 0); the model or the specification is wrong for this controller"
    )]
    NoStabilisingSolution {
        /// Lower end of the searched λ range.
        lambda_min: f64,
        /// Upper end of the searched λ range.
        lambda_max: f64,
        /// Best gain margin found (dB), `-inf` when no λ was feasible.
        best_gm_db: f64,
    },
    /// A numerical procedure failed to converge or lost accuracy.
    #[error("numerical failure in {what}: {reason}")]
    Numerical {
        /// Which procedure.
        what: &'static str,
        /// Details.
        reason: String,
    },
    /// Measured data (a step record, a sample series) is unusable at a given sample.
    #[error("sample {index}: {reason}")]
    BadData {
        /// 0-based index of the offending sample in the series as given.
        index: usize,
        /// What is wrong with it.
        reason: String,
    },
    /// The data as a whole cannot support the requested estimate.
    #[error("unusable data: {reason}")]
    Unusable {
        /// Why (too short, no step, no response, ...).
        reason: String,
    },
    /// A test or check does not apply to this loop (e.g. Matignon with dead time).
    #[error("{test} does not apply: {reason}")]
    NotApplicable {
        /// Which test.
        test: &'static str,
        /// Why not.
        reason: String,
    },
    /// An autotune experiment's plan does not fit its duration limit.
    #[error(
        "the {method} experiment needs ≈ {needed_s:.0} s at ωc = {wc} rad/s ({basis}); {limit} is {max_duration_s}"
    )]
    PlanTooLong {
        /// `relay`, `sine` or `step`.
        method: &'static str,
        /// The plan's duration (s).
        needed_s: f64,
        /// The design crossover (rad/s).
        wc: f64,
        /// How the plan was reckoned.
        basis: &'static str,
        /// The limit as the user spells it (a flag or a config key).
        limit: String,
        /// Its value (s).
        max_duration_s: f64,
    },
    /// An autotune design fails its check on the estimate.
    #[error("refused: {reason}")]
    Refused {
        /// Which check failed, with the figures.
        reason: String,
    },
    /// No controller structure meets the specification on the data.
    #[error("{reason}")]
    NoController {
        /// Why, with what would work instead.
        reason: String,
    },
    /// Another error, with what was being done when it happened.
    #[error("{context}: {inner}")]
    Context {
        /// What was being done.
        context: String,
        /// The error (not a `source`: the message already holds it).
        inner: Box<TuningError>,
    },
}

impl TuningError {
    /// This error with what was being done in front of it.
    pub fn context(self, context: impl Into<String>) -> Self {
        TuningError::Context {
            context: context.into(),
            inner: Box::new(self),
        }
    }
}

/// Result alias for this crate.
pub type Result<T> = core::result::Result<T, TuningError>;

/// The largest magnitude a parameter may have: products of a few of them
/// (a gain times a gain times `ω^λ`) must stay finite in `f64`.
pub const MAX_MAGNITUDE: f64 = 1e100;

/// The highest design or analysis frequency accepted (rad/s): far above any
/// drive loop, low enough that `ω^λ` and `e^{-jωθ}` keep their meaning.
pub const MAX_FREQUENCY: f64 = 1e9;

/// Checks that `value` is finite and at most [`MAX_MAGNITUDE`] in size,
/// naming it in the error.
pub(crate) fn finite(name: &'static str, value: f64) -> Result<f64> {
    if !value.is_finite() {
        Err(TuningError::NonFinite { name, value })
    } else if value.abs() > MAX_MAGNITUDE {
        Err(TuningError::OutOfRange {
            name,
            value,
            expected: "|value| <= 1e100",
        })
    } else {
        Ok(value)
    }
}

/// Checks that a frequency (rad/s) is positive and at most [`MAX_FREQUENCY`].
pub(crate) fn frequency(name: &'static str, value: f64) -> Result<f64> {
    if !value.is_finite() {
        return Err(TuningError::NonFinite { name, value });
    }
    if value > 0.0 && value <= MAX_FREQUENCY {
        Ok(value)
    } else {
        Err(TuningError::OutOfRange {
            name,
            value,
            expected: "0 < value <= 1e9 rad/s",
        })
    }
}

/// Checks that `value` is finite and strictly positive.
pub(crate) fn positive(name: &'static str, value: f64) -> Result<f64> {
    finite(name, value)?;
    if value > 0.0 {
        Ok(value)
    } else {
        Err(TuningError::OutOfRange {
            name,
            value,
            expected: "> 0",
        })
    }
}

/// Checks that `value` is finite and non-negative.
pub(crate) fn non_negative(name: &'static str, value: f64) -> Result<f64> {
    finite(name, value)?;
    if value >= 0.0 {
        Ok(value)
    } else {
        Err(TuningError::OutOfRange {
            name,
            value,
            expected: ">= 0",
        })
    }
}

/// Checks `lo <= value < hi`.
pub(crate) fn in_closed_open(
    name: &'static str,
    value: f64,
    lo: f64,
    hi: f64,
    expected: &'static str,
) -> Result<f64> {
    finite(name, value)?;
    if value >= lo && value < hi {
        Ok(value)
    } else {
        Err(TuningError::OutOfRange {
            name,
            value,
            expected,
        })
    }
}

/// Checks `0 <= value <= 1`.
pub(crate) fn in_unit_interval(name: &'static str, value: f64) -> Result<f64> {
    finite(name, value)?;
    if (0.0..=1.0).contains(&value) {
        Ok(value)
    } else {
        Err(TuningError::OutOfRange {
            name,
            value,
            expected: "within [0, 1]",
        })
    }
}

/// Checks `lo < value < hi` (open interval).
pub(crate) fn in_open(
    name: &'static str,
    value: f64,
    lo: f64,
    hi: f64,
    expected: &'static str,
) -> Result<f64> {
    finite(name, value)?;
    if value > lo && value < hi {
        Ok(value)
    } else {
        Err(TuningError::OutOfRange {
            name,
            value,
            expected,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn absurd_magnitudes_and_frequencies_name_the_parameter() {
        let e = finite("k", 1e308).expect_err("too large").to_string();
        assert_eq!(e, "parameter `k` = 1e308 is out of range: |value| <= 1e100");
        assert_eq!(finite("k", -1e100), Ok(-1e100));
        let e = frequency("wc", 1e300).expect_err("too high").to_string();
        assert_eq!(
            e,
            "parameter `wc` = 1e300 is out of range: 0 < value <= 1e9 rad/s"
        );
        assert!(matches!(
            frequency("wc", 0.0),
            Err(TuningError::OutOfRange { name: "wc", .. })
        ));
        assert!(matches!(
            frequency("wc", f64::NAN),
            Err(TuningError::NonFinite { name: "wc", .. })
        ));
        assert_eq!(frequency("wc", 1e9), Ok(1e9));
    }
}
