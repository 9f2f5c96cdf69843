//! The CANopen / CiA 402 subset a drive needs, as pure encoders and decoders
//! (no sockets here): NMT, SYNC, heartbeat, EMCY, SDO expedited transfers,
//! the process data objects of the cyclic exchange, and the CiA 402 power
//! state machine (statusword states, controlword commands, the next
//! controlword on the way to *Operation enabled* or out of a fault).
//!
//! The process data themselves (mapping, sizes per mode) are in
//! [`super::pdo`].
//!
//! COB-IDs are the predefined connection set: NMT 0x000, SYNC 0x080,
//! EMCY 0x080 + node, TPDO1 0x180 + node, RPDO1 0x200 + node, SDO
//! 0x580 + node (server → client) and 0x600 + node (client → server),
//! heartbeat 0x700 + node.

use crate::error::{DriverError, Result};

/// COB-ID of the NMT service.
pub const NMT: u16 = 0x000;
/// COB-ID of SYNC.
pub const SYNC: u16 = 0x080;

/// The COB-IDs of node `node`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CobIds {
    /// Emergency (node → master).
    pub emcy: u16,
    /// TPDO1: statusword + actual value (node → master).
    pub tpdo1: u16,
    /// RPDO1: controlword + target (master → node).
    pub rpdo1: u16,
    /// SDO server → client.
    pub sdo_tx: u16,
    /// SDO client → server.
    pub sdo_rx: u16,
    /// Heartbeat (node → all).
    pub heartbeat: u16,
}

impl CobIds {
    /// The predefined connection set of `node` (1-127).
    pub fn of(node: u8) -> Result<Self> {
        if !(1..=127).contains(&node) {
            return Err(DriverError::NodeId { node });
        }
        let n = u16::from(node);
        Ok(CobIds {
            emcy: 0x080 + n,
            tpdo1: 0x180 + n,
            rpdo1: 0x200 + n,
            sdo_tx: 0x580 + n,
            sdo_rx: 0x600 + n,
            heartbeat: 0x700 + n,
        })
    }
}

/// NMT commands (CiA 301 §7.2.8.3.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NmtCommand {
    /// Start remote node (→ operational).
    Start = 0x01,
    /// Stop remote node (→ stopped).
    Stop = 0x02,
    /// Enter pre-operational.
    PreOperational = 0x80,
    /// Reset node (application).
    ResetNode = 0x81,
    /// Reset communication.
    ResetCommunication = 0x82,
}

impl NmtCommand {
    /// The 2-byte NMT frame for `node` (0: all nodes).
    pub fn frame(self, node: u8) -> [u8; 2] {
        [self as u8, node]
    }

    /// Decodes an NMT frame's command byte.
    pub fn decode(byte: u8) -> Option<Self> {
        Some(match byte {
            0x01 => NmtCommand::Start,
            0x02 => NmtCommand::Stop,
            0x80 => NmtCommand::PreOperational,
            0x81 => NmtCommand::ResetNode,
            0x82 => NmtCommand::ResetCommunication,
            _ => return None,
        })
    }
}

/// The NMT state a heartbeat reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NmtState {
    /// Boot-up (the first heartbeat after a reset).
    BootUp,
    /// Stopped.
    Stopped,
    /// Operational.
    Operational,
    /// Pre-operational.
    PreOperational,
}

impl NmtState {
    /// The heartbeat byte.
    pub fn byte(self) -> u8 {
        match self {
            NmtState::BootUp => 0x00,
            NmtState::Stopped => 0x04,
            NmtState::Operational => 0x05,
            NmtState::PreOperational => 0x7F,
        }
    }

    /// Decodes a heartbeat's data (exactly one byte; the toggle bit ignored).
    pub fn decode(data: &[u8]) -> Result<Self> {
        let [b] = data else {
            return Err(length("heartbeat", 1, data.len()));
        };
        Ok(match b & 0x7F {
            0x00 => NmtState::BootUp,
            0x04 => NmtState::Stopped,
            0x05 => NmtState::Operational,
            0x7F => NmtState::PreOperational,
            other => return Err(protocol("heartbeat", format!("state byte {other:#04x}"))),
        })
    }
}

