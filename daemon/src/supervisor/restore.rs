//! What each axis starts with: the persisted controller and its rollback
//! target, each through the door ([`crate::gate::door`]) on this axis, or
//! the configured one.
//!
//! A stored controller is admitted only if it reads, its sections are what
//! its controller discretises to, it was checked for this axis (name,
//! drive, rate, model: [`CheckedFor`]) and it passes the gate on the axis's
//! model now. A file of an earlier release (no `checked_for`) is re-checked
//! the same way and rewritten with what it was checked for, once.

use super::store::{
    self, AppliedController, CheckedFor, ControllerEvent, ModelRecord, SetAside, Store, fingerprint,
};
use crate::config::ReadyAxis;
use crate::gate::door::{self, Candidate, Standing};
use fractune_tuning::Plant;
use fractune_tuning::auto_discrete as auto;
use fractune_tuning::discrete::DiscreteCoefficients;
use fractune_tuning::discrete::Section;

/// Why a stored controller cannot run: each variant carries its figures.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StoredError {
    /// A sampling period or band centre that is not positive.
    #[error("ts {ts} s and wc_rad_s {wc} must be positive")]
    Timing {
        /// `ts` (s).
        ts: f64,
        /// `wc_rad_s`.
        wc: f64,
    },
    /// A band centre at or above the Nyquist frequency.
    #[error("wc_rad_s {wc} is not below the Nyquist frequency π/ts")]
    AboveNyquist {
        /// `wc_rad_s`.
        wc: f64,
    },
    /// An id no stage can have.
    #[error("id {id} is beyond the largest stage id {max}")]
    IdBeyond {
        /// The id.
        id: u64,
        /// `store::MAX_STAGE_ID`.
        max: u64,
    },
    /// A controller that does not validate.
    #[error("its controller: {0}")]
    Controller(fractune_tuning::TuningError),
    /// No recurrence at all.
    #[error("no sections and no FIR taps")]
    Empty,
    /// More than a discretisation has.
    #[error("{sections} sections and {fir} FIR taps: more than a discretisation has (64 / 4096)")]
    TooLarge {
        /// Sections stored.
        sections: usize,
        /// FIR taps stored.
        fir: usize,
    },
    /// A NaN or infinite coefficient.
    #[error("a coefficient is not finite")]
    NotFinite,
    /// Its controller cannot be discretised (to compare its sections with).
    #[error("its controller cannot be discretised: {0}")]
    NotDiscretisable(fractune_tuning::TuningError),
    /// Its sections are not its controller's (edited, or another's).
    #[error(
        "its sections do not discretise its controller: in-band error {:.1} % / {:.1}° (a fresh discretisation: {:.1} % / {:.1}°)",
        100.0 * stored.0, stored.1, 100.0 * fresh.0, fresh.1
    )]
    NotItsSections {
        /// The stored sections' in-band error (relative magnitude, phase °).
        stored: (f64, f64),
        /// A fresh discretisation's.
        fresh: (f64, f64),
    },
    /// Stored at another rate and cannot be re-discretised at this one.
    #[error("cannot re-discretise at {rate_hz} Hz: {source}")]
    Rediscretise {
        /// The axis's rate (Hz).
        rate_hz: f64,
        /// Why.
        source: fractune_tuning::TuningError,
    },
    /// Coefficients the loop refuses (the axis's output limits).
    #[error("{0}")]
    Coefficients(fractune_tuning::TuningError),
}

/// A controller admitted to run on an axis.
#[derive(Debug, Clone)]
pub(super) struct Admitted {
    /// How it got through the door.
    pub standing: Standing,
    /// Its coefficients at the axis's rate and limits.
    pub coefficients: DiscreteCoefficients,
    /// Said once in the log (re-discretised, migrated).
    pub notes: Vec<String>,
}

