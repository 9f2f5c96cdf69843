//! `fractune simulate`: the discrete closed loop against the continuous one.

use super::discretize::{DiscreteOptions, build, coefficients, crossover, default_duration};
use super::output::{name_of, print_json};
use super::parse_finite;
use crate::files::{load_controller, load_plant};
use crate::report::plot::{self, Curve};
use anyhow::{Context, Result};
use clap::Args;
use fractune_tuning::auto_discrete::LoopCheck;
use fractune_tuning::simulate::{
    SimulationSpec, StepMetrics, Trace, closed_loop, continuous_reference, output_mse,
};
use serde_json::{Value, json};
use std::fmt::Write as _;

/// `fractune simulate`.
#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Plant (file or built-in name).
    #[arg(long)]
    pub plant: String,
    /// Controller TOML (the keys of the `controller` JSON object).
    #[arg(long)]
    pub controller: String,
    /// Sampling period (s). Default: π/(100 ωc), at most a tenth of the fastest plant time constant.
    #[arg(long, value_parser = parse_finite)]
    pub ts: Option<f64>,
    /// Reference step size.
    #[arg(long, default_value_t = 1.0, value_parser = parse_finite, allow_negative_numbers = true)]
    pub step: f64,
    /// Duration (s). Default: four periods of ωc plus five dead times.
    #[arg(long, value_parser = parse_finite)]
    pub duration: Option<f64>,
    /// Measurement-noise standard deviation (output units).
    #[arg(long, default_value_t = 0.0, value_parser = parse_finite)]
    pub noise: f64,
    /// Noise seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Discretisation method, order and output limits.
    #[command(flatten)]
    pub discrete: DiscreteOptions,
    /// Write the samples as CSV (`t,r,y,u,y_continuous`).
    #[arg(long)]
    pub csv: Option<String>,
    /// Write an SVG plot of the closed-loop step (output and control).
    #[arg(long)]
    pub plot: Option<String>,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Runs `fractune simulate`.
pub fn run(a: SimulateArgs) -> Result<()> {
    use std::path::Path;
    let outputs: Vec<(&str, &Path)> = [("--csv", &a.csv), ("--plot", &a.plot)]
        .into_iter()
        .filter_map(|(flag, p)| Some((flag, Path::new(p.as_deref()?))))
        .collect();
    crate::inputs::guard_outputs(
        &[
            ("--plant", Path::new(&a.plant)),
            ("--controller", Path::new(&a.controller)),
        ],
        &outputs,
    )?;
    if !(a.step != 0.0 && a.step.abs() <= 1e9) {
        anyhow::bail!(
            "--step {} must be non-zero and within 1e9",
            fractune_tuning::error::Compact(a.step)
        );
    }
    if !(a.noise >= 0.0 && a.noise <= 1e9) {
        anyhow::bail!(
            "--noise {} must be in [0, 1e9]",
            fractune_tuning::error::Compact(a.noise)
        );
    }
    let plant = load_plant(&a.plant)?;
    let c = load_controller(&a.controller)?;
    let wc = crossover(&a.discrete, &c, Some(&plant))?;
    let ts = match a.ts {
        Some(t) => t,
        None => {
            let fastest = plant.poles().iter().map(|p| p.norm()).fold(0.0, f64::max);
            let by_wc = std::f64::consts::PI / (100.0 * wc);
            if fastest > 0.0 {
                by_wc.min(0.1 / fastest)
            } else {
                by_wc
            }
        }
    };
    let spec = SimulationSpec {
        step: a.step,
        duration: a
            .duration
            .unwrap_or_else(|| default_duration(wc, Some(&plant))),
        noise_sigma: a.noise,
        seed: a.seed,
    };
    let limits = (a.discrete.u_min, a.discrete.u_max);
    let check = LoopCheck {
        plant: &plant,
        u_limits: limits,
        run: SimulationSpec {
            noise_sigma: 0.0,
            ..spec
        },
    };
    let (d, _) = build(&a.discrete, &c, ts, wc, Some(check))?;
    let coeffs = coefficients(&d, &a.discrete)?;
    let discrete = closed_loop(&plant, &coeffs, &spec)?;
    let reference = continuous_reference(&plant, &c, wc, ts, limits, &spec)?;
    let mse = output_mse(&discrete, &reference);
    if let Some(path) = &a.csv {
        write_csv(path, a.step, &discrete, &reference)?;
    }
    if let Some(path) = &a.plot {
        step_plot(path, a.step, &discrete, &reference)?;
    }
    let diverged = divergence(&discrete, a.step);
    if a.json {
        let mut out = crate::report::discrete_json(&d, wc)?;
        out.insert(
            "diverged".into(),
            diverged.map_or(Value::Null, |d| json!({"at_s": d.at_s, "peak": d.peak})),
        );
        out.insert("duration".into(), json!(spec.duration));
        out.insert("step".into(), json!(a.step));
        out.insert("samples".into(), json!(discrete.y.len()));
        out.insert("metrics".into(), serde_json::to_value(discrete.metrics)?);
        out.insert(
            "continuous".into(),
            serde_json::to_value(reference.metrics)?,
        );
        out.insert("closed_loop_mse".into(), json!(mse));
        return print_json(&out);
    }
    println!(
        "{} order {} at ts = {ts} s (band centre {wc:.4} rad/s), step {} for {} s",
        name_of(&d.method),
        d.order,
        a.step,
        spec.duration
    );
    if let Some(d) = diverged {
        println!(
            "  DIVERGED: |y| passes 10 × the step at t = {:.4} s and reaches {:.4e} by the end: the closed loop is unstable (the metrics below mean nothing)",
            d.at_s, d.peak
        );
    }
    print_metrics("discrete  ", &discrete.metrics);
    print_metrics("continuous", &reference.metrics);
    println!("  closed-loop output MSE (discrete vs continuous): {mse:.4e}");
    Ok(())
}

