//! The CiA 402 master for one drive (node) on a CAN interface.
//!
//! Start-up: NMT pre-operational; SDO downloads of the mode of operation
//! (0x6060), the node's heartbeat producer time (0x1017), its consumer of
//! our heartbeat (0x1016:1) and the abort connection option (0x6007: fault
//! when the master goes silent); NMT start. Then, each command the loop
//! writes: RPDO1 (controlword, target) and SYNC; the node answers TPDO1
//! (statusword, actual value), published as feedback. The controlword walks
//! the power state machine to *Operation enabled* while the loop enables
//! the drive (to *Switch on disabled* otherwise) and resets faults with a
//! rising bit 7. The node's heartbeat is watched (3 producer periods): a
//! loss flags a fault and the link down; EMCY codes go to the health report;
//! error frames count as bus errors (bus-off: link down); a boot-up or a
//! broken socket (interface down) restarts the session from configuration.

use super::cia402::{
    self, CobIds, Emcy, Mode, NmtCommand, NmtState, Object, PowerState, Sdo, objects,
};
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
        if self.heartbeat_ms == 0 {
            return Err(bad(
                "heartbeat_ms must be positive (the node's liveness)".into()
            ));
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
                return Err(bad(format!("{k} {v} must be finite and non-zero")));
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

/// One SDO download, answered within the timeout; other frames meanwhile
/// are ignored (the node is pre-operational: nothing cyclic flows).
async fn sdo_write(
    s: &Cia402Settings,
    ids: &CobIds,
    sock: &socketcan::tokio::CanSocket,
    object: Object,
    value: u32,
    len: u8,
) -> std::result::Result<(), LinkError> {
    let req = Sdo::Download { object, value, len }.encode();
    let f = frame(ids.sdo_rx, &req).ok_or(LinkError::Malformed)?;
    sock.write_frame(f)
        .await
        .map_err(|_| LinkError::Disconnected)?;
    let deadline = Instant::now() + s.sdo_timeout;
    loop {
        let got = tokio::time::timeout_at(deadline, sock.read_frame()).await;
        let f = match got {
            Err(_) => return Err(LinkError::Timeout),
            Ok(Err(_)) => return Err(LinkError::Disconnected),
            Ok(Ok(f)) => f,
        };
        if id_of(&f) != (u32::from(ids.sdo_tx), false) {
            continue;
        }
        return match Sdo::decode(f.data(), true) {
            Ok(Sdo::DownloadAck { object: o }) if o == object => Ok(()),
            Ok(Sdo::Abort { object: o, code }) if o == object => {
                tracing::warn!(
                    "CiA 402 drive {} node {}: SDO write {:#06x}:{} = {value} refused: {:#010x} ({})",
                    s.interface,
                    s.node,
                    object.index,
                    object.sub,
                    code,
                    cia402::abort::describe(code)
                );
                Err(LinkError::Exception(0))
            }
            _ => continue,
        };
    }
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
        if let Err(e) = sdo_write(s, &ids, sock, object, value, len).await {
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
        "CiA 402 drive {} node {}: configured ({:?}, heartbeat {} ms), started",
        s.interface,
        s.node,
        s.mode,
        s.heartbeat_ms
    );
    let hb_timeout = Duration::from_millis(u64::from(s.heartbeat_ms) * 3);
    let master_period = Duration::from_millis(u64::from(s.master_heartbeat_ms.max(1)));
    let mut last_heartbeat = Instant::now();
    let mut heartbeat_lost = false;
    let mut next_master_heartbeat = Instant::now();
    let mut power = PowerState::SwitchOnDisabled;
    let mut reset_phase = false;
    let mut last_target = 0i32;
    // Without a command for two periods (the loop stopped writing) the
    // cycle runs anyway: a keep-alive, never an extra one between ticks.
    let idle = 2 * s.period;
    let mut cycle_due = Instant::now() + idle;
    let mut buf = [0u8; 16];
    image.set_connected(true);
    loop {
        let stopping = stop.load(Ordering::Relaxed);
        let next_tick = [cycle_due, last_heartbeat + hb_timeout]
            .into_iter()
            .chain((s.master_heartbeat_ms > 0).then_some(next_master_heartbeat))
            .min()
            .unwrap_or(cycle_due);
        let mut cycle = stopping;
        tokio::select! {
            r = sock.read_frame() => match r {
                Ok(f) => {
                    if let Some(end) = on_frame(s, &ids, &f, image, &mut power, &mut last_heartbeat, heartbeat_lost) {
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
        if s.master_heartbeat_ms > 0 && now >= next_master_heartbeat {
            let _ = send(
                sock,
                0x700 + u16::from(s.master_node),
                &[NmtState::Operational.byte()],
            )
            .await;
            next_master_heartbeat = now + master_period;
        }
        if now >= cycle_due {
            cycle = true;
        }
        if cycle {
            cycle_due = now + idle;
            reset_phase = !reset_phase;
            let enable = image.enabled() && !stopping;
            let cw = power.next_controlword(enable, reset_phase);
            let (u, _) = image.take_command();
            let raw = (u / s.command_scale).round();
            let target =
                if raw.is_finite() && raw >= f64::from(i32::MIN) && raw <= f64::from(i32::MAX) {
                    raw as i32
                } else {
                    image.count_error(LinkError::Unencodable);
                    last_target
                };
            last_target = target;
            let ok = send(sock, ids.rpdo1, &cia402::rpdo(cw, target))
                .await
                .is_ok()
                && (!s.sync || send(sock, cia402::SYNC, &[]).await.is_ok());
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
fn on_frame(
    s: &Cia402Settings,
    ids: &CobIds,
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
        match cia402::decode_tpdo(f.data()) {
            Ok((sw, actual)) => {
                *power = PowerState::of(sw);
                image.set_state(u32::from(sw));
                let fault = matches!(*power, PowerState::Fault | PowerState::FaultReactionActive)
                    || heartbeat_lost;
                image.publish_feedback(f64::from(actual) * s.feedback_scale, fault);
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
                image.set_emcy(e.code);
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