/// What an axis starts with.
pub(super) struct Start {
    /// The controller it runs, how it was admitted.
    pub current: (AppliedController, Admitted),
    /// Its rollback target.
    pub previous: Option<(AppliedController, Admitted)>,
    /// What the restore found (files set aside, fallbacks), for the log and
    /// the status message.
    pub notes: Vec<String>,
}

/// What `axis` is, for a stored controller's [`CheckedFor`]: its name,
/// drive, rate, model (or `identified`, the model a design was checked on
/// where the axis has none) and the door's verdict.
pub(super) fn checked_for(
    axis: &ReadyAxis,
    standing: &Standing,
    identified: Option<&Plant>,
) -> CheckedFor {
    let model = match (door::model_of(axis), identified) {
        (Some((p, source)), _) => Some(ModelRecord {
            source: source.into(),
            fingerprint: fingerprint(p),
            spec: None,
        }),
        (None, Some(p)) => Some(ModelRecord {
            source: "identified model".into(),
            fingerprint: fingerprint(p),
            spec: Some(p.spec().clone()),
        }),
        (None, None) => None,
    };
    CheckedFor {
        axis: axis.config.name.clone(),
        drive: axis.config.drive.identity(),
        rate_hz: axis.config.rate_hz,
        model,
        verdict: standing.describe(),
    }
}

/// The stored form of the configured controller (id 0).
pub(super) fn configured(axis: &ReadyAxis, standing: &Standing) -> AppliedController {
    AppliedController {
        id: 0,
        applied_unix_s: 0.0,
        event: ControllerEvent::Config,
        controller: axis.config.controller.clone(),
        wc_rad_s: axis.wc_rad_s,
        ts: axis.discrete.ts,
        method: axis.discrete.method,
        sections: axis.discrete.sections.clone(),
        fir: axis.discrete.fir.clone(),
        checked_for: Some(checked_for(axis, standing, None)),
    }
}

/// The recurrence a stored controller runs at the axis's rate.
struct AtRate {
    sections: Vec<Section>,
    fir: Vec<f64>,
    /// Set when it was re-discretised (stored at another rate).
    note: Option<String>,
}

/// The recurrence a stored controller runs at the axis's rate (re-discretised
/// if it was stored at another one, with a note saying so).
fn recurrence_at_rate(a: &AppliedController, axis: &ReadyAxis) -> Result<AtRate, StoredError> {
    let ts = 1.0 / axis.config.rate_hz;
    if (a.ts - ts).abs() <= 1e-9 * ts {
        return Ok(AtRate {
            sections: a.sections.clone(),
            fir: a.fir.clone(),
            note: None,
        });
    }
    let d = auto::select(&a.controller, ts, a.wc_rad_s, None)
        .map_err(|source| StoredError::Rediscretise {
            rate_hz: axis.config.rate_hz,
            source,
        })?
        .chosen;
    Ok(AtRate {
        sections: d.sections,
        fir: d.fir,
        note: Some(format!(
            "stored at Ts = {} s, re-discretised for {} Hz",
            a.ts, axis.config.rate_hz
        )),
    })
}

/// The loop's coefficients of `sections` and `fir` at the axis's rate and
/// output limits.
fn runtime_coefficients(
    sections: Vec<Section>,
    fir: Vec<f64>,
    axis: &ReadyAxis,
) -> Result<DiscreteCoefficients, StoredError> {
    DiscreteCoefficients::with_fir(
        sections,
        fir,
        1.0 / axis.config.rate_hz,
        axis.config.output_min,
        axis.config.output_max,
    )
    .map_err(StoredError::Coefficients)
}

/// Runtime coefficients of a stored controller at the axis's rate and limits.
pub(super) fn coefficients_of(
    a: &AppliedController,
    axis: &ReadyAxis,
) -> Result<(DiscreteCoefficients, Option<String>), StoredError> {
    let AtRate {
        sections,
        fir,
        note,
    } = recurrence_at_rate(a, axis)?;
    Ok((runtime_coefficients(sections, fir, axis)?, note))
}

