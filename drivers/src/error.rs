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
