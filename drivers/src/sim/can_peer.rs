//! The simulated drive on a CAN bus: a CiA 402 node (NMT, SDO server for
//! the objects the master configures, SYNC → TPDO1, RPDO1 → the power state
//! machine and the command, heartbeat producer and consumer, EMCY on a
//! fault), or a raw-frame peer ([`RAW_COMMAND`] in, [`RAW_FEEDBACK`] out
//! after each command). Its plant and fault injection are the shared
//! [`PeerState`]: a fault window puts the node in *Fault* with EMCY 0x2310,
//! silence stops every frame, `heartbeat_stop` stops the heartbeat alone.

use super::pdo_od::PdoObjects;
use super::peer::PeerState;
use crate::can::cia402::{
    self, CobIds, Emcy, NmtCommand, NmtState, Object, PowerState, Sdo, abort, objects,
};
use crate::can::pdo::{self, Entry};
use crate::can::raw::{Endian, Field};
use crate::can::{frame, id_of};
use crate::error::Result;
use socketcan::{CanFrame, EmbeddedFrame};
use std::sync::Arc;
use std::time::Duration;
use tokio::time::Instant;

/// Units of the node's 32-bit targets and actual values (position,
/// velocity): 10⁻⁴.
pub const NODE_SCALE: f64 = 1e-4;
/// Units of its 16-bit torque objects (0x6071, 0x6077): 10⁻³, CiA 402's
/// per mille of the rated torque.
pub const TORQUE_SCALE: f64 = 1e-3;
/// EMCY code of an RPDO shorter than its mapping (PDO not processed due to
/// a length error).
pub const PDO_LENGTH_EMCY: u16 = 0x8210;
/// EMCY code of an RPDO longer than its mapping (PDO length exceeded).
pub const PDO_LONG_EMCY: u16 = 0x8220;

/// The engineering unit of one raw count of `e`.
fn unit(e: Entry) -> f64 {
    if e.bits == 16 {
        TORQUE_SCALE
    } else {
        NODE_SCALE
    }
}

/// EMCY code of an injected fault (continuous over-current, device output side).
pub const FAULT_EMCY: u16 = 0x2310;
/// EMCY code of a lost master heartbeat (heartbeat error).
pub const HEARTBEAT_EMCY: u16 = 0x8130;

/// The raw peer's command: id 0x201, i32 little-endian at byte 0, × 10⁻⁴.
pub const RAW_COMMAND: Field = Field {
    id: 0x201,
    extended: false,
    offset: 0,
    length: 4,
    endian: Endian::Little,
    signed: true,
    scale: NODE_SCALE,
    value_offset: 0.0,
    dlc: None,
};

/// The raw peer's feedback: id 0x181, i32 little-endian at byte 0, × 10⁻⁴.
pub const RAW_FEEDBACK: Field = Field {
    id: 0x181,
    ..RAW_COMMAND
};

struct Node {
    node: u8,
    nmt: NmtState,
    power: PowerState,
    last_cw: u16,
    mode: i8,
    producer_ms: u16,
    consumer: u32,
    abort_connection: i16,
    master_seen: Instant,
    rpdo: PdoObjects,
    tpdo: PdoObjects,
    /// An EMCY for a bad RPDO length was sent (once, until a good one).
    length_error: bool,
    state: Arc<PeerState>,
}

impl Node {
    fn reset(&mut self) {
        self.nmt = NmtState::PreOperational;
        self.power = PowerState::SwitchOnDisabled;
        self.producer_ms = 0;
        self.consumer = 0;
        self.abort_connection = 1;
        let ids = CobIds::of(self.node).expect("a valid node id");
        self.rpdo = PdoObjects::rpdo1(ids.rpdo1);
        self.tpdo = PdoObjects::tpdo1(ids.tpdo1);
        self.length_error = false;
        self.state.set_enabled(false);
    }

