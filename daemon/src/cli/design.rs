//! `fractune design …`: one subcommand per design method.

use super::output::{controller_value, margin, num, obj, print_human, print_json};
use super::{parse_complex, parse_finite};
use crate::files::load_plant;
use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use fractune_tuning::design::{self, ControllerDerivative, PidType};
use fractune_tuning::frequency::{FrequencyResponse, phase_slope, wrap_pi};
use fractune_tuning::{Controller, MarginOptions, Plant, analyze};
use num_complex::Complex64;
use serde_json::{Map, Value, json};
use std::path::Path;

/// `fractune design`.
#[derive(Debug, Args)]
pub struct DesignArgs {
    /// Design method.
    #[command(subcommand)]
    pub method: Method,
}

/// Design methods.
#[derive(Debug, Subcommand)]
pub enum Method {
    /// FO-KC: FO-PI from P(jωc) and dP/dω (fo-kc paper eq. 1-8).
    FoKc(FoKcArgs),
    /// AFOPI: FO-PI maximising the gain margin for a model (afopi paper eq. 18-24).
    Afopi(AfopiArgs),
    /// Monje–Vinagre PI^λD^μ from relay data: G(jωc) and the phase slope (relay paper eq. 1-13).
    RelayFopid(RelayFopidArgs),
    /// Ziegler–Nichols from the ultimate gain and period.
    Zn(ZnArgs),
    /// Åström–Hägglund: PID from (Ku, Tu) and PM, or PI from a relay point.
    Ah(AhArgs),
    /// SIMC (Skogestad) PI/PID from a FOPDT or overdamped SOPDT model.
    Simc(SimcArgs),
}

