//! What a retune leaves behind for people and scripts: the stage's files
//! (`report.json`, `experiment.csv`, SVG plots), the JSON forms of margins
//! and discrete controllers they share with the CLI, and the plots.
//! The pipeline itself is `fractune_tuning::autotune`.

mod files;
pub mod html;
pub mod plot;
pub mod stage;
pub mod validation;

pub use files::{write, write_samples};

/// Every file a stage directory may hold, as the report writers name them:
/// `autotune --report DIR` refuses an input that is one of them.
pub const STAGE_FILES: &[&str] = &[
    "report.json",
    "failed.json",
    "report.html",
    "experiment.csv",
    "experiment.svg",
    "predicted-step.csv",
    "step.svg",
    "bode.svg",
    "nyquist.svg",
    "validation.csv",
    "validation.json",
    "validation.svg",
];

use anyhow::Result;
use fractune_tuning::autotune::Request;
use fractune_tuning::discrete::Discretization;
use serde_json::{Map, Value, json};

pub use crate::present::{margin_text, margin_value};

/// What was asked for, as a report's `request` object.
pub fn request_json(r: &Request) -> Value {
    json!({"method": r.method, "wc_rad_s": r.wc, "pm_deg": r.pm, "ts": r.ts,
           "amplitude": r.amplitude, "hysteresis": r.hysteresis, "envelope": r.envelope,
           "sine_kp": r.sine_kp, "sine_periods": r.sine_periods,
           "through_controller": r.through_controller,
           "settle_window_s": r.settle_window})
}

/// The `discretize --json` object.
pub fn discrete_json(d: &Discretization, wc: f64) -> Result<Map<String, Value>> {
    let sos: Vec<Value> = d.sections.iter().map(|s| json!(s.row())).collect();
    let mut out: Map<String, Value> = [
        ("method", json!(d.method)),
        ("order", json!(d.order)),
        ("ts", json!(d.ts)),
        ("wc", json!(wc)),
        ("sos", Value::Array(sos)),
        (
            "recurrence",
            d.recurrence
                .as_ref()
                .map_or(Value::Null, |r| json!({"a": r.a, "b": r.b})),
        ),
        ("band_error", serde_json::to_value(d.band_error)?),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    if let Some(a) = d.alpha {
        out.insert("alpha".into(), json!(a));
    }
    if let Some(why) = &d.recurrence_withheld {
        out.insert("recurrence_withheld".into(), json!(why));
    }
    if !d.fir.is_empty() {
        out.insert("fir".into(), json!(d.fir));
    }
    Ok(out)
}
