//! The door: the one function every controller passes through before it
//! drives an axis — the configured one at start-up, one restored from
//! `applied.json` or the history, a staged design on `apply` (judged when it
//! is staged), the target of a rollback (judged when it became the target).
//!
//! [`examine`] runs the apply gate's checks ([`super::judge`]) on a model:
//! the closed loop's stability, the phase margin and both gain margins
//! against `[axis.apply]`, the discrete loop's step with the axis's output
//! limits (it must settle, within `max_overshoot_pct`), and the control
//! effort (noise gain, derivative kick). [`admit`] is that check on an
//! axis's own model (the simulator's plant or a real drive's `model`); an
//! axis without one runs a controller only when its config says so
//! (`apply.allow_unchecked_start`), and then it is marked
//! [`Standing::NoModel`]. A configured controller that fails runs only with
//! `apply.force_configured_controller`, marked [`Standing::Forced`].
//!
//! Nothing here runs on a loop's tick: the supervisor calls it at start-up,
//! and the design worker for a staged design.

use super::{Effort, Evidence, Gate, SaturatedCheck, judge};
use crate::config::{ApplyConfig, DriveConfig, ReadyAxis};
use crate::ipc::wire::Checked;
use fractune_tuning::autotune::{self, LoopMargins};
use fractune_tuning::discrete::{Discretization, Section};
use fractune_tuning::frequency::FrequencyResponse as _;
use fractune_tuning::{Controller, Plant};

/// A controller as the loop would run it: the continuous controller (whose
/// margins are checked) and the recurrence that discretises it (whose steps
/// and effort are checked).
#[derive(Debug, Clone, Copy)]
pub struct Candidate<'a> {
    /// The continuous controller.
    pub controller: &'a Controller,
    /// Band centre of the discretisation (rad/s): where the margins are
    /// searched around.
    pub wc: f64,
    /// The sections the loop runs.
    pub sections: &'a [Section],
    /// FIR taps in parallel.
    pub fir: &'a [f64],
    /// Sampling period (s).
    pub ts: f64,
}

impl<'a> Candidate<'a> {
    /// `controller` discretised as `d` about `wc`.
    pub fn of(controller: &'a Controller, wc: f64, d: &'a Discretization) -> Self {
        Candidate {
            controller,
            wc,
            sections: &d.sections,
            fir: &d.fir,
            ts: d.ts,
        }
    }

    fn recurrence(&self) -> (&'a [Section], &'a [f64], f64) {
        (self.sections, self.fir, self.ts)
    }
}

/// How the controller that runs an axis got through the door.
#[derive(Debug, Clone, PartialEq)]
pub enum Standing {
    /// It passed the gate; `basis` says on what (`simulated plant`,
    /// `configured model`, `identified model`, `measured point …`).
    Passed {
        /// What it was checked on.
        basis: String,
    },
    /// The axis has no model to check it on and `apply.allow_unchecked_start`
    /// lets it run.
    NoModel,
    /// It failed the gate and `apply.force_configured_controller` runs it
    /// anyway; why it failed.
    Forced {
        /// The gate's reasons.
        reasons: String,
    },
}

impl Standing {
    /// Its code on the wire (`Response::checked`).
    pub fn wire(&self) -> Checked {
        match self {
            Standing::Passed { .. } => Checked::Passed,
            Standing::NoModel => Checked::NoModel,
            Standing::Forced { .. } => Checked::Forced,
        }
    }

    /// In words, for the log and `status.message`.
    pub fn describe(&self) -> String {
        match self {
            Standing::Passed { basis } => format!("passed the gate on the {basis}"),
            Standing::NoModel => "unchecked: no model (apply.allow_unchecked_start)".to_string(),
            Standing::Forced { reasons } => format!(
                "unchecked: forced by apply.force_configured_controller although it fails the gate: {reasons}"
            ),
        }
    }

    /// Whether it ran through the gate's checks and passed them.
    pub fn passed(&self) -> bool {
        matches!(self, Standing::Passed { .. })
    }
}

/// The axis's own model and what it is (`simulated plant`, `configured
/// model`), if it has one.
pub fn model_of(axis: &ReadyAxis) -> Option<(&Plant, &'static str)> {
    let what = match axis.config.drive {
        DriveConfig::Sim { .. } => "simulated plant",
        _ => "configured model",
    };
    axis.plant.as_ref().map(|p| (p, what))
}

