//! SocketCAN drives: CiA 402 over CANopen ([`master`], protocol pieces in
//! [`cia402`]) and raw frame maps for simple drives ([`raw`], [`raw_drive`]).
//! Both run their I/O on a tokio current-thread runtime on their own thread,
//! woken by each command the loop writes, and meet the loop in a
//! [`crate::ProcessImage`]. This module opens sockets with errors that say
//! what to do, and decodes bus error frames.

pub mod bus;
pub mod cia402;
pub mod eds;
pub mod master;
pub mod pdo;
pub mod raw;
pub mod raw_drive;
#[cfg(test)]
mod vcan_tests;

use crate::error::{DriverError, Result};
use socketcan::{CanFrame, EmbeddedFrame, ExtendedId, Id, SocketOptions, StandardId};

/// Opens a tokio CAN socket on `interface` that also receives error frames;
/// a missing interface or a kernel without CAN is a configuration error
/// naming the interface and the fix.
pub fn open(interface: &str) -> Result<socketcan::tokio::CanSocket> {
    let sock =
        socketcan::tokio::CanSocket::open(interface).map_err(|e| open_error(interface, &e))?;
    sock.set_error_filter_accept_all()
        .map_err(|e| open_error(interface, &e))?;
    Ok(sock)
}

/// The socket a backend's task awaits its wake-ups on (one datagram per
/// command the loop writes); `None` (logged) if it cannot be made.
pub(crate) fn wake_socket(
    image: &crate::ProcessImage,
    what: &str,
) -> Option<tokio::net::UnixDatagram> {
    match image
        .register_datagram_waker()
        .and_then(tokio::net::UnixDatagram::from_std)
    {
        Ok(w) => Some(w),
        Err(e) => {
            tracing::error!("{what}: no wake-up socket: {e}");
            None
        }
    }
}

/// Opens `interface`; on failure reports the link down, logs why and sleeps
/// `backoff`, doubling it (up to 1 s) for the next attempt.
pub(crate) async fn open_or_back_off(
    interface: &str,
    image: &crate::ProcessImage,
    backoff: &mut std::time::Duration,
) -> Option<socketcan::tokio::CanSocket> {
    match open(interface) {
        Ok(sock) => Some(sock),
        Err(e) => {
            image.set_connected(false);
            image.count_error(crate::LinkError::Disconnected);
            tracing::warn!("{e}");
            back_off(backoff).await;
            None
        }
    }
}

/// Sleeps `backoff`, then doubles it (up to 1 s).
pub(crate) async fn back_off(backoff: &mut std::time::Duration) {
    tokio::time::sleep(*backoff).await;
    *backoff = (*backoff * 2).min(std::time::Duration::from_secs(1));
}

/// What went wrong opening `interface`, and what to do about it.
pub fn open_error(interface: &str, e: &std::io::Error) -> DriverError {
    let reason = match e.raw_os_error() {
        Some(19) => format!(
            "no such interface (os error 19): create or bring it up, e.g. `ip link add dev \
             {interface} type vcan && ip link set up {interface}` for a virtual bus, or check \
             the adapter and `ip link set {interface} up type can bitrate 1000000`"
        ),
        Some(97) => "the kernel has no CAN support (os error 97, address family not \
                     supported): load the can and can_raw modules (and vcan for a virtual \
                     bus), or run the CAN tests in the qemu guest (tests/vcan/run-in-guest)"
            .to_string(),
        Some(100) => format!("interface down (os error 100): `ip link set up {interface}`"),
        _ => e.to_string(),
    };
    DriverError::Config {
        what: format!("CAN interface {interface}"),
        reason,
    }
}

/// A data frame with an 11-bit id.
pub fn frame(id: u16, data: &[u8]) -> Option<CanFrame> {
    CanFrame::new(StandardId::new(id)?, data)
}

/// A data frame with a 29-bit id.
pub fn extended_frame(id: u32, data: &[u8]) -> Option<CanFrame> {
    CanFrame::new(ExtendedId::new(id)?, data)
}

