//! The wire: every `#[repr(C)]` type the control service carries
//! ([`Request`], [`Response`]), its codes (each a `#[repr(u32)]` enum with
//! `wire`, `from_wire`, `name` and `ALL`: [`Code`], [`Kind`], [`TuneMethod`],
//! [`RetuneState`], [`StatusFlag`], [`Outcome`], [`Mode`], [`TickFlag`],
//! [`Fault`], [`Checked`], [`Notice`]), its version
//! and its layouts, as other languages must mirror them. The loops (`rt`)
//! and the service (`control`) build on it; it names neither.
//!
//! Every `#[repr(C)]` type on the wire carries [`VERSION`] in its iceoryx2
//! type name (`FractuneRequest.v4`): iceoryx2 refuses to open a service whose
//! types differ in name, size or alignment, so a client and a daemon of
//! incompatible versions never exchange garbage; [`mismatch`] turns that
//! refusal into one line naming both versions. [`layouts`] lists every
//! field's name, offset and size (`fractune ctl layouts`), which the Python
//! client's test compares with its ctypes structures.

use super::Telemetry;
use iceoryx2::prelude::*;
use serde_json::{Value, json};

/// The version of the IPC wire (the layouts and the meaning of their
/// values). Raised on any change a client of the previous version would
/// misread.
pub const VERSION: u32 = 4;

