//! `[axis.drive]`: the simulator, Modbus TCP/RTU, CiA 402 over CANopen and
//! raw CAN frames; each checked against the axis and resolved to the
//! `Backend` that opens it, the model the gate checks on, the bus budgets.

use super::*;
use std::path::Path;

/// The drive of an axis.
#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum DriveConfig {
    /// The embedded simulator running a plant (built-in name or plant file).
    Sim {
        /// Plant.
        plant: String,
        /// Measurement noise σ.
        #[serde(default)]
        noise_sigma: f64,
        /// Noise seed.
        #[serde(default = "default_seed")]
        seed: u64,
        /// A simulated communication loss `[start_s, duration_s]` (tests, demos).
        #[serde(default)]
        dropout_s: Option<[f64; 2]>,
        /// A simulated drive fault `[start_s, duration_s]`.
        #[serde(default)]
        fault_s: Option<[f64; 2]>,
        /// `plant = "arm2"`: the joint of the arm this axis drives (1: the
        /// inner link, 2: the outer); its output is the joint torque (N·m),
        /// its measurement the absolute joint angle (rad).
        #[serde(default)]
        joint: Option<u8>,
        /// `plant = "arm2"`: the arm's name; the axes naming one arm drive
        /// its joints (default `arm`).
        #[serde(default)]
        arm: Option<String>,
    },
    /// A drive on Modbus TCP (`address` is `host:port`).
    ModbusTcp(ModbusConfig),
    /// A drive on Modbus RTU (`port` and `baud`).
    ModbusRtu(ModbusConfig),
    /// A CiA 402 drive on CANopen over SocketCAN.
    Canopen(CanopenConfig),
    /// A drive spoken to in raw CAN frames.
    CanRaw(CanRawConfig),
}

/// `[axis.drive]` of a CiA 402 drive.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CanopenConfig {
    /// CAN interface (`can0`, `vcan0`).
    pub interface: String,
    /// The drive's node id (1-127).
    pub node_id: u8,
    /// `position`, `velocity` or `torque` (cyclic synchronous modes 8, 9, 10).
    pub mode: fractune_drivers::can::cia402::Mode,
    /// The actual value the loop closes on: `position` (0x6064), `velocity`
    /// (0x606C) or `torque` (0x6077); none: the mode's own. A position loop
    /// over a drive in velocity mode: `mode = "velocity"`, `feedback =
    /// "position"`.
    #[serde(default)]
    pub feedback: Option<fractune_drivers::can::cia402::Feedback>,
    /// Produce SYNC after each RPDO (off: another master produces it).
    #[serde(default = "default_sync")]
    pub sync: bool,
    /// The node's heartbeat period (ms); a loss is three periods without one.
    #[serde(default = "default_heartbeat_ms")]
    pub heartbeat_ms: u16,
    /// Our heartbeat period (ms; 0: none); the node faults when it stops.
    #[serde(default = "default_master_heartbeat_ms")]
    pub master_heartbeat_ms: u16,
    /// Our node id for that heartbeat.
    #[serde(default = "default_master_node_id")]
    pub master_node_id: u8,
    /// SDO response timeout (ms).
    #[serde(default = "default_sdo_timeout_ms")]
    pub sdo_timeout_ms: f64,
    /// Target = round(output / command_scale).
    pub command_scale: f64,
    /// Measurement = actual · feedback_scale.
    pub feedback_scale: f64,
    /// Bus bit rate, for the bus budget check (none: not checked, e.g. vcan).
    #[serde(default)]
    pub bitrate: Option<u32>,
    /// A model of the plant for the gate (as for Modbus drives).
    #[serde(default)]
    pub model: Option<String>,
    /// The node's EDS or DCF (CiA 306): the configuration is checked
    /// against it before the node is touched (a relative path is taken
    /// from the working directory, as `model` is).
    #[serde(default)]
    pub eds: Option<PathBuf>,
}

impl CanopenConfig {
    /// The configured feedback, else the mode's own actual value.
    pub fn feedback(&self) -> fractune_drivers::can::cia402::Feedback {
        self.feedback.unwrap_or(self.mode.own_feedback())
    }
}

/// `[axis.drive]` of a raw-frame CAN drive.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CanRawConfig {
    /// CAN interface.
    pub interface: String,
    /// Where the command goes.
    pub command: fractune_drivers::can::raw::Field,
    /// Where the measurement comes from.
    pub feedback: fractune_drivers::can::raw::Field,
    /// Value sent while the drive is disabled (default: `safety.safe_output`).
    #[serde(default)]
    pub disabled_command: Option<f64>,
    /// A model of the plant for the gate.
    #[serde(default)]
    pub model: Option<String>,
}

pub(super) fn default_realtime() -> bool {
    true
}

pub(super) fn default_sync() -> bool {
    true
}
pub(super) fn default_heartbeat_ms() -> u16 {
    100
}

pub(super) fn default_master_heartbeat_ms() -> u16 {
    100
}
pub(super) fn default_master_node_id() -> u8 {
    127
}
pub(super) fn default_sdo_timeout_ms() -> f64 {
    500.0
}

