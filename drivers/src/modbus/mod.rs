//! Modbus drives: the register map ([`map`]) and the TCP client backend
//! ([`tcp`]) on its own tokio runtime thread, feeding a [`crate::ProcessImage`].
//! The RTU client and the daemon's configuration of Modbus axes come next.

pub mod map;
pub mod tcp;

pub use map::{Register, Table, ValueType, WordOrder};
