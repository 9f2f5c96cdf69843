//! `ctl report`: the latest stage's summary, its JSON, or its page.

use super::{ReportArgs, request};
use crate::ipc::control::{self, Kind};
use anyhow::{Context, Result};

/// A margin in a JSON report (number, `"infinite"` or `null`) for people.
fn margin_of(v: &serde_json::Value) -> String {
    match v {
        serde_json::Value::Number(n) => format!("{:.2} dB", n.as_f64().unwrap_or(f64::NAN)),
        serde_json::Value::String(s) => s.clone(),
        _ => "unknown".into(),
    }
}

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
    let staged = dir.join("report.json");
    let path = if staged.exists() {
        staged
    } else {
        dir.join("failed.json")
    };
    let text = crate::inputs::read_text(&path, crate::inputs::Limit::State)
        .with_context(|| format!("cannot read the report {}", path.display()))?;
    let v: serde_json::Value = serde_json::from_str(&text)
        .with_context(|| format!("{} is not valid JSON", path.display()))?;
    if a.json {
        println!("{v}");
        return Ok(());
    }
    println!(
        "retune #{} of {}: {}",
        v["id"],
        a.axis,
        v["status"].as_str().unwrap_or("?")
    );
    if let Some(e) = v["error"].as_str() {
        println!("  error: {e}");
    }
    if v["controller"].is_object() {
        println!("  controller: {}", v["controller"]);
        let p = &v["predicted"];
        println!(
            "  predicted: PM {} deg at {} rad/s, GM {}, gain decrease margin {}",
            p["phase_margin_deg"],
            p["gain_crossover"],
            margin_of(&p["gain_margin_db"]),
            margin_of(&p["gain_decrease_margin_db"])
        );
        let g = &v["gate"];
        println!(
            "  gate: {} on the {}: PM {} deg, GM {}, gain decrease margin {}, stable {}{}",
            if g["passed"].as_bool() == Some(true) {
                "passed"
            } else {
                "refused"
            },
            g["basis"].as_str().unwrap_or("?"),
            g["phase_margin_deg"],
            margin_of(&g["gain_margin_db"]),
            margin_of(&g["gain_decrease_margin_db"]),
            g["stable"],
            match g["reasons"].as_array() {
                Some(r) if !r.is_empty() => format!("; {}", g["reasons"]),
                _ => String::new(),
            }
        );
        if let Some(s) = g["saturated"].as_object() {
            println!(
                "  with the output limited to {}: a step of {} overshoots {:.2} %",
                s["u_limits"],
                s["step"],
                s["metrics"]["overshoot_pct"].as_f64().unwrap_or(f64::NAN)
            );
        }
    }
    println!("  files: {}", dir.display());
    Ok(())
}
