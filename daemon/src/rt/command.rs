//! What the supervisor asks of a loop, and what the loop tells it back.
//!
//! Both travel over bounded `std::sync::mpsc::sync_channel`s: preallocated
//! slots, lock-free `try_send`/`try_recv` (the supervisor never blocks on
//! them, so no waker lock is ever taken). Everything the loop receives is
//! allocated by the supervisor, and everything the loop lets go of (a retired
//! controller, a finished experiment) is sent back to be freed there: the
//! tick neither allocates nor frees.

use fractune_tuning::autotune::{AnyExperiment, Finished};
use fractune_tuning::discrete::{DiscreteCoefficients, DiscreteState};
use fractune_tuning::experiment::Abort;

/// Capacity of each direction: far more than a supervisor draining every
/// 5 ms ever sees queued (commands and events are human-rate).
pub const CHANNEL_DEPTH: usize = 32;

/// A controller the loop runs: coefficients and their state.
#[derive(Debug)]
pub struct Active {
    /// Id in the axis's history (0: the configured initial controller).
    pub id: u64,
    /// Coefficients with the axis's output limits.
    pub coefficients: DiscreteCoefficients,
    /// State sized for them (`zero_state`); initialised bumplessly on install.
    pub state: DiscreteState,
}

impl Active {
    /// A controller with a zero state of the right shape.
    pub fn new(id: u64, coefficients: DiscreteCoefficients) -> Box<Self> {
        let state = coefficients.zero_state();
        Box::new(Active {
            id,
            coefficients,
            state,
        })
    }
}

/// Bounds of the validation window after an apply.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Validation {
    /// Length (ticks).
    pub ticks: u64,
    /// |e| above this rolls back.
    pub max_error: f64,
    /// Sign changes of `e` beyond `band` above this count roll back.
    pub max_oscillations: u32,
    /// Excursions within ±band do not count as sign changes.
    pub band: f64,
}

/// Why a loop rolled back.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RollbackReason {
    /// Asked for (`ctl rollback`).
    Requested,
    /// |e| exceeded the bound during validation.
    Error {
        /// The error seen.
        error: f64,
        /// `apply.max_error`.
        limit: f64,
    },
    /// The error oscillated during validation.
    Oscillation {
        /// Sign changes counted.
        crossings: u32,
        /// `apply.max_oscillations`.
        limit: u32,
    },
}

/// Supervisor → loop.
#[derive(Debug)]
pub enum Command {
    /// Run this experiment in place of the controller.
    Experiment {
        /// Stage id it will produce.
        id: u64,
        /// The state machine (records reserved for its longest run).
        running: Box<AnyExperiment>,
    },
    /// Stop the experiment; the controller resumes bumplessly.
    Abort,
    /// Swap in a controller bumplessly (the current one becomes the rollback target).
    Install {
        /// The controller.
        active: Box<Active>,
        /// Validation window, if any.
        validation: Option<Validation>,
    },
    /// Return to the previous controller bumplessly.
    Rollback,
    /// Leave the safe state (refused while the drive is unhealthy).
    Rearm,
}

/// Why an axis is in its safe state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultReason {
    /// No fresh feedback for longer than `safety.comm_timeout_ms`.
    StaleFeedback,
    /// The drive reports a fault.
    DriveFault,
}

impl FaultReason {
    /// Its code on the wire (and in [`super::AxisShared::fault`]).
    pub fn fault(self) -> crate::ipc::wire::Fault {
        use crate::ipc::wire::Fault;
        match self {
            FaultReason::StaleFeedback => Fault::StaleFeedback,
            FaultReason::DriveFault => Fault::DriveFault,
        }
    }
}

/// Loop → supervisor (by value: sending never allocates).
#[derive(Debug)]
#[allow(clippy::large_enum_variant)]
pub enum Event {
    /// The experiment finished; the controller runs again.
    ExperimentDone {
        /// Its stage id.
        id: u64,
        /// The spent state machine (freed by the supervisor).
        running: Box<AnyExperiment>,
        /// What it found.
        result: Finished,
    },
    /// The experiment aborted (on request or on its envelope); the controller runs again.
    ExperimentAborted {
        /// Its stage id.
        id: u64,
        /// The spent state machine.
        running: Box<AnyExperiment>,
        /// Reason and samples (`None` when aborted on request or by a fault).
        abort: Option<Abort>,
        /// Aborted because the axis went to its safe state.
        fault: bool,
    },
    /// The axis went to its safe state.
    Fault {
        /// Why.
        reason: FaultReason,
    },
    /// The axis left its safe state; the controller runs again.
    Rearmed,
    /// The controller `id` now runs.
    Installed {
        /// Its id.
        id: u64,
    },
    /// The validation window of controller `id` passed.
    Validated {
        /// Its id.
        id: u64,
    },
    /// The loop went back from `from` to `to`.
    RolledBack {
        /// The controller removed.
        from: u64,
        /// The controller running again.
        to: u64,
        /// Why.
        reason: RollbackReason,
    },
    /// A controller the loop no longer holds (to be freed by the supervisor).
    Retired(Box<Active>),
    /// A command the loop could not carry out in its current mode, handed back.
    Refused {
        /// Why.
        why: &'static str,
        /// The command.
        command: Command,
    },
}