/// The raw id of a frame and whether it is extended.
pub fn id_of(f: &CanFrame) -> (u32, bool) {
    match f.id() {
        Id::Standard(s) => (u32::from(s.as_raw()), false),
        Id::Extended(e) => (e.as_raw(), true),
    }
}

/// The bus condition an error frame reports (`linux/can/error.h`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BusCondition {
    /// The controller went bus-off (it stops sending until restarted).
    pub bus_off: bool,
    /// Error-passive (a counter passed 127).
    pub error_passive: bool,
    /// Error warning (a counter passed 96).
    pub warning: bool,
    /// The controller was restarted after bus-off.
    pub restarted: bool,
    /// A protocol violation, transceiver fault, lost arbitration, missing
    /// ACK or TX timeout (an error, without a state change).
    pub other: bool,
}

/// Decodes an error frame's class bits and data.
pub fn bus_condition(error_bits: u32, data: &[u8]) -> BusCondition {
    const TX_TIMEOUT: u32 = 0x001;
    const LOST_ARBITRATION: u32 = 0x002;
    const CONTROLLER: u32 = 0x004;
    const PROTOCOL: u32 = 0x008;
    const TRANSCEIVER: u32 = 0x010;
    const NO_ACK: u32 = 0x020;
    const BUS_OFF: u32 = 0x040;
    const BUS_ERROR: u32 = 0x080;
    const RESTARTED: u32 = 0x100;
    let ctrl = data.get(1).copied().unwrap_or(0);
    BusCondition {
        bus_off: error_bits & BUS_OFF != 0,
        // data[1]: 0x04 RX warning, 0x08 TX warning, 0x10 RX passive, 0x20 TX passive.
        error_passive: error_bits & CONTROLLER != 0 && ctrl & 0x30 != 0,
        warning: error_bits & CONTROLLER != 0 && ctrl & 0x0C != 0,
        restarted: error_bits & RESTARTED != 0,
        other: error_bits
            & (TX_TIMEOUT | LOST_ARBITRATION | PROTOCOL | TRANSCEIVER | NO_ACK | BUS_ERROR)
            != 0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_frames_decode_to_bus_conditions() {
        assert!(bus_condition(0x040, &[0; 8]).bus_off);
        let passive = bus_condition(0x004, &[0, 0x20, 0, 0, 0, 0, 0, 0]);
        assert!(passive.error_passive && !passive.bus_off && !passive.warning);
        let warning = bus_condition(0x004, &[0, 0x04, 0, 0, 0, 0, 0, 0]);
        assert!(warning.warning && !warning.error_passive);
        assert!(bus_condition(0x100, &[]).restarted);
        assert!(bus_condition(0x020, &[]).other, "no ACK");
        assert_eq!(bus_condition(0, &[]), BusCondition::default());
    }

    #[test]
    fn opening_a_missing_interface_says_what_to_do() {
        let e = open_error("vcan9", &std::io::Error::from_raw_os_error(19)).to_string();
        assert!(
            e.contains("CAN interface vcan9") && e.contains("ip link add dev vcan9 type vcan"),
            "{e}"
        );
        let e = open_error("can0", &std::io::Error::from_raw_os_error(97)).to_string();
        assert!(e.contains("no CAN support") && e.contains("can_raw"), "{e}");
        // The real call, on whatever this kernel has: an error naming the
        // interface (no such interface here or, in the vcan guest, too).
        let rt = crate::runtime::current_thread().expect("runtime");
        let r = rt.block_on(async { open("fractune-none0").map(|_| ()) });
        let e = r.expect_err("no such interface").to_string();
        assert!(e.contains("CAN interface fractune-none0"), "{e}");
        assert!(
            e.contains("os error 19") || e.contains("os error 97"),
            "{e}"
        );
    }

    #[test]
    fn frames_carry_their_ids() {
        let f = frame(0x185, &[1, 2]).expect("frame");
        assert_eq!(id_of(&f), (0x185, false));
        assert_eq!(f.data(), &[1, 2]);
        let f = extended_frame(0x1234_5678, &[]).expect("frame");
        assert_eq!(id_of(&f), (0x1234_5678, true));
        assert!(frame(0x800, &[]).is_none());
    }
}
