//! `report.html`: a stage as one page people open in a browser. It is a view
//! of the stage directory (`report.json` or `failed.json`, the SVG plots,
//! `validation.json`), rewritten whenever the stage changes (staged, then
//! validated or rolled back), self-contained: the SVGs inline, the style in
//! the page, no script, nothing fetched.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::stage::{MarginsRecord, StageFile, ValidationRecord, or_null};
use anyhow::{Context, Result, anyhow};
use serde_json::Value;

/// The page's file name in a stage directory.
pub const FILE: &str = "report.html";

/// Writes `dir/report.html` from what the stage directory holds; returns its path.
pub fn write(dir: &Path) -> Result<PathBuf> {
    let report = read_stage(dir)?;
    let validation =
        crate::inputs::read_text(&dir.join("validation.json"), crate::inputs::Limit::State)
            .ok()
            .and_then(|text| serde_json::from_str::<ValidationRecord>(&text).ok());
    let svg = |name: &str| {
        crate::inputs::read_text(&dir.join(name), crate::inputs::Limit::State)
            .ok()
            .map(|s| inline_svg(&s))
    };
    let page = render(&report, validation.as_ref(), &svg);
    let path = dir.join(FILE);
    let tmp = dir.join(".report.html.tmp");
    std::fs::write(&tmp, page).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, &path).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(path)
}

/// What a stage directory holds: `report.json` if it has one, else
/// `failed.json`; a file that does not parse is an error naming it.
pub fn read_stage(dir: &Path) -> Result<StageFile> {
    for (name, failed) in [("report.json", false), ("failed.json", true)] {
        let path = dir.join(name);
        if !path.exists() {
            continue;
        }
        let text = crate::inputs::read_text(&path, crate::inputs::Limit::State)
            .with_context(|| format!("cannot read the report {}", path.display()))?;
        return StageFile::parse(&text, failed)
            .with_context(|| format!("{} is not a stage report", path.display()));
    }
    Err(anyhow!("{}: no report.json or failed.json", dir.display()))
}

/// An SVG file as an element to put in a page (its XML prolog dropped).
pub(crate) fn inline_svg(text: &str) -> String {
    let start = text.find("<svg").unwrap_or(0);
    text[start..].to_string()
}

/// Text for HTML (`&`, `<`, `>`, `"` escaped).
pub(crate) fn esc(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            c => out.push(c),
        }
    }
    out
}

/// A JSON value for people: numbers to 6 significant digits, strings bare,
/// small arrays inline, `—` for null.
fn shown(v: &Value) -> String {
    match v {
        Value::Null => "—".into(),
        Value::Bool(b) => b.to_string(),
        Value::Number(n) => n
            .as_f64()
            .map_or_else(|| n.to_string(), crate::present::significant),
        Value::String(s) => s.clone(),
        Value::Array(a) if a.len() <= 4 && a.iter().all(|x| !x.is_object() && !x.is_array()) => {
            format!("[{}]", a.iter().map(shown).collect::<Vec<_>>().join(", "))
        }
        Value::Array(a) => format!("{} entries", a.len()),
        Value::Object(o) => o
            .iter()
            .map(|(k, v)| format!("{k}: {}", shown(v)))
            .collect::<Vec<_>>()
            .join(", "),
    }
}

/// A two-column table of an object's keys (nested objects one level deep).
fn table(out: &mut String, v: &Value, skip: &[&str]) {
    let Some(o) = v.as_object() else {
        return;
    };
    out.push_str("<table class=\"kv\">");
    for (k, x) in o {
        if skip.contains(&k.as_str()) {
            continue;
        }
        let _ = write!(
            out,
            "<tr><th>{}</th><td>{}</td></tr>",
            esc(&k.replace('_', " ")),
            esc(&shown(x))
        );
    }
    out.push_str("</table>");
}

fn figure(out: &mut String, svg: Option<String>, caption: &str) {
    if let Some(svg) = svg {
        let _ = write!(
            out,
            "<figure>{svg}<figcaption>{}</figcaption></figure>",
            esc(caption)
        );
    }
}

