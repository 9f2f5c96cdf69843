//! `fractune optimize arm-report`: one self-contained page comparing runs of
//! the multilink paper's move on the live arm (the traces `ctl follow --arm
//! --trace` writes): each run's task-space MSE in x and y (as Table 5 of the
//! paper reports them), its ratio to the first run, and the traces — the
//! gripper's path against the planned line, the x and y errors and each
//! joint's tracking error over time.

use super::ctl::follow::{TaskSpace, TraceRow, parse_trace};
use super::output::print_json;
use crate::inputs::{Limit, read_text};
use crate::report::html::{STYLE, esc, inline_svg};
use crate::report::plot::{self, Curve, MAX_POINTS, thin};
use anyhow::{Context, Result, anyhow, bail};
use clap::Args;
use serde_json::{Value, json};
use std::fmt::Write as _;
use std::path::PathBuf;

/// `fractune optimize arm-report`.
#[derive(Debug, Args)]
pub struct ArmReportArgs {
    /// A run to show: `LABEL=TRACE.csv` (the trace of `ctl follow --arm
    /// --trace`); twice or more to compare, the first the reference of the
    /// ratios.
    #[arg(long = "run", required = true, value_parser = parse_run)]
    pub runs: Vec<(String, PathBuf)>,
    /// The `optimize robot2link --json` output of the same designs: its MSEs
    /// are shown beside the live ones (runs labelled `fopid`, `fopid_two_zone`,
    /// `fopid_three_zone` or `pid`, case-insensitive).
    #[arg(long)]
    pub offline: Option<PathBuf>,
    /// The page to write.
    #[arg(long, short)]
    pub out: PathBuf,
    /// Also print the figures as one JSON object.
    #[arg(long)]
    pub json: bool,
}

fn parse_run(s: &str) -> Result<(String, PathBuf), String> {
    let (label, path) = s
        .split_once('=')
        .ok_or_else(|| format!("expected LABEL=TRACE.csv, got `{s}`"))?;
    let label = label.trim();
    if label.is_empty() || path.trim().is_empty() {
        return Err(format!("expected LABEL=TRACE.csv, got `{s}`"));
    }
    Ok((label.to_string(), PathBuf::from(path.trim())))
}

/// One run on the page.
struct Run {
    label: String,
    rows: Vec<TraceRow>,
    figures: TaskSpace,
    offline: Option<(f64, f64)>,
}

/// The offline MSE `(x, y)` of the design a run's label names.
fn offline_of(offline: &Value, label: &str) -> Option<(f64, f64)> {
    let key = match label.to_ascii_lowercase().as_str() {
        "fopid" | "fopid_two_zone" | "fopid-two-zone" => "fopid_two_zone",
        "fopid_three_zone" | "fopid-three-zone" => "fopid_three_zone",
        "pid" => "pid",
        _ => return None,
    };
    let d = offline.get(key)?;
    Some((d.get("mse_x")?.as_f64()?, d.get("mse_y")?.as_f64()?))
}

/// Runs the command.
pub fn run(a: &ArmReportArgs) -> Result<()> {
    let offline = match &a.offline {
        Some(path) => {
            let text = read_text(path, Limit::Record)?;
            Some(serde_json::from_str::<Value>(&text).with_context(|| {
                format!(
                    "{} is not the JSON of `optimize robot2link --json`",
                    path.display()
                )
            })?)
        }
        None => None,
    };
    let mut runs = Vec::new();
    for (label, path) in &a.runs {
        if runs.iter().any(|r: &Run| &r.label == label) {
            bail!("run `{label}` is named twice");
        }
        let source = path.display().to_string();
        let rows = parse_trace(&read_text(path, Limit::Record)?, &source)?;
        runs.push(Run {
            label: label.clone(),
            figures: TaskSpace::of(&rows),
            offline: offline.as_ref().and_then(|o| offline_of(o, label)),
            rows,
        });
    }
    let page = render(&runs)?;
    std::fs::write(&a.out, page)
        .map_err(|e| anyhow!("cannot write the page {}: {e}", a.out.display()))?;
    let base = &runs[0].figures;
    let figures: Vec<Value> = runs
        .iter()
        .map(|r| {
            json!({"label": r.label, "mse_x": r.figures.mse_x, "mse_y": r.figures.mse_y,
                   "max_error_m": r.figures.max_error_m, "ticks": r.figures.ticks,
                   "ratio_x": r.figures.mse_x / base.mse_x, "ratio_y": r.figures.mse_y / base.mse_y,
                   "offline": r.offline.map(|(x, y)| json!({"mse_x": x, "mse_y": y}))})
        })
        .collect();
    if a.json {
        let mut obj = serde_json::Map::new();
        obj.insert("page".into(), json!(a.out));
        obj.insert("runs".into(), Value::Array(figures.clone()));
        print_json(&obj)?;
    } else {
        for f in &figures {
            println!(
                "{}: MSE x {:.4e} m², y {:.4e} m² (× {:.3} / × {:.3} of {}), max |error| {:.4e} m over {} ticks",
                f["label"].as_str().unwrap_or_default(),
                f["mse_x"].as_f64().unwrap_or(f64::NAN),
                f["mse_y"].as_f64().unwrap_or(f64::NAN),
                f["ratio_x"].as_f64().unwrap_or(f64::NAN),
                f["ratio_y"].as_f64().unwrap_or(f64::NAN),
                runs[0].label,
                f["max_error_m"].as_f64().unwrap_or(f64::NAN),
                f["ticks"]
            );
        }
        println!("page: {}", a.out.display());
    }
    Ok(())
}

