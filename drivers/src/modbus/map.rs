//! The register map of a Modbus drive: where a value lives (table, address),
//! how it is encoded (u16, i16, u32, i32, f32; word order for 32-bit values)
//! and its engineering scale (`value = raw · scale + offset`).

use crate::error::{DriverError, Result};
use serde::Deserialize;

/// The Modbus table a value lives in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Table {
    /// Holding registers (read/write, function 3 / 16).
    Holding,
    /// Input registers (read-only, function 4).
    Input,
}

/// How the raw value is encoded in 16-bit registers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ValueType {
    /// One register, unsigned.
    U16,
    /// One register, two's complement.
    I16,
    /// Two registers, unsigned.
    U32,
    /// Two registers, two's complement.
    I32,
    /// Two registers, IEEE 754 single precision.
    F32,
}

/// Order of the two registers of a 32-bit value.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WordOrder {
    /// The register at `address` holds the high word (Modbus convention).
    #[default]
    HighFirst,
    /// The register at `address` holds the low word.
    LowFirst,
}

/// One value in the map.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Register {
    /// Table.
    pub table: Table,
    /// Address of the first register (0-based, as on the wire).
    pub address: u16,
    /// Encoding.
    #[serde(rename = "type")]
    pub kind: ValueType,
    /// Word order of 32-bit values.
    #[serde(default)]
    pub word_order: WordOrder,
    /// `value = raw · scale + offset`.
    #[serde(default = "default_scale")]
    pub scale: f64,
    /// `value = raw · scale + offset`.
    #[serde(default)]
    pub offset: f64,
}

fn default_scale() -> f64 {
    1.0
}

impl Register {
    /// An unscaled f32 at `address` of `table`, high word first.
    pub fn f32(table: Table, address: u16) -> Self {
        Register {
            table,
            address,
            kind: ValueType::F32,
            word_order: WordOrder::HighFirst,
            scale: 1.0,
            offset: 0.0,
        }
    }

    /// Registers the value occupies.
    pub fn words(&self) -> u16 {
        match self.kind {
            ValueType::U16 | ValueType::I16 => 1,
            ValueType::U32 | ValueType::I32 | ValueType::F32 => 2,
        }
    }

    /// Checks the map entry: a usable scale, an address range that fits, and
    /// a writable table when `writable`.
    pub fn validate(&self, what: &str, writable: bool) -> Result<()> {
        let bad = |reason: String| DriverError::Config {
            what: format!("register map {what}"),
            reason,
        };
        if !(self.scale.is_finite()
            && self.scale != 0.0
            && self.scale.abs() <= crate::drive::MAX_SCALE
            && self.offset.is_finite()
            && self.offset.abs() <= crate::drive::MAX_SCALE)
        {
            return Err(DriverError::Scale {
                what: format!("register map {what}"),
                scale: self.scale,
                offset: self.offset,
                offset_name: "offset",
            });
        }
        if u32::from(self.address) + u32::from(self.words()) > 0x1_0000 {
            return Err(DriverError::RegisterRange {
                what: format!("register map {what}"),
                address: self.address,
                words: self.words(),
            });
        }
        if writable && self.table != Table::Holding {
            return Err(bad("a command must be in the holding registers".into()));
        }
        Ok(())
    }

    /// The engineering value of `regs` (exactly [`words`](Self::words) registers).
    pub fn decode(&self, regs: &[u16]) -> Result<f64> {
        if regs.len() != usize::from(self.words()) {
            return Err(DriverError::ReplyLength {
                what: "Modbus reply",
                expected: usize::from(self.words()),
                got: regs.len(),
                unit: "registers",
            });
        }
        let pair = || -> u32 {
            let (hi, lo) = match self.word_order {
                WordOrder::HighFirst => (regs[0], regs[1]),
                WordOrder::LowFirst => (regs[1], regs[0]),
            };
            (u32::from(hi) << 16) | u32::from(lo)
        };
        let raw = match self.kind {
            ValueType::U16 => f64::from(regs[0]),
            ValueType::I16 => f64::from(regs[0] as i16),
            ValueType::U32 => f64::from(pair()),
            ValueType::I32 => f64::from(pair() as i32),
            ValueType::F32 => f64::from(f32::from_bits(pair())),
        };
        let value = raw * self.scale + self.offset;
        if !value.is_finite() {
            return Err(DriverError::Protocol {
                what: "Modbus reply".into(),
                reason: format!("register {} holds a non-finite value", self.address),
            });
        }
        Ok(value)
    }

