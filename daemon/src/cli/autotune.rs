//! `fractune autotune`: experiment → estimate → design → check → discretise → verify,
//! against the simulated drive.

use super::output::{describe, margin_text, name_of, print_json};
use super::parse_finite;
use super::progress::ExperimentProgress;
use crate::files::load_plant;
use anyhow::{Result, anyhow, bail};
use clap::{Args, ValueEnum};
use fractune_drivers::sim::{SimOptions, SimulatedAxis};
use fractune_tuning::Plant;
use fractune_tuning::autotune::{
    self, AnyExperiment, Method, Outcome, Request, overshoot_over_gains,
};
use fractune_tuning::error::Compact;
use fractune_tuning::experiment::{Abort, Envelope, Experiment, Progress, Step};
use serde_json::{Value, json};
use std::path::PathBuf;

/// Experiment to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum MethodArg {
    /// Relay with artificial delay → PI^λD^μ.
    Relay,
    /// Single sine test → FO-KC FO-PI.
    Sine,
    /// Step test → identification → AFOPI FO-PI.
    Step,
}

/// `fractune autotune`.
#[derive(Debug, Args)]
pub struct AutotuneArgs {
    /// Plant to simulate (file or built-in name).
    #[arg(long)]
    pub plant: String,
    /// Experiment and design method.
    #[arg(long, value_enum)]
    pub method: MethodArg,
    /// Gain crossover frequency ωc (rad/s).
    #[arg(long, value_parser = parse_finite)]
    pub wc: f64,
    /// Phase margin (degrees).
    #[arg(long, value_parser = parse_finite)]
    pub pm: f64,
    /// Loop and experiment sampling period (s).
    #[arg(long, default_value_t = 0.001, value_parser = parse_finite)]
    pub ts: f64,
    /// Measurement noise σ (output units).
    #[arg(long, default_value_t = 0.0, value_parser = parse_finite)]
    pub noise: f64,
    /// Noise seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Excitation: relay amplitude, sine amplitude or step size.
    #[arg(long, default_value_t = 1.0, value_parser = parse_finite, allow_negative_numbers = true)]
    pub amplitude: f64,
    /// Relay hysteresis (output units). Default: 3 × --noise.
    #[arg(long, value_parser = parse_finite)]
    pub hysteresis: Option<f64>,
    /// Output limit of the experiment (|u| ≤ this). Default: 10 × |amplitude|.
    #[arg(long, value_parser = parse_finite)]
    pub u_limit: Option<f64>,
    /// Largest |y − y0| the experiment may cause.
    #[arg(long, default_value_t = 1e3, value_parser = parse_finite)]
    pub max_deviation: f64,
    /// Longest experiment (s). Default: the experiment's plan (from ωc, or the
    /// step test's settling estimate) × 1.5; a value below the plan is refused
    /// up front with the figure.
    #[arg(long, value_parser = parse_finite)]
    pub max_duration: Option<f64>,
    /// Sine test in closed loop around this P gain. Default: 1 for a plant with
    /// an integrator (the UR10 case), open loop otherwise.
    #[arg(long, value_parser = parse_finite)]
    pub sine_kp: Option<f64>,
    /// Whole periods of the sine test (a slow drift that outlasts them is
    /// modelled, not waited out).
    #[arg(long, default_value_t = 20)]
    pub sine_periods: usize,
    /// Flat trailing window that ends the step test (s).
    #[arg(long, default_value_t = 5.0, value_parser = parse_finite)]
    pub settle_window: f64,
    /// Also report step overshoot over plant gains ×0.7..×1.3 for the design and the baseline.
    #[arg(long)]
    pub gain_sweep: bool,
    /// Write report.json, experiment.csv and SVG plots into this directory.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Most sine periods an autotune runs (a drift is modelled, not waited out).
const MAX_SINE_PERIODS: usize = 1000;

/// Most samples one autotune experiment may record.
const MAX_EXPERIMENT_SAMPLES: f64 = 2e7;

/// Runs `fractune autotune`.
pub fn run(a: AutotuneArgs) -> Result<()> {
    if let Some(dir) = &a.report {
        let outputs: Vec<PathBuf> = crate::report::STAGE_FILES
            .iter()
            .map(|f| dir.join(f))
            .collect();
        let outputs: Vec<(&str, &std::path::Path)> =
            outputs.iter().map(|p| ("--report", p.as_path())).collect();
        crate::inputs::guard_outputs(&[("--plant", std::path::Path::new(&a.plant))], &outputs)?;
    }
    let truth = load_plant(&a.plant)?;
    // The flags are checked by their own names (the experiment would report
    // its internal parameters: `target`, `hysteresis`, `plant_response.re`).
    if a.amplitude == 0.0 {
        bail!("--amplitude must be non-zero");
    }
    // Output-unit figures beyond 1e9 are no drive's (and overflow the
    // envelope built from them).
    for (flag, v) in [
        ("--amplitude", Some(a.amplitude)),
        ("--noise", Some(a.noise)),
        ("--u-limit", a.u_limit),
        ("--hysteresis", a.hysteresis),
        ("--max-deviation", Some(a.max_deviation)),
    ] {
        if let Some(v) = v
            && v.abs() > 1e9
        {
            bail!("{flag} {} is beyond 1e9 (output units)", Compact(v));
        }
    }
    if a.wc <= 0.0 {
        bail!("--wc {} must be positive (rad/s)", a.wc);
    }
    super::check_period("--ts", a.ts)?;
    if !(1..=MAX_SINE_PERIODS).contains(&a.sine_periods) {
        bail!(
            "--sine-periods {} must be in 1..={MAX_SINE_PERIODS}",
            a.sine_periods
        );
    }
    if a.ts <= 0.0 || a.wc >= 0.5 * std::f64::consts::PI / a.ts {
        bail!(
            "--ts {} must be positive and put ωc = {} below half the Nyquist frequency ({:.4} rad/s)",
            Compact(a.ts),
            Compact(a.wc),
            0.5 * std::f64::consts::PI / a.ts
        );
    }
    if !(a.pm > 0.0 && a.pm < 90.0) {
        bail!("--pm {} must be in (0, 90) degrees", a.pm);
    }
    if a.noise < 0.0 {
        bail!("--noise {} must not be negative", a.noise);
    }
    if let Some(h) = a.hysteresis
        && h < 0.0
    {
        bail!("--hysteresis {h} must not be negative");
    }
    if let Some(u) = a.u_limit
        && u <= a.amplitude.abs()
    {
        bail!(
            "--u-limit {u} must exceed |--amplitude| ({}): the experiment swings the output by that much",
            a.amplitude.abs()
        );
    }
    let u_limit = a.u_limit.unwrap_or(10.0 * a.amplitude.abs());
    let method = match a.method {
        MethodArg::Relay => Method::Relay,
        MethodArg::Sine => Method::Sine,
        MethodArg::Step => Method::Step,
    };
    let sine_kp = match (a.sine_kp, truth.integrators()) {
        (Some(k), _) => Some(k),
        (None, 0) => None,
        (None, _) => Some(1.0),
    };
    let mut req = Request {
        method,
        wc: a.wc,
        pm: a.pm,
        ts: a.ts,
        amplitude: a.amplitude,
        hysteresis: a.hysteresis.unwrap_or(3.0 * a.noise),
        envelope: Envelope {
            u_min: -u_limit,
            u_max: u_limit,
            max_deviation: a.max_deviation,
            max_duration: a.max_duration.unwrap_or(f64::INFINITY),
        },
        sine_kp,
        through_controller: false,
        sine_periods: a.sine_periods,
        settle_window: a.settle_window,
        noise_sigma: a.noise,
        output_span: 2.0 * u_limit,
    };
    // The plan first: an envelope that cannot hold it is refused up front,
    // and without --max-duration the plan (× 1.5) is the limit.
    let plan = match a.max_duration {
        Some(_) => req.check_plan("--max-duration")?,
        None => {
            let plan = req.plan();
            req.envelope.max_duration = autotune::PLAN_MARGIN * plan.duration_s;
            plan
        }
    };
    let samples = req.envelope.max_duration / a.ts;
    if samples.is_nan() || samples > MAX_EXPERIMENT_SAMPLES {
        bail!(
            "the experiment may run {:.3e} samples ({} s at --ts {} s): more than {MAX_EXPERIMENT_SAMPLES:e}; raise --ts or lower --max-duration",
            samples,
            Compact(req.envelope.max_duration),
            Compact(a.ts)
        );
    }
    let mut axis = SimulatedAxis::new(
        &truth,
        a.ts,
        SimOptions {
            noise_sigma: a.noise,
            seed: a.seed,
            ..SimOptions::default()
        },
    )?;
    // A bar on a terminal (the simulated time against the plan); nothing
    // with --json or when stderr is not a terminal (the run takes a second).
    let mut shown = ExperimentProgress::new(format!("{} experiment", name_of(&method)), a.json);
    let outcome = if shown.is_bar() {
        autotune_on(&req, &truth, &mut axis, &mut |t, p| {
            shown.update(t, plan.duration_s, p)
        })
    } else {
        autotune_on(&req, &truth, &mut axis, &mut |_, _| {})
    };
    shown.finish();
    let outcome = outcome?;
    let mut report = crate::report::stage::StageReport {
        method: Some(method),
        request: Some(crate::report::request_json(&req)),
        plan: Some(
            json!({"duration_s": plan.duration_s, "max_duration_s": req.envelope.max_duration,
                          "periods_of_wc": outcome.experiment.duration_s * a.wc / (2.0 * std::f64::consts::PI)}),
        ),
        discrete: Some(Value::Object(crate::report::discrete_json(
            &outcome.discrete,
            a.wc,
        )?)),
        ..crate::report::stage::StageReport::of(&outcome)?
    };
    if a.gain_sweep {
        let gains: Vec<f64> = (0..=6).map(|i| 0.7 + 0.1 * f64::from(i)).collect();
        let fo = overshoot_over_gains(&truth, &outcome.controller, a.ts, a.wc, &gains)?;
        let mut sweep = json!({"gains": gains, "overshoot_pct": fo, "spread_pct": spread(&fo)});
        if let Some(b) = &outcome.baseline {
            let bo = overshoot_over_gains(&truth, &b.controller, a.ts, a.wc, &gains)?;
            sweep["baseline_overshoot_pct"] = json!(bo);
            sweep["baseline_spread_pct"] = json!(spread(&bo));
        }
        report.other.insert("iso_damping".into(), sweep);
    }
    let v = serde_json::to_value(&report)?;
    if let Some(dir) = &a.report {
        crate::report::write(dir, &report, &outcome, &truth, a.pm)?;
    }
    if a.json
        && let Value::Object(map) = &v
    {
        return print_json(map);
    }
    let f = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.4}"));
    println!(
        "{} experiment: {:.2} s, {} samples",
        name_of(&method),
        outcome.experiment.duration_s,
        outcome.experiment.samples
    );
    println!("{}", describe(&outcome.controller));
    println!(
        "  predicted: PM {} deg at {} rad/s, GM {}, gain decrease margin {}",
        f(outcome.predicted.phase_margin_deg),
        f(outcome.predicted.gain_crossover),
        margin_text(outcome.predicted.gain_margin_db),
        margin_text(outcome.predicted.gain_decrease_margin_db)
    );
    let vm = &outcome.verified.margins;
    println!(
        "  verified on the true plant: PM {} deg at {} rad/s, GM {}, gain decrease margin {}, step overshoot {:.2} %",
        f(vm.phase_margin_deg),
        f(vm.gain_crossover),
        margin_text(vm.gain_margin_db),
        margin_text(vm.gain_decrease_margin_db),
        outcome.verified.step.overshoot_pct
    );
    println!(
        "  discrete: {} order {} at {} s, band error {:.4} / {:.3} deg",
        name_of(&outcome.discrete.method),
        outcome.discrete.order,
        outcome.discrete.ts,
        outcome.discrete.band_error.max_rel_mag,
        outcome.discrete.band_error.max_phase_deg
    );
    for w in &outcome.warnings {
        println!("  warning: {w}");
    }
    Ok(())
}

