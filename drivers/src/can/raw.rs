//! Raw CAN frame maps for simple drives that speak no CANopen: a value at a
//! byte offset of a frame with a configured id, 1, 2 or 4 bytes, little or
//! big endian, signed or not, `value = raw · scale + offset`.

use crate::error::{DriverError, Result};
use serde::Deserialize;

/// Byte order of a field.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Endian {
    /// Least significant byte first (Intel).
    #[default]
    Little,
    /// Most significant byte first (Motorola).
    Big,
}

/// One value in a raw frame.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Field {
    /// CAN id (11-bit, or 29-bit with `extended`).
    pub id: u32,
    /// Extended (29-bit) id.
    #[serde(default)]
    pub extended: bool,
    /// First byte of the value in the frame.
    pub offset: u8,
    /// Bytes: 1, 2 or 4.
    pub length: u8,
    /// Byte order.
    #[serde(default)]
    pub endian: Endian,
    /// Two's complement.
    #[serde(default)]
    pub signed: bool,
    /// `value = raw · scale + offset`.
    #[serde(default = "default_scale")]
    pub scale: f64,
    /// `value = raw · scale + offset`.
    #[serde(default, rename = "value_offset")]
    pub value_offset: f64,
    /// Data length of the frame sent (command; default: offset + length).
    #[serde(default)]
    pub dlc: Option<u8>,
}

fn default_scale() -> f64 {
    1.0
}

impl Field {
    /// Checks the field: id range, a length of 1, 2 or 4 inside 8 bytes, a
    /// usable scale.
    pub fn validate(&self, what: &str) -> Result<()> {
        let bad = |reason: String| DriverError::Config {
            what: format!("raw CAN {what}"),
            reason,
        };
        let (max_id, bits) = if self.extended {
            (0x1FFF_FFFF, 29)
        } else {
            (0x7FF, 11)
        };
        if self.id > max_id {
            return Err(DriverError::CanId {
                what: format!("raw CAN {what}"),
                id: self.id,
                max: max_id,
                bits,
            });
        }
        if ![1, 2, 4].contains(&self.length) {
            return Err(DriverError::Setting {
                what: format!("raw CAN {what}"),
                setting: "length",
                value: f64::from(self.length),
                rule: "1, 2 or 4 bytes",
            });
        }
        let end = usize::from(self.offset) + usize::from(self.length);
        if end > 8 {
            return Err(DriverError::FrameOverflow {
                what: format!("raw CAN {what}"),
                start: usize::from(self.offset),
                end,
            });
        }
        if let Some(d) = self.dlc
            && (usize::from(d) < end || d > 8)
        {
            return Err(bad(format!(
                "dlc {d} must hold bytes ..{end} and be at most 8"
            )));
        }
        if !(self.scale.is_finite()
            && self.scale != 0.0
            && self.scale.abs() <= crate::drive::MAX_SCALE
            && self.value_offset.is_finite()
            && self.value_offset.abs() <= crate::drive::MAX_SCALE)
        {
            return Err(DriverError::Scale {
                what: format!("raw CAN {what}"),
                scale: self.scale,
                offset: self.value_offset,
                offset_name: "value_offset",
            });
        }
        Ok(())
    }

    /// The engineering value in `data` (a frame of this field's id).
    pub fn decode(&self, data: &[u8]) -> Result<f64> {
        let (a, n) = (usize::from(self.offset), usize::from(self.length));
        let bytes = data.get(a..a + n).ok_or_else(|| DriverError::Protocol {
            what: format!("CAN frame {:#x}", self.id),
            reason: format!("{} bytes, the field needs bytes {a}..{}", data.len(), a + n),
        })?;
        let mut raw: u32 = 0;
        for (i, &b) in bytes.iter().enumerate() {
            let shift = match self.endian {
                Endian::Little => 8 * i,
                Endian::Big => 8 * (n - 1 - i),
            };
            raw |= u32::from(b) << shift;
        }
        let v = if self.signed {
            let bits = 8 * n as u32;
            // Sign-extend from `bits`.
            f64::from(((raw << (32 - bits)) as i32) >> (32 - bits))
        } else {
            f64::from(raw)
        };
        let value = v * self.scale + self.value_offset;
        if !value.is_finite() {
            return Err(DriverError::Protocol {
                what: format!("CAN frame {:#x}", self.id),
                reason: "the field scales to a non-finite value".into(),
            });
        }
        Ok(value)
    }

