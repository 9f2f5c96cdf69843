//! The control service `{prefix}/control` (iceoryx2 request-response):
//! fixed-size `#[repr(C)]` requests and typed replies with a message.
//! The Python client (`clients/python`) mirrors these layouts field for field
//! (checked against [`super::wire::layouts`]).

use anyhow::{Result, anyhow};
use iceoryx2::prelude::*;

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
    pub const VALIDATING: u32 = super::super::wire::tick_flag::VALIDATING;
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

/// What a [`Request`] asks, decoded once from the wire: every later step
/// matches on this, never on raw kinds, methods or bytes.
#[derive(Debug, Clone, PartialEq)]
pub enum ControlRequest {
    /// Names of all axes.
    List,
    /// One axis's status.
    Status(String),
    /// A new setpoint for an axis (its range is the axis's to check).
    Setpoint(String, f64),
    /// A retune experiment.
    Tune(String, TuneParams),
    /// Abort the running experiment.
    Abort(String),
    /// Apply the staged controller; `Some(id)`: only if stage `id` is the
    /// one staged (the design the client read), from the request's `value`
    /// (0: whatever is staged).
    Apply(String, Option<u64>),
    /// Return to the previous controller.
    Rollback(String),
    /// Where the latest stage's report is.
    Report(String),
    /// Leave the safe state.
    Rearm(String),
}

/// The retune parameters of a [`ControlRequest::Tune`]; `None`: the axis's
/// configured value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TuneParams {
    /// The experiment; `None`: `tuning.method`.
    pub method: Option<fractune_tuning::autotune::Method>,
    /// Crossover (rad/s).
    pub wc_rad_s: Option<f64>,
    /// Phase margin (deg).
    pub pm_deg: Option<f64>,
    /// Excitation amplitude.
    pub amplitude: Option<f64>,
}

/// Why a request could not be decoded: always [`Code::Invalid`], with the
/// field that is wrong.
#[derive(Debug, Clone, PartialEq)]
pub struct Malformed(pub String);

impl ControlRequest {
    /// The axis the request is about (`None` for [`ControlRequest::List`]).
    pub fn axis(&self) -> Option<&str> {
        use ControlRequest::*;
        match self {
            List => None,
            Status(a)
            | Setpoint(a, _)
            | Tune(a, _)
            | Abort(a)
            | Apply(a, _)
            | Rollback(a)
            | Report(a)
            | Rearm(a) => Some(a),
        }
    }
}

impl TryFrom<&Request> for ControlRequest {
    type Error = Malformed;

