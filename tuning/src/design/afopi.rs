//! AFOPI: the FO-PI that maximises the gain margin for a given ωc and PM
//! (afopi-step-identification-fopi-toolbox.txt, section 3, eq. 18-24).

use crate::controller::Controller;
use crate::error::{Result, TuningError, frequency, in_open};
use crate::frequency::FrequencyResponse;
use crate::margins::base_grid;
use crate::numeric::{golden_min, illinois};
use crate::plant::Plant;
use num_complex::Complex64;
use serde::Serialize;
use std::f64::consts::{FRAC_PI_2, PI};

/// Most λ values one sweep evaluates.
const MAX_LAMBDA_POINTS: f64 = 1e6;

/// Inputs of the AFOPI design.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AfopiSpec {
    /// Gain crossover frequency ωc (rad/s), eq. 19.
    pub wc: f64,
    /// Phase margin (degrees), eq. 20.
    pub pm_deg: f64,
    /// λ sweep step (the paper: small increments; 0.001 reproduces λ* = 0.932).
    pub lambda_step: f64,
    /// Smallest λ of the sweep (the paper: 0.01).
    pub lambda_min: f64,
    /// Largest λ of the sweep, below 2.
    pub lambda_max: f64,
    /// GM is searched over `[ωc/10^d, ωc·10^d]` (the paper's Oustaloup band: d = 2).
    pub band_decades: f64,
}

impl AfopiSpec {
    /// The paper's settings.
    pub fn new(wc: f64, pm_deg: f64) -> Self {
        Self {
            wc,
            pm_deg,
            lambda_step: 1e-3,
            lambda_min: 0.01,
            lambda_max: 1.999,
            band_decades: 2.0,
        }
    }
}

/// Result of the AFOPI design.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AfopiDesign {
    /// The FO-PI `kp(1 + ki s^-λ)`.
    pub controller: Controller,
    /// Gain margin at λ* (dB), eq. 24.
    pub gain_margin_db: f64,
    /// Phase crossover that sets it (rad/s).
    pub phase_crossover: f64,
    /// Phase lag θ = π − PM + arg G(jωc) the FO-PI provides at ωc (rad).
    pub required_lag_rad: f64,
    /// Smallest feasible λ, `2θ/π`.
    pub lambda_feasible_min: f64,
    /// `(λ, GM dB)` over the sweep; `None` where λ is infeasible (the paper's −100).
    pub sweep: Vec<(f64, Option<f64>)>,
}

/// `kp`, `ki` for a given λ from eq. 21-23 in the robust form of the errata:
/// `ki ωc^−λ = sin θ / sin(λπ/2 − θ)`, `kp = 1/(|G| |1 + ki (jωc)^−λ|)`.
pub(crate) fn gains(lambda: f64, theta: f64, wc: f64, g_mag: f64) -> Option<(f64, f64)> {
    let half = lambda * FRAC_PI_2;
    let denom = (half - theta).sin();
    if !(denom > 0.0 && half > theta) {
        return None;
    }
    let r = theta.sin() / denom;
    let ki = r * wc.powf(lambda);
    let c = half.cos();
    let kp = 1.0 / (g_mag * (1.0 + 2.0 * r * c + r * r).sqrt());
    (kp.is_finite() && ki.is_finite() && kp > 0.0 && ki > 0.0).then_some((kp, ki))
}

/// A phase crossover bracketed on the scanner's grid.
#[derive(Debug, Clone, Copy)]
struct Bracket {
    /// Lower end (ln ω).
    lo: f64,
    /// Upper end (ln ω).
    hi: f64,
    /// `|L|/kp` at the crossing, interpolated on the grid.
    magnitude: f64,
}

/// A gain margin and the phase crossover that sets it.
#[derive(Debug, Clone, Copy, PartialEq)]
struct GainMargin {
    /// −20 log10 |L| there (dB); `+∞` without a phase crossover in the band.
    db: f64,
    /// The phase crossover (rad/s; NaN without one).
    at: f64,
}

/// Precomputed plant samples for fast exact gain margins of many FO-PIs.
///
/// The samples are of `sign·P`, the plant as the FO-PI of positive `kp`
/// sees it: a negative-gain plant is designed for `−P` with a negated `kp`,
/// and its loop `P·(−kp)(…)` is the same loop.
struct GmScanner<'a> {
    plant: &'a Plant,
    sign: f64,
    ln_w: Vec<f64>,
    p: Vec<Complex64>,
}

impl<'a> GmScanner<'a> {
    fn new(plant: &'a Plant, sign: f64, w_lo: f64, w_hi: f64) -> Result<Self> {
        // Base grid, then subdivide wherever the plant phase turns > 0.4 rad.
        let base = base_grid(w_lo, w_hi, 24, plant.delay(), 0.4)?;
        let mut w = Vec::with_capacity(base.len() * 2);
        w.push(base[0]);
        for pair in base.windows(2) {
            let (a, b) = (pair[0], pair[1]);
            let turn = (plant.phase(b) - plant.phase(a)).abs();
            let pieces = (turn / 0.4).ceil().max(1.0) as usize;
            for k in 1..=pieces {
                w.push(a * (b / a).powf(k as f64 / pieces as f64));
            }
        }
        let p = w.iter().map(|&x| sign * plant.response(x)).collect();
        Ok(Self {
            plant,
            sign,
            ln_w: w.iter().map(|x| x.ln()).collect(),
            p,
        })
    }