/// The drive of an axis, resolved from its config: what [`Backend::open`]
/// starts for the loop.
#[derive(Debug, Clone)]
pub enum Backend {
    /// The simulated drive: this plant, sampled at the loop period.
    Sim {
        /// The simulated plant.
        plant: Plant,
        /// The loop period (s).
        ts: f64,
        /// Noise, dropouts, faults and the output limits.
        options: fractune_drivers::sim::SimOptions,
    },
    /// Modbus TCP or RTU.
    Modbus(LinkSettings),
    /// CiA 402 over CANopen.
    Cia402(fractune_drivers::can::master::Cia402Settings),
    /// Raw CAN frames.
    CanRaw(fractune_drivers::can::raw_drive::RawSettings),
    /// One joint of a simulated arm shared with another axis.
    ArmJoint {
        /// The arm's name (one arm per name in the process).
        arm: String,
        /// The joint (0: inner, 1: outer).
        joint: usize,
        /// How the arm runs; its start pose is both joints' setpoints
        /// (filled in once every axis is read, see [`pair_arm_joints`]).
        settings: fractune_drivers::sim::arm_drive::ArmSettings,
    },
}

/// The plant name of the multilink paper's two-link arm (a live plant
/// shared by the axes of its joints).
pub const ARM_PLANT: &str = "arm2";

impl Backend {
    /// Starts the drive (a backend's I/O thread, or the simulator) and hands
    /// the loop its `Drive`: the loop never sees which backend it is.
    pub fn open(&self) -> Result<Box<dyn fractune_drivers::Drive>, fractune_drivers::DriverError> {
        use fractune_drivers::{can, modbus, sim::SimulatedAxis};
        Ok(match self {
            Backend::Sim { plant, ts, options } => {
                Box::new(SimulatedAxis::new(plant, *ts, *options)?)
            }
            Backend::Modbus(link) => Box::new(modbus::start(link.clone())?),
            Backend::Cia402(link) => Box::new(can::master::start(link.clone())?),
            Backend::CanRaw(link) => Box::new(can::raw_drive::start(link.clone())?),
            Backend::ArmJoint {
                arm,
                joint,
                settings,
            } => Box::new(
                fractune_drivers::sim::arm_drive::ArmCell::shared(arm, *settings)?.joint(*joint)?,
            ),
        })
    }

    /// Whether this is the simulated drive.
    pub fn is_simulated(&self) -> bool {
        matches!(self, Backend::Sim { .. } | Backend::ArmJoint { .. })
    }
}

/// `[axis.drive]` of a Modbus drive and its register map.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModbusConfig {
    /// TCP: `host:port` of the drive.
    #[serde(default)]
    pub address: Option<String>,
    /// RTU: the serial device.
    #[serde(default)]
    pub port: Option<PathBuf>,
    /// RTU: baud rate (8N1).
    #[serde(default)]
    pub baud: Option<u32>,
    /// Modbus unit id.
    #[serde(default = "default_unit_id")]
    pub unit_id: u8,
    /// Per-request timeout (ms).
    #[serde(default = "default_timeout_ms")]
    pub timeout_ms: f64,
    /// Read the feedback every this many ticks.
    #[serde(default = "default_feedback_every")]
    pub feedback_every: u32,
    /// Where the measurement is.
    pub feedback: Register,
    /// Where the command goes.
    pub command: Register,
    /// The drive's status word and its fault bits.
    #[serde(default)]
    pub status: Option<StatusConfig>,
    /// Coil that switches the power stage.
    #[serde(default)]
    pub enable_coil: Option<u16>,
    /// A model of the plant behind the drive (built-in name or plant file):
    /// the gate checks designs on it. None: only what the experiment itself
    /// shows (a one-point design then needs `apply.allow_unknown_gm`).
    #[serde(default)]
    pub model: Option<String>,
}

/// `[axis.drive.status]`.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StatusConfig {
    /// Table (`input` or `holding`).
    pub table: Table,
    /// Address.
    pub address: u16,
    /// `u16` or `u32` (word order high first).
    #[serde(rename = "type", default = "u16_type")]
    pub kind: ValueType,
    /// Bits that mean "fault".
    pub fault_mask: u32,
}

pub(super) fn default_unit_id() -> u8 {
    1
}
pub(super) fn default_feedback_every() -> u32 {
    1
}
pub(super) fn default_timeout_ms() -> f64 {
    20.0
}
pub(super) fn u16_type() -> ValueType {
    ValueType::U16
}

pub(super) fn default_seed() -> u64 {
    1
}

impl DriveConfig {
    /// The model a real drive names (`model`), none for the simulator.
    pub fn model_name(&self) -> Option<&str> {
        match self {
            DriveConfig::Sim { .. } => None,
            DriveConfig::ModbusTcp(m) | DriveConfig::ModbusRtu(m) => m.model.as_deref(),
            DriveConfig::Canopen(c) => c.model.as_deref(),
            DriveConfig::CanRaw(c) => c.model.as_deref(),
        }
    }

