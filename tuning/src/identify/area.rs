//! The area methods of afopi section 2 (eq. 8-17): a model from the areas
//! between the gain line and the measured response, for one dead time.
//!
//! Areas integrate the piecewise-linear interpolant of the samples exactly
//! (prefix sums, so each dead time costs O(1) for the areas themselves).

use super::model::StepModel;
use crate::numeric::{golden_min, illinois};
use num_complex::Complex64;
use std::f64::consts::PI;

/// Exact integrals of a sampled response for one gain `k`.
pub(crate) struct Integrals<'a> {
    t: &'a [f64],
    y: &'a [f64],
    k: f64,
    /// `∫_{t0}^{t_i} y dt`.
    cum_y: Vec<f64>,
    /// `∫_{t0}^{t_i} |k - y| dt`.
    cum_abs: Vec<f64>,
}

/// `∫` over an interval of length `h` of `|e|` for `e` linear from `a` to `b`.
fn abs_linear(a: f64, b: f64, h: f64) -> f64 {
    if a * b >= 0.0 {
        0.5 * h * (a.abs() + b.abs())
    } else {
        0.5 * h * (a * a + b * b) / (a.abs() + b.abs())
    }
}

impl<'a> Integrals<'a> {
    pub fn new(t: &'a [f64], y: &'a [f64], k: f64) -> Self {
        let mut cum_y = Vec::with_capacity(t.len());
        let mut cum_abs = Vec::with_capacity(t.len());
        let (mut sy, mut sa) = (0.0, 0.0);
        cum_y.push(0.0);
        cum_abs.push(0.0);
        for i in 1..t.len() {
            let h = t[i] - t[i - 1];
            sy += 0.5 * h * (y[i] + y[i - 1]);
            sa += abs_linear(k - y[i - 1], k - y[i], h);
            cum_y.push(sy);
            cum_abs.push(sa);
        }
        Integrals {
            t,
            y,
            k,
            cum_y,
            cum_abs,
        }
    }

    /// Segment index `j` with `t[j] <= x` and the interpolated `y(x)`.
    fn locate(&self, x: f64) -> (usize, f64) {
        let n = self.t.len();
        let j = self.t.partition_point(|&ti| ti <= x).clamp(1, n - 1) - 1;
        let h = self.t[j + 1] - self.t[j];
        let w = ((x - self.t[j]) / h).clamp(0.0, 1.0);
        (j, self.y[j] + w * (self.y[j + 1] - self.y[j]))
    }

    /// `∫_{t0}^{x} y dt`.
    fn int_y(&self, x: f64) -> f64 {
        let (j, yx) = self.locate(x);
        self.cum_y[j] + 0.5 * (x - self.t[j]) * (self.y[j] + yx)
    }

    /// `∫_{t0}^{x} |k - y| dt`.
    fn int_abs(&self, x: f64) -> f64 {
        let (j, yx) = self.locate(x);
        self.cum_abs[j] + abs_linear(self.k - self.y[j], self.k - yx, x - self.t[j])
    }

    /// `A = ∫_θ^{T} (k - y) dt` (eq. 8-9).
    pub fn area(&self, theta: f64, horizon: f64) -> f64 {
        self.k * (horizon - theta) - (self.int_y(horizon) - self.int_y(theta))
    }

    /// `A̲ = ∫_θ^{T} |k - y| dt` (eq. 15).
    pub fn abs_area(&self, theta: f64, horizon: f64) -> f64 {
        self.int_abs(horizon) - self.int_abs(theta)
    }

    /// FOPDT from the area: `τ = A/K` (eq. 10 as corrected in the errata).
    pub fn fopdt(&self, theta: f64, horizon: f64) -> Option<StepModel> {
        let tau = self.area(theta, horizon) / self.k;
        (tau.is_finite() && tau > 0.0).then_some(StepModel::Fopdt {
            k: self.k,
            tau,
            delay: theta,
        })
    }

