//! Closed-loop step simulation: a ZOH-sampled plant (exact, fractional dead
//! time) under a discrete controller, with output limits and measurement
//! noise; and a near-continuous FO reference loop to compare it with (the
//! AFOPI paper's closed-loop comparison of the continuous and discrete designs).

mod metrics;
mod zoh;

pub use metrics::{StepMetrics, step_metrics};
pub use zoh::ZohPlant;

use crate::controller::Controller;
use crate::discrete::{DiscreteCoefficients, DiscretizeSpec, Method, discretize};
use crate::error::{Result, TuningError, frequency, positive};
use crate::plant::Plant;
use crate::rng::Rng;
use serde::Serialize;
use std::f64::consts::PI;

/// Settings of a closed-loop step run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SimulationSpec {
    /// Reference step size (applied at `t = 0`).
    pub step: f64,
    /// Duration (s).
    pub duration: f64,
    /// Measurement-noise standard deviation (output units).
    pub noise_sigma: f64,
    /// Seed of the noise generator (runs are reproducible).
    pub seed: u64,
}

/// Samples of one run and its metrics.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Trace {
    /// Sampling period (s).
    pub ts: f64,
    /// Plant output `y[k]` (noise-free).
    pub y: Vec<f64>,
    /// Control `u[k]` after the output clamp.
    pub u: Vec<f64>,
    /// Step metrics.
    pub metrics: StepMetrics,
}

impl Trace {
    /// Sample times.
    pub fn times(&self) -> impl Iterator<Item = f64> + '_ {
        (0..self.y.len()).map(|k| k as f64 * self.ts)
    }
}

/// Largest run accepted (samples), so a typo in `--duration` cannot hang.
pub const MAX_SAMPLES: usize = 20_000_000;

fn samples(duration: f64, ts: f64) -> Result<usize> {
    positive("duration", duration)?;
    let n = (duration / ts).round() as usize + 1;
    if n > MAX_SAMPLES {
        return Err(TuningError::OutOfRange {
            name: "duration",
            value: duration,
            expected: "at most 2e7 samples (duration / ts)",
        });
    }
    Ok(n)
}

/// Unity-feedback step response of `plant` under `controller` at the
/// controller's sampling period: `e = r − (y + noise)`, `u = C(e)` clamped
/// with anti-windup, `u` held over the period.
pub fn closed_loop(
    plant: &Plant,
    controller: &DiscreteCoefficients,
    spec: &SimulationSpec,
) -> Result<Trace> {
    let ts = controller.ts();
    let n = samples(spec.duration, ts)?;
    let mut p = ZohPlant::new(plant, ts)?;
    let mut state = controller.zero_state();
    let mut rng = Rng::new(spec.seed);
    let (mut y, mut u) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for _ in 0..n {
        let yk = p.output();
        let noise = if spec.noise_sigma > 0.0 {
            spec.noise_sigma * rng.normal()
        } else {
            0.0
        };
        let uk = controller.process(&mut state, spec.step - (yk + noise));
        if !yk.is_finite() || yk.abs() > 1e12 * (1.0 + spec.step.abs()) {
            return Err(TuningError::Numerical {
                what: "closed-loop simulation",
                reason: format!("the loop diverged at t = {:.4} s", y.len() as f64 * ts),
            });
        }
        y.push(yk);
        u.push(uk);
        p.step(uk);
    }
    let metrics = step_metrics(ts, spec.step, &y, &u);
    Ok(Trace { ts, y, u, metrics })
}

