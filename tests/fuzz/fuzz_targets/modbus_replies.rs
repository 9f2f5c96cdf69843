//! Modbus register maps decoding replies of any length and content, with a
//! fuzzed map entry: refusals are errors, never panics or non-finite values.
#![no_main]

use arbitrary::Arbitrary;
use fractune_drivers::modbus::{Register, Table, ValueType, WordOrder};
use libfuzzer_sys::fuzz_target;

#[derive(Debug, Arbitrary)]
struct Input {
    holding: bool,
    address: u16,
    kind: u8,
    low_first: bool,
    scale: f64,
    offset: f64,
    regs: Vec<u16>,
    command: f64,
}

fuzz_target!(|input: Input| {
    let kind = match input.kind % 5 {
        0 => ValueType::U16,
        1 => ValueType::I16,
        2 => ValueType::U32,
        3 => ValueType::I32,
        _ => ValueType::F32,
    };
    let reg = Register {
        table: if input.holding {
            Table::Holding
        } else {
            Table::Input
        },
        address: input.address,
        kind,
        word_order: if input.low_first {
            WordOrder::LowFirst
        } else {
            WordOrder::HighFirst
        },
        scale: input.scale,
        offset: input.offset,
    };
    if reg.validate("fuzz", true).is_err() {
        return;
    }
    let regs = &input.regs[..input.regs.len().min(16)];
    if let Ok(v) = reg.decode(regs) {
        assert!(v.is_finite(), "decoded {v} from {regs:?}");
    }
    if let Ok(words) = reg.encode(input.command) {
        assert_eq!(words.len(), usize::from(reg.words()));
    }
});
