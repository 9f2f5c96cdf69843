//! `fractune identify`: a step record in, an FOPDT/SOPDT plant file out.

use super::output::{name_of, print_json};
use super::parse_finite;
use crate::cli::csv::parse_step_csv;
use anyhow::{Context, Result, anyhow};
use clap::Args;
use fractune_tuning::TuningError;
use fractune_tuning::identify::{IdentifyOptions, StepModel, identify};
use serde_json::Value;

/// `fractune identify`.
#[derive(Debug, Args)]
pub struct IdentifyArgs {
    /// Step record CSV: header `t,u,y` (any order, extra columns ignored) or `v,u` with --ts.
    pub csv: String,
    /// Sampling period (s) for the `v,u` form.
    #[arg(long, value_parser = parse_finite)]
    pub ts: Option<f64>,
    /// Upper bound of the dead-time search (s); default: detected from the data.
    #[arg(long, value_parser = parse_finite)]
    pub dead_time_max: Option<f64>,
    /// The paper's area methods only (no least-squares polish).
    #[arg(long)]
    pub no_least_squares: bool,
    /// Write the model as a plant file (the keys of `configs/plants/*.toml`).
    #[arg(long)]
    pub save: Option<String>,
    /// Write an SVG plot of data against model.
    #[arg(long)]
    pub plot: Option<String>,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Runs `fractune identify`.
pub fn run(a: IdentifyArgs) -> Result<()> {
    let csv = std::path::Path::new(&a.csv);
    let outputs: Vec<(&str, &std::path::Path)> = [("--save", &a.save), ("--plot", &a.plot)]
        .into_iter()
        .filter_map(|(flag, p)| Some((flag, std::path::Path::new(p.as_deref()?))))
        .collect();
    crate::inputs::guard_outputs(&[("the record", csv)], &outputs)?;
    if let Some(ts) = a.ts {
        super::check_period("--ts", ts)?;
    }
    let text = crate::inputs::read_text(csv, crate::inputs::Limit::Record)?;
    let data = parse_step_csv(&text, &a.csv, a.ts)?;
    let options = IdentifyOptions {
        dead_time_max: a.dead_time_max,
        least_squares: !a.no_least_squares,
    };
    let id = identify(&data.t, &data.u, &data.y, &options).map_err(|e| match e {
        TuningError::BadData { index, reason } => {
            anyhow!("{}:{}: {reason}", a.csv, data.line_of(index))
        }
        other => anyhow!("{}: {other}", a.csv),
    })?;
    let plant = id.plant_spec();
    // What is written or printed must be a plant every tool reads back.
    if let Err(e) = fractune_tuning::Plant::new(plant.clone()) {
        anyhow::bail!(
            "{}: the identified model is not a usable plant ({e}): the record's time scale or amplitude is outside what the fit resolves; rescale t or y",
            a.csv
        );
    }
    if let Some(path) = &a.save {
        let body = toml::to_string(&plant)?;
        let header = format!(
            "# Identified by `fractune identify {}` ({} method, MSE {:.4e}, R² {:.5}).\n",
            a.csv,
            serde_json::to_value(id.method)?.as_str().unwrap_or("?"),
            id.mse,
            id.r2
        );
        std::fs::write(path, header + &body).with_context(|| format!("cannot write {path}"))?;
    }
    if let Some(path) = &a.plot {
        identification_plot(path, &data, &id)?;
    }
    if a.json {
        let mut obj = match serde_json::to_value(&id)? {
            Value::Object(m) => m,
            _ => unreachable!("a struct serialises to an object"),
        };
        obj.insert("plant".into(), serde_json::to_value(&plant)?);
        return print_json(&obj);
    }
    println!("{}", describe(&id.model));
    println!(
        "  method {}, order {}, MSE {:.4e}, R² {:.5}",
        name_of(&id.method),
        name_of(&id.quality.order),
        id.mse,
        id.r2
    );
    println!(
        "  step at t = {} s, Δu = {}, baseline u0 = {}, y0 = {:.6}",
        id.step.time, id.step.amplitude, id.step.u0, id.step.y0
    );
    println!(
        "  detected: K = {:.6}, Tp = {:.4} s, Tm = {:.4} s, τd,max = {:.4} s, noise σ = {:.3e} ({:.2} % of the step)",
        id.features.gain,
        id.features.tp,
        id.features.tm,
        id.features.dead_time_max,
        id.quality.noise_sigma,
        100.0 * id.quality.noise_relative
    );
    for w in &id.quality.warnings {
        println!("  warning: {w}");
    }
    if let Some(path) = &a.save {
        println!("  saved plant file {path}");
    }
    Ok(())
}

fn describe(m: &StepModel) -> String {
    match *m {
        StepModel::Fopdt { k, tau, delay } => {
            format!("G(s) = {k:.6} e^(-{delay:.5} s) / ({tau:.6} s + 1)")
        }
        StepModel::Sopdt { .. } => match (m, m.time_constants()) {
            (StepModel::Sopdt { k, delay, .. }, Some((t1, t2))) => {
                format!("G(s) = {k:.6} e^(-{delay:.5} s) / (({t1:.6} s + 1)({t2:.6} s + 1))")
            }
            (StepModel::Sopdt { k, wn, zeta, delay }, None) => format!(
                "G(s) = {k:.6}·{wn:.6}² e^(-{delay:.5} s) / (s² + 2·{zeta:.6}·{wn:.6} s + {wn:.6}²)"
            ),
            _ => unreachable!("matched on Sopdt"),
        },
    }
}

/// Measured output against the identified model's response, in output
/// units, and below it the residual (measured − model) with its ± 2σ band.
fn identification_plot(
    path: &str,
    data: &crate::cli::csv::StepCsv,
    id: &fractune_tuning::identify::Identification,
) -> Result<()> {
    let s = &id.step;
    let measured: Vec<(f64, f64)> = data.t.iter().copied().zip(data.y.iter().copied()).collect();
    let model: Vec<(f64, f64)> = data
        .t
        .iter()
        .map(|&t| {
            let m = if t >= s.time {
                id.model.response(t - s.time)
            } else {
                0.0
            };
            (t, s.y0 + s.amplitude * m)
        })
        .collect();
    let residual: Vec<(f64, f64)> = measured
        .iter()
        .zip(&model)
        .map(|(m, f)| (m.0, m.1 - f.1))
        .collect();
    let n = residual.len().max(1) as f64;
    let sigma = (residual.iter().map(|r| r.1 * r.1).sum::<f64>() / n).sqrt();
    let (t0, t1) = (
        data.t.first().copied().unwrap_or(0.0),
        data.t.last().copied().unwrap_or(1.0),
    );
    let order = crate::cli::output::name_of(&id.quality.order);
    crate::report::plot::stacked(
        path,
        &[
            (
                &format!("step identification: {order}, R² = {:.4}", id.r2),
                "t (s)",
                "y",
                vec![
                    crate::report::plot::Curve {
                        name: "measured",
                        points: measured,
                    },
                    crate::report::plot::Curve {
                        name: "model",
                        points: model,
                    },
                ],
            ),
            (
                &format!("residual: RMS {sigma:.4}"),
                "t (s)",
                "measured − model",
                vec![
                    crate::report::plot::Curve {
                        name: "residual",
                        points: residual,
                    },
                    crate::report::plot::Curve {
                        name: "± 2σ",
                        points: vec![
                            (t0, 2.0 * sigma),
                            (t1, 2.0 * sigma),
                            (t1, -2.0 * sigma),
                            (t0, -2.0 * sigma),
                        ],
                    },
                ],
            ),
        ],
    )
}