/// A code on the wire: a `#[repr(u32)]` enum with its wire value, the
/// value's name users and scripts see, and the list of every value (what
/// [`describe`] prints and the Python client mirrors).
macro_rules! wire_codes {
    ($(#[$meta:meta])* pub enum $name:ident {
        $($(#[$vmeta:meta])* $variant:ident = $value:expr => $text:literal,)+
    }) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        #[repr(u32)]
        pub enum $name {
            $($(#[$vmeta])* $variant = $value,)+
        }

        impl $name {
            /// Every value, in wire order.
            pub const ALL: &'static [$name] = &[$($name::$variant,)+];

            /// The value as the wire carries it.
            pub const fn wire(self) -> u32 {
                self as u32
            }

            /// The value a wire word names (`None`: not one of ours).
            pub fn from_wire(v: u32) -> Option<Self> {
                Self::ALL.iter().copied().find(|c| c.wire() == v)
            }

            /// The name users and scripts see.
            pub const fn name(self) -> &'static str {
                match self {
                    $($name::$variant => $text,)+
                }
            }

            /// The name of a wire word (`unknown` for none of ours).
            pub fn name_of(v: u32) -> &'static str {
                Self::from_wire(v).map_or("unknown", Self::name)
            }

            /// Every value as `{name: wire value}` (for [`describe`]).
            pub fn table() -> serde_json::Map<String, Value> {
                Self::ALL
                    .iter()
                    .map(|c| (c.name().to_string(), json!(c.wire())))
                    .collect()
            }
        }
    };
}

/// The bits of a flag word: set, tested and listed by their enum.
macro_rules! wire_bits {
    ($name:ident) => {
        impl $name {
            /// Whether this flag is set in `bits`.
            pub const fn is_set(self, bits: u32) -> bool {
                bits & self.wire() != 0
            }

            /// `bits` with this flag set when `on`.
            pub const fn put(self, bits: u32, on: bool) -> u32 {
                if on { bits | self.wire() } else { bits }
            }
        }
    };
}

wire_codes! {
    /// What an axis is doing (telemetry and status `mode`).
    pub enum Mode {
        /// Running its controller.
        Controller = 0 => "controller",
        /// Running an experiment in place of the controller.
        Experiment = 1 => "experiment",
        /// Holding its safe output.
        Safe = 2 => "safe",
    }
}

wire_codes! {
    /// Telemetry flag bits of one tick (status `flags` carries `Validating` too).
    pub enum TickFlag {
        /// The output was clamped on this tick.
        Clamped = 1 => "clamped",
        /// The tick overran its deadline.
        Overrun = 1 << 1 => "overrun",
        /// A validation window after an apply runs.
        Validating = 1 << 2 => "validating",
    }
}
wire_bits!(TickFlag);

wire_codes! {
    /// Why an axis holds its safe output ([`Response`] via the loop's
    /// `fault` word; 0: it does not).
    pub enum Fault {
        /// No fault.
        None = 0 => "none",
        /// No fresh feedback within `safety.comm_timeout_ms`.
        StaleFeedback = 1 => "stale-feedback",
        /// The drive reports a fault.
        DriveFault = 2 => "drive-fault",
        /// The drive has not sent its first feedback yet (it starts by itself).
        WaitingForDrive = 3 => "waiting-for-drive",
    }
}

/// Longest axis name on the wire.
pub const NAME_LEN: usize = 32;
/// Longest reply message.
pub const MESSAGE_LEN: usize = 256;

wire_codes! {
    /// Request kinds ([`Request::kind`]).
    pub enum Kind {
        /// Names of all axes (in the message, comma-separated).
        List = 1 => "list",
        /// Status of one axis.
        Status = 2 => "status",
        /// Set an axis's setpoint to `value`.
        Setpoint = 3 => "setpoint",
        /// Start a retune experiment (`method`, `wc_rad_s`, `pm_deg`,
        /// `amplitude`; NaN: the axis default).
        Tune = 4 => "tune",
        /// Abort the running experiment.
        Abort = 5 => "abort",
        /// Apply the staged controller (through the gate); `value`: the
        /// stage id the client expects (0: whatever is staged).
        Apply = 6 => "apply",
        /// Return to the previous controller.
        Rollback = 7 => "rollback",
        /// Where the latest stage's report is (its directory, in the message).
        Report = 8 => "report",
        /// Leave the safe state (once the drive is healthy).
        Rearm = 9 => "rearm",
    }
}

wire_codes! {
    /// Retune methods of a [`Kind::Tune`] request ([`Request::method`]).
    pub enum TuneMethod {
        /// The axis's configured default.
        Default = 0 => "default",
        /// Relay with artificial delay → PI^λD^μ.
        Relay = 1 => "relay",
        /// Sine test → FO-KC FO-PI.
        Sine = 2 => "sine",
        /// Step test → identification → AFOPI FO-PI.
        Step = 3 => "step",
    }
}

wire_codes! {
    /// Retune states of an axis ([`Response::retune`]).
    pub enum RetuneState {
        /// Nothing staged, nothing running.
        Idle = 0 => "idle",
        /// An experiment runs.
        Running = 1 => "running",
        /// The experiment finished; the design is being computed.
        Designing = 2 => "designing",
        /// A design is staged (see [`StatusFlag::GatePassed`]).
        Staged = 3 => "staged",
        /// The last retune failed (message says why).
        Failed = 4 => "failed",
    }
}

wire_codes! {
    /// [`Response::flags`] bits.
    pub enum StatusFlag {
        /// A validation window after an apply runs (the loop's own
        /// [`TickFlag::Validating`], passed through).
        Validating = TickFlag::Validating.wire() => "validating",
        /// The staged design passes the apply gate.
        GatePassed = 1 << 8 => "gate_passed",
        /// A previous controller exists (rollback possible).
        CanRollBack = 1 << 9 => "can_roll_back",
        /// The loop is settled: an experiment may start.
        Settled = 1 << 10 => "settled",
    }
}
wire_bits!(StatusFlag);

wire_codes! {
    /// What last happened to an axis's controller ([`Response::outcome`]).
    pub enum Outcome {
        /// Nothing since the daemon started.
        None = 0 => "none",
        /// An apply was sent to the loop (warming up).
        Applying = 1 => "applying",
        /// The loop runs the applied controller (its validation window, if any, runs).
        Applied = 2 => "applied",
        /// The applied controller passed its validation window.
        Validated = 3 => "validated",
        /// The gate refused the staged design (the message names each check).
        Refused = 4 => "refused",
        /// Rolled back on request.
        RolledBack = 5 => "rolled-back",
        /// Rolled back by the validation window (the message has the figure and the limit).
        ValidationRollback = 6 => "validation-rollback",
        /// The loop runs a controller that could not be persisted (a restart
        /// would run an older one); the message says why.
        NotPersisted = 7 => "not-persisted",
    }
}

wire_codes! {
    /// How the running controller got through the door ([`Response::checked`]).
    pub enum Checked {
        /// It passed the gate.
        Passed = 0 => "passed",
        /// The axis has no model (`apply.allow_unchecked_start`).
        NoModel = 1 => "unchecked: no model",
        /// It failed and runs forced (`apply.force_configured_controller`).
        Forced = 2 => "unchecked: forced",
    }
}

wire_codes! {
    /// A reply's code ([`Response::code`]).
    pub enum Code {
        /// Done.
        Ok = 0 => "ok",
        /// No axis of that name.
        UnknownAxis = 1 => "unknown-axis",
        /// The request is malformed or its value is refused.
        Invalid = 2 => "invalid",
        /// The axis is busy (an experiment or validation runs).
        Busy = 3 => "busy",
        /// Nothing to act on (nothing staged, no previous controller, no report).
        Nothing = 4 => "nothing",
        /// The staged design fails the apply gate.
        Refused = 5 => "refused",
        /// The daemon failed (I/O); the message says what.
        Failed = 6 => "failed",
        /// The loop is not settled yet (a retune waits for it): the request
        /// was fine, waiting will cure it.
        NotSettled = 7 => "not-settled",
        /// `apply` with nothing staged (nothing designed yet, an experiment
        /// still running, or the last retune failed): refused at once.
        NothingStaged = 8 => "nothing-staged",
    }
}

wire_codes! {
    /// The event ids of an axis's event service (`{prefix}/{axis}/events`).
    pub enum Notice {
        /// A retune finished and its design is staged.
        Staged = 1 => "staged",
        /// A retune failed (experiment aborted or design refused).
        Failed = 2 => "failed",
        /// The axis went to its safe state (stale feedback or a drive fault).
        Fault = 3 => "fault",
        /// A staged controller was applied.
        Applied = 4 => "applied",
        /// The axis rolled back (on request or after a failed validation).
        RolledBack = 5 => "rolled_back",
        /// The validation window after an apply passed.
        Validated = 6 => "validated",
        /// The axis left its safe state.
        Rearmed = 7 => "rearmed",
    }
}

impl Notice {
    /// Its iceoryx2 event id.
    pub const fn id(self) -> usize {
        self as usize
    }
}

/// A request.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("FractuneRequest.v4")]
pub struct Request {
    /// A [`Kind`].
    pub kind: u32,
    /// A [`TuneMethod`] (tune only).
    pub method: u32,
    /// Axis name, NUL-padded UTF-8.
    pub axis: [u8; NAME_LEN],
    /// Argument (setpoint).
    pub value: f64,
    /// Tune: crossover (rad/s); NaN: the axis default.
    pub wc_rad_s: f64,
    /// Tune: phase margin (deg); NaN: the axis default.
    pub pm_deg: f64,
    /// Tune: excitation amplitude; NaN: the axis default.
    pub amplitude: f64,
}

impl Request {
    /// A request of `kind` on `axis` with every tune parameter at its default.
    pub fn new(kind: Kind, axis: &str) -> Self {
        Request {
            kind: kind.wire(),
            method: TuneMethod::Default.wire(),
            axis: pack(axis),
            value: 0.0,
            wc_rad_s: f64::NAN,
            pm_deg: f64::NAN,
            amplitude: f64::NAN,
        }
    }
}

/// A reply's retune part: where the axis's retune stands and what its staged
/// design predicts.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("FractuneRetuneStatus.v4")]
pub struct RetuneStatus {
    /// A [`RetuneState`].
    pub state: u32,
    /// The running experiment's stage (`fractune_tuning::experiment::Stage`
    /// code; 0: none).
    pub experiment_stage: u32,
    /// Id of the staged (or last) retune; 0: none.
    pub stage_id: u64,
    /// Seconds the running experiment has run.
    pub elapsed_s: f64,
    /// The running experiment's planned duration (s; NaN: none running).
    pub planned_s: f64,
    /// Relay tests or sine periods done in that stage.
    pub experiment_done: u32,
    /// Of how many (0: no fixed count).
    pub experiment_total: u32,
    /// Predicted phase margin of the staged design (deg); NaN: none.
    pub staged_pm_deg: f64,
    /// Predicted (or simulator-checked) gain margin of the staged design (dB):
    /// how far the loop gain may rise; +∞: no limit; NaN: unknown.
    pub staged_gm_db: f64,
    /// Its gain decrease margin (dB): how far the loop gain may fall; +∞: no
    /// limit; NaN: unknown.
    pub staged_gm_decrease_db: f64,
    /// Seconds from the last retune's request to its stage or failure (NaN: none yet).
    pub last_retune_s: f64,
}

impl Default for RetuneStatus {
    fn default() -> Self {
        RetuneStatus {
            state: RetuneState::Idle.wire(),
            experiment_stage: 0,
            stage_id: 0,
            elapsed_s: 0.0,
            planned_s: f64::NAN,
            experiment_done: 0,
            experiment_total: 0,
            staged_pm_deg: f64::NAN,
            staged_gm_db: f64::NAN,
            staged_gm_decrease_db: f64::NAN,
            last_retune_s: f64::NAN,
        }
    }
}

/// A reply's controller part: what runs, what last happened to it.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("FractuneControllerStatus.v4")]
pub struct ControllerStatus {
    /// Id of the controller running (0: the configured one).
    pub active_id: u64,
    /// The controller (retune) id the outcome is about.
    pub outcome_id: u64,
    /// What last happened to the axis's controller: an [`Outcome`].
    pub outcome: u32,
    /// 1 when the controller running is persisted (a restart runs it).
    pub persisted: u32,
    /// How the running controller got through the door: a [`Checked`].
    pub checked: u32,
    /// Reserved (keeps the counters 8-byte aligned); 0.
    pub reserved: u32,
    /// Applied controllers that passed their validation window.
    pub validations_passed: u64,
    /// Applied controllers the validation window rolled back.
    pub validation_rollbacks: u64,
}

impl Default for ControllerStatus {
    fn default() -> Self {
        ControllerStatus {
            active_id: 0,
            outcome_id: 0,
            outcome: Outcome::None.wire(),
            persisted: 1,
            checked: Checked::Passed.wire(),
            reserved: 0,
            validations_passed: 0,
            validation_rollbacks: 0,
        }
    }
}

/// A reply's drive part: the link's health.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("FractuneDriveStatus.v4")]
pub struct DriveStatus {
    /// Feedback samples delivered.
    pub samples: u64,
    /// Failed exchanges.
    pub errors: u64,
    /// Of those, protocol exceptions and malformed replies.
    pub exceptions: u64,
    /// Times it was established.
    pub connects: u64,
    /// 1 when connected.
    pub connected: u32,
    /// Code of the latest failure (`fractune_drivers::LinkError::code`).
    pub last_error: u32,
    /// The drive's state word (a CiA 402 statusword; 0: none).
    pub status: u32,
    /// The drive's last EMCY code (0: none).
    pub emcy: u32,
}

/// A reply's timing part: the loop's deadlines since the start.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("FractuneTimingStatus.v4")]
pub struct TimingStatus {
    /// Periods measured.
    pub periods: u64,
    /// Ticks that overran their deadline.
    pub overruns: u64,
    /// Deadlines skipped after overruns.
    pub skipped: u64,
    /// Median period error |period − nominal| (µs).
    pub p50_us: f64,
    /// Its 99th percentile (µs; the upper edge of its 1 µs bin).
    pub p99_us: f64,
    /// Its maximum (µs).
    pub max_us: f64,
}

/// A reply's stream part: the setpoint trajectory a client streams
/// (counted by the rules of `rt::stream`).
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("FractuneStreamStatus.v4")]
pub struct StreamStatus {
    /// Samples received.
    pub received: u64,
    /// Samples taken as the setpoint.
    pub applied: u64,
    /// Samples that arrived more than a period after they were due.
    pub late: u64,
    /// Samples missing from the numbering.
    pub lost: u64,
    /// Samples dropped as out of order or repeated.
    pub out_of_order: u64,
    /// Samples dropped as not finite or outside the setpoint range.
    pub out_of_range: u64,
    /// Samples due while an experiment owned the output (not used).
    pub held: u64,
    /// Ticks the tracking error was summed over.
    pub error_ticks: u64,
    /// Mean squared tracking error since the stream's first sample (NaN: none).
    pub mse: f64,
    /// Largest |e| over those ticks.
    pub max_error: f64,
    /// An arm joint: the gripper's mean squared x error since the arm's
    /// stream started (m², sampled every supervisor cycle; NaN: none).
    pub task_mse_x: f64,
    /// Its y error (m²; NaN: none).
    pub task_mse_y: f64,
    /// Samples of the task-space figures.
    pub task_samples: u64,
    /// 0 idle, 1 following, 2 stopped (holding the last setpoint).
    pub state: u32,
    /// Reserved; 0.
    pub reserved: u32,
}

