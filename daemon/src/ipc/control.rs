//! The control service `{prefix}/control` (iceoryx2 request-response):
//! fixed-size `#[repr(C)]` requests and typed replies with a message.

use anyhow::{Result, anyhow};
use iceoryx2::prelude::*;

/// Longest axis name on the wire.
pub const NAME_LEN: usize = 32;
/// Longest reply message.
pub const MESSAGE_LEN: usize = 192;

/// Request kinds.
pub mod kind {
    /// Names of all axes (in the message, comma-separated).
    pub const LIST: u32 = 1;
    /// Status of one axis.
    pub const STATUS: u32 = 2;
    /// Set an axis's setpoint to `value`.
    pub const SETPOINT: u32 = 3;
}

/// Reply codes.
pub mod code {
    /// Done.
    pub const OK: u32 = 0;
    /// No axis of that name.
    pub const UNKNOWN_AXIS: u32 = 1;
    /// The request is malformed or its value is refused.
    pub const INVALID: u32 = 2;
}

/// A request.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("FractuneRequest")]
pub struct Request {
    /// One of [`kind`].
    pub kind: u32,
    /// Padding (keeps the layout explicit for other languages).
    pub reserved: u32,
    /// Axis name, NUL-padded UTF-8.
    pub axis: [u8; NAME_LEN],
    /// Argument (setpoint).
    pub value: f64,
}

/// A reply.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("FractuneResponse")]
pub struct Response {
    /// One of [`code`].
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
    /// Human-readable message (NUL-padded UTF-8).
    pub message: [u8; MESSAGE_LEN],
}

impl Default for Response {
    fn default() -> Self {
        Response {
            code: code::OK,
            mode: 0,
            ticks: 0,
            setpoint: 0.0,
            measurement: 0.0,
            output: 0.0,
            rate_hz: 0.0,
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
    node.service_builder(&service_name)
        .request_response::<Request, Response>()
        .open_or_create()
        .map_err(|e| anyhow!("service `{name}`: {e:?}"))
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
