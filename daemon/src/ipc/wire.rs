//! The wire: every `#[repr(C)]` type the control service carries
//! ([`Request`], [`Response`]), its codes ([`Code`], [`kind`], [`method`],
//! [`retune`], [`flags`], [`outcome`], [`mode`], [`tick_flag`]), its version
//! and its layouts, as other languages must mirror them. The loops (`rt`)
//! and the service (`control`) build on it; it names neither.
//!
//! Every `#[repr(C)]` type on the wire carries [`VERSION`] in its iceoryx2
//! type name (`FractuneRequest.v2`): iceoryx2 refuses to open a service whose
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
pub const VERSION: u32 = 2;

/// What an axis is doing (telemetry and status `mode`).
pub mod mode {
    /// Running its controller.
    pub const CONTROLLER: u32 = 0;
    /// Running an experiment in place of the controller.
    pub const EXPERIMENT: u32 = 1;
    /// Holding its safe output.
    pub const SAFE: u32 = 2;
}

/// Telemetry flag bits of one tick (status `flags` carries `VALIDATING` too).
pub mod tick_flag {
    /// The output was clamped on this tick.
    pub const CLAMPED: u32 = 1;
    /// The tick overran its deadline.
    pub const OVERRUN: u32 = 1 << 1;
    /// A validation window after an apply runs.
    pub const VALIDATING: u32 = 1 << 2;
}

/// Longest axis name on the wire.
pub const NAME_LEN: usize = 32;
/// Longest reply message.
pub const MESSAGE_LEN: usize = 256;

/// Request kinds.
pub mod kind {
    /// Names of all axes (in the message, comma-separated).
    pub const LIST: u32 = 1;
    /// Status of one axis.
    pub const STATUS: u32 = 2;
    /// Set an axis's setpoint to `value`.
    pub const SETPOINT: u32 = 3;
    /// Start a retune experiment (`method`, `wc_rad_s`, `pm_deg`, `amplitude`; NaN: the axis default).
    pub const TUNE: u32 = 4;
    /// Abort the running experiment.
    pub const ABORT: u32 = 5;
    /// Apply the staged controller (through the gate); `value`: the stage id
    /// the client expects (0: whatever is staged).
    pub const APPLY: u32 = 6;
    /// Return to the previous controller.
    pub const ROLLBACK: u32 = 7;
    /// Where the latest stage's report is (its directory, in the message).
    pub const REPORT: u32 = 8;
    /// Leave the safe state (once the drive is healthy).
    pub const REARM: u32 = 9;
}

/// Retune methods of a [`kind::TUNE`] request.
pub mod method {
    /// The axis's configured default.
    pub const DEFAULT: u32 = 0;
    /// Relay with artificial delay → PI^λD^μ.
    pub const RELAY: u32 = 1;
    /// Sine test → FO-KC FO-PI.
    pub const SINE: u32 = 2;
    /// Step test → identification → AFOPI FO-PI.
    pub const STEP: u32 = 3;
}

/// Retune states of an axis ([`Response::retune`]).
pub mod retune {
    /// Nothing staged, nothing running.
    pub const IDLE: u32 = 0;
    /// An experiment runs.
    pub const RUNNING: u32 = 1;
    /// The experiment finished; the design is being computed.
    pub const DESIGNING: u32 = 2;
    /// A design is staged (see the gate flag).
    pub const STAGED: u32 = 3;
    /// The last retune failed (message says why).
    pub const FAILED: u32 = 4;
    /// The name of a state.
    pub fn name(state: u32) -> &'static str {
        match state {
            IDLE => "idle",
            RUNNING => "running",
            DESIGNING => "designing",
            STAGED => "staged",
            FAILED => "failed",
            _ => "unknown",
        }
    }
}

/// [`Response::flags`] bits.
pub mod flags {
    /// A validation window after an apply runs (the loop's own flag, passed
    /// through).
    pub const VALIDATING: u32 = super::tick_flag::VALIDATING;
    /// The staged design passes the apply gate.
    pub const GATE_PASSED: u32 = 1 << 8;
    /// A previous controller exists (rollback possible).
    pub const CAN_ROLL_BACK: u32 = 1 << 9;
    /// The loop is settled: an experiment may start.
    pub const SETTLED: u32 = 1 << 10;
}

