//! Modbus RTU transport: a serial port (8N1) with a client context, and the
//! line-time budget of one loop period at a given baud rate, so that a
//! configuration asking for more than the line can carry is refused with
//! the figure rather than discovered as timeouts.

use super::link::LinkSettings;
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

/// Mean line time the exchanges of one period take at `baud`: the status
/// read each period, the feedback read every `feedback_every`-th, the
/// command write each period (requests and replies, drive turnaround not
/// included).
pub fn period_line_time(s: &LinkSettings, baud: u32) -> Duration {
    // Read: request addr+fn+start(2)+count(2)+crc(2) = 8; reply addr+fn+n+2w+crc = 5 + 2w.
    let read = |words: u16| frame_time(8, baud) + frame_time(5 + 2 * usize::from(words), baud);
    // Write multiple: request 9 + 2w; reply 8.
    let w = usize::from(s.command.words());
    let mut t = frame_time(9 + 2 * w, baud) + frame_time(8, baud);
    t += read(s.feedback.words()) / s.feedback_every.max(1);
    if let Some(st) = &s.status {
        t += read(st.register.words());
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::modbus::link::{StatusWord, Transport};
    use crate::modbus::map::{Register, Table, ValueType};

    fn f32_reg(table: Table, address: u16) -> Register {
        Register::f32(table, address)
    }

    #[test]
    fn line_time_matches_the_hand_count() {
        let mut s = LinkSettings {
            transport: Transport::Rtu {
                path: "/dev/null".into(),
                baud: 9600,
            },
            unit_id: 1,
            period: Duration::from_millis(10),
            timeout: Duration::from_millis(50),
            feedback_every: 1,
            feedback: f32_reg(Table::Input, 0),
            command: f32_reg(Table::Holding, 0),
            status: None,
            enable_coil: None,
        };
        // 9600 baud: 1.1458 ms a character. Read 8 + 9 chars, write 13 + 8,
        // four silences of 3.5 chars: 52 characters = 59.58 ms.
        let t = period_line_time(&s, 9600).as_secs_f64();
        assert!((t - 52.0 * 11.0 / 9600.0).abs() < 1e-9, "{t}");
        // At 115 200 baud the silences are 1.75 ms each: 38 × 95.5 µs + 7 ms.
        let t = period_line_time(&s, 115_200).as_secs_f64();
        assert!((t - (38.0 * 11.0 / 115_200.0 + 7e-3)).abs() < 1e-9, "{t}");
        // A status word read adds 8 + 7 characters and two silences.
        s.status = Some(StatusWord {
            register: Register {
                kind: ValueType::U16,
                ..f32_reg(Table::Input, 2)
            },
            fault_mask: 8,
        });
        let with = period_line_time(&s, 9600).as_secs_f64();
        assert!((with - t_of(52.0 + 15.0 + 7.0, 9600)).abs() < 1e-9);
    }

    fn t_of(chars: f64, baud: u32) -> f64 {
        chars * 11.0 / f64::from(baud)
    }
}
