//! The files a retune's stage holds, as types: [`StageReport`]
//! (`report.json`, also what `autotune --report` writes), [`FailedReport`]
//! (`failed.json`) and [`ValidationRecord`] (`validation.json`). Every writer builds one and every reader (the stage's
//! page, `ctl report`) parses one; what the page only tabulates (the
//! request, the estimates, the discretisation) stays a JSON object, what
//! code decides on is typed. Files of the previous release load unchanged
//! (their keys are these; unknown keys are kept).

use crate::gate::Gate;
use fractune_tuning::Controller;
use fractune_tuning::autotune::Method;
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

/// Where a stage stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StageStatus {
    /// A design waits for `apply` (see its gate).
    Staged,
    /// The retune failed (see its error).
    Failed,
}

/// The experiment's summary.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ExperimentRecord {
    /// `relay`, `sine` or `step`.
    #[serde(
        default,
        deserialize_with = "present",
        skip_serializing_if = "Option::is_none"
    )]
    pub kind: Option<Value>,
    /// How long it ran (s).
    #[serde(
        default,
        deserialize_with = "present",
        skip_serializing_if = "Option::is_none"
    )]
    pub duration_s: Option<Value>,
    /// Samples recorded.
    #[serde(
        default,
        deserialize_with = "present",
        skip_serializing_if = "Option::is_none"
    )]
    pub samples: Option<Value>,
    /// What it estimated (a table on the page).
    #[serde(
        default,
        deserialize_with = "present",
        skip_serializing_if = "Option::is_none"
    )]
    pub estimates: Option<Value>,
    /// Anything else it reported.
    #[serde(flatten)]
    pub other: Map<String, Value>,
}

/// One relaxation a design needed to exist.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RelaxationRecord {
    /// What was relaxed (`phase_slope`, `hf_gain`, `method`).
    pub what: String,
    /// The figures, in words.
    pub detail: String,
}

/// A loop's margins as a report carries them (predicted, or on a plant).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MarginsRecord {
    /// Phase margin (deg).
    #[serde(
        default,
        deserialize_with = "present",
        skip_serializing_if = "Option::is_none"
    )]
    pub phase_margin_deg: Option<Value>,
    /// Gain crossover (rad/s).
    #[serde(
        default,
        deserialize_with = "present",
        skip_serializing_if = "Option::is_none"
    )]
    pub gain_crossover: Option<Value>,
    /// Gain margin (dB, `"infinite"`, or `null`).
    #[serde(
        default,
        deserialize_with = "present",
        skip_serializing_if = "Option::is_none"
    )]
    pub gain_margin_db: Option<Value>,
    /// Gain decrease margin (dB, `"infinite"`, or `null`).
    #[serde(
        default,
        deserialize_with = "present",
        skip_serializing_if = "Option::is_none"
    )]
    pub gain_decrease_margin_db: Option<Value>,
    /// Closed-loop stability.
    #[serde(
        default,
        deserialize_with = "present",
        skip_serializing_if = "Option::is_none"
    )]
    pub stable: Option<Value>,
    /// Anything else (unstable poles, step metrics).
    #[serde(flatten)]
    pub other: Map<String, Value>,
}

/// One check of the gate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckRecord {
    /// What is checked.
    pub name: String,
    /// The figure found, for people.
    pub value: String,
    /// What it must be.
    pub limit: String,
    /// Whether it passed.
    pub passed: bool,
}

/// The saturated step check of the gate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SaturatedRecord {
    /// Setpoint step.
    pub step: f64,
    /// Output limits.
    pub u_limits: (f64, f64),
    /// What it did (overshoot, settling, …).
    pub metrics: Map<String, Value>,
    /// Anything else (the settling limit).
    #[serde(flatten)]
    pub other: Map<String, Value>,
}

/// The gate's verdict as a report carries it ([`Gate`] as written).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GateRecord {
    /// Whether `apply` may install the design.
    pub passed: bool,
    /// Phase margin used (deg).
    #[serde(default)]
    pub phase_margin_deg: Option<f64>,
    /// Gain margin used (dB, `"infinite"`, or `null`).
    #[serde(default)]
    pub gain_margin_db: Value,
    /// Gain decrease margin used.
    #[serde(default)]
    pub gain_decrease_margin_db: Value,
    /// Closed-loop stability used.
    #[serde(default)]
    pub stable: Option<bool>,
    /// Where the margins come from.
    pub basis: String,
    /// The saturated step check.
    #[serde(default)]
    pub saturated: Option<SaturatedRecord>,
    /// The control effort check.
    #[serde(default)]
    pub effort: Value,
    /// Why it failed (empty when passed).
    #[serde(default)]
    pub reasons: Vec<String>,
    /// Every check made, in order.
    #[serde(default)]
    pub checks: Vec<CheckRecord>,
}

