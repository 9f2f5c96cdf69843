//! Every CAN frame decoder: CiA 402 PDOs, SDO (both directions), EMCY,
//! heartbeat / NMT, and raw frame maps with a fuzzed layout. A decoder may
//! refuse a frame; it may not panic, and what it accepts must re-encode.
#![no_main]

use arbitrary::Arbitrary;
use fractune_drivers::can::cia402::{self, Emcy, NmtState, Sdo};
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
    if let Ok((sw, actual)) = cia402::decode_tpdo(data) {
        assert_eq!(
            cia402::decode_tpdo(&cia402::tpdo(sw, actual)).ok(),
            Some((sw, actual))
        );
    }
    if let Ok((cw, target)) = cia402::decode_rpdo(data) {
        assert_eq!(
            cia402::decode_rpdo(&cia402::rpdo(cw, target)).ok(),
            Some((cw, target))
        );
    }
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
