//! The axis sections that check themselves: `[axis.discretization]`,
//! `[axis.safety]`, `[axis.tuning]`, `[axis.apply]`, and the axis's own keys.

use super::*;
use fractune_tuning::error::Compact;

/// Discretisation of the axis controller.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DiscretizationConfig {
    /// Band centre ωc (rad/s); default: the controller's corner frequency.
    #[serde(default)]
    pub wc_rad_s: Option<f64>,
    /// Pin the configured controller's discretisation to this method
    /// (`oustaloup`, `refined-oustaloup`, `cfe`, `nrtf`, `gl`), e.g. to run
    /// exactly what an offline design was simulated with; default: the
    /// automatic choice (the most accurate stable recurrence in the band).
    /// Retuned designs always get the automatic choice.
    #[serde(default)]
    pub method: Option<fractune_tuning::discrete::Method>,
    /// The pinned method's order (Oustaloup N; CFE/NRTF order); with `method`.
    #[serde(default)]
    pub order: Option<usize>,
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
    #[serde(default = "default_method")]
    pub method: fractune_tuning::autotune::Method,
    /// Crossover (rad/s).
    #[serde(default)]
    pub wc_rad_s: Option<f64>,
    /// Phase margin (deg).
    #[serde(default = "default_pm_deg")]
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
    #[serde(default = "default_sine_periods")]
    pub sine_periods: usize,
    /// Flat trailing window that ends a step test (s).
    #[serde(default = "default_settle_window_s")]
    pub settle_window_s: f64,
    /// An experiment starts only from a settled loop: mean |e| over the last
    /// second at most this (default: a tenth of `safety.max_deviation`).
    #[serde(default)]
    pub max_start_error: Option<f64>,
    /// Run the experiment through the running controller: it moves the
    /// controller's reference, not the drive's output, so a joint that open
    /// loop would fall (unstable, or pushed by its neighbours) stays held;
    /// the plant is recovered from the closed loop
    /// (`fractune_tuning::autotune::ThroughLoop`). `amplitude` and
    /// `hysteresis` are then in setpoint units (within `safety.max_deviation`);
    /// relay and sine only.
    #[serde(default)]
    pub through_controller: bool,
}

impl TuningDefaults {
    /// The largest excitation amplitude: the reference may move by at most
    /// `max_deviation` through the controller, the output by `max_amplitude`
    /// otherwise.
    pub fn amplitude_limit(&self, s: &SafetyConfig) -> (f64, &'static str) {
        if self.through_controller {
            (s.max_deviation, "safety.max_deviation")
        } else {
            (s.max_amplitude, "safety.max_amplitude")
        }
    }
}

impl Default for TuningDefaults {
    fn default() -> Self {
        TuningDefaults {
            method: default_method(),
            wc_rad_s: None,
            pm_deg: default_pm_deg(),
            amplitude: None,
            hysteresis: None,
            sine_kp: None,
            sine_periods: default_sine_periods(),
            settle_window_s: default_settle_window_s(),
            max_start_error: None,
            through_controller: false,
        }
    }
}

pub(super) fn default_keep_stages() -> usize {
    20
}

pub(super) fn default_sine_periods() -> usize {
    20
}
pub(super) fn default_settle_window_s() -> f64 {
    5.0
}