impl GateRecord {
    /// The record of `gate`: its JSON form, read back as this type.
    pub fn of(gate: &Gate) -> serde_json::Result<Self> {
        recorded(gate)
    }
}

/// `report.json`: a staged design (or an offline `autotune --report`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StageReport {
    /// Stage id (none: an offline run).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<u64>,
    /// `staged` (none: an offline run).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub status: Option<StageStatus>,
    /// The experiment and design method.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub method: Option<Method>,
    /// What was asked for (`report::request_json`).
    #[serde(
        default,
        deserialize_with = "present",
        skip_serializing_if = "Option::is_none"
    )]
    pub request: Option<Value>,
    /// The experiment's plan (offline runs).
    #[serde(
        default,
        deserialize_with = "present",
        skip_serializing_if = "Option::is_none"
    )]
    pub plan: Option<Value>,
    /// The experiment's summary.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub experiment: Option<ExperimentRecord>,
    /// The designed controller.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub controller: Option<Controller>,
    /// Margins the experiment's data predict.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub predicted: Option<MarginsRecord>,
    /// The same on the plant it was checked on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub verified: Option<MarginsRecord>,
    /// The integer baseline, verified the same way.
    #[serde(
        default,
        deserialize_with = "present",
        skip_serializing_if = "Option::is_none"
    )]
    pub baseline: Option<Value>,
    /// The discrete controller at the loop rate (`report::discrete_json`).
    #[serde(
        default,
        deserialize_with = "present",
        skip_serializing_if = "Option::is_none"
    )]
    pub discrete: Option<Value>,
    /// What the design relaxed to exist.
    #[serde(default)]
    pub relaxed: Vec<RelaxationRecord>,
    /// Plain-language warnings.
    #[serde(default)]
    pub warnings: Vec<String>,
    /// The gate's verdict (a daemon's stage).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gate: Option<GateRecord>,
    /// What the gate checked on (`simulated plant`; `null`: nothing; absent
    /// in an offline run).
    #[serde(
        default,
        deserialize_with = "present",
        skip_serializing_if = "Option::is_none"
    )]
    pub checked_on: Option<Option<String>>,
    /// Anything else (`iso_damping` of `--gain-sweep`, keys of other releases).
    #[serde(flatten)]
    pub other: Map<String, Value>,
}

impl StageReport {
    /// The design parts of a report from a verified `autotune::Outcome`:
    /// its JSON form, read back as this type.
    pub fn of<T: Serialize>(outcome: &T) -> serde_json::Result<Self> {
        recorded(outcome)
    }
}

/// A value of the pipeline as its record type (its JSON form, read back).
pub fn recorded<R: serde::de::DeserializeOwned>(v: &impl Serialize) -> serde_json::Result<R> {
    serde_json::from_value(serde_json::to_value(v)?)
}

/// A free-form field's value (`null` when absent).
pub fn or_null(v: &Option<Value>) -> &Value {
    const NULL: &Value = &Value::Null;
    v.as_ref().unwrap_or(NULL)
}

/// A key that is present (even as `null`) is `Some`: absent and `null`
/// differ, so a file is written back as it was read.
fn present<'de, D: serde::Deserializer<'de>, T: Deserialize<'de>>(
    d: D,
) -> Result<Option<T>, D::Error> {
    T::deserialize(d).map(Some)
}

/// `failed.json`: a retune that did not stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FailedReport {
    /// Stage id.
    pub id: u64,
    /// `failed`.
    pub status: StageStatus,
    /// Why.
    pub error: String,
    /// What was asked for.
    #[serde(default)]
    pub request: Value,
}

impl FailedReport {
    /// Stage `id` failed with `error`.
    pub fn new(id: u64, error: &str, request: Value) -> Self {
        FailedReport {
            id,
            status: StageStatus::Failed,
            error: error.to_string(),
            request,
        }
    }
}

