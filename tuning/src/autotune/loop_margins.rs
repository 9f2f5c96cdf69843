//! The margins of a designed loop, from a model or from one measured point.

use num_complex::Complex64;
use serde::Serialize;

use crate::analysis::Check;
use crate::{Controller, FrequencyResponse, MarginOptions, Plant, Result, analyze};

/// Margins of a loop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LoopMargins {
    /// Phase margin (deg).
    pub phase_margin_deg: Option<f64>,
    /// Gain crossover (rad/s).
    pub gain_crossover: Option<f64>,
    /// Gain margin (dB): how far the loop gain may rise, over the phase
    /// crossovers with `|L| < 1` (the convention of [`crate::margins`]);
    /// `+∞` without one (JSON `"infinite"`), `None` when unknown (a one-point
    /// design without a model).
    #[serde(serialize_with = "serialize_margin_db")]
    pub gain_margin_db: Option<f64>,
    /// Gain decrease margin (dB): how far it may fall, over the phase
    /// crossovers with `|L| > 1` (a conditionally stable loop); same encoding.
    #[serde(serialize_with = "serialize_margin_db")]
    pub gain_decrease_margin_db: Option<f64>,
    /// Closed-loop stable (with a model only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stable: Option<bool>,
    /// `|L(jωc)|` when only the measured point is known.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub loop_magnitude_at_wc: Option<f64>,
    /// Closed-loop poles in the right half-plane, from the stability test
    /// that decided `stable` (with a model only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub unstable_poles: Option<usize>,
}

/// Serialises a margin in dB: the number, `"infinite"` / `"-infinite"` (no
/// crossover of that kind; never `null`), or `null` only when it is unknown.
pub fn serialize_margin_db<S: serde::Serializer>(
    v: &Option<f64>,
    s: S,
) -> core::result::Result<S::Ok, S::Error> {
    match *v {
        Some(x) if x.is_finite() => s.serialize_f64(x),
        Some(x) if x > 0.0 => s.serialize_str("infinite"),
        Some(_) => s.serialize_str("-infinite"),
        None => s.serialize_none(),
    }
}

impl LoopMargins {
    /// The margins of `c` on `plant` (searched around `wc`), with stability.
    pub fn on(plant: &Plant, c: &Controller, wc: f64) -> Result<Self> {
        let an = analyze(plant, c, &MarginOptions::around(wc, 3.0))?;
        let unstable_poles = match (&an.argument_principle, &an.matignon) {
            (Check::Ran(a), _) => Some(a.unstable_poles),
            (_, Check::Ran(m)) => Some(m.unstable_poles),
            _ => None,
        };
        Ok(LoopMargins {
            phase_margin_deg: an.margins.phase_margin_deg,
            gain_crossover: an.margins.gain_crossover,
            gain_margin_db: Some(an.margins.gain_margin_db),
            gain_decrease_margin_db: Some(an.margins.gain_decrease_margin_db),
            stable: Some(an.stable),
            loop_magnitude_at_wc: None,
            unstable_poles,
        })
    }

    /// Margins known from one measured point: `L(jωc) = C(jωc)·P̂(jωc)`
    /// (the phase margin at ωc and `|L(jωc)|`; no gain margin, no stability).
    pub fn at_point(c: &Controller, p: Complex64, wc: f64) -> Self {
        let l = c.response(wc) * p;
        LoopMargins {
            phase_margin_deg: Some(180.0 + l.arg().to_degrees()),
            gain_crossover: Some(wc),
            gain_margin_db: None,
            gain_decrease_margin_db: None,
            stable: None,
            loop_magnitude_at_wc: Some(l.norm()),
            unstable_poles: None,
        }
    }
}