    /// Checks `[axis.drive]` of axis `a` and resolves it: the plant the gate
    /// checks on (`Some(None)`: none known; `None`: refused) and the backend
    /// that opens the drive (`None`: refused). A CiA 402 axis with a bit
    /// rate adds its bus load to `bus_loads` for the whole-bus check.
    pub(super) fn resolve(
        &self,
        a: &AxisConfig,
        bad: &mut Bad,
        warnings: &mut Vec<String>,
        bus_loads: &mut Vec<BusLoad>,
    ) -> (Option<Option<Plant>>, Option<Backend>) {
        match self {
            DriveConfig::Sim { plant, joint, .. } if plant == ARM_PLANT || joint.is_some() => {
                arm_joint(self, a, bad)
            }
            &DriveConfig::Sim {
                ref plant,
                dropout_s,
                fault_s,
                noise_sigma,
                seed,
                ..
            } => {
                for (key, w) in [("drive.dropout_s", &dropout_s), ("drive.fault_s", &fault_s)] {
                    if let Some([start, duration]) = w
                        && !(start.is_finite()
                            && *start >= 0.0
                            && duration.is_finite()
                            && *duration > 0.0)
                    {
                        bad(
                            key,
                            format!(
                                "[{start}, {duration}] must be [start ≥ 0, duration > 0] seconds"
                            ),
                        );
                    }
                }
                if !(noise_sigma.is_finite() && noise_sigma >= 0.0) {
                    bad(
                        "drive.noise_sigma",
                        format!("{noise_sigma} must be finite and ≥ 0"),
                    );
                }
                match config_plant(plant) {
                    Ok(p) => {
                        let options = fractune_drivers::sim::SimOptions {
                            noise_sigma,
                            seed,
                            u_min: a.output_min,
                            u_max: a.output_max,
                            dropout: dropout_s.map(window),
                            fault: fault_s.map(window),
                            ..fractune_drivers::sim::SimOptions::default()
                        };
                        let ts = 1.0 / a.rate_hz;
                        let sim = Backend::Sim {
                            plant: p.clone(),
                            ts,
                            options,
                        };
                        (Some(Some(p)), Some(sim))
                    }
                    Err(e) => {
                        bad("drive.plant", e.to_string());
                        (None, None)
                    }
                }
            }
            DriveConfig::ModbusTcp(m) | DriveConfig::ModbusRtu(m) => {
                let tcp = matches!(self, DriveConfig::ModbusTcp(_));
                let model = load_model(m.model.as_deref(), a.setpoint, bad);
                let link = modbus_link(m, tcp, a, bad, warnings);
                (model, link.map(Backend::Modbus))
            }
            DriveConfig::Canopen(c) => {
                let model = load_model(c.model.as_deref(), a.setpoint, bad);
                let link = canopen_link(c, a, bad);
                if let (Some(l), true) = (&link, rate_ok(a)) {
                    bus_loads.push(BusLoad::of(l, c.bitrate, a));
                }
                (model, link.map(Backend::Cia402))
            }
            DriveConfig::CanRaw(c) => {
                let model = load_model(c.model.as_deref(), a.setpoint, bad);
                // Sent whenever the drive is disabled: it must be a command
                // the axis could send itself.
                if let Some(d) = c.disabled_command
                    && !(d.is_finite() && d >= a.output_min && d <= a.output_max)
                {
                    bad(
                        "drive.disabled_command",
                        format!(
                            "{d} is outside [output_min, output_max] = [{}, {}]",
                            a.output_min, a.output_max
                        ),
                    );
                }
                let settings = fractune_drivers::can::raw_drive::RawSettings {
                    interface: c.interface.clone(),
                    command: c.command,
                    feedback: c.feedback,
                    disabled_command: c.disabled_command.unwrap_or(a.safety.safe_output),
                    period: loop_period(a),
                };
                let link = match settings.validate() {
                    Ok(()) => Some(Backend::CanRaw(settings)),
                    Err(e) => {
                        bad("drive", e.to_string());
                        None
                    }
                };
                (model, link)
            }
        }
    }
}

impl DriveConfig {
    /// The drive's identity, as a stored controller records what it was
    /// checked for: `sim`, `modbus-tcp 127.0.0.1:5020 unit 1`, `modbus-rtu
    /// /dev/ttyUSB0 unit 3`, `canopen can0 node 5`, `can-raw can0 id 0x201`.
    pub fn identity(&self) -> String {
        match self {
            DriveConfig::Sim {
                plant,
                joint: Some(j),
                arm,
                ..
            } if plant == ARM_PLANT => format!(
                "sim arm {} joint {j}",
                arm.as_deref().unwrap_or(DEFAULT_ARM)
            ),
            DriveConfig::Sim { .. } => "sim".into(),
            DriveConfig::ModbusTcp(m) => format!(
                "modbus-tcp {} unit {}",
                m.address.as_deref().unwrap_or("?"),
                m.unit_id
            ),
            DriveConfig::ModbusRtu(m) => format!(
                "modbus-rtu {} unit {}",
                m.port.as_deref().unwrap_or(Path::new("?")).display(),
                m.unit_id
            ),
            // A feedback other than the mode's own is another loop: a
            // controller checked for one is not for the other.
            DriveConfig::Canopen(c) if c.feedback() != c.mode.own_feedback() => format!(
                "canopen {} node {} ({})",
                c.interface,
                c.node_id,
                c.mode.structure(c.feedback())
            ),
            DriveConfig::Canopen(c) => format!("canopen {} node {}", c.interface, c.node_id),
            DriveConfig::CanRaw(c) => format!(
                "can-raw {} id {:#x}{}",
                c.interface,
                c.command.id,
                if c.command.extended { " (29-bit)" } else { "" }
            ),
        }
    }

    /// The control structure of a CiA 402 drive in words, with the objects
    /// its PDOs carry: `canopen can0 node 5: position loop over cyclic
    /// synchronous velocity: RPDO1 0x6040 + 0x60ff, TPDO1 0x6041 + 0x6064`
    /// (`None`: another kind).
    pub fn structure(&self) -> Option<String> {
        let DriveConfig::Canopen(c) = self else {
            return None;
        };
        use fractune_drivers::can::pdo;
        let feedback = c.feedback();
        Some(format!(
            "canopen {} node {}: {}: RPDO1 0x6040 + {:#06x}, TPDO1 0x6041 + {:#06x}",
            c.interface,
            c.node_id,
            c.mode.structure(feedback),
            pdo::target_of(c.mode).object.index,
            pdo::actual(feedback).object.index
        ))
    }

