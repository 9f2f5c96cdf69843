//! Least-squares polish of an area-method model: Levenberg–Marquardt on the
//! SSE of eq. 6 over all parameters at once (gain, dead time and the time
//! constants), started from the best area estimate. A record without
//! pre-step samples has no measured baseline: its output offset is then a
//! fifth (sixth) parameter of the same fit.

use super::model::StepModel;
use nalgebra::{DMatrix, DVector};

/// Unconstrained parameters: `[k, θ, ln τ]` or `[k, θ, ln ωn, ln ζ]`.
fn to_params(m: &StepModel) -> Vec<f64> {
    match *m {
        StepModel::Fopdt { k, tau, delay } => vec![k, delay, tau.ln()],
        StepModel::Sopdt { k, wn, zeta, delay } => vec![k, delay, wn.ln(), zeta.ln()],
    }
}

fn from_params(like: &StepModel, p: &[f64], theta_max: f64) -> StepModel {
    let delay = p[1].clamp(0.0, theta_max);
    match like {
        StepModel::Fopdt { .. } => StepModel::Fopdt {
            k: p[0],
            tau: p[2].exp(),
            delay,
        },
        StepModel::Sopdt { .. } => StepModel::Sopdt {
            k: p[0],
            wn: p[2].exp(),
            zeta: p[3].exp(),
            delay,
        },
    }
}

/// Model parameters plus the offset, at most.
const MAX_PARAMS: usize = 5;

fn fill(m: &StepModel, t: &[f64], uniform: Option<f64>, out: &mut [f64]) {
    m.for_each_response(t, uniform, |i, v| out[i] = v);
}

/// A fitted model and the output offset it sits on (0 unless fitted).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Fit {
    pub model: StepModel,
    pub offset: f64,
}

impl Fit {
    /// SSE of `offset + model` against `y`.
    pub fn sse(&self, t: &[f64], y: &[f64], uniform: Option<f64>) -> f64 {
        let mut sse = 0.0;
        self.model.for_each_response(t, uniform, |i, m| {
            let r = y[i] - self.offset - m;
            sse += r * r;
        });
        sse
    }
}

