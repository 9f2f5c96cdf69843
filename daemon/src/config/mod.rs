//! The daemon's configuration: strict TOML (unknown keys are errors, units in
//! key names), parsed, then validated as a whole so that `check-config`
//! reports every problem with file, line, column and key path.

use crate::files::{config_plant, line_col, parse_toml};
use anyhow::{Result, anyhow};
use fractune_drivers::modbus::{LinkSettings, Register, StatusWord, Table, Transport, ValueType};
use fractune_tuning::auto_discrete as auto;
use fractune_tuning::discrete::{DiscreteCoefficients, Discretization};
use fractune_tuning::{Controller, Plant};
use serde::Deserialize;
use std::path::PathBuf;

mod drive;
mod locate;
mod sections;
mod setpoints;

pub use drive::*;
pub use locate::key_position;
use locate::*;
pub use sections::*;
use setpoints::*;

/// The default configuration (two axes on the simulator), used without `--config`.
pub const DEFAULT_CONFIG: &str = include_str!("../../../configs/sim.toml");

/// The configuration's text and the name errors give it: the file at
/// `path` (read by the one rule of [`crate::inputs`]: a FIFO, a device or a
/// huge file is refused at once), or the embedded default.
pub fn source(path: Option<&str>) -> Result<(String, String)> {
    match path {
        Some(p) => Ok((
            crate::inputs::read_text(std::path::Path::new(p), crate::inputs::Limit::Config)?,
            p.to_string(),
        )),
        None => Ok((
            DEFAULT_CONFIG.to_string(),
            "configs/sim.toml (built in)".into(),
        )),
    }
}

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
    /// How the loops are put on threads: `per-axis` (default) or `per-core`.
    #[serde(default)]
    pub loop_threads: LoopThreads,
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
    #[serde(default = "default_realtime")]
    pub realtime: bool,
    /// SCHED_FIFO priority of the loop threads (1-99; default 80).
    #[serde(default)]
    pub realtime_priority: Option<i32>,
    /// Lock the daemon's memory (`mlockall`) so a tick never page-faults.
    #[serde(default)]
    pub lock_memory: bool,
    /// Retune stages kept per axis (older ones are pruned; the staged one and
    /// the running controller's are always kept).
    #[serde(default = "default_keep_stages")]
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
            loop_threads: LoopThreads::PerAxis,
            state_dir: default_state_dir(),
            ipc_prefix: default_prefix(),
            log_format: LogFormat::Text,
            realtime: true,
            realtime_priority: None,
            lock_memory: false,
            keep_stages: default_keep_stages(),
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
    /// A streamed setpoint trajectory with nothing due this long (ms) is
    /// stopped: the axis holds its last setpoint and status says so.
    #[serde(default = "default_stream_timeout_ms")]
    pub stream_timeout_ms: f64,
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

fn default_stream_timeout_ms() -> f64 {
    100.0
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

impl ReadyAxis {
    /// The arm joint this axis drives, `(arm, joint index, parameters)`:
    /// a simulated arm's joint, or a real drive whose model is `arm2:N`
    /// (arm `arm`).
    pub fn arm_joint(&self) -> Option<(&str, usize, fractune_drivers::sim::arm::ArmParameters)> {
        if let Backend::ArmJoint {
            arm,
            joint,
            settings,
        } = &self.backend
        {
            return Some((arm, *joint, settings.parameters));
        }
        let joint = self.config.drive.model_name().and_then(arm_model)?.ok()?;
        Some((DEFAULT_ARM, joint, Default::default()))
    }
}

/// How the loops are put on real-time threads.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LoopThreads {
    /// One thread per axis.
    #[default]
    PerAxis,
    /// The axes of one rate on one thread per CPU, ticked in their order
    /// each period (an axis with `cpu` set keeps a thread of its own).
    PerCore,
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
    /// Each CAN bus's budget in a line (`check-config` prints them).
    pub buses: Vec<String>,
}

/// A section's own checks: each reports its errors with the key's path in
/// the axis (`safety.max_amplitude`), the caller adds `axis[i].` and the
/// position.
type Bad<'a> = dyn FnMut(&str, String) + 'a;