    /// What this drive takes for itself and no other axis may take too: a
    /// Modbus unit's command registers and enable coil, a CANopen node's
    /// COB-IDs on its interface, a raw command frame id. Each claim is a
    /// phrase naming the resource (`modbus-tcp 127.0.0.1:5020 unit 1 holding
    /// register 100`).
    pub fn claims(&self) -> Vec<String> {
        match self {
            DriveConfig::Sim {
                plant,
                joint: Some(j),
                arm,
                ..
            } if plant == ARM_PLANT => vec![format!(
                "joint {j} of arm `{}`",
                arm.as_deref().unwrap_or(DEFAULT_ARM)
            )],
            DriveConfig::Sim { .. } => Vec::new(),
            DriveConfig::ModbusTcp(m) | DriveConfig::ModbusRtu(m) => {
                let unit = match self {
                    DriveConfig::ModbusTcp(_) => {
                        // One endpoint however it is spelt (`localhost:502`, `127.0.0.1:502`).
                        let address = m.address.as_deref().unwrap_or("?");
                        let resolved = std::net::ToSocketAddrs::to_socket_addrs(address)
                            .ok()
                            .and_then(|mut it| it.next())
                            .map_or(address.to_string(), |a| a.to_string());
                        format!("modbus-tcp {resolved} unit {}", m.unit_id)
                    }
                    _ => {
                        let port = m.port.clone().unwrap_or_default();
                        let port = std::fs::canonicalize(&port).unwrap_or(port);
                        format!("modbus-rtu {} unit {}", port.display(), m.unit_id)
                    }
                };
                let table = match m.command.table {
                    Table::Holding => "holding",
                    Table::Input => "input",
                };
                let mut claims: Vec<String> = (0..m.command.words())
                    .map(|w| {
                        format!(
                            "{unit} {table} register {}",
                            u32::from(m.command.address) + u32::from(w)
                        )
                    })
                    .collect();
                claims.extend(m.enable_coil.map(|c| format!("{unit} enable coil {c}")));
                claims
            }
            DriveConfig::Canopen(c) => vec![format!("CAN {} node {}", c.interface, c.node_id)]
                .into_iter()
                .chain(
                    // The node's predefined COB-IDs (CiA 301): an RPDO1 or SDO
                    // request on one of them reaches this node.
                    [0x200u32, 0x600].map(|base| {
                        format!(
                            "CAN {} frame id {:#x}",
                            c.interface,
                            base + u32::from(c.node_id)
                        )
                    }),
                )
                .collect(),
            DriveConfig::CanRaw(c) => vec![format!(
                "CAN {} frame id {:#x}{}",
                c.interface,
                c.command.id,
                if c.command.extended { " (29-bit)" } else { "" }
            )],
        }
    }
}

/// One axis per drive: two axes whose drives claim one resource (see
/// [`DriveConfig::claims`]) are refused, naming both and the resource.
pub(super) fn check_drive_claims(
    axes: &[AxisConfig],
    text: &str,
    source: &str,
    errors: &mut Vec<String>,
) {
    let claims: Vec<Vec<String>> = axes.iter().map(|a| a.drive.claims()).collect();
    for (j, b) in axes.iter().enumerate() {
        let first_shared = (0..j).find_map(|i| {
            claims[j]
                .iter()
                .find(|c| claims[i].contains(c))
                .map(|c| (i, c))
        });
        if let Some((i, claim)) = first_shared {
            let at = locate(text, j, "kind").map_or(String::new(), |(l, c)| format!("{l}:{c}:"));
            errors.push(format!(
                "{source}:{at} axis[{j}].drive: axis `{}` and axis `{}` both drive {claim}: one drive (node, unit and register, frame id) per axis",
                axes[i].name, b.name
            ));
        }
    }
}

/// Whether the axis's rate is in its range (else the axis's own check
/// reports it, and the checks that depend on it are left out).
fn rate_ok(a: &AxisConfig) -> bool {
    (0.1..=20_000.0).contains(&a.rate_hz)
}

/// The axis's loop period; a rate outside its range (reported by the axis's
/// own check, which then drops the axis) gives a placeholder of 1 s, so that
/// the drive's keys are still checked and nothing panics.
fn loop_period(a: &AxisConfig) -> std::time::Duration {
    if rate_ok(a) {
        std::time::Duration::from_secs_f64(1.0 / a.rate_hz)
    } else {
        std::time::Duration::from_secs(1)
    }
}

/// A `[start_s, duration_s]` key as the simulator's window.
fn window([start_s, duration_s]: [f64; 2]) -> fractune_drivers::sim::Window {
    fractune_drivers::sim::Window {
        start_s,
        duration_s,
    }
}

/// A real drive's optional model: `Some(model)` or `None` on an error.
/// `arm2:1` / `arm2:2`: the drive moves that joint of the multilink
/// paper's arm (served e.g. by `fractune sim-drive --plant arm2`), its
/// model the joint linearised at the axis's `setpoint` ([`joint_model`]).
pub(super) fn load_model(
    name: Option<&str>,
    setpoint: f64,
    bad: &mut dyn FnMut(&str, String),
) -> Option<Option<Plant>> {
    if let Some(joint) = name.and_then(arm_model) {
        let p = fractune_drivers::sim::arm::ArmParameters::default();
        return match joint.and_then(|j| joint_model(&p, j, setpoint).map_err(|e| e.to_string())) {
            Ok(m) => Some(Some(m)),
            Err(e) => {
                bad("drive.model", e);
                None
            }
        };
    }
    match name.map(config_plant) {
        None => Some(None),
        Some(Ok(p)) => Some(Some(p)),
        Some(Err(e)) => {
            bad("drive.model", e.to_string());
            None
        }
    }
}

