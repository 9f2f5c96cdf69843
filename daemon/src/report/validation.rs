//! What the loop did during an applied controller's validation window, as
//! the stage records it: `validation.csv` (t, setpoint, y, u as the
//! supervisor sampled them), `validation.json` (outcome, figures) and
//! `validation.svg` — the measured step response over the predicted one
//! when the setpoint stepped in the window, else the measured trace.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};

use super::plot::{self, Curve};
use super::stage::ValidationRecord;

/// Samples of the window (seconds since the apply).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Trace {
    /// Time (s).
    pub t: Vec<f64>,
    /// Setpoint.
    pub setpoint: Vec<f64>,
    /// Measurement.
    pub y: Vec<f64>,
    /// Output.
    pub u: Vec<f64>,
}

/// At most this many samples are kept (10 minutes at the supervisor's 5 ms).
pub const MAX_SAMPLES: usize = 120_000;

impl Trace {
    /// Appends one sample (ignored beyond [`MAX_SAMPLES`]).
    pub fn push(&mut self, t: f64, setpoint: f64, y: f64, u: f64) {
        if self.t.len() < MAX_SAMPLES {
            self.t.push(t);
            self.setpoint.push(setpoint);
            self.y.push(y);
            self.u.push(u);
        }
    }

    /// The first setpoint step in the window: its sample index and size
    /// (a change larger than 10⁻⁹ of the setpoint's scale that then holds
    /// for the rest of the window's first half-second).
    pub fn setpoint_step(&self) -> Option<(usize, f64)> {
        let scale = self.setpoint.iter().fold(1.0f64, |m, s| m.max(s.abs()));
        let first = *self.setpoint.first()?;
        let k = self
            .setpoint
            .iter()
            .position(|&s| (s - first).abs() > 1e-9 * scale)?;
        // The setpoint may ramp (setpoint_rate_per_s): the step's size is
        // where it comes to rest.
        let rest = self.setpoint[k..]
            .windows(2)
            .position(|w| (w[1] - w[0]).abs() <= 1e-12 * scale)
            .map_or(*self.setpoint.last()?, |j| self.setpoint[k + j]);
        Some((k, rest - first))
    }
}

/// The predicted unit step `(t, y)` the stage wrote (`predicted-step.csv`).
fn predicted_step(dir: &Path) -> Vec<(f64, f64)> {
    let Ok(text) =
        crate::inputs::read_text(&dir.join("predicted-step.csv"), crate::inputs::Limit::State)
    else {
        return Vec::new();
    };
    text.lines()
        .skip(1)
        .filter_map(|l| {
            let mut f = l.split(',').map(|x| x.parse::<f64>().ok());
            Some((f.next()??, f.next()??))
        })
        .collect()
}

/// Writes the window's files into the stage `dir` and rewrites its page.
pub fn write(dir: &Path, trace: &Trace, outcome: &str, reason: &str, window_s: f64) -> Result<()> {
    let mut csv = String::with_capacity(trace.t.len() * 40 + 32);
    csv.push_str("t,setpoint,y,u\n");
    for i in 0..trace.t.len() {
        let _ = writeln!(
            csv,
            "{:.6},{},{},{}",
            trace.t[i], trace.setpoint[i], trace.y[i], trace.u[i]
        );
    }
    std::fs::write(dir.join("validation.csv"), csv).context("cannot write validation.csv")?;
    let max_error = trace
        .setpoint
        .iter()
        .zip(&trace.y)
        .map(|(s, y)| (s - y).abs())
        .fold(0.0f64, f64::max);
    let step = trace.setpoint_step();
    let summary = match step {
        Some((_, d)) => format!(
            "{outcome}; a setpoint step of {} in the window, max |error| {}",
            crate::present::significant(d),
            crate::present::significant(max_error)
        ),
        None => format!(
            "{outcome}; no setpoint step in the window, max |error| {}",
            crate::present::significant(max_error)
        ),
    } + &if reason.is_empty() {
        String::new()
    } else {
        format!(" ({reason})")
    };
    let svg = dir.join("validation.svg");
    let svg = svg.to_string_lossy();
    let predicted = predicted_step(dir);
    match step {
        Some((k, d)) => {
            // The measured response to the step, normalised to a unit step.
            let (t0, y0) = (trace.t[k], trace.y[k.saturating_sub(1)]);
            let horizon = predicted.last().map_or(f64::INFINITY, |p| p.0);
            let measured: Vec<(f64, f64)> = (k..trace.t.len())
                .filter(|&i| trace.t[i] - t0 <= horizon)
                .map(|i| (trace.t[i] - t0, (trace.y[i] - y0) / d))
                .collect();
            let mut curves = vec![Curve {
                name: "measured (normalised)",
                points: measured,
            }];
            if !predicted.is_empty() {
                curves.push(Curve {
                    name: "predicted",
                    points: predicted,
                });
            }
            plot::lines(
                &svg,
                &format!(
                    "validation: setpoint step of {} after the apply, measured over predicted",
                    crate::present::significant(d)
                ),
                "t since the step (s)",
                "y (unit step)",
                &curves,
            )?;
        }
        None => {
            let pts = |v: &[f64]| -> Vec<(f64, f64)> {
                trace.t.iter().copied().zip(v.iter().copied()).collect()
            };
            plot::lines(
                &svg,
                "validation window: measured (no setpoint step)",
                "t since the apply (s)",
                "y",
                &[
                    Curve {
                        name: "y",
                        points: pts(&trace.y),
                    },
                    Curve {
                        name: "setpoint",
                        points: pts(&trace.setpoint),
                    },
                ],
            )?;
        }
    }
    let v = ValidationRecord {
        outcome: outcome.to_string(),
        reason: reason.to_string(),
        window_s,
        samples: trace.t.len(),
        max_abs_error: max_error,
        setpoint_step: step.map(|(_, d)| d),
        summary,
    };
    std::fs::write(
        dir.join("validation.json"),
        serde_json::to_string_pretty(&v)?,
    )
    .context("cannot write validation.json")?;
    super::html::write(dir)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ramped_setpoint_step_is_found_with_its_final_size() {
        let mut t = Trace::default();
        for i in 0..100 {
            let s = match i {
                0..40 => 1.0,
                40..50 => 1.0 + 0.05 * f64::from(i - 39),
                _ => 1.5,
            };
            t.push(f64::from(i) * 0.01, s, 1.0, 0.0);
        }
        let (k, d) = t.setpoint_step().expect("a step");
        assert_eq!(k, 40);
        assert!((d - 0.5).abs() < 1e-12, "{d}");
        let flat = Trace {
            t: vec![0.0, 1.0],
            setpoint: vec![2.0, 2.0],
            y: vec![2.0, 2.0],
            u: vec![0.0, 0.0],
        };
        assert_eq!(flat.setpoint_step(), None);
    }
}
