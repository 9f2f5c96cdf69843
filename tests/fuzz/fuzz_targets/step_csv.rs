//! Step-test CSV files (`t,u,y`, the toolbox's `v,u`, with or without a
//! BOM), with and without `--ts`: parsed or refused with a line number.
#![no_main]

use fractune_daemon::cli::csv::parse_step_csv;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&first, rest)) = data.split_first() else {
        return;
    };
    let Ok(text) = std::str::from_utf8(rest) else {
        return;
    };
    let ts = match first % 3 {
        0 => None,
        1 => Some(0.005),
        _ => Some(f64::from(first) * 1e-3),
    };
    if let Ok(csv) = parse_step_csv(text, "fuzz.csv", ts) {
        assert_eq!(csv.t.len(), csv.u.len());
        assert_eq!(csv.t.len(), csv.y.len());
        assert!(
            csv.t
                .iter()
                .chain(&csv.u)
                .chain(&csv.y)
                .all(|v| v.is_finite())
        );
    }
});