/// The master settings of a CiA 402 drive.
pub(super) fn canopen_link(
    c: &CanopenConfig,
    a: &AxisConfig,
    bad: &mut dyn FnMut(&str, String),
) -> Option<fractune_drivers::can::master::Cia402Settings> {
    if !(c.sdo_timeout_ms > 0.0 && c.sdo_timeout_ms <= 60_000.0) {
        bad(
            "drive.sdo_timeout_ms",
            format!(
                "{} must be in (0, 60000] ms",
                fractune_tuning::error::Compact(c.sdo_timeout_ms)
            ),
        );
        return None;
    }
    if f64::from(c.heartbeat_ms) * 3.0 > 10.0 * a.safety.comm_timeout_ms {
        bad(
            "drive.heartbeat_ms",
            format!(
                "a heartbeat every {} ms is noticed lost only after {} ms, far beyond \
                 safety.comm_timeout_ms {}",
                c.heartbeat_ms,
                3 * u32::from(c.heartbeat_ms),
                a.safety.comm_timeout_ms
            ),
        );
    }
    // The target object's CiA 402 type must hold every output the loop may
    // command (a torque is INTEGER16: ±32 767 counts of command_scale).
    let target = fractune_drivers::can::pdo::target_of(c.mode);
    let (lo, hi) = target.range();
    let span = [a.output_min, a.output_max].map(|u| (u / c.command_scale).round());
    if c.command_scale.is_finite()
        && c.command_scale != 0.0
        && span.iter().any(|&r| !(r >= lo as f64 && r <= hi as f64))
    {
        bad(
            "drive.command_scale",
            format!(
                "output [{}, {}] / command_scale {} is [{}, {}] counts: beyond the {}-bit target object {:#06x} ([{lo}, {hi}]); raise command_scale",
                a.output_min,
                a.output_max,
                c.command_scale,
                span[0].min(span[1]),
                span[0].max(span[1]),
                target.bits,
                target.object.index
            ),
        );
    }
    let feedback = c.feedback();
    if !c.mode.admits(feedback) {
        bad(
            "drive.feedback",
            format!(
                "\"{}\" under mode = \"{}\" closes no loop the drive leaves open: \
                 position mode takes position feedback, velocity mode position or \
                 velocity, torque mode any",
                feedback.name(),
                c.mode.name()
            ),
        );
        return None;
    }
    if let Some(path) = &c.eds {
        check_eds(path, c, a, feedback, bad);
    }
    let s = fractune_drivers::can::master::Cia402Settings {
        interface: c.interface.clone(),
        node: c.node_id,
        mode: c.mode,
        feedback,
        sync: c.sync,
        period: loop_period(a),
        heartbeat_ms: c.heartbeat_ms,
        master_heartbeat_ms: c.master_heartbeat_ms,
        master_node: c.master_node_id,
        sdo_timeout: std::time::Duration::from_secs_f64(c.sdo_timeout_ms * 1e-3),
        command_scale: c.command_scale,
        feedback_scale: c.feedback_scale,
    };
    match s.validate() {
        Ok(()) => Some(s),
        Err(e) => {
            bad("drive", e.to_string());
            None
        }
    }
}

/// Checks a CiA 402 axis against its node's EDS: each refusal is reported
/// as `drive.eds` with the file, its line and the object.
fn check_eds(
    path: &Path,
    c: &CanopenConfig,
    a: &AxisConfig,
    feedback: fractune_drivers::can::cia402::Feedback,
    bad: &mut dyn FnMut(&str, String),
) {
    use fractune_drivers::can::eds::{Demand, Eds};
    let text = match crate::inputs::read_text(path, crate::inputs::Limit::Config) {
        Ok(t) => t,
        Err(e) => return bad("drive.eds", format!("{e:#}")),
    };
    let eds = match Eds::parse(&text, &path.display().to_string()) {
        Ok(e) => e,
        Err(e) => return bad("drive.eds", e.to_string()),
    };
    let counts = [a.output_min, a.output_max].map(|u| (u / c.command_scale).round());
    let demand = Demand {
        node: c.node_id,
        mode: c.mode,
        feedback,
        target_counts: (counts[0].min(counts[1]), counts[0].max(counts[1])),
        master_heartbeat: c.master_heartbeat_ms > 0,
    };
    for r in eds.check(&demand) {
        let line = r.line.map_or(String::new(), |l| format!("{l}:"));
        let object = r
            .object
            .map_or(String::new(), |o| format!(" object {o:#06x}:"));
        bad(
            "drive.eds",
            format!("{}:{line}{object} {}", path.display(), r.reason),
        );
    }
}

/// Bits on the wire of a classic data frame with `bytes` of data: 47 of
/// frame overhead (11-bit id) and the data, plus ~20 % worst-case stuffing.
pub(super) fn frame_bits(bytes: u32) -> f64 {
    f64::from(47 + 8 * bytes) * 1.2
}

/// One CiA 402 axis's share of its CAN bus, for the whole-bus budget.
#[derive(Debug, Clone, PartialEq)]
pub struct BusLoad {
    /// The CAN interface.
    pub interface: String,
    /// Its configured bit rate (bit/s; none: not checked, e.g. vcan).
    pub bitrate: Option<u32>,
    /// The axis's loop rate (Hz): one RPDO and TPDO per tick.
    pub rate_hz: f64,
    /// The axis.
    pub axis: String,
    /// Its node.
    pub node: u8,
    /// Bytes of its RPDO1 and TPDO1 (controlword / statusword and the
    /// mapped object at its CiA 402 size).
    pub pdo_bytes: [u32; 2],
    /// Whether its master takes part in the bus's SYNC.
    pub sync: bool,
    /// The node's heartbeat period (ms).
    pub heartbeat_ms: u16,
    /// Our heartbeat for it: node id and period (ms).
    pub master_heartbeat: Option<(u8, u16)>,
}