    /// Writes `value` into `data` (rounded; out of range is an error, never a
    /// wrap); returns the frame length.
    pub fn encode(&self, value: f64, data: &mut [u8; 8]) -> Result<usize> {
        let raw = ((value - self.value_offset) / self.scale).round();
        let n = usize::from(self.length);
        let bits = 8 * n as u32;
        let (lo, hi) = if self.signed {
            (
                -(2f64.powi(bits as i32 - 1)),
                2f64.powi(bits as i32 - 1) - 1.0,
            )
        } else {
            (0.0, 2f64.powi(bits as i32) - 1.0)
        };
        if !(raw.is_finite() && raw >= lo && raw <= hi) {
            return Err(DriverError::Range {
                what: format!("CAN frame {:#x}", self.id),
                value,
                reason: format!("raw {raw} is outside [{lo}, {hi}]"),
            });
        }
        let bits_value = if self.signed {
            (raw as i64 as u64 & ((1u64 << bits) - 1)) as u32
        } else {
            raw as u32
        };
        let a = usize::from(self.offset);
        for i in 0..n {
            let shift = match self.endian {
                Endian::Little => 8 * i,
                Endian::Big => 8 * (n - 1 - i),
            };
            data[a + i] = (bits_value >> shift) as u8;
        }
        Ok(usize::from(self.dlc.unwrap_or((a + n) as u8)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field(length: u8, endian: Endian, signed: bool) -> Field {
        Field {
            id: 0x123,
            extended: false,
            offset: 2,
            length,
            endian,
            signed,
            scale: 0.01,
            value_offset: 1.0,
            dlc: None,
        }
    }

    #[test]
    fn fields_round_trip_in_every_layout() {
        for length in [1, 2, 4] {
            for endian in [Endian::Little, Endian::Big] {
                for signed in [false, true] {
                    let f = field(length, endian, signed);
                    let v = if signed { 0.25 } else { 1.5 };
                    let mut d = [0u8; 8];
                    let n = f.encode(v, &mut d).expect("in range");
                    assert_eq!(n, 2 + usize::from(length));
                    let back = f.decode(&d[..n]).expect("decodes");
                    assert!((back - v).abs() < 1e-9, "{f:?}: {v} → {back}");
                }
            }
        }
    }

    #[test]
    fn a_scale_that_overflows_is_refused_up_front() {
        // Found by the fuzzer: scale 1e308 decoded 0xFFFFFFFF to -inf.
        let huge = Field {
            scale: 1e308,
            ..field(4, Endian::Little, false)
        };
        let e = huge.validate("feedback").expect_err("refused");
        assert!(
            matches!(e, DriverError::Scale { scale, offset_name: "value_offset", .. } if scale == 1e308),
            "{e:?}"
        );
        assert!(e.to_string().contains("within ±1e30"), "{e}");
        let far = Field {
            id: 0x800,
            ..field(4, Endian::Little, false)
        };
        assert!(
            matches!(
                far.validate("feedback"),
                Err(DriverError::CanId {
                    id: 0x800,
                    max: 0x7FF,
                    bits: 11,
                    ..
                })
            ),
            "an 11-bit id past 0x7ff"
        );
        let over = Field {
            offset: 6,
            ..field(4, Endian::Little, false)
        };
        assert!(matches!(
            over.validate("feedback"),
            Err(DriverError::FrameOverflow {
                start: 6,
                end: 10,
                ..
            })
        ));
        let most = Field {
            scale: -1e30,
            value_offset: 1e30,
            ..field(4, Endian::Little, false)
        };
        most.validate("feedback").expect("the bound itself is fine");
        let v = most.decode(&[0xFF; 8]).expect("finite");
        assert!(v.is_finite());
    }

    #[test]
    fn wire_layouts_and_errors() {
        let f = Field {
            scale: 1.0,
            value_offset: 0.0,
            ..field(2, Endian::Big, true)
        };
        let mut d = [0u8; 8];
        f.encode(-2.0, &mut d).expect("ok");
        assert_eq!(d[2..4], [0xFF, 0xFE]);
        let f = Field {
            endian: Endian::Little,
            ..f
        };
        assert_eq!(f.decode(&[0, 0, 0x00, 0x80]).expect("ok"), -32_768.0);
        assert!(
            matches!(f.encode(40_000.0, &mut d), Err(DriverError::Range { value, .. }) if value == 40_000.0),
            "no wrap"
        );
        let e = f.decode(&[0, 0, 1]).expect_err("short").to_string();
        assert!(e.contains("0x123") && e.contains("bytes 2..4"), "{e}");
        assert!(
            field(3, Endian::Little, false)
                .validate("feedback")
                .is_err()
        );
        assert!(
            Field {
                offset: 6,
                ..field(4, Endian::Little, false)
            }
            .validate("feedback")
            .is_err()
        );
        assert!(
            Field {
                id: 0x800,
                ..field(2, Endian::Little, false)
            }
            .validate("command")
            .is_err()
        );
    }
}