/// Draws one plot into a temporary SVG and returns it as page markup.
fn svg(draw: impl FnOnce(&str) -> Result<()>) -> Result<String> {
    let dir = std::env::temp_dir().join(format!(
        "fractune-arm-report-{}-{}",
        std::process::id(),
        clock_tag()
    ));
    std::fs::create_dir_all(&dir).map_err(|e| anyhow!("cannot create {}: {e}", dir.display()))?;
    let path = dir.join("plot.svg");
    let drawn = draw(path.to_str().ok_or_else(|| anyhow!("temporary path"))?)
        .and_then(|()| read_text(&path, Limit::State));
    let _ = std::fs::remove_dir_all(&dir);
    Ok(inline_svg(&drawn?))
}

/// A tag that differs between two plots of one process.
fn clock_tag() -> u64 {
    use std::sync::atomic::{AtomicU64, Ordering};
    static NEXT: AtomicU64 = AtomicU64::new(0);
    NEXT.fetch_add(1, Ordering::Relaxed)
}

fn series(rows: &[TraceRow], f: impl Fn(&TraceRow) -> (f64, f64)) -> Vec<(f64, f64)> {
    thin(&rows.iter().map(f).collect::<Vec<_>>(), MAX_POINTS)
}

fn render(runs: &[Run]) -> Result<String> {
    let names: Vec<String> = runs.iter().map(|r| r.label.clone()).collect();
    let title = format!("The paper's move on the live arm: {}", names.join(" vs "));
    let mut out = format!(
        "<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\">\
         <title>{}</title><style>{STYLE}</style></head><body><main><h1>{}</h1>\
         <p>The multilink paper's task-space move (500, 320) mm → (200, 600) mm in 1 s, tracked by \
         both joints of the live arm; the errors are the gripper's at the measured joint angles \
         against the gripper at the setpoints (eq. 3), over every paired tick.</p>",
        esc(&title),
        esc(&title)
    );
    out.push_str(
        "<h2>Task-space tracking (Table 5's figures)</h2><table><tr><th>run</th>\
         <th>MSE x (m²)</th><th>MSE y (m²)</th><th>max |error| (m)</th><th>ticks</th>",
    );
    let first = &runs[0];
    if runs.len() > 1 {
        let _ = write!(out, "<th>x / {0}</th><th>y / {0}</th>", esc(&first.label));
    }
    let with_offline = runs.iter().any(|r| r.offline.is_some());
    if with_offline {
        out.push_str("<th>offline MSE x</th><th>offline MSE y</th>");
    }
    out.push_str("</tr>");
    for r in runs {
        let f = &r.figures;
        let _ = write!(
            out,
            "<tr><td>{}</td><td id=\"mse-x-{i}\">{:.4e}</td><td id=\"mse-y-{i}\">{:.4e}</td><td>{:.4e}</td><td>{}</td>",
            esc(&r.label),
            f.mse_x,
            f.mse_y,
            f.max_error_m,
            f.ticks,
            i = esc(&r.label)
        );
        if runs.len() > 1 {
            let _ = write!(
                out,
                "<td>{:.3}</td><td>{:.3}</td>",
                f.mse_x / first.figures.mse_x,
                f.mse_y / first.figures.mse_y
            );
        }
        if with_offline {
            match r.offline {
                Some((x, y)) => {
                    let _ = write!(out, "<td>{x:.4e}</td><td>{y:.4e}</td>");
                }
                None => out.push_str("<td>—</td><td>—</td>"),
            }
        }
        out.push_str("</tr>");
    }
    out.push_str("</table>");

    let path_plot = svg(|p| {
        let mut curves = vec![Curve {
            name: "setpoint (planned line)",
            points: series(&first.rows, |r| (r.reference[0], r.reference[1])),
        }];
        for r in runs {
            curves.push(Curve {
                name: &r.label,
                points: series(&r.rows, |w| (w.at[0], w.at[1])),
            });
        }
        plot::lines(p, "Gripper path", "x (m)", "y (m)", &curves)
    })?;
    let _ = write!(out, "<h2>Gripper path</h2>{path_plot}");

    let errors = svg(|p| {
        let per_run = |f: fn(&TraceRow) -> f64| -> Vec<Curve> {
            runs.iter()
                .map(|r| Curve {
                    name: &r.label,
                    points: series(&r.rows, |w| (w.t, f(w))),
                })
                .collect()
        };
        plot::stacked(
            p,
            &[
                (
                    "x error of the gripper",
                    "t (s)",
                    "x − x_ref (m)",
                    per_run(|w| w.at[0] - w.reference[0]),
                ),
                (
                    "y error of the gripper",
                    "t (s)",
                    "y − y_ref (m)",
                    per_run(|w| w.at[1] - w.reference[1]),
                ),
                (
                    "joint 1 tracking error",
                    "t (s)",
                    "β1 − β1_ref (rad)",
                    per_run(|w| w.joints[0][1] - w.joints[0][0]),
                ),
                (
                    "joint 2 tracking error",
                    "t (s)",
                    "β2 − β2_ref (rad)",
                    per_run(|w| w.joints[1][1] - w.joints[1][0]),
                ),
            ],
        )
    })?;
    let _ = write!(out, "<h2>Traces</h2>{errors}");
    out.push_str("</main></body></html>\n");
    Ok(out)
}