/// The measurement noise the axis is known to have (the simulator's; 0 for
/// a real drive until a retune measures it).
pub fn noise_of(axis: &ReadyAxis) -> f64 {
    match axis.config.drive {
        DriveConfig::Sim { noise_sigma, .. } => noise_sigma,
        _ => 0.0,
    }
}

/// The gate's checks of `c` on `model` (called `name` in the report): its
/// margins and stability, its discrete loop's step with the output limited to
/// `u_limits`, its effort with measurement noise `noise_sigma`; `predicted`
/// are an experiment's own margins for a staged design (none for a
/// controller that comes from a file). An error means the figures could not
/// be computed; the gate then refuses with it.
pub fn examine(
    apply: &ApplyConfig,
    (model, name): (&Plant, &str),
    c: &Candidate,
    predicted: Option<&LoopMargins>,
    noise_sigma: f64,
    u_limits: (f64, f64),
) -> Result<Gate, String> {
    let margins = LoopMargins::on(model, c.controller, c.wc)
        .map_err(|e| format!("its margins on the {name}: {e}"))?;
    let evidence = match predicted {
        Some(predicted) => Evidence::Experiment {
            predicted,
            on: Some((&margins, name)),
        },
        None => Evidence::Model(&margins, name),
    };
    // An unstable loop fails on that alone: its step would only diverge.
    if margins.stable == Some(false) {
        return Ok(judge(apply, evidence, None, None));
    }
    let linear = autotune::step_run_of(model, c.recurrence(), c.wc)
        .map_err(|e| format!("its step on the {name}: {e}"))?
        .metrics;
    let saturated = autotune::limited_step_of(
        model,
        c.recurrence(),
        c.wc,
        apply.check_step,
        u_limits,
        apply.max_settling_periods,
    )
    .map(|metrics| SaturatedCheck {
        step: apply.check_step,
        u_limits,
        metrics,
        settling_limit_s: apply.max_settling_periods * std::f64::consts::TAU / c.wc,
    })
    .map_err(|e| format!("its saturated step on the {name}: {e}"))?;
    let effort = Effort::of(
        c.recurrence(),
        noise_sigma,
        (
            linear.peak_control * apply.check_step.abs(),
            apply.check_step,
        ),
        c.controller.response(c.wc).norm(),
        u_limits,
        apply.max_kick_ratio,
    );
    Ok(judge(apply, evidence, Some(saturated), Some(effort)))
}

/// Why the door refused a controller: the reasons in one line.
#[derive(Debug, Clone, PartialEq)]
pub struct Refused(pub String);