impl BusLoad {
    fn of(
        s: &fractune_drivers::can::master::Cia402Settings,
        bitrate: Option<u32>,
        a: &AxisConfig,
    ) -> Self {
        use fractune_drivers::can::pdo;
        let bytes = |entries: &[pdo::Entry]| pdo::length(entries) as u32;
        BusLoad {
            interface: s.interface.clone(),
            bitrate,
            rate_hz: a.rate_hz,
            axis: a.name.clone(),
            node: s.node,
            pdo_bytes: [
                bytes(&[pdo::CONTROLWORD, pdo::target_of(s.mode)]),
                bytes(&[pdo::STATUSWORD, pdo::actual(s.feedback)]),
            ],
            sync: s.sync,
            heartbeat_ms: s.heartbeat_ms,
            master_heartbeat: (s.master_heartbeat_ms > 0)
                .then_some((s.master_node, s.master_heartbeat_ms)),
        }
    }
}

/// The bus budget of the CiA 402 axes sharing an interface: per period one
/// SYNC for the bus (not one per axis), each node's RPDO and TPDO at their
/// mapped sizes, each node's heartbeat and one master heartbeat per id.
/// Above the bit rate is an error, above 70 % a warning (EMCY and SDO need
/// the rest); every bus gets a line in `summaries` (`check-config` prints
/// them). The axes that share a bus's SYNC must share its period, and one
/// master node id must beat at one period.
pub(super) fn check_bus_loads(
    loads: &[BusLoad],
    source: &str,
    errors: &mut Vec<String>,
    warnings: &mut Vec<String>,
    summaries: &mut Vec<String>,
) {
    let mut interfaces: Vec<&str> = loads.iter().map(|l| l.interface.as_str()).collect();
    interfaces.sort_unstable();
    interfaces.dedup();
    for iface in interfaces {
        let on: Vec<_> = loads.iter().filter(|l| l.interface == iface).collect();
        let names = |ls: &[&BusLoad], rate: bool| {
            ls.iter()
                .map(|l| {
                    if rate {
                        format!("{} ({} Hz)", l.axis, l.rate_hz)
                    } else {
                        format!("{} (node {})", l.axis, l.node)
                    }
                })
                .collect::<Vec<_>>()
                .join(", ")
        };
        let synced: Vec<_> = on.iter().copied().filter(|l| l.sync).collect();
        if synced.iter().any(|l| l.rate_hz != synced[0].rate_hz) {
            errors.push(format!(
                "{source}: CAN {iface}: axes {} share the bus's one SYNC per period and must \
                 share its rate_hz",
                names(&synced, true)
            ));
        }
        let mut masters: Vec<(u8, u16)> = on.iter().filter_map(|l| l.master_heartbeat).collect();
        masters.sort_unstable();
        masters.dedup();
        for w in masters.windows(2) {
            if w[0].0 == w[1].0 {
                errors.push(format!(
                    "{source}: CAN {iface}: master node {} beats every {} ms for some axes and \
                     every {} ms for others: one heartbeat producer has one period \
                     (master_heartbeat_ms)",
                    w[0].0, w[0].1, w[1].1
                ));
            }
        }
        let sync_hz = synced.iter().map(|l| l.rate_hz).fold(0.0, f64::max);
        let pdo_bits: f64 = on
            .iter()
            .map(|l| l.rate_hz * l.pdo_bytes.iter().map(|&b| frame_bits(b)).sum::<f64>())
            .sum();
        let beats: f64 = on
            .iter()
            .map(|l| 1e3 / f64::from(l.heartbeat_ms.max(1)))
            .chain(masters.iter().map(|&(_, ms)| 1e3 / f64::from(ms.max(1))))
            .sum();
        let bits_per_s = pdo_bits + sync_hz * frame_bits(0) + beats * frame_bits(1);
        let per_period = format!(
            "per period {} SYNC, {n} RPDO, {n} TPDO",
            if synced.is_empty() { 0 } else { 1 },
            n = on.len()
        );
        let bitrate = on.iter().filter_map(|l| l.bitrate).min();
        let Some(bitrate) = bitrate else {
            summaries.push(format!(
                "CAN {iface}: axes {}: {per_period}, {:.0} kbit/s with heartbeats (no bitrate \
                 set: the budget is not checked)",
                names(&on, false),
                bits_per_s / 1e3
            ));
            continue;
        };
        let share = bits_per_s / f64::from(bitrate.max(1));
        let text = format!(
            "CAN {iface} at {bitrate} bit/s: axes {}: {per_period}, {:.0} kbit/s of cyclic \
             frames with heartbeats ({:.0} %)",
            names(&on, false),
            bits_per_s / 1e3,
            share * 100.0
        );
        if share > 1.0 {
            errors.push(format!(
                "{source}: {text}: lower rate_hz or spread the axes over buses"
            ));
        } else if share > 0.7 {
            warnings.push(text.clone());
        }
        summaries.push(text);
    }
}

