//! The two-link arm benchmark of the multilink-robot paper: the trajectory
//! (500, 320) mm → (200, 600) mm in 1 s, per-joint FOPID (or integer PID)
//! control of the simulated arm, and the optimisation cost (Table 3 penalty
//! on the commensurate-order roots at the start and end poses, plus tracking).

use anyhow::{Result, anyhow};
use fractune_drivers::sim::arm::{ArmParameters, TwoLinkArm};
use fractune_tuning::Controller;
use fractune_tuning::discrete::{DiscreteCoefficients, DiscreteState, DiscretizeSpec, discretize};
use fractune_tuning::optimize::commensurate::{self, JointGains, LinearArm, Zones};
use serde::Serialize;

/// Start and end of the paper's trajectory (m).
pub const START: [f64; 2] = [0.5, 0.32];
/// End of the trajectory (m).
pub const END: [f64; 2] = [0.2, 0.6];
/// Duration of the move (s).
pub const MOVE_TIME: f64 = 1.0;
/// Simulated time: the move plus settling (s).
pub const RUN_TIME: f64 = 1.5;
/// Control period (s).
pub const TS: f64 = 0.001;
/// Joint torque limit (N·m).
pub const TORQUE_LIMIT: f64 = 500.0;
/// The fractional designs are run as Oustaloup of this order on the
/// fractional remainder (the integer part of `s^-λ` kept as an integrator)…
pub const DISCRETE_ORDER: usize = 4;
/// …and Tustin pre-warped at this frequency (rad/s).
pub const DISCRETE_WC: f64 = 20.0;
/// Commensurate denominator: λ and μ are multiples of 1/N_GRID.
pub const N_GRID: usize = 10;
const ELBOW: f64 = 1.0;

/// The planned gripper position: a straight line with a quintic time law.
pub fn planned(t: f64) -> [f64; 2] {
    let s = (t / MOVE_TIME).clamp(0.0, 1.0);
    let k = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s);
    [
        START[0] + k * (END[0] - START[0]),
        START[1] + k * (END[1] - START[1]),
    ]
}

/// The joint angles of the planned move at `t` (s from its start).
pub fn joints_at(p: &ArmParameters, t: f64) -> Result<[f64; 2]> {
    let target = planned(t);
    p.inverse(target, ELBOW)
        .ok_or_else(|| anyhow!("trajectory out of reach at t = {t}"))
}

/// The task-space error (m) of joint angles `beta` against `reference`.
pub fn task_error(p: &ArmParameters, reference: [f64; 2], beta: [f64; 2]) -> [f64; 2] {
    let (r, b) = (p.forward(reference), p.forward(beta));
    [b[0] - r[0], b[1] - r[1]]
}

/// A joint controller the arm loop runs.
#[derive(Debug, Clone)]
enum Joint {
    Fractional(DiscreteCoefficients, DiscreteState),
    Integer {
        kp: f64,
        ki: f64,
        kd: f64,
        integral: f64,
        deriv: f64,
        last: f64,
    },
}

impl Joint {
    fn output(&mut self, e: f64) -> f64 {
        match self {
            Joint::Fractional(c, s) => c.process(s, e),
            Joint::Integer {
                kp,
                ki,
                kd,
                integral,
                deriv,
                last,
            } => {
                // Backward-Euler integral, derivative filtered at 5 ms.
                let tf = 0.005;
                *integral += e * TS;
                *deriv = (tf * *deriv + (e - *last)) / (tf + TS);
                *last = e;
                (*kp * e + *ki * *integral + *kd * *deriv).clamp(-TORQUE_LIMIT, TORQUE_LIMIT)
            }
        }
    }
}

/// A controller design for both joints.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ArmDesign {
    /// Per-joint gains.
    pub joints: [JointGains; 2],
    /// Integral order (1 for the integer PID).
    pub lambda: f64,
    /// Derivative order (1 for the integer PID).
    pub mu: f64,
}

