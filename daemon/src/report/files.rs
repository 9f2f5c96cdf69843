//! `--report DIR`: `report.json`, the raw samples as CSV, and SVG plots
//! (experiment trace, Nyquist with the FO-KC forbidden region, Bode of the
//! loop, closed-loop step on the true plant).

use crate::report::plot::{self, Curve};
use anyhow::{Context, Result};
use fractune_tuning::Plant;
use fractune_tuning::autotune::{Method, Outcome, step_run};
use fractune_tuning::experiment::Record;
use fractune_tuning::frequency::{FrequencyResponse, logspace};
use std::fmt::Write as _;
use std::path::Path;

/// Writes every sample of an experiment as `dir/experiment.csv` (`t,u,y`)
/// and its plot `experiment.svg`; the CSV compactly: `t` to the microsecond, `u` and `y` to 9 significant digits
/// (far below any drive's resolution), trailing zeros dropped.
pub fn write_samples(dir: &Path, r: &Record) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let mut csv = String::with_capacity(r.len() * 28 + 8);
    csv.push_str("t,u,y\n");
    for i in 0..r.len() {
        let _ = write!(csv, "{}", Compact(r.t[i], Some(6)));
        let _ = write!(csv, ",{}", Compact(r.u[i], None));
        let _ = writeln!(csv, ",{}", Compact(r.y[i], None));
    }
    let path = dir.join("experiment.csv");
    std::fs::write(&path, csv).with_context(|| format!("cannot write {}", path.display()))?;
    let svg = dir.join("experiment.svg").to_string_lossy().into_owned();
    let pts =
        |v: &[f64]| -> Vec<(f64, f64)> { r.t.iter().copied().zip(v.iter().copied()).collect() };
    plot::stacked(
        &svg,
        &[
            (
                "experiment: output",
                "t (s)",
                "y",
                vec![Curve {
                    name: "y",
                    points: pts(&r.y),
                }],
            ),
            (
                "experiment: input",
                "t (s)",
                "u",
                vec![Curve {
                    name: "u",
                    points: pts(&r.u),
                }],
            ),
        ],
    )?;
    Ok(())
}

/// A number as short as its precision needs: `Some(d)` decimals, or (None)
/// 9 significant digits; trailing zeros dropped.
struct Compact(f64, Option<usize>);

impl std::fmt::Display for Compact {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let v = self.0;
        if !v.is_finite() || v == 0.0 {
            return write!(f, "{v}");
        }
        let decimals = self.1.unwrap_or_else(|| {
            let magnitude = v.abs().log10().floor() as i32;
            (8 - magnitude).clamp(0, 17) as usize
        });
        if v.abs() >= 1e15 || v.abs() < 1e-9 {
            return write!(f, "{v:e}");
        }
        let text = format!("{v:.decimals$}");
        let text = if text.contains('.') {
            text.trim_end_matches('0').trim_end_matches('.')
        } else {
            &text
        };
        f.write_str(if text == "-0" { "0" } else { text })
    }
}