/// A frame of the wrong length.
pub(crate) fn length(what: &'static str, expected: usize, got: usize) -> DriverError {
    DriverError::ReplyLength {
        what,
        expected,
        got,
        unit: "bytes",
    }
}

fn protocol(what: &str, reason: String) -> DriverError {
    DriverError::Protocol {
        what: what.into(),
        reason,
    }
}

/// An emergency message (CiA 301 §7.2.7.3.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Emcy {
    /// Emergency error code (0x0000: error reset / no error).
    pub code: u16,
    /// Error register (object 0x1001).
    pub register: u8,
    /// Manufacturer-specific bytes.
    pub vendor: [u8; 5],
}

impl Emcy {
    /// The 8-byte frame.
    pub fn encode(&self) -> [u8; 8] {
        let c = self.code.to_le_bytes();
        let v = self.vendor;
        [c[0], c[1], self.register, v[0], v[1], v[2], v[3], v[4]]
    }

    /// Decodes an EMCY frame (8 bytes).
    pub fn decode(data: &[u8]) -> Result<Self> {
        let d: &[u8; 8] = data.try_into().map_err(|_| length("EMCY", 8, data.len()))?;
        Ok(Emcy {
            code: u16::from_le_bytes([d[0], d[1]]),
            register: d[2],
            vendor: [d[3], d[4], d[5], d[6], d[7]],
        })
    }

    /// Whether this message clears the error (code 0x0000).
    pub fn is_reset(&self) -> bool {
        self.code == 0
    }

    /// The error class of the code (CiA 301 table 21).
    pub fn class(&self) -> &'static str {
        match self.code >> 8 {
            0x00 => "no error",
            0x10 => "generic error",
            0x20..=0x23 => "current",
            0x30..=0x33 => "voltage",
            0x40..=0x42 => "temperature",
            0x50 => "device hardware",
            0x60..=0x63 => "device software",
            0x70 => "additional modules",
            0x80..=0x82 => "monitoring (communication / protocol)",
            0x84 => "velocity / speed controller",
            0x86 => "position controller",
            0x90 => "external error",
            0xF0 => "additional functions",
            0xFF => "device specific",
            _ => "unknown class",
        }
    }
}

/// A CANopen object address: index and sub-index.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Object {
    /// Index.
    pub index: u16,
    /// Sub-index.
    pub sub: u8,
}

/// Objects the master configures.
pub mod objects {
    use super::Object;
    /// Consumer heartbeat time, first entry (node id << 16 | ms).
    pub const CONSUMER_HEARTBEAT: Object = Object {
        index: 0x1016,
        sub: 1,
    };
    /// Producer heartbeat time (ms, u16).
    pub const PRODUCER_HEARTBEAT: Object = Object {
        index: 0x1017,
        sub: 0,
    };
    /// Abort connection option code (i16): 1 = fault on a communication error.
    pub const ABORT_CONNECTION: Object = Object {
        index: 0x6007,
        sub: 0,
    };
    /// Modes of operation (i8).
    pub const MODES_OF_OPERATION: Object = Object {
        index: 0x6060,
        sub: 0,
    };
    /// Modes of operation display (i8).
    pub const MODES_DISPLAY: Object = Object {
        index: 0x6061,
        sub: 0,
    };
}

/// An SDO transfer as seen on the wire (expedited transfers only: up to 4
/// bytes, which covers every object the drive needs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sdo {
    /// Client: initiate download (write) of `len` (1-4) bytes.
    Download {
        /// Object.
        object: Object,
        /// Value, little-endian in the low bytes.
        value: u32,
        /// Bytes of the value (1-4).
        len: u8,
    },
    /// Server: download confirmed.
    DownloadAck {
        /// Object.
        object: Object,
    },
    /// Client: initiate upload (read).
    Upload {
        /// Object.
        object: Object,
    },
    /// Server: expedited upload response.
    UploadData {
        /// Object.
        object: Object,
        /// Value.
        value: u32,
        /// Bytes of the value (1-4).
        len: u8,
    },
    /// Either side: abort with a CiA 301 abort code.
    Abort {
        /// Object.
        object: Object,
        /// Abort code (e.g. 0x0602_0000: object does not exist).
        code: u32,
    },
}

