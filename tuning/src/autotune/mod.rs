//! The autotune pipeline as pure code: an experiment (a sans-IO state
//! machine, [`AnyExperiment`]) → its [`Estimates`] → a design ([`design()`]) →
//! the check on the estimate → the discrete controller at the loop rate →
//! the check on a plant ([`verify_design`], [`limited_step`]).
//!
//! Whoever owns the samples drives the experiment: `fractune autotune` feeds
//! it a simulated axis, the daemon's loop thread a live drive, and both hand
//! the [`Finished`] experiment to [`design()`]. Nothing here does I/O.

mod design;
mod experiment;
mod loop_margins;
mod request;
mod through_loop;
mod verify;

pub use design::{
    Design, Estimates, ExperimentSummary, ModelCheck, RelayEstimates, SineEstimates, StepEstimates,
    Ultimate, check_periods, design, design_on,
};
pub use experiment::{AnyExperiment, Finished};
pub use loop_margins::{LoopMargins, serialize_margin_db};
pub use request::{
    HF_RATIO, Method, NOISE_SHARE, PLAN_MARGIN, Plan, RELAY_PLAN_PERIODS, Request, STEP_BASELINE_S,
};
pub use through_loop::{ThroughLoop, step_through_loop};
pub use verify::{
    Baseline, Outcome, Verified, limited_step, limited_step_of, overshoot_over_gains, step_run,
    step_run_of, verify_design,
};
