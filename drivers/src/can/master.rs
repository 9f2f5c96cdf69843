//! The CiA 402 master for one drive (node) on a CAN interface.
//!
//! Start-up: NMT pre-operational; SDO downloads of the mode of operation
//! (0x6060), the node's heartbeat producer time (0x1017), its consumer of
//! our heartbeat (0x1016:1) and the abort connection option (0x6007: fault
//! when the master goes silent); the PDO mapping the mode needs (RPDO1:
//! controlword + target, TPDO1: statusword + actual value, at their CiA 402
//! sizes, synchronous; [`super::pdo`]): read back first, written only where
//! it differs (invalidate, clear, entries, count, type, validate) and then
//! verified by upload, a refusal or a mismatch an error naming the object;
//! NMT start. Then, each command the loop writes: RPDO1, and the bus's SYNC
//! once every node's RPDO of the period is out ([`super::bus::SyncRounds`]:
//! one SYNC per bus per period); the node answers TPDO1 (statusword and the
//! configured feedback object, which need not be the mode's own: a position
//! loop over cyclic synchronous velocity maps 0x6064), published as
//! feedback. Our heartbeat is the bus's too, produced by one thread on
//! absolute deadlines, whatever the exchanges do. The controlword
//! walks the power state machine to *Operation enabled* while the loop
//! enables the drive (to *Switch on disabled* otherwise); a fault is reset
//! (a rising bit 7) only when the loop asks ([`crate::Drive::reset_fault`]:
//! an operator's re-arm), and its EMCY code stays in the health report until
//! then. The node's heartbeat is watched (3 producer periods): a loss flags
//! a fault and the link down; error frames count as bus errors (bus-off: link
//! down); a boot-up or a broken socket (interface down) restarts the session
//! from configuration.

use super::bus::{self, MasterHeartbeat, SyncCall};
use super::cia402::{
    self, CobIds, Emcy, Feedback, Mode, NmtCommand, NmtState, Object, PowerState, Sdo, objects,
};
use super::pdo::{self, PdoConfig};
use super::{bus_condition, frame, id_of};
use crate::drive::{BackendDrive, LinkError, ProcessImage};
use crate::error::{DriverError, Result};
use socketcan::{CanFrame, EmbeddedFrame};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use tokio::time::Instant;

/// Settings of one CiA 402 drive.
#[derive(Debug, Clone, PartialEq)]
pub struct Cia402Settings {
    /// CAN interface (`can0`, `vcan0`).
    pub interface: String,
    /// The drive's node id (1-127).
    pub node: u8,
    /// What the drive follows.
    pub mode: Mode,
    /// The actual value TPDO1 carries: the loop's measurement (a position
    /// loop over a drive in velocity mode: [`Feedback::Position`]).
    pub feedback: Feedback,
    /// Produce SYNC after each RPDO (off: another master produces it).
    pub sync: bool,
    /// Loop period (the cycle without a command to wake it).
    pub period: Duration,
    /// The node's heartbeat producer time (ms, written to 0x1017); a loss is
    /// three periods without one.
    pub heartbeat_ms: u16,
    /// Our heartbeat (ms; 0: none); the node consumes it (0x1016:1) with
    /// three periods of timeout and faults when it stops (0x6007 = 1).
    pub master_heartbeat_ms: u16,
    /// Our node id for that heartbeat.
    pub master_node: u8,
    /// SDO response timeout.
    pub sdo_timeout: Duration,
    /// Target = round(command / command_scale).
    pub command_scale: f64,
    /// Feedback = actual · feedback_scale.
    pub feedback_scale: f64,
}

