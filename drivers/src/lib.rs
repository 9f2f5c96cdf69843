//! # fractune-drivers
//!
//! The drive interface the daemon's loop talks to and its backends
//! (SocketCAN CiA 402 and raw frames, Modbus TCP/RTU, the simulated drive).
//! The loop sees every drive through [`drive::Drive`]: the simulator is
//! stepped in place; I/O backends meet the loop in a [`drive::ProcessImage`].
//! Today: the simulated drive ([`sim`]); the Modbus and CAN backends arrive
//! with the drivers issue. It holds no tuning logic (the plant integration it borrows
//! from `fractune-tuning` is the exact ZOH sampler).
#![forbid(unsafe_code)]

pub mod drive;
pub mod error;
pub mod modbus;
pub mod sim;

pub use drive::{Drive, Health, ImageDrive, ProcessImage};
pub use error::{DriverError, Result};
