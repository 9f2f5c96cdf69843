//! The daemon's configuration: strict TOML (unknown keys are errors, units in
//! key names), parsed, then validated as a whole so that `check-config`
//! reports every problem with file, line, column and key path.

use crate::files::{config_plant, line_col, parse_toml};
use anyhow::{Result, anyhow};
use fractune_drivers::modbus::{LinkSettings, Register, StatusWord, Table, Transport, ValueType};
use fractune_tuning::discrete::auto::{self};
use fractune_tuning::discrete::{DiscreteCoefficients, Discretization};
use fractune_tuning::{Controller, Plant};
use serde::Deserialize;
use std::path::PathBuf;

/// The default configuration (two axes on the simulator), used without `--config`.
pub const DEFAULT_CONFIG: &str = include_str!("../../configs/sim.toml");

/// The whole file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Daemon-wide settings.
    #[serde(default)]
    pub daemon: DaemonConfig,
    /// One entry per axis.
    pub axis: Vec<AxisConfig>,
}

/// `[daemon]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DaemonConfig {
    /// Where applied controllers and reports live.
    #[serde(default = "default_state_dir")]
    pub state_dir: PathBuf,
    /// Prefix of the IPC service names.
    #[serde(default = "default_prefix")]
    pub ipc_prefix: String,
    /// `text` or `json` logs.
    #[serde(default)]
    pub log_format: LogFormat,
    /// Run the loop threads under SCHED_FIFO (on by default: a loaded cell
    /// controller misses deadlines under normal scheduling). Where the OS
    /// refuses it (no CAP_SYS_NICE / RLIMIT_RTPRIO) the loops run with normal
    /// scheduling after one warning; `false` turns it off.
    #[serde(default = "yes")]
    pub realtime: bool,
    /// SCHED_FIFO priority of the loop threads (1-99; default 80).
    #[serde(default)]
    pub realtime_priority: Option<i32>,
    /// Lock the daemon's memory (`mlockall`) so a tick never page-faults.
    #[serde(default)]
    pub lock_memory: bool,
    /// Retune stages kept per axis (older ones are pruned; the staged one and
    /// the running controller's are always kept).
    #[serde(default = "twenty")]
    pub keep_stages: usize,
    /// Serve OpenMetrics for Prometheus on this `host:port` (off when absent;
    /// `127.0.0.1:9464` is the usual choice).
    #[serde(default)]
    pub metrics_listen: Option<String>,
    /// `metrics_listen` resolved by [`load`] (or set by `run --metrics`).
    #[serde(skip)]
    pub metrics_addr: Option<std::net::SocketAddr>,
}

impl Default for DaemonConfig {
    fn default() -> Self {
        DaemonConfig {
            state_dir: default_state_dir(),
            ipc_prefix: default_prefix(),
            log_format: LogFormat::Text,
            realtime: true,
            realtime_priority: None,
            lock_memory: false,
            keep_stages: twenty(),
            metrics_listen: None,
            metrics_addr: None,
        }
    }
}

/// The loop threads' SCHED_FIFO priority when none is configured.
pub const DEFAULT_RT_PRIORITY: i32 = 80;

impl DaemonConfig {
    /// The SCHED_FIFO priority the loop threads ask for (none: normal scheduling).
    pub fn loop_priority(&self) -> Option<i32> {
        self.realtime
            .then(|| self.realtime_priority.unwrap_or(DEFAULT_RT_PRIORITY))
    }
}

fn default_state_dir() -> PathBuf {
    PathBuf::from("/var/lib/fractune")
}
fn default_prefix() -> String {
    "fractune".into()
}

/// Log format.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum LogFormat {
    /// Human-readable lines.
    #[default]
    Text,
    /// One JSON object per line.
    Json,
}

/// `[[axis]]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisConfig {
    /// Unique name (used by `ctl` and in IPC service names).
    pub name: String,
    /// Loop rate (Hz).
    pub rate_hz: f64,
    /// The drive.
    pub drive: DriveConfig,
    /// Initial controller (the keys of a controller file).
    pub controller: Controller,
    /// How it is discretised at the loop rate.
    #[serde(default)]
    pub discretization: DiscretizationConfig,
    /// Lowest output.
    pub output_min: f64,
    /// Highest output.
    pub output_max: f64,
    /// Largest output change per second (none: unlimited).
    #[serde(default)]
    pub slew_per_s: Option<f64>,
    /// Setpoint at start.
    #[serde(default)]
    pub setpoint: f64,
    /// Lowest setpoint `ctl setpoint` accepts (default: what the plant and
    /// the output limits allow; required for a real drive without a model).
    #[serde(default)]
    pub setpoint_min: Option<f64>,
    /// Highest setpoint `ctl setpoint` accepts (see `setpoint_min`).
    #[serde(default)]
    pub setpoint_max: Option<f64>,
    /// The loop ramps a new setpoint at this rate (units per second; none: a step).
    #[serde(default)]
    pub setpoint_rate_per_s: Option<f64>,
    /// Safety settings.
    pub safety: SafetyConfig,
    /// Defaults for retunes.
    #[serde(default)]
    pub tuning: TuningDefaults,
    /// The gate a staged controller must pass, and the validation after apply.
    #[serde(default)]
    pub apply: ApplyConfig,
    /// Pin the loop thread to this CPU.
    #[serde(default)]
    pub cpu: Option<usize>,
}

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
        #[serde(default = "one")]
        seed: u64,
        /// A simulated communication loss `[start_s, duration_s]` (tests, demos).
        #[serde(default)]
        dropout_s: Option<[f64; 2]>,
        /// A simulated drive fault `[start_s, duration_s]`.
        #[serde(default)]
        fault_s: Option<[f64; 2]>,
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
    /// Produce SYNC after each RPDO (off: another master produces it).
    #[serde(default = "yes")]
    pub sync: bool,
    /// The node's heartbeat period (ms); a loss is three periods without one.
    #[serde(default = "hundred_u16")]
    pub heartbeat_ms: u16,
    /// Our heartbeat period (ms; 0: none); the node faults when it stops.
    #[serde(default = "hundred_u16")]
    pub master_heartbeat_ms: u16,
    /// Our node id for that heartbeat.
    #[serde(default = "master_node")]
    pub master_node_id: u8,
    /// SDO response timeout (ms).
    #[serde(default = "five_hundred")]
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