/// `[axis.apply]`: what `ctl apply` requires of a staged controller, and the
/// validation window that rolls a misbehaving one back.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ApplyConfig {
    /// Smallest predicted phase margin (deg).
    #[serde(default = "default_min_pm_deg")]
    pub min_pm_deg: f64,
    /// Smallest predicted gain margin (dB).
    #[serde(default = "default_min_gm_db")]
    pub min_gm_db: f64,
    /// Apply a design whose gain margin is unknown (a one-point design with no
    /// model to check it on). Off: such a design is refused.
    #[serde(default)]
    pub allow_unknown_gm: bool,
    /// Run the configured and restored controllers of an axis that has no
    /// model to check them on (a real drive without `[axis.drive] model`);
    /// they are marked `unchecked: no model`. Off: such an axis does not start.
    #[serde(default)]
    pub allow_unchecked_start: bool,
    /// Run the configured controller even though it fails the gate on the
    /// axis's model; it is marked `unchecked: forced`. Off: `check-config`
    /// and `run` refuse it with the figures. (A restored controller that fails
    /// is always set aside.)
    #[serde(default)]
    pub force_configured_controller: bool,
    /// Time a new controller tracks the loop's error before it takes over
    /// (its output unused), so the switch keeps its dynamics (s).
    #[serde(default = "default_warmup_s")]
    pub warmup_s: f64,
    /// Kept so that older configurations load; unused: the handover is exact
    /// (the incoming controller's state is put at the operating point), so
    /// there is no output offset left to fade out (s).
    #[serde(default = "default_transfer_s")]
    pub transfer_s: f64,
    /// Validation window after apply (s); 0: none.
    #[serde(default)]
    pub validation_s: f64,
    /// During validation, |setpoint − measurement| above this rolls back.
    #[serde(default)]
    pub max_error: Option<f64>,
    /// During validation, more sign changes of the error than this (counting
    /// only excursions beyond `oscillation_band`) roll back.
    #[serde(default = "default_max_oscillations")]
    pub max_oscillations: u32,
    /// Error band below which sign changes do not count; default `max_error / 4`.
    #[serde(default)]
    pub oscillation_band: Option<f64>,
    /// Setpoint step of the saturated check (the design's discrete loop with
    /// the axis's output limits on the plant or model).
    #[serde(default = "default_check_step")]
    pub check_step: f64,
    /// Largest overshoot of that check (%).
    #[serde(default = "default_max_overshoot_pct")]
    pub max_overshoot_pct: f64,
    /// Largest peak output of the check step's linear loop, as a multiple of
    /// the controller's gain at ωc times the step (a design that follows the
    /// practical rule, |C(j∞)| ≤ 20 |C(jωc)|, kicks ~20×; the paper's relay
    /// lead ~140×).
    #[serde(default = "default_max_kick_ratio")]
    pub max_kick_ratio: f64,
    /// Longest 2 % settling time of that check, in periods of the design's
    /// crossover (2π/ωc): a step that creeps for longer is refused like one
    /// that overshoots. At most 100; the check runs 2 periods beyond it (at
    /// least 8) and 5 dead times.
    #[serde(default = "default_max_settling_periods")]
    pub max_settling_periods: f64,
}

/// The default `apply.max_settling_periods`: 6 periods of 2π/ωc.
pub(super) fn default_max_settling_periods() -> f64 {
    6.0
}

pub(super) fn default_max_kick_ratio() -> f64 {
    40.0
}

pub(super) fn default_check_step() -> f64 {
    1.0
}

impl Default for ApplyConfig {
    fn default() -> Self {
        ApplyConfig {
            min_pm_deg: default_min_pm_deg(),
            min_gm_db: default_min_gm_db(),
            allow_unknown_gm: false,
            allow_unchecked_start: false,
            force_configured_controller: false,
            warmup_s: default_warmup_s(),
            transfer_s: default_transfer_s(),
            validation_s: 0.0,
            max_error: None,
            max_oscillations: default_max_oscillations(),
            oscillation_band: None,
            check_step: default_check_step(),
            max_overshoot_pct: default_max_overshoot_pct(),
            max_kick_ratio: default_max_kick_ratio(),
            max_settling_periods: default_max_settling_periods(),
        }
    }
}

pub(super) fn default_transfer_s() -> f64 {
    0.5
}

pub(super) fn default_warmup_s() -> f64 {
    0.5
}
pub(super) fn default_max_overshoot_pct() -> f64 {
    30.0
}

pub(super) fn default_min_pm_deg() -> f64 {
    30.0
}
pub(super) fn default_min_gm_db() -> f64 {
    6.0
}
pub(super) fn default_max_oscillations() -> u32 {
    8
}

pub(super) fn default_method() -> fractune_tuning::autotune::Method {
    fractune_tuning::autotune::Method::Relay
}
pub(super) fn default_pm_deg() -> f64 {
    60.0
}

/// The longest `safety.comm_timeout_ms`: 10 s.
pub const MAX_COMM_TIMEOUT_MS: f64 = 10_000.0;
/// The longest `apply.validation_s`: one hour.
pub const MAX_VALIDATION_S: f64 = 3600.0;

