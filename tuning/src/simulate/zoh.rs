//! Exact zero-order-hold discretisation of `N(s)/D(s)·e^{-τs}`, including a
//! dead time that is not a multiple of the sampling period (the modified
//! z-transform in state-space form, Åström & Wittenmark §7.5).

use crate::error::{Result, TuningError, positive};
use crate::plant::Plant;
use nalgebra::{DMatrix, DVector};

/// A plant sampled with a zero-order hold, ready to step.
///
/// With `τ = (d − 1)·Ts + τ'`, `0 < τ' ≤ Ts`:
/// `x[k+1] = Φ x[k] + Γ0 u[k−d+1] + Γ1 u[k−d]`, `y[k] = C x[k] + D u[k−d]`,
/// `Φ = e^{A Ts}`, `Γ0 = ∫_0^{Ts−τ'} e^{As} ds B`, `Γ1 = e^{A(Ts−τ')} ∫_0^{τ'} e^{As} ds B`.
#[derive(Debug, Clone)]
pub struct ZohPlant {
    phi: DMatrix<f64>,
    gamma0: DVector<f64>,
    gamma1: DVector<f64>,
    c: DVector<f64>,
    d: f64,
    /// Whole samples of delay `d` (0 when the plant has no dead time).
    delay_samples: usize,
    x: DVector<f64>,
    next: DVector<f64>,
    /// Past inputs, newest first: `u[k], u[k−1], …, u[k−d]`.
    history: Vec<f64>,
    ts: f64,
}

/// `(e^{At}, ∫_0^t e^{As} ds · B)` from one exponential of `[[A, B], [0, 0]]·t`.
fn exp_and_integral(a: &DMatrix<f64>, b: &DVector<f64>, t: f64) -> (DMatrix<f64>, DVector<f64>) {
    let n = a.nrows();
    let mut m = DMatrix::zeros(n + 1, n + 1);
    m.view_mut((0, 0), (n, n)).copy_from(&(a * t));
    m.view_mut((0, n), (n, 1)).copy_from(&(b * t));
    let e = m.exp();
    (
        e.view((0, 0), (n, n)).into_owned(),
        e.view((0, n), (n, 1)).column(0).into_owned(),
    )
}

impl ZohPlant {
    /// Samples `plant` at period `ts` (controllable canonical realisation).
    ///
    /// # Errors
    /// An improper plant (numerator degree above the denominator's) or a
    /// non-positive `ts`.
    pub fn new(plant: &Plant, ts: f64) -> Result<Self> {
        positive("ts", ts)?;
        // Ascending coefficients; make the denominator monic.
        let den = plant.denominator().ascending();
        let num = plant.numerator().ascending();
        let n = den.len() - 1;
        if num.len() > den.len() {
            return Err(TuningError::Invalid {
                what: "plant",
                reason: "improper transfer function (numerator degree above denominator's) cannot be simulated".into(),
            });
        }
        let lead = den[n];
        // Descending, monic: s^n + a1 s^{n-1} + … + an ; numerator b0 s^n + … + bn.
        let a: Vec<f64> = (1..=n).map(|i| den[n - i] / lead).collect();
        let b: Vec<f64> = (0..=n)
            .map(|i| num.get(n - i).copied().unwrap_or(0.0) / lead)
            .collect();
        let d = b[0];
        let (am, bm, cm) = if n == 0 {
            (DMatrix::zeros(0, 0), DVector::zeros(0), DVector::zeros(0))
        } else {
            let mut am = DMatrix::zeros(n, n);
            for j in 0..n {
                am[(0, j)] = -a[j];
            }
            for i in 1..n {
                am[(i, i - 1)] = 1.0;
            }
            let mut bm = DVector::zeros(n);
            bm[0] = 1.0;
            let cm = DVector::from_fn(n, |i, _| b[i + 1] - d * a[i]);
            (am, bm, cm)
        };
        let tau = plant.delay();
        let (delay_samples, tau_frac) = if tau <= 0.0 {
            (0, 0.0)
        } else {
            let whole = (tau / ts).ceil();
            // τ = (d − 1)·Ts + τ', 0 < τ' ≤ Ts.
            let frac = tau - (whole - 1.0) * ts;
            (whole as usize, frac.clamp(0.0, ts))
        };
        let (phi, gamma0, gamma1) = if n == 0 {
            (DMatrix::zeros(0, 0), DVector::zeros(0), DVector::zeros(0))
        } else if delay_samples == 0 {
            let (phi, gamma) = exp_and_integral(&am, &bm, ts);
            (phi, gamma, DVector::zeros(n))
        } else {
            let (phi, _) = exp_and_integral(&am, &bm, ts);
            let (e_head, g0) = exp_and_integral(&am, &bm, ts - tau_frac);
            let (_, g_frac) = exp_and_integral(&am, &bm, tau_frac);
            (phi, g0, &e_head * g_frac)
        };
        for v in phi.iter().chain(gamma0.iter()).chain(gamma1.iter()) {
            if !v.is_finite() {
                return Err(TuningError::Numerical {
                    what: "zero-order-hold discretisation",
                    reason: "matrix exponential overflowed (plant too fast for this ts?)".into(),
                });
            }
        }
        Ok(ZohPlant {
            x: DVector::zeros(n),
            next: DVector::zeros(n),
            history: vec![0.0; delay_samples + 1],
            phi,
            gamma0,
            gamma1,
            c: cm,
            d,
            delay_samples,
            ts,
        })
    }

