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

/// What went wrong opening the serial port `path`, and what to do about it.
pub fn open_error(path: &Path, e: &std::io::Error) -> crate::DriverError {
    let reason = match e.raw_os_error() {
        Some(libc::ENOENT) => format!(
            "it does not exist ({e}): plug the adapter in, or give its device in [axis.drive] port              (ls /dev/serial/by-id/)"
        ),
        Some(libc::EACCES) => format!(
            "permission denied ({e}): add the daemon's user to the port's group (ls -l {};              usually `usermod -aG dialout USER`)",
            path.display()
        ),
        Some(libc::EBUSY) => format!("it is in use by another program ({e})"),
        _ => e.to_string(),
    };
    crate::DriverError::Config {
        what: format!("Modbus RTU port {}", path.display()),
        reason,
    }
}

/// Opens and closes `path` once, so that a port that cannot be opened stops
/// the start with [`open_error`] instead of a silent retry loop.
pub fn probe(path: &Path) -> Result<(), crate::DriverError> {
    use std::os::unix::fs::OpenOptionsExt as _;
    std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .custom_flags(libc::O_NOCTTY | libc::O_NONBLOCK)
        .open(path)
        .map(drop)
        .map_err(|e| open_error(path, &e))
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