/// Options shared by every design.
#[derive(Debug, Args)]
pub struct Common {
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Also write the controller as a controller file (TOML, the keys of the
    /// `controller` object), for `analyze`, `discretize` and `simulate`.
    #[arg(long, value_name = "FILE")]
    pub save: Option<std::path::PathBuf>,
}

/// `design fo-kc`.
#[derive(Debug, Args)]
pub struct FoKcArgs {
    /// Gain crossover frequency ωc (rad/s).
    #[arg(long, value_parser = parse_finite, allow_negative_numbers = true)]
    pub wc: f64,
    /// Phase margin (degrees).
    #[arg(long, value_parser = parse_finite, allow_negative_numbers = true)]
    pub pm: f64,
    /// Plant response P(jωc) as RE,IM (from a sine test).
    #[arg(long, value_parser = parse_complex, allow_hyphen_values = true, required_unless_present = "plant", conflicts_with = "plant")]
    pub plant_response: Option<Complex64>,
    /// Plant slope dP/dω at ωc as RE,IM.
    #[arg(long, value_parser = parse_complex, allow_hyphen_values = true, required_unless_present = "plant", conflicts_with = "plant")]
    pub plant_slope: Option<Complex64>,
    /// Take P(jωc) and dP/dω from a plant model (file or built-in name) instead.
    #[arg(long)]
    pub plant: Option<String>,
    /// Numerical dC/dω (central difference), as the paper did; reproduces 28.71 / 6.44.
    #[arg(long)]
    pub numeric_derivative: bool,
    /// Step of the numerical derivative as a fraction of ωc.
    #[arg(long, default_value_t = 0.1, value_parser = parse_finite)]
    pub derivative_step: f64,
    /// Coarse λ grid step (refined locally afterwards).
    #[arg(long, default_value_t = 1e-3, value_parser = parse_finite)]
    pub lambda_step: f64,
    /// The output flags every design takes.
    #[command(flatten)]
    pub common: Common,
}

/// `design afopi`.
#[derive(Debug, Args)]
pub struct AfopiArgs {
    /// Plant model (file or built-in name).
    #[arg(long)]
    pub plant: String,
    /// Gain crossover frequency ωc (rad/s).
    #[arg(long, value_parser = parse_finite, allow_negative_numbers = true)]
    pub wc: f64,
    /// Phase margin (degrees).
    #[arg(long, value_parser = parse_finite, allow_negative_numbers = true)]
    pub pm: f64,
    /// λ sweep step.
    #[arg(long, default_value_t = 1e-3, value_parser = parse_finite)]
    pub lambda_step: f64,
    /// Smallest λ swept.
    #[arg(long, default_value_t = 0.01, value_parser = parse_finite)]
    pub lambda_min: f64,
    /// Largest λ swept (< 2).
    #[arg(long, default_value_t = 1.999, value_parser = parse_finite)]
    pub lambda_max: f64,
    /// GM search band: ωc/10^d .. ωc·10^d.
    #[arg(long, default_value_t = 2.0, value_parser = parse_finite)]
    pub band_decades: f64,
    /// Include the GM(λ) curve as `sweep: [[lambda, gm_db|null], …]`.
    #[arg(long)]
    pub sweep: bool,
    /// The output flags every design takes.
    #[command(flatten)]
    pub common: Common,
}

/// `design relay-fopid`.
#[derive(Debug, Args)]
pub struct RelayFopidArgs {
    /// Gain crossover frequency ωc (rad/s).
    #[arg(long, value_parser = parse_finite, allow_negative_numbers = true)]
    pub wc: f64,
    /// Phase margin (degrees).
    #[arg(long, value_parser = parse_finite, allow_negative_numbers = true)]
    pub pm: f64,
    /// Plant point G(jωc) as RE,IM (from the relay test).
    #[arg(long, value_parser = parse_complex, allow_hyphen_values = true, conflicts_with_all = ["plant", "plant_magnitude"])]
    pub plant_response: Option<Complex64>,
    /// |G(jωc)| (with --plant-phase-deg), instead of --plant-response.
    #[arg(long, value_parser = parse_finite, requires = "plant_phase_deg", conflicts_with = "plant")]
    pub plant_magnitude: Option<f64>,
    /// arg G(jωc) in degrees (with --plant-magnitude).
    #[arg(long, value_parser = parse_finite, allow_negative_numbers = true, requires = "plant_magnitude")]
    pub plant_phase_deg: Option<f64>,
    /// Phase slope d arg G/dω at ωc, rad/(rad/s).
    #[arg(long, value_parser = parse_finite, allow_negative_numbers = true, required_unless_present = "plant", conflicts_with = "plant")]
    pub phase_slope: Option<f64>,
    /// Take G(jωc) and the slope from a plant model (file or built-in name).
    #[arg(long)]
    pub plant: Option<String>,
    /// μ search step.
    #[arg(long, default_value_t = 1e-3, value_parser = parse_finite)]
    pub mu_step: f64,
    /// First μ tried.
    #[arg(long, default_value_t = 0.05, value_parser = parse_finite)]
    pub mu_start: f64,
    /// Smallest accepted x (0 = the paper's rule "first x > 0").
    #[arg(long, default_value_t = 1e-3, value_parser = parse_finite)]
    pub x_min: f64,
    /// The output flags every design takes.
    #[command(flatten)]
    pub common: Common,
}

/// Controller structure of an integer design.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum Structure {
    /// P only.
    P,
    /// PI.
    Pi,
    /// PID.
    Pid,
}

/// `design zn`.
#[derive(Debug, Args)]
pub struct ZnArgs {
    /// Ultimate gain Ku.
    #[arg(long, value_parser = parse_finite, allow_negative_numbers = true)]
    pub ku: f64,
    /// Ultimate period Tu (s).
    #[arg(long, value_parser = parse_finite, allow_negative_numbers = true)]
    pub tu: f64,
    /// Controller structure.
    #[arg(long = "type", value_enum, default_value = "pid")]
    pub structure: Structure,
    /// Derivative filter: tf = Td/N (0: none).
    #[arg(long, default_value_t = 10.0, value_parser = parse_finite)]
    pub filter_n: f64,
    /// Evaluate the design on this plant model (margins, stability).
    #[arg(long)]
    pub plant: Option<String>,
    /// The output flags every design takes.
    #[command(flatten)]
    pub common: Common,
}

