//! Process data objects: the mapping of RPDO1 and TPDO1 (CiA 301 §7.4.7-7.4.8:
//! communication parameters 0x1400 / 0x1800, mapping parameters 0x1600 /
//! 0x1A00) and the CiA 402 objects each mode of operation exchanges, at their
//! CiA 402 sizes: target position 0x607A and target velocity 0x60FF are
//! INTEGER32, target torque 0x6071 INTEGER16; position actual 0x6064 and
//! velocity actual 0x606C INTEGER32, torque actual 0x6077 INTEGER16; the
//! controlword 0x6040 and statusword 0x6041 UNSIGNED16. Pure codecs: the
//! master and the simulated node both use them.

use super::cia402::{CobIds, Feedback, Mode, Object};
use crate::error::{DriverError, Result};

/// One mapped object: its address and its length in bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Entry {
    /// The mapped object.
    pub object: Object,
    /// Its length in bits (8, 16 or 32).
    pub bits: u8,
}

impl Entry {
    const fn new(index: u16, bits: u8) -> Self {
        Entry {
            object: Object { index, sub: 0 },
            bits,
        }
    }

    /// The mapping parameter value: `index << 16 | sub << 8 | bits`.
    pub fn encode(self) -> u32 {
        (u32::from(self.object.index) << 16)
            | (u32::from(self.object.sub) << 8)
            | u32::from(self.bits)
    }

    /// An entry from its mapping parameter value.
    pub fn decode(value: u32) -> Self {
        Entry {
            object: Object {
                index: (value >> 16) as u16,
                sub: (value >> 8) as u8,
            },
            bits: value as u8,
        }
    }

    /// Whether the object is a two's complement integer (the targets and
    /// actual values; the control and status words are unsigned).
    pub fn signed(self) -> bool {
        !matches!(self.object.index, 0x6040 | 0x6041)
    }

    fn bytes(self) -> usize {
        usize::from(self.bits / 8)
    }

    /// The values this entry can carry.
    pub fn range(self) -> (i64, i64) {
        let bits = u32::from(self.bits);
        if self.signed() {
            (-(1i64 << (bits - 1)), (1i64 << (bits - 1)) - 1)
        } else {
            (0, (1i64 << bits) - 1)
        }
    }
}

/// Controlword (UNSIGNED16).
pub const CONTROLWORD: Entry = Entry::new(0x6040, 16);
/// Statusword (UNSIGNED16).
pub const STATUSWORD: Entry = Entry::new(0x6041, 16);

/// The objects a CiA 402 node may map here, with their sizes.
pub const MAPPABLE: [Entry; 8] = [
    CONTROLWORD,
    STATUSWORD,
    Entry::new(0x607A, 32),
    Entry::new(0x60FF, 32),
    Entry::new(0x6071, 16),
    Entry::new(0x6064, 32),
    Entry::new(0x606C, 32),
    Entry::new(0x6077, 16),
];

/// The target object of `mode` (what RPDO1 carries after the controlword).
pub fn target_of(mode: Mode) -> Entry {
    match mode {
        Mode::Position => Entry::new(0x607A, 32),
        Mode::Velocity => Entry::new(0x60FF, 32),
        Mode::Torque => Entry::new(0x6071, 16),
    }
}

/// The actual value object of `feedback` (what TPDO1 carries after the
/// statusword).
pub fn actual(feedback: Feedback) -> Entry {
    match feedback {
        Feedback::Position => Entry::new(0x6064, 32),
        Feedback::Velocity => Entry::new(0x606C, 32),
        Feedback::Torque => Entry::new(0x6077, 16),
    }
}

/// The actual value of `mode`'s own quantity.
pub fn actual_of(mode: Mode) -> Entry {
    actual(mode.own_feedback())
}

/// The mode whose modes-of-operation code is `code` (8, 9, 10).
pub fn mode_of(code: i8) -> Option<Mode> {
    [Mode::Position, Mode::Velocity, Mode::Torque]
        .into_iter()
        .find(|m| m.code() == code)
}

fn protocol(what: &str, reason: String) -> DriverError {
    DriverError::Protocol {
        what: what.into(),
        reason,
    }
}

/// Bytes of a PDO with `entries`.
pub fn length(entries: &[Entry]) -> usize {
    entries.iter().map(|e| e.bytes()).sum()
}

