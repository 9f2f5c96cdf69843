//! One call that answers "is this loop good?": margins and both stability checks.

use crate::controller::Controller;
use crate::error::{Result, TuningError};
use crate::margins::{MarginOptions, Margins, OpenLoop, margins};
use crate::plant::Plant;
use crate::stability::{
    ArgumentPrinciple, Matignon, MatignonOptions, argument_principle, matignon,
};
use serde::Serialize;

/// A check that either ran or does not apply to this loop.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum Check<T> {
    /// The check ran.
    Ran(T),
    /// Why it does not apply.
    NotApplicable {
        /// Always `false`.
        applicable: bool,
        /// The reason.
        reason: String,
    },
}

impl<T> Check<T> {
    fn from_result(r: Result<T>) -> Result<Self> {
        match r {
            Ok(v) => Ok(Check::Ran(v)),
            Err(TuningError::NotApplicable { reason, .. }) => Ok(Check::NotApplicable {
                applicable: false,
                reason,
            }),
            Err(e) => Err(e),
        }
    }

    /// The result if the check ran.
    pub fn ran(&self) -> Option<&T> {
        match self {
            Check::Ran(v) => Some(v),
            Check::NotApplicable { .. } => None,
        }
    }
}

/// Margins, crossovers and stability of `P·C` in unity feedback.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Analysis {
    /// Margins and every crossover in the band.
    #[serde(flatten)]
    pub margins: Margins,
    /// Closed-loop stable by the argument principle (the authoritative check).
    pub stable: bool,
    /// Which test gave `stable`: `argument-principle` (Matignon's test only
    /// where the argument principle does not apply).
    pub stability_test: &'static str,
    /// Argument-principle check.
    pub argument_principle: Check<ArgumentPrinciple>,
    /// Matignon's commensurate-order check.
    pub matignon: Check<Matignon>,
}

/// Analyses the loop over `opts`' band.
pub fn analyze(plant: &Plant, controller: &Controller, opts: &MarginOptions) -> Result<Analysis> {
    let m = margins(&OpenLoop::new(plant, controller), opts)?;
    let ap = Check::from_result(argument_principle(plant, controller))?;
    let mt = Check::from_result(matignon(plant, controller, &MatignonOptions::default()))?;
    let (stable, stability_test) = match (&ap, &mt) {
        (Check::Ran(a), _) => (a.stable, "argument-principle"),
        (_, Check::Ran(m)) => (m.stable, "matignon"),
        (
            Check::NotApplicable { reason: why_ap, .. },
            Check::NotApplicable { reason: why_mt, .. },
        ) => {
            return Err(TuningError::NotApplicable {
                test: "stability analysis",
                reason: format!(
                    "neither the argument principle ({why_ap}) nor Matignon's test ({why_mt}) applies to this loop"
                ),
            });
        }
    };
    Ok(Analysis {
        margins: m,
        stable,
        stability_test,
        argument_principle: ap,
        matignon: mt,
    })
}
