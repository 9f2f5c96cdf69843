//! Least-squares polish of an area-method model: Levenberg–Marquardt on the
//! SSE of eq. 6 over all parameters at once (gain, dead time and the time
//! constants), started from the best area estimate.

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

fn fill(m: &StepModel, t: &[f64], uniform: Option<f64>, out: &mut [f64]) {
    m.for_each_response(t, uniform, |i, v| out[i] = v);
}

/// Levenberg–Marquardt from `seed` (at most `iterations` steps); never
/// returns a worse fit than the seed. The dead time stays in `[0, theta_max]`.
pub(crate) fn least_squares(
    seed: &StepModel,
    t: &[f64],
    y: &[f64],
    uniform: Option<f64>,
    theta_max: f64,
    iterations: usize,
) -> StepModel {
    let n = t.len();
    let mut p = to_params(seed);
    p[1] = p[1].clamp(0.0, theta_max);
    let np = p.len();
    let mut model = from_params(seed, &p, theta_max);
    let mut sse = model.sse(t, y, uniform);
    let mut lambda = 1e-3;
    let mut base = vec![0.0; n];
    let mut cols = vec![vec![0.0; n]; np];
    let scale = t[n - 1].max(f64::MIN_POSITIVE);
    for _ in 0..iterations {
        fill(&model, t, uniform, &mut base);
        for (j, col) in cols.iter_mut().enumerate() {
            let h = match j {
                0 => 1e-7 * p[0].abs().max(1e-12),
                1 => 1e-7 * scale,
                _ => 1e-7,
            };
            let mut q = p.clone();
            // One-sided difference pointing into the dead-time box.
            let h = if j == 1 && q[1] + h > theta_max {
                -h
            } else {
                h
            };
            q[j] += h;
            fill(&from_params(seed, &q, theta_max), t, uniform, col);
            for (c, b) in col.iter_mut().zip(&base) {
                *c = (*c - b) / h;
            }
        }
        let jtj = DMatrix::from_fn(np, np, |a, b| {
            cols[a]
                .iter()
                .zip(&cols[b])
                .map(|(x, z)| x * z)
                .sum::<f64>()
        });
        let jtr = DVector::from_fn(np, |a, _| {
            cols[a]
                .iter()
                .zip(y.iter().zip(&base))
                .map(|(c, (yi, mi))| c * (yi - mi))
                .sum::<f64>()
        });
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
            let candidate = from_params(seed, &q, theta_max);
            let s = candidate.sse(t, y, uniform);
            if s.is_finite() && s < sse {
                let gain = (sse - s) / sse.max(f64::MIN_POSITIVE);
                p = q;
                model = candidate;
                sse = s;
                lambda = (lambda / 3.0).max(1e-12);
                improved = gain > 1e-10;
                break;
            }
            lambda *= 4.0;
        }
        if !improved {
            break;
        }
    }
    model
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
        let got = least_squares(&seed, &t, &y, Some(h), 2.0, 100);
        let StepModel::Sopdt { k, wn, zeta, delay } = got else {
            panic!("order")
        };
        assert!((k - 2.0).abs() < 1e-6 && (wn - 1.5).abs() < 1e-6, "{got:?}");
        assert!(
            (zeta - 0.45).abs() < 1e-6 && (delay - 0.3).abs() < 1e-6,
            "{got:?}"
        );
    }
}
