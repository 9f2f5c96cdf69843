//! Every CAN frame decoder: CiA 402 PDOs of every mode and mapping, SDO (both directions), EMCY,
//! heartbeat / NMT, and raw frame maps with a fuzzed layout. A decoder may
//! refuse a frame; it may not panic, and what it accepts must re-encode.
#![no_main]

use arbitrary::Arbitrary;
use fractune_drivers::can::cia402::{Emcy, Mode, NmtState, Sdo};
use fractune_drivers::can::pdo;
use fractune_drivers::can::raw::{Endian, Field};
use libfuzzer_sys::fuzz_target;

#[derive(Debug, Arbitrary)]
struct Input {
    data: Vec<u8>,
    id: u32,
    extended: bool,
    offset: u8,
    length: u8,
    big_endian: bool,
    signed: bool,
    scale: f64,
    value_offset: f64,
    dlc: Option<u8>,
    command: f64,
}

fuzz_target!(|input: Input| {
    let data = &input.data[..input.data.len().min(64)];
    // The PDOs of every mode, and of the predefined and any fuzzed mapping.
    for mode in [Mode::Position, Mode::Velocity, Mode::Torque] {
        for entries in [
            [pdo::CONTROLWORD, pdo::target_of(mode)],
            [pdo::STATUSWORD, pdo::actual_of(mode)],
        ] {
            if let Ok(values) = pdo::decode(&entries, data) {
                let (frame, n) = pdo::encode(&entries, &values[..2]).expect("what decodes encodes");
                assert_eq!(&frame[..n], data);
            }
        }
    }
    let fuzzed: Vec<pdo::Entry> = data
        .chunks_exact(4)
        .take(8)
        .map(|c| pdo::Entry::decode(u32::from_le_bytes([c[0], c[1], c[2], c[3]])))
        .filter(|e| pdo::MAPPABLE.contains(e))
        .collect();
    let _ = pdo::decode(&fuzzed, data);
    for from_server in [false, true] {
        if let Ok(sdo) = Sdo::decode(data, from_server) {
            assert_eq!(Sdo::decode(&sdo.encode(), from_server).ok(), Some(sdo));
        }
    }
    if let Ok(e) = Emcy::decode(data) {
        assert_eq!(e.encode().as_slice(), data);
        let _ = (e.class(), e.is_reset());
    }
    if let Ok(state) = NmtState::decode(data) {
        assert_eq!(NmtState::decode(&[state.byte()]).ok(), Some(state));
    }
    let field = Field {
        id: input.id,
        extended: input.extended,
        offset: input.offset,
        length: input.length,
        endian: if input.big_endian {
            Endian::Big
        } else {
            Endian::Little
        },
        signed: input.signed,
        scale: input.scale,
        value_offset: input.value_offset,
        dlc: input.dlc,
    };
    if field.validate("fuzz").is_ok() {
        if let Ok(v) = field.decode(data) {
            assert!(v.is_finite(), "a validated field decoded {v}");
        }
        let mut frame = [0u8; 8];
        if let Ok(n) = field.encode(input.command, &mut frame) {
            assert!(n <= 8);
        }
    }
});