    fn try_from(r: &Request) -> Result<Self, Malformed> {
        use fractune_tuning::autotune::Method;
        if r.kind == kind::LIST {
            return Ok(ControlRequest::List);
        }
        let end = r.axis.iter().position(|&b| b == 0).unwrap_or(NAME_LEN);
        let axis = std::str::from_utf8(&r.axis[..end])
            .map_err(|_| Malformed("the axis name is not UTF-8".into()))?
            .to_string();
        if axis.is_empty() {
            return Err(Malformed("no axis named".into()));
        }
        // NaN: the axis default; anything else is the caller's value, checked
        // against the axis by the supervisor.
        let given = |v: f64| (!v.is_nan()).then_some(v);
        Ok(match r.kind {
            kind::STATUS => ControlRequest::Status(axis),
            kind::SETPOINT => ControlRequest::Setpoint(axis, r.value),
            kind::TUNE => {
                let method = match r.method {
                    method::DEFAULT => None,
                    method::RELAY => Some(Method::Relay),
                    method::SINE => Some(Method::Sine),
                    method::STEP => Some(Method::Step),
                    other => {
                        return Err(Malformed(format!(
                            "unknown method {other} (1 relay, 2 sine, 3 step)"
                        )));
                    }
                };
                ControlRequest::Tune(
                    axis,
                    TuneParams {
                        method,
                        wc_rad_s: given(r.wc_rad_s),
                        pm_deg: given(r.pm_deg),
                        amplitude: given(r.amplitude),
                    },
                )
            }
            kind::ABORT => ControlRequest::Abort(axis),
            kind::APPLY => {
                let v = r.value;
                let expected = if v == 0.0 || v.is_nan() {
                    None
                } else if v > 0.0 && v.fract() == 0.0 && v <= u32::MAX as f64 {
                    Some(v as u64)
                } else {
                    return Err(Malformed(format!(
                        "apply: value {v} must be the id of the stage to apply (a whole number), or 0 for the one staged"
                    )));
                };
                ControlRequest::Apply(axis, expected)
            }
            kind::ROLLBACK => ControlRequest::Rollback(axis),
            kind::REPORT => ControlRequest::Report(axis),
            kind::REARM => ControlRequest::Rearm(axis),
            other => return Err(Malformed(format!("unknown request kind {other}"))),
        })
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

/// The control service.
pub fn service(
    node: &Node<ipc::Service>,
    prefix: &str,
) -> Result<
    iceoryx2::service::port_factory::request_response::PortFactory<
        ipc::Service,
        Request,
        (),
        Response,
        (),
    >,
> {
    let name = format!("{prefix}/control");
    let service_name: ServiceName = name
        .as_str()
        .try_into()
        .map_err(|e| anyhow!("service `{name}`: {e:?}"))?;
    use iceoryx2::service::builder::request_response::{
        RequestResponseOpenError, RequestResponseOpenOrCreateError,
    };
    node.service_builder(&service_name)
        .request_response::<Request, Response>()
        .open_or_create()
        .map_err(|e| match e {
            RequestResponseOpenOrCreateError::RequestResponseOpenError(
                RequestResponseOpenError::IncompatibleRequestOrResponseType,
            ) => anyhow!(
                "{}",
                super::wire::mismatch(
                    &name,
                    MessagingPattern::RequestResponse,
                    "FractuneRequest.v2"
                )
            ),
            e => anyhow!("service `{name}`: {e:?}"),
        })
}

/// How many servers (daemons) the control service of `prefix` has now.
pub fn servers(prefix: &str) -> Result<usize> {
    let node = super::node(&format!("fractune-probe-{}", std::process::id()))?;
    Ok(service(&node, prefix)?.dynamic_config().number_of_servers())
}

/// Sends one request and waits for the reply (up to `timeout`).
pub fn call(prefix: &str, request: Request, timeout: std::time::Duration) -> Result<Response> {
    let node = super::node(&format!("fractune-ctl-{}", std::process::id()))?;
    let svc = service(&node, prefix)?;
    let client = svc
        .client_builder()
        .create()
        .map_err(|e| anyhow!("control client: {e:?}"))?;
    let start = std::time::Instant::now();
    // The server may not be reachable yet right after its start: resend until it answers.
    loop {
        let pending = client
            .send_copy(request)
            .map_err(|e| anyhow!("send: {e:?}"))?;
        let round = std::time::Instant::now();
        while round.elapsed() < std::time::Duration::from_millis(200) {
            if let Some(reply) = pending.receive().map_err(|e| anyhow!("receive: {e:?}"))? {
                return Ok(*reply);
            }
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        if start.elapsed() > timeout {
            return Err(anyhow!(
                "no reply from a daemon under prefix `{prefix}` within {:.1} s: is it running?",
                timeout.as_secs_f64()
            ));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use fractune_tuning::autotune::Method;

    #[test]
    fn every_code_round_trips_through_the_wire_with_its_own_name() {
        let mut names = std::collections::HashSet::new();
        for c in Code::ALL {
            assert_eq!(Code::from_wire(c.wire()), Some(c));
            assert!(names.insert(c.name()), "{} twice", c.name());
        }
        assert_eq!(Code::from_wire(99), None);
        assert_eq!(Code::name_of(99), "unknown");
        assert_eq!(Code::NotSettled.wire(), 7, "the wire value scripts see");
    }

    #[test]
    fn requests_are_decoded_once_with_the_wrong_field_named() {
        let mut r = Request::new(kind::TUNE, "servo");
        r.method = method::SINE;
        r.wc_rad_s = 2.0;
        assert_eq!(
            ControlRequest::try_from(&r),
            Ok(ControlRequest::Tune(
                "servo".into(),
                TuneParams {
                    method: Some(Method::Sine),
                    wc_rad_s: Some(2.0),
                    pm_deg: None,
                    amplitude: None,
                }
            ))
        );
        r.method = 9;
        assert_eq!(
            ControlRequest::try_from(&r),
            Err(Malformed(
                "unknown method 9 (1 relay, 2 sine, 3 step)".into()
            ))
        );
        let r = Request::new(77, "servo");
        assert_eq!(
            ControlRequest::try_from(&r),
            Err(Malformed("unknown request kind 77".into()))
        );
        let mut r = Request::new(kind::STATUS, "");
        assert_eq!(
            ControlRequest::try_from(&r),
            Err(Malformed("no axis named".into()))
        );
        r.axis[0] = 0xff;
        assert_eq!(
            ControlRequest::try_from(&r),
            Err(Malformed("the axis name is not UTF-8".into()))
        );
        // A name that fills the field has no NUL.
        let r = Request::new(kind::APPLY, &"a".repeat(NAME_LEN));
        assert_eq!(
            ControlRequest::try_from(&r).map(|c| c.axis().map(str::len)),
            Ok(Some(NAME_LEN))
        );
        assert_eq!(
            ControlRequest::try_from(&Request::new(kind::LIST, "")),
            Ok(ControlRequest::List)
        );
    }
}
