//! Electronic data sheets (EDS) and device configuration files (DCF), CiA
//! 306: the INI-style description of a node's object dictionary its vendor
//! ships, and the checks of a CiA 402 axis's configuration against it before
//! the node is touched.
//!
//! The grammar (CiA 306 §4): `[section]` headers, `key=value` lines, `;`
//! comments; an object is the section `[IIII]` (hex index) with
//! `ParameterName`, `ObjectType` (0x7 VAR, 0x8 ARRAY, 0x9 RECORD),
//! `DataType`, `AccessType`, `DefaultValue`, `LowLimit`, `HighLimit`,
//! `PDOMapping`, `SubNumber`; the sub-indices of an ARRAY or RECORD are
//! `[IIIIsubS]` sections. Values are decimal, `0x` hex or `0` octal, and
//! may be `$NODEID+…` (a COB-ID). `[DeviceInfo]` gives the PDO counts
//! (`NrOfRXPDO`, `NrOfTXPDO`) and the mapping `Granularity` (0: fixed).
//! Keys are case-insensitive. Every object keeps the line of its section,
//! so a refusal names it (`drive.eds:212: object 0x6502 …`).
//!
//! Looked for first: `canopen-host` (the EDS parser of the `canopen-rs`
//! stack) builds its own object dictionary type and brings its transport
//! and tokio along, and keeps no line numbers; `canopen` 0.1 (2018) is
//! unmaintained. What the checks need is small and is written here.

use super::cia402::{Feedback, Mode};
use super::pdo::{self, Entry};
use crate::error::{DriverError, Result};
use std::collections::BTreeMap;

/// A CiA 301 basic data type (the numeric ones the checks use).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DataType {
    /// 0x0001.
    Boolean,
    /// 0x0002.
    Integer8,
    /// 0x0003.
    Integer16,
    /// 0x0004.
    Integer32,
    /// 0x0005.
    Unsigned8,
    /// 0x0006.
    Unsigned16,
    /// 0x0007.
    Unsigned32,
    /// Any other (strings, domains, 64-bit, reals): described, not checked.
    Other(u16),
}

impl DataType {
    fn of(code: u16) -> Self {
        match code {
            0x0001 => DataType::Boolean,
            0x0002 => DataType::Integer8,
            0x0003 => DataType::Integer16,
            0x0004 => DataType::Integer32,
            0x0005 => DataType::Unsigned8,
            0x0006 => DataType::Unsigned16,
            0x0007 => DataType::Unsigned32,
            other => DataType::Other(other),
        }
    }

    /// Its length in bits (`None`: not a fixed-size integer).
    pub fn bits(self) -> Option<u8> {
        match self {
            DataType::Boolean | DataType::Integer8 | DataType::Unsigned8 => Some(8),
            DataType::Integer16 | DataType::Unsigned16 => Some(16),
            DataType::Integer32 | DataType::Unsigned32 => Some(32),
            DataType::Other(_) => None,
        }
    }

    /// Its CiA 301 name.
    pub fn name(self) -> String {
        match self {
            DataType::Boolean => "BOOLEAN".into(),
            DataType::Integer8 => "INTEGER8".into(),
            DataType::Integer16 => "INTEGER16".into(),
            DataType::Integer32 => "INTEGER32".into(),
            DataType::Unsigned8 => "UNSIGNED8".into(),
            DataType::Unsigned16 => "UNSIGNED16".into(),
            DataType::Unsigned32 => "UNSIGNED32".into(),
            DataType::Other(code) => format!("data type {code:#06x}"),
        }
    }
}

/// `AccessType` (CiA 306 §4.6.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// `ro`.
    ReadOnly,
    /// `wo`.
    WriteOnly,
    /// `rw`, `rwr` (read-write, read on process input), `rww` (written on
    /// process output).
    ReadWrite,
    /// `const`.
    Const,
}

impl Access {
    fn parse(s: &str) -> Option<Self> {
        match s.to_ascii_lowercase().as_str() {
            "ro" => Some(Access::ReadOnly),
            "wo" => Some(Access::WriteOnly),
            "rw" | "rwr" | "rww" => Some(Access::ReadWrite),
            "const" => Some(Access::Const),
            _ => None,
        }
    }

