//! The two-link arm of the multilink-robot paper (an Adept 550-like
//! manipulator moving in a vertical plane), absolute joint angles `β1, β2`:
//! `D(β) β̈ + H(β, β̇) β̇ + G(β) = τ − C β̇` (eq. 12-13, without the motor
//! spring terms), kinematics eq. 3-5, integrated by RK4.
//!
//! The paper gives no masses or lengths, and its trajectory ((500, 320) mm to
//! (200, 600) mm) lies beyond the real Adept 550's 550 mm reach, so the
//! defaults are chosen, documented values: `L1 = 0.425 m`, `L2 = 0.375 m`
//! (0.8 m reach), link masses 10 kg and 6 kg, payload 2 kg, viscous damping
//! 0.5 N·m·s per joint, g = 9.81 m/s².

/// Physical parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmParameters {
    /// Inner link length (m).
    pub l1: f64,
    /// Outer link length (m).
    pub l2: f64,
    /// Inner link mass (kg).
    pub m1: f64,
    /// Outer link mass (kg).
    pub m2: f64,
    /// Payload at the gripper (kg).
    pub m3: f64,
    /// Viscous damping of each joint (N·m·s).
    pub damping: [f64; 2],
    /// Gravity (m/s²).
    pub g: f64,
}

impl Default for ArmParameters {
    fn default() -> Self {
        ArmParameters {
            l1: 0.425,
            l2: 0.375,
            m1: 10.0,
            m2: 6.0,
            m3: 2.0,
            damping: [0.5, 0.5],
            g: 9.81,
        }
    }
}

impl ArmParameters {
    /// Inertia matrix `D(β)` (eq. 13a).
    pub fn inertia(&self, beta: [f64; 2]) -> [[f64; 2]; 2] {
        let c = (0.5 * self.m2 + self.m3) * self.l1 * self.l2 * (beta[1] - beta[0]).cos();
        [
            [
                (7.0 / 12.0 * self.m1 + self.m2 + self.m3) * self.l1 * self.l1,
                c,
            ],
            [c, (7.0 / 12.0 * self.m2 + self.m3) * self.l2 * self.l2],
        ]
    }

    /// Gravity torques `G(β)` (eq. 13c without the springs).
    pub fn gravity(&self, beta: [f64; 2]) -> [f64; 2] {
        [
            (0.5 * self.m1 + self.m2 + self.m3) * self.g * self.l1 * beta[0].cos(),
            (0.5 * self.m2 + self.m3) * self.g * self.l2 * beta[1].cos(),
        ]
    }

    /// `∂G/∂β` (diagonal), for linearisation.
    pub fn gravity_stiffness(&self, beta: [f64; 2]) -> [f64; 2] {
        [
            -(0.5 * self.m1 + self.m2 + self.m3) * self.g * self.l1 * beta[0].sin(),
            -(0.5 * self.m2 + self.m3) * self.g * self.l2 * beta[1].sin(),
        ]
    }

    /// `β̈` for torques `tau` (eq. 12 solved for the accelerations).
    pub fn accelerations(&self, beta: [f64; 2], dbeta: [f64; 2], tau: [f64; 2]) -> [f64; 2] {
        let d = self.inertia(beta);
        let h = (0.5 * self.m2 + self.m3) * self.l1 * self.l2 * (beta[1] - beta[0]).sin();
        let g = self.gravity(beta);
        // H β̇ (eq. 13b): [−h β̇2², h β̇1²].
        let rhs = [
            tau[0] - self.damping[0] * dbeta[0] + h * dbeta[1] * dbeta[1] - g[0],
            tau[1] - self.damping[1] * dbeta[1] - h * dbeta[0] * dbeta[0] - g[1],
        ];
        let det = d[0][0] * d[1][1] - d[0][1] * d[1][0];
        [
            (d[1][1] * rhs[0] - d[0][1] * rhs[1]) / det,
            (d[0][0] * rhs[1] - d[1][0] * rhs[0]) / det,
        ]
    }

    /// Gripper position (eq. 3).
    pub fn forward(&self, beta: [f64; 2]) -> [f64; 2] {
        [
            self.l1 * beta[0].cos() + self.l2 * beta[1].cos(),
            self.l1 * beta[0].sin() + self.l2 * beta[1].sin(),
        ]
    }