/// Where a stored controller's [`CheckedFor`] differs from `axis`: `was
/// checked for axis vtol at 153.846 Hz, this is servo at 1000 Hz`.
fn binding_mismatch(b: &CheckedFor, axis: &ReadyAxis) -> Option<String> {
    let here = checked_for(axis, &Standing::NoModel, None);
    let rate_differs = (b.rate_hz - here.rate_hz).abs() > 1e-9 * here.rate_hz;
    let drive_differs = b.drive != here.drive;
    // An identified model is what a design was checked on where the axis had
    // none; the axis still has none: the controller is re-checked on it.
    let model_differs = match (&b.model, &here.model) {
        (Some(m), None) => m.source != "identified model",
        (None, Some(_)) => true,
        (Some(m), Some(h)) => m.fingerprint != h.fingerprint || m.source != h.source,
        (None, None) => false,
    };
    if b.axis == here.axis && !rate_differs && !drive_differs && !model_differs {
        return None;
    }
    let describe = |c: &CheckedFor| {
        let mut s = format!("axis {} at {} Hz", c.axis, c.rate_hz);
        if drive_differs {
            s += &format!(" on drive {}", c.drive);
        }
        if model_differs {
            s += &match &c.model {
                Some(m) => format!(" with the {} {}", m.source, m.fingerprint),
                None => " without a model".into(),
            };
        }
        s
    };
    Some(format!(
        "was checked for {}, this is {}",
        describe(b),
        describe(&here).trim_start_matches("axis ")
    ))
}

/// The door for a stored controller on `axis` (see the module doc).
pub(super) fn admit_stored(a: &AppliedController, axis: &ReadyAxis) -> Result<Admitted, SetAside> {
    verify_stored(a).map_err(|e| SetAside::Corrupt(e.to_string()))?;
    if let Some(b) = &a.checked_for
        && let Some(why) = binding_mismatch(b, axis)
    {
        return Err(SetAside::Refused(why));
    }
    let AtRate {
        sections,
        fir,
        note: rate_note,
    } = recurrence_at_rate(a, axis).map_err(|e| SetAside::Refused(e.to_string()))?;
    let identified = a
        .checked_for
        .as_ref()
        .and_then(|b| b.model.as_ref()?.spec.clone())
        .map(Plant::new)
        .transpose()
        .map_err(|e| SetAside::Corrupt(format!("its identified model: {e}")))?;
    let candidate = Candidate {
        controller: &a.controller,
        wc: a.wc_rad_s,
        sections: &sections,
        fir: &fir,
        ts: 1.0 / axis.config.rate_hz,
    };
    let (standing, _) = door::admit(
        axis,
        &candidate,
        identified.as_ref().map(|p| (p, "identified model")),
    )
    .map_err(|door::Refused(why)| SetAside::Refused(why))?;
    let coefficients =
        runtime_coefficients(sections, fir, axis).map_err(|e| SetAside::Refused(e.to_string()))?;
    let mut notes: Vec<String> = rate_note.into_iter().collect();
    if a.checked_for.is_none() {
        notes.push(format!(
            "#{} was stored by an earlier release without what it was checked for: re-checked ({})",
            a.id,
            standing.describe()
        ));
    }
    Ok(Admitted {
        standing,
        coefficients,
        notes,
    })
}