    /// Whether an SDO download may write it.
    pub fn writable(self) -> bool {
        matches!(self, Access::WriteOnly | Access::ReadWrite)
    }

    /// Whether it can be read (and so transmitted).
    pub fn readable(self) -> bool {
        !matches!(self, Access::WriteOnly)
    }
}

/// One variable: an object of type VAR, or one sub-index of an ARRAY or a
/// RECORD.
#[derive(Debug, Clone, PartialEq)]
pub struct Variable {
    /// `ParameterName`.
    pub name: String,
    /// `DataType`.
    pub data_type: DataType,
    /// `AccessType`.
    pub access: Access,
    /// `PDOMapping`.
    pub pdo_mapping: bool,
    /// `DefaultValue` as written.
    pub default: Option<String>,
    /// `LowLimit` and `HighLimit`, where given and numeric.
    pub limits: (Option<i64>, Option<i64>),
    /// The line of its section header.
    pub line: usize,
}

/// One object: its header and its sub-indices (a VAR is its own sub 0).
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectEntry {
    /// `ParameterName`.
    pub name: String,
    /// `ObjectType` (0x7 VAR, 0x8 ARRAY, 0x9 RECORD).
    pub object_type: u8,
    /// The sub-indices described.
    pub subs: BTreeMap<u8, Variable>,
    /// The line of its section header.
    pub line: usize,
}

/// A parsed EDS or DCF.
#[derive(Debug, Clone, PartialEq)]
pub struct Eds {
    /// Where it was read from (for messages).
    pub path: String,
    /// Its objects by index.
    pub objects: BTreeMap<u16, ObjectEntry>,
    /// `[DeviceInfo]` keys (lower case) with their values and lines.
    pub device_info: BTreeMap<String, (String, usize)>,
}

/// A key/value section as read.
struct Section {
    name: String,
    line: usize,
    keys: BTreeMap<String, (String, usize)>,
}

fn eds_error(path: &str, line: usize, reason: String) -> DriverError {
    DriverError::Eds {
        path: path.into(),
        line,
        reason,
    }
}

/// An integer as CiA 306 writes it: decimal, `0x` hex, a leading-0 octal,
/// optionally `$NODEID+`/`+$NODEID` with `node` (`None`: `$NODEID` is an
/// error).
pub fn parse_int(text: &str, node: Option<u8>) -> std::result::Result<i64, String> {
    let t = text.trim();
    let upper = t.to_ascii_uppercase();
    if upper.contains("$NODEID") {
        let node = node.ok_or_else(|| format!("`{t}` needs a node id"))?;
        let rest = upper.replace("$NODEID", "").replace('+', "");
        let base = if rest.trim().is_empty() {
            0
        } else {
            parse_int(rest.trim(), None)?
        };
        return Ok(base + i64::from(node));
    }
    let (neg, digits) = match t.strip_prefix('-') {
        Some(d) => (true, d),
        None => (false, t),
    };
    let v = if let Some(h) = digits
        .strip_prefix("0x")
        .or_else(|| digits.strip_prefix("0X"))
    {
        i64::from_str_radix(h, 16)
    } else if digits.len() > 1 && digits.starts_with('0') {
        i64::from_str_radix(&digits[1..], 8)
    } else {
        digits.parse::<i64>()
    }
    .map_err(|_| format!("`{t}` is not an integer"))?;
    Ok(if neg { -v } else { v })
}

fn sections(text: &str, path: &str) -> Result<Vec<Section>> {
    let mut out: Vec<Section> = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let l = raw.trim();
        if l.is_empty() || l.starts_with(';') {
            continue;
        }
        if let Some(name) = l.strip_prefix('[') {
            let name = name.strip_suffix(']').ok_or_else(|| {
                eds_error(path, line, format!("`{l}`: a section header ends with ]"))
            })?;
            out.push(Section {
                name: name.trim().to_string(),
                line,
                keys: BTreeMap::new(),
            });
            continue;
        }
        let Some((k, v)) = l.split_once('=') else {
            return Err(eds_error(
                path,
                line,
                format!("`{l}` is neither [section] nor key=value"),
            ));
        };
        let Some(section) = out.last_mut() else {
            return Err(eds_error(path, line, format!("`{l}` before any [section]")));
        };
        let key = k.trim().to_ascii_lowercase();
        if section.keys.contains_key(&key) {
            return Err(eds_error(
                path,
                line,
                format!("[{}] gives `{}` twice", section.name, k.trim()),
            ));
        }
        section.keys.insert(key, (v.trim().to_string(), line));
    }
    Ok(out)
}