    /// The registers that encode `value` (rounded to the nearest integer for
    /// integer types); a value outside the type's range is an error, never a
    /// silent wrap.
    pub fn encode(&self, value: f64) -> Result<Vec<u16>> {
        let raw = (value - self.offset) / self.scale;
        let out_of_range = |lo: f64, hi: f64| DriverError::Range {
            what: format!("command for register {}", self.address),
            value,
            reason: format!("raw {raw} is outside [{lo}, {hi}] of {:?}", self.kind),
        };
        let split = |bits: u32| -> Vec<u16> {
            let (hi, lo) = ((bits >> 16) as u16, bits as u16);
            match self.word_order {
                WordOrder::HighFirst => vec![hi, lo],
                WordOrder::LowFirst => vec![lo, hi],
            }
        };
        let int = |lo: f64, hi: f64| -> Result<f64> {
            let r = raw.round();
            if r.is_finite() && r >= lo && r <= hi {
                Ok(r)
            } else {
                Err(out_of_range(lo, hi))
            }
        };
        Ok(match self.kind {
            ValueType::U16 => vec![int(0.0, 65_535.0)? as u16],
            ValueType::I16 => vec![int(-32_768.0, 32_767.0)? as i16 as u16],
            ValueType::U32 => split(int(0.0, 4_294_967_295.0)? as u32),
            ValueType::I32 => split(int(-2_147_483_648.0, 2_147_483_647.0)? as i32 as u32),
            ValueType::F32 => {
                let f = raw as f32;
                if !f.is_finite() {
                    return Err(out_of_range(f64::from(f32::MIN), f64::from(f32::MAX)));
                }
                split(f.to_bits())
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reg(kind: ValueType, word_order: WordOrder, scale: f64, offset: f64) -> Register {
        Register {
            table: Table::Holding,
            address: 10,
            kind,
            word_order,
            scale,
            offset,
        }
    }

    #[test]
    fn every_type_round_trips_with_scale_and_word_order() {
        for (kind, value) in [
            (ValueType::U16, 123.4),
            (ValueType::I16, -321.5),
            (ValueType::U32, 70_000.2),
            (ValueType::I32, -70_000.7),
            (ValueType::F32, -1.234_567),
        ] {
            for order in [WordOrder::HighFirst, WordOrder::LowFirst] {
                let r = reg(kind, order, 0.1, 2.0);
                let words = r.encode(value).expect("in range");
                assert_eq!(words.len(), usize::from(r.words()));
                let back = r.decode(&words).expect("decodes");
                // Integers quantise to the scale; f32 to its precision.
                let tol = if kind == ValueType::F32 {
                    1e-5
                } else {
                    0.05 + 1e-9
                };
                assert!(
                    (back - value).abs() <= tol,
                    "{kind:?} {order:?}: {value} → {back}"
                );
            }
        }
    }

    #[test]
    fn wire_layouts_are_the_documented_ones() {
        let r = reg(ValueType::I32, WordOrder::HighFirst, 1.0, 0.0);
        assert_eq!(r.encode(-2.0).expect("ok"), vec![0xFFFF, 0xFFFE]);
        let r = reg(ValueType::I32, WordOrder::LowFirst, 1.0, 0.0);
        assert_eq!(r.encode(65_536.0).expect("ok"), vec![0x0000, 0x0001]);
        let r = reg(ValueType::F32, WordOrder::HighFirst, 1.0, 0.0);
        assert_eq!(r.encode(1.0).expect("ok"), vec![0x3F80, 0x0000]);
        assert_eq!(r.decode(&[0x3F80, 0x0000]).expect("ok"), 1.0);
        let r = reg(ValueType::I16, WordOrder::HighFirst, 1.0, 0.0);
        assert_eq!(r.decode(&[0x8000]).expect("ok"), -32_768.0);
    }

    #[test]
    fn bad_values_and_replies_are_errors_not_wraps() {
        let r = reg(ValueType::U16, WordOrder::HighFirst, 1.0, 0.0);
        let e = r.encode(70_000.0).expect_err("out of range").to_string();
        assert!(e.contains("register 10") && e.contains("outside"), "{e}");
        for v in [-1.0, f64::NAN] {
            assert!(
                matches!(r.encode(v), Err(DriverError::Range { ref what, .. }) if what == "command for register 10"),
                "{v}"
            );
        }
        let e = r.decode(&[1, 2]).expect_err("wrong length");
        assert!(
            matches!(
                e,
                DriverError::ReplyLength {
                    expected: 1,
                    got: 2,
                    ..
                }
            ),
            "{e}"
        );
        assert_eq!(e.to_string(), "bad Modbus reply: 2 registers, expected 1");
        let f = reg(ValueType::F32, WordOrder::HighFirst, 1.0, 0.0);
        assert!(
            matches!(f.decode(&[0x7FC0, 0]), Err(DriverError::Protocol { .. })),
            "NaN on the wire"
        );
        assert!(matches!(f.encode(1e300), Err(DriverError::Range { .. })));
    }

    #[test]
    fn map_entries_are_validated() {
        let mut r = reg(ValueType::U32, WordOrder::HighFirst, 0.0, 0.0);
        assert!(
            matches!(
                r.validate("command", true),
                Err(DriverError::Scale { scale, offset_name: "offset", .. }) if scale == 0.0
            ),
            "zero scale"
        );
        r.scale = 1.0;
        r.address = 0xFFFF;
        let e = r.validate("command", true).expect_err("past the end");
        assert!(
            matches!(
                e,
                DriverError::RegisterRange {
                    address: 0xFFFF,
                    words: 2,
                    ..
                }
            ),
            "{e:?}"
        );
        assert_eq!(
            e.to_string(),
            "invalid register map command: 2 register(s) from address 65535 pass the end of the table"
        );
        r.address = 0;
        r.table = Table::Input;
        let e = r
            .validate("command", true)
            .expect_err("read-only")
            .to_string();
        assert!(e.contains("holding registers"), "{e}");
        assert!(r.validate("feedback", false).is_ok());
    }
}
