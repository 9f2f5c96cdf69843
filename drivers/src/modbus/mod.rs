//! Modbus drives. Today: the register map ([`map`]) every Modbus backend and
//! the simulator's Modbus server share; the TCP/RTU clients on tokio tasks
//! feeding a [`crate::ProcessImage`] arrive next.

pub mod map;

pub use map::{Register, Table, ValueType, WordOrder};