/// `IIII` → (index, None); `IIIIsubS` → (index, Some(sub)).
fn object_address(name: &str) -> Option<(u16, Option<u8>)> {
    let lower = name.to_ascii_lowercase();
    let (index, sub) = match lower.split_once("sub") {
        Some((i, s)) => (i, Some(s)),
        None => (lower.as_str(), None),
    };
    if index.len() != 4 || !index.chars().all(|c| c.is_ascii_hexdigit()) {
        return None;
    }
    let index = u16::from_str_radix(index, 16).ok()?;
    match sub {
        None => Some((index, None)),
        Some(s) if !s.is_empty() && s.len() <= 2 && s.chars().all(|c| c.is_ascii_hexdigit()) => {
            Some((index, Some(u8::from_str_radix(s, 16).ok()?)))
        }
        Some(_) => None,
    }
}

fn variable(s: &Section, path: &str) -> Result<Variable> {
    let get = |k: &str| s.keys.get(k);
    let need = |k: &str, what: &str| {
        get(k).ok_or_else(|| eds_error(path, s.line, format!("[{}] has no {what}", s.name)))
    };
    let (dt, dt_line) = need("datatype", "DataType")?;
    let code = parse_int(dt, None)
        .ok()
        .and_then(|c| u16::try_from(c).ok())
        .ok_or_else(|| {
            eds_error(
                path,
                *dt_line,
                format!("DataType `{dt}` is not a type code"),
            )
        })?;
    let (access, access_line) = need("accesstype", "AccessType")?;
    let access = Access::parse(access).ok_or_else(|| {
        eds_error(
            path,
            *access_line,
            format!("AccessType `{access}` is none of ro, wo, rw, rwr, rww, const"),
        )
    })?;
    let flag = |k: &str| -> Result<bool> {
        match get(k) {
            None => Ok(false),
            Some((v, line)) => match parse_int(v, None) {
                Ok(0) => Ok(false),
                Ok(1) => Ok(true),
                _ => Err(eds_error(path, *line, format!("{k} `{v}` must be 0 or 1"))),
            },
        }
    };
    let limit = |k: &str| get(k).and_then(|(v, _)| parse_int(v, None).ok());
    Ok(Variable {
        name: get("parametername").map_or(String::new(), |(v, _)| v.clone()),
        data_type: DataType::of(code),
        access,
        pdo_mapping: flag("pdomapping")?,
        default: get("defaultvalue").map(|(v, _)| v.clone()),
        limits: (limit("lowlimit"), limit("highlimit")),
        line: s.line,
    })
}

impl Eds {
    /// Parses `text` (read from `path`, named in errors): a malformed line,
    /// a duplicate key or object, an object without its type or access, a
    /// sub-index of an object not described — each an error naming the line.
    pub fn parse(text: &str, path: &str) -> Result<Self> {
        let all = sections(text, path)?;
        let mut objects: BTreeMap<u16, ObjectEntry> = BTreeMap::new();
        let mut device_info = BTreeMap::new();
        // Headers first, then sub-indices (a file may order them either way).
        for s in &all {
            if s.name.eq_ignore_ascii_case("DeviceInfo") {
                device_info = s.keys.clone();
            }
            let Some((index, None)) = object_address(&s.name) else {
                continue;
            };
            if objects.contains_key(&index) {
                return Err(eds_error(
                    path,
                    s.line,
                    format!("object {index:#06x} is described twice"),
                ));
            }
            let object_type = match s.keys.get("objecttype") {
                None => 0x7,
                Some((v, line)) => parse_int(v, None)
                    .ok()
                    .and_then(|t| u8::try_from(t).ok())
                    .ok_or_else(|| eds_error(path, *line, format!("ObjectType `{v}`")))?,
            };
            let mut subs = BTreeMap::new();
            if object_type == 0x7 || object_type == 0x2 {
                subs.insert(0, variable(s, path)?);
            }
            objects.insert(
                index,
                ObjectEntry {
                    name: s
                        .keys
                        .get("parametername")
                        .map_or(String::new(), |(v, _)| v.clone()),
                    object_type,
                    subs,
                    line: s.line,
                },
            );
        }
        for s in &all {
            let Some((index, Some(sub))) = object_address(&s.name) else {
                continue;
            };
            let Some(o) = objects.get_mut(&index) else {
                return Err(eds_error(
                    path,
                    s.line,
                    format!(
                        "[{}]: object {index:#06x} has no [{index:04X}] section",
                        s.name
                    ),
                ));
            };
            if o.subs.insert(sub, variable(s, path)?).is_some() {
                return Err(eds_error(
                    path,
                    s.line,
                    format!("{index:#06x} sub-index {sub} is described twice"),
                ));
            }
        }
        Ok(Eds {
            path: path.into(),
            objects,
            device_info,
        })
    }