/// SDO abort codes (CiA 301 table 22) used here.
pub mod abort {
    /// Protocol timed out.
    pub const TIMEOUT: u32 = 0x0504_0000;
    /// Command specifier not valid or unknown.
    pub const BAD_COMMAND: u32 = 0x0504_0001;
    /// Object does not exist in the object dictionary.
    pub const NO_OBJECT: u32 = 0x0602_0000;
    /// Data type does not match (length of service parameter).
    pub const BAD_LENGTH: u32 = 0x0607_0010;
    /// Value range of parameter exceeded.
    pub const RANGE: u32 = 0x0609_0030;
    /// Data cannot be stored (device state).
    pub const DEVICE_STATE: u32 = 0x0800_0022;

    /// A short description of `code`.
    pub fn describe(code: u32) -> &'static str {
        match code {
            TIMEOUT => "SDO protocol timed out",
            BAD_COMMAND => "command specifier not valid",
            NO_OBJECT => "object does not exist",
            BAD_LENGTH => "data type / length does not match",
            RANGE => "value range exceeded",
            DEVICE_STATE => "not possible in the device state",
            _ => "abort",
        }
    }
}

impl Sdo {
    /// The 8-byte frame.
    pub fn encode(&self) -> [u8; 8] {
        let head = |cs: u8, o: Object| {
            let i = o.index.to_le_bytes();
            [cs, i[0], i[1], o.sub]
        };
        let with = |h: [u8; 4], v: u32| {
            let b = v.to_le_bytes();
            [h[0], h[1], h[2], h[3], b[0], b[1], b[2], b[3]]
        };
        match *self {
            // ccs 1, expedited, size indicated: 0x23 | (4 − len) << 2.
            Sdo::Download { object, value, len } => {
                with(head(0x23 | ((4 - len.clamp(1, 4)) << 2), object), value)
            }
            Sdo::DownloadAck { object } => with(head(0x60, object), 0),
            Sdo::Upload { object } => with(head(0x40, object), 0),
            Sdo::UploadData { object, value, len } => {
                with(head(0x43 | ((4 - len.clamp(1, 4)) << 2), object), value)
            }
            Sdo::Abort { object, code } => with(head(0x80, object), code),
        }
    }

    /// Decodes an SDO frame; `from_server` picks the direction (the command
    /// specifiers of the two directions overlap).
    pub fn decode(data: &[u8], from_server: bool) -> Result<Self> {
        let d: &[u8; 8] = data.try_into().map_err(|_| length("SDO", 8, data.len()))?;
        let object = Object {
            index: u16::from_le_bytes([d[1], d[2]]),
            sub: d[3],
        };
        let value = u32::from_le_bytes([d[4], d[5], d[6], d[7]]);
        let cs = d[0] >> 5;
        let expedited_len = |b: u8| -> Result<u8> {
            match b & 0x03 {
                0x03 => Ok(4 - ((b >> 2) & 0x03)),
                0x02 => Ok(4),
                _ => Err(protocol(
                    "SDO",
                    format!(
                        "segmented transfer {b:#04x} of {:#06x}:{} (only expedited)",
                        object.index, object.sub
                    ),
                )),
            }
        };
        let masked = |v: u32, len: u8| {
            if len >= 4 {
                v
            } else {
                v & ((1u32 << (8 * len)) - 1)
            }
        };
        Ok(match (from_server, cs) {
            (_, 4) => Sdo::Abort {
                object,
                code: value,
            },
            (false, 1) => {
                let len = expedited_len(d[0])?;
                Sdo::Download {
                    object,
                    value: masked(value, len),
                    len,
                }
            }
            (false, 2) => Sdo::Upload { object },
            (true, 3) => Sdo::DownloadAck { object },
            (true, 2) => {
                let len = expedited_len(d[0])?;
                Sdo::UploadData {
                    object,
                    value: masked(value, len),
                    len,
                }
            }
            _ => {
                return Err(protocol(
                    "SDO",
                    format!(
                        "command byte {:#04x} from the {}",
                        d[0],
                        if from_server { "server" } else { "client" }
                    ),
                ));
            }
        })
    }
}

