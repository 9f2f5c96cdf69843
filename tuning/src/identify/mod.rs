//! FOPDT/SOPDT identification from step-response data (afopi section 2).
//!
//! The paper's algorithm, step by step: normalise to a unit step, detect the
//! gain (eq. 3), the oscillation period `Tp`, the settling time `Tm` and the
//! maximum dead time; for each dead time in `[0, τd,max]` compute an FOPDT
//! (eq. 10) and an SOPDT (overdamped eq. 8-14 when `Tp = 0`, underdamped
//! eq. 15-17 otherwise) and keep the dead time with the least SSE (eq. 6-7).
//!
//! Three estimates per order are compared by fit:
//! * [`Method::Paper`]: areas integrated up to `Tm`, as published;
//! * [`Method::AreasToEnd`]: areas integrated to the end of the record, which
//!   removes the truncation bias on clean data;
//! * [`Method::LeastSquares`]: Levenberg–Marquardt on the SSE from the better
//!   of the two (never worse than its seed).
//!
//! The order is chosen by MSE (eq. 4) with a BIC parsimony penalty
//! (`N ln MSE + p ln N`), so that noise alone never buys the SOPDT its extra
//! parameter.

mod area;
mod features;
mod fit;
mod model;
mod record;

pub use features::Features;
pub use model::{Order, StepModel};
pub use record::{MIN_SAMPLES, StepInfo};

use crate::error::{Result, TuningError};
use crate::numeric::golden_min;
use crate::plant::PlantSpec;
use area::{Integrals, UnderdampedCurve};
use fit::Fit;
use serde::Serialize;

/// How an estimate was obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// The paper's area methods, areas up to the settling time `Tm`.
    Paper,
    /// The area methods with areas to the end of the record (no truncation bias).
    AreasToEnd,
    /// Least-squares polish of the better area estimate.
    LeastSquares,
}

/// Options of [`identify`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct IdentifyOptions {
    /// Override the detected maximum dead time (s).
    pub dead_time_max: Option<f64>,
    /// Polish the area estimates by least squares (default on).
    pub least_squares: bool,
}

impl Default for IdentifyOptions {
    fn default() -> Self {
        IdentifyOptions {
            dead_time_max: None,
            least_squares: true,
        }
    }
}

/// One estimate that took part in the selection.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Candidate {
    /// How it was obtained.
    pub method: Method,
    /// The model (gain in output units per input unit).
    pub model: StepModel,
    /// Mean squared error on the unit-step record (eq. 4, squared).
    pub mse: f64,
    /// The output operating point fitted with the model, for a record that
    /// starts at the step (no pre-step samples to measure it from); `None`
    /// when the baseline was measured.
    pub y0: Option<f64>,
}

/// Flags a user can act on.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Quality {
    /// The response settled into the 2 % band before the last 15 % of the record.
    pub settled: bool,
    /// Output noise σ in output units.
    pub noise_sigma: f64,
    /// Output noise σ relative to the output step.
    pub noise_relative: f64,
    /// The order chosen.
    pub order: Order,
    /// The identified dead time sits at the upper search bound.
    pub dead_time_at_bound: bool,
    /// The output first moves the wrong way (absorbed into the dead time).
    pub inverse_response: bool,
    /// Plain-language advice for each raised flag.
    pub warnings: Vec<String>,
}

/// The result of [`identify`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Identification {
    /// The selected model.
    pub model: StepModel,
    /// How it was obtained.
    pub method: Method,
    /// Its MSE on the unit-step record (eq. 4).
    pub mse: f64,
    /// Coefficient of determination of the fit.
    pub r2: f64,
    /// The detected step.
    pub step: StepInfo,
    /// Gain, `Tp`, `Tm`, `τd,max` as detected.
    pub features: Features,
    /// Data-quality flags.
    pub quality: Quality,
    /// Every estimate compared (both orders, all methods).
    pub candidates: Vec<Candidate>,
}

impl Identification {
    /// The model as a plant file, with the same keys as `configs/plants/*.toml`.
    pub fn plant_spec(&self) -> PlantSpec {
        self.model.plant_spec()
    }
}