impl std::fmt::Display for Refused {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// The door for a controller that comes from a file (a restored one) on
/// `axis`: the gate on the axis's model, or on `fallback` (the model a
/// stored controller was checked on, for an axis without one); with no
/// model at all, [`Standing::NoModel`] if the axis allows it.
pub fn admit(
    axis: &ReadyAxis,
    c: &Candidate,
    fallback: Option<(&Plant, &str)>,
) -> Result<(Standing, Option<Gate>), Refused> {
    let apply = &axis.config.apply;
    let Some(model) = model_of(axis).or(fallback) else {
        return if apply.allow_unchecked_start {
            Ok((Standing::NoModel, None))
        } else {
            Err(Refused(
                "cannot be checked: the axis has no model (give [axis.drive] model, or set \
                 apply.allow_unchecked_start = true to run it unchecked)"
                    .into(),
            ))
        };
    };
    let gate = examine(
        apply,
        model,
        c,
        None,
        noise_of(axis),
        (axis.config.output_min, axis.config.output_max),
    )
    .map_err(Refused)?;
    if gate.passed {
        Ok((
            Standing::Passed {
                basis: gate.basis.clone(),
            },
            Some(gate),
        ))
    } else {
        Err(Refused(format!(
            "fails the gate on the {}: {}",
            gate.basis,
            gate.reasons.join("; ")
        )))
    }
}

/// The door for the configured controller of `axis` (discretised at its
/// rate by the config): [`admit`], or, where it fails and
/// `apply.force_configured_controller` is set, [`Standing::Forced`].
pub fn admit_configured(axis: &ReadyAxis) -> Result<(Standing, Option<Gate>), Refused> {
    let c = Candidate::of(&axis.config.controller, axis.wc_rad_s, &axis.discrete);
    match admit(axis, &c, None) {
        Ok(ok) => Ok(ok),
        Err(Refused(reasons)) if axis.config.apply.force_configured_controller => {
            Ok((Standing::Forced { reasons }, None))
        }
        Err(e) => Err(e),
    }
}

/// The door for every configured controller of a loaded config, as
/// `check-config` and `run` report it: one error per refused axis
/// (`source:line:col: axis[i].controller: …`), else each axis's standing.
pub fn admit_configured_all(
    axes: &[ReadyAxis],
    text: &str,
    source: &str,
) -> anyhow::Result<Vec<(Standing, Option<Gate>)>> {
    let mut errors = Vec::new();
    let mut standings = Vec::new();
    for (i, axis) in axes.iter().enumerate() {
        match admit_configured(axis) {
            Ok(s) => standings.push(s),
            Err(Refused(why)) => {
                let at = crate::config::key_position(text, i, "controller")
                    .map_or(String::new(), |(l, c)| format!("{l}:{c}:"));
                errors.push(format!(
                    "{source}:{at} axis[{i}].controller: {why} (apply.force_configured_controller = true runs it anyway, marked unchecked)"
                ));
            }
        }
    }
    if errors.is_empty() {
        Ok(standings)
    } else {
        Err(anyhow::anyhow!(
            "{} error(s):\n{}",
            errors.len(),
            errors.join("\n")
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{DEFAULT_CONFIG, load};

    fn vtol_with(kp: &str) -> ReadyAxis {
        let text = DEFAULT_CONFIG.replace("kp = 0.0025225", &format!("kp = {kp}"));
        load(&text, "t.toml").expect("loads").axes.remove(1)
    }

    /// The default config's controllers pass on their simulated plants; the
    /// VTOL with kp × 2000 or a negated kp is refused with the figure, and
    /// runs only when forced (then marked).
    #[test]
    fn the_configured_controller_passes_the_door_or_is_refused_with_its_figures() {
        let loaded = load(DEFAULT_CONFIG, "sim.toml").expect("loads");
        for axis in &loaded.axes {
            let (standing, gate) = admit_configured(axis).expect("passes");
            assert_eq!(
                standing,
                Standing::Passed {
                    basis: "simulated plant".into()
                }
            );
            assert!(gate.expect("gate").checks.len() >= 6);
        }
        let loud = vtol_with("5.0");
        let Err(Refused(why)) = admit_configured(&loud) else {
            panic!("kp = 5 must be refused");
        };
        assert!(
            why.contains("fails the gate on the simulated plant"),
            "{why}"
        );
        assert!(why.contains("unstable") || why.contains("margin"), "{why}");
        let negated = vtol_with("-0.0025225");
        let Err(Refused(why)) = admit_configured(&negated) else {
            panic!("a negated kp must be refused");
        };
        assert!(
            why.contains("fails the gate on the simulated plant"),
            "{why}"
        );
        let mut forced = loud.clone();
        forced.config.apply.force_configured_controller = true;
        let (standing, _) = admit_configured(&forced).expect("forced");
        assert!(matches!(standing, Standing::Forced { .. }), "{standing:?}");
        assert!(standing.describe().starts_with("unchecked: forced"));
    }

    /// An axis without a model: refused unless allowed, then `NoModel`; a
    /// fallback model (what a stored controller was checked on) is used.
    #[test]
    fn an_axis_without_a_model_needs_the_opt_in() {
        let mut axis = vtol_with("0.0025225");
        let model = axis.plant.take().expect("sim plant");
        let c = Candidate::of(&axis.config.controller, axis.wc_rad_s, &axis.discrete);
        let e = admit(&axis, &c, None).expect_err("no model");
        assert!(e.0.contains("allow_unchecked_start"), "{e}");
        let (standing, _) = admit(&axis, &c, Some((&model, "identified model"))).expect("fallback");
        assert_eq!(
            standing,
            Standing::Passed {
                basis: "identified model".into()
            }
        );
        axis.config.apply.allow_unchecked_start = true;
        assert_eq!(
            admit(&axis, &c, None).expect("allowed").0,
            Standing::NoModel
        );
    }
}