/// `design ah`.
#[derive(Debug, Args)]
pub struct AhArgs {
    /// PID from (Ku, Tu), or PI from a relay point (--plant-response, --wc).
    #[arg(long = "type", value_enum, default_value = "pid")]
    pub structure: Structure,
    /// Phase margin (degrees).
    #[arg(long, value_parser = parse_finite, allow_negative_numbers = true)]
    pub pm: f64,
    /// Ultimate gain Ku (PID).
    #[arg(long, value_parser = parse_finite, allow_negative_numbers = true)]
    pub ku: Option<f64>,
    /// Ultimate period Tu (PID).
    #[arg(long, value_parser = parse_finite, allow_negative_numbers = true)]
    pub tu: Option<f64>,
    /// Ti/Td ratio α (PID).
    #[arg(long, default_value_t = 4.0, value_parser = parse_finite)]
    pub alpha: f64,
    /// Measured plant point G(jωc) as RE,IM (PI).
    #[arg(long, value_parser = parse_complex, allow_hyphen_values = true)]
    pub plant_response: Option<Complex64>,
    /// Frequency of that point (PI).
    #[arg(long, value_parser = parse_finite, allow_negative_numbers = true)]
    pub wc: Option<f64>,
    /// Derivative filter: tf = Td/N (0: none).
    #[arg(long, default_value_t = 10.0, value_parser = parse_finite)]
    pub filter_n: f64,
    /// Evaluate the design on this plant model.
    #[arg(long)]
    pub plant: Option<String>,
    /// The output flags every design takes.
    #[command(flatten)]
    pub common: Common,
}

/// `design simc`.
#[derive(Debug, Args)]
pub struct SimcArgs {
    /// FOPDT or overdamped SOPDT model (file or built-in name).
    #[arg(long)]
    pub plant: String,
    /// Closed-loop time constant τc (s); default: the model's dead time.
    #[arg(long, value_parser = parse_finite)]
    pub tau_c: Option<f64>,
    /// Derivative filter: tf = Td/N (0: none).
    #[arg(long, default_value_t = 10.0, value_parser = parse_finite)]
    pub filter_n: f64,
    /// The output flags every design takes.
    #[command(flatten)]
    pub common: Common,
}

/// Margins of `controller` on a full model, as result keys.
fn model_keys(
    out: &mut Map<String, Value>,
    plant: &Plant,
    controller: &Controller,
    w_center: f64,
) -> Result<()> {
    let a = analyze(plant, controller, &MarginOptions::around(w_center, 3.0))?;
    out.insert(
        "gain_margin_db".into(),
        margin(Some(a.margins.gain_margin_db)),
    );
    out.insert(
        "gain_decrease_margin_db".into(),
        margin(Some(a.margins.gain_decrease_margin_db)),
    );
    out.insert("phase_margin_deg".into(), num(a.margins.phase_margin_deg));
    out.insert("gain_crossover".into(), num(a.margins.gain_crossover));
    out.insert("phase_crossover".into(), num(a.margins.phase_crossover));
    out.insert("stable".into(), json!(a.stable));
    Ok(())
}

/// Design-point keys when only `P(jωc)` is known.
fn point_keys(out: &mut Map<String, Value>, p: Complex64, controller: &Controller, wc: f64) {
    let l = p * controller.response(wc);
    out.insert(
        "phase_margin_deg".into(),
        json!(wrap_pi(l.arg() + std::f64::consts::PI).to_degrees()),
    );
    out.insert("gain_crossover".into(), json!(wc));
    out.insert("loop_magnitude_at_wc".into(), json!(l.norm()));
}

fn emit(
    mut out: Map<String, Value>,
    method: &str,
    controller: &Controller,
    common: &Common,
) -> Result<()> {
    out.insert("method".into(), json!(method));
    out.insert("controller".into(), controller_value(controller)?);
    if let Some(path) = &common.save {
        let body = toml::to_string(controller)?;
        let text = format!("# fractune design {method}\n{body}");
        std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))?;
    }
    if common.json {
        print_json(&out)
    } else {
        print_human(&out, controller);
        Ok(())
    }
}

/// Runs `fractune design`.
pub fn run(args: DesignArgs) -> Result<()> {
    let (plant, common) = match &args.method {
        Method::FoKc(a) => (a.plant.as_deref(), &a.common),
        Method::Afopi(a) => (Some(a.plant.as_str()), &a.common),
        Method::RelayFopid(a) => (a.plant.as_deref(), &a.common),
        Method::Zn(a) => (a.plant.as_deref(), &a.common),
        Method::Ah(a) => (a.plant.as_deref(), &a.common),
        Method::Simc(a) => (Some(a.plant.as_str()), &a.common),
    };
    if let Some(save) = &common.save {
        let inputs: Vec<_> = plant
            .map(|p| ("--plant", Path::new(p)))
            .into_iter()
            .collect();
        crate::inputs::guard_outputs(&inputs, &[("--save", save.as_path())])?;
    }
    match args.method {
        Method::FoKc(a) => fo_kc(a),
        Method::Afopi(a) => afopi(a),
        Method::RelayFopid(a) => relay_fopid(a),
        Method::Zn(a) => zn(a),
        Method::Ah(a) => ah(a),
        Method::Simc(a) => simc(a),
    }
}

