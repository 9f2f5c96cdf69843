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
}