/// The CiA 402 power states (statusword bits 0-3, 5, 6).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PowerState {
    /// Not ready to switch on.
    NotReadyToSwitchOn,
    /// Switch on disabled.
    SwitchOnDisabled,
    /// Ready to switch on.
    ReadyToSwitchOn,
    /// Switched on.
    SwitchedOn,
    /// Operation enabled (the drive follows the target).
    OperationEnabled,
    /// Quick stop active.
    QuickStopActive,
    /// Fault reaction active.
    FaultReactionActive,
    /// Fault.
    Fault,
}

/// Statusword bits.
pub mod status {
    /// Ready to switch on.
    pub const READY: u16 = 1 << 0;
    /// Switched on.
    pub const SWITCHED_ON: u16 = 1 << 1;
    /// Operation enabled.
    pub const OPERATION_ENABLED: u16 = 1 << 2;
    /// Fault.
    pub const FAULT: u16 = 1 << 3;
    /// Voltage enabled.
    pub const VOLTAGE: u16 = 1 << 4;
    /// Quick stop (active low).
    pub const QUICK_STOP: u16 = 1 << 5;
    /// Switch on disabled.
    pub const SWITCH_ON_DISABLED: u16 = 1 << 6;
    /// Warning.
    pub const WARNING: u16 = 1 << 7;
    /// Remote (controlword is processed).
    pub const REMOTE: u16 = 1 << 9;
}

/// Controlword commands (CiA 402 table 29).
pub mod control {
    /// Shutdown (→ ready to switch on).
    pub const SHUTDOWN: u16 = 0x0006;
    /// Switch on (→ switched on).
    pub const SWITCH_ON: u16 = 0x0007;
    /// Enable operation (→ operation enabled).
    pub const ENABLE_OPERATION: u16 = 0x000F;
    /// Disable voltage (→ switch on disabled).
    pub const DISABLE_VOLTAGE: u16 = 0x0000;
    /// Quick stop.
    pub const QUICK_STOP: u16 = 0x0002;
    /// Fault reset (rising edge of bit 7).
    pub const FAULT_RESET: u16 = 0x0080;
}

impl PowerState {
    /// The state a statusword reports (CiA 402 table 30).
    pub fn of(statusword: u16) -> Self {
        let s = statusword;
        match (s & 0x4F, s & 0x6F) {
            (0x00, _) => PowerState::NotReadyToSwitchOn,
            (0x40, _) => PowerState::SwitchOnDisabled,
            (_, 0x21) => PowerState::ReadyToSwitchOn,
            (_, 0x23) => PowerState::SwitchedOn,
            (_, 0x27) => PowerState::OperationEnabled,
            (_, 0x07) => PowerState::QuickStopActive,
            (0x0F, _) => PowerState::FaultReactionActive,
            (0x08, _) => PowerState::Fault,
            _ => PowerState::NotReadyToSwitchOn,
        }
    }

    /// A statusword in this state (the drive side; voltage enabled where on).
    pub fn statusword(self) -> u16 {
        use status::*;
        match self {
            PowerState::NotReadyToSwitchOn => 0,
            PowerState::SwitchOnDisabled => SWITCH_ON_DISABLED,
            PowerState::ReadyToSwitchOn => QUICK_STOP | READY,
            PowerState::SwitchedOn => QUICK_STOP | VOLTAGE | SWITCHED_ON | READY,
            PowerState::OperationEnabled => {
                QUICK_STOP | VOLTAGE | OPERATION_ENABLED | SWITCHED_ON | READY
            }
            PowerState::QuickStopActive => VOLTAGE | OPERATION_ENABLED | SWITCHED_ON | READY,
            PowerState::FaultReactionActive => FAULT | OPERATION_ENABLED | SWITCHED_ON | READY,
            PowerState::Fault => FAULT,
        }
    }