/// A PDO's data (little-endian, in mapping order) from one value per entry;
/// a value outside its object's type is an error naming the object, never a
/// wrap.
pub fn encode(entries: &[Entry], values: &[i64]) -> Result<([u8; 8], usize)> {
    let mut data = [0u8; 8];
    let mut at = 0;
    for (e, &v) in entries.iter().zip(values) {
        let (lo, hi) = e.range();
        if !(lo..=hi).contains(&v) {
            return Err(DriverError::Range {
                what: format!("object {:#06x}", e.object.index),
                value: v as f64,
                reason: format!("its CiA 402 type holds [{lo}, {hi}]"),
            });
        }
        let n = e.bytes();
        if at + n > 8 {
            return Err(protocol("PDO", "mapping longer than 8 bytes".into()));
        }
        data[at..at + n].copy_from_slice(&v.to_le_bytes()[..n]);
        at += n;
    }
    Ok((data, at))
}

/// The values of a PDO's data, one per entry (sign-extended where signed);
/// a length other than the mapping's is an error.
pub fn decode(entries: &[Entry], data: &[u8]) -> Result<[i64; 8]> {
    let expected = length(entries);
    if data.len() != expected || entries.len() > 8 {
        return Err(super::cia402::length("PDO", expected, data.len()));
    }
    let mut out = [0i64; 8];
    let mut at = 0;
    for (slot, e) in out.iter_mut().zip(entries) {
        let n = e.bytes();
        let mut raw = [0u8; 8];
        raw[..n].copy_from_slice(&data[at..at + n]);
        let u = u64::from_le_bytes(raw);
        *slot = if e.signed() {
            let shift = 64 - 8 * n as u32;
            ((u << shift) as i64) >> shift
        } else {
            u as i64
        };
        at += n;
    }
    Ok(out)
}

/// Transmission type: synchronous, every SYNC (CiA 301 table 71).
pub const SYNCHRONOUS: u8 = 1;
/// COB-ID bit 31: the PDO does not exist / is not valid.
pub const INVALID: u32 = 0x8000_0000;

/// One PDO's configuration as the master wants it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PdoConfig {
    /// `RPDO1` or `TPDO1` (for messages).
    pub name: &'static str,
    /// Communication parameter index (0x1400 / 0x1800).
    pub comm: u16,
    /// Mapping parameter index (0x1600 / 0x1A00).
    pub map: u16,
    /// Its COB-ID.
    pub cob_id: u16,
    /// Transmission type.
    pub transmission: u8,
    /// What it carries, in order.
    pub entries: Vec<Entry>,
}

/// One SDO download of a configuration: object, value, bytes.
pub type Write = (Object, u32, u8);

impl PdoConfig {
    /// RPDO1 of `mode`: controlword + target, synchronous.
    pub fn rpdo1(mode: Mode, ids: &CobIds) -> Self {
        PdoConfig {
            name: "RPDO1",
            comm: 0x1400,
            map: 0x1600,
            cob_id: ids.rpdo1,
            transmission: SYNCHRONOUS,
            entries: vec![CONTROLWORD, target_of(mode)],
        }
    }

    /// TPDO1 of `feedback`: statusword + that actual value, on every SYNC.
    pub fn tpdo1(feedback: Feedback, ids: &CobIds) -> Self {
        PdoConfig {
            name: "TPDO1",
            comm: 0x1800,
            map: 0x1A00,
            cob_id: ids.tpdo1,
            transmission: SYNCHRONOUS,
            entries: vec![STATUSWORD, actual(feedback)],
        }
    }

    fn at(index: u16, sub: u8) -> Object {
        Object { index, sub }
    }

    /// The downloads that set it, in the order CiA 301 §7.4.8 requires:
    /// invalidate the PDO, clear its mapping, write the entries, set their
    /// number, the transmission type, validate the PDO.
    pub fn writes(&self) -> Vec<Write> {
        let cob = u32::from(self.cob_id);
        let mut w = vec![
            (Self::at(self.comm, 1), cob | INVALID, 4),
            (Self::at(self.map, 0), 0, 1),
        ];
        for (i, e) in self.entries.iter().enumerate() {
            w.push((Self::at(self.map, i as u8 + 1), e.encode(), 4));
        }
        w.push((Self::at(self.map, 0), self.entries.len() as u32, 1));
        w.push((Self::at(self.comm, 2), u32::from(self.transmission), 1));
        w.push((Self::at(self.comm, 1), cob, 4));
        w
    }