impl Cia402Settings {
    /// Checks ids, times and scales.
    pub fn validate(&self) -> Result<()> {
        let ids = CobIds::of(self.node)?;
        let _ = ids;
        let bad = |reason: String| DriverError::Config {
            what: format!("CiA 402 drive {} node {}", self.interface, self.node),
            reason,
        };
        if self.interface.is_empty() || self.interface.len() > 15 {
            return Err(bad(format!(
                "interface `{}` must be 1-15 characters",
                self.interface
            )));
        }
        if !self.mode.admits(self.feedback) {
            return Err(bad(format!(
                "a {} loop cannot be closed over cyclic synchronous {}: position mode takes \
                 position feedback, velocity mode position or velocity, torque mode any",
                self.feedback.name(),
                self.mode.name()
            )));
        }
        if self.heartbeat_ms == 0 {
            return Err(DriverError::Setting {
                what: format!("CiA 402 drive {} node {}", self.interface, self.node),
                setting: "heartbeat_ms",
                value: 0.0,
                rule: "positive (the node's liveness)",
            });
        }
        if self.master_heartbeat_ms > 0 {
            CobIds::of(self.master_node)?;
            if self.master_node == self.node {
                return Err(bad("master_node must differ from the drive's node".into()));
            }
        }
        if self.period.is_zero() || self.sdo_timeout.is_zero() {
            return Err(bad("period and sdo_timeout must be positive".into()));
        }
        for (k, v) in [
            ("command_scale", self.command_scale),
            ("feedback_scale", self.feedback_scale),
        ] {
            if !(v.is_finite() && v != 0.0) {
                return Err(DriverError::Setting {
                    what: format!("CiA 402 drive {} node {}", self.interface, self.node),
                    setting: k,
                    value: v,
                    rule: "finite and non-zero",
                });
            }
        }
        Ok(())
    }
}

/// A running CiA 402 drive.
pub type Cia402Drive = BackendDrive;

/// Starts the master for `settings` (checked first).
pub fn start(settings: Cia402Settings) -> Result<Cia402Drive> {
    settings.validate()?;
    let name = format!("can-{}-{}", settings.interface, settings.node);
    let what = format!(
        "CiA 402 drive {} node {}",
        settings.interface, settings.node
    );
    BackendDrive::spawn(&name, &what, move |image, stop| async move {
        run(settings, &image, &stop).await;
    })
}

/// How a session ended.
enum End {
    Stop,
    /// Reconnect (and reconfigure) after a backoff.
    Restart,
}

async fn run(s: Cia402Settings, image: &ProcessImage, stop: &AtomicBool) {
    let Some(wake) = super::wake_socket(image, &format!("CiA 402 drive {}", s.interface)) else {
        return;
    };
    let mut backoff = Duration::from_millis(10);
    while !stop.load(Ordering::Relaxed) {
        let Some(sock) = super::open_or_back_off(&s.interface, image, &mut backoff).await else {
            continue;
        };
        match session(&s, &sock, image, stop, &wake).await {
            End::Stop => break,
            End::Restart => {
                image.set_connected(false);
                super::back_off(&mut backoff).await;
            }
        }
        if image.health().connected {
            backoff = Duration::from_millis(10);
        }
    }
    image.set_connected(false);
}

/// Why an SDO transfer failed.
enum SdoFailure {
    /// No answer, or the socket broke.
    Link(LinkError),
    /// The node aborted it with this CiA 301 code.
    Abort(u32),
}

/// One expedited SDO request and the server's answer about the same object,
/// within the timeout; other frames meanwhile are ignored (the node is
/// pre-operational: nothing cyclic flows).
async fn sdo_exchange(
    s: &Cia402Settings,
    ids: &CobIds,
    sock: &socketcan::tokio::CanSocket,
    request: Sdo,
    object: Object,
) -> std::result::Result<Sdo, SdoFailure> {
    let f = frame(ids.sdo_rx, &request.encode()).ok_or(SdoFailure::Link(LinkError::Malformed))?;
    sock.write_frame(f)
        .await
        .map_err(|_| SdoFailure::Link(LinkError::Disconnected))?;
    let deadline = Instant::now() + s.sdo_timeout;
    loop {
        let got = tokio::time::timeout_at(deadline, sock.read_frame()).await;
        let f = match got {
            Err(_) => return Err(SdoFailure::Link(LinkError::Timeout)),
            Ok(Err(_)) => return Err(SdoFailure::Link(LinkError::Disconnected)),
            Ok(Ok(f)) => f,
        };
        if id_of(&f) != (u32::from(ids.sdo_tx), false) {
            continue;
        }
        match Sdo::decode(f.data(), true) {
            Ok(Sdo::Abort { object: o, code }) if o == object => {
                return Err(SdoFailure::Abort(code));
            }
            Ok(reply @ (Sdo::DownloadAck { object: o } | Sdo::UploadData { object: o, .. }))
                if o == object =>
            {
                return Ok(reply);
            }
            _ => continue,
        }
    }
}

