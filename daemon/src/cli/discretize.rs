//! `fractune discretize`: from a controller file to the sections the loop runs.

use super::output::{name_of, print_json};
use super::parse_finite;
use crate::files::{load_controller, load_plant};
use crate::report::plot::{self, Curve};
use anyhow::{Result, bail};
use clap::{Args, ValueEnum};
use fractune_tuning::auto_discrete::{self as auto, AutoChoice, LoopCheck};
use fractune_tuning::discrete::{
    DiscreteCoefficients, Discretization, DiscretizeSpec, Method, band, discretize,
    structure_response,
};
use fractune_tuning::frequency::{FrequencyResponse, logspace};
use fractune_tuning::margins::{MarginOptions, OpenLoop, margins};
use fractune_tuning::simulate::{SimulationSpec, closed_loop, continuous_reference, output_mse};
use fractune_tuning::{Controller, Plant};
use serde_json::json;

/// Discretisation methods.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum MethodArg {
    /// Every method and order; the lowest in-band error (closest closed loop with --plant).
    Auto,
    /// Direct fit through the eq. 25 operator, α searched in [0, 1] unless --alpha.
    Nrtf,
    /// Oustaloup on the fractional remainder + Tustin pre-warped at ωc.
    Oustaloup,
    /// Refined (Xue) Oustaloup on the fractional remainder + pre-warped Tustin.
    RefinedOustaloup,
    /// Continued-fraction expansion of the eq. 25 operator (Al-Alaoui unless --alpha).
    Cfe,
    /// Grünwald–Letnikov sum with memory --memory (an FIR).
    Gl,
}

/// Options shared by `discretize` and `simulate`.
#[derive(Debug, Args)]
pub struct DiscreteOptions {
    /// Method.
    #[arg(long, value_enum, default_value = "auto")]
    pub method: MethodArg,
    /// Approximation order N (default 5; with auto: the orders searched, 2..8
    /// unless given).
    #[arg(long)]
    pub order: Option<usize>,
    /// Operator parameter α of eq. 25 in [0, 1] (cfe, nrtf).
    #[arg(long, value_parser = parse_finite)]
    pub alpha: Option<f64>,
    /// Grünwald–Letnikov memory length in samples (gl).
    #[arg(long)]
    pub memory: Option<usize>,
    /// Crossover frequency ωc (rad/s): pre-warping point and band centre.
    /// Default: the loop's gain crossover with --plant, else the FO-PI corner ki^(1/λ).
    #[arg(long, value_parser = parse_finite)]
    pub wc: Option<f64>,
    /// Lower output limit of the controller.
    #[arg(long, default_value_t = f64::NEG_INFINITY, allow_negative_numbers = true)]
    pub u_min: f64,
    /// Upper output limit of the controller.
    #[arg(long, default_value_t = f64::INFINITY, allow_negative_numbers = true)]
    pub u_max: f64,
}

