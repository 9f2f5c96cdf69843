//! The two model structures of the identification (afopi eq. 1 and 5) and
//! their exact step responses, evaluated fast on uniformly sampled records.

use crate::plant::PlantSpec;
use serde::Serialize;

/// Model order chosen by the identification.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Order {
    /// First order plus dead time.
    Fopdt,
    /// Second order plus dead time.
    Sopdt,
}

/// An identified step-response model (afopi eq. 1 with eq. 5).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum StepModel {
    /// `k e^{-delay s} / (tau s + 1)`.
    Fopdt {
        /// Static gain (output units per input unit).
        k: f64,
        /// Time constant (s).
        tau: f64,
        /// Dead time (s).
        delay: f64,
    },
    /// `k wn² e^{-delay s} / (s² + 2 zeta wn s + wn²)` (afopi eq. 5).
    Sopdt {
        /// Static gain.
        k: f64,
        /// Natural frequency (rad/s).
        wn: f64,
        /// Damping ratio.
        zeta: f64,
        /// Dead time (s).
        delay: f64,
    },
}

impl StepModel {
    /// Model order.
    pub fn order(&self) -> Order {
        match self {
            StepModel::Fopdt { .. } => Order::Fopdt,
            StepModel::Sopdt { .. } => Order::Sopdt,
        }
    }

    /// Static gain.
    pub fn gain(&self) -> f64 {
        match *self {
            StepModel::Fopdt { k, .. } | StepModel::Sopdt { k, .. } => k,
        }
    }

    /// Dead time (s).
    pub fn delay(&self) -> f64 {
        match *self {
            StepModel::Fopdt { delay, .. } | StepModel::Sopdt { delay, .. } => delay,
        }
    }

    /// Time constants `(tau1, tau2)` of an overdamped SOPDT (`zeta >= 1`), `tau1 >= tau2`.
    pub fn time_constants(&self) -> Option<(f64, f64)> {
        match *self {
            StepModel::Sopdt { wn, zeta, .. } if zeta >= 1.0 => {
                let r = (zeta * zeta - 1.0).sqrt();
                // tau2 from the product tau1·tau2 = 1/wn² avoids cancellation.
                let tau1 = (zeta + r) / wn;
                Some((tau1, 1.0 / (wn * wn * tau1)))
            }
            _ => None,
        }
    }

    /// The model as a plant file (`kind = "fopdt" | "sopdt"`), ready for
    /// `fractune design`: overdamped SOPDT as `tau1, tau2`, underdamped as `wn, zeta`.
    pub fn plant_spec(&self) -> PlantSpec {
        match *self {
            StepModel::Fopdt { k, tau, delay } => PlantSpec::Fopdt { k, tau, delay },
            StepModel::Sopdt { k, wn, zeta, delay } => match self.time_constants() {
                Some((tau1, tau2)) => PlantSpec::Sopdt {
                    k,
                    tau1: Some(tau1),
                    tau2: Some(tau2),
                    wn: None,
                    zeta: None,
                    delay,
                },
                None => PlantSpec::Sopdt {
                    k,
                    tau1: None,
                    tau2: None,
                    wn: Some(wn),
                    zeta: Some(zeta),
                    delay,
                },
            },
        }
    }

    /// Unit-step response at time `t` after the step.
    pub fn response(&self, t: f64) -> f64 {
        let s = t - self.delay();
        if s <= 0.0 {
            return 0.0;
        }
        match *self {
            StepModel::Fopdt { k, tau, .. } => -k * (-s / tau).exp_m1(),
            StepModel::Sopdt { k, wn, zeta, .. } => {
                let sigma = zeta * wn;
                let (ec, es) = decayed_cs(sigma, sigma * sigma - wn * wn, s);
                k * (1.0 - ec - sigma * es)
            }
        }
    }

    /// Calls `f(i, m_i)` with the unit-step response at each `t[i]` (times
    /// since the step, increasing). With `uniform = Some(h)` the samples are
    /// `h` apart and the response advances by an exact two-state transition
    /// (a few flops per sample instead of `exp`, `cos`, `sin`).
    pub fn for_each_response(
        &self,
        t: &[f64],
        uniform: Option<f64>,
        mut f: impl FnMut(usize, f64),
    ) {
        let delay = self.delay();
        let first = t.partition_point(|&ti| ti <= delay);
        for i in 0..first {
            f(i, 0.0);
        }
        let Some(&t0) = t.get(first) else { return };
        let Some(h) = uniform else {
            for (i, &ti) in t.iter().enumerate().skip(first) {
                f(i, self.response(ti));
            }
            return;
        };
        match *self {
            StepModel::Fopdt { k, tau, .. } => {
                let step = (-h / tau).exp();
                let mut e = (-(t0 - delay) / tau).exp();
                for i in first..t.len() {
                    f(i, k * (1.0 - e));
                    e *= step;
                }
            }
            StepModel::Sopdt { k, wn, zeta, .. } => {
                let sigma = zeta * wn;
                let q = sigma * sigma - wn * wn;
                let (ch, sh) = decayed_cs(sigma, q, h);
                let (mut c, mut s) = decayed_cs(sigma, q, t0 - delay);
                for i in first..t.len() {
                    f(i, k * (1.0 - c - sigma * s));
                    (c, s) = (ch * c + q * sh * s, sh * c + ch * s);
                }
            }
        }
    }

