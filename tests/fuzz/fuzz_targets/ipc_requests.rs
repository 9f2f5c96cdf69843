//! The control service's requests, every byte of the fixed-size wire struct
//! fuzzed, decoded as the supervisor decodes them (once, into an enum).
#![no_main]

use arbitrary::Arbitrary;
use fractune_daemon::ipc::control::{ControlRequest, NAME_LEN, Request};
use libfuzzer_sys::fuzz_target;

#[derive(Debug, Arbitrary)]
struct Input {
    kind: u32,
    method: u32,
    axis: [u8; NAME_LEN],
    value: f64,
    wc_rad_s: f64,
    pm_deg: f64,
    amplitude: f64,
}

fuzz_target!(|i: Input| {
    let r = Request {
        kind: i.kind,
        method: i.method,
        axis: i.axis,
        value: i.value,
        wc_rad_s: i.wc_rad_s,
        pm_deg: i.pm_deg,
        amplitude: i.amplitude,
    };
    if let Ok(req) = ControlRequest::try_from(&r)
        && let Some(axis) = req.axis()
    {
        assert!(!axis.is_empty() && axis.len() <= NAME_LEN && !axis.contains('\0'));
    }
});