impl ArmDesign {
    fn is_integer(&self) -> bool {
        self.lambda == 1.0 && self.mu == 1.0
    }
}

/// Tracking performance of a run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Tracking {
    /// Mean squared error in x (m²).
    pub mse_x: f64,
    /// Mean squared error in y (m²).
    pub mse_y: f64,
    /// Largest position error (m).
    pub max_error: f64,
}

fn joints(design: &ArmDesign, hold: [f64; 2]) -> Result<[Joint; 2]> {
    let make = |k: usize| -> Result<Joint> {
        let g = design.joints[k];
        if design.is_integer() {
            return Ok(Joint::Integer {
                kp: g.kp,
                ki: g.ki,
                kd: g.kd,
                integral: if g.ki != 0.0 { hold[k] / g.ki } else { 0.0 },
                deriv: 0.0,
                last: 0.0,
            });
        }
        let c = Controller::FoPid {
            kp: g.kp,
            ki: g.ki / g.kp,
            lambda: design.lambda,
            kd: g.kd / g.kp,
            mu: design.mu,
        };
        let d = discretize(
            &c,
            &DiscretizeSpec::oustaloup(TS, DISCRETE_WC, DISCRETE_ORDER),
        )?;
        let coeffs = DiscreteCoefficients::new(d.sections, TS, -TORQUE_LIMIT, TORQUE_LIMIT)?;
        // Bumpless start: the controller already holds the arm against gravity.
        let state = coeffs.bumpless_state(hold[k], 0.0);
        Ok(Joint::Fractional(coeffs, state))
    };
    Ok([make(0)?, make(1)?])
}

/// Simulates the move; `None` if the arm runs away.
pub fn track(p: &ArmParameters, design: &ArmDesign) -> Result<Option<Tracking>> {
    let start = p
        .inverse(START, ELBOW)
        .ok_or_else(|| anyhow!("start out of reach"))?;
    let mut arm = TwoLinkArm::at_rest(*p, start);
    let mut ctl = joints(design, p.gravity(start))?;
    let steps = (RUN_TIME / TS).round() as usize;
    let (mut sx, mut sy, mut worst) = (0.0, 0.0, 0.0f64);
    for k in 0..=steps {
        let t = k as f64 * TS;
        let target = planned(t);
        let want = p
            .inverse(target, ELBOW)
            .ok_or_else(|| anyhow!("trajectory out of reach at t = {t}"))?;
        let at = arm.position();
        let (ex, ey) = (at[0] - target[0], at[1] - target[1]);
        sx += ex * ex;
        sy += ey * ey;
        worst = worst.max((ex * ex + ey * ey).sqrt());
        if !worst.is_finite() || worst > 1.0 {
            return Ok(None);
        }
        let tau = [
            ctl[0].output(want[0] - arm.beta[0]),
            ctl[1].output(want[1] - arm.beta[1]),
        ];
        arm.step(tau, TS, 2);
    }
    let n = (steps + 1) as f64;
    Ok(Some(Tracking {
        mse_x: sx / n,
        mse_y: sy / n,
        max_error: worst,
    }))
}

/// Linearisations at the start and end poses.
pub fn poses(p: &ArmParameters) -> Vec<LinearArm> {
    [START, END]
        .iter()
        .filter_map(|&q| p.inverse(q, ELBOW))
        .map(|b| LinearArm {
            inertia: p.inertia(b),
            damping: p.damping,
            stiffness: p.gravity_stiffness(b),
        })
        .collect()
}