/// The verdict's words and the badge's class.
fn status_of(report: &StageFile, validation: Option<&ValidationRecord>) -> (String, &'static str) {
    use super::stage::StageStatus;
    if let Some(v) = validation {
        return match v.outcome.as_str() {
            "validated" => ("applied and validated".into(), "good"),
            o => (format!("applied, then {o}: {}", v.reason), "bad"),
        };
    }
    match report {
        StageFile::Failed(_) => ("failed".into(), "bad"),
        StageFile::Staged(r) => match (r.status, &r.gate) {
            (Some(StageStatus::Staged), Some(g)) if g.passed => {
                ("staged; the gate passed it".into(), "good")
            }
            (Some(StageStatus::Staged), _) => ("staged; the gate refuses it".into(), "bad"),
            (Some(StageStatus::Failed), _) => ("failed".into(), "bad"),
            (None, _) => ("designed (offline)".into(), "warn"),
        },
    }
}

pub(crate) const STYLE: &str = "body{font:15px/1.45 system-ui,sans-serif;margin:0;background:#f6f7f9;color:#1d2330}\
main{max-width:1040px;margin:0 auto;padding:24px}\
h1{font-size:24px;margin:0 0 4px}h2{font-size:18px;margin:28px 0 8px;border-bottom:1px solid #d5d9e0;padding-bottom:4px}\
.badge{display:inline-block;padding:2px 10px;border-radius:12px;font-weight:600;font-size:13px}\
.good{background:#d8f3dc;color:#1b5e20}.bad{background:#ffe0e0;color:#8b1a1a}.warn{background:#fff3cd;color:#7a5a00}\
table{border-collapse:collapse;background:#fff;margin:6px 0}th,td{border:1px solid #d5d9e0;padding:4px 10px;text-align:left;vertical-align:top}\
th{background:#eef1f5;font-weight:600}table.kv th{width:220px}\
figure{margin:10px 0;background:#fff;border:1px solid #d5d9e0;padding:8px}figure svg{width:100%;height:auto}\
figcaption{color:#555;font-size:13px}code{background:#eef1f5;padding:1px 4px;border-radius:3px}\
ul{margin:4px 0}.pass{color:#1b5e20;font-weight:600}.fail{color:#8b1a1a;font-weight:600}";