    /// The controlword the master sends from this state: towards
    /// *Operation enabled* when `enable`, towards *Switch on disabled*
    /// otherwise. In *Fault* it sends 0, or [`control::FAULT_RESET`] when
    /// `reset_phase`: the caller makes the rising edge of bit 7 (0, then
    /// the reset) only when an operator asked for a reset (CiA 402 §10.1:
    /// a fault reset is the application's decision, not the master's).
    pub fn next_controlword(self, enable: bool, reset_phase: bool) -> u16 {
        use control::*;
        match (self, enable) {
            (PowerState::Fault, _) => {
                if reset_phase {
                    FAULT_RESET
                } else {
                    DISABLE_VOLTAGE
                }
            }
            (PowerState::FaultReactionActive, _) => DISABLE_VOLTAGE,
            (_, false) => DISABLE_VOLTAGE,
            (PowerState::NotReadyToSwitchOn | PowerState::SwitchOnDisabled, true) => SHUTDOWN,
            (PowerState::ReadyToSwitchOn, true) => SWITCH_ON,
            (PowerState::SwitchedOn | PowerState::OperationEnabled, true) => ENABLE_OPERATION,
            (PowerState::QuickStopActive, true) => DISABLE_VOLTAGE,
        }
    }

    /// The drive side: the state after controlword `cw` (a fault stays until
    /// a reset edge, handled by the caller).
    pub fn after(self, cw: u16) -> Self {
        use PowerState::*;
        if matches!(self, Fault | FaultReactionActive) {
            return self;
        }
        // Bit patterns of CiA 402 table 29 (bits 0-3, 7).
        let enable_voltage = cw & 0x02 != 0;
        let quick_stop = cw & 0x04 != 0;
        let switch_on = cw & 0x01 != 0;
        let enable_op = cw & 0x08 != 0;
        if !enable_voltage {
            return SwitchOnDisabled;
        }
        if !quick_stop {
            return match self {
                OperationEnabled => QuickStopActive,
                QuickStopActive => QuickStopActive,
                _ => SwitchOnDisabled,
            };
        }
        match (self, switch_on, enable_op) {
            (SwitchOnDisabled | NotReadyToSwitchOn, false, _) => ReadyToSwitchOn,
            (SwitchOnDisabled | NotReadyToSwitchOn, true, _) => SwitchOnDisabled,
            (_, false, _) => ReadyToSwitchOn,
            (ReadyToSwitchOn, true, false) => SwitchedOn,
            (ReadyToSwitchOn, true, true) => SwitchedOn,
            (SwitchedOn | OperationEnabled, true, false) => SwitchedOn,
            (SwitchedOn | OperationEnabled, true, true) => OperationEnabled,
            (QuickStopActive, _, _) => QuickStopActive,
            (Fault | FaultReactionActive, _, _) => self,
        }
    }
}

/// What the drive follows (object 0x6060 and the RPDO's target object).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Cyclic synchronous position (8): target position 0x607A.
    Position,
    /// Cyclic synchronous velocity (9): target velocity 0x60FF.
    Velocity,
    /// Cyclic synchronous torque (10): target torque 0x6071.
    Torque,
}

impl Mode {
    /// The modes-of-operation code.
    pub fn code(self) -> i8 {
        match self {
            Mode::Position => 8,
            Mode::Velocity => 9,
            Mode::Torque => 10,
        }
    }