/// A reply: the code and the loop's values, then one part each for the
/// retune, the controller, the drive, the timing and the setpoint stream.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("FractuneResponse.v4")]
pub struct Response {
    /// A [`Code`] as its wire value ([`Response::code`] reads it).
    pub code: u32,
    /// A [`Mode`].
    pub mode: u32,
    /// [`StatusFlag`] bits.
    pub flags: u32,
    /// Reserved (keeps the values 8-byte aligned); 0.
    pub reserved: u32,
    /// Ticks run.
    pub ticks: u64,
    /// Setpoint.
    pub setpoint: f64,
    /// Last measurement.
    pub measurement: f64,
    /// Last output.
    pub output: f64,
    /// Loop rate (Hz).
    pub rate_hz: f64,
    /// The retune.
    pub retune: RetuneStatus,
    /// The controller.
    pub controller: ControllerStatus,
    /// The drive link.
    pub drive: DriveStatus,
    /// The loop's timing.
    pub timing: TimingStatus,
    /// The setpoint stream.
    pub stream: StreamStatus,
    /// Human-readable message (NUL-padded UTF-8).
    pub message: [u8; MESSAGE_LEN],
}

impl Response {
    /// The reply's code (`None`: a value this build does not know).
    pub fn code(&self) -> Option<Code> {
        Code::from_wire(self.code)
    }

