//! `report.html`: a stage as one page people open in a browser. It is a view
//! of the stage directory (`report.json` or `failed.json`, the SVG plots,
//! `validation.json`), rewritten whenever the stage changes (staged, then
//! validated or rolled back), self-contained: the SVGs inline, the style in
//! the page, no script, nothing fetched.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde_json::Value;

/// The page's file name in a stage directory.
pub const FILE: &str = "report.html";

/// Writes `dir/report.html` from what the stage directory holds; returns its path.
pub fn write(dir: &Path) -> Result<PathBuf> {
    let read_json = |name: &str| -> Option<Value> {
        let text = crate::inputs::read_text(&dir.join(name), crate::inputs::Limit::State).ok()?;
        serde_json::from_str(&text).ok()
    };
    let report = read_json("report.json")
        .or_else(|| read_json("failed.json"))
        .with_context(|| format!("{}: no report.json or failed.json", dir.display()))?;
    let validation = read_json("validation.json");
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

/// An SVG file as an element to put in a page (its XML prolog dropped).
fn inline_svg(text: &str) -> String {
    let start = text.find("<svg").unwrap_or(0);
    text[start..].to_string()
}

/// Text for HTML (`&`, `<`, `>`, `"` escaped).
fn esc(s: &str) -> String {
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
fn status_of(report: &Value, validation: Option<&Value>) -> (String, &'static str) {
    if let Some(v) = validation {
        return match v["outcome"].as_str() {
            Some("validated") => ("applied and validated".into(), "good"),
            Some(o) => (
                format!("applied, then {o}: {}", v["reason"].as_str().unwrap_or("")),
                "bad",
            ),
            None => ("applied".into(), "warn"),
        };
    }
    match report["status"].as_str() {
        Some("failed") => ("failed".into(), "bad"),
        Some("staged") if report["gate"]["passed"] == true => {
            ("staged; the gate passed it".into(), "good")
        }
        Some("staged") => ("staged; the gate refuses it".into(), "bad"),
        Some(s) => (s.to_string(), "warn"),
        None => ("designed (offline)".into(), "warn"),
    }
}

const STYLE: &str = "body{font:15px/1.45 system-ui,sans-serif;margin:0;background:#f6f7f9;color:#1d2330}\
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
    report: &Value,
    validation: Option<&Value>,
    svg: &dyn Fn(&str) -> Option<String>,
) -> String {
    let mut out = String::with_capacity(256 * 1024);
    let id = report["id"].as_u64();
    let method = report["method"]
        .as_str()
        .or_else(|| report["request"]["method"].as_str())
        .unwrap_or("?");
    let title = match id {
        Some(id) => format!("fractune retune #{id} ({method})"),
        None => format!("fractune autotune ({method})"),
    };
    let (status, class) = status_of(report, validation);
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
    if let Some(e) = report["error"].as_str() {
        let _ = write!(out, "<p class=\"fail\">{}</p>", esc(e));
    }

    out.push_str("<h2>Specification</h2>");
    let spec = if report["request"].is_object() {
        &report["request"]
    } else {
        &report["plan"]
    };
    table(&mut out, spec, &["envelope"]);
    if report["request"]["envelope"].is_object() {
        out.push_str("<p>Experiment envelope:</p>");
        table(&mut out, &report["request"]["envelope"], &[]);
    }

    out.push_str("<h2>Experiment</h2>");
    let exp = &report["experiment"];
    if exp.is_object() {
        let _ = write!(
            out,
            "<p>{} experiment: {} s, {} samples.</p>",
            esc(&shown(&exp["kind"])),
            esc(&shown(&exp["duration_s"])),
            esc(&shown(&exp["samples"]))
        );
    }
    figure(
        &mut out,
        svg("experiment.svg"),
        "the experiment's output y and input u as the drive saw them (experiment.csv)",
    );
    if exp["estimates"].is_object() {
        out.push_str("<h2>Estimate</h2>");
        table(&mut out, &exp["estimates"], &["tests", "quality"]);
        if let Some(q) = exp["estimates"]["quality"].as_object() {
            out.push_str("<p>Data quality:</p>");
            table(&mut out, &Value::Object(q.clone()), &[]);
        }
    }

    if report["controller"].is_object() {
        out.push_str("<h2>Design</h2>");
        let described =
            serde_json::from_value::<fractune_tuning::Controller>(report["controller"].clone())
                .map_or_else(
                    |_| shown(&report["controller"]),
                    |c| crate::present::describe(&c),
                );
        let _ = write!(
            out,
            "<p><code id=\"controller\">{}</code></p>",
            esc(&described)
        );
        match report["relaxed"].as_array() {
            Some(r) if !r.is_empty() => {
                out.push_str("<p>Relaxed to exist:</p><ul>");
                for x in r {
                    let _ = write!(
                        out,
                        "<li><b>{}</b>: {}</li>",
                        esc(&shown(&x["what"])),
                        esc(&shown(&x["detail"]))
                    );
                }
                out.push_str("</ul>");
            }
            _ => out.push_str("<p>The method as published (nothing relaxed).</p>"),
        }
        if let Some(w) = report["warnings"].as_array().filter(|w| !w.is_empty()) {
            out.push_str("<p>Warnings:</p><ul>");
            for x in w {
                let _ = write!(out, "<li>{}</li>", esc(&shown(x)));
            }
            out.push_str("</ul>");
        }
        if report["discrete"].is_object() {
            out.push_str("<p>Discrete controller at the loop rate:</p>");
            table(&mut out, &report["discrete"], &["sos", "recurrence", "fir"]);
        }

        out.push_str("<h2>Loop</h2><table><tr><th></th><th>phase margin</th><th>gain crossover</th><th>gain margin</th><th>gain decrease margin</th><th>stable</th></tr>");
        let on = report["checked_on"].as_str().unwrap_or("true plant");
        for (name, m) in [
            (
                "predicted (from the experiment)".to_string(),
                &report["predicted"],
            ),
            (format!("on the {on}"), &report["verified"]),
        ] {
            if !m.is_object() {
                continue;
            }
            let _ = write!(
                out,
                "<tr><th>{}</th><td>{}°</td><td>{} rad/s</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                esc(&name),
                esc(&shown(&m["phase_margin_deg"])),
                esc(&shown(&m["gain_crossover"])),
                esc(&db(&m["gain_margin_db"])),
                esc(&db(&m["gain_decrease_margin_db"])),
                esc(&shown(&m["stable"]))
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
                esc(&shown(&v["window_s"])),
                esc(v["summary"].as_str().unwrap_or(""))
            );
            figure(
                &mut out,
                svg("validation.svg"),
                "measured during the validation window, over the prediction",
            );
        }
    }

    if report["gate"].is_object() {
        let g = &report["gate"];
        let passed = g["passed"] == true;
        let _ = write!(
            out,
            "<h2>Gate</h2><p><span class=\"badge {}\" id=\"gate\">{}</span> margins from the {}</p>",
            if passed { "good" } else { "bad" },
            if passed { "passed" } else { "refused" },
            esc(g["basis"].as_str().unwrap_or("?"))
        );
        out.push_str("<table id=\"checks\"><tr><th>check</th><th>found</th><th>required</th><th>verdict</th></tr>");
        for c in g["checks"].as_array().into_iter().flatten() {
            let ok = c["passed"] == true;
            let _ = write!(
                out,
                "<tr><td>{}</td><td>{}</td><td>{}</td><td class=\"{}\">{}</td></tr>",
                esc(&shown(&c["name"])),
                esc(&shown(&c["value"])),
                esc(&shown(&c["limit"])),
                if ok { "pass" } else { "fail" },
                if ok { "pass" } else { "fail" }
            );
        }
        out.push_str("</table>");
        if let Some(r) = g["reasons"].as_array().filter(|r| !r.is_empty()) {
            out.push_str("<ul>");
            for x in r {
                let _ = write!(out, "<li>{}</li>", esc(&shown(x)));
            }
            out.push_str("</ul>");
        }
    }
    out.push_str("<p style=\"color:#777;font-size:12px\">Written by fractune from the stage directory (report.json, experiment.csv and the SVG files beside this page).</p></main></body></html>\n");
    out
}

/// A margin in dB from a report: the number, `infinite`, or `unknown`.
fn db(v: &Value) -> String {
    match v {
        Value::Number(n) => format!(
            "{} dB",
            crate::present::significant(n.as_f64().unwrap_or(f64::NAN))
        ),
        Value::String(s) => s.clone(),
        _ => "unknown".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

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
        let page = render(&report, None, &|name| {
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
        let page = render(&report, None, &|name| {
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
        let page = render(&report, Some(&v), &|name| {
            (name == "validation.svg").then(|| "<svg id=\"v\"></svg>".into())
        });
        assert!(page.contains("applied and validated"));
        assert!(page.contains("<svg id=\"v\"></svg>"));
        assert!(page.contains("max |error| 0.02"));
    }
}