fn yes() -> bool {
    true
}
fn hundred_u16() -> u16 {
    100
}
fn master_node() -> u8 {
    127
}
fn five_hundred() -> f64 {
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
}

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
        })
    }

    /// Whether this is the simulated drive.
    pub fn is_simulated(&self) -> bool {
        matches!(self, Backend::Sim { .. })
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
    #[serde(default = "one_u8")]
    pub unit_id: u8,
    /// Per-request timeout (ms).
    #[serde(default = "twenty_f")]
    pub timeout_ms: f64,
    /// Read the feedback every this many ticks.
    #[serde(default = "one_u32")]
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

fn one_u8() -> u8 {
    1
}
fn one_u32() -> u32 {
    1
}
fn twenty_f() -> f64 {
    20.0
}
fn u16_type() -> ValueType {
    ValueType::U16
}

fn one() -> u64 {
    1
}

/// Discretisation of the axis controller.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DiscretizationConfig {
    /// Band centre ωc (rad/s); default: the controller's corner frequency.
    #[serde(default)]
    pub wc_rad_s: Option<f64>,
}

/// `[axis.safety]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetyConfig {
    /// Feedback older than this puts the axis in its safe state (ms).
    pub comm_timeout_ms: f64,
    /// Output in the safe state.
    pub safe_output: f64,
    /// Largest excitation an experiment may use.
    pub max_amplitude: f64,
    /// Largest deviation of the measurement an experiment may cause.
    pub max_deviation: f64,
    /// Longest experiment (s). Default: each experiment's plan (from ωc or
    /// the step test's settling estimate) × 1.5; when set, an experiment whose
    /// plan does not fit is refused up front with the figure.
    #[serde(default)]
    pub max_duration_s: Option<f64>,
    /// Leave the safe state by itself once the drive is healthy again
    /// (default: wait for `fractune ctl rearm`).
    #[serde(default)]
    pub auto_rearm: bool,
}

/// `[axis.tuning]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TuningDefaults {
    /// `relay`, `sine` or `step` (anything else is a parse error with its
    /// line).
    #[serde(default = "relay")]
    pub method: fractune_tuning::autotune::Method,
    /// Crossover (rad/s).
    #[serde(default)]
    pub wc_rad_s: Option<f64>,
    /// Phase margin (deg).
    #[serde(default = "sixty")]
    pub pm_deg: f64,
    /// Excitation: relay amplitude, sine amplitude or step size (output
    /// units); default: half of `safety.max_amplitude`.
    #[serde(default)]
    pub amplitude: Option<f64>,
    /// Relay hysteresis (output units); default: 3 × the simulated noise σ.
    #[serde(default)]
    pub hysteresis: Option<f64>,
    /// Sine test in closed loop around this P gain (none: open loop, or 1 for
    /// a simulated plant with an integrator).
    #[serde(default)]
    pub sine_kp: Option<f64>,
    /// Whole periods of the sine test.
    #[serde(default = "twenty")]
    pub sine_periods: usize,
    /// Flat trailing window that ends a step test (s).
    #[serde(default = "five")]
    pub settle_window_s: f64,
    /// An experiment starts only from a settled loop: mean |e| over the last
    /// second at most this (default: a tenth of `safety.max_deviation`).
    #[serde(default)]
    pub max_start_error: Option<f64>,
}

impl Default for TuningDefaults {
    fn default() -> Self {
        TuningDefaults {
            method: relay(),
            wc_rad_s: None,
            pm_deg: sixty(),
            amplitude: None,
            hysteresis: None,
            sine_kp: None,
            sine_periods: twenty(),
            settle_window_s: five(),
            max_start_error: None,
        }
    }
}

fn twenty() -> usize {
    20
}
fn five() -> f64 {
    5.0
}

