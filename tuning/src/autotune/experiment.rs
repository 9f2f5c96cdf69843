//! One of the three experiments behind one type, so that a loop can run
//! whichever was asked for in place of its controller.

use crate::Result;
use crate::experiment::{
    Experiment, Progress, Record, RelaySearch, RelaySearchResult, RelaySearchSettings,
    RelaySettings, SineMode, SineResult, SineSettings, SineTest, Step, StepSettings, StepTest,
    StepTestResult,
};

use super::request::{Method, Request, STEP_BASELINE_S};

/// One of the three experiments, ready to be fed samples (by
/// `fractune autotune` offline, or by the daemon's loop thread in place of
/// the controller).
#[derive(Debug, Clone)]
// The loop holds it boxed; the variants' sizes do not matter.
#[allow(clippy::large_enum_variant)]
pub enum AnyExperiment {
    /// Relay search (`relay-autotuning-fo-pid` section 3).
    Relay(RelaySearch),
    /// Sine test (`fo-kc-autotuning-ur10` section 3).
    Sine(SineTest),
    /// Step test (`afopi-step-identification` section 2).
    Step(StepTest),
}

/// What a finished experiment found.
#[derive(Debug, Clone)]
pub enum Finished {
    /// Relay search result.
    Relay(RelaySearchResult),
    /// Sine test result.
    Sine(SineResult),
    /// Step test result.
    Step(StepTestResult),
}

impl AnyExperiment {
    /// The experiment of `req` around the operating point `(u0, y0)`: the
    /// output it holds and the measurement it oscillates or steps about.
    ///
    /// Through the controller (`req.through_controller`) `u0` is the
    /// reference the experiment moves about (the setpoint), the sine test
    /// runs open on the reference, and a step test is refused
    /// ([`step_through_loop`](super::step_through_loop)).
    pub fn start(req: &Request, u0: f64, y0: f64) -> Result<Self> {
        if req.through_controller && req.method == Method::Step {
            return Err(super::step_through_loop());
        }
        Ok(match req.method {
            Method::Relay => {
                let relay = RelaySettings {
                    hysteresis: req.hysteresis,
                    ..RelaySettings::new(u0, y0, req.amplitude, req.envelope)
                };
                let mut search = RelaySearchSettings::new(relay, req.wc);
                if req.through_controller {
                    search.initial_theta = std::f64::consts::PI / req.wc;
                }
                AnyExperiment::Relay(RelaySearch::new(search)?)
            }
            Method::Sine => AnyExperiment::Sine(SineTest::new(SineSettings {
                u0,
                y0,
                amplitude: req.amplitude,
                omega: req.wc,
                mode: match req.sine_kp {
                    Some(kp) if !req.through_controller => SineMode::Closed { kp },
                    _ => SineMode::Open,
                },
                periods: req.sine_periods,
                measure_periods: (req.sine_periods / 2).max(2),
                envelope: req.envelope,
            })?),
            Method::Step => AnyExperiment::Step(StepTest::new(StepSettings {
                u0,
                y0,
                step: req.amplitude,
                pre_step: STEP_BASELINE_S,
                settle_window: req.settle_window,
                min_duration: req.settle_window,
                settle_timeout: req.envelope.max_duration,
                envelope: req.envelope,
                // A controller takes over at the end (live): hand the plant
                // back at its operating point, not one step away.
                return_to_start: true,
            })?),
        })
    }
}

impl Finished {
    /// The experiment's samples.
    pub fn record(&self) -> &Record {
        match self {
            Finished::Relay(r) => &r.record,
            Finished::Sine(r) => &r.record,
            Finished::Step(r) => &r.record,
        }
    }
}

impl Experiment for AnyExperiment {
    type Result = Finished;

    #[inline]
    fn step(&mut self, t: f64, y: f64) -> Step<Finished> {
        fn map<R>(s: Step<R>, f: impl FnOnce(R) -> Finished) -> Step<Finished> {
            match s {
                Step::Output(u) => Step::Output(u),
                Step::Done(r) => Step::Done(f(r)),
                Step::Aborted(a) => Step::Aborted(a),
            }
        }
        match self {
            AnyExperiment::Relay(e) => map(e.step(t, y), Finished::Relay),
            AnyExperiment::Sine(e) => map(e.step(t, y), Finished::Sine),
            AnyExperiment::Step(e) => map(e.step(t, y), Finished::Step),
        }
    }

    fn safe_output(&self) -> f64 {
        match self {
            AnyExperiment::Relay(e) => e.safe_output(),
            AnyExperiment::Sine(e) => e.safe_output(),
            AnyExperiment::Step(e) => e.safe_output(),
        }
    }

    fn reserve(&mut self, samples: usize) {
        match self {
            AnyExperiment::Relay(e) => e.reserve(samples),
            AnyExperiment::Sine(e) => e.reserve(samples),
            AnyExperiment::Step(e) => e.reserve(samples),
        }
    }

    fn progress(&self) -> Progress {
        match self {
            AnyExperiment::Relay(e) => e.progress(),
            AnyExperiment::Sine(e) => e.progress(),
            AnyExperiment::Step(e) => e.progress(),
        }
    }
}
