//! Stability of the linearised two-link arm under any two joint controllers,
//! the off-diagonal inertia coupling included (multilink paper eq. 13a at a
//! pose): the closed loop's characteristic function
//!
//! `Δ(s) = (D11 s² + c1 s + g1 + C1(s))·(D22 s² + c2 s + g2 + C2(s)) − D12 D21 s⁴`
//!
//! has no zero in the closed right half-plane (principal sheet) iff the arm
//! is stable there. [`commensurate`](super::commensurate) decides it from
//! the roots when both joints share orders on a grid `1/n`; this decides it
//! for any pair (different orders, an integer PID with its derivative filter,
//! Monje's PI^λD^μ) by the argument principle: the winding of `Δ` around 0
//! along the boundary of the half-annulus `ε ≤ |s| ≤ R`, `Re s ≥ 0`,
//! sampled until every step turns `arg Δ` by less than 0.3 rad, counts the
//! zeros inside. `Δ` has no pole there (the controllers' only singularity is
//! the branch point at 0, outside the contour).

use super::commensurate::LinearArm;
use crate::controller::Controller;
use crate::error::{Result, TuningError};
use num_complex::Complex64;
use serde::Serialize;
use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// What [`coupled_stability`] found.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CoupledStability {
    /// No zero of `Δ` in `Re s ≥ 0` (within `ε ≤ |s| ≤ R`).
    pub stable: bool,
    /// Zeros of `Δ` in the right half-plane.
    pub unstable_roots: u32,
    /// `min |Δ(jω)| / (|M11(jω) M22(jω)| + |D12 D21| ω⁴)` along the imaginary
    /// axis: how close the loop comes to a zero on it (1: far, 0: on it).
    pub distance: f64,
}

/// Inner and outer radius of the contour (rad/s): zeros of a joint loop lie
/// well inside.
const EPSILON: f64 = 1e-7;
const RADIUS: f64 = 1e7;
/// Largest turn of `arg Δ` between two samples.
const MAX_TURN: f64 = 0.3;

/// `C(s)` of a controller at a complex `s` with `Re s ≥ 0` (principal powers).
pub fn controller_at(c: &Controller, s: Complex64) -> Complex64 {
    match *c {
        Controller::FoPi { kp, ki, lambda } => (s.powf(-lambda) * ki + 1.0) * kp,
        Controller::FoPid {
            kp,
            ki,
            lambda,
            kd,
            mu,
        } => (s.powf(-lambda) * ki + s.powf(mu) * kd + 1.0) * kp,
        Controller::PiLambdaDMu {
            k_prime,
            x,
            lambda1,
            lambda,
            lambda2,
            mu,
        } => {
            ((s * lambda1 + 1.0).powf(lambda) * s.powf(-lambda))
                * ((s * lambda2 + 1.0) / (s * (x * lambda2) + 1.0)).powf(mu)
                * k_prime
        }
        Controller::Pid { kp, ki, kd, tf } => s.inv() * ki + s * kd / (s * tf + 1.0) + kp,
    }
}

/// The joint entries `M_kk(s)` and the coupling `D12 D21 s⁴`.
fn parts(arm: &LinearArm, c: [&Controller; 2], s: Complex64) -> (Complex64, Complex64, Complex64) {
    let entry = |k: usize| {
        s * s * arm.inertia[k][k] + s * arm.damping[k] + arm.stiffness[k] + controller_at(c[k], s)
    };
    let s2 = s * s;
    (
        entry(0),
        entry(1),
        s2 * s2 * (arm.inertia[0][1] * arm.inertia[1][0]),
    )
}

fn delta(arm: &LinearArm, c: [&Controller; 2], s: Complex64) -> Complex64 {
    let (a, b, x) = parts(arm, c, s);
    a * b - x
}

/// The winding of `Δ` along `path(t)`, `t ∈ [0, 1]`, in radians: consecutive
/// samples are bisected until each turns `arg Δ` by less than [`MAX_TURN`].
fn turn_along(
    arm: &LinearArm,
    c: [&Controller; 2],
    path: impl Fn(f64) -> Complex64,
    pieces: usize,
) -> Result<f64> {
    let at = |t: f64| delta(arm, c, path(t));
    let mut total = 0.0;
    let mut stack: Vec<(f64, Complex64, f64, Complex64)> = Vec::new();
    let mut prev = (0.0, at(0.0));
    for i in 1..=pieces {
        let t = i as f64 / pieces as f64;
        stack.push((prev.0, prev.1, t, at(t)));
        while let Some((ta, da, tb, db)) = stack.pop() {
            if !(da.is_finite() && db.is_finite()) || da == Complex64::new(0.0, 0.0) {
                return Err(TuningError::Numerical {
                    what: "coupled arm stability",
                    reason: format!("Δ(s) is not finite or zero at s = {}", path(ta)),
                });
            }
            let turn = (db / da).arg();
            if turn.abs() > MAX_TURN && tb - ta > 1e-13 {
                let tm = 0.5 * (ta + tb);
                let dm = at(tm);
                stack.push((tm, dm, tb, db));
                stack.push((ta, da, tm, dm));
                continue;
            }
            total += turn;
        }
        prev = (t, at(t));
    }
    Ok(total)
}