    /// Overdamped SOPDT (eq. 10-14): `τ = τ1 + τ2 = A/K`, the extremum `S`
    /// of `ℑ(t) = ∫(x - y)` at `T` (eq. 11-12), `ζ` from `F(ζ) = 0`, `ωn = 2ζ/τ`.
    pub fn sopdt_overdamped(&self, theta: f64, horizon: f64) -> Option<StepModel> {
        let a = self.area(theta, horizon);
        let tau = a / self.k;
        if !(tau.is_finite() && tau > 0.0) {
            return None;
        }
        let int_theta = self.int_y(theta);
        let (mut s_best, mut t_best) = (0.0f64, 0.0);
        for (i, &ti) in self.t.iter().enumerate() {
            if ti <= theta {
                continue;
            }
            if ti > horizon {
                break;
            }
            let s = ti - theta;
            let inner = self.k * s - (self.cum_y[i] - int_theta);
            let first_order = -self.k * tau * (-s / tau).exp_m1();
            let im = inner - first_order;
            if im.abs() > s_best.abs() {
                s_best = im;
                t_best = s;
            }
        }
        if t_best <= 0.0 || s_best <= 0.0 {
            return None;
        }
        let ratio = s_best / a;
        let alpha = t_best / tau;
        let f = |zeta: f64| ratio - overdamped_area_ratio(zeta, alpha);
        // Scan ζ on a log grid (eq. 13 for ζ < 1, eq. 14 above), root by Illinois.
        let grid: Vec<f64> = (0..=120)
            .map(|i| 0.5 * 100f64.powf(f64::from(i) / 120.0))
            .filter(|z| (z - 1.0).abs() > 1e-9)
            .collect();
        let values: Vec<f64> = grid.iter().map(|&z| f(z)).collect();
        let zeta = grid
            .windows(2)
            .zip(values.windows(2))
            .find(|(_, v)| v[0].is_finite() && v[1].is_finite() && v[0] * v[1] <= 0.0)
            .map(|(z, _)| illinois(f, z[0], z[1], 1e-12))
            .or_else(|| {
                let (i, _) = values
                    .iter()
                    .enumerate()
                    .filter(|(_, v)| v.is_finite())
                    .min_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))?;
                Some(grid[i])
            })?;
        Some(StepModel::Sopdt {
            k: self.k,
            wn: 2.0 * zeta / tau,
            zeta,
            delay: theta,
        })
    }

    /// Underdamped SOPDT (eq. 15-17): `ζ* = argmin |A̲ - A̲(ζ)|` with
    /// `ωn = 2π/(Tp √(1-ζ²))`; `curve` is eq. 16 tabulated for this `Tp`.
    pub fn sopdt_underdamped(
        &self,
        curve: &UnderdampedCurve,
        theta: f64,
        horizon: f64,
    ) -> Option<StepModel> {
        let measured = self.abs_area(theta, horizon) / self.k;
        let tp = curve.tp;
        let f = |zeta: f64| measured - underdamped_abs_area(1.0, zeta, tp);
        let (i, _) = curve
            .area
            .iter()
            .map(|a| (measured - a).abs())
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(&b.1))?;
        let lo = curve.zeta[i.saturating_sub(1)];
        let hi = curve.zeta[(i + 1).min(curve.zeta.len() - 1)];
        // A sign change brackets the root (a few Illinois steps); otherwise the
        // nearest approach, by golden section.
        let zeta = if f(lo) * f(hi) <= 0.0 {
            illinois(f, lo, hi, 1e-12)
        } else {
            golden_min(|z| f(z).abs(), lo, hi, 1e-10)
        };
        let wn = 2.0 * PI / (tp * (1.0 - zeta * zeta).sqrt());
        (wn.is_finite() && zeta > 0.0).then_some(StepModel::Sopdt {
            k: self.k,
            wn,
            zeta,
            delay: theta,
        })
    }
}

/// Eq. 16 per unit gain on a ζ grid for one oscillation period `Tp`: the
/// curve every dead time of the sweep compares its measured area with.
pub(crate) struct UnderdampedCurve {
    tp: f64,
    zeta: Vec<f64>,
    area: Vec<f64>,
}

impl UnderdampedCurve {
    pub fn new(tp: f64) -> Self {
        let zeta: Vec<f64> = (1..200).map(|i| f64::from(i) / 200.0).collect();
        let area = zeta
            .iter()
            .map(|&z| underdamped_abs_area(1.0, z, tp))
            .collect();
        UnderdampedCurve { tp, zeta, area }
    }
}

