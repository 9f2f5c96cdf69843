//! Axes that push on each other (the joints of one simulated arm): while an
//! experiment runs on one, the others' deviation from where they stood when
//! it started is watched each supervisor cycle, and the experiment is
//! aborted when one leaves its `max_deviation`: the experiment is judged
//! against the disturbance its neighbours feel, not only its own envelope.

use super::AxisControl;
use crate::config::Backend;

/// The coupled axes of each axis (indices), and per running experiment the
/// neighbours' positions at its start.
pub(super) struct Coupling {
    neighbours: Vec<Vec<usize>>,
    baselines: Vec<Option<Vec<f64>>>,
}

fn arm_of(c: &AxisControl) -> Option<&str> {
    match &c.retune.axis().backend {
        Backend::ArmJoint { arm, .. } => Some(arm),
        _ => None,
    }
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
        Coupling {
            neighbours,
            baselines: vec![None; controls.len()],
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
            let at: Vec<f64> = self.neighbours[i]
                .iter()
                .map(|&j| controls[j].handle.shared.measurement())
                .collect();
            let base = self.baselines[i].get_or_insert_with(|| at.clone());
            let beyond = self.neighbours[i].iter().zip(&at).zip(base.iter()).find_map(
                |((&j, &y), &y0)| {
                    let limit = controls[j].retune.axis().config.safety.max_deviation;
                    ((y - y0).abs() > limit).then(|| {
                        format!(
                            "coupled axis `{}` (arm `{}`) moved {:+.3e} from {:.5}, beyond its max_deviation {limit}",
                            controls[j].name(),
                            arm_of(&controls[j]).unwrap_or_default(),
                            y - y0,
                            y0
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