    fn sdo(&mut self, data: &[u8]) -> Option<[u8; 8]> {
        let req = match Sdo::decode(data, false) {
            Ok(r) => r,
            Err(_) => {
                let object = Object {
                    index: u16::from_le_bytes([data.get(1).copied()?, data.get(2).copied()?]),
                    sub: data.get(3).copied()?,
                };
                return Some(
                    Sdo::Abort {
                        object,
                        code: abort::BAD_COMMAND,
                    }
                    .encode(),
                );
            }
        };
        if let Some(reply) = self.rpdo.sdo(&req).or_else(|| self.tpdo.sdo(&req)) {
            return Some(reply.encode());
        }
        let reply = match req {
            Sdo::Download { object, value, len } => match (object, len) {
                (objects::MODES_OF_OPERATION, 1) => {
                    self.mode = value as u8 as i8;
                    Sdo::DownloadAck { object }
                }
                (objects::PRODUCER_HEARTBEAT, 2) => {
                    self.producer_ms = value as u16;
                    Sdo::DownloadAck { object }
                }
                (objects::CONSUMER_HEARTBEAT, 4) => {
                    self.consumer = value;
                    self.master_seen = Instant::now();
                    Sdo::DownloadAck { object }
                }
                (objects::ABORT_CONNECTION, 2) => {
                    self.abort_connection = value as u16 as i16;
                    Sdo::DownloadAck { object }
                }
                (
                    objects::MODES_OF_OPERATION
                    | objects::PRODUCER_HEARTBEAT
                    | objects::CONSUMER_HEARTBEAT
                    | objects::ABORT_CONNECTION,
                    _,
                ) => Sdo::Abort {
                    object,
                    code: abort::BAD_LENGTH,
                },
                _ => Sdo::Abort {
                    object,
                    code: abort::NO_OBJECT,
                },
            },
            Sdo::Upload { object } => match object {
                objects::MODES_OF_OPERATION | objects::MODES_DISPLAY => Sdo::UploadData {
                    object,
                    value: u32::from(self.mode as u8),
                    len: 1,
                },
                objects::PRODUCER_HEARTBEAT => Sdo::UploadData {
                    object,
                    value: u32::from(self.producer_ms),
                    len: 2,
                },
                _ => Sdo::Abort {
                    object,
                    code: abort::NO_OBJECT,
                },
            },
            _ => return None,
        };
        Some(reply.encode())
    }

    /// Enters *Fault* with `code` unless already there; the EMCY to send.
    /// TPDO1 as mapped: the statusword, and the plant output as any actual
    /// value (in that object's unit, saturated to its type).
    fn tpdo_data(&self) -> Option<([u8; 8], usize)> {
        if !self.tpdo.valid() {
            return None;
        }
        let mapped = self.tpdo.mapped();
        let values: Vec<i64> = mapped
            .iter()
            .map(|&e| {
                if e.object.index == 0x6041 {
                    i64::from(self.power.statusword() | cia402::status::REMOTE)
                } else {
                    let (lo, hi) = e.range();
                    (self.state.y() / unit(e))
                        .round()
                        .clamp(lo as f64, hi as f64) as i64
                }
            })
            .collect();
        pdo::encode(&mapped, &values).ok()
    }

    fn fault(&mut self, code: u16) -> Option<[u8; 8]> {
        if matches!(self.power, PowerState::Fault) {
            return None;
        }
        self.power = PowerState::Fault;
        self.state.set_enabled(false);
        Some(
            Emcy {
                code,
                register: 0x01 | if code >> 8 == 0x23 { 0x02 } else { 0x10 },
                vendor: [0; 5],
            }
            .encode(),
        )
    }

    fn rpdo(&mut self, data: &[u8]) -> Option<[u8; 8]> {
        if !self.rpdo.valid() {
            return None;
        }
        let mapped = self.rpdo.mapped();
        let values = match pdo::decode(&mapped, data) {
            Ok(v) => {
                self.length_error = false;
                v
            }
            Err(_) if self.length_error => return None,
            Err(_) => {
                self.length_error = true;
                let code = if data.len() < pdo::length(&mapped) {
                    PDO_LENGTH_EMCY
                } else {
                    PDO_LONG_EMCY
                };
                return Some(
                    Emcy {
                        code,
                        register: 0x11,
                        vendor: [0; 5],
                    }
                    .encode(),
                );
            }
        };
        let find = |index: u16| {
            mapped
                .iter()
                .position(|e| e.object.index == index)
                .map(|i| (mapped[i], values[i]))
        };
        let (_, cw) = find(0x6040)?;
        let cw = cw as u16;
        let target = pdo::mode_of(self.mode)
            .and_then(|m| find(pdo::target_of(m).object.index))
            .map(|(e, v)| v as f64 * unit(e));
        let edge = cw & 0x80 != 0 && self.last_cw & 0x80 == 0;
        self.last_cw = cw;
        let mut emcy = None;
        if matches!(self.power, PowerState::Fault) {
            if edge && !self.state.fault() {
                self.power = PowerState::SwitchOnDisabled;
                emcy = Some(
                    Emcy {
                        code: 0,
                        register: 0,
                        vendor: [0; 5],
                    }
                    .encode(),
                );
            }
        } else {
            self.power = self.power.after(cw);
        }
        if let Some(u) = target {
            self.state.set_command(u);
        }
        self.state
            .set_enabled(self.power == PowerState::OperationEnabled);
        emcy
    }
}