/// The near-continuous loop: `C(s)` by Oustaloup order 8 over a band reaching
/// 100 ωc, run at `ts/m` with `π/(ts/m) ≥ 1000 ωc` (and `m ≥ 10`), returned on
/// the `ts` grid so that it lines up with a discrete run.
pub fn continuous_reference(
    plant: &Plant,
    controller: &Controller,
    wc: f64,
    ts: f64,
    u_limits: (f64, f64),
    spec: &SimulationSpec,
) -> Result<Trace> {
    positive("ts", ts)?;
    frequency("wc", wc)?;
    let m = ((ts * 1000.0 * wc / PI).ceil() as usize).max(10);
    let h = ts / m as f64;
    let fine_spec = |method| DiscretizeSpec {
        ts: h,
        wc,
        order: 8,
        method,
        alpha: None,
        memory: None,
    };
    // Oustaloup for sums of powers of s; an integer PID is rational: its
    // exact fine-step section (it is not a sum of powers of s with its filter);
    // a PI^λD^μ is a product of fractional powers of rational factors: an
    // NRTF fit of its exact response at the fine step (checked in its band).
    let sections = match *controller {
        Controller::Pid { kp, ki, kd, tf } => vec![pid_section(kp, ki, kd, tf, h)],
        Controller::PiLambdaDMu { .. } => {
            // The best of a few orders (the fit's error falls with the order
            // until rounding wins).
            let d = [8, 10, 12]
                .into_iter()
                .filter_map(|order| {
                    discretize(
                        controller,
                        &DiscretizeSpec {
                            order,
                            ..fine_spec(Method::Nrtf)
                        },
                    )
                    .ok()
                })
                .min_by(|a, b| a.band_error.score().total_cmp(&b.band_error.score()))
                .ok_or_else(|| TuningError::NotApplicable {
                    test: "continuous reference",
                    reason: format!("no NRTF fit of the PI^λD^μ at the fine step {h:e} s"),
                })?;
            let e = d.band_error;
            if !(e.max_rel_mag < 0.1 && e.max_phase_deg < 5.0) {
                // No reference worth comparing with: as for a form without one.
                return Err(TuningError::NotApplicable {
                    test: "continuous reference",
                    reason: format!(
                        "no accurate fit of the PI^λD^μ at the fine step {h:e} s (in-band error {:.1} % / {:.2}°)",
                        100.0 * e.max_rel_mag,
                        e.max_phase_deg
                    ),
                });
            }
            d.sections
        }
        _ => discretize(controller, &fine_spec(Method::Oustaloup))?.sections,
    };
    let coeffs = DiscreteCoefficients::new(sections, h, u_limits.0, u_limits.1)?;
    // The fine run ends on the coarse grid's last sample, so that every
    // coarse sample has its continuous counterpart (a duration between grid
    // points left the last one out).
    let n = samples(spec.duration, ts)?;
    let fine_run = closed_loop(
        plant,
        &coeffs,
        &SimulationSpec {
            noise_sigma: 0.0,
            duration: (n - 1).max(1) as f64 * ts,
            ..*spec
        },
    )?;
    let y: Vec<f64> = fine_run.y.iter().step_by(m).take(n).copied().collect();
    let u: Vec<f64> = fine_run.u.iter().step_by(m).take(n).copied().collect();
    let metrics = step_metrics(ts, spec.step, &y, &u);
    Ok(Trace { ts, y, u, metrics })
}

/// `kp + ki/s + kd s/(tf s + 1)` at step `h` as one section: the integral by
/// Tustin, the filtered derivative by Tustin (backward difference when
/// `tf = 0`, an ideal derivative, which Tustin would put on z = −1).
fn pid_section(kp: f64, ki: f64, kd: f64, tf: f64, h: f64) -> crate::discrete::Section {
    // D(z) = kd (1 − z⁻¹)/(d0 + d1 z⁻¹), I(z) = ki h/2 (1 + z⁻¹)/(1 − z⁻¹).
    let (d0, d1) = if tf > 0.0 {
        (tf + 0.5 * h, 0.5 * h - tf)
    } else {
        (h, 0.0)
    };
    let i = 0.5 * ki * h;
    let num = [
        kp * d0 + i * d0 + kd,
        kp * (d1 - d0) + i * (d0 + d1) - 2.0 * kd,
        -kp * d1 + i * d1 + kd,
    ];
    crate::discrete::Section {
        b: [num[0] / d0, num[1] / d0, num[2] / d0],
        a: [(d1 - d0) / d0, -d1 / d0],
    }
}

/// Mean squared difference of two runs' outputs on their common samples
/// (the AFOPI paper's closed-loop MSE between continuous and discrete loops).
pub fn output_mse(a: &Trace, b: &Trace) -> f64 {
    let n = a.y.len().min(b.y.len());
    if n == 0 {
        return f64::NAN;
    }
    a.y.iter()
        .zip(&b.y)
        .take(n)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        / n as f64
}