/// One SDO download.
async fn sdo_write(
    s: &Cia402Settings,
    ids: &CobIds,
    sock: &socketcan::tokio::CanSocket,
    object: Object,
    value: u32,
    len: u8,
) -> std::result::Result<(), SdoFailure> {
    let request = Sdo::Download { object, value, len };
    match sdo_exchange(s, ids, sock, request, object).await? {
        Sdo::DownloadAck { .. } => Ok(()),
        _ => Err(SdoFailure::Link(LinkError::Malformed)),
    }
}

/// One SDO upload.
async fn sdo_read(
    s: &Cia402Settings,
    ids: &CobIds,
    sock: &socketcan::tokio::CanSocket,
    object: Object,
) -> std::result::Result<u32, SdoFailure> {
    match sdo_exchange(s, ids, sock, Sdo::Upload { object }, object).await? {
        Sdo::UploadData { value, .. } => Ok(value),
        _ => Err(SdoFailure::Link(LinkError::Malformed)),
    }
}

/// Logs a refused transfer (`action`: `write 0x6060:0 = 0xa`, `read
/// 0x1a00:2`) and turns it into the link error the status shows.
fn refused(
    s: &Cia402Settings,
    what: &str,
    action: &str,
    object: Object,
    f: SdoFailure,
) -> LinkError {
    match f {
        SdoFailure::Link(e) => e,
        SdoFailure::Abort(code) => {
            tracing::error!(
                "CiA 402 drive {} node {}: {what}: SDO {action} refused: {:#010x} ({})",
                s.interface,
                s.node,
                code,
                cia402::abort::describe(code)
            );
            LinkError::Configuration(object.index, object.sub)
        }
    }
}

fn write_action(object: Object, value: u32) -> String {
    format!("write {:#06x}:{} = {value:#x}", object.index, object.sub)
}

/// Sets one PDO as `want` says: read back; where it differs, write it in the
/// CiA 301 order and read it back again. A node with a fixed mapping that is
/// already right is left alone; one that refuses or does not keep it is an
/// error naming the object.
async fn configure_pdo(
    s: &Cia402Settings,
    ids: &CobIds,
    sock: &socketcan::tokio::CanSocket,
    want: &PdoConfig,
) -> std::result::Result<(), LinkError> {
    let mut matches = true;
    for (object, value, mask) in want.readback() {
        match sdo_read(s, ids, sock, object).await {
            Ok(got) if got & mask == value & mask => {}
            Ok(_) | Err(SdoFailure::Abort(_)) => {
                matches = false;
                break;
            }
            Err(SdoFailure::Link(e)) => return Err(e),
        }
    }
    if matches {
        tracing::debug!(
            "CiA 402 drive {} node {}: {} already mapped",
            s.interface,
            s.node,
            want.name
        );
        return Ok(());
    }
    for (object, value, len) in want.writes() {
        sdo_write(s, ids, sock, object, value, len)
            .await
            .map_err(|f| {
                refused(
                    s,
                    &want.describe(object),
                    &write_action(object, value),
                    object,
                    f,
                )
            })?;
    }
    for (object, value, mask) in want.readback() {
        let got = sdo_read(s, ids, sock, object).await.map_err(|f| {
            let action = format!("read {:#06x}:{}", object.index, object.sub);
            refused(s, &want.describe(object), &action, object, f)
        })?;
        if got & mask != value & mask {
            tracing::error!(
                "CiA 402 drive {} node {}: {}: {:#06x}:{} reads {got:#x} after writing {value:#x}",
                s.interface,
                s.node,
                want.describe(object),
                object.index,
                object.sub
            );
            return Err(LinkError::Configuration(object.index, object.sub));
        }
    }
    tracing::info!(
        "CiA 402 drive {} node {}: {} mapped ({})",
        s.interface,
        s.node,
        want.name,
        want.entries
            .iter()
            .map(|e| format!("{:#06x} {} bits", e.object.index, e.bits))
            .collect::<Vec<_>>()
            .join(", ")
    );
    Ok(())
}

