//! Stability of a linearised two-joint arm under per-joint FOPID control as
//! a commensurate-order system, and the paper's stepwise penalty (eq. 30,
//! Table 3) on its roots.
//!
//! With `λ = a/n`, `μ = c/n` and `v = s^{1/n}`, multiplying each joint's row
//! by `s^λ` turns `D s² + C s + K_g + diag(Kp + Ki s^{−λ} + Kd s^μ)` into a
//! polynomial matrix in `v`; the closed loop is stable iff every root of its
//! determinant satisfies Matignon's `|arg v| > π/(2n)` (errata: the paper's
//! `2π/bd` sector is not Matignon's bound).

use crate::error::Result;
use crate::poly::Polynomial;
use num_complex::Complex64;
use serde::Serialize;
use std::f64::consts::PI;

/// One joint's FOPID gains `Kp + Ki s^{−λ} + Kd s^μ`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct JointGains {
    /// Proportional gain.
    pub kp: f64,
    /// Integral gain.
    pub ki: f64,
    /// Derivative gain.
    pub kd: f64,
}

/// A linearised arm: inertia, damping and gravity stiffness at a pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinearArm {
    /// Inertia matrix.
    pub inertia: [[f64; 2]; 2],
    /// Viscous damping per joint.
    pub damping: [f64; 2],
    /// `∂G/∂β` per joint.
    pub stiffness: [f64; 2],
}

/// Penalty zones of Table 3.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Zones {
    /// `ψ = 1e5` inside the unstable sector, 1 outside.
    Two,
    /// `ψ = 1e10` inside, `1e3` up to `π/2` beyond the bound, 1 further out.
    Three,
}

fn monomial(coef: f64, power: usize) -> Vec<f64> {
    let mut p = vec![0.0; power + 1];
    p[power] = coef;
    p
}

fn add(a: &[f64], b: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; a.len().max(b.len())];
    for (i, v) in a.iter().enumerate() {
        out[i] += v;
    }
    for (i, v) in b.iter().enumerate() {
        out[i] += v;
    }
    out
}

/// Roots in `v = s^{1/n}` of the closed-loop determinant, for `λ = a/n`, `μ = c/n`.
pub fn closed_loop_roots(
    arm: &LinearArm,
    gains: [JointGains; 2],
    a: usize,
    c: usize,
    n: usize,
) -> Result<Vec<Complex64>> {
    let entry = |k: usize| {
        let g = gains[k];
        [
            monomial(arm.inertia[k][k], 2 * n + a),
            monomial(arm.damping[k], n + a),
            monomial(arm.stiffness[k] + g.kp, a),
            monomial(g.ki, 0),
            monomial(g.kd, a + c),
        ]
        .iter()
        .fold(vec![0.0], |acc, p| add(&acc, p))
    };
    let p11 = entry(0);
    let p22 = entry(1);
    let off = arm.inertia[0][1] * arm.inertia[1][0];
    let cross = monomial(off, 2 * (2 * n + a));
    let det = add(
        &crate::poly::convolve(&p11, &p22),
        &cross.iter().map(|v| -v).collect::<Vec<_>>(),
    );
    // Scale v so the coefficients balance (roots of similar size, better conditioned).
    let deg = det.iter().rposition(|c| *c != 0.0).unwrap_or(0);
    let rho = if deg > 0 && det[0] != 0.0 {
        (det[0].abs() / det[deg].abs()).powf(1.0 / deg as f64)
    } else {
        1.0
    };
    let scaled: Vec<f64> = det
        .iter()
        .enumerate()
        .map(|(k, c)| c * rho.powi(k as i32))
        .collect();
    Ok(Polynomial::from_ascending(scaled)
        .roots()?
        .into_iter()
        .map(|r| r * rho)
        .collect())
}

/// The stepwise penalty of eq. 30 with Matignon's bound `π/(2n)`:
/// `Σ ψ(|arg v|)·(bound − |arg v|)` over the roots with `Im v ≥ 0`.
pub fn penalty(roots: &[Complex64], n: usize, zones: Zones) -> f64 {
    let bound = PI / (2.0 * n as f64);
    roots
        .iter()
        .filter(|r| r.im >= 0.0)
        .map(|r| {
            let phi = r.arg().abs();
            let psi = match zones {
                Zones::Two if phi <= bound => 1e5,
                Zones::Two => 1.0,
                Zones::Three if phi <= bound => 1e10,
                Zones::Three if phi <= 0.5 * PI + bound => 1e3,
                Zones::Three => 1.0,
            };
            psi * (bound - phi)
        })
        .sum()
}

/// Matignon's margin: `min |arg v| − π/(2n)` (positive: stable).
pub fn margin(roots: &[Complex64], n: usize) -> f64 {
    let bound = PI / (2.0 * n as f64);
    roots
        .iter()
        .map(|r| r.arg().abs() - bound)
        .fold(f64::INFINITY, f64::min)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integer_pid_on_decoupled_unit_masses_matches_routh() {
        // s³ + Kd s² + Kp s + Ki per joint (n = 1, λ = μ = 1): stable iff Kd·Kp > Ki.
        let arm = LinearArm {
            inertia: [[1.0, 0.0], [0.0, 1.0]],
            damping: [0.0, 0.0],
            stiffness: [0.0, 0.0],
        };
        let g = |kp, ki, kd| JointGains { kp, ki, kd };
        let stable =
            closed_loop_roots(&arm, [g(4.0, 2.0, 3.0), g(4.0, 2.0, 3.0)], 1, 1, 1).expect("roots");
        assert!(margin(&stable, 1) > 0.0);
        let unstable =
            closed_loop_roots(&arm, [g(1.0, 5.0, 1.0), g(4.0, 2.0, 3.0)], 1, 1, 1).expect("roots");
        assert!(margin(&unstable, 1) < 0.0);
        assert!(penalty(&unstable, 1, Zones::Two) > penalty(&stable, 1, Zones::Two) + 1e4);
        assert_eq!(stable.len(), 6);
    }
}
