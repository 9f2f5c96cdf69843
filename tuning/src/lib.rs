//! # fractune-tuning
//!
//! Pure numerics for fractional-order (FO) control: exact frequency responses
//! of plants and FO controllers, margins, stability, and the design methods of
//! the four papers this project implements:
//!
//! * FO-KC forbidden-region tuning of an FO-PI ([`design::fo_kc`], fo-kc eq. 1-8);
//! * the gain-margin-maximising FO-PI of the AFOPI toolbox ([`design::afopi`], afopi eq. 18-24);
//! * Monje–Vinagre relay tuning of PI^λD^μ ([`design::relay_fopid`], relay eq. 1-13);
//! * integer baselines (Ziegler–Nichols, Åström–Hägglund, SIMC).
//!
//! No I/O, no threads, no logging: every function is a deterministic map
//! from inputs to outputs, so the daemon can call it from anywhere.
//!
//! ```
//! use fractune_tuning::{Plant, design::{afopi, AfopiSpec}};
//! // VTOL model of the AFOPI paper, eq. 36.
//! let vtol = Plant::tf(&[4.27], &[0.1817, 0.1449, 1.0], 0.8)?;
//! let d = afopi(&vtol, &AfopiSpec::new(0.4, 75.0))?;
//! let fractune_tuning::Controller::FoPi { lambda, .. } = d.controller else { unreachable!() };
//! assert!((lambda - 0.932).abs() < 1e-9);
//! assert!((d.gain_margin_db - 6.70).abs() < 0.01);
//! # Ok::<(), fractune_tuning::TuningError>(())
//! ```
#![forbid(unsafe_code)]

pub mod analysis;
pub mod auto_discrete;
pub mod autotune;
pub mod controller;
pub mod design;
pub mod discrete;
pub mod error;
pub mod experiment;
pub mod frequency;
pub mod identify;
pub mod margins;
mod numeric;
pub mod optimize;
pub mod plant;
pub mod poly;
pub mod rng;
pub mod simulate;
pub mod stability;

pub use analysis::{Analysis, analyze};
pub use controller::{Controller, StandardForm};
pub use error::{Result, TuningError};
pub use frequency::FrequencyResponse;
pub use margins::{MarginOptions, Margins, OpenLoop};
pub use plant::{Plant, PlantSpec};