/// Parses and validates; every semantic problem is reported, each as
/// `source:line:col: axis[i].key: message`.
pub fn load(text: &str, source: &str) -> Result<Loaded> {
    let config: Config = parse_toml(text, source)?;
    let mut errors = Vec::new();
    let mut warnings = Vec::new();
    let mut ready = Vec::new();
    // The CiA 402 axes, for the whole-bus budgets.
    let mut bus_loads: Vec<BusLoad> = Vec::new();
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
        // A bad rate or bad limits end this axis's checks after its drive's
        // own (the drive's settings are built with a placeholder period then).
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
        let chosen = match (a.discretization.method, a.discretization.order) {
            (Some(method), order) => {
                let order = order.unwrap_or(4);
                if !(1..=12).contains(&order) {
                    bad("discretization.order", format!("{order} must be in 1..=12"));
                    continue;
                }
                let spec = fractune_tuning::discrete::DiscretizeSpec {
                    ts,
                    wc,
                    order,
                    method,
                    alpha: None,
                    memory: None,
                };
                fractune_tuning::discrete::discretize(&a.controller, &spec)
            }
            (None, Some(_)) => {
                bad(
                    "discretization.order",
                    "only with discretization.method (the automatic choice picks its own order)"
                        .into(),
                );
                continue;
            }
            (None, None) => auto::select(&a.controller, ts, wc, None).map(|c| c.chosen),
        };
        let discrete = match chosen {
            Ok(c) => c,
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
        if fractune_tuning::auto_discrete::loses_integral_action(&a.controller, &discrete, wc) {
            let method = serde_json::to_value(discrete.method)
                .ok()
                .and_then(|v| v.as_str().map(str::to_owned))
                .unwrap_or_default();
            let which = if a.discretization.method.is_some() {
                format!("discretization.method = \"{method}\"")
            } else {
                format!("the automatic discretisation ({method}, the only one that applies)")
            };
            warnings.push(format!(
                "axis `{}`: {which} loses the controller's integral action (a finite DC gain): under a constant load the axis rests off its setpoint by load / C(1); oustaloup and nrtf keep it",
                a.name,
            ));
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
    let index_of = |name: &str| config.axis.iter().position(|a| a.name == name).unwrap_or(0);
    pair_arm_joints(
        &mut ready,
        text,
        source,
        &mut errors,
        &mut warnings,
        &index_of,
    );
    let mut buses = Vec::new();
    check_bus_loads(&bus_loads, source, &mut errors, &mut warnings, &mut buses);
    check_drive_claims(&config.axis, text, source, &mut errors);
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
            buses,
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_torque_command_scale_must_fit_the_integer16_target() {
        let text = include_str!("../../../configs/canopen.toml")
            .replace("command_scale = 0.001", "command_scale = 0.0001");
        let e = load(&text, "c.toml").expect_err("refused").to_string();
        assert!(
            e.contains("axis[0].drive.command_scale") && e.contains("object 0x6071"),
            "{e}"
        );
    }

    #[test]
    fn the_arm_joints_pair_into_one_arm_started_at_both_setpoints() {
        let text = include_str!("../../../configs/arm.toml");
        let l = load(text, "arm.toml").expect("loads");
        let starts: Vec<[f64; 2]> = l
            .axes
            .iter()
            .map(|a| match &a.backend {
                Backend::ArmJoint { settings, .. } => settings.start,
                other => panic!("{other:?}"),
            })
            .collect();
        let want = [l.axes[0].config.setpoint, l.axes[1].config.setpoint];
        assert_eq!(starts, vec![want, want]);
        // The gate's model: the joint linearised at its setpoint, gravity
        // pulling it away (above the horizontal: an unstable pole).
        let p = l.axes[0].plant.as_ref().expect("a model");
        assert!(p.poles().iter().any(|z| z.re > 0.0), "{:?}", p.poles());
        // Errors name the key: a third joint, a joint twice, a rate apart,
        // a joint without limits, a joint on another plant.
        for (from, to, key) in [
            (
                "joint = 2",
                "joint = 3",
                "axis[1].drive.joint: 3: the arm has joints 1 and 2",
            ),
            (
                "joint = 2",
                "joint = 1",
                "axis[1].drive: axis `joint1` and axis `joint2` both drive joint 1 of arm `arm`",
            ),
            (
                "rate_hz = 1000.0\noutput_min = -500.0\noutput_max = 500.0\nsetpoint = -0.2237",
                "rate_hz = 500.0\noutput_min = -500.0\noutput_max = 500.0\nsetpoint = -0.2237",
                "axis[1].rate_hz: 500 Hz, but axis `joint1` drives arm `arm` at 1000 Hz",
            ),
            (
                "setpoint_min = 0.5\n",
                "",
                "axis[0].setpoint_min: required for an arm joint",
            ),
            (
                "plant = \"arm2\"\njoint = 1",
                "plant = \"servo\"\njoint = 1",
                "axis[0].drive.joint: only the `arm2` plant has joints",
            ),
        ] {
            assert!(text.contains(from), "{from}");
            let e = load(&text.replacen(from, to, 1), "arm.toml")
                .expect_err(key)
                .to_string();
            assert!(e.contains(key), "{key}: {e}");
        }
        // One joint alone: the other stays braked, with a warning.
        let at = text.rfind("[[axis]]").expect("second axis");
        let l = load(&text[..at], "arm.toml").expect("one joint");
        assert!(
            l.warnings
                .iter()
                .any(|w| w.contains("only axis `joint1` drives a joint")),
            "{:?}",
            l.warnings
        );
    }

    #[test]
    fn a_pinned_discretisation_is_used_and_an_order_alone_is_refused() {
        let text = include_str!("../../../configs/sim.toml");
        let vtol = "[axis.discretization]\nwc_rad_s = 0.4";
        assert!(text.contains(vtol));
        let pinned = text.replace(vtol, &format!("{vtol}\nmethod = \"cfe\"\norder = 5"));
        let l = load(&pinned, "sim.toml").expect("loads");
        assert_eq!(
            l.axes[1].discrete.method,
            fractune_tuning::discrete::Method::Cfe
        );
        assert_eq!(l.axes[1].discrete.order, 5);
        let l = load(
            &text.replace(vtol, &format!("{vtol}\nmethod = \"gl\"")),
            "sim.toml",
        )
        .expect("loads");
        // The vtol's FO-PI integrates; a Grünwald–Letnikov sum of finite
        // memory has a finite DC gain: said, naming the axis. Oustaloup
        // keeps it: nothing said.
        assert!(
            l.warnings.iter().any(|w| w.contains("axis `vtol`")
                && w.contains(
                    "discretization.method = \"gl\" loses the controller's integral action"
                )),
            "{:?}",
            l.warnings
        );
        let kept = load(
            &text.replace(vtol, &format!("{vtol}\nmethod = \"oustaloup\"")),
            "sim.toml",
        )
        .expect("loads");
        assert!(
            !kept.warnings.iter().any(|w| w.contains("integral action")),
            "{:?}",
            kept.warnings
        );
        let e = load(
            &text.replace(vtol, &format!("{vtol}\norder = 5")),
            "sim.toml",
        )
        .expect_err("order alone")
        .to_string();
        assert!(
            e.contains("axis[1].discretization.order: only with discretization.method"),
            "{e}"
        );
    }

    #[test]
    fn two_nodes_on_one_bus_share_one_sync_and_one_master_heartbeat_in_its_budget() {
        let one = include_str!("../../../configs/canopen.toml");
        let at = one.find("[[axis]]").expect("axis");
        let second = one[at..]
            .replace("name = \"servo\"", "name = \"servo2\"")
            .replace("node_id = 5", "node_id = 6");
        let two = format!("{one}\n{second}");
        let line = |text: &str| {
            let l = load(text, "c.toml").expect("loads");
            assert_eq!(l.buses.len(), 1, "{:?}", l.buses);
            l.buses[0].clone()
        };
        let kbit = |line: &str| -> f64 {
            let end = line.find(" kbit/s").expect("kbit/s");
            let start = line[..end].rfind(' ').expect("figure") + 1;
            line[start..end].parse().expect("number")
        };
        let (a, b) = (line(one), line(&two));
        assert!(a.contains("per period 1 SYNC, 1 RPDO, 1 TPDO"), "{a}");
        assert!(
            b.contains("axes servo (node 5), servo2 (node 6): per period 1 SYNC, 2 RPDO, 2 TPDO"),
            "{b}"
        );
        // The second node adds its PDOs and its heartbeat, not a SYNC (1 kHz
        // of 56.4 bits) nor a master heartbeat (50 Hz of 66 bits).
        let shared = (1000.0 * (47.0 * 1.2) + 50.0 * (55.0 * 1.2)) / 1e3;
        assert!(
            (kbit(&b) - (2.0 * kbit(&a) - shared)).abs() < 1.0,
            "{a} / {b}"
        );
        // A different rate on the shared SYNC is refused.
        let fast = format!(
            "{one}\n{}",
            second.replace("rate_hz = 1000.0", "rate_hz = 500.0")
        );
        let e = load(&fast, "c.toml").expect_err("refused").to_string();
        assert!(
            e.contains("axes servo (1000 Hz), servo2 (500 Hz) share the bus's one SYNC"),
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

    /// `tuning.through_controller`: the amplitude is a reference offset
    /// bounded by `max_deviation`; a step test or a P-loop sine is refused
    /// by key; the arm ships with it.
    #[test]
    fn experiments_through_the_controller_are_checked_by_key() {
        let arm = include_str!("../../../configs/arm.toml");
        let ok = load(arm, "arm.toml").expect("arm");
        assert!(ok.axes.iter().all(|a| a.config.tuning.through_controller));
        let e = load(
            &arm.replacen("amplitude = 0.02", "amplitude = 0.5", 1),
            "a.toml",
        )
        .expect_err("above max_deviation")
        .to_string();
        assert!(
            e.contains(
                "axis[0].tuning.amplitude: 0.5 must be non-zero and within safety.max_deviation 0.3"
            ),
            "{e}"
        );
        let e = load(
            &arm.replacen("method = \"sine\"", "method = \"step\"", 1)
                .replacen(
                    "through_controller = true",
                    "through_controller = true\nsine_kp = 1.0",
                    1,
                ),
            "b.toml",
        )
        .expect_err("step and sine_kp")
        .to_string();
        assert!(
            e.contains("axis[0].tuning.method: step cannot run with tuning.through_controller"),
            "{e}"
        );
        assert!(
            e.contains("axis[0].tuning.sine_kp: a sine test through the controller"),
            "{e}"
        );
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