/// Levenberg–Marquardt from `seed` (at most `iterations` steps); never
/// returns a worse fit than the seed. The dead time stays in `[0, theta_max]`;
/// with `fit_offset` the output offset is fitted too (seeded by `seed.offset`).
pub(crate) fn least_squares(
    seed: &Fit,
    t: &[f64],
    y: &[f64],
    uniform: Option<f64>,
    theta_max: f64,
    iterations: usize,
    fit_offset: bool,
) -> Fit {
    let n = t.len();
    let like = &seed.model;
    let mut p = to_params(like);
    p[1] = p[1].clamp(0.0, theta_max);
    let nm = p.len();
    if fit_offset {
        p.push(seed.offset);
    }
    let np = p.len();
    let at = |p: &[f64]| Fit {
        model: from_params(like, &p[..nm], theta_max),
        offset: if fit_offset { p[nm] } else { seed.offset },
    };
    let mut fit = at(&p);
    let mut sse = fit.sse(t, y, uniform);
    let mut lambda = 1e-3;
    let mut base = vec![0.0; n];
    let mut probe = vec![0.0; n];
    // Row-major Jacobian, one fixed-size row per sample (np <= MAX_PARAMS).
    let mut jac = vec![[0.0; MAX_PARAMS]; n];
    let scale = t[n - 1].max(f64::MIN_POSITIVE);
    for _ in 0..iterations {
        fill(&fit.model, t, uniform, &mut base);
        // The response is linear in the gain and in the offset: those two
        // columns are exact; the others by forward differences.
        let k = p[0];
        for (row, b) in jac.iter_mut().zip(&base) {
            row[0] = if k != 0.0 { b / k } else { 0.0 };
            if fit_offset {
                row[nm] = 1.0;
            }
        }
        for j in 1..nm {
            let h = if j == 1 { 1e-7 * scale } else { 1e-7 };
            let mut q = p.clone();
            // One-sided difference pointing into the dead-time box.
            let h = if j == 1 && q[1] + h > theta_max {
                -h
            } else {
                h
            };
            q[j] += h;
            fill(
                &from_params(like, &q[..nm], theta_max),
                t,
                uniform,
                &mut probe,
            );
            for ((row, v), b) in jac.iter_mut().zip(&probe).zip(&base) {
                row[j] = (v - b) / h;
            }
        }
        // JᵀJ (upper triangle, mirrored) and Jᵀr in one pass over the samples.
        let mut jtj = DMatrix::<f64>::zeros(np, np);
        let mut jtr = DVector::<f64>::zeros(np);
        let mut upper = [[0.0; MAX_PARAMS]; MAX_PARAMS];
        let mut grad = [0.0; MAX_PARAMS];
        for ((row, yi), bi) in jac.iter().zip(y).zip(&base) {
            let r = yi - fit.offset - bi;
            for a in 0..np {
                grad[a] += row[a] * r;
                for b in a..np {
                    upper[a][b] += row[a] * row[b];
                }
            }
        }
        for a in 0..np {
            jtr[a] = grad[a];
            for b in a..np {
                jtj[(a, b)] = upper[a][b];
                jtj[(b, a)] = upper[a][b];
            }
        }
        let mut improved = false;
        while lambda < 1e12 {
            let mut a = jtj.clone();
            for d in 0..np {
                a[(d, d)] += lambda * jtj[(d, d)].max(1e-300);
            }
            let Some(step) = a.cholesky().map(|c| c.solve(&jtr)) else {
                lambda *= 10.0;
                continue;
            };
            let mut q: Vec<f64> = p.iter().zip(step.iter()).map(|(a, b)| a + b).collect();
            // Projected step: the dead time stays in its box, so its column never vanishes.
            q[1] = q[1].clamp(0.0, theta_max);
            let candidate = at(&q);
            let s = candidate.sse(t, y, uniform);
            if s.is_finite() && s < sse {
                let gain = (sse - s) / sse.max(f64::MIN_POSITIVE);
                p = q;
                fit = candidate;
                sse = s;
                lambda = (lambda / 3.0).max(1e-12);
                improved = gain > 1e-9;
                break;
            }
            lambda *= 4.0;
        }
        if !improved {
            break;
        }
    }
    fit
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_a_perturbed_sopdt_exactly() {
        let truth = StepModel::Sopdt {
            k: 2.0,
            wn: 1.5,
            zeta: 0.45,
            delay: 0.3,
        };
        let h = 0.01;
        let t: Vec<f64> = (0..2000).map(|i| f64::from(i) * h).collect();
        let y: Vec<f64> = t.iter().map(|&v| truth.response(v)).collect();
        let seed = StepModel::Sopdt {
            k: 2.1,
            wn: 1.2,
            zeta: 0.6,
            delay: 0.2,
        };
        let seed = Fit {
            model: seed,
            offset: 0.0,
        };
        let got = least_squares(&seed, &t, &y, Some(h), 2.0, 100, false).model;
        let StepModel::Sopdt { k, wn, zeta, delay } = got else {
            panic!("order")
        };
        assert!((k - 2.0).abs() < 1e-6 && (wn - 1.5).abs() < 1e-6, "{got:?}");
        assert!(
            (zeta - 0.45).abs() < 1e-6 && (delay - 0.3).abs() < 1e-6,
            "{got:?}"
        );
    }

    #[test]
    fn fits_the_offset_of_a_record_without_a_baseline() {
        let truth = StepModel::Fopdt {
            k: 1.0,
            tau: 2.0,
            delay: 1.0,
        };
        let h = 0.05;
        let t: Vec<f64> = (0..600).map(|i| f64::from(i) * h).collect();
        let y: Vec<f64> = t.iter().map(|&v| 0.07 + truth.response(v)).collect();
        let seed = Fit {
            model: StepModel::Fopdt {
                k: 0.9,
                tau: 1.5,
                delay: 0.8,
            },
            offset: 0.0,
        };
        let got = least_squares(&seed, &t, &y, Some(h), 3.0, 100, true);
        assert!((got.offset - 0.07).abs() < 1e-6, "{got:?}");
        let StepModel::Fopdt { k, tau, delay } = got.model else {
            panic!("order")
        };
        assert!(
            (k - 1.0).abs() < 1e-6 && (tau - 2.0).abs() < 1e-6,
            "{got:?}"
        );
        assert!((delay - 1.0).abs() < 1e-6, "{got:?}");
    }
}
