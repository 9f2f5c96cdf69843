//! Auto-tune experiments as sans-IO state machines.
//!
//! Each experiment is built from validated settings and then fed one sample
//! at a time: `step(t, y)` takes the time (s, increasing) and the measured
//! output, and returns what to do next ([`Step`]): apply an output, stop with
//! a result, or abort with a reason. Time is an input, so the same machine
//! runs against the simulator, a recorded file or a live drive, at any rate.
//!
//! Every experiment enforces its [`Envelope`] itself: an output outside the
//! limits, a deviation of `y` from the operating point beyond the maximum,
//! the maximum duration, a limit cycle that does not appear, a response that
//! does not settle, a non-finite sample or non-increasing time abort *in the
//! sample that shows it*, returning the reason and every sample so far.
//! After a terminal step the machine keeps answering with the operating-point
//! output (the safe state) and records nothing more.

mod envelope;
pub mod relay;
pub mod sine;
pub mod step_test;

pub use envelope::{Abort, AbortReason, Envelope, Record};
pub use relay::{
    RelayResult, RelaySearch, RelaySearchResult, RelaySearchSettings, RelaySettings, RelayTest,
};
use serde::Serialize;
pub use sine::{SineMode, SineResult, SineSettings, SineTest};
pub use step_test::{StepSettings, StepTest, StepTestResult};

/// What an experiment asks for after a sample.
#[derive(Debug, Clone, PartialEq)]
pub enum Step<R> {
    /// Apply this output until the next sample.
    Output(f64),
    /// Finished: the result (which carries the record).
    Done(R),
    /// Stopped: the reason and the samples so far. Apply the safe output.
    Aborted(Abort),
}

impl<R> Step<R> {
    /// The output to apply, if the experiment is still running.
    pub fn output(&self) -> Option<f64> {
        match self {
            Step::Output(u) => Some(*u),
            _ => None,
        }
    }
}

/// The part of an experiment running now.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "kebab-case")]
#[repr(u8)]
pub enum Stage {
    /// Not started, or finished.
    #[default]
    None = 0,
    /// Relay tests searching the delay θ that puts the oscillation at ωc.
    RelaySearch = 1,
    /// Relay tests either side of ωc for the phase slope.
    RelaySlope = 2,
    /// Sine test periods.
    Sine = 3,
    /// Step test: baseline and the step up.
    StepUp = 4,
    /// Step test: back to the operating point.
    StepReturn = 5,
}

impl Stage {
    /// For people.
    pub fn name(self) -> &'static str {
        match self {
            Stage::None => "none",
            Stage::RelaySearch => "relay search",
            Stage::RelaySlope => "relay slope tests",
            Stage::Sine => "sine periods",
            Stage::StepUp => "step up",
            Stage::StepReturn => "step return",
        }
    }

    /// From its code (`Stage as u8`); unknown codes are `None`.
    pub fn from_code(code: u8) -> Self {
        match code {
            1 => Stage::RelaySearch,
            2 => Stage::RelaySlope,
            3 => Stage::Sine,
            4 => Stage::StepUp,
            5 => Stage::StepReturn,
            _ => Stage::None,
        }
    }
}

/// How far an experiment is: its stage, and tests (relay) or periods (sine)
/// done of how many (`total` 0: open-ended).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct Progress {
    /// The stage.
    pub stage: Stage,
    /// Done in this stage.
    pub done: u32,
    /// Of how many (0: no fixed count).
    pub total: u32,
}

impl Progress {
    /// Packs into one word for an atomic: stage, done, total.
    pub fn pack(self) -> u64 {
        (u64::from(self.stage as u8) << 48)
            | (u64::from(self.done & 0xff_ffff) << 24)
            | u64::from(self.total & 0xff_ffff)
    }

    /// The inverse of [`Progress::pack`].
    pub fn unpack(word: u64) -> Self {
        Progress {
            stage: Stage::from_code((word >> 48) as u8),
            done: ((word >> 24) & 0xff_ffff) as u32,
            total: (word & 0xff_ffff) as u32,
        }
    }
}

/// The common shape of the experiments.
pub trait Experiment {
    /// What a finished experiment returns.
    type Result;
    /// Feeds one sample (time in s, measured output) and returns what to do.
    fn step(&mut self, t: f64, y: f64) -> Step<Self::Result>;
    /// The output to apply before the first sample and after a terminal step.
    fn safe_output(&self) -> f64;
    /// Makes room for `samples` samples, so that a run of that length pushes
    /// into its record without allocating (a real-time loop calls this first).
    fn reserve(&mut self, samples: usize);
    /// How far it is (for status displays; no allocation).
    fn progress(&self) -> Progress {
        Progress::default()
    }
}