    /// `position`, `velocity`, `torque` (as configured).
    pub fn name(self) -> &'static str {
        match self {
            Mode::Position => "position",
            Mode::Velocity => "velocity",
            Mode::Torque => "torque",
        }
    }

    /// The actual value of the quantity the mode commands: the feedback
    /// when none is configured.
    pub fn own_feedback(self) -> Feedback {
        match self {
            Mode::Position => Feedback::Position,
            Mode::Velocity => Feedback::Velocity,
            Mode::Torque => Feedback::Torque,
        }
    }

    /// Whether a loop on `feedback` can be closed through this mode: the
    /// commanded quantity must act on the measured one through the drive's
    /// own loops (a torque moves the velocity and the position, a velocity
    /// the position), never the other way round (a position target cannot
    /// regulate a velocity or a torque).
    pub fn admits(self, feedback: Feedback) -> bool {
        match self {
            Mode::Position => feedback == Feedback::Position,
            Mode::Velocity => matches!(feedback, Feedback::Position | Feedback::Velocity),
            Mode::Torque => true,
        }
    }

    /// The control structure in words: `position loop over cyclic
    /// synchronous velocity` (the drive closes its own velocity loop,
    /// fractune the position loop around it).
    pub fn structure(self, feedback: Feedback) -> String {
        format!(
            "{} loop over cyclic synchronous {}",
            feedback.name(),
            self.name()
        )
    }
}

/// The actual value an axis closes its loop on: the object TPDO1 carries
/// after the statusword, independent of the mode the drive runs in (a
/// position loop over a drive in cyclic synchronous velocity is the usual
/// cascade: the drive closes its velocity loop, the master the position
/// loop on 0x6064).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Feedback {
    /// Position actual value 0x6064 (INTEGER32).
    Position,
    /// Velocity actual value 0x606C (INTEGER32).
    Velocity,
    /// Torque actual value 0x6077 (INTEGER16).
    Torque,
}

