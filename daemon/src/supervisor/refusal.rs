//! Why the supervisor refuses a request: one variant per reason, carrying
//! its figures; [`Refusal::code`] is the reply code a client branches on and
//! `Display` the one line it shows.

use crate::ipc::control::{self, Code};
use crate::present::short;

/// What blocks an `apply` when nothing (or something else) is staged.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NotStaged {
    /// Retune `id` still runs its experiment.
    Running(u64),
    /// Retune `id` is being designed.
    Designing(u64),
    /// Retune `id` failed.
    Failed(u64),
    /// No retune since the start, or the stage was applied.
    Nothing,
}

/// A refused request.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refusal {
    /// The request did not decode.
    #[error("{0}")]
    Malformed(String),
    /// No axis of that name.
    #[error("unknown axis `{axis}` (axes: {})", known.join(", "))]
    UnknownAxis {
        /// The name asked for.
        axis: String,
        /// The axes there are.
        known: Vec<String>,
    },
    /// A setpoint that is NaN or infinite.
    #[error("setpoint {value} is not finite")]
    SetpointNotFinite {
        /// The value sent.
        value: f64,
    },
    /// A setpoint outside `[setpoint_min, setpoint_max]`.
    #[error("setpoint {} is outside [{lo}, {hi}] (setpoint_min / setpoint_max of `{axis}`)", short(*value))]
    SetpointOutside {
        /// The axis.
        axis: String,
        /// The value sent.
        value: f64,
        /// `setpoint_min`.
        lo: f64,
        /// `setpoint_max`.
        hi: f64,
    },
    /// A setpoint change while an experiment owns the output.
    #[error("an experiment runs on `{axis}`: abort it first")]
    ExperimentRunning {
        /// The axis.
        axis: String,
    },
    /// A tune while another retune runs or is designed.
    #[error("retune #{id} of `{axis}` is still in progress")]
    InProgress {
        /// The axis.
        axis: String,
        /// The retune in progress.
        id: u64,
    },
    /// A tune while an apply installs or its validation window runs.
    #[error("`{axis}` is validating an apply")]
    Validating {
        /// The axis.
        axis: String,
    },
    /// A tune while the axis follows a streamed trajectory.
    #[error(
        "`{axis}` follows a setpoint stream: stop it first (a retune works about a fixed operating point)"
    )]
    Following {
        /// The axis.
        axis: String,
    },
    /// A tune while the axis holds its safe output or runs an experiment.
    #[error("`{axis}` is not running its controller")]
    NotRunningController {
        /// The axis.
        axis: String,
    },
    /// Tune parameters the axis refuses (outside the envelope, the band, …).
    #[error(transparent)]
    BadRequest(#[from] super::retune::RequestError),
    /// The experiment cannot be built from the request.
    #[error("{0}")]
    Experiment(fractune_tuning::TuningError),
    /// A tune before the loop settled (waiting cures it).
    #[error(
        "`{axis}` is not settled (mean |e| {mean_error:.4} over the last second, at most {limit}; output drifting): wait, or raise tuning.max_start_error"
    )]
    NotSettled {
        /// The axis.
        axis: String,
        /// Mean |e| over the last second.
        mean_error: f64,
        /// `tuning.max_start_error`.
        limit: f64,
    },
    /// Every stage id is used.
    #[error("`{axis}` has used every stage id up to {max}: move old stages out of the state dir")]
    IdsExhausted {
        /// The axis.
        axis: String,
        /// The largest stage id.
        max: u64,
    },
    /// The loop's command queue is full or gone.
    #[error("the loop of `{axis}` is not taking commands")]
    LoopNotTaking {
        /// The axis.
        axis: String,
    },
    /// An apply while another is installing.
    #[error("an apply is already in progress")]
    ApplyInProgress,
    /// A rollback while an apply is installing.
    #[error("an apply is in progress")]
    RollbackDuringApply,
    /// An apply with nothing staged.
    #[error("nothing is staged on `{axis}`{}", match why {
        NotStaged::Running(id) => format!(": retune #{id} is still running its experiment (apply once it is staged and you have read `fractune ctl report {axis}`)"),
        NotStaged::Designing(id) => format!(": retune #{id} is still being designed"),
        NotStaged::Failed(id) => format!(": retune #{id} failed"),
        NotStaged::Nothing => String::new(),
    })]
    NothingStaged {
        /// The axis.
        axis: String,
        /// What the retune is doing instead.
        why: NotStaged,
    },
    /// An apply of a stage id that is not the one staged.
    #[error("#{want} is not staged on `{axis}` (#{staged} is): read its report, then apply it")]
    WrongStage {
        /// The axis.
        axis: String,
        /// The id the client saw.
        want: u64,
        /// The id staged.
        staged: u64,
    },
    /// The gate refused the staged design.
    #[error("#{id} refused by the gate: {}", reasons.join("; "))]
    GateRefused {
        /// The stage.
        id: u64,
        /// Each failed check.
        reasons: Vec<String>,
    },
    /// The staged design cannot be turned into the loop's coefficients.
    #[error("{reason}")]
    NotInstallable {
        /// Why.
        reason: String,
    },
    /// An abort with no experiment running.
    #[error("no experiment runs on `{axis}`")]
    NoExperiment {
        /// The axis.
        axis: String,
    },
    /// A rollback with no previous controller.
    #[error("`{axis}` has no previous controller")]
    NoPrevious {
        /// The axis.
        axis: String,
    },
    /// A re-arm of an axis that is not in its safe state.
    #[error("`{axis}` is not in its safe state")]
    NotInSafeState {
        /// The axis.
        axis: String,
    },
    /// A re-arm while the drive is still unhealthy.
    #[error("`{axis}`: the drive is not healthy ({why}): re-arm once it is back")]
    DriveNotHealthy {
        /// The axis.
        axis: String,
        /// Stale feedback, or the link's last error.
        why: String,
    },
    /// A report request before any retune.
    #[error("no retune of `{axis}` since the daemon started")]
    NoReport {
        /// The axis.
        axis: String,
    },
}

impl Refusal {
    /// The reply code clients branch on.
    pub fn code(&self) -> Code {
        use Refusal::*;
        match self {
            Malformed(_)
            | SetpointNotFinite { .. }
            | SetpointOutside { .. }
            | BadRequest(_)
            | Experiment(_) => Code::Invalid,
            UnknownAxis { .. } => Code::UnknownAxis,
            ExperimentRunning { .. }
            | InProgress { .. }
            | Validating { .. }
            | NotRunningController { .. }
            | Following { .. }
            | ApplyInProgress
            | RollbackDuringApply
            | DriveNotHealthy { .. } => Code::Busy,
            NotSettled { .. } => Code::NotSettled,
            IdsExhausted { .. } | LoopNotTaking { .. } | NotInstallable { .. } => Code::Failed,
            NothingStaged { .. } | WrongStage { .. } => Code::NothingStaged,
            GateRefused { .. } => Code::Refused,
            NoExperiment { .. } | NoPrevious { .. } | NotInSafeState { .. } | NoReport { .. } => {
                Code::Nothing
            }
        }
    }

    /// The reply carrying it.
    pub fn reply(&self) -> control::Response {
        control::Response {
            code: self.code().wire(),
            message: control::pack(&self.to_string()),
            ..control::Response::default()
        }
    }
}
