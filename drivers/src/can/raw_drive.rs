//! A drive spoken to in raw CAN frames: each command the loop writes goes
//! out as the command frame; every frame with the feedback id is decoded
//! and published. No enable, no state machine: a disabled drive is sent
//! `disabled_command` (the safe value) instead. A frame that does not
//! decode is counted as malformed; error frames as bus errors.

use super::raw::Field;
use super::{bus_condition, extended_frame, frame, id_of};
use crate::drive::{BackendDrive, LinkError, ProcessImage};
use crate::error::{DriverError, Result};
use socketcan::{CanFrame, EmbeddedFrame};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Settings of one raw-frame drive.
#[derive(Debug, Clone, PartialEq)]
pub struct RawSettings {
    /// CAN interface.
    pub interface: String,
    /// Where the command goes.
    pub command: Field,
    /// Where the feedback comes from.
    pub feedback: Field,
    /// Value sent while the loop has the drive disabled.
    pub disabled_command: f64,
    /// Resend the command at least this often without a new one.
    pub period: Duration,
}

impl RawSettings {
    /// Checks both fields.
    pub fn validate(&self) -> Result<()> {
        self.command.validate("command")?;
        self.feedback.validate("feedback")?;
        if self.command.id == self.feedback.id && self.command.extended == self.feedback.extended {
            return Err(DriverError::Config {
                what: format!("raw CAN drive {}", self.interface),
                reason: format!("command and feedback share id {:#x}", self.command.id),
            });
        }
        Ok(())
    }
}

/// Starts the backend for `settings` (checked first).
pub fn start(settings: RawSettings) -> Result<BackendDrive> {
    settings.validate()?;
    let name = format!("can-raw-{}", settings.interface);
    let what = format!("raw CAN drive {}", settings.interface);
    BackendDrive::spawn(&name, &what, move |image, stop| async move {
        run(settings, &image, &stop).await;
    })
}

/// The command frame for `value`.
pub fn command_frame(f: &Field, value: f64) -> Result<CanFrame> {
    let mut data = [0u8; 8];
    let n = f.encode(value, &mut data)?;
    let built = if f.extended {
        extended_frame(f.id, &data[..n])
    } else {
        frame(f.id as u16, &data[..n])
    };
    built.ok_or_else(|| DriverError::Config {
        what: "raw CAN command".into(),
        reason: format!("cannot build a frame with id {:#x}", f.id),
    })
}

async fn run(s: RawSettings, image: &ProcessImage, stop: &AtomicBool) {
    let Some(wake) = super::wake_socket(image, &format!("raw CAN drive {}", s.interface)) else {
        return;
    };
    let mut backoff = Duration::from_millis(10);
    let mut buf = [0u8; 16];
    while !stop.load(Ordering::Relaxed) {
        let Some(sock) = super::open_or_back_off(&s.interface, image, &mut backoff).await else {
            continue;
        };
        backoff = Duration::from_millis(10);
        image.set_connected(true);
        loop {
            let stopping = stop.load(Ordering::Relaxed);
            let mut send_now = stopping;
            tokio::select! {
                r = sock.read_frame() => match r {
                    Ok(f) => on_frame(&s, &f, image),
                    Err(_) => {
                        image.count_error(LinkError::Disconnected);
                        break;
                    }
                },
                r = wake.recv(&mut buf) => send_now = r.is_ok(),
                // A keep-alive when the loop stops writing (never between ticks).
                () = tokio::time::sleep(2 * s.period) => send_now = true,
            }
            if send_now {
                let (u, _) = image.take_command();
                let value = if image.enabled() && !stopping {
                    u
                } else {
                    s.disabled_command
                };
                match command_frame(&s.command, value) {
                    Ok(f) => {
                        if sock.write_frame(f).await.is_err() {
                            image.count_error(LinkError::Bus);
                        }
                    }
                    Err(_) => image.count_error(LinkError::Unencodable),
                }
            }
            if stopping {
                return;
            }
        }
        image.set_connected(false);
        tokio::time::sleep(backoff).await;
    }
}

fn on_frame(s: &RawSettings, f: &CanFrame, image: &ProcessImage) {
    if let CanFrame::Error(e) = f {
        image.count_error(LinkError::Bus);
        if bus_condition(e.error_bits(), e.data()).bus_off {
            image.set_connected(false);
        }
        return;
    }
    if id_of(f) != (s.feedback.id, s.feedback.extended) {
        return;
    }
    match s.feedback.decode(f.data()) {
        Ok(v) => image.publish_feedback(v, false),
        Err(_) => image.count_error(LinkError::Malformed),
    }
}