    /// Variable `index`:`sub`, if described.
    pub fn variable(&self, index: u16, sub: u8) -> Option<&Variable> {
        self.objects.get(&index)?.subs.get(&sub)
    }

    /// A `[DeviceInfo]` integer and its line.
    pub fn device_int(&self, key: &str) -> Option<(i64, usize)> {
        let (v, line) = self.device_info.get(&key.to_ascii_lowercase())?;
        parse_int(v, None).ok().map(|n| (n, *line))
    }
}

/// One thing the EDS says the configuration cannot do.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Refusal {
    /// The EDS line (of the object's section, or the key); `None`: the
    /// object is not described at all.
    pub line: Option<usize>,
    /// The object (`0x6502`, `0x1600`), if one.
    pub object: Option<u16>,
    /// Why.
    pub reason: String,
}

impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if let Some(line) = self.line {
            write!(f, "line {line}: ")?;
        }
        if let Some(o) = self.object {
            write!(f, "object {o:#06x}: ")?;
        }
        f.write_str(&self.reason)
    }
}

/// What a CiA 402 axis asks of its node, for [`Eds::check`].
#[derive(Debug, Clone, PartialEq)]
pub struct Demand {
    /// Its node id (for `$NODEID` defaults).
    pub node: u8,
    /// The mode it runs the drive in.
    pub mode: Mode,
    /// The actual value it closes the loop on.
    pub feedback: Feedback,
    /// The targets the loop may command, in counts (output / command_scale).
    pub target_counts: (f64, f64),
    /// Whether our heartbeat is consumed (0x1016, 0x6007 needed).
    pub master_heartbeat: bool,
}

/// 0x6502's bit for a cyclic synchronous mode (CiA 402 §6.2.4: 7 csp, 8
/// csv, 9 cst).
fn supported_bit(mode: Mode) -> u32 {
    match mode {
        Mode::Position => 7,
        Mode::Velocity => 8,
        Mode::Torque => 9,
    }
}

impl Eds {
    fn refuse(&self, out: &mut Vec<Refusal>, index: u16, line: Option<usize>, reason: String) {
        let line = line.or_else(|| self.objects.get(&index).map(|o| o.line));
        out.push(Refusal {
            line,
            object: Some(index),
            reason,
        });
    }

    /// One object the PDOs map: described, mappable, its size the master's,
    /// readable (transmitted) or writable (received).
    fn check_mapped(&self, e: Entry, receive: bool, role: &str, out: &mut Vec<Refusal>) {
        let index = e.object.index;
        let Some(v) = self.variable(index, 0) else {
            self.refuse(out, index, None, format!("{role} is not in the EDS"));
            return;
        };
        if !v.pdo_mapping {
            self.refuse(
                out,
                index,
                Some(v.line),
                format!("{role} ({}) is not PDO-mappable (PDOMapping=0)", v.name),
            );
        }
        if v.data_type.bits() != Some(e.bits) {
            self.refuse(
                out,
                index,
                Some(v.line),
                format!(
                    "{role} is {} in the EDS; CiA 402 and the master map it as {} bits",
                    v.data_type.name(),
                    e.bits
                ),
            );
        }
        let ok = if receive {
            v.access.writable()
        } else {
            v.access.readable()
        };
        if !ok {
            self.refuse(
                out,
                index,
                Some(v.line),
                format!(
                    "{role} is {} ({:?}): a {} PDO cannot carry it",
                    if receive {
                        "not writable"
                    } else {
                        "not readable"
                    },
                    v.access,
                    if receive { "receive" } else { "transmit" }
                ),
            );
        }
    }