fn spread(v: &[f64]) -> f64 {
    let (lo, hi) = v
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    hi - lo
}

/// Drives `exp` against `axis` until it finishes (or `max_samples`).
pub fn drive<E: Experiment>(
    exp: &mut E,
    axis: &mut SimulatedAxis,
    max_samples: usize,
    progress: &mut dyn FnMut(f64, Progress),
) -> Result<E::Result> {
    for k in 0..max_samples {
        let t = axis.time();
        if k % 1000 == 0 {
            progress(t, exp.progress());
        }
        let y = axis.measure();
        match exp.step(t, y) {
            Step::Output(u) => axis.apply(u),
            Step::Done(r) => {
                axis.apply(exp.safe_output());
                return Ok(r);
            }
            Step::Aborted(a) => {
                axis.apply(exp.safe_output());
                return Err(abort_error(&a));
            }
        }
    }
    bail!("experiment still running after {max_samples} samples")
}

fn abort_error(a: &Abort) -> anyhow::Error {
    let reason = serde_json::to_value(&a.reason)
        .map(|v| v.to_string())
        .unwrap_or_else(|_| format!("{:?}", a.reason));
    anyhow!(
        "experiment aborted at t = {:.4} s after {} samples: {reason}",
        a.at,
        a.record.len()
    )
}

/// Runs one autotune on `truth` (simulated as `axis`, from rest);
/// `progress` sees the simulated time and the experiment's progress.
pub fn autotune_on(
    req: &Request,
    truth: &Plant,
    axis: &mut SimulatedAxis,
    progress: &mut dyn FnMut(f64, Progress),
) -> Result<Outcome> {
    let max_samples = (req.envelope.max_duration / req.ts).ceil() as usize + 10;
    let mut running = AnyExperiment::start(req, 0.0, 0.0)?;
    let finished = drive(&mut running, axis, max_samples, progress)?;
    Ok(autotune::verify_design(
        req,
        autotune::design(req, finished)?,
        truth,
    )?)
}