/// `[axis.apply]`: what `ctl apply` requires of a staged controller, and the
/// validation window that rolls a misbehaving one back.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ApplyConfig {
    /// Smallest predicted phase margin (deg).
    #[serde(default = "thirty")]
    pub min_pm_deg: f64,
    /// Smallest predicted gain margin (dB).
    #[serde(default = "six")]
    pub min_gm_db: f64,
    /// Apply a design whose gain margin is unknown (a one-point design with no
    /// model to check it on). Off: such a design is refused.
    #[serde(default)]
    pub allow_unknown_gm: bool,
    /// Time a new controller tracks the loop's error before it takes over
    /// (its output unused), so the switch keeps its dynamics (s).
    #[serde(default = "half")]
    pub warmup_s: f64,
    /// Kept so that older configurations load; unused: the handover is exact
    /// (the incoming controller's state is put at the operating point), so
    /// there is no output offset left to fade out (s).
    #[serde(default = "half")]
    pub transfer_s: f64,
    /// Validation window after apply (s); 0: none.
    #[serde(default)]
    pub validation_s: f64,
    /// During validation, |setpoint − measurement| above this rolls back.
    #[serde(default)]
    pub max_error: Option<f64>,
    /// During validation, more sign changes of the error than this (counting
    /// only excursions beyond `oscillation_band`) roll back.
    #[serde(default = "eight")]
    pub max_oscillations: u32,
    /// Error band below which sign changes do not count; default `max_error / 4`.
    #[serde(default)]
    pub oscillation_band: Option<f64>,
    /// Setpoint step of the saturated check (the design's discrete loop with
    /// the axis's output limits on the plant or model).
    #[serde(default = "one_f")]
    pub check_step: f64,
    /// Largest overshoot of that check (%).
    #[serde(default = "thirty")]
    pub max_overshoot_pct: f64,
    /// Largest peak output of the check step's linear loop, as a multiple of
    /// the controller's gain at ωc times the step (a design that follows the
    /// practical rule, |C(j∞)| ≤ 20 |C(jωc)|, kicks ~20×; the paper's relay
    /// lead ~140×).
    #[serde(default = "forty")]
    pub max_kick_ratio: f64,
}

fn forty() -> f64 {
    40.0
}

fn one_f() -> f64 {
    1.0
}

impl Default for ApplyConfig {
    fn default() -> Self {
        ApplyConfig {
            min_pm_deg: thirty(),
            min_gm_db: six(),
            allow_unknown_gm: false,
            warmup_s: half(),
            transfer_s: half(),
            validation_s: 0.0,
            max_error: None,
            max_oscillations: eight(),
            oscillation_band: None,
            check_step: one_f(),
            max_overshoot_pct: thirty(),
            max_kick_ratio: forty(),
        }
    }
}

fn half() -> f64 {
    0.5
}
fn thirty() -> f64 {
    30.0
}
fn six() -> f64 {
    6.0
}
fn eight() -> u32 {
    8
}

fn relay() -> fractune_tuning::autotune::Method {
    fractune_tuning::autotune::Method::Relay
}
fn sixty() -> f64 {
    60.0
}

/// An axis ready to run: plant, discrete controller, limits.
#[derive(Debug, Clone)]
pub struct ReadyAxis {
    /// Its configuration.
    pub config: AxisConfig,
    /// The plant the gate checks designs on: the simulated drive's own, or
    /// the configured model of a real drive (none: not known).
    pub plant: Option<Plant>,
    /// The drive: the simulator or a real drive's I/O backend.
    pub backend: Backend,
    /// The discrete controller at the loop rate.
    pub discrete: Discretization,
    /// Band centre it was discretised about (rad/s).
    pub wc_rad_s: f64,
    /// The setpoints `ctl setpoint` accepts, `[min, max]`.
    pub setpoint_range: [f64; 2],
}

/// A validated configuration.
#[derive(Debug, Clone)]
pub struct Loaded {
    /// `[daemon]`.
    pub daemon: DaemonConfig,
    /// The axes, ready to run.
    pub axes: Vec<ReadyAxis>,
    /// What is allowed but close to a limit (e.g. an RTU line near full).
    pub warnings: Vec<String>,
}

/// A section's own checks: each reports its errors with the key's path in
/// the axis (`safety.max_amplitude`), the caller adds `axis[i].` and the
/// position.
type Bad<'a> = dyn FnMut(&str, String) + 'a;

impl SafetyConfig {
    /// Checks the envelope; `limits` are the axis's output limits when they
    /// are valid themselves.
    fn check(&self, limits: Option<(f64, f64)>, bad: &mut Bad) {
        let s = self;
        if let Some((lo, hi)) = limits
            && !(s.safe_output >= lo && s.safe_output <= hi)
        {
            bad(
                "safety.safe_output",
                format!("{} is outside [output_min, output_max]", s.safe_output),
            );
        }
        for (key, v) in [
            ("comm_timeout_ms", s.comm_timeout_ms),
            ("max_amplitude", s.max_amplitude),
            ("max_deviation", s.max_deviation),
            ("max_duration_s", s.max_duration_s.unwrap_or(1.0)),
        ] {
            if !(v.is_finite() && v > 0.0) {
                bad(&format!("safety.{key}"), format!("{v} must be positive"));
            }
        }
    }
}

