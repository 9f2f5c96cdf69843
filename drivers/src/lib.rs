//! # fractune-drivers
//!
//! The drive interface the daemon's loop talks to and its backends
//! (SocketCAN CiA 402 and raw frames, Modbus TCP/RTU, the simulated drive).
//! Today: the simulated drive ([`sim`]); the real backends arrive with the
//! drivers issue. It holds no tuning logic (the plant integration it borrows
//! from `fractune-tuning` is the exact ZOH sampler).
#![forbid(unsafe_code)]

pub mod error;
pub mod sim;

pub use error::{DriverError, Result};
