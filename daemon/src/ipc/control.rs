//! The control service `{prefix}/control` (iceoryx2 request-response) on
//! the wire's fixed-size requests and replies ([`super::wire`], re-exported
//! here): the service, the client call, and the one decoding of a request
//! ([`ControlRequest`]).

use anyhow::{Result, anyhow};
use iceoryx2::prelude::*;

pub use super::wire::{
    Checked, Code, Kind, MESSAGE_LEN, Mode, NAME_LEN, Notice, Outcome, Request, Response,
    RetuneState, StatusFlag, TuneMethod, pack, unpack,
};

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
#[derive(Debug, Clone, Copy, Default, PartialEq)]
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
        let Some(kind) = Kind::from_wire(r.kind) else {
            return Err(Malformed(format!("unknown request kind {}", r.kind)));
        };
        if kind == Kind::List {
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
        Ok(match kind {
            Kind::List => ControlRequest::List,
            Kind::Status => ControlRequest::Status(axis),
            Kind::Setpoint => ControlRequest::Setpoint(axis, r.value),
            Kind::Tune => {
                let method = match TuneMethod::from_wire(r.method) {
                    Some(TuneMethod::Default) => None,
                    Some(TuneMethod::Relay) => Some(Method::Relay),
                    Some(TuneMethod::Sine) => Some(Method::Sine),
                    Some(TuneMethod::Step) => Some(Method::Step),
                    None => {
                        return Err(Malformed(format!(
                            "unknown method {} (1 relay, 2 sine, 3 step)",
                            r.method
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
            Kind::Abort => ControlRequest::Abort(axis),
            Kind::Apply => {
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
            Kind::Rollback => ControlRequest::Rollback(axis),
            Kind::Report => ControlRequest::Report(axis),
            Kind::Rearm => ControlRequest::Rearm(axis),
        })
    }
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
                    "FractuneRequest.v4"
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
        for &c in Code::ALL {
            assert_eq!(Code::from_wire(c.wire()), Some(c));
            assert!(names.insert(c.name()), "{} twice", c.name());
        }
        assert_eq!(Code::from_wire(99), None);
        assert_eq!(Code::name_of(99), "unknown");
        assert_eq!(Code::NotSettled.wire(), 7, "the wire value scripts see");
    }

    #[test]
    fn requests_are_decoded_once_with_the_wrong_field_named() {
        let mut r = Request::new(Kind::Tune, "servo");
        r.method = TuneMethod::Sine.wire();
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
        let mut r = Request::new(Kind::Status, "servo");
        r.kind = 77;
        assert_eq!(
            ControlRequest::try_from(&r),
            Err(Malformed("unknown request kind 77".into()))
        );
        let mut r = Request::new(Kind::Status, "");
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
        let r = Request::new(Kind::Apply, &"a".repeat(NAME_LEN));
        assert_eq!(
            ControlRequest::try_from(&r).map(|c| c.axis().map(str::len)),
            Ok(Some(NAME_LEN))
        );
        assert_eq!(
            ControlRequest::try_from(&Request::new(Kind::List, "")),
            Ok(ControlRequest::List)
        );
    }
}
