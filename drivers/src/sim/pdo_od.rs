//! The simulated node's PDO objects (CiA 301 §7.4.7-7.4.8): the
//! communication and mapping parameters of RPDO1 (0x1400 / 0x1600) and TPDO1
//! (0x1800 / 0x1A00), starting from the CiA 402 predefined mapping
//! (controlword alone, statusword alone), changed only the way CiA 301
//! allows (a mapping only while its PDO is invalid and its count is 0, only
//! mappable objects at their sizes), and the process data they give.

use crate::can::cia402::{Object, Sdo, abort};
use crate::can::pdo::{self, CONTROLWORD, Entry, INVALID, MAPPABLE, STATUSWORD};

/// Object cannot be mapped to the PDO.
pub const NOT_MAPPABLE: u32 = 0x0604_0041;
/// The number and length of the mapped objects would exceed the PDO length.
pub const TOO_LONG: u32 = 0x0604_0042;
/// Sub-index does not exist.
pub const NO_SUB: u32 = 0x0609_0011;

/// One PDO's parameters.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PdoObjects {
    comm: u16,
    map: u16,
    receive: bool,
    cob_id: u32,
    transmission: u8,
    count: u8,
    entries: [u32; 8],
}

impl PdoObjects {
    fn new(comm: u16, map: u16, cob: u16, first: Entry) -> Self {
        let mut entries = [0; 8];
        entries[0] = first.encode();
        PdoObjects {
            comm,
            map,
            receive: comm < 0x1800,
            cob_id: u32::from(cob),
            transmission: 255,
            count: 1,
            entries,
        }
    }

    /// RPDO1 with the predefined mapping: the controlword.
    pub fn rpdo1(cob: u16) -> Self {
        Self::new(0x1400, 0x1600, cob, CONTROLWORD)
    }

    /// TPDO1 with the predefined mapping: the statusword.
    pub fn tpdo1(cob: u16) -> Self {
        Self::new(0x1800, 0x1A00, cob, STATUSWORD)
    }

    /// Whether the PDO exists (COB-ID bit 31 clear).
    pub fn valid(&self) -> bool {
        self.cob_id & INVALID == 0
    }

    /// The mapped objects, in order.
    pub fn mapped(&self) -> Vec<Entry> {
        self.entries[..usize::from(self.count)]
            .iter()
            .map(|&v| Entry::decode(v))
            .collect()
    }

    fn owns(&self, o: Object) -> bool {
        o.index == self.comm || o.index == self.map
    }

    fn mappable(&self, e: Entry) -> bool {
        let outputs = [CONTROLWORD.object.index, 0x607A, 0x60FF, 0x6071];
        MAPPABLE.contains(&e) && (outputs.contains(&e.object.index) == self.receive)
    }

    /// Answers an SDO download or upload of one of its objects (`None`: not
    /// one of them).
    pub fn sdo(&mut self, request: &Sdo) -> Option<Sdo> {
        let object = match *request {
            Sdo::Download { object, .. } | Sdo::Upload { object } => object,
            _ => return None,
        };
        if !self.owns(object) {
            return None;
        }
        let fail = |code| Some(Sdo::Abort { object, code });
        let ok = Some(Sdo::DownloadAck { object });
        match *request {
            Sdo::Upload { .. } => {
                let (value, len) = match (object.index == self.comm, object.sub) {
                    (true, 1) => (self.cob_id, 4),
                    (true, 2) => (u32::from(self.transmission), 1),
                    (false, 0) => (u32::from(self.count), 1),
                    (false, k @ 1..=8) => (self.entries[usize::from(k) - 1], 4),
                    _ => return fail(NO_SUB),
                };
                Some(Sdo::UploadData { object, value, len })
            }
            Sdo::Download { value, len, .. } => {
                match (object.index == self.comm, object.sub, len) {
                    (true, 1, 4) => {
                        // A valid PDO's id may not change (CiA 301 §7.4.8).
                        let same_id = (value ^ self.cob_id) & 0x1FFF_FFFF == 0;
                        if self.valid() && value & INVALID == 0 && !same_id {
                            return fail(abort::DEVICE_STATE);
                        }
                        self.cob_id = value;
                        ok
                    }
                    (true, 2, 1) => {
                        self.transmission = value as u8;
                        ok
                    }
                    (false, 0, 1) => {
                        let n = value as usize;
                        if self.valid() {
                            return fail(abort::DEVICE_STATE);
                        }
                        if n > 8 {
                            return fail(abort::RANGE);
                        }
                        let entries: Vec<Entry> = self.entries[..n]
                            .iter()
                            .map(|&v| Entry::decode(v))
                            .collect();
                        if !entries.iter().all(|&e| self.mappable(e)) {
                            return fail(NOT_MAPPABLE);
                        }
                        if pdo::length(&entries) > 8 {
                            return fail(TOO_LONG);
                        }
                        self.count = n as u8;
                        ok
                    }
                    (false, k @ 1..=8, 4) => {
                        if self.valid() || self.count != 0 {
                            return fail(abort::DEVICE_STATE);
                        }
                        if !self.mappable(Entry::decode(value)) {
                            return fail(NOT_MAPPABLE);
                        }
                        self.entries[usize::from(k) - 1] = value;
                        ok
                    }
                    (_, 0..=8, _) => fail(abort::BAD_LENGTH),
                    _ => fail(NO_SUB),
                }
            }
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::cia402::{CobIds, Mode};
    use crate::can::pdo::PdoConfig;

    #[test]
    fn the_masters_mapping_sequence_is_accepted_and_others_are_refused() {
        let ids = CobIds::of(5).expect("ids");
        let mut r = PdoObjects::rpdo1(ids.rpdo1);
        assert_eq!(r.mapped(), [CONTROLWORD], "predefined");
        let want = PdoConfig::rpdo1(Mode::Torque, &ids);
        // A mapping change while the PDO is valid is refused.
        let early = Sdo::Download {
            object: Object {
                index: 0x1600,
                sub: 0,
            },
            value: 0,
            len: 1,
        };
        assert!(matches!(
            r.sdo(&early),
            Some(Sdo::Abort {
                code: abort::DEVICE_STATE,
                ..
            })
        ));
        for (object, value, len) in want.writes() {
            let reply = r.sdo(&Sdo::Download { object, value, len });
            assert_eq!(reply, Some(Sdo::DownloadAck { object }), "{object:?}");
        }
        assert_eq!(r.mapped(), want.entries);
        assert!(r.valid());
        for (object, value, mask) in want.readback() {
            match r.sdo(&Sdo::Upload { object }) {
                Some(Sdo::UploadData { value: got, .. }) => {
                    assert_eq!(got & mask, value & mask, "{object:?}")
                }
                other => panic!("{object:?}: {other:?}"),
            }
        }
        // A TPDO object in an RPDO, or a wrong size, cannot be mapped.
        let mut r = PdoObjects::rpdo1(ids.rpdo1);
        let mut seq = PdoConfig::tpdo1(Mode::Torque.own_feedback(), &ids).writes();
        for (o, _, _) in &mut seq {
            o.index -= 0x400;
        }
        let refused = seq
            .into_iter()
            .map(|(object, value, len)| r.sdo(&Sdo::Download { object, value, len }))
            .find(|reply| matches!(reply, Some(Sdo::Abort { .. })));
        assert!(
            matches!(
                refused,
                Some(Some(Sdo::Abort {
                    code: NOT_MAPPABLE,
                    ..
                }))
            ),
            "{refused:?}"
        );
    }
}
