//! Modbus drives: the register map ([`map`]), the exchange loop shared by
//! both transports ([`link`]), the TCP and RTU transports ([`tcp`], [`rtu`],
//! with the RTU line-time budget the configuration checks), and the servers
//! that put a simulated drive on a real socket or serial line ([`server`]).

pub mod line_budget;
pub mod link;
pub mod map;
pub mod rtu;
pub mod server;
pub mod tcp;

pub use link::{LinkSettings, ModbusDrive, StatusWord, Transport, start};
pub use map::{Register, Table, ValueType, WordOrder};
