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