async fn send(sock: &socketcan::tokio::CanSocket, id: u16, data: &[u8]) -> std::io::Result<()> {
    match frame(id, data) {
        Some(f) => sock.write_frame(f).await,
        None => Ok(()),
    }
}

/// Configures the node and runs the cyclic exchange until the link breaks
/// or a stop is asked.
async fn session(
    s: &Cia402Settings,
    sock: &socketcan::tokio::CanSocket,
    image: &ProcessImage,
    stop: &AtomicBool,
    wake: &tokio::net::UnixDatagram,
) -> End {
    let Ok(ids) = CobIds::of(s.node) else {
        return End::Stop;
    };
    if send(sock, cia402::NMT, &NmtCommand::PreOperational.frame(s.node))
        .await
        .is_err()
    {
        image.count_error(LinkError::Disconnected);
        return End::Restart;
    }
    // 0x1016:1 = node id << 16 | consumer time (ms, 16 bits): three of our periods.
    let consumer_ms = (u32::from(s.master_heartbeat_ms) * 3).min(0xFFFF);
    let consumer = (u32::from(s.master_node) << 16) | consumer_ms;
    let mut writes = vec![
        (objects::MODES_OF_OPERATION, s.mode.code() as u8 as u32, 1),
        (objects::PRODUCER_HEARTBEAT, u32::from(s.heartbeat_ms), 2),
    ];
    if s.master_heartbeat_ms > 0 {
        writes.push((objects::CONSUMER_HEARTBEAT, consumer, 4));
        writes.push((objects::ABORT_CONNECTION, 1, 2));
    }
    for (object, value, len) in writes {
        if let Err(f) = sdo_write(s, &ids, sock, object, value, len).await {
            let action = write_action(object, value);
            image.count_error(refused(s, "configuration", &action, object, f));
            return End::Restart;
        }
    }
    let (rpdo1, tpdo1) = (
        PdoConfig::rpdo1(s.mode, &ids),
        PdoConfig::tpdo1(s.feedback, &ids),
    );
    for want in [&rpdo1, &tpdo1] {
        if let Err(e) = configure_pdo(s, &ids, sock, want).await {
            image.count_error(e);
            return End::Restart;
        }
    }
    if send(sock, cia402::NMT, &NmtCommand::Start.frame(s.node))
        .await
        .is_err()
    {
        image.count_error(LinkError::Disconnected);
        return End::Restart;
    }
    tracing::info!(
        "CiA 402 drive {} node {}: configured ({}, heartbeat {} ms), started",
        s.interface,
        s.node,
        s.mode.structure(s.feedback),
        s.heartbeat_ms
    );
    let hb_timeout = Duration::from_millis(u64::from(s.heartbeat_ms) * 3);
    // Our heartbeat and the SYNC are the bus's: shared with the masters of
    // the other nodes on this interface, one producer of each.
    let _master_heartbeat = (s.master_heartbeat_ms > 0)
        .then(|| MasterHeartbeat::shared(&s.interface, s.master_node, s.master_heartbeat_ms))
        .flatten();
    let sync = s
        .sync
        .then(|| bus::sync_rounds(&s.interface, s.period).join(s.node));
    // The round this master waits on another member's RPDO for.
    let mut sync_pending: Option<(Instant, u64)> = None;
    let mut last_heartbeat = Instant::now();
    let mut heartbeat_lost = false;
    let mut power = PowerState::SwitchOnDisabled;
    // Fault resets the loop asked for: each new request is one rising edge
    // of bit 7 (0, then the reset bit), sent over the next two cycles.
    let mut resets_seen = image.fault_reset_requests();
    let mut reset_cycles = 0u8;
    // The EMCY code stays until the drive leaves its fault after a reset.
    let mut clear_emcy = false;
    let target_range = pdo::target_of(s.mode).range();
    let mut last_target = 0i64;
    // Without a command for two periods (the loop stopped writing) the
    // cycle runs anyway: a keep-alive, never an extra one between ticks.
    let idle = 2 * s.period;
    let mut cycle_due = Instant::now() + idle;
    let mut buf = [0u8; 16];
    image.set_connected(true);
    loop {
        let stopping = stop.load(Ordering::Relaxed);
        // Once the heartbeat is lost its deadline is in the past: waiting
        // for it again would return at once and spin.
        let mut next_tick = if heartbeat_lost {
            cycle_due
        } else {
            cycle_due.min(last_heartbeat + hb_timeout)
        };
        if let Some((deadline, _)) = sync_pending {
            next_tick = next_tick.min(deadline);
        }
        let mut cycle = stopping;
        tokio::select! {
            r = sock.read_frame() => match r {
                Ok(f) => {
                    if let Some(end) = on_frame(s, &ids, &tpdo1, &f, image, &mut power, &mut last_heartbeat, heartbeat_lost) {
                        return end;
                    }
                }
                Err(e) => {
                    tracing::warn!("CiA 402 drive {}: {}", s.interface, super::open_error(&s.interface, &e));
                    image.count_error(LinkError::Disconnected);
                    return End::Restart;
                }
            },
            r = wake.recv(&mut buf) => {
                if r.is_ok() {
                    cycle = true;
                }
            },
            () = tokio::time::sleep_until(next_tick) => {},
        }
        let now = Instant::now();
        // Heartbeat watch.
        let lost = now.duration_since(last_heartbeat) > hb_timeout;
        if lost && !heartbeat_lost {
            tracing::warn!(
                "CiA 402 drive {} node {}: heartbeat lost (none for {} ms)",
                s.interface,
                s.node,
                hb_timeout.as_millis()
            );
            image.count_error(LinkError::Timeout);
            image.set_connected(false);
            // The loop sees a fault even if PDOs still flow.
            image.publish_feedback(image.last_value(), true);
        } else if !lost && heartbeat_lost {
            image.set_connected(true);
        }
        heartbeat_lost = lost;
        if let (Some((deadline, round)), Some(member)) = (sync_pending, &sync)
            && now >= deadline
        {
            sync_pending = None;
            if member.overdue(round, now) && send(sock, cia402::SYNC, &[]).await.is_err() {
                image.count_error(LinkError::Bus);
            }
        }
        if now >= cycle_due {
            cycle = true;
        }
        if cycle {
            cycle_due = now + idle;
            let requests = image.fault_reset_requests();
            if requests != resets_seen {
                resets_seen = requests;
                reset_cycles = 2;
                clear_emcy = true;
                tracing::info!(
                    "CiA 402 drive {} node {}: fault reset requested",
                    s.interface,
                    s.node
                );
            }
            if clear_emcy
                && reset_cycles == 0
                && !matches!(power, PowerState::Fault | PowerState::FaultReactionActive)
            {
                clear_emcy = false;
                image.set_emcy(0);
            }
            let reset_phase = reset_cycles == 1;
            reset_cycles = reset_cycles.saturating_sub(1);
            let enable = image.enabled() && !stopping;
            let cw = power.next_controlword(enable, reset_phase);
            let (u, _) = image.take_command();
            let raw = (u / s.command_scale).round();
            // The target object's own type bounds it (INTEGER16 for a
            // torque): out of range is an error and the last target stays.
            let target = if raw.is_finite()
                && raw >= target_range.0 as f64
                && raw <= target_range.1 as f64
            {
                raw as i64
            } else {
                image.count_error(LinkError::Unencodable);
                last_target
            };
            last_target = target;
            let ok = match pdo::encode(&rpdo1.entries, &[i64::from(cw), target]) {
                Ok((data, n)) => {
                    send(sock, ids.rpdo1, &data[..n]).await.is_ok()
                        && match sync.as_ref().map(|m| m.submitted(Instant::now())) {
                            None => true,
                            Some(SyncCall::By { deadline, round }) => {
                                sync_pending = Some((deadline, round));
                                true
                            }
                            Some(SyncCall::Now) => {
                                sync_pending = None;
                                send(sock, cia402::SYNC, &[]).await.is_ok()
                            }
                        }
                }
                Err(_) => {
                    image.count_error(LinkError::Unencodable);
                    true
                }
            };
            if !ok {
                // ENOBUFS (bus saturated or off) or the interface went down.
                image.count_error(LinkError::Bus);
            }
        }
        if stopping {
            // The last RPDO disabled the drive; the node stays operational.
            return End::Stop;
        }
    }
}

