//! Axes that push on each other (the joints of one simulated arm): while an
//! experiment runs on one, the others' deviation from where they stood when
//! it started is watched each supervisor cycle, and the experiment is
//! aborted when one leaves its `max_deviation`: the experiment is judged
//! against the disturbance its neighbours feel, not only its own envelope.
//! While an arm's joints follow a stream, the gripper's task-space error
//! (eq. 3 at both joints' setpoints against their measurements, read at one
//! instant each cycle) is summed into both joints' status.

use super::AxisControl;
use crate::rt::stream::StreamState;
use fractune_drivers::sim::arm::ArmParameters;
use std::sync::atomic::Ordering;

/// One arm's task-space tracking while its joints follow a stream.
struct ArmTrack {
    /// The axes of joint 1 and joint 2.
    joints: [usize; 2],
    parameters: ArmParameters,
    following: bool,
    sums: [f64; 2],
    samples: u64,
}

/// The coupled axes of each axis (indices), and per running experiment the
/// neighbours' positions at its start.
pub(super) struct Coupling {
    neighbours: Vec<Vec<usize>>,
    baselines: Vec<Option<Vec<f64>>>,
    arms: Vec<ArmTrack>,
}

fn arm_of(c: &AxisControl) -> Option<&str> {
    c.retune.axis().arm_joint().map(|(arm, ..)| arm)
}

impl Coupling {
    /// The couplings of `controls`: axes driving joints of one arm.
    pub(super) fn of(controls: &[AxisControl]) -> Self {
        let neighbours = controls
            .iter()
            .enumerate()
            .map(|(i, c)| match arm_of(c) {
                Some(arm) => (0..controls.len())
                    .filter(|&j| j != i && arm_of(&controls[j]) == Some(arm))
                    .collect(),
                None => Vec::new(),
            })
            .collect();
        let mut arms = Vec::new();
        for (i, c) in controls.iter().enumerate() {
            if let Some((arm, 0, parameters)) = c.retune.axis().arm_joint() {
                let outer = controls.iter().position(
                    |o| matches!(o.retune.axis().arm_joint(), Some((a, 1, _)) if a == arm),
                );
                if let Some(j) = outer {
                    arms.push(ArmTrack {
                        joints: [i, j],
                        parameters,
                        following: false,
                        sums: [0.0; 2],
                        samples: 0,
                    });
                }
            }
        }
        Coupling {
            neighbours,
            baselines: vec![None; controls.len()],
            arms,
        }
    }

    /// One cycle of the arms' task-space tracking: summed while either
    /// joint follows a stream, afresh when one starts.
    pub(super) fn track(&mut self, controls: &[AxisControl]) {
        for arm in &mut self.arms {
            let shared = arm.joints.map(|k| &controls[k].handle.shared);
            let following = shared
                .iter()
                .any(|s| s.stream.state() == StreamState::Following);
            if following && !arm.following {
                arm.sums = [0.0; 2];
                arm.samples = 0;
            }
            arm.following = following;
            if !following {
                continue;
            }
            let reference = arm
                .parameters
                .forward([shared[0].setpoint(), shared[1].setpoint()]);
            let at = arm
                .parameters
                .forward([shared[0].measurement(), shared[1].measurement()]);
            let e = [at[0] - reference[0], at[1] - reference[1]];
            if !(e[0].is_finite() && e[1].is_finite()) {
                continue;
            }
            arm.sums[0] += e[0] * e[0];
            arm.sums[1] += e[1] * e[1];
            arm.samples += 1;
            let n = arm.samples as f64;
            for s in shared {
                let t = &s.stream;
                t.task_mse_x
                    .store((arm.sums[0] / n).to_bits(), Ordering::Relaxed);
                t.task_mse_y
                    .store((arm.sums[1] / n).to_bits(), Ordering::Relaxed);
                t.task_samples.store(arm.samples, Ordering::Relaxed);
            }
        }
    }

    /// One cycle: a neighbour of a running experiment beyond its
    /// `max_deviation` from its start aborts it, naming the neighbour.
    pub(super) fn watch(&mut self, controls: &mut [AxisControl]) {
        for i in 0..controls.len() {
            if self.neighbours[i].is_empty() {
                continue;
            }
            if !controls[i].retune.experiment_running() {
                self.baselines[i] = None;
                continue;
            }
            // A neighbour's deviation is its error's change since the start:
            // one that holds its setpoint is measured from where it stood,
            // one that follows a trajectory from its moving reference (the
            // motion it was asked for is not a disturbance).
            let at: Vec<f64> = self.neighbours[i]
                .iter()
                .map(|&j| {
                    let sh = &controls[j].handle.shared;
                    sh.measurement() - sh.setpoint()
                })
                .collect();
            let base = self.baselines[i].get_or_insert_with(|| at.clone());
            let beyond = self.neighbours[i].iter().zip(&at).zip(base.iter()).find_map(
                |((&j, &e), &e0)| {
                    let limit = controls[j].retune.axis().config.safety.max_deviation;
                    ((e - e0).abs() > limit).then(|| {
                        format!(
                            "coupled axis `{}` (arm `{}`) moved {:+.3e} off its reference (error {:.5} at the start), beyond its max_deviation {limit}",
                            controls[j].name(),
                            arm_of(&controls[j]).unwrap_or_default(),
                            e - e0,
                            e0
                        )
                    })
                },
            );
            if let Some(why) = beyond {
                let c = &mut controls[i];
                c.retune.abort_because(why, &mut c.handle.commands);
            }
        }
    }
}