/// Records longer than this run the dead-time sweep and the bulk of the
/// least-squares fit on every m-th sample.
const SWEEP_SAMPLES: usize = 500;
/// Levenberg–Marquardt steps at most on the decimated record (or on a short
/// record).
const COARSE_STEPS: usize = 100;
/// Steps at most on every sample, from the decimated record's optimum.
const FINISH_STEPS: usize = 3;
/// A fit on the decimated record is finished on every sample when its MSE
/// there is within this factor of the best fit's.
const FINISH_MARGIN: f64 = 1.05;
/// Least BIC penalty per parameter: a likelihood-ratio threshold of 12
/// (p ≈ 5e-4 for one parameter), so that on a short record a noise pattern
/// does not buy the SOPDT its fourth parameter (BIC's `ln N` is only 6 at
/// N = 400).
const PARAMETER_PENALTY: f64 = 12.0;
/// Dead-time grid points before the golden refinement.
const SWEEP_POINTS: usize = 40;

/// Identifies an FOPDT or SOPDT model from a step record `(t, u, y)`.
///
/// Any sampling (uniform or not), step time, amplitude and sign, and operating
/// point are accepted; see the module docs for the algorithm.
///
/// # Errors
/// [`TuningError::BadData`] naming the sample for NaN or non-increasing time,
/// [`TuningError::Unusable`] for a record that is too short, has no step, or
/// whose output does not respond.
pub fn identify(
    t: &[f64],
    u: &[f64],
    y: &[f64],
    options: &IdentifyOptions,
) -> Result<Identification> {
    let mut rec = record::unit_step(t, u, y)?;
    let n = rec.t.len();
    // The larger of the two noise estimates: the pre-step σ of a short
    // baseline can be low by tens of percent, and the detection thresholds
    // built on it must not be.
    let sigma = features::noise_sigma(&rec.y).max(rec.pre_step_sigma.unwrap_or(0.0));
    let tail = (n / 20).max(10).min(n);
    let raw_gain = features::mean(&rec.y[n - tail..]);
    if !(raw_gain.abs() > 3.0 * sigma && raw_gain.abs() > 1e-12) {
        return Err(TuningError::Unusable {
            reason: format!(
                "the output does not respond to the step: gain {raw_gain:.3e} is within the noise (σ = {sigma:.3e} per unit input)"
            ),
        });
    }
    // Work on a positive-gain record; flip the sign back at the end.
    let sign = raw_gain.signum();
    let mut ys: Vec<f64> = rec.y.iter().map(|v| sign * v).collect();
    let mut f = features::detect(&rec.t, &ys, sigma);
    // No pre-step samples: the baseline is the mean of the stretch before
    // the output leaves its noise band, not of a leading run that may start
    // on one noisy sample or reach into the rise (the fit refines it further).
    for _ in 0..2 {
        if rec.step.index > 0 || f.quiet < 3 {
            break;
        }
        let shift = features::mean(&ys[..f.quiet]);
        ys.iter_mut().for_each(|v| *v -= shift);
        rec.y.iter_mut().for_each(|v| *v -= sign * shift);
        rec.step.y0 += sign * shift * rec.step.amplitude;
        f = features::detect(&rec.t, &ys, sigma);
    }
    let theta_max = match options.dead_time_max {
        Some(v) if v.is_finite() && v >= 0.0 => v,
        Some(v) => {
            return Err(TuningError::OutOfRange {
                name: "dead_time_max",
                value: v,
                expected: ">= 0",
            });
        }
        None => f.dead_time_max,
    };
    let t_end = rec.t[n - 1];

    // The sweep runs on a decimated copy of long records.
    let m = n.div_ceil(SWEEP_SAMPLES).max(1);
    let (td, yd): (Vec<f64>, Vec<f64>) = if m == 1 {
        (rec.t.clone(), ys.clone())
    } else {
        rec.t
            .iter()
            .zip(&ys)
            .step_by(m)
            .map(|(a, b)| (*a, *b))
            .unzip()
    };
    let ud = rec.uniform.map(|h| h * m as f64);
    let full = Integrals::new(&rec.t, &ys, f.gain);
    let sweep = Integrals::new(&td, &yd, f.gain);

    let mut candidates = Vec::new();
    let curve = (f.tp > 0.0).then(|| UnderdampedCurve::new(f.tp));
    for (method, horizon) in [
        (Method::Paper, f.tm.max(rec.t[1])),
        (Method::AreasToEnd, t_end),
    ] {
        for order in [Order::Fopdt, Order::Sopdt] {
            let estimate = |ints: &Integrals, theta: f64| match order {
                Order::Fopdt => ints.fopdt(theta, horizon),
                Order::Sopdt => match &curve {
                    Some(curve) => ints.sopdt_underdamped(curve, theta, horizon),
                    None => ints.sopdt_overdamped(theta, horizon),
                },
            };
            let cost =
                |theta: f64| estimate(&sweep, theta).map_or(f64::INFINITY, |m| m.sse(&td, &yd, ud));
            let theta = best_dead_time(cost, theta_max.min(horizon * 0.99));
            if let Some(model) = estimate(&full, theta) {
                let mse = model.sse(&rec.t, &ys, rec.uniform) / n as f64;
                if mse.is_finite() {
                    candidates.push(Candidate {
                        method,
                        model,
                        mse,
                        y0: None,
                    });
                }
            }
        }
    }
    if options.least_squares {
        // Without pre-step samples the baseline is a parameter of the fit,
        // unless the output first moves the wrong way: neither model can
        // follow that dip, and a fitted offset would absorb it into the gain.
        let fit_offset = rec.step.index == 0 && !f.inverse_response;
        // Converge on the decimated copy, then finish on every sample (a
        // few Gauss-Newton steps from a point already near the optimum).
        let coarse = |seed: &StepModel| {
            let seed = Fit {
                model: *seed,
                offset: 0.0,
            };
            if m > 1 {
                fit::least_squares(&seed, &td, &yd, ud, theta_max, COARSE_STEPS, fit_offset)
            } else {
                seed
            }
        };
        let candidate = |fit: Fit| Candidate {
            method: Method::LeastSquares,
            model: fit.model,
            mse: fit.sse(&rec.t, &ys, rec.uniform) / n as f64,
            y0: fit_offset.then_some(rec.step.y0 + sign * fit.offset * rec.step.amplitude),
        };
        let finish = |fit: Fit| {
            let steps = if m > 1 { FINISH_STEPS } else { COARSE_STEPS };
            candidate(fit::least_squares(
                &fit,
                &rec.t,
                &ys,
                rec.uniform,
                theta_max,
                steps,
                fit_offset,
            ))
        };
        let fopdt = best_of(&candidates, Order::Fopdt).map(|c| coarse(&c.model));
        // The SOPDT polish also starts from the FOPDT fit with a small second
        // lag (τ2 = τ/20 taken out of the dead time): the better fit goes on.
        let mut seeds: Vec<StepModel> = best_of(&candidates, Order::Sopdt)
            .map(|c| c.model)
            .into_iter()
            .collect();
        if let Some(Fit {
            model: StepModel::Fopdt { k, tau, delay },
            ..
        }) = fopdt
        {
            let tau2 = tau / 20.0;
            seeds.push(StepModel::Sopdt {
                k,
                wn: 1.0 / (tau * tau2).sqrt(),
                zeta: (tau + tau2) / (2.0 * (tau * tau2).sqrt()),
                delay: (delay - tau2).max(0.0),
            });
        }
        let sopdt = seeds
            .iter()
            .map(coarse)
            .min_by(|a, b| a.sse(&td, &yd, ud).total_cmp(&b.sse(&td, &yd, ud)));
        if m > 1 {
            // Finish on every sample only the fits that can still win: a few
            // steps from the decimated optimum lower the MSE by far less than
            // FINISH_MARGIN; the others are reported as fitted on the decimation.
            let coarse_fits: Vec<Candidate> =
                fopdt.into_iter().chain(sopdt).map(candidate).collect();
            let best = coarse_fits
                .iter()
                .map(|c| c.mse)
                .fold(f64::INFINITY, f64::min);
            for (fit, c) in fopdt.into_iter().chain(sopdt).zip(coarse_fits) {
                candidates.push(if c.mse <= FINISH_MARGIN * best {
                    finish(fit)
                } else {
                    c
                });
            }
        } else {
            candidates.extend(fopdt.into_iter().chain(sopdt).map(finish));
        }
    }
    let bic = |c: &Candidate| {
        let p = match c.model.order() {
            Order::Fopdt => 3.0,
            Order::Sopdt => 4.0,
        };
        n as f64 * c.mse.max(1e-300).ln() + p * PARAMETER_PENALTY.max((n as f64).ln())
    };
    let chosen = candidates
        .iter()
        .min_by(|a, b| bic(a).total_cmp(&bic(b)))
        .copied()
        .ok_or_else(|| TuningError::Numerical {
            what: "step identification",
            reason: "no area estimate was valid for any dead time".into(),
        })?;

    let mean_y = features::mean(&ys);
    let sst = ys.iter().map(|v| (v - mean_y).powi(2)).sum::<f64>();
    let r2 = 1.0 - chosen.mse * n as f64 / sst.max(f64::MIN_POSITIVE);
    let unflip = |m: StepModel| match m {
        StepModel::Fopdt { k, tau, delay } => StepModel::Fopdt {
            k: sign * k,
            tau,
            delay,
        },
        StepModel::Sopdt { k, wn, zeta, delay } => StepModel::Sopdt {
            k: sign * k,
            wn,
            zeta,
            delay,
        },
    };
    let bound_tol = rec.t[1] - rec.t[0];
    let quality = quality(&f, &chosen, theta_max, bound_tol, sigma, &rec.step);
    let mut features = f;
    features.gain *= sign;
    let step = StepInfo {
        y0: chosen.y0.unwrap_or(rec.step.y0),
        ..rec.step
    };
    Ok(Identification {
        model: unflip(chosen.model),
        method: chosen.method,
        mse: chosen.mse,
        r2,
        step,
        features,
        quality,
        candidates: candidates
            .into_iter()
            .map(|c| Candidate {
                model: unflip(c.model),
                ..c
            })
            .collect(),
    })
}