/// What last happened to an axis's controller ([`Response::outcome`]).
pub mod outcome {
    /// Nothing since the daemon started.
    pub const NONE: u32 = 0;
    /// An apply was sent to the loop (warming up).
    pub const APPLYING: u32 = 1;
    /// The loop runs the applied controller (its validation window, if any, runs).
    pub const APPLIED: u32 = 2;
    /// The applied controller passed its validation window.
    pub const VALIDATED: u32 = 3;
    /// The gate refused the staged design (the message names each check).
    pub const REFUSED: u32 = 4;
    /// Rolled back on request.
    pub const ROLLED_BACK: u32 = 5;
    /// Rolled back by the validation window (the message has the figure and the limit).
    pub const VALIDATION_ROLLBACK: u32 = 6;
    /// The loop runs a controller that could not be persisted (a restart
    /// would run an older one); the message says why.
    pub const NOT_PERSISTED: u32 = 7;
    /// The name of an outcome.
    pub fn name(o: u32) -> &'static str {
        match o {
            NONE => "none",
            APPLYING => "applying",
            APPLIED => "applied",
            VALIDATED => "validated",
            REFUSED => "refused",
            ROLLED_BACK => "rolled-back",
            VALIDATION_ROLLBACK => "validation-rollback",
            NOT_PERSISTED => "not-persisted",
            _ => "unknown",
        }
    }
}

/// A reply's code; the wire carries it as its `u32` ([`Code::wire`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum Code {
    /// Done.
    Ok = 0,
    /// No axis of that name.
    UnknownAxis = 1,
    /// The request is malformed or its value is refused.
    Invalid = 2,
    /// The axis is busy (an experiment or validation runs).
    Busy = 3,
    /// Nothing to act on (nothing staged, no previous controller, no report).
    Nothing = 4,
    /// The staged design fails the apply gate.
    Refused = 5,
    /// The daemon failed (I/O); the message says what.
    Failed = 6,
    /// The loop is not settled yet (a retune waits for it): the request was
    /// fine, waiting will cure it.
    NotSettled = 7,
    /// `apply` with nothing staged (nothing designed yet, an experiment
    /// still running, or the last retune failed): refused at once.
    NothingStaged = 8,
}

impl Code {
    /// Every code, in wire order.
    pub const ALL: [Code; 9] = [
        Code::Ok,
        Code::UnknownAxis,
        Code::Invalid,
        Code::Busy,
        Code::Nothing,
        Code::Refused,
        Code::Failed,
        Code::NotSettled,
        Code::NothingStaged,
    ];

    /// The code as the wire carries it.
    pub fn wire(self) -> u32 {
        self as u32
    }

    /// The code a wire value names (`None`: not one of ours).
    pub fn from_wire(v: u32) -> Option<Code> {
        Code::ALL.into_iter().find(|c| c.wire() == v)
    }

    /// The name users and scripts see (`ok`, `not-settled`, …).
    pub fn name(self) -> &'static str {
        match self {
            Code::Ok => "ok",
            Code::UnknownAxis => "unknown-axis",
            Code::Invalid => "invalid",
            Code::Busy => "busy",
            Code::Nothing => "nothing",
            Code::Refused => "refused",
            Code::Failed => "failed",
            Code::NotSettled => "not-settled",
            Code::NothingStaged => "nothing-staged",
        }
    }

    /// The name of a wire value (`unknown` for none of ours).
    pub fn name_of(v: u32) -> &'static str {
        Code::from_wire(v).map_or("unknown", Code::name)
    }
}

/// A request.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("FractuneRequest.v2")]
pub struct Request {
    /// One of [`kind`].
    pub kind: u32,
    /// One of [`method`] (tune only).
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
    pub fn new(kind: u32, axis: &str) -> Self {
        Request {
            kind,
            method: method::DEFAULT,
            axis: pack(axis),
            value: 0.0,
            wc_rad_s: f64::NAN,
            pm_deg: f64::NAN,
            amplitude: f64::NAN,
        }
    }
}