/// The structural checks of a stored controller, before its response is
/// compared: a valid controller, a positive `ts` and `wc_rad_s` below the
/// Nyquist frequency, finite coefficients, at most 64 sections and 4096 FIR
/// taps (a discretisation has far fewer; a file with more is not ours).
pub fn check_stored_shape(a: &AppliedController) -> Result<(), StoredError> {
    if !(a.ts.is_finite() && a.ts > 0.0 && a.wc_rad_s.is_finite() && a.wc_rad_s > 0.0) {
        return Err(StoredError::Timing {
            ts: a.ts,
            wc: a.wc_rad_s,
        });
    }
    if a.wc_rad_s >= std::f64::consts::PI / a.ts {
        return Err(StoredError::AboveNyquist { wc: a.wc_rad_s });
    }
    if a.id > store::MAX_STAGE_ID {
        return Err(StoredError::IdBeyond {
            id: a.id,
            max: store::MAX_STAGE_ID,
        });
    }
    a.controller.validate().map_err(StoredError::Controller)?;
    if a.sections.is_empty() && a.fir.is_empty() {
        return Err(StoredError::Empty);
    }
    if a.sections.len() > 64 || a.fir.len() > 4096 {
        return Err(StoredError::TooLarge {
            sections: a.sections.len(),
            fir: a.fir.len(),
        });
    }
    let coefficients = a.sections.iter().flat_map(|s| s.b.iter().chain(&s.a));
    if !coefficients.chain(&a.fir).all(|c| c.is_finite()) {
        return Err(StoredError::NotFinite);
    }
    Ok(())
}

/// Checks a stored controller: its sections must be what its controller
/// discretises to. Their in-band response against the exact `C(jω)` must be
/// within the error of a fresh discretisation at the same `Ts` and ωc
/// (1.5 × its error + 2 % in magnitude, + 2° in phase): a file whose
/// sections were edited, or belong to another controller, is refused.
pub fn verify_stored(a: &AppliedController) -> Result<(), StoredError> {
    check_stored_shape(a)?;
    let fresh = auto::select(&a.controller, a.ts, a.wc_rad_s, None)
        .map_err(StoredError::NotDiscretisable)?
        .chosen
        .band_error;
    let stored =
        fractune_tuning::discrete::band_error(&a.controller, &a.sections, &a.fir, a.ts, a.wc_rad_s);
    let (mag_tol, ph_tol) = (
        1.5 * fresh.max_rel_mag + 0.02,
        1.5 * fresh.max_phase_deg + 2.0,
    );
    if !(stored.max_rel_mag <= mag_tol && stored.max_phase_deg <= ph_tol) {
        return Err(StoredError::NotItsSections {
            stored: (stored.max_rel_mag, stored.max_phase_deg),
            fresh: (fresh.max_rel_mag, fresh.max_phase_deg),
        });
    }
    Ok(())
}

/// The configured controller as admitted at start-up (`standing` from
/// [`door::admit_configured`]).
fn configured_admitted(
    axis: &ReadyAxis,
    standing: &Standing,
) -> Result<(AppliedController, Admitted), StoredError> {
    let a = configured(axis, standing);
    let (coefficients, _) = coefficients_of(&a, axis)?;
    Ok((
        a,
        Admitted {
            standing: standing.clone(),
            coefficients,
            notes: Vec::new(),
        },
    ))
}