impl TuningDefaults {
    /// Checks the retune defaults against the envelope.
    fn check(&self, s: &SafetyConfig, bad: &mut Bad) {
        let t = self;
        if !(t.pm_deg > 0.0 && t.pm_deg < 90.0) {
            bad("tuning.pm_deg", format!("{} must be in (0, 90)", t.pm_deg));
        }
        if let Some(amp) = t.amplitude
            && !(amp.is_finite() && amp != 0.0 && amp.abs() <= s.max_amplitude)
        {
            bad(
                "tuning.amplitude",
                format!(
                    "{amp} must be non-zero and within safety.max_amplitude {}",
                    s.max_amplitude
                ),
            );
        }
        if let Some(h) = t.hysteresis
            && !(h.is_finite() && h >= 0.0)
        {
            bad("tuning.hysteresis", format!("{h} must be non-negative"));
        }
        if let Some(k) = t.sine_kp
            && !(k.is_finite() && k > 0.0)
        {
            bad("tuning.sine_kp", format!("{k} must be positive"));
        }
        if t.sine_periods < 4 {
            bad(
                "tuning.sine_periods",
                format!("{} must be at least 4", t.sine_periods),
            );
        }
        if let Some(m) = t.max_start_error
            && !(m.is_finite() && m > 0.0)
        {
            bad("tuning.max_start_error", format!("{m} must be positive"));
        }
        if !(t.settle_window_s.is_finite() && t.settle_window_s > 0.0) {
            bad(
                "tuning.settle_window_s",
                format!("{} must be positive", t.settle_window_s),
            );
        }
    }
}

impl ApplyConfig {
    /// Checks the gate and the validation window.
    fn check(&self, bad: &mut Bad) {
        let ap = self;
        if !(ap.min_pm_deg.is_finite() && ap.min_pm_deg >= 0.0 && ap.min_pm_deg < 90.0) {
            bad(
                "apply.min_pm_deg",
                format!("{} must be in [0, 90)", ap.min_pm_deg),
            );
        }
        if !(ap.min_gm_db.is_finite() && ap.min_gm_db >= 0.0) {
            bad(
                "apply.min_gm_db",
                format!("{} must be non-negative", ap.min_gm_db),
            );
        }
        if !(ap.warmup_s.is_finite() && (0.0..=60.0).contains(&ap.warmup_s)) {
            bad(
                "apply.warmup_s",
                format!("{} must be in [0, 60]", ap.warmup_s),
            );
        }
        if !(ap.transfer_s.is_finite() && ap.transfer_s > 0.0 && ap.transfer_s <= 60.0) {
            bad(
                "apply.transfer_s",
                format!("{} must be in (0, 60]", ap.transfer_s),
            );
        }
        if !(ap.validation_s.is_finite() && ap.validation_s >= 0.0) {
            bad(
                "apply.validation_s",
                format!("{} must be non-negative", ap.validation_s),
            );
        } else if ap.validation_s > 0.0 && ap.max_error.is_none() {
            bad(
                "apply.validation_s",
                "a validation window needs apply.max_error".into(),
            );
        }
        if !(ap.check_step.is_finite() && ap.check_step != 0.0) {
            bad(
                "apply.check_step",
                format!("{} must be finite and non-zero", ap.check_step),
            );
        }
        if !(ap.max_kick_ratio.is_finite() && ap.max_kick_ratio > 0.0) {
            bad(
                "apply.max_kick_ratio",
                format!("{} must be positive", ap.max_kick_ratio),
            );
        }
        if !(ap.max_overshoot_pct.is_finite() && ap.max_overshoot_pct >= 0.0) {
            bad(
                "apply.max_overshoot_pct",
                format!("{} must be non-negative", ap.max_overshoot_pct),
            );
        }
        for (key, v) in [
            ("max_error", ap.max_error),
            ("oscillation_band", ap.oscillation_band),
        ] {
            if let Some(v) = v
                && !(v.is_finite() && v > 0.0)
            {
                bad(&format!("apply.{key}"), format!("{v} must be positive"));
            }
        }
    }
}

impl AxisConfig {
    /// Checks the axis's own keys and its `safety`, `tuning` and `apply`
    /// sections; `true` when a bad rate or bad limits end this axis's checks
    /// (no cascading errors).
    fn check(&self, bad: &mut Bad) -> bool {
        // A bad rate or bad limits end this axis's checks: no cascading errors.
        let mut fatal = false;
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0 && self.rate_hz <= 20_000.0) {
            bad("rate_hz", format!("{} must be in (0, 20000]", self.rate_hz));
            fatal = true;
        }
        let limits_ok = self.output_min < self.output_max;
        if !limits_ok {
            bad(
                "output_max",
                format!(
                    "{} must exceed output_min {}",
                    self.output_max, self.output_min
                ),
            );
            fatal = true;
        }
        if let Some(s) = self.slew_per_s
            && !(s.is_finite() && s > 0.0)
        {
            bad("slew_per_s", format!("{s} must be positive"));
        }
        if !self.setpoint.is_finite() {
            bad("setpoint", "must be finite".into());
        }
        self.safety
            .check(limits_ok.then_some((self.output_min, self.output_max)), bad);
        self.tuning.check(&self.safety, bad);
        self.apply.check(bad);
        fatal
    }
}