/// `validation.json`: how a validation window ended.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ValidationRecord {
    /// `validated`, `rollback` or `validation-rollback`.
    pub outcome: String,
    /// Why it rolled back (empty: it did not).
    #[serde(default)]
    pub reason: String,
    /// The window's length (s).
    pub window_s: f64,
    /// Samples recorded.
    #[serde(default)]
    pub samples: usize,
    /// Largest |error| in the window.
    #[serde(default)]
    pub max_abs_error: f64,
    /// A setpoint step within the window, if any.
    #[serde(default)]
    pub setpoint_step: Option<f64>,
    /// In words, for the page.
    #[serde(default)]
    pub summary: String,
}

/// What a stage directory holds: its design, or why it has none.
#[derive(Debug, Clone, PartialEq)]
pub enum StageFile {
    /// `report.json`.
    Staged(Box<StageReport>),
    /// `failed.json`.
    Failed(FailedReport),
}

impl StageFile {
    /// Parses the text of `report.json` (`failed` false) or `failed.json`.
    pub fn parse(text: &str, failed: bool) -> serde_json::Result<Self> {
        Ok(if failed {
            StageFile::Failed(serde_json::from_str(text)?)
        } else {
            StageFile::Staged(Box::new(serde_json::from_str(text)?))
        })
    }

    /// The stage id, if it has one.
    pub fn id(&self) -> Option<u64> {
        match self {
            StageFile::Staged(r) => r.id,
            StageFile::Failed(f) => Some(f.id),
        }
    }

    /// The stage's method (the report's, else its request's).
    pub fn method(&self) -> Option<String> {
        if let StageFile::Staged(r) = self
            && let Some(m) = r.method
        {
            return serde_json::to_value(m).ok()?.as_str().map(str::to_string);
        }
        self.request()["method"].as_str().map(str::to_string)
    }

    /// What was asked for (`null`: not recorded).
    pub fn request(&self) -> &Value {
        const NONE: &Value = &Value::Null;
        match self {
            StageFile::Staged(r) => r.request.as_ref().unwrap_or(NONE),
            StageFile::Failed(f) => &f.request,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Files this release's predecessor wrote (a daemon's stage, an offline
    /// `autotune --report --gain-sweep`, a failure) load as the types, and
    /// written back they are the same JSON, key for key.
    #[test]
    fn reports_of_the_previous_release_load_and_write_back_unchanged() {
        for (name, text) in [
            (
                "stage-report.json",
                include_str!("fixtures/stage-report.json"),
            ),
            (
                "autotune-report.json",
                include_str!("fixtures/autotune-report.json"),
            ),
        ] {
            let original: Value = serde_json::from_str(text).expect(name);
            let r: StageReport = serde_json::from_str(text).expect(name);
            assert!(r.controller.is_some() && r.predicted.is_some(), "{name}");
            assert_eq!(
                serde_json::to_value(&r).expect("serialise"),
                original,
                "{name}"
            );
        }
        let r: StageReport =
            serde_json::from_str(include_str!("fixtures/stage-report.json")).expect("stage");
        assert_eq!((r.id, r.status), (Some(1), Some(StageStatus::Staged)));
        assert_eq!(r.method, Some(Method::Step));
        let gate = r.gate.expect("a stage has a gate");
        assert!(gate.passed && !gate.checks.is_empty());
        assert_eq!(gate.basis, "identified model");
        assert_eq!(r.checked_on, Some(Some("simulated plant".to_string())));
        assert!(
            gate.saturated
                .expect("saturated")
                .metrics
                .contains_key("overshoot_pct")
        );
        let offline: StageReport =
            serde_json::from_str(include_str!("fixtures/autotune-report.json")).expect("offline");
        assert_eq!((offline.id, offline.gate.is_some()), (None, false));
        assert!(offline.other.contains_key("iso_damping"), "kept as it came");

        let text = include_str!("fixtures/failed.json");
        let f = StageFile::parse(text, true).expect("failed.json");
        assert_eq!(f.id(), Some(7));
        assert_eq!(f.method().as_deref(), Some("step"));
        let StageFile::Failed(f) = f else {
            unreachable!()
        };
        assert!(f.error.starts_with("experiment aborted"));
        assert_eq!(
            serde_json::to_value(&f).expect("serialise"),
            serde_json::from_str::<Value>(text).expect("json")
        );
        // A report whose typed part is wrong is an error naming the field.
        let bad = include_str!("fixtures/stage-report.json")
            .replace("\"passed\": true", "\"passed\": \"yes\"");
        let e = serde_json::from_str::<StageReport>(&bad).expect_err("passed is a bool");
        assert!(e.to_string().contains("invalid type"), "{e}");
    }
}
