//! # fractune-drivers
//!
//! The drive interface the daemon's loop talks to and its backends
//! (SocketCAN CiA 402 and raw frames, Modbus TCP/RTU, the simulated drive).
//! The loop sees every drive through [`drive::Drive`]: the simulator is
//! stepped in place; I/O backends meet the loop in a [`drive::ProcessImage`].
//! Backends: Modbus TCP and RTU ([`modbus`]), the simulated drive ([`sim`]),
//! in process or as a real peer ([`sim::peer`]). It holds no tuning logic (the plant integration it borrows
//! from `fractune-tuning` is the exact ZOH sampler).
#![forbid(unsafe_code)]

pub mod can;
#[cfg(test)]
mod cpu_time;
pub mod drive;
pub mod error;
pub mod modbus;
pub mod runtime;
pub mod sim;

pub use drive::{
    BackendDrive, Drive, Health, ImageDrive, LinkError, ProcessImage, Reading,
    on_backend_thread_start,
};
pub use error::{DriverError, Result};