    /// The axis's mode (`None`: a value this build does not know).
    pub fn mode(&self) -> Option<Mode> {
        Mode::from_wire(self.mode)
    }

    /// The retune's state (`None`: a value this build does not know).
    pub fn retune(&self) -> Option<RetuneState> {
        RetuneState::from_wire(self.retune.state)
    }

    /// What last happened to the controller (`None`: unknown value).
    pub fn outcome(&self) -> Option<Outcome> {
        Outcome::from_wire(self.controller.outcome)
    }

    /// Whether `flag` is set.
    pub fn has(&self, flag: StatusFlag) -> bool {
        flag.is_set(self.flags)
    }
}

impl Default for Response {
    fn default() -> Self {
        Response {
            code: Code::Ok.wire(),
            mode: Mode::Controller.wire(),
            flags: 0,
            reserved: 0,
            ticks: 0,
            setpoint: 0.0,
            measurement: 0.0,
            output: 0.0,
            rate_hz: 0.0,
            retune: RetuneStatus::default(),
            controller: ControllerStatus::default(),
            drive: DriveStatus::default(),
            timing: TimingStatus::default(),
            stream: StreamStatus::default(),
            message: [0; MESSAGE_LEN],
        }
    }
}

/// Copies `text` into a NUL-padded buffer (truncated on a char boundary).
pub fn pack<const N: usize>(text: &str) -> [u8; N] {
    let mut out = [0u8; N];
    let mut end = text.len().min(N);
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    out[..end].copy_from_slice(&text.as_bytes()[..end]);
    out
}

