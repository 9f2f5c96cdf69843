//! The one error type of `fractune-drivers`.

use thiserror::Error;

/// Everything that can go wrong talking to (or simulating) a drive.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum DriverError {
    /// A backend was configured with impossible settings.
    #[error("invalid {what}: {reason}")]
    Config {
        /// What was being configured.
        what: String,
        /// Why it is rejected.
        reason: String,
    },
    /// A numeric setting outside what the backend accepts.
    #[error("invalid {what}: {setting} {value} must be {rule}")]
    Setting {
        /// The backend or map entry (`Modbus drive 127.0.0.1:5020`).
        what: String,
        /// The setting (`unit id`, `heartbeat_ms`, `length`).
        setting: &'static str,
        /// The value given.
        value: f64,
        /// What it must be (`in 1..=247 (0 is broadcast: no replies)`).
        rule: &'static str,
    },
    /// A scale and offset pair the codec cannot use.
    #[error(
        "invalid {what}: scale {scale} must be non-zero and {offset_name} {offset} finite, both within ±1e30"
    )]
    Scale {
        /// The map entry.
        what: String,
        /// The scale given.
        scale: f64,
        /// The offset given.
        offset: f64,
        /// What the offset is called there (`offset`, `value_offset`).
        offset_name: &'static str,
    },
    /// A CAN id beyond its format.
    #[error("invalid {what}: id {id:#x} exceeds {max:#x} ({bits}-bit ids)")]
    CanId {
        /// The frame map entry.
        what: String,
        /// The id given.
        id: u32,
        /// The largest id of its format.
        max: u32,
        /// 11 or 29.
        bits: u8,
    },
    /// A field that passes the end of its 8-byte frame.
    #[error("invalid {what}: bytes {start}..{end} pass the end of an 8-byte frame")]
    FrameOverflow {
        /// The frame map entry.
        what: String,
        /// Its first byte.
        start: usize,
        /// One past its last byte.
        end: usize,
    },
    /// A register range that passes the end of the table.
    #[error("invalid {what}: {words} register(s) from address {address} pass the end of the table")]
    RegisterRange {
        /// The map entry.
        what: String,
        /// Its first register.
        address: u16,
        /// How many registers it spans.
        words: u16,
    },
    /// A peer sent something the protocol does not allow (a reply of the
    /// wrong length, a non-finite value).
    #[error("bad {what}: {reason}")]
    Protocol {
        /// What was received.
        what: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A frame or reply of the wrong length (in bytes, or registers for
    /// Modbus).
    #[error("bad {what}: {got} {unit}, expected {expected}")]
    ReplyLength {
        /// What was received (`EMCY`, `SDO`, `heartbeat`, `PDO`, `Modbus reply`).
        what: &'static str,
        /// The length the protocol or the mapping requires.
        expected: usize,
        /// The length received.
        got: usize,
        /// `bytes` or `registers`.
        unit: &'static str,
    },
    /// A CANopen node id outside 1..=127.
    #[error("invalid CANopen node id: {node} must be in 1..=127")]
    NodeId {
        /// The id given.
        node: u8,
    },
    /// An EDS / DCF (CiA 306) that cannot be read as one.
    #[error("{path}:{line}: {reason}")]
    Eds {
        /// The file.
        path: String,
        /// The line (1-based).
        line: usize,
        /// What is wrong there.
        reason: String,
    },
    /// A value cannot be represented on the wire.
    #[error("{what}: {value} cannot be sent ({reason})")]
    Range {
        /// Where it was going.
        what: String,
        /// The value.
        value: f64,
        /// Why.
        reason: String,
    },
}

/// Result alias for this crate.
pub type Result<T> = core::result::Result<T, DriverError>;
