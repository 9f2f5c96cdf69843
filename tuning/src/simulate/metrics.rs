//! Step-response metrics of a closed loop.

use serde::Serialize;

/// Performance of a reference step response.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StepMetrics {
    /// Peak overshoot above the final reference, % of the step.
    pub overshoot_pct: f64,
    /// 10 %–90 % rise time (s); `None` if 90 % is never reached.
    pub rise_time: Option<f64>,
    /// Time after which the output stays within ±2 % of the step (s);
    /// `None` if it has not settled by the end.
    pub settling_time: Option<f64>,
    /// `∫|e| dt`.
    pub iae: f64,
    /// `∫e² dt`.
    pub ise: f64,
    /// `∫t|e| dt`.
    pub itae: f64,
    /// Control total variation `Σ|u[k] − u[k−1]|`.
    pub control_tv: f64,
    /// `max |u|`.
    pub peak_control: f64,
    /// Output at the end of the run.
    pub final_output: f64,
}

/// Metrics of samples `y`, `u` at period `ts` for a step of size `step`
/// applied at `t = 0` (errors are taken against the step, not the noisy `y`).
pub fn step_metrics(ts: f64, step: f64, y: &[f64], u: &[f64]) -> StepMetrics {
    let s = if step == 0.0 { 1.0 } else { step };
    let norm: Vec<f64> = y.iter().map(|v| v / s).collect();
    let peak = norm.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let overshoot_pct = (100.0 * (peak - 1.0)).max(0.0);
    let cross = |level: f64| {
        norm.iter().position(|&v| v >= level).map(|i| {
            if i == 0 {
                0.0
            } else {
                // Linear interpolation between the straddling samples.
                let (a, b) = (norm[i - 1], norm[i]);
                ts * ((i - 1) as f64 + (level - a) / (b - a))
            }
        })
    };
    let rise_time = match (cross(0.1), cross(0.9)) {
        (Some(a), Some(b)) => Some(b - a),
        _ => None,
    };
    let settling_time = match norm.iter().rposition(|v| (v - 1.0).abs() > 0.02) {
        None => Some(0.0),
        Some(i) if i + 1 < norm.len() => Some(ts * (i + 1) as f64),
        Some(_) => None,
    };
    let (mut iae, mut ise, mut itae) = (0.0, 0.0, 0.0);
    for (k, v) in y.iter().enumerate() {
        let e = step - v;
        iae += e.abs() * ts;
        ise += e * e * ts;
        itae += k as f64 * ts * e.abs() * ts;
    }
    StepMetrics {
        overshoot_pct,
        rise_time,
        settling_time,
        iae,
        ise,
        itae,
        control_tv: u.windows(2).map(|w| (w[1] - w[0]).abs()).sum(),
        peak_control: u.iter().fold(0.0, |m: f64, v| m.max(v.abs())),
        final_output: y.last().copied().unwrap_or(0.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_first_order_step_has_the_textbook_metrics() {
        // y = 1 - e^{-t}: rise ln 9 ≈ 2.197 s, 2 % settling ln 50 ≈ 3.912 s, IAE = 1.
        let ts = 1e-3;
        let y: Vec<f64> = (0..20_000)
            .map(|k| 1.0 - (-(k as f64) * ts).exp())
            .collect();
        let m = step_metrics(ts, 1.0, &y, &vec![1.0; y.len()]);
        assert!((m.rise_time.expect("rises") - 9f64.ln()).abs() < 2e-3);
        assert!((m.settling_time.expect("settles") - 50f64.ln()).abs() < 2e-3);
        assert!(
            (m.iae - 1.0).abs() < 2e-3 && (m.ise - 0.5).abs() < 2e-3 && (m.itae - 1.0).abs() < 2e-3
        );
        assert_eq!(m.overshoot_pct, 0.0);
        assert_eq!(m.control_tv, 0.0);
    }
}