    /// One PDO's mapping: as many entries as it needs, settable (or already
    /// right by default).
    fn check_pdo(&self, map: u16, want: &[Entry], name: &str, node: u8, out: &mut Vec<Refusal>) {
        let Some(o) = self.objects.get(&map) else {
            self.refuse(
                out,
                map,
                None,
                format!("{name} mapping parameter is not in the EDS"),
            );
            return;
        };
        let entries = o.subs.keys().filter(|&&k| k > 0).count();
        if entries < want.len() {
            self.refuse(
                out,
                map,
                Some(o.line),
                format!(
                    "{name} maps at most {entries} object(s) here; the axis needs {} ({})",
                    want.len(),
                    want.iter()
                        .map(|e| format!("{:#06x}", e.object.index))
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            );
            return;
        }
        let default_is = |sub: u8, value: u32| {
            o.subs
                .get(&sub)
                .and_then(|v| v.default.as_deref())
                .and_then(|d| parse_int(d, Some(node)).ok())
                == Some(i64::from(value))
        };
        let fixed = o.subs.values().any(|v| !v.access.writable())
            || self.device_int("Granularity").is_some_and(|(g, _)| g == 0);
        let right = default_is(0, want.len() as u32)
            && want
                .iter()
                .enumerate()
                .all(|(i, e)| default_is(i as u8 + 1, e.encode()));
        if fixed && !right {
            self.refuse(
                out,
                map,
                Some(o.line),
                format!(
                    "{name}'s mapping is fixed (read-only entries or Granularity=0) and is not \
                     the axis's ({})",
                    want.iter()
                        .map(|e| format!("{:#010x}", e.encode()))
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            );
        }
    }

    /// Everything the EDS says `demand` cannot do, each naming the object
    /// and the line: a mode 0x6502 does not list, an object that is missing,
    /// not mappable, of another size or the wrong access, a PDO with fewer
    /// entries than needed (or a fixed mapping that is not the axis's), a
    /// target beyond the object's type or its HighLimit/LowLimit, the
    /// heartbeat objects missing.
    pub fn check(&self, demand: &Demand) -> Vec<Refusal> {
        let mut out = Vec::new();
        match self.variable(0x6502, 0) {
            Some(v) => match v
                .default
                .as_deref()
                .map(|d| parse_int(d, Some(demand.node)))
            {
                Some(Ok(bits)) if bits >> supported_bit(demand.mode) & 1 == 1 => {}
                Some(Ok(bits)) => self.refuse(
                    &mut out,
                    0x6502,
                    Some(v.line),
                    format!(
                        "supported drive modes {bits:#010x} lack cyclic synchronous {} (bit {})",
                        demand.mode.name(),
                        supported_bit(demand.mode)
                    ),
                ),
                _ => self.refuse(
                    &mut out,
                    0x6502,
                    Some(v.line),
                    "supported drive modes has no numeric DefaultValue".into(),
                ),
            },
            None => self.refuse(
                &mut out,
                0x6502,
                None,
                format!(
                    "the EDS does not describe supported drive modes: cyclic synchronous {} \
                     cannot be confirmed",
                    demand.mode.name()
                ),
            ),
        }
        match self.variable(0x6060, 0) {
            Some(v) if v.access.writable() => {}
            Some(v) => self.refuse(
                &mut out,
                0x6060,
                Some(v.line),
                "modes of operation is not writable".into(),
            ),
            None => self.refuse(
                &mut out,
                0x6060,
                None,
                "modes of operation is not in the EDS".into(),
            ),
        }
        let target = pdo::target_of(demand.mode);
        let actual = pdo::actual(demand.feedback);
        self.check_mapped(pdo::CONTROLWORD, true, "the controlword", &mut out);
        self.check_mapped(target, true, "the target", &mut out);
        self.check_mapped(pdo::STATUSWORD, false, "the statusword", &mut out);
        self.check_mapped(actual, false, "the feedback", &mut out);
        if let Some(v) = self.variable(target.object.index, 0) {
            let (lo, hi) = v.limits;
            let (min, max) = demand.target_counts;
            let (type_lo, type_hi) = target.range();
            let lo = lo.unwrap_or(type_lo).max(type_lo);
            let hi = hi.unwrap_or(type_hi).min(type_hi);
            if min < lo as f64 || max > hi as f64 {
                self.refuse(
                    &mut out,
                    target.object.index,
                    Some(v.line),
                    format!(
                        "the outputs are [{min}, {max}] counts of command_scale; {} holds [{lo}, \
                         {hi}] (its type and LowLimit/HighLimit): raise command_scale",
                        v.name
                    ),
                );
            }
        }
        for (key, name) in [("NrOfRXPDO", "RPDO"), ("NrOfTXPDO", "TPDO")] {
            if let Some((0, line)) = self.device_int(key) {
                out.push(Refusal {
                    line: Some(line),
                    object: None,
                    reason: format!("[DeviceInfo] {key}=0: the node has no {name}"),
                });
            }
        }
        self.check_pdo(
            0x1600,
            &[pdo::CONTROLWORD, target],
            "RPDO1",
            demand.node,
            &mut out,
        );
        self.check_pdo(
            0x1A00,
            &[pdo::STATUSWORD, actual],
            "TPDO1",
            demand.node,
            &mut out,
        );
        for (index, sub, why) in [
            (0x1400, 1, "RPDO1 COB-ID"),
            (0x1400, 2, "RPDO1 transmission type"),
            (0x1800, 1, "TPDO1 COB-ID"),
            (0x1800, 2, "TPDO1 transmission type"),
            (0x1017, 0, "producer heartbeat time (the node's liveness)"),
        ] {
            self.check_writable(index, sub, why, &mut out);
        }
        if demand.master_heartbeat {
            self.check_writable(
                0x1016,
                1,
                "consumer heartbeat time (master_heartbeat_ms)",
                &mut out,
            );
            self.check_writable(
                0x6007,
                0,
                "abort connection option code (master_heartbeat_ms)",
                &mut out,
            );
        }
        out
    }

    fn check_writable(&self, index: u16, sub: u8, why: &str, out: &mut Vec<Refusal>) {
        match self.variable(index, sub) {
            Some(v) if v.access.writable() => {}
            Some(v) => self.refuse(
                out,
                index,
                Some(v.line),
                format!("{why}: sub-index {sub} is not writable"),
            ),
            None => self.refuse(
                out,
                index,
                None,
                format!("{why}: sub-index {sub} is not in the EDS"),
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const EDS: &str = include_str!("../../../configs/eds/fractune-csx-drive.eds");
    const NO_TORQUE: &str = include_str!("../../../configs/eds/csx-drive-without-torque.eds");
    const TWO_OBJECTS: &str = include_str!("../../../configs/eds/two-object-pdo-drive.eds");

    fn demand(mode: Mode, feedback: Feedback) -> Demand {
        Demand {
            node: 5,
            mode,
            feedback,
            target_counts: (-10_000.0, 10_000.0),
            master_heartbeat: true,
        }
    }

    fn line_of(text: &str, needle: &str) -> usize {
        text.lines().position(|l| l.trim() == needle).expect(needle) + 1
    }

    #[test]
    fn integers_as_cia_306_writes_them() {
        assert_eq!(parse_int("0x1A", None), Ok(26));
        assert_eq!(parse_int("010", None), Ok(8));
        assert_eq!(parse_int("-12", None), Ok(-12));
        assert_eq!(parse_int("$NODEID+0x180", Some(5)), Ok(0x185));
        assert_eq!(parse_int("0x200+$NODEID", Some(5)), Ok(0x205));
        assert!(parse_int("$NODEID+0x180", None).is_err());
        assert!(parse_int("0xZZ", None).is_err());
    }

    #[test]
    fn the_shipped_eds_files_parse_and_say_what_each_node_can_do() {
        let full = Eds::parse(EDS, "full.eds").expect("parses");
        for (mode, feedback) in [
            (Mode::Position, Feedback::Position),
            (Mode::Velocity, Feedback::Position),
            (Mode::Velocity, Feedback::Velocity),
            (Mode::Torque, Feedback::Position),
            (Mode::Torque, Feedback::Velocity),
            (Mode::Torque, Feedback::Torque),
        ] {
            assert_eq!(
                full.check(&demand(mode, feedback)),
                [],
                "{mode:?} {feedback:?}"
            );
        }
        let cob = full.variable(0x1800, 1).expect("TPDO1 COB-ID");
        assert_eq!(
            parse_int(cob.default.as_deref().expect("default"), Some(5)),
            Ok(0x185)
        );
        // No cyclic synchronous torque: refused at 0x6502's line.
        let nt = Eds::parse(NO_TORQUE, "nt.eds").expect("parses");
        assert_eq!(nt.check(&demand(Mode::Velocity, Feedback::Position)), []);
        let r = nt.check(&demand(Mode::Torque, Feedback::Position));
        assert!(
            r.iter().any(|r| r.object == Some(0x6502)
                && r.line == Some(line_of(NO_TORQUE, "[6502]"))
                && r.reason.contains("cyclic synchronous torque (bit 9)")),
            "{r:?}"
        );
        assert!(r.iter().any(|r| r.object == Some(0x6071)), "{r:?}");
        // Two objects per PDO are enough for the axis; its target velocity
        // is limited to ±1 000 000 counts.
        let two = Eds::parse(TWO_OBJECTS, "two.eds").expect("parses");
        assert_eq!(two.check(&demand(Mode::Velocity, Feedback::Position)), []);
        let fast = Demand {
            target_counts: (-2e6, 2e6),
            ..demand(Mode::Velocity, Feedback::Position)
        };
        let r = two.check(&fast);
        assert!(
            r.len() == 1
                && r[0].object == Some(0x60FF)
                && r[0].line == Some(line_of(TWO_OBJECTS, "[60FF]"))
                && r[0].reason.contains("[-1000000, 1000000]"),
            "{r:?}"
        );
    }

    #[test]
    fn a_node_with_one_mapping_entry_per_pdo_or_a_fixed_foreign_mapping_is_refused() {
        // The two-object file with its RPDO mapping cut to one entry.
        let mut text = String::new();
        let mut skip = false;
        for l in TWO_OBJECTS.lines() {
            if l.starts_with('[') {
                skip = l == "[1600sub2]";
            }
            if !skip {
                text += l;
                text += "\n";
            }
        }
        let e = Eds::parse(&text, "cut.eds").expect("parses");
        let r = e.check(&demand(Mode::Velocity, Feedback::Position));
        assert!(
            r.iter().any(|r| r.object == Some(0x1600)
                && r.line == Some(line_of(&text, "[1600]"))
                && r.reason.contains("at most 1 object")),
            "{r:?}"
        );
        // Read-only mapping entries whose defaults (the predefined
        // controlword alone) are not the axis's mapping.
        let mut e = Eds::parse(EDS, "fixed.eds").expect("parses");
        for v in e.objects.get_mut(&0x1600).expect("1600").subs.values_mut() {
            v.access = Access::ReadOnly;
        }
        let r = e.check(&demand(Mode::Velocity, Feedback::Position));
        assert!(
            r.iter()
                .any(|r| r.object == Some(0x1600) && r.reason.contains("fixed")),
            "{r:?}"
        );
    }

    #[test]
    fn malformed_files_are_errors_naming_the_line() {
        for (text, line, words) in [
            (
                "[1000]\nDataType=0x0007\nAccessType=ro\nbroken line\n",
                4,
                "neither",
            ),
            ("ParameterName=x\n", 1, "before any [section]"),
            ("[1000]\nDataType=0x0007\nDataType=0x0007\n", 3, "twice"),
            ("[1000]\nAccessType=ro\n", 1, "no DataType"),
            ("[1000]\nDataType=0x0007\nAccessType=rx\n", 3, "AccessType"),
            (
                "[1600sub1]\nDataType=0x0007\nAccessType=rw\n",
                1,
                "no [1600] section",
            ),
            ("[1000\n", 1, "ends with ]"),
            (
                "[6040]\nDataType=0x0006\nAccessType=rw\nPDOMapping=2\n",
                4,
                "0 or 1",
            ),
        ] {
            let e = Eds::parse(text, "bad.eds").expect_err(text);
            let DriverError::Eds {
                line: l,
                ref reason,
                ..
            } = e
            else {
                panic!("{e:?}")
            };
            assert_eq!(l, line, "{text}: {e}");
            assert!(reason.contains(words), "{text}: {e}");
            assert!(
                e.to_string().starts_with(&format!("bad.eds:{line}: ")),
                "{e}"
            );
        }
    }
}