fn best_of(candidates: &[Candidate], order: Order) -> Option<Candidate> {
    candidates
        .iter()
        .filter(|c| c.model.order() == order)
        .min_by(|a, b| a.mse.total_cmp(&b.mse))
        .copied()
}

/// Eq. 7: the dead time in `[0, max]` minimising the SSE, by a grid then a
/// golden-section refinement around the best grid point.
fn best_dead_time(mut cost: impl FnMut(f64) -> f64, max: f64) -> f64 {
    if max <= 0.0 {
        return 0.0;
    }
    let steps = SWEEP_POINTS;
    let grid: Vec<f64> = (0..=steps).map(|i| max * i as f64 / steps as f64).collect();
    let costs: Vec<f64> = grid.iter().map(|&th| cost(th)).collect();
    let Some((i, _)) = costs.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1)) else {
        return 0.0;
    };
    let lo = grid[i.saturating_sub(1)];
    let hi = grid[(i + 1).min(steps)];
    let refined = golden_min(&mut cost, lo, hi, 1e-4 * max.max(1e-9));
    if cost(refined) <= costs[i] {
        refined
    } else {
        grid[i]
    }
}

fn quality(
    f: &Features,
    chosen: &Candidate,
    theta_max: f64,
    sample: f64,
    sigma: f64,
    step: &StepInfo,
) -> Quality {
    let dead_time_at_bound = theta_max > 0.0 && chosen.model.delay() >= theta_max - 0.5 * sample;
    let mut warnings = Vec::new();
    if !f.settled {
        warnings.push(format!(
            "not settled: the output is still outside the 2 % band at t = {:.4} s after the step; record longer so that the last 15 % is settled",
            f.tm
        ));
    }
    if dead_time_at_bound {
        warnings.push(format!(
            "dead time {:.4} s is at the search bound; pass a larger --dead-time-max if the plant is slower to start",
            chosen.model.delay()
        ));
    }
    if f.noise_relative > 0.05 {
        warnings.push(format!(
            "noisy: σ is {:.1} % of the output step; use a larger step or filter the measurement",
            100.0 * f.noise_relative
        ));
    }
    if f.inverse_response {
        warnings.push(
            "inverse response: the initial wrong-way motion is folded into the dead time".into(),
        );
    }
    Quality {
        settled: f.settled,
        noise_sigma: sigma * step.amplitude.abs(),
        noise_relative: f.noise_relative,
        order: chosen.model.order(),
        dead_time_at_bound,
        inverse_response: f.inverse_response,
        warnings,
    }
}