/// A reply.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("FractuneResponse.v2")]
pub struct Response {
    /// A [`Code`] as its wire value ([`Response::code`] reads it).
    pub code: u32,
    /// Mode of the axis (0: controller).
    pub mode: u32,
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
    /// One of [`retune`].
    pub retune: u32,
    /// [`flags`] bits.
    pub flags: u32,
    /// Id of the staged (or last) retune; 0: none.
    pub stage_id: u64,
    /// Id of the controller running (0: the configured one).
    pub active_id: u64,
    /// Seconds the running experiment has run.
    pub elapsed_s: f64,
    /// Predicted phase margin of the staged design (deg); NaN: none.
    pub staged_pm_deg: f64,
    /// Predicted (or simulator-checked) gain margin of the staged design (dB):
    /// how far the loop gain may rise; +∞: no limit; NaN: unknown.
    pub staged_gm_db: f64,
    /// Its gain decrease margin (dB): how far the loop gain may fall; +∞: no
    /// limit; NaN: unknown.
    pub staged_gm_decrease_db: f64,
    /// Drive link: feedback samples delivered.
    pub drive_samples: u64,
    /// Drive link: failed exchanges.
    pub drive_errors: u64,
    /// Drive link: of those, protocol exceptions and malformed replies.
    pub drive_exceptions: u64,
    /// Drive link: times it was established.
    pub drive_connects: u64,
    /// Drive link: 1 when connected.
    pub drive_connected: u32,
    /// Drive link: code of the latest failure (`fractune_drivers::LinkError::code`).
    pub drive_last_error: u32,
    /// The drive's state word (a CiA 402 statusword; 0: none).
    pub drive_status: u32,
    /// The drive's last EMCY code (0: none).
    pub drive_emcy: u32,
    /// What last happened to the axis's controller: one of [`outcome`].
    pub outcome: u32,
    /// 1 when the controller running is persisted (a restart runs it).
    pub persisted: u32,
    /// The controller (retune) id the outcome is about.
    pub outcome_id: u64,
    /// Ticks that overran their deadline since the start.
    pub overruns: u64,
    /// The running experiment's planned duration (s; NaN: none running).
    pub planned_s: f64,
    /// The running experiment's stage (`fractune_tuning::experiment::Stage`
    /// code; 0: none).
    pub experiment_stage: u32,
    /// Relay tests or sine periods done in that stage.
    pub experiment_done: u32,
    /// Of how many (0: no fixed count).
    pub experiment_total: u32,
    /// Deadlines skipped after overruns since the start.
    pub skipped: u64,
    /// Periods measured since the start.
    pub periods: u64,
    /// Median period error |period − nominal| since the start (µs).
    pub period_p50_us: f64,
    /// Its 99th percentile (µs; the upper edge of its 1 µs bin).
    pub period_p99_us: f64,
    /// Its maximum (µs).
    pub period_max_us: f64,
    /// Applied controllers that passed their validation window.
    pub validations_passed: u64,
    /// Applied controllers the validation window rolled back.
    pub validation_rollbacks: u64,
    /// Seconds from the last retune's request to its stage or failure (NaN: none yet).
    pub last_retune_s: f64,
    /// How the running controller got through the door: 0 passed the gate,
    /// 1 unchecked (no model, `apply.allow_unchecked_start`), 2 unchecked
    /// (forced, `apply.force_configured_controller`); names in
    /// `fractune_daemon::gate::door::Standing::name_of`.
    pub checked: u32,
    /// Reserved (keeps the message 8-byte aligned); 0.
    pub reserved: u32,
    /// Human-readable message (NUL-padded UTF-8).
    pub message: [u8; MESSAGE_LEN],
}

impl Response {
    /// The reply's code (`None`: a value this build does not know).
    pub fn code(&self) -> Option<Code> {
        Code::from_wire(self.code)
    }
}

