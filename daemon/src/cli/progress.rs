//! An experiment's progress for people: a bar on a terminal (`indicatif`),
//! a plain line every 10 s otherwise (a log, a pipe, CI).

use fractune_tuning::experiment::{Progress, Stage};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;
use std::time::{Duration, Instant};

/// How often a plain line is printed when stderr is not a terminal.
const LINE_EVERY: Duration = Duration::from_secs(10);

/// One experiment's progress display on stderr.
pub struct ExperimentProgress {
    label: String,
    bar: Option<ProgressBar>,
    last_line: Option<Instant>,
    quiet: bool,
}

/// `relay search, test 3 of ≤ 12` and the like.
pub fn describe(p: Progress) -> String {
    match (p.stage, p.total) {
        (Stage::None, _) => "starting".into(),
        (Stage::RelaySearch, n) => format!("relay search, test {} of ≤ {n}", p.done + 1),
        (Stage::RelaySlope, n) => format!("relay slope tests, {} of {n} done", p.done),
        (Stage::Sine, n) => format!("sine, period {} of {n}", (p.done + 1).min(n.max(1))),
        (stage, _) => stage.name().into(),
    }
}

impl ExperimentProgress {
    /// A display labelled `label` (`retune #3 of servo`); `quiet` shows nothing.
    pub fn new(label: impl Into<String>, quiet: bool) -> Self {
        let bar = (!quiet && std::io::stderr().is_terminal()).then(|| {
            let bar = ProgressBar::with_draw_target(Some(1), ProgressDrawTarget::stderr());
            if let Ok(style) =
                ProgressStyle::with_template("{prefix} [{bar:30}] {percent:>3}% {msg}")
            {
                bar.set_style(style.progress_chars("=> "));
            }
            bar
        });
        let label = label.into();
        if let Some(b) = &bar {
            b.set_prefix(label.clone());
        }
        ExperimentProgress {
            label,
            bar,
            last_line: None,
            quiet,
        }
    }

    /// Whether updates draw a bar (then poll often; lines need not).
    pub fn is_bar(&self) -> bool {
        self.bar.is_some()
    }

    /// The experiment has run `elapsed_s` of ≈ `planned_s` and is at `p`.
    pub fn update(&mut self, elapsed_s: f64, planned_s: f64, p: Progress) {
        let what = describe(p);
        if let Some(bar) = &self.bar {
            let planned = if planned_s.is_finite() && planned_s > 0.0 {
                planned_s
            } else {
                elapsed_s.max(1.0)
            };
            bar.set_length((planned * 10.0).round().max(1.0) as u64);
            bar.set_position((elapsed_s.min(planned) * 10.0).round() as u64);
            bar.set_message(format!("{elapsed_s:.0} / ≈ {planned:.0} s, {what}"));
            return;
        }
        if self.quiet || self.last_line.is_some_and(|t| t.elapsed() < LINE_EVERY) {
            return;
        }
        self.last_line = Some(Instant::now());
        eprintln!(
            "{}: experiment {elapsed_s:.0} s of ≈ {planned_s:.0} s planned, {what}",
            self.label
        );
    }

    /// The experiment ended: the bar goes; lines need nothing.
    pub fn finish(&mut self) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
        }
    }
}

impl Drop for ExperimentProgress {
    fn drop(&mut self) {
        self.finish();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_experiment_stage_is_described_in_words() {
        let p = |stage, done, total| Progress { stage, done, total };
        assert_eq!(
            describe(p(Stage::RelaySearch, 2, 12)),
            "relay search, test 3 of ≤ 12"
        );
        assert_eq!(
            describe(p(Stage::RelaySlope, 1, 2)),
            "relay slope tests, 1 of 2 done"
        );
        assert_eq!(describe(p(Stage::Sine, 19, 20)), "sine, period 20 of 20");
        assert_eq!(describe(p(Stage::StepReturn, 0, 0)), "step return");
    }
}