impl DriveConfig {
    /// Checks `[axis.drive]` of axis `a` and resolves it: the plant the gate
    /// checks on (`Some(None)`: none known; `None`: refused) and the backend
    /// that opens the drive (`None`: refused). A CiA 402 axis with a bit
    /// rate adds its bus load to `bus_loads` for the whole-bus check.
    fn resolve(
        &self,
        a: &AxisConfig,
        bad: &mut Bad,
        warnings: &mut Vec<String>,
        bus_loads: &mut Vec<(String, u32, f64, String)>,
    ) -> (Option<Option<Plant>>, Option<Backend>) {
        match self {
            &DriveConfig::Sim {
                ref plant,
                dropout_s,
                fault_s,
                noise_sigma,
                seed,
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
                match config_plant(plant) {
                    Ok(p) => {
                        let options = fractune_drivers::sim::SimOptions {
                            noise_sigma,
                            seed,
                            u_min: a.output_min,
                            u_max: a.output_max,
                            dropout: dropout_s.map(|[a, d]| (a, d)),
                            fault: fault_s.map(|[a, d]| (a, d)),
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
                let model = load_model(m.model.as_deref(), bad);
                let link = modbus_link(m, tcp, a, bad, warnings);
                (model, link.map(Backend::Modbus))
            }
            DriveConfig::Canopen(c) => {
                let model = load_model(c.model.as_deref(), bad);
                let link = canopen_link(c, a, bad);
                if let (Some(rate), Some(_)) = (c.bitrate, &link) {
                    bus_loads.push((c.interface.clone(), rate, a.rate_hz, a.name.clone()));
                }
                (model, link.map(Backend::Cia402))
            }
            DriveConfig::CanRaw(c) => {
                let model = load_model(c.model.as_deref(), bad);
                let settings = fractune_drivers::can::raw_drive::RawSettings {
                    interface: c.interface.clone(),
                    command: c.command,
                    feedback: c.feedback,
                    disabled_command: c.disabled_command.unwrap_or(a.safety.safe_output),
                    period: std::time::Duration::from_secs_f64(1.0 / a.rate_hz),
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

/// Parses and validates; every semantic problem is reported, each as
/// `source:line:col: axis[i].key: message`.
pub fn load(text: &str, source: &str) -> Result<Loaded> {
    let config: Config = parse_toml(text, source)?;
    let mut errors = Vec::new();
    let mut warnings = Vec::new();
    let mut ready = Vec::new();
    // (interface, bit rate, loop rate, axis) of CiA 402 axes with a bit rate.
    let mut bus_loads: Vec<(String, u32, f64, String)> = Vec::new();
    if config.axis.is_empty() {
        errors.push(format!("{source}: no [[axis]] entries"));
    }
    for (i, a) in config.axis.iter().enumerate() {
        let mut bad = |key: &str, msg: String| {
            let at = locate(text, i, key).map_or(String::new(), |(l, c)| format!("{l}:{c}:"));
            errors.push(format!("{source}:{at} axis[{i}].{key}: {msg}"));
        };
        if config.axis[..i].iter().any(|b| b.name == a.name) {
            bad("name", format!("`{}` is used by an earlier axis", a.name));
        }
        if let Some(why) = crate::ipc::invalid_name(&a.name, crate::ipc::control::NAME_LEN) {
            bad("name", format!("`{}` {why}", a.name));
        }
        let fatal = a.check(&mut bad);
        let (plant, link) = a.drive.resolve(a, &mut bad, &mut warnings, &mut bus_loads);
        if fatal {
            continue;
        }
        let ts = 1.0 / a.rate_hz;
        let wc = a.discretization.wc_rad_s.or(match a.controller {
            Controller::FoPi { ki, lambda, .. } | Controller::FoPid { ki, lambda, .. } => {
                Some(ki.powf(1.0 / lambda))
            }
            _ => a.tuning.wc_rad_s,
        });
        let Some(wc) = wc else {
            bad(
                "wc_rad_s",
                "set [axis.discretization] wc_rad_s for this controller kind".into(),
            );
            continue;
        };
        if !(wc > 0.0 && wc < std::f64::consts::PI / ts) {
            bad(
                "wc_rad_s",
                format!(
                    "{wc} rad/s must be positive and below the Nyquist frequency {:.1}",
                    std::f64::consts::PI / ts
                ),
            );
            continue;
        }
        let discrete = match auto::select(&a.controller, ts, wc, None) {
            Ok(c) => c.chosen,
            Err(e) => {
                bad(
                    "controller",
                    format!("cannot be discretised at {} Hz: {e}", a.rate_hz),
                );
                continue;
            }
        };
        if let Err(e) = DiscreteCoefficients::with_fir(
            discrete.sections.clone(),
            discrete.fir.clone(),
            ts,
            a.output_min,
            a.output_max,
        ) {
            bad("controller", e.to_string());
            continue;
        }
        let Some(setpoint_range) = setpoint_range(
            a,
            plant.as_ref().and_then(Option::as_ref),
            &mut bad,
            &mut warnings,
        ) else {
            continue;
        };
        if let (Some(plant), Some(backend)) = (plant, link) {
            ready.push(ReadyAxis {
                config: a.clone(),
                plant,
                backend,
                discrete,
                wc_rad_s: wc,
                setpoint_range,
            });
        }
    }
    check_bus_loads(&bus_loads, source, &mut errors, &mut warnings);
    if let Some(why) =
        crate::ipc::invalid_name(&config.daemon.ipc_prefix, crate::ipc::MAX_PREFIX_LEN)
    {
        let at = find_daemon_key(text, "ipc_prefix");
        errors.push(format!(
            "{source}:{at} daemon.ipc_prefix: `{}` {why}",
            config.daemon.ipc_prefix
        ));
    }
    if config.daemon.state_dir.as_os_str().is_empty() {
        let at = find_daemon_key(text, "state_dir");
        errors.push(format!(
            "{source}:{at} daemon.state_dir: must not be empty (it would write into the working directory); e.g. /var/lib/fractune"
        ));
    }
    if config.daemon.keep_stages == 0 {
        let at = find_daemon_key(text, "keep_stages");
        errors.push(format!(
            "{source}:{at} daemon.keep_stages: must be at least 1 (the newest stage is the report `ctl report` shows)"
        ));
    }
    if let Some(p) = config.daemon.realtime_priority
        && !(1..=99).contains(&p)
    {
        let at = find_daemon_key(text, "realtime_priority");
        errors.push(format!(
            "{source}:{at} daemon.realtime_priority: {p} must be in 1..=99"
        ));
    }
    let mut daemon = config.daemon;
    if let Some(listen) = &daemon.metrics_listen {
        match metrics_address(listen) {
            Ok(addr) => daemon.metrics_addr = Some(addr),
            Err(why) => {
                let at = find_daemon_key(text, "metrics_listen");
                errors.push(format!("{source}:{at} daemon.metrics_listen: {why}"));
            }
        }
    }
    if errors.is_empty() {
        Ok(Loaded {
            daemon,
            axes: ready,
            warnings,
        })
    } else {
        Err(anyhow!("{} error(s):\n{}", errors.len(), errors.join("\n")))
    }
}

/// A metrics listen address: `host:port` (an IP address or a name such as
/// `localhost`), resolved to its first address.
pub fn metrics_address(listen: &str) -> std::result::Result<std::net::SocketAddr, String> {
    use std::net::ToSocketAddrs;
    let hint = "expected host:port, e.g. 127.0.0.1:9464";
    if listen
        .rsplit_once(':')
        .is_none_or(|(_, port)| port.parse::<u16>().is_err())
    {
        return Err(format!("`{listen}`: {hint}"));
    }
    listen
        .to_socket_addrs()
        .map_err(|e| format!("`{listen}`: {e} ({hint})"))?
        .next()
        .ok_or_else(|| format!("`{listen}`: no address ({hint})"))
}

/// The setpoints an axis accepts: `setpoint_min/max` where given, else what
/// a stable plant reaches inside the output limits (`K·[u_min, u_max]`, the
/// DC gain `K` of the simulated plant or the real drive's model). A plant
/// whose output the limits do not bound (an integrator) needs the keys on a
/// real drive; on the simulator it gets the setpoint ± 10 × max_deviation,
/// with a warning. The initial setpoint must lie inside.
fn setpoint_range(
    a: &AxisConfig,
    plant: Option<&Plant>,
    bad: &mut dyn FnMut(&str, String),
    warnings: &mut Vec<String>,
) -> Option<[f64; 2]> {
    let sim = matches!(a.drive, DriveConfig::Sim { .. });
    let reach = plant
        .map(Plant::dc_gain)
        .filter(|k| k.is_finite())
        .map(|k| {
            let (p, q) = (k * a.output_min, k * a.output_max);
            [p.min(q), p.max(q)]
        });
    let mut ok = true;
    for (key, v) in [
        ("setpoint_min", a.setpoint_min),
        ("setpoint_max", a.setpoint_max),
    ] {
        if let Some(v) = v
            && !v.is_finite()
        {
            bad(key, format!("{v} must be finite"));
            ok = false;
        }
    }
    if let Some(r) = a.setpoint_rate_per_s
        && !(r.is_finite() && r > 0.0)
    {
        bad("setpoint_rate_per_s", format!("{r} must be positive"));
        ok = false;
    }
    let fallback = || {
        let d = 10.0 * a.safety.max_deviation;
        [a.setpoint - d, a.setpoint + d]
    };
    let range = match (a.setpoint_min, a.setpoint_max, reach) {
        (Some(lo), Some(hi), _) => [lo, hi],
        (lo, hi, Some(r)) => [lo.unwrap_or(r[0]), hi.unwrap_or(r[1])],
        (lo, hi, None) if sim => {
            let f = fallback();
            warnings.push(format!(
                "axis `{}`: its plant integrates, so the output limits do not bound the setpoint; ctl setpoint accepts [{}, {}] (set setpoint_min / setpoint_max)",
                a.name,
                lo.unwrap_or(f[0]),
                hi.unwrap_or(f[1])
            ));
            [lo.unwrap_or(f[0]), hi.unwrap_or(f[1])]
        }
        (lo, _, None) => {
            let key = if lo.is_none() {
                "setpoint_min"
            } else {
                "setpoint_max"
            };
            bad(
                key,
                "required for a real drive whose model does not bound its output (set setpoint_min and setpoint_max)".into(),
            );
            return None;
        }
    };
    if !ok {
        return None;
    }
    if range[0] >= range[1] {
        bad(
            "setpoint_max",
            format!("{} must exceed setpoint_min {}", range[1], range[0]),
        );
        return None;
    }
    if a.setpoint.is_finite() && !(range[0]..=range[1]).contains(&a.setpoint) {
        bad(
            "setpoint",
            format!(
                "{} is outside the accepted setpoints [{}, {}]",
                a.setpoint, range[0], range[1]
            ),
        );
        return None;
    }
    Some(range)
}

/// A real drive's optional model: `Some(model)` or `None` on an error.
fn load_model(name: Option<&str>, bad: &mut dyn FnMut(&str, String)) -> Option<Option<Plant>> {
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
fn canopen_link(
    c: &CanopenConfig,
    a: &AxisConfig,
    bad: &mut dyn FnMut(&str, String),
) -> Option<fractune_drivers::can::master::Cia402Settings> {
    if !(c.sdo_timeout_ms.is_finite() && c.sdo_timeout_ms > 0.0) {
        bad(
            "drive.sdo_timeout_ms",
            format!("{} must be positive", c.sdo_timeout_ms),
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
    let s = fractune_drivers::can::master::Cia402Settings {
        interface: c.interface.clone(),
        node: c.node_id,
        mode: c.mode,
        sync: c.sync,
        period: std::time::Duration::from_secs_f64(1.0 / a.rate_hz),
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

/// Bits on the wire of a classic data frame with `bytes` of data: 47 of
/// frame overhead (11-bit id) and the data, plus ~20 % worst-case stuffing.
fn frame_bits(bytes: u32) -> f64 {
    f64::from(47 + 8 * bytes) * 1.2
}

/// The bus budget of the CiA 402 axes sharing an interface: per tick an
/// RPDO (6 bytes), SYNC (0) and a TPDO (6). Above the bit rate is an error,
/// above 70 % a warning (heartbeats, EMCY and SDO need the rest).
fn check_bus_loads(
    loads: &[(String, u32, f64, String)],
    source: &str,
    errors: &mut Vec<String>,
    warnings: &mut Vec<String>,
) {
    let mut interfaces: Vec<&str> = loads.iter().map(|l| l.0.as_str()).collect();
    interfaces.sort_unstable();
    interfaces.dedup();
    for iface in interfaces {
        let on: Vec<_> = loads.iter().filter(|l| l.0 == iface).collect();
        let bitrate = on.iter().map(|l| l.1).min().unwrap_or(1).max(1);
        let bits_per_s: f64 = on
            .iter()
            .map(|l| l.2 * (2.0 * frame_bits(6) + frame_bits(0)))
            .sum();
        let share = bits_per_s / f64::from(bitrate);
        let names: Vec<&str> = on.iter().map(|l| l.3.as_str()).collect();
        let text = format!(
            "CAN {iface} at {bitrate} bit/s: axes {} need {:.0} kbit/s of cyclic frames ({:.0} %)",
            names.join(", "),
            bits_per_s / 1e3,
            share * 100.0
        );
        if share > 1.0 {
            errors.push(format!(
                "{source}: {text}: lower rate_hz or spread the axes over buses"
            ));
        } else if share > 0.7 {
            warnings.push(text);
        }
    }
}

/// The link settings of a Modbus drive, every problem reported through
/// `bad`; an RTU line that cannot carry one period's exchanges in the period
/// is an error with the figures, one above 60 % a warning.
fn modbus_link(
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
        Transport::Rtu {
            path: port.clone(),
            baud,
        }
    };
    if !(m.timeout_ms.is_finite() && m.timeout_ms > 0.0) {
        bad(
            "drive.timeout_ms",
            format!("{} must be positive", m.timeout_ms),
        );
        return None;
    }
    let period_ms = 1e3 / a.rate_hz;
    let feedback_period_ms = period_ms * f64::from(m.feedback_every.max(1));
    if feedback_period_ms >= a.safety.comm_timeout_ms {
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
        period: std::time::Duration::from_secs_f64(1.0 / a.rate_hz),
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
    if let Transport::Rtu { baud, .. } = settings.transport {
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

fn find_daemon_key(text: &str, key: &str) -> String {
    let mut offset = 0;
    for line in text.split_inclusive('\n') {
        let t = line.trim_start();
        if t.starts_with(key) && t[key.len()..].trim_start().starts_with('=') {
            let (l, c) = line_col(text, offset + line.len() - t.len());
            return format!("{l}:{c}:");
        }
        offset += line.len();
    }
    String::new()
}

/// Line and column of `key =` inside the `index`-th `[[axis]]` block.
fn locate(text: &str, index: usize, key: &str) -> Option<(usize, usize)> {
    // `drive.plant` is `plant = …` under `[axis.drive]`.
    let key = key.rsplit('.').next().unwrap_or(key);
    let mut seen = None;
    let mut offset = 0;
    for line in text.split_inclusive('\n') {
        let t = line.trim_start();
        if t.starts_with("[[axis]]") {
            seen = Some(seen.map_or(0, |s: usize| s + 1));
        } else if seen == Some(index)
            && t.starts_with(key)
            && t[key.len()..].trim_start().starts_with('=')
        {
            let col = line.len() - t.len();
            return Some(line_col(text, offset + col));
        }
        offset += line.len();
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_torque_command_scale_must_fit_the_integer16_target() {
        let text = include_str!("../../configs/canopen.toml")
            .replace("command_scale = 0.001", "command_scale = 0.0001");
        let e = load(&text, "c.toml").expect_err("refused").to_string();
        assert!(
            e.contains("axis[0].drive.command_scale") && e.contains("object 0x6071"),
            "{e}"
        );
    }

    #[test]
    fn every_shipped_config_loads() {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs");
        let mut daemon_configs = 0;
        for entry in std::fs::read_dir(dir).expect("configs/") {
            let path = entry.expect("entry").path();
            if path.extension().is_some_and(|e| e == "toml") {
                let text = std::fs::read_to_string(&path).expect("read");
                let loaded = load(&text, &path.display().to_string()).expect("valid config");
                assert!(!loaded.axes.is_empty());
                daemon_configs += 1;
            }
        }
        assert!(daemon_configs >= 1);
        let builtin = load(DEFAULT_CONFIG, "sim.toml").expect("default");
        assert_eq!(builtin.axes.len(), 2);
        assert_eq!(builtin.axes[0].config.name, "servo");
    }

    #[test]
    fn retune_and_apply_keys_are_checked() {
        let text = DEFAULT_CONFIG
            .replace("amplitude = 1.0", "amplitude = 5.0")
            .replace("max_error = 1.5", "max_error = -1.0")
            .replace("warmup_s = 0.5", "warmup_s = 100.0")
            .replace(
                "plant = \"vtol\"",
                "plant = \"vtol\"\ndropout_s = [-1.0, 0.0]",
            );
        let e = load(&text, "bad.toml").expect_err("invalid").to_string();
        assert!(e.starts_with("4 error(s)"), "{e}");
        assert!(
            e.contains(
                "axis[0].tuning.amplitude: 5 must be non-zero and within safety.max_amplitude 2"
            ),
            "{e}"
        );
        assert!(
            e.contains("axis[0].apply.max_error: -1 must be positive"),
            "{e}"
        );
        assert!(
            e.contains("axis[0].apply.warmup_s: 100 must be in [0, 60]"),
            "{e}"
        );
        assert!(e.contains("axis[1].drive.dropout_s"), "{e}");
        let e = load(
            &DEFAULT_CONFIG.replace("max_error = 1.5\n", ""),
            "novalidation.toml",
        )
        .expect_err("a validation window needs a bound")
        .to_string();
        assert!(
            e.contains("validation_s: a validation window needs apply.max_error"),
            "{e}"
        );
    }

    #[test]
    fn every_semantic_error_is_reported_with_line_and_key() {
        let text = DEFAULT_CONFIG
            .replace("output_max = 10.0", "output_max = -20.0")
            .replace("rate_hz = 153.846", "rate_hz = -1.0")
            .replace("plant = \"vtol\"", "plant = \"nosuch\"");
        let e = load(&text, "bad.toml").expect_err("invalid").to_string();
        assert!(e.starts_with("3 error(s)"), "{e}");
        let line_of = |needle: &str| {
            text.lines()
                .position(|l| l.contains(needle))
                .expect("present")
                + 1
        };
        assert!(
            e.contains(&format!(
                "bad.toml:{}:1: axis[0].output_max",
                line_of("output_max = -20.0")
            )),
            "{e}"
        );
        assert!(
            e.contains(&format!(
                "bad.toml:{}:1: axis[1].rate_hz",
                line_of("rate_hz = -1.0")
            )),
            "{e}"
        );
        assert!(e.contains("axis[1].drive.plant"), "{e}");
        // Unknown keys are parse errors with their position.
        let e = load(
            &DEFAULT_CONFIG.replace("setpoint = 1.0", "setpiont = 1.0"),
            "typo.toml",
        )
        .expect_err("unknown key")
        .to_string();
        assert!(e.contains("typo.toml:") && e.contains("setpiont"), "{e}");
    }
}
