//! `ctl report`: the latest stage's summary, its JSON, or its page.

use super::{ReportArgs, request};
use crate::ipc::control::{self, Kind};
use crate::present::margin_value_text;
use crate::report::stage::{StageFile, or_null};
use anyhow::Result;

pub(super) fn report(prefix: &str, a: &ReportArgs) -> Result<()> {
    let dir = std::path::PathBuf::from(control::unpack(
        &request(prefix, Kind::Report, &a.axis, 0.0)?.message,
    ));
    if a.html {
        let page = dir.join(crate::report::html::FILE);
        // A stage from before pages existed gets one now.
        let page = if page.exists() {
            page
        } else {
            crate::report::html::write(&dir)?
        };
        println!("{}", page.display());
        return Ok(());
    }
    let stage = crate::report::html::read_stage(&dir)?;
    if a.json {
        let v = match &stage {
            StageFile::Staged(r) => serde_json::to_value(r)?,
            StageFile::Failed(f) => serde_json::to_value(f)?,
        };
        println!("{v}");
        return Ok(());
    }
    let id = stage.id().map_or("?".to_string(), |id| id.to_string());
    let report = match &stage {
        StageFile::Failed(f) => {
            println!("retune #{id} of {}: failed", a.axis);
            println!("  error: {}", f.error);
            None
        }
        StageFile::Staged(r) => {
            println!("retune #{id} of {}: staged", a.axis);
            Some(r)
        }
    };
    if let Some((r, c)) = report.and_then(|r| r.controller.as_ref().map(|c| (r, c))) {
        println!("  controller: {}", serde_json::to_value(c)?);
        if let Some(p) = &r.predicted {
            println!(
                "  predicted: PM {} deg at {} rad/s, GM {}, gain decrease margin {}",
                or_null(&p.phase_margin_deg),
                or_null(&p.gain_crossover),
                margin_value_text(or_null(&p.gain_margin_db)),
                margin_value_text(or_null(&p.gain_decrease_margin_db))
            );
        }
        if let Some(g) = &r.gate {
            println!(
                "  gate: {} on the {}: PM {} deg, GM {}, gain decrease margin {}, stable {}{}",
                if g.passed { "passed" } else { "refused" },
                g.basis,
                serde_json::json!(g.phase_margin_deg),
                margin_value_text(&g.gain_margin_db),
                margin_value_text(&g.gain_decrease_margin_db),
                serde_json::json!(g.stable),
                if g.reasons.is_empty() {
                    String::new()
                } else {
                    format!("; {}", serde_json::to_value(&g.reasons)?)
                }
            );
            if let Some(s) = &g.saturated {
                println!(
                    "  with the output limited to {}: a step of {} overshoots {:.2} %",
                    serde_json::to_value(s.u_limits)?,
                    serde_json::json!(s.step),
                    s.metrics
                        .get("overshoot_pct")
                        .and_then(serde_json::Value::as_f64)
                        .unwrap_or(f64::NAN)
                );
            }
        }
    }
    println!("  files: {}", dir.display());
    Ok(())
}