/// Whether the arm linearised at a pose (`arm`) is stable with joint 1
/// under `controllers[0]` and joint 2 under `controllers[1]`.
///
/// # Errors
/// [`TuningError::Numerical`] when `Δ` is not finite on the contour, or the
/// winding is not a whole number of turns (a zero on the imaginary axis
/// itself, where the loop is marginal at best).
pub fn coupled_stability(
    arm: &LinearArm,
    controllers: [&Controller; 2],
) -> Result<CoupledStability> {
    let (ln_e, ln_r) = (EPSILON.ln(), RADIUS.ln());
    let j = Complex64::new(0.0, 1.0);
    // Counter-clockwise around the right half of the annulus: the outer arc
    // from −jR to jR, down the axis to jε, the inner arc clockwise through
    // +ε to −jε, down the axis to −jR.
    let outer = |t: f64| Complex64::from_polar(RADIUS, -FRAC_PI_2 + PI * t);
    let upper = |t: f64| j * (ln_r + (ln_e - ln_r) * t).exp();
    let inner = |t: f64| Complex64::from_polar(EPSILON, FRAC_PI_2 - PI * t);
    let lower = |t: f64| -j * (ln_e + (ln_r - ln_e) * t).exp();
    let decades = (RADIUS / EPSILON).log10().ceil() as usize;
    let total = turn_along(arm, controllers, outer, 64)?
        + turn_along(arm, controllers, upper, 40 * decades)?
        + turn_along(arm, controllers, inner, 64)?
        + turn_along(arm, controllers, lower, 40 * decades)?;
    let zeros = total / TAU;
    if (zeros - zeros.round()).abs() > 0.05 || zeros.round() < 0.0 {
        return Err(TuningError::Numerical {
            what: "coupled arm stability",
            reason: format!(
                "the winding of Δ is {zeros:.3} turns, not a whole number: a closed-loop root on or next to the imaginary axis"
            ),
        });
    }
    let distance = (0..=40 * decades)
        .map(|i| (ln_e + (ln_r - ln_e) * i as f64 / (40 * decades) as f64).exp())
        .map(|w| {
            let (a, b, x) = parts(arm, controllers, j * w);
            (a * b - x).norm() / ((a * b).norm() + x.norm())
        })
        .fold(f64::INFINITY, f64::min);
    let unstable_roots = zeros.round() as u32;
    Ok(CoupledStability {
        stable: unstable_roots == 0,
        unstable_roots,
        distance,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optimize::commensurate::{self, JointGains};
    use crate::poly::Polynomial;

    /// A pose of the paper's arm (its start pose's figures).
    fn arm(coupling: f64, stiffness: [f64; 2]) -> LinearArm {
        LinearArm {
            inertia: [[0.6, coupling], [coupling, 0.2]],
            damping: [0.5, 0.5],
            stiffness,
        }
    }

    fn pd(kp: f64, kd: f64) -> Controller {
        Controller::Pid {
            kp,
            ki: 0.0,
            kd,
            tf: 0.0,
        }
    }

    /// With P and PD joints Δ is a quartic in s: its roots in the right
    /// half-plane are counted by the polynomial root finder, independently.
    #[test]
    fn pd_joints_count_the_quartics_right_half_plane_roots() {
        let mut checked = [0usize; 2];
        for (coupling, g, kp, kd) in [
            (0.1, [-20.0, -5.0], [30.0, 10.0], [2.0, 1.0]),
            (0.1, [-20.0, -5.0], [10.0, 10.0], [2.0, 1.0]),
            (0.15, [-20.0, -5.0], [30.0, 2.0], [2.0, 1.0]),
            (0.0, [4.0, 3.0], [1.0, 1.0], [0.5, 0.1]),
            (0.3, [4.0, 3.0], [1.0, 1.0], [-0.9, 0.1]),
            (0.2, [-1.0, -1.0], [0.5, 0.5], [1.0, 1.0]),
        ] {
            let a = arm(coupling, g);
            let c = [pd(kp[0], kd[0]), pd(kp[1], kd[1])];
            let found = coupled_stability(&a, [&c[0], &c[1]]).expect("decided");
            // Δ = (D11 s² + (c1 + kd1) s + g1 + kp1)(D22 s² + …) − D12² s⁴, ascending.
            let e = |k: usize| [g[k] + kp[k], a.damping[k] + kd[k], a.inertia[k][k]];
            let (p, q) = (e(0), e(1));
            let mut det = [0.0; 5];
            for i in 0..3 {
                for k in 0..3 {
                    det[i + k] += p[i] * q[k];
                }
            }
            det[4] -= coupling * coupling;
            let roots = Polynomial::from_ascending(det.to_vec())
                .roots()
                .expect("roots");
            let rhp = roots.iter().filter(|r| r.re > 0.0).count() as u32;
            assert_eq!(
                found.unstable_roots, rhp,
                "{coupling} {g:?} {kp:?} {kd:?}: {roots:?}"
            );
            checked[usize::from(rhp == 0)] += 1;
        }
        assert!(checked[0] >= 2 && checked[1] >= 2, "{checked:?}");
    }

    /// For a pair of shared orders on a grid the commensurate roots decide
    /// too (Matignon): the two methods agree, stable and not.
    #[test]
    fn fopid_joints_agree_with_the_commensurate_roots() {
        let gains = |scale: f64| {
            [
                JointGains {
                    kp: 5000.0 * scale,
                    ki: 5000.0 * scale,
                    kd: 200.0 * scale,
                },
                JointGains {
                    kp: 4900.0 * scale,
                    ki: 4900.0 * scale,
                    kd: 200.0 * scale,
                },
            ]
        };
        let mut outcomes = Vec::new();
        for (lambda, mu, scale, g) in [
            (0.1, 0.7, 1.0, [-30.0, -8.0]),
            (0.5, 0.8, 1.0, [-30.0, -8.0]),
            (0.9, 0.5, 0.001, [-30.0, -8.0]),
            (0.9, 1.2, 0.01, [-30.0, -8.0]),
            (0.3, 0.6, 0.004, [-30.0, -8.0]),
        ] {
            let a = arm(0.12, g);
            let n = 10;
            let (ai, ci) = (
                (lambda * 10.0_f64).round() as usize,
                (mu * 10.0_f64).round() as usize,
            );
            let roots =
                commensurate::closed_loop_roots(&a, gains(scale), ai, ci, n).expect("roots");
            let matignon = commensurate::margin(&roots, n) > 0.0;
            let c = gains(scale).map(|g| Controller::FoPid {
                kp: g.kp,
                ki: g.ki / g.kp,
                lambda,
                kd: g.kd / g.kp,
                mu,
            });
            let found = coupled_stability(&a, [&c[0], &c[1]]).expect("decided");
            assert_eq!(
                found.stable, matignon,
                "λ {lambda} μ {mu} × {scale}: {found:?}"
            );
            outcomes.push(matignon);
        }
        assert!(
            outcomes.contains(&true) && outcomes.contains(&false),
            "{outcomes:?}"
        );
    }

    /// Without coupling the arm is two loops: stable iff both are, whatever
    /// the controllers; and the answer does not change with the units of
    /// torque (every gain and the arm scaled together).
    #[test]
    fn uncoupled_joints_are_two_loops_and_units_do_not_matter() {
        let c = [
            Controller::FoPi {
                kp: 40.0,
                ki: 3.0,
                lambda: 0.8,
            },
            Controller::FoPid {
                kp: 12.0,
                ki: 0.5,
                lambda: 0.6,
                kd: 0.1,
                mu: 0.9,
            },
        ];
        let joint = |k: usize, g: f64| {
            let a = arm(0.0, [g, g]);
            let one = LinearArm {
                inertia: [[a.inertia[k][k], 0.0], [0.0, 1.0]],
                damping: [a.damping[k], 1.0],
                stiffness: [g, 1.0],
            };
            // The other "joint" a stable mass-spring-damper under a unit P.
            let other = pd(1.0, 0.0);
            coupled_stability(&one, [&c[k], &other])
                .expect("decided")
                .stable
        };
        for g in [-60.0, -10.0, 5.0] {
            let both = coupled_stability(&arm(0.0, [g, g]), [&c[0], &c[1]]).expect("decided");
            assert_eq!(both.stable, joint(0, g) && joint(1, g), "g {g}");
            let scale = 1e3;
            let scaled_arm = LinearArm {
                inertia: [[0.6 * scale, 0.0], [0.0, 0.2 * scale]],
                damping: [0.5 * scale; 2],
                stiffness: [g * scale; 2],
            };
            let scaled = [c[0].scaled(scale), c[1].scaled(scale)];
            let s = coupled_stability(&scaled_arm, [&scaled[0], &scaled[1]]).expect("decided");
            assert_eq!(s.unstable_roots, both.unstable_roots, "g {g}");
        }
    }
}
