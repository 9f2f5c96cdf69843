//! IPC over iceoryx2 shared memory: per-axis telemetry published every tick.
//!
//! Service names are `{ipc_prefix}/{axis}/telemetry`; every participant uses
//! the same QoS ([`TELEMETRY_BUFFER`]) or the open fails (crates.md §4).
//! Nodes disable iceoryx2's signal handling: the daemon owns SIGINT/SIGTERM.
//! The control service (status, setpoint, tune, apply, …) is in [`control`];
//! per-axis events (`{ipc_prefix}/{axis}/events`, ids in [`event`]) let
//! clients wait for a retune without polling.

pub mod control;
pub mod wire;

use anyhow::{Result, anyhow};
use iceoryx2::prelude::*;

/// Subscriber buffer of the telemetry service: one second at 1 kHz, so a
/// reader on a loaded machine that is not scheduled for a few hundred ms
/// loses nothing (the default of 2 does).
pub const TELEMETRY_BUFFER: usize = 1024;

/// One telemetry sample (C layout, shared with other languages by type name).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("FractuneTelemetry.v4")]
pub struct Telemetry {
    /// CLOCK_MONOTONIC time of the tick (ns).
    pub time_ns: u64,
    /// Sample number, consecutive from 1 (a gap is a lost sample; a
    /// deadline skipped after an overrun shows in `tick`, not here).
    pub seq: u64,
    /// Setpoint.
    pub setpoint: f64,
    /// Measurement.
    pub measurement: f64,
    /// Output applied.
    pub output: f64,
    /// Setpoint − measurement.
    pub error: f64,
    /// A [`wire::Mode`].
    pub mode: u32,
    /// [`wire::TickFlag`] bits: the output clamped, an overrun on this tick,
    /// an apply (warm-up or validation window) running.
    pub flags: u32,
    /// The deadline this sample's tick ran at, counted from the start in
    /// periods (`tick × period` is the loop's time; it jumps by more than
    /// one over deadlines skipped after an overrun).
    pub tick: u64,
}

/// Subscriber buffer of the setpoint stream: a client may publish up to
/// this many samples ahead (256 ms at 1 kHz) before the loop takes them.
pub const SETPOINT_BUFFER: usize = 256;

/// Publishers one axis's setpoint stream admits at once.
pub const SETPOINT_PUBLISHERS: usize = 4;

/// One sample of a setpoint trajectory a local client streams to an axis
/// (`{prefix}/{axis}/setpoints`; the rules the loop applies are in
/// `rt::stream`).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("FractuneSetpoint.v4")]
pub struct SetpointSample {
    /// CLOCK_MONOTONIC time at which it is due (ns).
    pub time_ns: u64,
    /// Number in its stream, consecutive from 1 (a gap is a lost sample;
    /// 1 again starts a new stream).
    pub seq: u64,
    /// The setpoint.
    pub value: f64,
}

/// The setpoint stream service name of an axis.
pub fn setpoints_service(prefix: &str, axis: &str) -> String {
    format!("{prefix}/{axis}/setpoints")
}

/// Opens (or creates) the setpoint stream service of an axis.
pub fn setpoints(
    node: &Node<ipc::Service>,
    prefix: &str,
    axis: &str,
) -> Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<
        ipc::Service,
        SetpointSample,
        (),
    >,
> {
    pub_sub(
        node,
        &setpoints_service(prefix, axis),
        SETPOINT_BUFFER,
        Some(SETPOINT_PUBLISHERS),
        "FractuneSetpoint.v4",
    )
}

/// A publish-subscribe service of this wire, opened or created with its QoS
/// (every participant uses the same, or the open fails: crates.md §4); a
/// service of another wire version is refused in one line.
fn pub_sub<T: std::fmt::Debug + ZeroCopySend>(
    node: &Node<ipc::Service>,
    name: &str,
    buffer: usize,
    publishers: Option<usize>,
    type_name: &str,
) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>> {
    let service_name: ServiceName = name
        .try_into()
        .map_err(|e| anyhow!("service `{name}`: {e:?}"))?;
    use iceoryx2::service::builder::publish_subscribe::{
        PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
    };
    let builder = node
        .service_builder(&service_name)
        .publish_subscribe::<T>()
        .subscriber_max_buffer_size(buffer)
        .history_size(0);
    let builder = match publishers {
        Some(n) => builder.max_publishers(n),
        None => builder,
    };
    builder.open_or_create().map_err(|e| match e {
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
            PublishSubscribeOpenError::IncompatibleTypes,
        ) => anyhow!(
            "{}",
            wire::mismatch(name, MessagingPattern::PublishSubscribe, type_name)
        ),
        e => anyhow!("service `{name}`: {e:?}"),
    })
}

