//! The daemon's configuration: any text is loaded (parse, check, build) or
//! refused with every error named; nothing panics or hangs.
#![no_main]

use fractune_daemon::config::load;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = load(text, "fuzz.toml");
    }
});
