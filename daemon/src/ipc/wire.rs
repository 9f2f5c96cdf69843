//! The wire's version and layouts, as other languages must mirror them.
//!
//! Every `#[repr(C)]` type on the wire carries [`VERSION`] in its iceoryx2
//! type name (`FractuneRequest.v2`): iceoryx2 refuses to open a service whose
//! types differ in name, size or alignment, so a client and a daemon of
//! incompatible versions never exchange garbage; [`mismatch`] turns that
//! refusal into one line naming both versions. [`layouts`] lists every
//! field's name, offset and size (`fractune ctl layouts`), which the Python
//! client's test compares with its ctypes structures.

use super::Telemetry;
use super::control::{self, Request, Response};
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
    let codes: serde_json::Map<String, Value> = control::Code::ALL
        .into_iter()
        .map(|c| (c.name().to_string(), json!(c.wire())))
        .collect();
    json!({
        "wire_version": VERSION,
        "types": types,
        "constants": {
            "NAME_LEN": control::NAME_LEN,
            "MESSAGE_LEN": control::MESSAGE_LEN,
            "TELEMETRY_BUFFER": super::TELEMETRY_BUFFER,
        },
        "codes": codes,
        "kinds": {
            "list": control::kind::LIST, "status": control::kind::STATUS,
            "setpoint": control::kind::SETPOINT, "tune": control::kind::TUNE,
            "abort": control::kind::ABORT, "apply": control::kind::APPLY,
            "rollback": control::kind::ROLLBACK, "report": control::kind::REPORT,
            "rearm": control::kind::REARM,
        },
        "methods": {
            "default": control::method::DEFAULT, "relay": control::method::RELAY,
            "sine": control::method::SINE, "step": control::method::STEP,
        },
        "modes": {
            "controller": mode::CONTROLLER, "experiment": mode::EXPERIMENT, "safe": mode::SAFE,
        },
        "tick_flags": {
            "clamped": tick_flag::CLAMPED, "overrun": tick_flag::OVERRUN,
            "validating": tick_flag::VALIDATING,
        },
        "flags": {
            "gate_passed": control::flags::GATE_PASSED,
            "can_roll_back": control::flags::CAN_ROLL_BACK,
            "settled": control::flags::SETTLED,
            "validating": control::flags::VALIDATING,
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