    /// Sampling period (s).
    pub fn ts(&self) -> f64 {
        self.ts
    }

    /// Output at the current sample, before this sample's input is applied
    /// (the feed-through of a delayed proper plant uses `u[k−d]`).
    pub fn output(&self) -> f64 {
        let feed = match self.delay_samples {
            0 => 0.0,
            d => self.d * self.history[d - 1],
        };
        self.c.dot(&self.x) + feed
    }

    /// Applies `u` over the next sample period and advances the state.
    pub fn step(&mut self, u: f64) {
        self.history.rotate_right(1);
        self.history[0] = u;
        let d = self.delay_samples;
        let (u0, u1) = if d == 0 {
            (u, 0.0)
        } else {
            (self.history[d - 1], self.history[d])
        };
        self.next.gemv(1.0, &self.phi, &self.x, 0.0);
        self.next.axpy(u0, &self.gamma0, 1.0);
        self.next.axpy(u1, &self.gamma1, 1.0);
        std::mem::swap(&mut self.x, &mut self.next);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fopdt_step_matches_the_exact_response_with_fractional_delay() {
        let (k, tau, delay, ts) = (2.0, 1.5, 0.37, 0.1);
        let p = Plant::fopdt(k, tau, delay).expect("plant");
        let mut z = ZohPlant::new(&p, ts).expect("zoh");
        for i in 0..100 {
            let t = i as f64 * ts;
            let exact = if t > delay {
                k * (1.0 - (-(t - delay) / tau).exp())
            } else {
                0.0
            };
            assert!(
                (z.output() - exact).abs() < 1e-12,
                "t = {t}: {} vs {exact}",
                z.output()
            );
            z.step(1.0);
        }
    }

    #[test]
    fn second_order_with_integrator_and_whole_sample_delay() {
        // 1/(s(s+1)) e^{-0.2 s}: step response t - 1 + e^{-t} after the delay.
        let p = Plant::tf(&[1.0], &[1.0, 1.0, 0.0], 0.2).expect("plant");
        let ts = 0.05;
        let mut z = ZohPlant::new(&p, ts).expect("zoh");
        for i in 0..200 {
            let t = i as f64 * ts;
            let s = t - 0.2;
            let exact = if s > 0.0 { s - 1.0 + (-s).exp() } else { 0.0 };
            assert!((z.output() - exact).abs() < 1e-10, "t = {t}");
            z.step(1.0);
        }
    }
}