/// The text of a NUL-padded buffer.
pub fn unpack(bytes: &[u8]) -> String {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

/// One field: its name, byte offset and size.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Field {
    /// The field's name (the same in every language).
    pub name: &'static str,
    /// Its offset in the structure (bytes).
    pub offset: usize,
    /// Its size (bytes).
    pub size: usize,
    /// Its alignment (bytes).
    pub align: usize,
}

/// One structure on the wire.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Layout {
    /// Its iceoryx2 type name (with the version).
    pub type_name: &'static str,
    /// `size_of`.
    pub size: usize,
    /// `align_of`.
    pub align: usize,
    /// Every field, in order.
    pub fields: Vec<Field>,
}

/// The size and alignment of a field's type, through a closure's inference.
const fn size_align_of_field<T, F>(_: fn(&T) -> &F) -> (usize, usize) {
    (std::mem::size_of::<F>(), std::mem::align_of::<F>())
}

macro_rules! layout {
    ($t:ty, $name:literal, $($f:ident),+ $(,)?) => {
        Layout {
            type_name: $name,
            size: std::mem::size_of::<$t>(),
            align: std::mem::align_of::<$t>(),
            fields: vec![$(Field {
                name: stringify!($f),
                offset: std::mem::offset_of!($t, $f),
                size: size_align_of_field(|x: &$t| &x.$f).0,
                align: size_align_of_field(|x: &$t| &x.$f).1,
            }),+],
        }
    };
}