/// Where a run diverged: the first time |y| passed 10 × the step, and the
/// largest |y|.
#[derive(Debug, Clone, Copy)]
struct Divergence {
    at_s: f64,
    peak: f64,
}

/// A run diverged when |y| ends far beyond the step (100 ×) and its
/// envelope still grows over the last quarter of the run.
fn divergence(t: &Trace, step: f64) -> Option<Divergence> {
    let scale = step.abs().max(f64::MIN_POSITIVE);
    let n = t.y.len();
    let envelope = |r: std::ops::Range<usize>| t.y[r].iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let peak = envelope(0..n);
    if n < 8 || (peak <= 100.0 * scale && peak.is_finite()) {
        return None;
    }
    let (third, last) = (envelope(n / 2..3 * n / 4), envelope(3 * n / 4..n));
    if last.is_nan() || last < third {
        return None;
    }
    let first =
        t.y.iter()
            .position(|v| v.is_nan() || v.abs() > 10.0 * scale)?;
    Some(Divergence {
        at_s: first as f64 * t.ts,
        peak,
    })
}

fn print_metrics(name: &str, m: &StepMetrics) {
    let opt = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.4} s"));
    println!(
        "  {name}: overshoot {:.2} %, rise {}, settling {}, IAE {:.4}, ISE {:.4}, ITAE {:.4}, TV(u) {:.4}, peak |u| {:.4}",
        m.overshoot_pct,
        opt(m.rise_time),
        opt(m.settling_time),
        m.iae,
        m.ise,
        m.itae,
        m.control_tv,
        m.peak_control
    );
}

fn write_csv(path: &str, step: f64, d: &Trace, r: &Trace) -> Result<()> {
    let mut text = String::from("t,r,y,u,y_continuous\n");
    for (k, t) in d.times().enumerate() {
        let yc = r.y.get(k).copied().unwrap_or(f64::NAN);
        let _ = writeln!(text, "{t},{step},{},{},{yc}", d.y[k], d.u[k]);
    }
    std::fs::write(path, text).with_context(|| format!("cannot write {path}"))
}

fn step_plot(path: &str, step: f64, d: &Trace, r: &Trace) -> Result<()> {
    let pts =
        |tr: &Trace, v: &[f64]| -> Vec<(f64, f64)> { tr.times().zip(v.iter().copied()).collect() };
    let end = d.times().last().unwrap_or(0.0);
    plot::stacked(
        path,
        &[
            (
                "closed-loop step",
                "t (s)",
                "y",
                vec![
                    Curve {
                        name: "reference",
                        points: vec![(0.0, step), (end, step)],
                    },
                    Curve {
                        name: "discrete",
                        points: pts(d, &d.y),
                    },
                    Curve {
                        name: "continuous",
                        points: pts(r, &r.y),
                    },
                ],
            ),
            (
                "control",
                "t (s)",
                "u",
                vec![
                    Curve {
                        name: "discrete",
                        points: pts(d, &d.u),
                    },
                    Curve {
                        name: "continuous",
                        points: pts(r, &r.u),
                    },
                ],
            ),
        ],
    )
}