/// Writes the report files into `dir` (created if needed).
pub fn write(
    dir: &Path,
    json: &super::stage::StageReport,
    outcome: &Outcome,
    truth: &Plant,
    pm: f64,
) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let path = |name: &str| dir.join(name);
    let s = |p: &Path| p.to_string_lossy().into_owned();
    std::fs::write(path("report.json"), serde_json::to_string_pretty(json)?)
        .context("cannot write report.json")?;

    write_samples(dir, &outcome.record)?;

    let wc = outcome.predicted.gain_crossover.unwrap_or(1.0);
    let ws = logspace(wc / 100.0, wc * 100.0, 400);
    let c = &outcome.controller;
    let loop_at = |w: f64| truth.response(w) * c.response(w);
    let mut nyquist = vec![Curve {
        name: "L(jω) on the true plant",
        points: ws
            .iter()
            .map(|&w| loop_at(w))
            .filter(|l| l.norm() < 5.0)
            .map(|l| (l.re, l.im))
            .collect(),
    }];
    let circle = |cx: f64, r: f64| -> Vec<(f64, f64)> {
        (0..=200)
            .map(|k| {
                let a = std::f64::consts::TAU * f64::from(k) / 200.0;
                (cx + r * a.cos(), r * a.sin())
            })
            .collect()
    };
    nyquist.push(Curve {
        name: "unit circle",
        points: circle(0.0, 1.0),
    });
    if outcome.experiment.kind == Method::Sine || pm > 0.0 {
        // FO-KC forbidden region (fo-kc eq. 2): centre −1/cos PM, radius tan PM.
        let centre = 1.0 / pm.to_radians().cos();
        nyquist.push(Curve {
            name: "forbidden region (PM)",
            points: circle(-centre, (centre * centre - 1.0).sqrt()),
        });
    }
    // The critical point and where the loop crosses the unit circle.
    nyquist.push(Curve {
        name: "−1",
        points: vec![(-1.0, 0.0)],
    });
    if let Some(w) = outcome.verified.margins.gain_crossover {
        let l = loop_at(w);
        nyquist.push(Curve {
            name: "ωc",
            points: vec![(l.re, l.im)],
        });
    }
    plot::lines(
        &s(&path("nyquist.svg")),
        &format!(
            "Nyquist of the loop L = C·G (PM {:.1}°)",
            outcome
                .verified
                .margins
                .phase_margin_deg
                .unwrap_or(f64::NAN)
        ),
        "Re L",
        "Im L",
        &nyquist,
    )?;

    let mag: Vec<(f64, f64)> = ws
        .iter()
        .map(|&w| (w, 20.0 * loop_at(w).norm().log10()))
        .collect();
    let mut phase_ref = None::<f64>;
    let phase: Vec<(f64, f64)> = ws
        .iter()
        .map(|&w| {
            let p = truth.phase(w) + c.response(w).arg();
            let p = match phase_ref {
                Some(prev) => fractune_tuning::frequency::nearest_branch(p, prev),
                None => p,
            };
            phase_ref = Some(p);
            (w, p.to_degrees())
        })
        .collect();
    // References a control engineer reads margins against: 0 dB, −180°, ωc.
    let m = &outcome.verified.margins;
    let (w_lo, w_hi) = (ws[0], ws[ws.len() - 1]);
    let span = |v: &[(f64, f64)]| {
        v.iter()
            .map(|p| p.1)
            .filter(|y| y.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| {
                (a.min(y), b.max(y))
            })
    };
    let (mag_lo, mag_hi) = span(&mag);
    let (ph_lo, ph_hi) = span(&phase);
    let mut mags = vec![
        Curve {
            name: "|L|",
            points: mag,
        },
        Curve {
            name: "0 dB",
            points: vec![(w_lo, 0.0), (w_hi, 0.0)],
        },
    ];
    // The −180° branch the phase margin is read against: the one nearest the
    // phase at ωc (the loop's phase wraps with the dead time).
    let phase_at_wc = m
        .gain_crossover
        .and_then(|wc| {
            phase
                .iter()
                .min_by(|a, b| (a.0 - wc).abs().total_cmp(&(b.0 - wc).abs()))
                .map(|p| p.1)
        })
        .unwrap_or((ph_lo + ph_hi) / 2.0);
    let critical = -180.0 + 360.0 * ((phase_at_wc + 180.0) / 360.0).round();
    let mut phases = vec![
        Curve {
            name: "arg L",
            points: phase,
        },
        Curve {
            name: "−180°",
            points: vec![(w_lo, critical), (w_hi, critical)],
        },
    ];
    if let Some(wc) = m.gain_crossover {
        mags.push(Curve {
            name: "ωc",
            points: vec![(wc, mag_lo), (wc, mag_hi)],
        });
        phases.push(Curve {
            name: "ωc",
            points: vec![(wc, ph_lo.min(critical)), (wc, ph_hi.max(critical))],
        });
    }
    let figure = |v: Option<f64>, unit: &str| match v {
        Some(x) if x.is_finite() => format!("{x:.1}{unit}"),
        Some(_) => "∞".to_string(),
        None => "unknown".to_string(),
    };
    plot::bode(
        &s(&path("bode.svg")),
        &format!(
            "loop L = C·G on the true plant: ωc = {}, PM = {}, GM = {}",
            m.gain_crossover
                .map_or("none".into(), |w| format!("{w:.3} rad/s")),
            figure(m.phase_margin_deg, "°"),
            figure(m.gain_margin_db, " dB"),
        ),
        "L",
        &mags,
        &phases,
    )?;

    let run = step_run(truth, &outcome.discrete, wc)?;
    // The prediction a validation window's measured step is drawn over.
    let mut csv = String::from("t,y,u\n");
    for (t, (y, u)) in run.times().zip(run.y.iter().zip(&run.u)) {
        let _ = writeln!(
            csv,
            "{},{},{}",
            Compact(t, Some(6)),
            Compact(*y, None),
            Compact(*u, None)
        );
    }
    std::fs::write(path("predicted-step.csv"), csv).context("cannot write predicted-step.csv")?;
    let y: Vec<(f64, f64)> = run.times().zip(run.y.iter().copied()).collect();
    let u: Vec<(f64, f64)> = run.times().zip(run.u.iter().copied()).collect();
    plot::stacked(
        &s(&path("step.svg")),
        &[
            (
                "closed-loop step (true plant, discrete controller)",
                "t (s)",
                "y",
                vec![Curve {
                    name: "y",
                    points: y,
                }],
            ),
            (
                "control",
                "t (s)",
                "u",
                vec![Curve {
                    name: "u",
                    points: u,
                }],
            ),
        ],
    )?;
    super::html::write(dir)?;
    Ok(())
}
