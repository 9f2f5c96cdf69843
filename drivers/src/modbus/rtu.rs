//! Modbus RTU transport: a serial port (8N1) with a client context, and the
//! time a frame takes on the line (the budget of a whole period is in
//! [`super::line_budget`]).

use std::path::Path;
use std::time::Duration;
use tokio_modbus::client::Context;
use tokio_modbus::prelude::Slave;
use tokio_serial::SerialPortBuilderExt;

/// A client context for unit `unit_id` on the serial port `path`.
pub(super) fn connect(path: &Path, baud: u32, unit_id: u8) -> std::io::Result<Context> {
    let port = tokio_serial::new(path.to_string_lossy(), baud)
        .data_bits(tokio_serial::DataBits::Eight)
        .parity(tokio_serial::Parity::None)
        .stop_bits(tokio_serial::StopBits::One)
        .open_native_async()?;
    Ok(tokio_modbus::client::rtu::attach_slave(
        port,
        Slave(unit_id),
    ))
}

/// Bits on the line per character: start, 8 data, parity or a second stop
/// bit, stop (the Modbus serial line specification counts 11 either way).
const BITS_PER_CHAR: f64 = 11.0;

/// Line time of one RTU frame of `bytes` bytes, with the 3.5-character
/// silence that ends it (fixed at 1.75 ms above 19 200 baud, as the Modbus
/// serial line specification sets).
pub fn frame_time(bytes: usize, baud: u32) -> Duration {
    let char_s = BITS_PER_CHAR / f64::from(baud.max(1));
    let silence = if baud > 19_200 { 1.75e-3 } else { 3.5 * char_s };
    Duration::from_secs_f64(bytes as f64 * char_s + silence)
}