/// The controller a restart runs and its rollback target, every one through
/// the door; `configured` is the configured controller's standing.
pub(super) fn restore(
    axis: &ReadyAxis,
    store: &Store,
    configured: &Standing,
) -> Result<Start, String> {
    let restored = store.restore(&|a| admit_stored(a, axis));
    let mut notes = restored.warnings;
    let Some((stored, admitted)) = restored.applied else {
        return Ok(Start {
            current: configured_admitted(axis, configured).map_err(|e| e.to_string())?,
            previous: None,
            notes,
        });
    };
    notes.extend(admitted.notes.iter().cloned());
    if stored.checked_for.is_none() {
        // Migrated once: the file now says what it was checked for.
        let mut bound = stored.clone();
        bound.checked_for = Some(checked_for(axis, &admitted.standing, None));
        match store.rewrite_applied(&bound) {
            Ok(()) => notes.push(format!(
                "migrated applied.json (#{}) to this release's format: checked for axis {}",
                bound.id, axis.config.name
            )),
            Err(e) => notes.push(format!("cannot migrate applied.json: {e:#}")),
        }
    }
    // The rollback target after an apply: the controller before it, through
    // the same door (id 0: the configured one).
    let previous = match store.rollback_target() {
        None => None,
        Some(None) => configured_admitted(axis, configured).ok(),
        Some(Some(p)) if p.id == 0 => configured_admitted(axis, configured).ok(),
        Some(Some(p)) => match admit_stored(&p, axis) {
            Ok(adm) => Some((p, adm)),
            Err(why) => {
                notes.push(format!(
                    "the rollback target #{} is not usable: {}",
                    p.id,
                    match why {
                        SetAside::Corrupt(r) | SetAside::Refused(r) => r,
                    }
                ));
                None
            }
        },
    };
    Ok(Start {
        current: (stored, admitted),
        previous,
        notes,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{DEFAULT_CONFIG, load};

    /// The configured controller's stored form verifies; each kind of
    /// damage is refused with its own variant and figures.
    #[test]
    fn a_stored_controller_is_refused_with_the_figure_that_is_wrong() {
        let axis = load(DEFAULT_CONFIG, "sim.toml")
            .expect("loads")
            .axes
            .remove(1);
        let good = configured(&axis, &Standing::NoModel);
        verify_stored(&good).expect("the configured controller is its own discretisation");
        let mut a = good.clone();
        a.ts = -1.0;
        assert_eq!(
            check_stored_shape(&a),
            Err(StoredError::Timing {
                ts: -1.0,
                wc: good.wc_rad_s
            })
        );
        let mut a = good.clone();
        a.id = store::MAX_STAGE_ID + 1;
        assert!(
            matches!(check_stored_shape(&a), Err(StoredError::IdBeyond { id, .. }) if id == store::MAX_STAGE_ID + 1)
        );
        let mut a = good.clone();
        a.sections[0].b = a.sections[0].b.map(|b| 5.0 * b);
        let Err(StoredError::NotItsSections { stored, fresh }) = verify_stored(&a) else {
            panic!("sections × 5 are not its controller's");
        };
        assert!(stored.0 > 1.0 && fresh.0 < 0.1, "{stored:?} vs {fresh:?}");
        let mut a = good;
        a.fir = vec![f64::NAN];
        assert_eq!(check_stored_shape(&a), Err(StoredError::NotFinite));
    }

    /// An arm joint's stored controller moved to the other joint's state:
    /// bound to joint 1, it is refused on joint 2 naming both; unbound (a
    /// file of an earlier release), it is re-checked on joint 2's own model
    /// and runs only if it passes there — and joint 1's own file is
    /// admitted on joint 1.
    #[test]
    fn an_arm_joints_controller_moved_to_the_other_joint_is_refused_or_rechecked() {
        let mut axes = load(include_str!("../../../configs/arm.toml"), "arm.toml")
            .expect("loads")
            .axes;
        let (one, two) = (axes.remove(0), axes.remove(0));
        let (standing, _) = door::admit_configured(&one).expect("joint 1's passes");
        let mut stored = configured(&one, &standing);
        stored.id = 3;
        stored.checked_for = Some(checked_for(&one, &standing, None));
        let on_one = admit_stored(&stored, &one).expect("on its own joint");
        assert!(on_one.notes.is_empty(), "{:?}", on_one.notes);
        let Err(SetAside::Refused(why)) = admit_stored(&stored, &two) else {
            panic!("joint 1's controller admitted on joint 2");
        };
        assert!(
            why.contains("was checked for axis joint1") && why.contains("this is joint2"),
            "{why}"
        );
        let legacy = AppliedController {
            checked_for: None,
            ..stored
        };
        match admit_stored(&legacy, &two) {
            // Re-checked on joint 2's model: it says so.
            Ok(a) => assert!(
                a.notes.iter().any(|n| n.contains("re-checked")),
                "{:?}",
                a.notes
            ),
            Err(SetAside::Refused(why)) => assert!(why.contains("gate"), "{why}"),
            Err(e) => panic!("{e:?}"),
        }
    }
}
