//! What a user asks an autotune for, and the experiment's plan.

use serde::{Deserialize, Serialize};

use crate::TuningError;
use crate::experiment::Envelope;

/// Which experiment (and so which design method) to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// Relay search → Monje–Vinagre PI^λD^μ (baseline: Ziegler–Nichols PID).
    Relay,
    /// Sine test → FO-KC FO-PI (baseline: Åström–Hägglund PI).
    Sine,
    /// Step test → identification → AFOPI FO-PI (baseline: SIMC).
    Step,
}

impl Method {
    /// The name users type (`relay`, `sine`, `step`).
    pub fn name(self) -> &'static str {
        match self {
            Method::Relay => "relay",
            Method::Sine => "sine",
            Method::Step => "step",
        }
    }
}

/// What the user asked for.
#[derive(Debug, Clone, Copy)]
pub struct Request {
    /// Experiment and design method.
    pub method: Method,
    /// Crossover (rad/s).
    pub wc: f64,
    /// Phase margin (deg).
    pub pm: f64,
    /// Loop (and experiment) sampling period (s).
    pub ts: f64,
    /// Excitation: relay amplitude, sine amplitude or step size.
    pub amplitude: f64,
    /// Relay hysteresis (output units).
    pub hysteresis: f64,
    /// Experiment limits.
    pub envelope: Envelope,
    /// Sine test in closed loop around this P gain (`None`: open loop).
    pub sine_kp: Option<f64>,
    /// The experiment drives the running controller's reference instead of
    /// its output ([`ThroughLoop`](super::ThroughLoop)): `u0`, the amplitude
    /// and the envelope's output limits are then in setpoint units.
    pub through_controller: bool,
    /// Whole periods of the sine test.
    pub sine_periods: usize,
    /// Trailing flat window that ends a step test (s).
    pub settle_window: f64,
    /// Measurement noise σ the loop sees (0: none measured).
    pub noise_sigma: f64,
    /// The output range `u_max − u_min` of the axis.
    pub output_span: f64,
}

/// The step test's baseline before the step (s).
pub const STEP_BASELINE_S: f64 = 0.5;

/// A practical controller's noise gain: measurement noise σ times the
/// controller's high-frequency gain may move the output by at most this share
/// of the output span.
pub const NOISE_SHARE: f64 = 0.05;
/// … and its high-frequency gain is at most this many times its gain at ωc
/// (a derivative filter N of 20, the top of the usual 2-20), whatever the noise.
pub const HF_RATIO: f64 = 20.0;

/// The relay search's budget in periods of ωc (it takes 14-18 on the papers'
/// plants: `tuning/tests/experiments`).
pub const RELAY_PLAN_PERIODS: f64 = 20.0;
/// A planned experiment may run this much longer than its plan before the
/// envelope stops it (the default `max_duration` is the plan times this).
pub const PLAN_MARGIN: f64 = 1.5;

/// How long an experiment is expected to take, known before it starts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Plan {
    /// Expected duration (s).
    pub duration_s: f64,
    /// How it was reckoned, in words.
    #[serde(skip)]
    pub basis: &'static str,
}

impl Request {
    /// The experiment's plan from ωc (relay, sine) or the step test's
    /// settling estimate: relay [`RELAY_PLAN_PERIODS`] periods of ωc; sine
    /// `sine_periods` periods; step: the baseline, then the step up and the
    /// return each settling in `max(settle_window, 10/ωc)` (a plant whose
    /// loop crosses over at ωc settles open loop within ~10/ωc) plus a settle
    /// window.
    pub fn plan(&self) -> Plan {
        let period = 2.0 * std::f64::consts::PI / self.wc;
        match self.method {
            Method::Relay => Plan {
                duration_s: RELAY_PLAN_PERIODS * period,
                basis: "relay search: 20 periods of ωc",
            },
            Method::Sine => Plan {
                duration_s: self.sine_periods as f64 * period,
                basis: "sine test: sine_periods periods of ωc",
            },
            Method::Step => {
                let settle = self.settle_window.max(10.0 / self.wc) + self.settle_window;
                Plan {
                    duration_s: STEP_BASELINE_S + 2.0 * settle,
                    basis: "step test: baseline, step up and return, each max(settle window, 10/ωc) + a settle window",
                }
            }
        }
    }

    /// Refuses an envelope whose `max_duration` cannot hold the plan, with
    /// the figures (`limit` names the limit for the user: a flag or a key).
    pub fn check_plan(&self, limit: &str) -> Result<Plan, TuningError> {
        let plan = self.plan();
        if self.envelope.max_duration < plan.duration_s {
            return Err(TuningError::PlanTooLong {
                method: self.method.name(),
                needed_s: plan.duration_s,
                wc: self.wc,
                basis: plan.basis,
                limit: limit.to_string(),
                max_duration_s: self.envelope.max_duration,
            });
        }
        Ok(plan)
    }

    /// The largest high-frequency gain a design may have (see
    /// [`NOISE_SHARE`], [`HF_RATIO`]) where the controller's gain at ωc is
    /// `gain_at_wc` (`1/|G(jωc)|` for a design that puts |L(jωc)| = 1).
    pub fn max_hf_gain(&self, gain_at_wc: f64) -> f64 {
        let by_noise = if self.noise_sigma > 0.0 {
            NOISE_SHARE * self.output_span / self.noise_sigma
        } else {
            f64::INFINITY
        };
        by_noise.min(HF_RATIO * gain_at_wc)
    }
}