    /// Joint angles for a gripper position (eq. 4-5), elbow branch `elbow = ±1`;
    /// `None` out of reach.
    pub fn inverse(&self, p: [f64; 2], elbow: f64) -> Option<[f64; 2]> {
        let r2 = p[0] * p[0] + p[1] * p[1];
        let k1 = (r2 + self.l1 * self.l1 - self.l2 * self.l2) / (2.0 * self.l1);
        let k2 = (r2 + self.l2 * self.l2 - self.l1 * self.l1) / (2.0 * self.l2);
        let (s1, s2) = (r2 - k1 * k1, r2 - k2 * k2);
        if s1 < 0.0 || s2 < 0.0 {
            return None;
        }
        // Px cos β + Py sin β = R  ⇒  β = 2 atan((Py ± √(Px² + Py² − R²))/(Px + R)).
        let b1 = 2.0 * ((p[1] + elbow * s1.sqrt()) / (p[0] + k1)).atan();
        let b2 = 2.0 * ((p[1] - elbow * s2.sqrt()) / (p[0] + k2)).atan();
        Some([b1, b2])
    }
}

/// The arm's state, advanced by RK4.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwoLinkArm {
    /// Parameters.
    pub p: ArmParameters,
    /// Joint angles (rad, absolute).
    pub beta: [f64; 2],
    /// Joint rates (rad/s).
    pub dbeta: [f64; 2],
}

impl TwoLinkArm {
    /// At rest at `beta`.
    pub fn at_rest(p: ArmParameters, beta: [f64; 2]) -> Self {
        TwoLinkArm {
            p,
            beta,
            dbeta: [0.0, 0.0],
        }
    }

    /// Advances by `dt` with torques `tau` held, in `substeps` RK4 steps.
    pub fn step(&mut self, tau: [f64; 2], dt: f64, substeps: usize) {
        let h = dt / substeps.max(1) as f64;
        let f = |b: [f64; 2], db: [f64; 2]| (db, self.p.accelerations(b, db, tau));
        let add = |a: [f64; 2], b: [f64; 2], k: f64| [a[0] + k * b[0], a[1] + k * b[1]];
        for _ in 0..substeps.max(1) {
            let (b, db) = (self.beta, self.dbeta);
            let (k1b, k1d) = f(b, db);
            let (k2b, k2d) = f(add(b, k1b, h / 2.0), add(db, k1d, h / 2.0));
            let (k3b, k3d) = f(add(b, k2b, h / 2.0), add(db, k2d, h / 2.0));
            let (k4b, k4d) = f(add(b, k3b, h), add(db, k3d, h));
            for i in 0..2 {
                self.beta[i] += h / 6.0 * (k1b[i] + 2.0 * k2b[i] + 2.0 * k3b[i] + k4b[i]);
                self.dbeta[i] += h / 6.0 * (k1d[i] + 2.0 * k2d[i] + 2.0 * k3d[i] + k4d[i]);
            }
        }
    }

    /// Gripper position now.
    pub fn position(&self) -> [f64; 2] {
        self.p.forward(self.beta)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inverse_kinematics_round_trips() {
        let p = ArmParameters::default();
        for target in [[0.5, 0.32], [0.2, 0.6], [0.3, -0.2]] {
            for elbow in [1.0, -1.0] {
                let b = p.inverse(target, elbow).expect("reachable");
                let back = p.forward(b);
                assert!((back[0] - target[0]).abs() < 1e-12 && (back[1] - target[1]).abs() < 1e-12);
            }
        }
        assert!(p.inverse([1.0, 0.5], 1.0).is_none());
    }

    #[test]
    fn gravity_torque_holds_the_arm_and_energy_is_conserved_without_damping() {
        let p = ArmParameters::default();
        let beta = p.inverse([0.5, 0.32], 1.0).expect("reachable");
        let mut arm = TwoLinkArm::at_rest(p, beta);
        for _ in 0..1000 {
            arm.step(p.gravity(beta), 1e-3, 4);
        }
        assert!((arm.beta[0] - beta[0]).abs() < 1e-9 && (arm.beta[1] - beta[1]).abs() < 1e-9);
        // Free swing without damping: kinetic + potential energy stays constant.
        let free = ArmParameters {
            damping: [0.0, 0.0],
            ..p
        };
        let energy = |a: &TwoLinkArm| {
            let d = free.inertia(a.beta);
            let w = a.dbeta;
            let kinetic =
                0.5 * (d[0][0] * w[0] * w[0] + 2.0 * d[0][1] * w[0] * w[1] + d[1][1] * w[1] * w[1]);
            let potential =
                (0.5 * free.m1 + free.m2 + free.m3) * free.g * free.l1 * a.beta[0].sin()
                    + (0.5 * free.m2 + free.m3) * free.g * free.l2 * a.beta[1].sin();
            kinetic + potential
        };
        let mut arm = TwoLinkArm::at_rest(free, beta);
        let e0 = energy(&arm);
        for _ in 0..2000 {
            arm.step([0.0, 0.0], 1e-3, 4);
        }
        assert!(
            (energy(&arm) - e0).abs() < 1e-6 * e0.abs().max(1.0),
            "{} vs {e0}",
            energy(&arm)
        );
    }
}