/// Matignon margin (rad) and the Table 3 penalty of a design over the poses.
pub fn stability(p: &ArmParameters, design: &ArmDesign, zones: Zones) -> Result<(f64, f64, usize)> {
    let (n, a, c) = if design.is_integer() {
        (1, 1, 1)
    } else {
        let n = N_GRID;
        (
            n,
            (design.lambda * n as f64).round() as usize,
            (design.mu * n as f64).round() as usize,
        )
    };
    let (mut margin, mut penalty, mut count) = (f64::INFINITY, 0.0, 0);
    for arm in poses(p) {
        let roots = commensurate::closed_loop_roots(&arm, design.joints, a, c, n)?;
        margin = margin.min(commensurate::margin(&roots, n));
        penalty += commensurate::penalty(&roots, n, zones);
        count += roots.len();
    }
    Ok((margin, penalty, count))
}

/// Cost: mean Table 3 penalty per root plus 1e6 × (MSE x + MSE y).
pub fn cost(p: &ArmParameters, design: &ArmDesign, zones: Zones) -> f64 {
    let Ok((_, penalty, count)) = stability(p, design, zones) else {
        return f64::INFINITY;
    };
    match track(p, design) {
        Ok(Some(t)) => penalty / count.max(1) as f64 + 1e6 * (t.mse_x + t.mse_y),
        _ => f64::INFINITY,
    }
}

/// Per-joint gains from an optimiser point `[Kp1, Kp2, Ki1, Ki2, Kd1, Kd2, …]`.
fn gains(x: &[f64]) -> [JointGains; 2] {
    [0, 1].map(|k| JointGains {
        kp: x[k],
        ki: x[2 + k],
        kd: x[4 + k],
    })
}

/// A fractional design from an optimiser point `[Kp1, Kp2, Ki1, Ki2, Kd1, Kd2, λ, μ]`,
/// orders rounded to the 1/N_GRID grid.
pub fn fractional(x: &[f64]) -> ArmDesign {
    let grid = |v: f64| (v * N_GRID as f64).round().clamp(1.0, (N_GRID - 1) as f64) / N_GRID as f64;
    ArmDesign {
        joints: gains(x),
        lambda: grid(x[6]),
        mu: grid(x[7]),
    }
}

/// An integer PID design from `[Kp1, Kp2, Ki1, Ki2, Kd1, Kd2]`.
pub fn integer(x: &[f64]) -> ArmDesign {
    ArmDesign {
        joints: gains(x),
        lambda: 1.0,
        mu: 1.0,
    }
}

/// Search box of the gains (torque-level, N·m per rad): Kp ∈ [10, 5000],
/// Ki ∈ [1, 5000], Kd ∈ [0, 200]. (The paper's gains act on motor voltages
/// through a gear and are not comparable.)
pub const GAIN_BOUNDS: [[f64; 2]; 6] = [
    [10.0, 5000.0],
    [10.0, 5000.0],
    [1.0, 5000.0],
    [1.0, 5000.0],
    [0.0, 200.0],
    [0.0, 200.0],
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_trajectory_is_reachable_and_smooth() {
        let p = ArmParameters::default();
        assert_eq!(planned(0.0), START);
        assert_eq!(planned(2.0), END);
        let mid = planned(0.5);
        assert!((mid[0] - 0.35).abs() < 1e-12 && (mid[1] - 0.46).abs() < 1e-12);
        for k in 0..=100 {
            assert!(p.inverse(planned(f64::from(k) / 100.0), ELBOW).is_some());
        }
    }

    #[test]
    fn a_stiff_pd_like_design_tracks_and_a_weak_one_does_not() {
        let p = ArmParameters::default();
        let good = integer(&[3000.0, 2000.0, 3000.0, 2000.0, 100.0, 50.0]);
        let t = track(&p, &good).expect("sim").expect("tracks");
        assert!(t.max_error < 0.01, "{t:?}");
        let (margin, _, _) = stability(&p, &good, Zones::Two).expect("roots");
        assert!(margin > 0.0, "{margin}");
        assert!(cost(&p, &good, Zones::Two).is_finite());
        let weak = integer(&[1.0, 1.0, 0.1, 0.1, 0.0, 0.0]);
        assert!(
            track(&p, &weak)
                .expect("sim")
                .is_none_or(|t| t.max_error > 0.05)
        );
    }
}