/// The link settings of a Modbus drive, every problem reported through
/// `bad`; an RTU line that cannot carry one period's exchanges in the period
/// is an error with the figures, one above 60 % a warning.
pub(super) fn modbus_link(
    m: &ModbusConfig,
    tcp: bool,
    a: &AxisConfig,
    bad: &mut dyn FnMut(&str, String),
    warnings: &mut Vec<String>,
) -> Option<LinkSettings> {
    let transport = if tcp {
        if m.port.is_some() || m.baud.is_some() {
            bad(
                "drive.port",
                "port and baud belong to kind = \"modbus-rtu\"".into(),
            );
        }
        let Some(address) = &m.address else {
            bad(
                "drive.address",
                "a modbus-tcp drive needs address = \"host:port\"".into(),
            );
            return None;
        };
        match std::net::ToSocketAddrs::to_socket_addrs(address.as_str()).map(|mut it| it.next()) {
            Ok(Some(sa)) => Transport::Tcp(sa),
            Ok(None) | Err(_) => {
                bad("drive.address", format!("`{address}` is not a host:port"));
                return None;
            }
        }
    } else {
        if m.address.is_some() {
            bad(
                "drive.address",
                "address belongs to kind = \"modbus-tcp\"".into(),
            );
        }
        let (Some(port), Some(baud)) = (&m.port, m.baud) else {
            bad(
                "drive.port",
                "a modbus-rtu drive needs port and baud".into(),
            );
            return None;
        };
        // The port may appear later (a USB adapter plugged in): a warning
        // here; `run` refuses to start while it cannot be opened.
        match crate::inputs::presence(port) {
            crate::inputs::Presence::Present => {
                use std::os::unix::fs::FileTypeExt as _;
                if std::fs::metadata(port).is_ok_and(|m| !m.file_type().is_char_device()) {
                    bad(
                        "drive.port",
                        format!("{} is not a serial device", port.display()),
                    );
                }
            }
            _ => warnings.push(format!(
                "axis `{}`: drive.port {} does not exist now: `fractune run` will not start until it does (plug the adapter in, or give its device: ls /dev/serial/by-id/)",
                a.name,
                port.display()
            )),
        }
        Transport::Rtu {
            path: port.clone(),
            baud,
        }
    };
    if !(m.timeout_ms > 0.0 && m.timeout_ms <= 10_000.0) {
        bad(
            "drive.timeout_ms",
            format!(
                "{} must be in (0, 10000] ms",
                fractune_tuning::error::Compact(m.timeout_ms)
            ),
        );
        return None;
    }
    let period_ms = 1e3 / a.rate_hz;
    let feedback_period_ms = period_ms * f64::from(m.feedback_every.max(1));
    if rate_ok(a) && feedback_period_ms >= a.safety.comm_timeout_ms {
        bad(
            "feedback_every",
            format!(
                "feedback every {} ticks ({feedback_period_ms:.1} ms) is not faster than \
                 safety.comm_timeout_ms {}",
                m.feedback_every, a.safety.comm_timeout_ms
            ),
        );
    }
    let settings = LinkSettings {
        transport,
        unit_id: m.unit_id,
        period: loop_period(a),
        timeout: std::time::Duration::from_secs_f64(m.timeout_ms * 1e-3),
        feedback_every: m.feedback_every,
        feedback: m.feedback,
        command: m.command,
        status: m.status.map(|st| StatusWord {
            register: Register {
                table: st.table,
                address: st.address,
                kind: st.kind,
                word_order: Default::default(),
                scale: 1.0,
                offset: 0.0,
            },
            fault_mask: st.fault_mask,
        }),
        enable_coil: m.enable_coil,
    };
    if let Err(e) = settings.validate() {
        bad("drive", e.to_string());
        return None;
    }
    if let (Transport::Rtu { baud, .. }, true) = (&settings.transport, rate_ok(a)) {
        let baud = *baud;
        let need =
            fractune_drivers::modbus::line_budget::period_line_time(&settings, baud).as_secs_f64();
        let share = need * a.rate_hz;
        let max_hz = 1.0 / need;
        if share > 1.0 {
            bad(
                "rate_hz",
                format!(
                    "{} Hz needs {:.2} ms of RTU line time per tick at {baud} baud but a tick \
                     is {period_ms:.2} ms: at most {max_hz:.0} Hz at this baud (or raise baud, \
                     or read the feedback less often with feedback_every)",
                    a.rate_hz,
                    need * 1e3
                ),
            );
        } else if share > 0.6 {
            warnings.push(format!(
                "axis `{}`: the RTU line at {baud} baud is {:.0} % busy at {} Hz ({:.2} of \
                 {period_ms:.2} ms per tick, drive turnaround not counted)",
                a.name,
                share * 100.0,
                a.rate_hz,
                need * 1e3
            ));
        }
    }
    Some(settings)
}

/// The arm of `[axis.drive]` without an `arm` key.
pub const DEFAULT_ARM: &str = "arm";