impl Default for Response {
    fn default() -> Self {
        Response {
            code: Code::Ok as u32,
            mode: 0,
            ticks: 0,
            setpoint: 0.0,
            measurement: 0.0,
            output: 0.0,
            rate_hz: 0.0,
            retune: retune::IDLE,
            flags: 0,
            stage_id: 0,
            active_id: 0,
            elapsed_s: 0.0,
            staged_pm_deg: f64::NAN,
            staged_gm_db: f64::NAN,
            staged_gm_decrease_db: f64::NAN,
            drive_samples: 0,
            drive_errors: 0,
            drive_exceptions: 0,
            drive_connects: 0,
            drive_connected: 0,
            drive_last_error: 0,
            drive_status: 0,
            drive_emcy: 0,
            outcome: outcome::NONE,
            persisted: 1,
            outcome_id: 0,
            overruns: 0,
            planned_s: f64::NAN,
            experiment_stage: 0,
            experiment_done: 0,
            experiment_total: 0,
            skipped: 0,
            periods: 0,
            period_p50_us: 0.0,
            period_p99_us: 0.0,
            period_max_us: 0.0,
            validations_passed: 0,
            validation_rollbacks: 0,
            last_retune_s: f64::NAN,
            checked: 0,
            reserved: 0,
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
            "FractuneTelemetry.v2",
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
            "FractuneRequest.v2",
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
            "FractuneResponse.v2",
            code,
            mode,
            ticks,
            setpoint,
            measurement,
            output,
            rate_hz,
            retune,
            flags,
            stage_id,
            active_id,
            elapsed_s,
            staged_pm_deg,
            staged_gm_db,
            staged_gm_decrease_db,
            drive_samples,
            drive_errors,
            drive_exceptions,
            drive_connects,
            drive_connected,
            drive_last_error,
            drive_status,
            drive_emcy,
            outcome,
            persisted,
            outcome_id,
            overruns,
            planned_s,
            experiment_stage,
            experiment_done,
            experiment_total,
            skipped,
            periods,
            period_p50_us,
            period_p99_us,
            period_max_us,
            validations_passed,
            validation_rollbacks,
            last_retune_s,
            checked,
            reserved,
            message,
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
    let codes: serde_json::Map<String, Value> = Code::ALL
        .into_iter()
        .map(|c| (c.name().to_string(), json!(c.wire())))
        .collect();
    json!({
        "wire_version": VERSION,
        "types": types,
        "constants": {
            "NAME_LEN": NAME_LEN,
            "MESSAGE_LEN": MESSAGE_LEN,
            "TELEMETRY_BUFFER": super::TELEMETRY_BUFFER,
        },
        "codes": codes,
        "kinds": {
            "list": kind::LIST, "status": kind::STATUS,
            "setpoint": kind::SETPOINT, "tune": kind::TUNE,
            "abort": kind::ABORT, "apply": kind::APPLY,
            "rollback": kind::ROLLBACK, "report": kind::REPORT,
            "rearm": kind::REARM,
        },
        "methods": {
            "default": method::DEFAULT, "relay": method::RELAY,
            "sine": method::SINE, "step": method::STEP,
        },
        "modes": {
            "controller": mode::CONTROLLER, "experiment": mode::EXPERIMENT, "safe": mode::SAFE,
        },
        "tick_flags": {
            "clamped": tick_flag::CLAMPED, "overrun": tick_flag::OVERRUN,
            "validating": tick_flag::VALIDATING,
        },
        "flags": {
            "gate_passed": flags::GATE_PASSED,
            "can_roll_back": flags::CAN_ROLL_BACK,
            "settled": flags::SETTLED,
            "validating": flags::VALIDATING,
        },
        "events": {
            "staged": super::event::STAGED, "failed": super::event::FAILED,
            "fault": super::event::FAULT, "applied": super::event::APPLIED,
            "rolled_back": super::event::ROLLED_BACK, "validated": super::event::VALIDATED,
            "rearmed": super::event::REARMED,
        },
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