/// Every structure on the wire.
pub fn layouts() -> Vec<Layout> {
    vec![
        layout!(
            Telemetry,
            "FractuneTelemetry.v4",
            time_ns,
            seq,
            setpoint,
            measurement,
            output,
            error,
            mode,
            flags,
            tick
        ),
        layout!(
            Request,
            "FractuneRequest.v4",
            kind,
            method,
            axis,
            value,
            wc_rad_s,
            pm_deg,
            amplitude
        ),
        layout!(
            Response,
            "FractuneResponse.v4",
            code,
            mode,
            flags,
            reserved,
            ticks,
            setpoint,
            measurement,
            output,
            rate_hz,
            retune,
            controller,
            drive,
            timing,
            stream,
            message,
        ),
        layout!(
            RetuneStatus,
            "FractuneRetuneStatus.v4",
            state,
            experiment_stage,
            stage_id,
            elapsed_s,
            planned_s,
            experiment_done,
            experiment_total,
            staged_pm_deg,
            staged_gm_db,
            staged_gm_decrease_db,
            last_retune_s,
        ),
        layout!(
            ControllerStatus,
            "FractuneControllerStatus.v4",
            active_id,
            outcome_id,
            outcome,
            persisted,
            checked,
            reserved,
            validations_passed,
            validation_rollbacks,
        ),
        layout!(
            DriveStatus,
            "FractuneDriveStatus.v4",
            samples,
            errors,
            exceptions,
            connects,
            connected,
            last_error,
            status,
            emcy,
        ),
        layout!(
            TimingStatus,
            "FractuneTimingStatus.v4",
            periods,
            overruns,
            skipped,
            p50_us,
            p99_us,
            max_us,
        ),
        layout!(
            StreamStatus,
            "FractuneStreamStatus.v4",
            received,
            applied,
            late,
            lost,
            out_of_order,
            out_of_range,
            held,
            error_ticks,
            mse,
            max_error,
            task_mse_x,
            task_mse_y,
            task_samples,
            state,
            reserved,
        ),
        layout!(
            super::SetpointSample,
            "FractuneSetpoint.v4",
            time_ns,
            seq,
            value
        ),
    ]
}