impl Feedback {
    /// `position`, `velocity`, `torque` (as configured).
    pub fn name(self) -> &'static str {
        match self {
            Feedback::Position => "position",
            Feedback::Velocity => "velocity",
            Feedback::Torque => "torque",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sdo_frames_match_cia_301_and_round_trip() {
        let o = objects::MODES_OF_OPERATION;
        // Write 8 (CSP) into 0x6060:00, one byte: 2F 60 60 00 08 00 00 00.
        let f = Sdo::Download {
            object: o,
            value: 8,
            len: 1,
        }
        .encode();
        assert_eq!(f, [0x2F, 0x60, 0x60, 0x00, 0x08, 0, 0, 0]);
        assert_eq!(
            Sdo::decode(&f, false).expect("decodes"),
            Sdo::Download {
                object: o,
                value: 8,
                len: 1
            }
        );
        // 0x1017 = 100 ms, two bytes: 2B 17 10 00 64 00 00 00.
        let f = Sdo::Download {
            object: objects::PRODUCER_HEARTBEAT,
            value: 100,
            len: 2,
        }
        .encode();
        assert_eq!(f, [0x2B, 0x17, 0x10, 0x00, 0x64, 0, 0, 0]);
        assert_eq!(
            Sdo::DownloadAck { object: o }.encode()[..4],
            [0x60, 0x60, 0x60, 0x00]
        );
        let up = Sdo::decode(&[0x4B, 0x61, 0x60, 0, 9, 0, 0xAA, 0xBB], true).expect("upload");
        // Two bytes indicated: the rest is masked off.
        assert_eq!(
            up,
            Sdo::UploadData {
                object: objects::MODES_DISPLAY,
                value: 9,
                len: 2
            }
        );
        let ab = Sdo::Abort {
            object: o,
            code: abort::NO_OBJECT,
        };
        assert_eq!(Sdo::decode(&ab.encode(), true).expect("abort"), ab);
        assert!(
            Sdo::decode(&[0x41, 0, 0, 0, 0, 0, 0, 0], true).is_err(),
            "segmented"
        );
        assert!(
            matches!(
                Sdo::decode(&[0x2F, 0x60], false),
                Err(DriverError::ReplyLength {
                    what: "SDO",
                    got: 2,
                    ..
                })
            ),
            "short"
        );
    }

    #[test]
    fn the_power_state_machine_reaches_operation_enabled_and_resets_faults() {
        // Master and drive sides together: from power-up to operation enabled.
        let mut state = PowerState::SwitchOnDisabled;
        let mut seen = vec![state];
        for _ in 0..5 {
            let cw = state.next_controlword(true, false);
            state = PowerState::of(state.after(cw).statusword());
            seen.push(state);
        }
        assert_eq!(
            &seen[..4],
            &[
                PowerState::SwitchOnDisabled,
                PowerState::ReadyToSwitchOn,
                PowerState::SwitchedOn,
                PowerState::OperationEnabled
            ]
        );
        assert_eq!(state, PowerState::OperationEnabled, "and stays there");
        // Disable: voltage off.
        assert_eq!(
            state.after(state.next_controlword(false, false)),
            PowerState::SwitchOnDisabled
        );
        // Every statusword decodes to its own state.
        for s in [
            PowerState::NotReadyToSwitchOn,
            PowerState::SwitchOnDisabled,
            PowerState::ReadyToSwitchOn,
            PowerState::SwitchedOn,
            PowerState::OperationEnabled,
            PowerState::QuickStopActive,
            PowerState::FaultReactionActive,
            PowerState::Fault,
        ] {
            assert_eq!(PowerState::of(s.statusword()), s, "{s:?}");
        }
        // A fault: the master alternates 0 and the reset bit (a rising edge).
        assert_eq!(PowerState::Fault.next_controlword(true, false), 0);
        assert_eq!(PowerState::Fault.next_controlword(true, true), 0x80);
        assert_eq!(PowerState::Fault.after(0x0F), PowerState::Fault, "sticky");
    }

    #[test]
    fn nmt_heartbeat_emcy_and_pdos() {
        assert_eq!(NmtCommand::Start.frame(5), [0x01, 5]);
        assert_eq!(
            NmtCommand::decode(0x82),
            Some(NmtCommand::ResetCommunication)
        );
        assert_eq!(
            NmtState::decode(&[0x05]).expect("op"),
            NmtState::Operational
        );
        assert_eq!(
            NmtState::decode(&[0x85]).expect("toggle"),
            NmtState::Operational
        );
        assert!(matches!(
            NmtState::decode(&[0x05, 0]),
            Err(DriverError::ReplyLength {
                expected: 1,
                got: 2,
                ..
            })
        ));
        assert!(matches!(
            NmtState::decode(&[0x33]),
            Err(DriverError::Protocol { ref reason, .. }) if reason.contains("0x33")
        ));
        let e = Emcy {
            code: 0x2310,
            register: 0x03,
            vendor: [1, 2, 3, 4, 5],
        };
        let f = e.encode();
        assert_eq!(f[..3], [0x10, 0x23, 0x03]);
        assert_eq!(Emcy::decode(&f).expect("emcy"), e);
        assert_eq!(e.class(), "current");
        assert!(matches!(
            Emcy::decode(&f[..7]),
            Err(DriverError::ReplyLength {
                expected: 8,
                got: 7,
                ..
            })
        ));
        let ids = CobIds::of(5).expect("ids");
        assert_eq!(
            (ids.tpdo1, ids.rpdo1, ids.sdo_rx, ids.heartbeat),
            (0x185, 0x205, 0x605, 0x705)
        );
        assert_eq!(CobIds::of(0), Err(DriverError::NodeId { node: 0 }));
        assert_eq!(CobIds::of(128), Err(DriverError::NodeId { node: 128 }));
    }

    #[test]
    fn a_mode_admits_the_loops_its_commanded_quantity_drives() {
        use Feedback as F;
        let admitted: Vec<(Mode, F)> = [Mode::Position, Mode::Velocity, Mode::Torque]
            .into_iter()
            .flat_map(|m| [F::Position, F::Velocity, F::Torque].map(|f| (m, f)))
            .filter(|&(m, f)| m.admits(f))
            .collect();
        assert_eq!(
            admitted,
            [
                (Mode::Position, F::Position),
                (Mode::Velocity, F::Position),
                (Mode::Velocity, F::Velocity),
                (Mode::Torque, F::Position),
                (Mode::Torque, F::Velocity),
                (Mode::Torque, F::Torque),
            ]
        );
        for m in [Mode::Position, Mode::Velocity, Mode::Torque] {
            assert!(m.admits(m.own_feedback()), "{m:?} closes its own loop");
        }
        assert_eq!(
            Mode::Velocity.structure(F::Position),
            "position loop over cyclic synchronous velocity"
        );
    }
}