    /// Smallest `−20log10|L|` over the phase crossovers of `P·kp(1 + ki s^−λ)`.
    ///
    /// Crossings of the negative real axis are bracketed on the grid from the
    /// sign of `Im L` (cheap: one `exp` per point). Only brackets whose
    /// interpolated `|L|` comes within 20 % of the largest can set the minimum
    /// GM; those are refined exactly. The grid resolves the phase to 0.4 rad,
    /// so the interpolation error stays far below that 20 % (a property test
    /// checks the result against the general scan of [`crate::margins`]).
    fn gain_margin(&self, kp: f64, ki: f64, lambda: f64) -> Option<GainMargin> {
        let (s, c) = (lambda * FRAC_PI_2).sin_cos();
        // L/kp = P (1 + r e^{−jλπ/2}), r = ki ω^−λ.
        let l_of = |i: usize| {
            let p = self.p[i];
            let r = ki * (-lambda * self.ln_w[i]).exp();
            Complex64::new(
                p.re + r * (p.re * c + p.im * s),
                p.im + r * (p.im * c - p.re * s),
            )
        };
        let exact = |u: f64| {
            let w = u.exp();
            self.sign
                * self.plant.response(w)
                * (Complex64::from_polar(ki * w.powf(-lambda), -lambda * FRAC_PI_2) + 1.0)
        };
        let mut brackets: Vec<Bracket> = Vec::new();
        let mut prev2: Option<Complex64> = None;
        let mut prev = l_of(0);
        for i in 1..self.p.len() {
            let cur = l_of(i);
            if (prev.im > 0.0) != (cur.im > 0.0) {
                let t = prev.im / (prev.im - cur.im);
                let re = prev.re + t * (cur.re - prev.re);
                if re < 0.0 {
                    brackets.push(Bracket {
                        lo: self.ln_w[i - 1],
                        hi: self.ln_w[i],
                        magnitude: -re,
                    });
                }
            } else if let Some(p2) = prev2 {
                // The phase can touch −180° and turn back between two grid
                // points (a pair of crossings a few per cent apart, no sign
                // change on the grid): where sin(arg L) has a local minimum
                // in magnitude near the negative real axis, look between.
                let sine = |l: Complex64| l.im / l.norm();
                let (a, b, c) = (sine(p2), sine(prev), sine(cur));
                if prev.re < 0.0
                    && b.abs() < 0.4
                    && b.abs() <= a.abs()
                    && b.abs() <= c.abs()
                    && a.signum() == b.signum()
                    && b.signum() == c.signum()
                {
                    let (lo, hi) = (self.ln_w[i - 2], self.ln_w[i]);
                    let toward = |u: f64| b.signum() * sine(exact(u));
                    let u = golden_min(toward, lo, hi, 1e-12);
                    if toward(u) < 0.0 {
                        let magnitude = exact(u).norm();
                        brackets.push(Bracket {
                            lo,
                            hi: u,
                            magnitude,
                        });
                        brackets.push(Bracket {
                            lo: u,
                            hi,
                            magnitude,
                        });
                    }
                }
            }
            prev2 = Some(prev);
            prev = cur;
        }
        let Some(top) = brackets.iter().map(|b| b.magnitude).reduce(f64::max) else {
            // No phase crossover in the band: the gain margin is unbounded there.
            return Some(GainMargin {
                db: f64::INFINITY,
                at: f64::NAN,
            });
        };
        let mut best: Option<GainMargin> = None;
        for &Bracket { lo, hi, magnitude } in &brackets {
            // The largest |L| sets the smallest margin: only brackets near
            // the largest estimate can.
            if magnitude < 0.8 * top {
                continue;
            }
            let u = illinois(
                |u| {
                    let l = exact(u);
                    l.im / l.norm()
                },
                lo,
                hi,
                1e-13,
            );
            let l = exact(u) * kp;
            if l.re < 0.0 {
                let db = -20.0 * l.norm().log10();
                if best.is_none_or(|b| db < b.db) {
                    best = Some(GainMargin { db, at: u.exp() });
                }
            }
        }
        best
    }
}