/// The page. `svg` gives a stage file's SVG element when the file exists.
fn render(
    stage: &StageFile,
    validation: Option<&ValidationRecord>,
    svg: &dyn Fn(&str) -> Option<String>,
) -> String {
    let mut out = String::with_capacity(256 * 1024);
    let method = stage.method().unwrap_or_else(|| "?".into());
    let title = match stage.id() {
        Some(id) => format!("fractune retune #{id} ({method})"),
        None => format!("fractune autotune ({method})"),
    };
    let (status, class) = status_of(stage, validation);
    let _ = write!(
        out,
        "<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\">\
         <meta name=\"viewport\" content=\"width=device-width,initial-scale=1\">\
         <title>{}</title><style>{STYLE}</style></head><body><main>\
         <h1>{}</h1><p><span class=\"badge {class}\" id=\"status\">{}</span></p>",
        esc(&title),
        esc(&title),
        esc(&status)
    );
    if let StageFile::Failed(f) = stage {
        let _ = write!(out, "<p class=\"fail\">{}</p>", esc(&f.error));
    }

    out.push_str("<h2>Specification</h2>");
    let request = stage.request();
    let spec = match stage {
        StageFile::Staged(r) if !request.is_object() => r.plan.as_ref().unwrap_or(request),
        _ => request,
    };
    table(&mut out, spec, &["envelope"]);
    if request["envelope"].is_object() {
        out.push_str("<p>Experiment envelope:</p>");
        table(&mut out, &request["envelope"], &[]);
    }

    out.push_str("<h2>Experiment</h2>");
    let report = match stage {
        StageFile::Staged(r) => Some(&**r),
        StageFile::Failed(_) => None,
    };
    let exp = report.and_then(|r| r.experiment.as_ref());
    if let Some(exp) = exp {
        let _ = write!(
            out,
            "<p>{} experiment: {} s, {} samples.</p>",
            esc(&shown(or_null(&exp.kind))),
            esc(&shown(or_null(&exp.duration_s))),
            esc(&shown(or_null(&exp.samples)))
        );
    }
    figure(
        &mut out,
        svg("experiment.svg"),
        "the experiment's output y and input u as the drive saw them (experiment.csv)",
    );
    if let Some(estimates) = exp
        .and_then(|e| e.estimates.as_ref())
        .filter(|e| e.is_object())
    {
        out.push_str("<h2>Estimate</h2>");
        table(&mut out, estimates, &["tests", "quality"]);
        if let Some(q) = estimates["quality"].as_object() {
            out.push_str("<p>Data quality:</p>");
            table(&mut out, &Value::Object(q.clone()), &[]);
        }
    }

    if let Some((r, controller)) = report.and_then(|r| r.controller.as_ref().map(|c| (r, c))) {
        out.push_str("<h2>Design</h2>");
        let _ = write!(
            out,
            "<p><code id=\"controller\">{}</code></p>",
            esc(&crate::present::describe(controller))
        );
        if r.relaxed.is_empty() {
            out.push_str("<p>The method as published (nothing relaxed).</p>");
        } else {
            out.push_str("<p>Relaxed to exist:</p><ul>");
            for x in &r.relaxed {
                let _ = write!(out, "<li><b>{}</b>: {}</li>", esc(&x.what), esc(&x.detail));
            }
            out.push_str("</ul>");
        }
        if !r.warnings.is_empty() {
            out.push_str("<p>Warnings:</p><ul>");
            for x in &r.warnings {
                let _ = write!(out, "<li>{}</li>", esc(x));
            }
            out.push_str("</ul>");
        }
        if let Some(d) = r.discrete.as_ref().filter(|d| d.is_object()) {
            out.push_str("<p>Discrete controller at the loop rate:</p>");
            table(&mut out, d, &["sos", "recurrence", "fir"]);
        }

        out.push_str("<h2>Loop</h2><table><tr><th></th><th>phase margin</th><th>gain crossover</th><th>gain margin</th><th>gain decrease margin</th><th>stable</th></tr>");
        let on = r
            .checked_on
            .clone()
            .flatten()
            .unwrap_or_else(|| "true plant".into());
        let rows: [(String, Option<&MarginsRecord>); 2] = [
            (
                "predicted (from the experiment)".into(),
                r.predicted.as_ref(),
            ),
            (format!("on the {on}"), r.verified.as_ref()),
        ];
        for (name, m) in rows {
            let Some(m) = m else { continue };
            let _ = write!(
                out,
                "<tr><th>{}</th><td>{}°</td><td>{} rad/s</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                esc(&name),
                esc(&shown(or_null(&m.phase_margin_deg))),
                esc(&shown(or_null(&m.gain_crossover))),
                esc(&crate::present::margin_value_text(or_null(
                    &m.gain_margin_db
                ))),
                esc(&crate::present::margin_value_text(or_null(
                    &m.gain_decrease_margin_db
                ))),
                esc(&shown(or_null(&m.stable)))
            );
        }
        out.push_str("</table>");
        figure(
            &mut out,
            svg("bode.svg"),
            "Bode of the loop L = C·G: 0 dB, −180° and ωc marked; PM and GM in the title",
        );
        figure(
            &mut out,
            svg("nyquist.svg"),
            "Nyquist of L with the critical point −1, the unit circle and the PM's forbidden region (fo-kc eq. 2)",
        );
        out.push_str("<h2>Step</h2>");
        figure(
            &mut out,
            svg("step.svg"),
            "predicted closed-loop unit step: the discrete controller on the plant it was checked on",
        );
        if let Some(v) = validation {
            let _ = write!(
                out,
                "<p id=\"validation\">Validation window ({} s): {}.</p>",
                esc(&crate::present::significant(v.window_s)),
                esc(&v.summary)
            );
            figure(
                &mut out,
                svg("validation.svg"),
                "measured during the validation window, over the prediction",
            );
        }
    }

    if let Some(g) = report.and_then(|r| r.gate.as_ref()) {
        let _ = write!(
            out,
            "<h2>Gate</h2><p><span class=\"badge {}\" id=\"gate\">{}</span> margins from the {}</p>",
            if g.passed { "good" } else { "bad" },
            if g.passed { "passed" } else { "refused" },
            esc(&g.basis)
        );
        out.push_str("<table id=\"checks\"><tr><th>check</th><th>found</th><th>required</th><th>verdict</th></tr>");
        for c in &g.checks {
            let verdict = if c.passed { "pass" } else { "fail" };
            let _ = write!(
                out,
                "<tr><td>{}</td><td>{}</td><td>{}</td><td class=\"{verdict}\">{verdict}</td></tr>",
                esc(&c.name),
                esc(&c.value),
                esc(&c.limit),
            );
        }
        out.push_str("</table>");
        if !g.reasons.is_empty() {
            out.push_str("<ul>");
            for x in &g.reasons {
                let _ = write!(out, "<li>{}</li>", esc(x));
            }
            out.push_str("</ul>");
        }
    }
    out.push_str("<p style=\"color:#777;font-size:12px\">Written by fractune from the stage directory (report.json, experiment.csv and the SVG files beside this page).</p></main></body></html>\n");
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    /// A stage file from its JSON (`failed.json` when its status says so).
    fn stage(v: &Value) -> StageFile {
        StageFile::parse(&v.to_string(), v["status"] == "failed").expect("a stage file")
    }

    fn validation(v: &Value) -> ValidationRecord {
        serde_json::from_value(v.clone()).expect("validation.json")
    }

    #[test]
    fn a_staged_report_shows_each_gate_check_and_escapes_text() {
        let report = json!({
            "id": 3, "status": "staged", "method": "relay",
            "request": {"method": "relay", "wc_rad_s": 2.3, "pm_deg": 60.0},
            "controller": {"kind": "fo-pi", "kp": 1.0, "ki": 2.0, "lambda": 0.9},
            "predicted": {"phase_margin_deg": 61.0, "gain_crossover": 2.3, "gain_margin_db": null},
            "verified": {"phase_margin_deg": 59.5, "gain_crossover": 2.2, "gain_margin_db": "infinite", "stable": true},
            "relaxed": [], "warnings": ["a <warning>"],
            "gate": {"passed": false, "basis": "simulated plant", "reasons": ["gain margin unknown"],
                     "checks": [{"name": "phase margin", "value": "61.0°", "limit": "≥ 45°", "passed": true},
                                {"name": "gain margin", "value": "unknown", "limit": "≥ 6 dB", "passed": false}]}
        });
        let page = render(&stage(&report), None, &|name| {
            (name == "bode.svg").then(|| "<svg id=\"b\"></svg>".into())
        });
        assert!(page.starts_with("<!DOCTYPE html>"));
        assert!(page.contains("staged; the gate refuses it"));
        assert!(
            page.contains("<td class=\"pass\">pass</td>")
                && page.contains("<td class=\"fail\">fail</td>")
        );
        assert!(page.contains("a &lt;warning&gt;"));
        assert!(page.contains("<svg id=\"b\"></svg>"));
        assert!(page.contains("infinite"));
        assert!(
            !page.contains("http://") && !page.contains("https://"),
            "nothing fetched"
        );
    }

    #[test]
    fn a_failed_stage_shows_its_error_and_its_trace() {
        let report = json!({"id": 7, "status": "failed", "error": "experiment aborted at t = 3.1 s: deviation 2.5 > 2",
                            "request": {"method": "relay", "wc_rad_s": 2.3, "envelope": {"u_min": -1.0, "u_max": 1.0}}});
        let page = render(&stage(&report), None, &|name| {
            (name == "experiment.svg").then(|| "<svg id=\"e\"></svg>".into())
        });
        assert!(page.contains("<span class=\"badge bad\" id=\"status\">failed</span>"));
        assert!(page.contains("deviation 2.5 &gt; 2"));
        assert!(page.contains("<svg id=\"e\"></svg>"));
        assert!(page.contains("u min"), "the envelope table");
        assert!(
            !page.contains("<h2>Gate</h2>"),
            "no gate for a failed stage"
        );
    }

    #[test]
    fn a_validated_stage_says_so_and_shows_the_measured_plot() {
        let report = json!({"id": 4, "status": "staged", "method": "step", "controller": {"kind": "pid", "kp": 1.0, "ki": 0.5, "kd": 0.0},
                            "gate": {"passed": true, "basis": "identified model", "checks": [], "reasons": []}});
        let v = json!({"outcome": "validated", "window_s": 10.0, "summary": "max |error| 0.02"});
        let page = render(&stage(&report), Some(&validation(&v)), &|name| {
            (name == "validation.svg").then(|| "<svg id=\"v\"></svg>".into())
        });
        assert!(page.contains("applied and validated"));
        assert!(page.contains("<svg id=\"v\"></svg>"));
        assert!(page.contains("max |error| 0.02"));
    }
}