/// The layouts and the constants a client needs, as `fractune ctl layouts`
/// prints them.
pub fn describe() -> Value {
    let types: serde_json::Map<String, Value> = layouts()
        .into_iter()
        .map(|l| {
            let fields: Vec<Value> = l
                .fields
                .iter()
                .map(|f| json!({"name": f.name, "offset": f.offset, "size": f.size}))
                .collect();
            (
                l.type_name.to_string(),
                json!({"size": l.size, "align": l.align, "fields": fields}),
            )
        })
        .collect();
    json!({
        "wire_version": VERSION,
        "types": types,
        "constants": {
            "NAME_LEN": NAME_LEN,
            "MESSAGE_LEN": MESSAGE_LEN,
            "TELEMETRY_BUFFER": super::TELEMETRY_BUFFER,
            "SETPOINT_BUFFER": super::SETPOINT_BUFFER,
            "SETPOINT_PUBLISHERS": super::SETPOINT_PUBLISHERS,
        },
        "codes": Code::table(),
        "kinds": Kind::table(),
        "methods": TuneMethod::table(),
        "modes": Mode::table(),
        "tick_flags": TickFlag::table(),
        "flags": StatusFlag::table(),
        "events": Notice::table(),
        "retune_states": RetuneState::table(),
        "outcomes": Outcome::table(),
        "checked": Checked::table(),
        "faults": Fault::table(),
    })
}

/// The type name an existing service of `name` carries (its request's for
/// request-response, its payload's for publish-subscribe), if any.
fn existing_type(name: &str, pattern: MessagingPattern) -> Option<String> {
    let service_name: ServiceName = name.try_into().ok()?;
    let details = ipc::Service::details(
        &service_name,
        iceoryx2::config::Config::global_config(),
        pattern,
    )
    .ok()??;
    use iceoryx2::service::static_config::message_type_details::TypeDetail;
    let s = &details.static_details;
    let payload = match pattern {
        MessagingPattern::RequestResponse => {
            &s.request_response().request_message_type_details().payload
        }
        _ => &s.publish_subscribe().message_type_details().payload,
    };
    Some(TypeDetail::type_name(payload).to_string())
}

/// The version a type name carries (`FractuneRequest.v2` → 2; the first
/// release's unversioned names → 1).
fn version_of(type_name: &str) -> Option<u32> {
    match type_name.rsplit_once(".v") {
        Some((_, v)) => v.parse().ok(),
        None => type_name.starts_with("Fractune").then_some(1),
    }
}

