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
}

/// Result alias for this crate.
pub type Result<T> = core::result::Result<T, DriverError>;