/// `fractune discretize`.
#[derive(Debug, Args)]
pub struct DiscretizeArgs {
    /// Controller TOML (the keys of the `controller` JSON object).
    #[arg(long)]
    pub controller: String,
    /// Sampling period (s).
    #[arg(long, value_parser = parse_finite)]
    pub ts: f64,
    /// Plant (file or built-in name): closed-loop check against the continuous loop.
    #[arg(long)]
    pub plant: Option<String>,
    /// Method, order and limits.
    #[command(flatten)]
    pub discrete: DiscreteOptions,
    /// Write an SVG Bode plot of the exact and the discrete controller.
    #[arg(long)]
    pub plot: Option<String>,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// The crossover used as pre-warping point and band centre.
pub fn crossover(o: &DiscreteOptions, c: &Controller, plant: Option<&Plant>) -> Result<f64> {
    if let Some(w) = o.wc {
        return Ok(w);
    }
    if let Some(p) = plant {
        let m = margins(
            &OpenLoop::new(p, c),
            &MarginOptions {
                w_min: 1e-4,
                w_max: 1e4,
                points_per_decade: 60,
            },
        )?;
        if let Some(w) = m.gain_crossover {
            return Ok(w);
        }
    }
    match *c {
        Controller::FoPi { ki, lambda, .. } | Controller::FoPid { ki, lambda, .. } => {
            Ok(ki.powf(1.0 / lambda))
        }
        _ => bail!("--wc is needed for a `{}` controller", c.kind()),
    }
}

/// A discretisation by the chosen method; `auto` also returns what it compared.
pub fn build(
    o: &DiscreteOptions,
    c: &Controller,
    ts: f64,
    wc: f64,
    check: Option<LoopCheck<'_>>,
) -> Result<(Discretization, Option<AutoChoice>)> {
    super::check_period("--ts", ts)?;
    super::check_band("--wc", wc, ts)?;
    if o.u_min >= o.u_max {
        bail!(
            "--u-min ({}) must be below --u-max ({}): they are the output limits",
            o.u_min,
            o.u_max
        );
    }
    let (d, choice) = build_unchecked(o, c, ts, wc, check)?;
    // An approximation that misses the controller in its own band is no
    // discretisation (a --ts of 1e-12 s puts every pole on z = 1 in f64).
    let e = d.band_error;
    let message = || {
        format!(
            "the {} discretisation at ts = {ts:e} s misses the controller by {:.0} % in magnitude over [{:.4}, {:.4}] rad/s: choose a sampling period nearer the loop's (π/ts = {:.3e} rad/s against ωc = {wc})",
            method_name(d.method),
            100.0 * e.max_rel_mag,
            e.band[0],
            e.band[1],
            std::f64::consts::PI / ts
        )
    };
    if e.max_rel_mag.is_nan() || e.max_rel_mag >= USELESS_BAND_ERROR {
        bail!("{}", message());
    }
    if e.max_rel_mag >= POOR_BAND_ERROR {
        eprintln!("warning: {}", message());
    }
    Ok((d, choice))
}

/// A band error at or above this (99 % in magnitude: nothing of the
/// controller is left) is refused.
const USELESS_BAND_ERROR: f64 = 0.99;
/// Above this (20 %) it is a warning on stderr.
const POOR_BAND_ERROR: f64 = 0.2;

/// The method's name as the CLI spells it.
fn method_name(m: Method) -> String {
    serde_json::to_value(m)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_else(|| format!("{m:?}"))
}

fn build_unchecked(
    o: &DiscreteOptions,
    c: &Controller,
    ts: f64,
    wc: f64,
    check: Option<LoopCheck<'_>>,
) -> Result<(Discretization, Option<AutoChoice>)> {
    let method = match o.method {
        MethodArg::Auto => {
            let orders = o.order.map_or(auto::ORDERS, |n| n..=n);
            let choice = auto::select_orders(c, ts, wc, check, orders)?;
            return Ok((choice.chosen.clone(), Some(choice)));
        }
        MethodArg::Nrtf => Method::Nrtf,
        MethodArg::Oustaloup => Method::Oustaloup,
        MethodArg::RefinedOustaloup => Method::RefinedOustaloup,
        MethodArg::Cfe => Method::Cfe,
        MethodArg::Gl => Method::Gl,
    };
    let d = discretize(
        c,
        &DiscretizeSpec {
            ts,
            wc,
            order: o.order.unwrap_or(5),
            method,
            alpha: o.alpha,
            memory: o.memory,
        },
    )?;
    Ok((d, None))
}

/// The runtime coefficients of a discretisation with the options' limits.
pub fn coefficients(d: &Discretization, o: &DiscreteOptions) -> Result<DiscreteCoefficients> {
    Ok(DiscreteCoefficients::with_fir(
        d.sections.clone(),
        d.fir.clone(),
        d.ts,
        o.u_min,
        o.u_max,
    )?)
}

/// Runs `fractune discretize`.
pub fn run(a: DiscretizeArgs) -> Result<()> {
    if let Some(plot) = &a.plot {
        use std::path::Path;
        let mut inputs = vec![("--controller", Path::new(&a.controller))];
        inputs.extend(a.plant.as_deref().map(|p| ("--plant", Path::new(p))));
        crate::inputs::guard_outputs(&inputs, &[("--plot", Path::new(plot))])?;
    }
    let c = load_controller(&a.controller)?;
    let plant = a.plant.as_deref().map(load_plant).transpose()?;
    let wc = crossover(&a.discrete, &c, plant.as_ref())?;
    let run = SimulationSpec {
        step: 1.0,
        duration: default_duration(wc, plant.as_ref()),
        noise_sigma: 0.0,
        seed: 1,
    };
    let check = plant.as_ref().map(|p| LoopCheck {
        plant: p,
        u_limits: (a.discrete.u_min, a.discrete.u_max),
        run,
    });
    let (d, choice) = build(&a.discrete, &c, a.ts, wc, check)?;
    let mut out = crate::report::discrete_json(&d, wc)?;
    let mut loop_mse = choice.as_ref().and_then(|ch| ch.closed_loop_mse);
    if let (Some(p), None) = (&plant, loop_mse) {
        let coeffs = coefficients(&d, &a.discrete)?;
        let discrete = closed_loop(p, &coeffs, &run)?;
        let reference =
            continuous_reference(p, &c, wc, a.ts, (a.discrete.u_min, a.discrete.u_max), &run)?;
        loop_mse = Some(output_mse(&discrete, &reference));
    }
    if let Some(m) = loop_mse {
        out.insert("closed_loop_mse".into(), json!(m));
    }
    if let Some(ch) = &choice {
        out.insert("candidates".into(), serde_json::to_value(&ch.tried)?);
    }
    if let Some(path) = &a.plot {
        bode_plot(path, &c, &d, wc)?;
    }
    if a.json {
        return print_json(&out);
    }
    let alpha = d.alpha.map_or(String::new(), |x| format!(", alpha {x}"));
    println!(
        "{} order {}{alpha} at ts = {} s, band centre {wc} rad/s: {} sections{}",
        name_of(&d.method),
        d.order,
        d.ts,
        d.sections.len(),
        if d.fir.is_empty() {
            String::new()
        } else {
            format!(" + {} FIR taps", d.fir.len())
        }
    );
    for s in &d.sections {
        println!("  b = {:?}  a = [1, {}, {}]", s.b, s.a[0], s.a[1]);
    }
    println!(
        "  band [{:.4}, {:.4}] rad/s: max |Δ|H||/|C| = {:.4}, max |Δ arg| = {:.3} deg",
        d.band_error.band[0],
        d.band_error.band[1],
        d.band_error.max_rel_mag,
        d.band_error.max_phase_deg
    );
    if let Some(m) = loop_mse {
        println!("  closed-loop step MSE against the continuous loop: {m:.4e}");
    }
    if let Some(ch) = &choice {
        println!("  auto compared {} candidates", ch.tried.len());
    }
    Ok(())
}

/// A step run long enough to settle: four periods of ωc plus five dead times.
pub fn default_duration(wc: f64, plant: Option<&Plant>) -> f64 {
    4.0 * std::f64::consts::TAU / wc + 5.0 * plant.map_or(0.0, Plant::delay)
}

fn bode_plot(path: &str, c: &Controller, d: &Discretization, wc: f64) -> Result<()> {
    let [lo, hi] = band(wc, d.ts);
    let ws = logspace(lo, hi, 300);
    let exact: Vec<_> = ws.iter().map(|&w| (w, c.response(w))).collect();
    let disc: Vec<_> = ws
        .iter()
        .map(|&w| (w, structure_response(&d.sections, &d.fir, w, d.ts)))
        .collect();
    let db = |v: &[(f64, num_complex::Complex64)]| -> Vec<(f64, f64)> {
        v.iter()
            .map(|(w, h)| (*w, 20.0 * h.norm().log10()))
            .collect()
    };
    let deg = |v: &[(f64, num_complex::Complex64)]| -> Vec<(f64, f64)> {
        v.iter().map(|(w, h)| (*w, h.arg().to_degrees())).collect()
    };
    plot::bode(
        path,
        &format!(
            "{} order {} at ts = {} s",
            name_of(&d.method),
            d.order,
            d.ts
        ),
        "C",
        &[
            Curve {
                name: "exact C(jω)",
                points: db(&exact),
            },
            Curve {
                name: "discrete",
                points: db(&disc),
            },
        ],
        &[
            Curve {
                name: "exact C(jω)",
                points: deg(&exact),
            },
            Curve {
                name: "discrete",
                points: deg(&disc),
            },
        ],
    )
}