fn fo_kc(a: FoKcArgs) -> Result<()> {
    let plant = a.plant.as_deref().map(load_plant).transpose()?;
    let (p, dp) = match (&plant, a.plant_response, a.plant_slope) {
        (Some(pl), _, _) => (pl.response(a.wc), pl.derivative(a.wc)),
        (None, Some(p), Some(dp)) => (p, dp),
        _ => bail!("give --plant-response and --plant-slope, or --plant"),
    };
    let mut spec = design::FoKcSpec::new(a.wc, a.pm, p, dp);
    spec.lambda_step = a.lambda_step;
    if a.numeric_derivative {
        spec.derivative = ControllerDerivative::Numeric {
            relative_step: a.derivative_step,
        };
    }
    let d = design::fo_kc(&spec)?;
    let mut out = obj(vec![
        (
            "forbidden_region",
            json!({"center": d.forbidden_center, "radius": d.forbidden_radius}),
        ),
        ("border_slope", json!(d.border_slope)),
        ("loop_slope", json!(d.loop_slope)),
        ("slope_error", json!(d.slope_error)),
        ("relaxed", json!(d.relaxed)),
        (
            "derivative",
            json!(if a.numeric_derivative {
                "numeric"
            } else {
                "analytic"
            }),
        ),
    ]);
    match &plant {
        Some(pl) => model_keys(&mut out, pl, &d.controller, a.wc)?,
        None => point_keys(&mut out, p, &d.controller, a.wc),
    }
    emit(out, "fo-kc", &d.controller, &a.common)
}

fn afopi(a: AfopiArgs) -> Result<()> {
    let plant = load_plant(&a.plant)?;
    let spec = design::AfopiSpec {
        wc: a.wc,
        pm_deg: a.pm,
        lambda_step: a.lambda_step,
        lambda_min: a.lambda_min,
        lambda_max: a.lambda_max,
        band_decades: a.band_decades,
    };
    let d = design::afopi(&plant, &spec)?;
    let mut out = obj(vec![
        ("lambda_feasible_min", json!(d.lambda_feasible_min)),
        ("required_lag_deg", json!(d.required_lag_rad.to_degrees())),
    ]);
    model_keys(&mut out, &plant, &d.controller, a.wc)?;
    // AFOPI keeps only λ whose closed loop is stable (argument principle);
    // the wide-band check below must agree, or the design is refused.
    if out.get("stable") == Some(&Value::Bool(false)) {
        bail!(
            "the AFOPI FO-PI for this plant gives an unstable closed loop (argument principle): AFOPI's gain-margin criterion assumes a stable plant{}",
            if plant.poles().iter().any(|p| p.re > 0.0) {
                ", and this one has a pole in the right half-plane"
            } else {
                ""
            }
        );
    }
    // The GM the sweep maximised (band of the paper); where the band holds no
    // phase crossover, the one of the wider analysis (±3 decades) stands: a
    // crossover above the band is a finite margin, not "infinite".
    out.insert(
        "gain_margin_in_band_db".into(),
        margin(Some(d.gain_margin_db)),
    );
    if d.gain_margin_db.is_finite() {
        out.insert("gain_margin_db".into(), margin(Some(d.gain_margin_db)));
        out.insert("phase_crossover".into(), num(Some(d.phase_crossover)));
    } else if let Ok(wide) = analyze(&plant, &d.controller, &MarginOptions::around(a.wc, 6.0)) {
        // Six decades where the dead time allows it (the scan is sized first).
        out.insert(
            "gain_margin_db".into(),
            margin(Some(wide.margins.gain_margin_db)),
        );
        out.insert("phase_crossover".into(), num(wide.margins.phase_crossover));
    }
    if a.sweep {
        // `null` marks an infeasible λ; a margin without a phase crossover in
        // the band is `"infinite"`, never `null`.
        let curve: Vec<Value> = d
            .sweep
            .iter()
            .map(|(l, g)| json!([l, g.map_or(Value::Null, |g| margin(Some(g)))]))
            .collect();
        out.insert("sweep".into(), Value::Array(curve));
    }
    emit(out, "afopi", &d.controller, &a.common)
}

