//! Persisted `applied.json` / history entries: decoded and shape-checked as a
//! restart does; an entry that passes has its stored sections' in-band
//! response evaluated (the comparison a restart makes).
#![no_main]

use fractune_daemon::supervisor::check_stored_shape;
use fractune_daemon::supervisor::store::AppliedController;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(a) = serde_json::from_slice::<AppliedController>(data) else {
        return;
    };
    if check_stored_shape(&a).is_ok() {
        let e = fractune_tuning::discrete::band_error(
            &a.controller,
            &a.sections,
            &a.fir,
            a.ts,
            a.wc_rad_s,
        );
        let _ = (e.max_rel_mag, e.max_phase_deg);
    }
});
