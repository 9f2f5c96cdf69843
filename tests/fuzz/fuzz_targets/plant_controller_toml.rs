//! Plant and controller files (`--plant`, `--controller`): parsed and
//! validated, or refused naming the key; an accepted pair's loop response is
//! evaluated without a panic.
#![no_main]

use fractune_daemon::files::parse_toml;
use fractune_tuning::{Controller, Plant};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let plant = parse_toml::<Plant>(text, "p.toml");
    let controller = parse_toml::<Controller>(text, "c.toml");
    if let Ok(c) = &controller {
        let _ = c.validate();
    }
    if let (Ok(p), Ok(c)) = (plant, controller)
        && c.validate().is_ok()
    {
        use fractune_tuning::frequency::FrequencyResponse as _;
        for w in [1e-3, 1.0, 1e3] {
            let _ = p.response(w) * c.response(w);
        }
    }
});