/// `S/A` of a second-order model at `α = T/τ` (eq. 13 for `ζ < 1`, eq. 14
/// for `ζ > 1`; one complex expression covers both, `Z = (ζ - √(ζ²-1))²`).
pub(crate) fn overdamped_area_ratio(zeta: f64, alpha: f64) -> f64 {
    let root = Complex64::new(zeta * zeta - 1.0, 0.0).sqrt();
    let z = (Complex64::new(zeta, 0.0) - root).powi(2);
    let zi = z.inv();
    let term = |z: Complex64| (-alpha * z).exp() / (1.0 - z * z);
    ((-alpha).exp() * (1.0 - term(z) - term(zi))).re
}

/// `A̲ = ∫_0^∞ |K - y| dt` of an underdamped second-order step response with
/// oscillation period `tp` (eq. 16).
pub(crate) fn underdamped_abs_area(k: f64, zeta: f64, tp: f64) -> f64 {
    let wd_over_wn = (1.0 - zeta * zeta).sqrt();
    let wn = 2.0 * PI / (tp * wd_over_wn);
    let p = Complex64::new(-zeta * wn, wn * wd_over_wn);
    let pc = p.conj();
    let t1 = (zeta.asin() + 0.5 * PI) / (wn * wd_over_wn);
    let factor = (pc / p) / (pc - p);
    let bracket = -1.0 + 2.0 * (p * t1).exp() / (1.0 + (0.5 * p * tp).exp());
    2.0 * k * (factor * bracket).re
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Dense exact response of a second-order model.
    fn dense(m: &StepModel, t_end: f64, n: usize) -> (Vec<f64>, Vec<f64>) {
        let t: Vec<f64> = (0..n).map(|i| t_end * i as f64 / (n - 1) as f64).collect();
        let y = t.iter().map(|&v| m.response(v)).collect();
        (t, y)
    }

    #[test]
    fn eq_13_14_recover_zeta_from_exact_areas() {
        for zeta in [0.6, 0.8, 1.3, 2.5, 6.0] {
            let m = StepModel::Sopdt {
                k: 1.7,
                wn: 1.3,
                zeta,
                delay: 0.0,
            };
            let (t, y) = dense(&m, 400.0 / 1.3 * zeta.max(1.0), 400_001);
            let ints = Integrals::new(&t, &y, 1.7);
            let got = ints
                .sopdt_overdamped(0.0, *t.last().expect("non-empty"))
                .expect("model");
            let StepModel::Sopdt { wn, zeta: z, .. } = got else {
                panic!("order")
            };
            assert!((z - zeta).abs() < 2e-3 * zeta, "{zeta}: {z}");
            assert!((wn - 1.3).abs() < 2e-3 * 1.3, "{zeta}: {wn}");
        }
    }

    #[test]
    fn eq_16_is_the_absolute_area() {
        for zeta in [0.1, 0.3, 0.6] {
            let m = StepModel::Sopdt {
                k: 2.0,
                wn: 3.0,
                zeta,
                delay: 0.0,
            };
            let (t, y) = dense(&m, 200.0 / (zeta * 3.0), 400_001);
            let ints = Integrals::new(&t, &y, 2.0);
            let numeric = ints.abs_area(0.0, *t.last().expect("non-empty"));
            let tp = 2.0 * PI / (3.0 * (1.0 - zeta * zeta).sqrt());
            let closed = underdamped_abs_area(2.0, zeta, tp);
            assert!(
                (numeric - closed).abs() < 1e-5 * closed,
                "{zeta}: {numeric} vs {closed}"
            );
        }
    }

    #[test]
    fn fopdt_area_gives_tau() {
        let m = StepModel::Fopdt {
            k: 3.0,
            tau: 2.0,
            delay: 1.0,
        };
        let (t, y) = dense(&m, 60.0, 60_001);
        let got = Integrals::new(&t, &y, 3.0).fopdt(1.0, 60.0).expect("model");
        let StepModel::Fopdt { tau, .. } = got else {
            panic!("order")
        };
        assert!((tau - 2.0).abs() < 1e-6);
    }
}