    /// Sum of squared errors against `y` (afopi eq. 6).
    pub fn sse(&self, t: &[f64], y: &[f64], uniform: Option<f64>) -> f64 {
        let mut sse = 0.0;
        self.for_each_response(t, uniform, |i, m| {
            let r = y[i] - m;
            sse += r * r;
        });
        sse
    }
}

/// `e^{-σt}·(c(t), s(t))` with `c = cosh(√q t)`, `s = sinh(√q t)/√q` (the
/// circular functions for `q < 0`, their limits `1, t` at `q = 0`): one form
/// for under-, critically and overdamped second-order responses, smooth in `ζ`
/// across 1 and free of overflow for long records.
fn decayed_cs(sigma: f64, q: f64, t: f64) -> (f64, f64) {
    let x = q * t * t;
    if x.abs() < 1e-8 {
        let e = (-sigma * t).exp();
        return (e * (1.0 + 0.5 * x), e * t * (1.0 + x / 6.0));
    }
    if q > 0.0 {
        let r = q.sqrt();
        let a = ((r - sigma) * t).exp();
        let b = (-(r + sigma) * t).exp();
        (0.5 * (a + b), 0.5 * (a - b) / r)
    } else {
        let w = (-q).sqrt();
        let e = (-sigma * t).exp();
        let (sin, cos) = (w * t).sin_cos();
        (e * cos, e * sin / w)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * (1.0 + b.abs())
    }

    #[test]
    fn responses_match_closed_forms() {
        // Overdamped: k(1 - (τ1 e^{-t/τ1} - τ2 e^{-t/τ2})/(τ1 - τ2)).
        let m = StepModel::Sopdt {
            k: 2.0,
            wn: 1.0 / (6f64).sqrt(),
            zeta: 5.0 / (2.0 * 6f64.sqrt()),
            delay: 0.5,
        };
        let (t1, t2) = m.time_constants().expect("overdamped");
        assert!(close(t1, 3.0, 1e-12) && close(t2, 2.0, 1e-12));
        for t in [0.6, 1.0, 4.0, 20.0] {
            let s = t - 0.5;
            let exact = 2.0 * (1.0 - (3.0 * (-s / 3.0_f64).exp() - 2.0 * (-s / 2.0_f64).exp()));
            assert!(close(m.response(t), exact, 1e-12), "{t}");
        }
        // Underdamped: 1 - e^{-σt}(cos ωd t + σ/ωd sin ωd t).
        let m = StepModel::Sopdt {
            k: 1.0,
            wn: 2.0,
            zeta: 0.3,
            delay: 0.0,
        };
        let (sg, wd): (f64, f64) = (0.6, 2.0 * (1.0f64 - 0.09).sqrt());
        for t in [0.1, 1.0, 7.0] {
            let exact = 1.0 - (-sg * t).exp() * ((wd * t).cos() + sg / wd * (wd * t).sin());
            assert!(close(m.response(t), exact, 1e-12), "{t}");
        }
        // Critically damped and its neighbours agree (smooth in ζ).
        let at = |zeta| {
            StepModel::Sopdt {
                k: 1.0,
                wn: 1.0,
                zeta,
                delay: 0.0,
            }
            .response(2.0)
        };
        let exact = 1.0 - (-2.0f64).exp() * 3.0;
        assert!(close(at(1.0), exact, 1e-12));
        assert!(close(at(1.0 + 1e-7), exact, 1e-6) && close(at(1.0 - 1e-7), exact, 1e-6));
    }

    #[test]
    fn uniform_fast_path_matches_direct_evaluation() {
        let h = 0.005;
        let t: Vec<f64> = (0..20_000).map(|i| i as f64 * h).collect();
        for m in [
            StepModel::Fopdt {
                k: -1.5,
                tau: 0.7,
                delay: 0.0123,
            },
            StepModel::Sopdt {
                k: 4.27,
                wn: 2.346,
                zeta: 0.17,
                delay: 0.8,
            },
            StepModel::Sopdt {
                k: 1.0,
                wn: 0.3,
                zeta: 40.0,
                delay: 0.0,
            },
        ] {
            let mut worst = 0.0f64;
            m.for_each_response(&t, Some(h), |i, v| {
                worst = worst.max((v - m.response(t[i])).abs());
            });
            assert!(worst < 1e-10 * m.gain().abs(), "{m:?}: {worst}");
        }
    }
}