impl SafetyConfig {
    /// Checks the envelope; `limits` are the axis's output limits when they
    /// are valid themselves.
    pub(super) fn check(&self, limits: Option<(f64, f64)>, bad: &mut Bad) {
        let s = self;
        if let Some((lo, hi)) = limits
            && !(s.safe_output >= lo && s.safe_output <= hi)
        {
            bad(
                "safety.safe_output",
                format!("{} is outside [output_min, output_max]", s.safe_output),
            );
        }
        if s.comm_timeout_ms.is_finite() && s.comm_timeout_ms > MAX_COMM_TIMEOUT_MS {
            bad(
                "safety.comm_timeout_ms",
                format!(
                    "{} ms is beyond {MAX_COMM_TIMEOUT_MS} ms: a drive silent that long is lost",
                    Compact(s.comm_timeout_ms)
                ),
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
    pub(super) fn check(&self, s: &SafetyConfig, bad: &mut Bad) {
        let t = self;
        if !(t.pm_deg > 0.0 && t.pm_deg < 90.0) {
            bad("tuning.pm_deg", format!("{} must be in (0, 90)", t.pm_deg));
        }
        let (limit, limit_key) = t.amplitude_limit(s);
        if let Some(amp) = t.amplitude
            && !(amp.is_finite() && amp != 0.0 && amp.abs() <= limit)
        {
            bad(
                "tuning.amplitude",
                format!("{amp} must be non-zero and within {limit_key} {limit}"),
            );
        }
        if t.through_controller {
            if t.method == fractune_tuning::autotune::Method::Step {
                bad(
                    "tuning.method",
                    "step cannot run with tuning.through_controller: a step through the running controller identifies the closed loop, not the plant (use relay or sine)".into(),
                );
            }
            if t.sine_kp.is_some() {
                bad(
                    "tuning.sine_kp",
                    "a sine test through the controller runs in the axis's own loop: drop sine_kp or through_controller".into(),
                );
            }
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
    pub(super) fn check(&self, bad: &mut Bad) {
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
        if !(ap.validation_s.is_finite() && (0.0..=MAX_VALIDATION_S).contains(&ap.validation_s)) {
            bad(
                "apply.validation_s",
                format!(
                    "{} must be in [0, {MAX_VALIDATION_S}] s",
                    Compact(ap.validation_s)
                ),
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
        if !(ap.max_settling_periods > 0.0 && ap.max_settling_periods <= 100.0) {
            bad(
                "apply.max_settling_periods",
                format!(
                    "{} must be in (0, 100] periods of 2π/ωc (the check step runs 2 beyond it, at least 8)",
                    ap.max_settling_periods
                ),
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
    /// The largest mean |e| over the last second an experiment may start
    /// from: `tuning.max_start_error`, else a tenth of `safety.max_deviation`.
    pub fn start_error_limit(&self) -> f64 {
        self.tuning
            .max_start_error
            .unwrap_or(0.1 * self.safety.max_deviation)
    }

    /// Checks the axis's own keys and its `safety`, `tuning` and `apply`
    /// sections; `true` when a bad rate or bad limits end this axis's checks
    /// (no cascading errors).
    pub(super) fn check(&self, bad: &mut Bad) -> bool {
        // A bad rate or bad limits end this axis's checks: no cascading errors.
        let mut fatal = false;
        if !(self.rate_hz >= 0.1 && self.rate_hz <= 20_000.0) {
            bad(
                "rate_hz",
                format!("{} must be in [0.1, 20000]", Compact(self.rate_hz)),
            );
            fatal = true;
        }
        if !(self.stream_timeout_ms.is_finite()
            && self.stream_timeout_ms > 0.0
            && self.stream_timeout_ms <= 3_600_000.0)
        {
            bad(
                "stream_timeout_ms",
                format!(
                    "{} must be in (0, 3600000] ms",
                    Compact(self.stream_timeout_ms)
                ),
            );
        }
        let finite = self.output_min.is_finite() && self.output_max.is_finite();
        for (key, v) in [
            ("output_min", self.output_min),
            ("output_max", self.output_max),
        ] {
            if !v.is_finite() {
                bad(
                    key,
                    format!("{v} must be finite: the loop clamps its output to it"),
                );
                fatal = true;
            }
        }
        let limits_ok = finite && self.output_min < self.output_max;
        if finite && !limits_ok {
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