/// The page for `runs` read from `(label, path)` pairs (for tests).
#[cfg(test)]
fn page_of(runs: &[(&str, &std::path::Path)]) -> Result<String> {
    let runs: Vec<Run> = runs
        .iter()
        .map(|(label, path)| {
            let rows = parse_trace(
                &read_text(path, Limit::Record)?,
                &path.display().to_string(),
            )?;
            Ok(Run {
                label: label.to_string(),
                figures: TaskSpace::of(&rows),
                offline: None,
                rows,
            })
        })
        .collect::<Result<_>>()?;
    render(&runs)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::ctl::follow::TRACE_HEADER;

    fn trace(offset: f64) -> String {
        let mut s = format!("{TRACE_HEADER}\n");
        for k in 0..200 {
            let t = k as f64 * 0.001;
            let _ = writeln!(
                s,
                "{t},{x},{y},{},{},1.2,{},0.5,0.5",
                0.5 + offset,
                0.32 - offset,
                1.2 + offset,
                x = 0.5,
                y = 0.32
            );
        }
        s
    }

    #[test]
    fn the_page_shows_each_runs_figures_and_its_ratio_to_the_first() {
        let dir =
            std::env::temp_dir().join(format!("fractune-arm-report-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let (a, b) = (dir.join("a.csv"), dir.join("b.csv"));
        // A constant offset e in both axes: MSE e², and × 4 for 2e.
        std::fs::write(&a, trace(0.001)).expect("a");
        std::fs::write(&b, trace(0.002)).expect("b");
        let page = page_of(&[("PID", &a), ("FOPID", &b)]).expect("page");
        assert!(
            page.contains("<td id=\"mse-x-PID\">1.0000e-6</td>"),
            "{page}"
        );
        assert!(page.contains("<td id=\"mse-y-FOPID\">4.0000e-6</td>"));
        assert!(page.contains("<td>4.000</td><td>4.000</td>"));
        assert_eq!(page.matches("<svg").count(), 2);
        assert!(!page.contains("<script"));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_bad_trace_is_named_by_file_and_line() {
        for (text, want) in [
            ("t,a\n", "m.csv:1: header `t,a` is not a trace's"),
            (
                &format!("{TRACE_HEADER}\n0,1,2,3\n") as &str,
                "m.csv:2: 4 columns; a trace has 9",
            ),
            (
                &format!("{TRACE_HEADER}\n0,1,2,3,4,5,6,7,x\n"),
                "m.csv:2: column 9 `x` is not a finite number",
            ),
            (
                &format!("{TRACE_HEADER}\n1,1,2,3,4,5,6,7,8\n0.5,1,2,3,4,5,6,7,8\n"),
                "m.csv:3: t 0.5 goes back in time",
            ),
            (&format!("{TRACE_HEADER}\n"), "m.csv: no rows"),
        ] {
            let e = parse_trace(text, "m.csv").expect_err(text).to_string();
            assert!(e.starts_with(want), "{text:?}: {e}");
        }
    }
}
