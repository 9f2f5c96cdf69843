//! From raw samples `(t, u, y)` to a normalised unit-step record: validation,
//! step detection, baseline removal (afopi section 2, "normalized to a unitary
//! step response").

use super::features::{mean, noise_sigma};
use crate::error::{Result, TuningError};
use serde::Serialize;

/// Fewest samples after the step that the identification accepts.
pub const MIN_SAMPLES: usize = 20;

/// The detected input step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StepInfo {
    /// Time of the step, in the record's time base (s).
    pub time: f64,
    /// Index of the first sample at the stepped input.
    pub index: usize,
    /// Step amplitude `Δu` (signed).
    pub amplitude: f64,
    /// Input before the step (0 when the record starts at the step).
    pub u0: f64,
    /// Output operating point before the step (subtracted).
    pub y0: f64,
}

/// A unit-step record: time since the step and `(y - y0)/Δu`.
#[derive(Debug, Clone)]
pub(crate) struct UnitStep {
    pub t: Vec<f64>,
    pub y: Vec<f64>,
    /// Sampling period when uniform (within 1e-6 relative), else `None`.
    pub uniform: Option<f64>,
    pub step: StepInfo,
    /// Standard deviation of the pre-step output (normalised), when at least
    /// ten samples precede the step.
    pub pre_step_sigma: Option<f64>,
}

/// Validates the samples, detects the step from `u`, subtracts the pre-step
/// baseline and normalises by the step amplitude.
///
/// The step is the first sample where `u` has moved by half of its total
/// change; a record whose input never changes is read as a step from 0 at the
/// first sample (the AFOPI toolbox's `v, u` form with a constant `u`).
pub(crate) fn unit_step(t: &[f64], u: &[f64], y: &[f64]) -> Result<UnitStep> {
    let n = t.len();
    if u.len() != n || y.len() != n {
        return Err(TuningError::Unusable {
            reason: format!(
                "t, u and y must have the same length (got {n}, {}, {})",
                u.len(),
                y.len()
            ),
        });
    }
    for (name, series) in [("t", t), ("u", u), ("y", y)] {
        if let Some(i) = series.iter().position(|v| !v.is_finite()) {
            return Err(TuningError::BadData {
                index: i,
                reason: format!("{name} = {} is not a finite number", series[i]),
            });
        }
    }
    if let Some(i) = t.windows(2).position(|w| w[1] <= w[0]) {
        return Err(TuningError::BadData {
            index: i + 1,
            reason: format!(
                "time must increase strictly (t = {} after {})",
                t[i + 1],
                t[i]
            ),
        });
    }
    if n < MIN_SAMPLES {
        return Err(TuningError::Unusable {
            reason: format!("{n} samples; at least {MIN_SAMPLES} are needed"),
        });
    }

    let tail = 10.min(n);
    let u_end = mean(&u[n - tail..]);
    let (index, u0) = if (u_end - u[0]).abs() <= 1e-12 * (1.0 + u[0].abs()) {
        (0, 0.0)
    } else {
        let half = 0.5 * (u_end - u[0]).abs();
        let i = u
            .iter()
            .position(|&v| (v - u[0]).abs() >= half)
            .unwrap_or(0);
        (i, if i == 0 { 0.0 } else { mean(&u[..i]) })
    };
    let amplitude = mean(&u[index..]) - u0;
    if amplitude.abs() <= 1e-12 * (1.0 + u0.abs()) {
        return Err(TuningError::Unusable {
            reason: "no step in u: the input never changes and is zero".into(),
        });
    }
    // One step only: the input must stay near its stepped value.
    if let Some(j) = u[index..]
        .iter()
        .position(|&v| (v - u0 - amplitude).abs() > 0.1 * amplitude.abs())
    {
        return Err(TuningError::BadData {
            index: index + j,
            reason: format!(
                "u = {} leaves the stepped value {} by more than 10 % of the step: one step per record",
                u[index + j],
                u0 + amplitude
            ),
        });
    }
    let post = n - index;
    if post < MIN_SAMPLES {
        return Err(TuningError::Unusable {
            reason: format!(
                "{post} samples after the step at t = {}; at least {MIN_SAMPLES} are needed",
                t[index]
            ),
        });
    }
    let y0 = if index == 0 {
        initial_level(y)
    } else {
        mean(&y[..index])
    };
    let step_time = t[index];
    let ts: Vec<f64> = t[index..].iter().map(|&v| v - step_time).collect();
    let ys: Vec<f64> = y[index..].iter().map(|&v| (v - y0) / amplitude).collect();
    let pre_step_sigma = (index >= 10).then(|| {
        let m = mean(&y[..index]);
        let var = y[..index].iter().map(|v| (v - m).powi(2)).sum::<f64>() / (index - 1) as f64;
        var.sqrt() / amplitude.abs()
    });
    Ok(UnitStep {
        uniform: uniform_period(&ts),
        t: ts,
        y: ys,
        step: StepInfo {
            time: step_time,
            index,
            amplitude,
            u0,
            y0,
        },
        pre_step_sigma,
    })
}