/// AFOPI design: sweep λ, compute kp, ki from eq. 22-23, keep λ* = argmax GM (eq. 24).
///
/// Returns [`TuningError::NoStabilisingSolution`] when the best GM is ≤ 0 dB,
/// as the paper prescribes.
pub fn afopi(plant: &Plant, spec: &AfopiSpec) -> Result<AfopiDesign> {
    frequency("wc", spec.wc)?;
    in_open("pm", spec.pm_deg, 0.0, 180.0, "0 < pm < 180 degrees")?;
    in_open(
        "lambda_step",
        spec.lambda_step,
        0.0,
        0.5,
        "0 < lambda_step < 0.5",
    )?;
    in_open(
        "lambda_min",
        spec.lambda_min,
        0.0,
        2.0,
        "0 < lambda_min < 2",
    )?;
    in_open(
        "lambda_max",
        spec.lambda_max,
        spec.lambda_min,
        2.0,
        "lambda_min < lambda_max < 2",
    )?;
    // The gain margin is searched over ωc·10^±d: under a decade it misses
    // the phase crossovers that set it and reads "infinite".
    if !(spec.band_decades >= 1.0 && spec.band_decades < 6.0) {
        return Err(TuningError::OutOfRange {
            name: "band_decades",
            value: spec.band_decades,
            expected: "1 ≤ band_decades < 6 (decades about ωc where the gain margin is searched; the paper: 2)",
        });
    }
    let wc = spec.wc;
    let g = plant.response(wc);
    let sign = plant.gain_sign();
    // A negative-gain plant is designed for −G with a negated kp.
    let phase_g = plant.phase(wc) - if sign < 0.0 { PI } else { 0.0 };
    let theta = PI - spec.pm_deg.to_radians() + phase_g;
    let theta = crate::frequency::wrap_pi(theta);
    let lambda_feasible_min = 2.0 * theta / PI;
    if theta.is_nan() || theta <= 0.0 || lambda_feasible_min >= spec.lambda_max {
        return Err(TuningError::Infeasible {
            method: "afopi",
            reason: format!(
                "the FO-PI must add {:.2}° of phase at ωc = {wc}; an FO-PI only lags, by less than λ·90° (λ < {})",
                -theta.to_degrees(),
                spec.lambda_max
            ),
        });
    }
    let f = 10f64.powf(spec.band_decades);
    // λ points of the sweep, counted before anything is allocated.
    let points = (spec.lambda_max - spec.lambda_min) / spec.lambda_step;
    if points > MAX_LAMBDA_POINTS {
        return Err(TuningError::OutOfRange {
            name: "lambda_step",
            value: spec.lambda_step,
            expected: "a step giving at most 1e6 orders between lambda_min and lambda_max (the paper: 0.001)",
        });
    }
    let scanner = GmScanner::new(plant, sign, wc / f, wc * f)?;
    let i0 = (spec.lambda_min / spec.lambda_step).ceil() as usize;
    let i1 = (spec.lambda_max / spec.lambda_step).floor() as usize;
    let mut sweep = Vec::with_capacity(i1.saturating_sub(i0) + 1);
    // Every feasible λ with its margin, for the choice below.
    let mut feasible: Vec<Candidate> = Vec::new();
    for i in i0..=i1 {
        let lambda = i as f64 * spec.lambda_step;
        let found = gains(lambda, theta, wc, g.norm()).and_then(|(kp, ki)| {
            scanner
                .gain_margin(kp, ki, lambda)
                .map(|gm| Candidate { lambda, kp, ki, gm })
        });
        sweep.push((lambda, found.map(|c| c.gm.db)));
        feasible.extend(found);
    }
    // λ* = argmax GM over the λ whose closed loop is stable (eq. 24 reads
    // stability off the margin, which holds for a stable loop only: an
    // integrating or lightly damped plant can have a large "margin" on an
    // unstable loop). Candidates are tried best first; the first stable one wins.
    feasible.sort_by(|a, b| b.gm.db.total_cmp(&a.gm.db));
    let best_any = feasible.first().map(|c| c.gm.db);
    let mut checked = 0;
    for c in feasible.iter().filter(|c| c.gm.db > 0.0) {
        let controller = Controller::FoPi {
            kp: sign * c.kp,
            ki: c.ki,
            lambda: c.lambda,
        };
        checked += 1;
        // A loop whose stability cannot be established is not a candidate.
        let stable =
            crate::stability::argument_principle(plant, &controller).is_ok_and(|ap| ap.stable);
        if stable {
            return Ok(AfopiDesign {
                controller,
                gain_margin_db: c.gm.db,
                phase_crossover: c.gm.at,
                required_lag_rad: theta,
                lambda_feasible_min,
                sweep,
            });
        }
        if checked >= MAX_STABILITY_CHECKS {
            break;
        }
    }
    Err(TuningError::NoStabilisingSolution {
        lambda_min: spec.lambda_min,
        lambda_max: spec.lambda_max,
        best_gm_db: best_any.unwrap_or(f64::NEG_INFINITY),
    })
}

/// One feasible λ of the sweep.
#[derive(Debug, Clone, Copy)]
struct Candidate {
    lambda: f64,
    kp: f64,
    ki: f64,
    gm: GainMargin,
}

/// Most candidates (best margin first) checked for closed-loop stability
/// before the design gives up.
const MAX_STABILITY_CHECKS: usize = 400;