/// Handles one received frame; `Some` ends the session.
#[allow(clippy::too_many_arguments)]
fn on_frame(
    s: &Cia402Settings,
    ids: &CobIds,
    tpdo1: &PdoConfig,
    f: &CanFrame,
    image: &ProcessImage,
    power: &mut PowerState,
    last_heartbeat: &mut Instant,
    heartbeat_lost: bool,
) -> Option<End> {
    if let CanFrame::Error(e) = f {
        let c = bus_condition(e.error_bits(), e.data());
        image.count_error(LinkError::Bus);
        if c.bus_off {
            tracing::warn!("CAN {}: bus-off", s.interface);
            image.set_connected(false);
        } else if c.error_passive {
            tracing::warn!("CAN {}: error-passive", s.interface);
        } else if c.restarted {
            tracing::info!("CAN {}: controller restarted", s.interface);
        }
        return None;
    }
    let (id, extended) = id_of(f);
    if extended {
        return None;
    }
    let id = id as u16;
    if id == ids.tpdo1 {
        match pdo::decode(&tpdo1.entries, f.data()) {
            Ok([sw, actual, ..]) => {
                let sw = sw as u16;
                *power = PowerState::of(sw);
                image.set_state(u32::from(sw));
                let fault = matches!(*power, PowerState::Fault | PowerState::FaultReactionActive)
                    || heartbeat_lost;
                image.publish_feedback(actual as f64 * s.feedback_scale, fault);
            }
            Err(_) => image.count_error(LinkError::Malformed),
        }
    } else if id == ids.heartbeat {
        match NmtState::decode(f.data()) {
            Ok(NmtState::BootUp) => {
                tracing::warn!(
                    "CiA 402 drive {} node {}: rebooted: reconfiguring",
                    s.interface,
                    s.node
                );
                return Some(End::Restart);
            }
            Ok(_) => *last_heartbeat = Instant::now(),
            Err(_) => image.count_error(LinkError::Malformed),
        }
    } else if id == ids.emcy {
        match Emcy::decode(f.data()) {
            Ok(e) => {
                // The code stays until a fault reset (an EMCY reset from
                // the node does not erase what the operator must see).
                if !e.is_reset() {
                    image.set_emcy(e.code);
                }
                if e.is_reset() {
                    tracing::info!("CiA 402 drive {} node {}: EMCY reset", s.interface, s.node);
                } else {
                    tracing::warn!(
                        "CiA 402 drive {} node {}: EMCY {:#06x} ({}), error register {:#04x}",
                        s.interface,
                        s.node,
                        e.code,
                        e.class(),
                        e.register
                    );
                }
            }
            Err(_) => image.count_error(LinkError::Malformed),
        }
    }
    None
}