/// Output level at the start of a record that begins at the step: the mean
/// of the leading samples that stay within 4σ of it (the dead-time stretch),
/// so that one noisy first sample does not shift the whole record.
fn initial_level(y: &[f64]) -> f64 {
    let sigma = noise_sigma(y);
    let mut level = y[0];
    for _ in 0..2 {
        let run = y
            .iter()
            .position(|v| (v - level).abs() > 4.0 * sigma)
            .unwrap_or(y.len())
            .clamp(1, y.len() / 2);
        level = mean(&y[..run]);
    }
    level
}

/// The sampling period if all intervals agree within 1e-6 relative.
pub(crate) fn uniform_period(t: &[f64]) -> Option<f64> {
    let n = t.len();
    let h = (t[n - 1] - t[0]) / (n - 1) as f64;
    t.windows(2)
        .all(|w| ((w[1] - w[0]) - h).abs() <= 1e-6 * h)
        .then_some(h)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detects_step_and_baseline() {
        let t: Vec<f64> = (0..100).map(|i| i as f64 * 0.1).collect();
        let u: Vec<f64> = t
            .iter()
            .map(|&v| if v >= 2.0 { -1.0 } else { 3.0 })
            .collect();
        let y: Vec<f64> = t
            .iter()
            .map(|&v| if v >= 2.0 { 10.0 + 8.0 } else { 10.0 })
            .collect();
        let r = unit_step(&t, &u, &y).expect("valid");
        assert_eq!(r.step.index, 20);
        assert!((r.step.time - 2.0).abs() < 1e-12);
        assert!((r.step.amplitude + 4.0).abs() < 1e-12);
        assert!((r.step.y0 - 10.0).abs() < 1e-12);
        assert!((r.y[5] + 2.0).abs() < 1e-12);
        assert!(r.uniform.is_some());
        assert!(r.pre_step_sigma.expect("20 pre-step samples") < 1e-12);
    }

    #[test]
    fn bad_records_name_the_sample() {
        let t: Vec<f64> = (0..50).map(f64::from).collect();
        let u = vec![1.0; 50];
        let mut y = vec![0.0; 50];
        y[7] = f64::NAN;
        let e = unit_step(&t, &u, &y).expect_err("NaN");
        assert!(matches!(e, TuningError::BadData { index: 7, .. }), "{e}");
        let mut t2 = t.clone();
        t2[30] = t2[29];
        let e = unit_step(&t2, &u, &vec![0.0; 50]).expect_err("time");
        assert!(matches!(e, TuningError::BadData { index: 30, .. }), "{e}");
        let e = unit_step(&t, &[0.0; 50], &vec![0.0; 50]).expect_err("no step");
        assert!(matches!(e, TuningError::Unusable { .. }), "{e}");
        let e = unit_step(&t[..10], &u[..10], &[0.0; 10]).expect_err("short");
        assert!(matches!(e, TuningError::Unusable { .. }), "{e}");
        let mut u2 = u.clone();
        u2[40] = 0.0;
        let e = unit_step(&t, &u2, &vec![0.0; 50]).expect_err("second step");
        assert!(matches!(e, TuningError::BadData { index: 40, .. }), "{e}");
    }
}