/// One line for a service this client could not open because its types
/// are not this client's: both versions, and what to do.
pub fn mismatch(name: &str, pattern: MessagingPattern, ours: &str) -> String {
    let theirs = existing_type(name, pattern);
    let version = theirs.as_deref().and_then(version_of);
    format!(
        "`{name}` speaks {} and this client wire version {VERSION} ({ours}): the daemon and this client are of different fractune releases; use the client of the daemon's release",
        match (&theirs, version) {
            (Some(t), Some(v)) => format!("wire version {v} ({t})"),
            (Some(t), None) => format!("another wire ({t})"),
            _ => "another wire".to_string(),
        }
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every byte of each structure is one field's or the padding its
    /// alignment needs: a field missing from [`layouts`] (added to the
    /// struct only) would leave a hole or a size mismatch.
    #[test]
    fn the_listed_fields_tile_every_structure() {
        for l in layouts() {
            let mut end = 0usize;
            for f in &l.fields {
                let aligned = end.div_ceil(f.align) * f.align;
                assert!(
                    f.offset == aligned,
                    "{}.{}: at {}, the previous field ends at {end}",
                    l.type_name,
                    f.name,
                    f.offset
                );
                end = f.offset + f.size;
            }
            assert_eq!(
                end.div_ceil(l.align) * l.align,
                l.size,
                "{}: the fields end at {end}, the struct is {} bytes",
                l.type_name,
                l.size
            );
        }
    }

    /// Every code of every enum round-trips through its wire value, names
    /// are unique within an enum, and [`describe`] lists every one of them
    /// (a variant added to an enum is on the list by construction).
    #[test]
    fn every_wire_code_round_trips_and_is_described() {
        fn check<T: Copy + PartialEq + std::fmt::Debug>(
            key: &str,
            all: &[T],
            wire: fn(T) -> u32,
            from: fn(u32) -> Option<T>,
            name: fn(T) -> &'static str,
        ) {
            let described = describe();
            let table = described[key].as_object().expect(key);
            assert_eq!(table.len(), all.len(), "{key}: every value described");
            let mut names = std::collections::HashSet::new();
            for &c in all {
                assert_eq!(from(wire(c)), Some(c), "{key}: {c:?}");
                assert!(names.insert(name(c)), "{key}: `{}` twice", name(c));
                assert_eq!(table[name(c)], json!(wire(c)), "{key}: {c:?}");
            }
            assert_eq!(from(0xdead_beef), None, "{key}");
        }
        check("codes", Code::ALL, Code::wire, Code::from_wire, Code::name);
        check("kinds", Kind::ALL, Kind::wire, Kind::from_wire, Kind::name);
        check(
            "methods",
            TuneMethod::ALL,
            TuneMethod::wire,
            TuneMethod::from_wire,
            TuneMethod::name,
        );
        check("modes", Mode::ALL, Mode::wire, Mode::from_wire, Mode::name);
        check(
            "tick_flags",
            TickFlag::ALL,
            TickFlag::wire,
            TickFlag::from_wire,
            TickFlag::name,
        );
        check(
            "flags",
            StatusFlag::ALL,
            StatusFlag::wire,
            StatusFlag::from_wire,
            StatusFlag::name,
        );
        check(
            "events",
            Notice::ALL,
            Notice::wire,
            Notice::from_wire,
            Notice::name,
        );
        check(
            "retune_states",
            RetuneState::ALL,
            RetuneState::wire,
            RetuneState::from_wire,
            RetuneState::name,
        );
        check(
            "outcomes",
            Outcome::ALL,
            Outcome::wire,
            Outcome::from_wire,
            Outcome::name,
        );
        check(
            "checked",
            Checked::ALL,
            Checked::wire,
            Checked::from_wire,
            Checked::name,
        );
        check(
            "faults",
            Fault::ALL,
            Fault::wire,
            Fault::from_wire,
            Fault::name,
        );
        // Flag words: one bit each, no two sharing one.
        for bits in [
            TickFlag::ALL.iter().map(|f| f.wire()).collect::<Vec<_>>(),
            StatusFlag::ALL.iter().map(|f| f.wire()).collect(),
        ] {
            assert!(bits.iter().all(|b| b.count_ones() == 1), "{bits:?}");
            assert_eq!(
                bits.iter().fold(0, |a, b| a | b).count_ones() as usize,
                bits.len()
            );
        }
        assert_eq!(StatusFlag::Validating.wire(), TickFlag::Validating.wire());
    }

    #[test]
    fn every_type_name_carries_the_wire_version() {
        // SAFETY: `type_name` only returns a `&'static str`; its documented
        // precondition binds the trait's implementers (equal layouts across
        // languages: what this module's tests check), not its callers.
        let declared = unsafe {
            [
                <Telemetry as ZeroCopySend>::type_name(),
                <Request as ZeroCopySend>::type_name(),
                <Response as ZeroCopySend>::type_name(),
                <RetuneStatus as ZeroCopySend>::type_name(),
                <ControllerStatus as ZeroCopySend>::type_name(),
                <DriveStatus as ZeroCopySend>::type_name(),
                <TimingStatus as ZeroCopySend>::type_name(),
                <StreamStatus as ZeroCopySend>::type_name(),
                <super::super::SetpointSample as ZeroCopySend>::type_name(),
            ]
        };
        let listed: Vec<&str> = layouts().iter().map(|l| l.type_name).collect();
        assert_eq!(
            listed, declared,
            "the names iceoryx2 sees are the ones listed"
        );
        for l in layouts() {
            assert_eq!(version_of(l.type_name), Some(VERSION), "{}", l.type_name);
        }
        assert_eq!(version_of("FractuneRequest"), Some(1));
        assert_eq!(version_of("SomethingElse"), None);
    }
}