fn relay_fopid(a: RelayFopidArgs) -> Result<()> {
    let plant = a.plant.as_deref().map(load_plant).transpose()?;
    let g = match (
        &plant,
        a.plant_response,
        a.plant_magnitude,
        a.plant_phase_deg,
    ) {
        (Some(pl), _, _, _) => pl.response(a.wc),
        (None, Some(g), _, _) => g,
        (None, None, Some(m), Some(ph)) => Complex64::from_polar(m, ph.to_radians()),
        _ => {
            bail!("give --plant-response, or --plant-magnitude with --plant-phase-deg, or --plant")
        }
    };
    let slope = match (&plant, a.phase_slope) {
        (Some(pl), _) => phase_slope(pl.response(a.wc), pl.derivative(a.wc)),
        (None, Some(v)) => v,
        (None, None) => bail!("give --phase-slope (or --plant)"),
    };
    let mut spec = design::RelayFopidSpec::new(a.wc, a.pm, g, slope);
    spec.mu_step = a.mu_step;
    spec.mu_start = a.mu_start;
    spec.x_min = a.x_min;
    let d = design::relay_fopid(&spec)?;
    // What the design gave up to exist is said, never a silent clamp.
    let mut out = obj(vec![
        ("g_flat", json!(d.g_flat)),
        ("design_point", json!(d.design_point)),
        ("phase_slope", json!(slope)),
        ("hf_gain", json!(d.hf_gain)),
        ("relaxed", json!(d.relaxed)),
    ]);
    match &plant {
        Some(pl) => model_keys(&mut out, pl, &d.controller, a.wc)?,
        None => point_keys(&mut out, g, &d.controller, a.wc),
    }
    emit(out, "relay-fopid", &d.controller, &a.common)
}

fn pid_type(s: Structure) -> PidType {
    match s {
        Structure::P => PidType::P,
        Structure::Pi => PidType::Pi,
        Structure::Pid => PidType::Pid,
    }
}

fn evaluate_optional(
    out: &mut Map<String, Value>,
    plant: Option<&str>,
    c: &Controller,
    w: f64,
) -> Result<()> {
    if let Some(p) = plant {
        model_keys(out, &load_plant(p)?, c, w)?;
    }
    Ok(())
}

fn zn(a: ZnArgs) -> Result<()> {
    let c = design::ziegler_nichols(a.ku, a.tu, pid_type(a.structure), a.filter_n)?;
    let mut out = Map::new();
    evaluate_optional(
        &mut out,
        a.plant.as_deref(),
        &c,
        2.0 * std::f64::consts::PI / a.tu,
    )?;
    emit(out, "zn", &c, &a.common)
}

fn ah(a: AhArgs) -> Result<()> {
    let (c, w) = match a.structure {
        Structure::Pid => {
            let (Some(ku), Some(tu)) = (a.ku, a.tu) else {
                bail!("design ah --type pid needs --ku and --tu")
            };
            (
                design::astrom_hagglund_pid(ku, tu, a.pm, a.alpha, a.filter_n)?,
                2.0 * std::f64::consts::PI / tu,
            )
        }
        Structure::Pi => {
            let (Some(g), Some(w)) = (a.plant_response, a.wc) else {
                bail!("design ah --type pi needs --plant-response and --wc")
            };
            (design::astrom_hagglund_pi(g, w, a.pm)?, w)
        }
        Structure::P => bail!("design ah: --type must be pi or pid"),
    };
    let mut out = Map::new();
    evaluate_optional(&mut out, a.plant.as_deref(), &c, w)?;
    emit(out, "ah", &c, &a.common)
}

fn simc(a: SimcArgs) -> Result<()> {
    let plant = load_plant(&a.plant)?;
    let c = design::simc(&plant, a.tau_c, a.filter_n)?;
    let mut out = Map::new();
    let w = match plant.spec() {
        fractune_tuning::PlantSpec::Fopdt { tau, .. } => 1.0 / tau,
        _ => 1.0,
    };
    model_keys(&mut out, &plant, &c, w)?;
    emit(out, "simc", &c, &a.common)
}
