//! The RTU line budget of one loop period: what `check-config` holds a loop
//! rate against (each frame ends with 3.5 characters of silence).

use super::link::LinkSettings;
use super::rtu::frame_time;
use std::time::Duration;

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