/// `[axis.drive] kind = "sim", plant = "arm2", joint = 1 | 2`: one joint of
/// the multilink paper's arm. The gate's model is the joint linearised at
/// its configured setpoint with the other joint held (eq. 12-13:
/// `1 / (D_kk s² + c_k s + ∂G_k/∂β_k)`); the start pose is filled in by
/// [`pair_arm_joints`] once every axis is read.
fn arm_joint(
    drive: &DriveConfig,
    a: &AxisConfig,
    bad: &mut Bad,
) -> (Option<Option<Plant>>, Option<Backend>) {
    let DriveConfig::Sim {
        plant,
        joint,
        arm,
        noise_sigma,
        seed,
        dropout_s,
        fault_s,
    } = drive
    else {
        return (None, None);
    };
    let mut ok = true;
    if plant != ARM_PLANT {
        bad(
            "drive.joint",
            format!("only the `{ARM_PLANT}` plant has joints, not `{plant}`"),
        );
        return (None, None);
    }
    let joint = match joint {
        Some(j @ (1 | 2)) => usize::from(*j) - 1,
        Some(j) => {
            bad("drive.joint", format!("{j}: the arm has joints 1 and 2"));
            return (None, None);
        }
        None => {
            bad(
                "drive.joint",
                format!("required with plant = \"{ARM_PLANT}\": 1 (inner link) or 2 (outer)"),
            );
            return (None, None);
        }
    };
    for (key, w) in [("drive.dropout_s", dropout_s), ("drive.fault_s", fault_s)] {
        if w.is_some() {
            bad(key, format!("not simulated on the `{ARM_PLANT}` plant"));
            ok = false;
        }
    }
    if !(noise_sigma.is_finite() && *noise_sigma >= 0.0) {
        bad(
            "drive.noise_sigma",
            format!("{noise_sigma} must be finite and ≥ 0"),
        );
        ok = false;
    }
    for (key, v) in [
        ("setpoint_min", a.setpoint_min),
        ("setpoint_max", a.setpoint_max),
    ] {
        if v.is_none() {
            bad(
                key,
                "required for an arm joint: its joint limits (rad, absolute angle)".into(),
            );
            ok = false;
        }
    }
    if let Some(name) = arm
        && let Some(why) = crate::ipc::invalid_name(name, 32)
    {
        bad("drive.arm", format!("`{name}` {why}"));
        ok = false;
    }
    let p = fractune_drivers::sim::arm::ArmParameters::default();
    let model = joint_model(&p, joint, a.setpoint);
    let model = match model {
        Ok(m) => m,
        Err(e) => {
            bad(
                "setpoint",
                format!("the joint linearised at {} rad: {e}", a.setpoint),
            );
            return (None, None);
        }
    };
    if !ok {
        return (None, None);
    }
    let settings = fractune_drivers::sim::arm_drive::ArmSettings {
        parameters: p,
        start: [a.setpoint; 2],
        period: loop_period(a).as_secs_f64(),
        noise_sigma: *noise_sigma,
        seed: *seed,
    };
    let backend = Backend::ArmJoint {
        arm: arm.clone().unwrap_or_else(|| DEFAULT_ARM.into()),
        joint,
        settings,
    };
    (Some(Some(model)), Some(backend))
}

/// `arm2:N` as a drive's model: `Some(Ok(joint index))`, `Some(Err)` for
/// another joint, `None` for any other model name.
pub fn arm_model(name: &str) -> Option<Result<usize, String>> {
    let rest = name.strip_prefix(ARM_PLANT)?.strip_prefix(':')?;
    Some(match rest {
        "1" => Ok(0),
        "2" => Ok(1),
        _ => Err(format!(
            "`{name}`: the arm has joints {ARM_PLANT}:1 (inner link) and {ARM_PLANT}:2 (outer)"
        )),
    })
}

/// Joint `joint` of the arm linearised at angle `beta` with the other joint
/// held: `1 / (D_kk s² + c_k s + ∂G_k/∂β_k)` (eq. 13a, 13c).
pub fn joint_model(
    p: &fractune_drivers::sim::arm::ArmParameters,
    joint: usize,
    beta: f64,
) -> Result<Plant, fractune_tuning::TuningError> {
    let d = p.inertia([beta; 2])[joint][joint];
    let k = p.gravity_stiffness([beta; 2])[joint];
    Plant::tf(&[1.0], &[d, p.damping[joint], k], 0.0)
}

/// Pairs the joints of each simulated arm: one axis per joint (the claims
/// check refuses two), both at one rate; the arm starts at rest at both
/// joints' setpoints (a joint on no axis stays braked at the paper's start
/// pose, with a warning).
pub(super) fn pair_arm_joints(
    ready: &mut [ReadyAxis],
    text: &str,
    source: &str,
    errors: &mut Vec<String>,
    warnings: &mut Vec<String>,
    index_of: &dyn Fn(&str) -> usize,
) {
    use std::collections::BTreeMap;
    let mut arms: BTreeMap<String, Vec<usize>> = BTreeMap::new();
    for (i, r) in ready.iter().enumerate() {
        if let Backend::ArmJoint { arm, .. } = &r.backend {
            arms.entry(arm.clone()).or_default().push(i);
        }
    }
    let p = fractune_drivers::sim::arm::ArmParameters::default();
    let paper_start = p.inverse([0.5, 0.32], 1.0).unwrap_or([0.0; 2]);
    for (arm, members) in arms {
        let mut start = paper_start;
        let mut rate: Option<(f64, &str)> = None;
        for &i in &members {
            let r = &ready[i];
            if let Backend::ArmJoint { joint, .. } = r.backend {
                start[joint] = r.config.setpoint;
            }
            match rate {
                Some((hz, first)) if hz != r.config.rate_hz => {
                    let at = locate(text, index_of(&r.config.name), "rate_hz")
                        .map_or(String::new(), |(l, c)| format!("{l}:{c}:"));
                    errors.push(format!(
                        "{source}:{at} axis[{}].rate_hz: {} Hz, but axis `{first}` drives arm `{arm}` at {hz} Hz: the joints of one arm run at one rate",
                        index_of(&r.config.name),
                        r.config.rate_hz
                    ));
                }
                Some(_) => {}
                None => rate = Some((r.config.rate_hz, &r.config.name)),
            }
        }
        if members.len() == 1 {
            let r = &ready[members[0]];
            warnings.push(format!(
                "arm `{arm}`: only axis `{}` drives a joint; the other stays braked at {:.4} rad",
                r.config.name,
                match r.backend {
                    Backend::ArmJoint { joint, .. } => start[1 - joint],
                    _ => 0.0,
                }
            ));
        }
        for &i in &members {
            if let Backend::ArmJoint { settings, .. } = &mut ready[i].backend {
                settings.start = start;
            }
        }
    }
}