    /// What an upload of each object must give once it is set: object,
    /// expected value, the bits compared (a COB-ID's 11-bit id and validity;
    /// bit 30, "no RTR", is the node's business).
    pub fn readback(&self) -> Vec<(Object, u32, u32)> {
        let mut r = vec![
            (
                Self::at(self.comm, 1),
                u32::from(self.cob_id),
                INVALID | 0x7FF,
            ),
            (Self::at(self.comm, 2), u32::from(self.transmission), 0xFF),
            (Self::at(self.map, 0), self.entries.len() as u32, 0xFF),
        ];
        for (i, e) in self.entries.iter().enumerate() {
            r.push((Self::at(self.map, i as u8 + 1), e.encode(), u32::MAX));
        }
        r
    }

    /// Which parameter an object address is, for messages
    /// (`TPDO1 mapping entry 2`).
    pub fn describe(&self, o: Object) -> String {
        match (o.index == self.comm, o.index == self.map, o.sub) {
            (true, _, 1) => format!("{} COB-ID", self.name),
            (true, _, 2) => format!("{} transmission type", self.name),
            (_, true, 0) => format!("{} number of mapped objects", self.name),
            (_, true, k) => format!("{} mapping entry {k}", self.name),
            _ => format!("{} parameter", self.name),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_mode_maps_its_objects_at_their_cia_402_sizes() {
        let ids = CobIds::of(5).expect("ids");
        let r = PdoConfig::rpdo1(Mode::Torque, &ids);
        assert_eq!(
            r.entries.iter().map(|e| e.encode()).collect::<Vec<_>>(),
            [0x6040_0010, 0x6071_0010]
        );
        assert_eq!(length(&r.entries), 4);
        let t = PdoConfig::tpdo1(Feedback::Position, &ids);
        assert_eq!(
            t.entries.iter().map(|e| e.encode()).collect::<Vec<_>>(),
            [0x6041_0010, 0x6064_0020]
        );
        assert_eq!(length(&PdoConfig::tpdo1(Feedback::Torque, &ids).entries), 4);
        assert_eq!(actual_of(Mode::Velocity).encode(), 0x606C_0020);
        assert_eq!(mode_of(10), Some(Mode::Torque));
        // The CiA 301 order: invalidate, clear, entries, count, type, validate.
        let w = r.writes();
        assert_eq!(
            w[0],
            (
                Object {
                    index: 0x1400,
                    sub: 1
                },
                0x8000_0205,
                4
            )
        );
        assert_eq!(
            w[1],
            (
                Object {
                    index: 0x1600,
                    sub: 0
                },
                0,
                1
            )
        );
        assert_eq!(
            w[3],
            (
                Object {
                    index: 0x1600,
                    sub: 2
                },
                0x6071_0010,
                4
            )
        );
        assert_eq!(
            w[4],
            (
                Object {
                    index: 0x1600,
                    sub: 0
                },
                2,
                1
            )
        );
        assert_eq!(
            w[5],
            (
                Object {
                    index: 0x1400,
                    sub: 2
                },
                1,
                1
            )
        );
        assert_eq!(
            w[6],
            (
                Object {
                    index: 0x1400,
                    sub: 1
                },
                0x205,
                4
            )
        );
        assert_eq!(
            r.describe(Object {
                index: 0x1600,
                sub: 2
            }),
            "RPDO1 mapping entry 2"
        );
    }

    #[test]
    fn values_outside_their_type_are_errors_and_data_round_trips() {
        let torque = [CONTROLWORD, target_of(Mode::Torque)];
        let (d, n) = encode(&torque, &[0x0F, -1234]).expect("fits");
        assert_eq!(&d[..n], &[0x0F, 0, 0x2E, 0xFB]);
        assert_eq!(
            decode(&torque, &d[..n]).expect("decodes")[..2],
            [0x0F, -1234]
        );
        let e = encode(&torque, &[0x0F, 40_000]).expect_err("not INTEGER16");
        assert!(e.to_string().contains("0x6071"), "{e}");
        assert!(
            encode(&torque, &[0x1_0000, 0]).is_err(),
            "controlword is 16 bits"
        );
        let position = [STATUSWORD, actual_of(Mode::Position)];
        let (d, n) = encode(&position, &[0x0627, -7]).expect("fits");
        assert_eq!(n, 6);
        assert_eq!(
            decode(&position, &d[..n]).expect("decodes")[..2],
            [0x0627, -7]
        );
        assert!(
            matches!(
                decode(&position, &d[..4]),
                Err(DriverError::ReplyLength {
                    what: "PDO",
                    expected: 6,
                    got: 4,
                    ..
                })
            ),
            "a short PDO"
        );
        assert!(
            matches!(
                decode(&torque, &d[..6]),
                Err(DriverError::ReplyLength {
                    what: "PDO",
                    got: 6,
                    ..
                })
            ),
            "a long PDO"
        );
    }
}