/// The telemetry service name of an axis.
pub fn telemetry_service(prefix: &str, axis: &str) -> String {
    format!("{prefix}/{axis}/telemetry")
}

/// A node with iceoryx2's signal handling off (and its config-file notice muted).
pub fn node(name: &str) -> Result<Node<ipc::Service>> {
    set_log_level(LogLevel::Error);
    NodeBuilder::new()
        .name(&NodeName::new(name).map_err(|e| anyhow!("node name `{name}`: {e:?}"))?)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| anyhow!("iceoryx2 node `{name}`: {e:?}"))
}

/// Opens (or creates) the telemetry service of an axis.
pub fn telemetry(
    node: &Node<ipc::Service>,
    prefix: &str,
    axis: &str,
) -> Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, Telemetry, ()>,
> {
    pub_sub(
        node,
        &telemetry_service(prefix, axis),
        TELEMETRY_BUFFER,
        None,
        "FractuneTelemetry.v4",
    )
}

/// Event ids on `{prefix}/{axis}/events`: clients wait on these instead of polling.
pub use wire::Notice;

/// The event service name of an axis.
pub fn events_service(prefix: &str, axis: &str) -> String {
    format!("{prefix}/{axis}/events")
}

/// Opens (or creates) the event service of an axis.
pub fn events(
    node: &Node<ipc::Service>,
    prefix: &str,
    axis: &str,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>> {
    let name = events_service(prefix, axis);
    let service_name: ServiceName = name
        .as_str()
        .try_into()
        .map_err(|e| anyhow!("service `{name}`: {e:?}"))?;
    node.service_builder(&service_name)
        .event()
        .open_or_create()
        .map_err(|e| anyhow!("service `{name}`: {e:?}"))
}

/// Runs `make` until it succeeds, up to 10 times 50 ms apart, cleaning up
/// dead nodes between attempts: right after a kill -9 the dead process's
/// ports may still hold a service's port slots until someone removes them
/// (another process's cleanup can race ours).
pub fn with_retry<T>(what: &str, mut make: impl FnMut() -> Result<T>) -> Result<T> {
    let mut last = None;
    for attempt in 0..10 {
        match make() {
            Ok(v) => return Ok(v),
            Err(e) => last = Some(e),
        }
        if attempt < 9 {
            cleanup_dead_nodes();
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
    }
    Err(last.unwrap_or_else(|| anyhow!("{what}: no attempt made")))
        .map_err(|e| e.context(format!("{what} (10 attempts)")))
}

/// Removes the resources of dead nodes (a previous kill -9); returns how
/// many dead nodes were cleaned up.
pub fn cleanup_dead_nodes() -> usize {
    set_log_level(LogLevel::Error);
    let mut removed = 0;
    let _ = Node::<ipc::Service>::list(Config::global_config(), |state| {
        if let NodeState::Dead(dead) = state
            && dead.try_remove_stale_resources().is_ok()
        {
            removed += 1;
        }
        CallbackProgression::Continue
    });
    removed
}

/// Longest IPC prefix (its service names and shared-memory files must fit
/// iceoryx2's limits with the longest axis name).
pub const MAX_PREFIX_LEN: usize = 64;

/// Why `name` cannot be part of an IPC service name, if it cannot: 1 to
/// `max` ASCII letters, digits, `-` or `_` (a `/` would split the service
/// name, a space or a long name fails only when the daemon starts).
pub fn invalid_name(name: &str, max: usize) -> Option<String> {
    if name.is_empty() {
        return Some("must not be empty".into());
    }
    if name.len() > max {
        return Some(format!("is {} bytes long; at most {max}", name.len()));
    }
    name.chars()
        .find(|c| !(c.is_ascii_alphanumeric() || *c == '-' || *c == '_'))
        .map(|c| format!("contains {c:?}: use ASCII letters, digits, - or _"))
}