/// Serves a CiA 402 node `node` on `sock` until the socket fails.
pub async fn serve_cia402(
    sock: socketcan::tokio::CanSocket,
    state: Arc<PeerState>,
    node: u8,
) -> Result<()> {
    let ids = CobIds::of(node)?;
    let mut n = Node {
        node,
        nmt: NmtState::PreOperational,
        power: PowerState::SwitchOnDisabled,
        last_cw: 0,
        mode: 0,
        producer_ms: 0,
        consumer: 0,
        abort_connection: 1,
        master_seen: Instant::now(),
        rpdo: PdoObjects::rpdo1(ids.rpdo1),
        tpdo: PdoObjects::tpdo1(ids.tpdo1),
        length_error: false,
        state,
    };
    let send = |id: u16, data: &[u8]| frame(id, data);
    // Boot-up.
    let mut out: Vec<CanFrame> = send(ids.heartbeat, &[NmtState::BootUp.byte()])
        .into_iter()
        .collect();
    let mut next_heartbeat = Instant::now();
    let mut watch = tokio::time::interval(Duration::from_millis(2));
    loop {
        for f in out.drain(..) {
            if !n.state.silent() {
                // A full queue (nobody reading) drops the frame, as a bus would.
                let _ = sock.write_frame(f).await;
            }
        }
        tokio::select! {
            r = sock.read_frame() => {
                let f = r.map_err(|e| crate::can::open_error("(node)", &e))?;
                let (id, extended) = id_of(&f);
                if extended || matches!(f, CanFrame::Error(_)) {
                    continue;
                }
                let id = id as u16;
                let data = f.data();
                if id == cia402::NMT {
                    if let [cmd, to] = data && (*to == 0 || *to == n.node) {
                        match NmtCommand::decode(*cmd) {
                            Some(NmtCommand::Start) => n.nmt = NmtState::Operational,
                            Some(NmtCommand::Stop) => n.nmt = NmtState::Stopped,
                            Some(NmtCommand::PreOperational) => n.nmt = NmtState::PreOperational,
                            Some(NmtCommand::ResetNode | NmtCommand::ResetCommunication) => {
                                n.reset();
                                out.extend(send(ids.heartbeat, &[NmtState::BootUp.byte()]));
                            }
                            None => {}
                        }
                    }
                } else if id == ids.sdo_rx {
                    if let Some(reply) = n.sdo(data) {
                        out.extend(send(ids.sdo_tx, &reply));
                    }
                } else if id == cia402::SYNC && n.nmt == NmtState::Operational {
                    if let Some((data, len)) = n.tpdo_data() {
                        out.extend(send(ids.tpdo1, &data[..len]));
                    }
                } else if id == ids.rpdo1 && n.nmt == NmtState::Operational {
                    if let Some(e) = n.rpdo(data) {
                        out.extend(send(ids.emcy, &e));
                    }
                } else if n.consumer != 0 && u32::from(id) == 0x700 + (n.consumer >> 16) {
                    n.master_seen = Instant::now();
                }
            }
            _ = watch.tick() => {
                let now = Instant::now();
                if n.state.fault()
                    && let Some(e) = n.fault(FAULT_EMCY)
                {
                    out.extend(send(ids.emcy, &e));
                }
                let consumer_ms = u64::from(n.consumer & 0xFFFF);
                if consumer_ms > 0
                    && n.abort_connection == 1
                    && n.power == PowerState::OperationEnabled
                    && now.duration_since(n.master_seen) > Duration::from_millis(consumer_ms)
                    && let Some(e) = n.fault(HEARTBEAT_EMCY)
                {
                    out.extend(send(ids.emcy, &e));
                }
                if n.producer_ms > 0 && now >= next_heartbeat {
                    next_heartbeat = now + Duration::from_millis(u64::from(n.producer_ms));
                    if n.state.heartbeat() {
                        out.extend(send(ids.heartbeat, &[n.nmt.byte()]));
                    }
                }
            }
        }
    }
}

/// Serves the raw-frame peer on `sock` until the socket fails: each command
/// frame sets the command (the power stage is on while commands come) and
/// is answered with a feedback frame.
pub async fn serve_raw(sock: socketcan::tokio::CanSocket, state: Arc<PeerState>) -> Result<()> {
    state.set_enabled(true);
    loop {
        let f = sock
            .read_frame()
            .await
            .map_err(|e| crate::can::open_error("(raw peer)", &e))?;
        if id_of(&f) != (RAW_COMMAND.id, false) {
            continue;
        }
        let Ok(u) = RAW_COMMAND.decode(f.data()) else {
            continue;
        };
        state.set_command(u);
        if state.silent() {
            continue;
        }
        let mut data = [0u8; 8];
        if let Ok(n) = RAW_FEEDBACK.encode(state.y(), &mut data)
            && let Some(reply) = frame(RAW_FEEDBACK.id as u16, &data[..n])
        {
            let _ = sock.write_frame(reply).await;
        }
    }
}
