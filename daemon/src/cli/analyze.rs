//! `fractune analyze`: margins, crossovers and stability of a loop.

use super::output::{describe, margin_text, print_json};
use super::parse_finite;
use crate::files::{load_controller, load_plant};
use anyhow::Result;
use clap::Args;
use fractune_tuning::{MarginOptions, analyze};
use serde_json::Value;

/// `fractune analyze`.
#[derive(Debug, Args)]
pub struct AnalyzeArgs {
    /// Plant model (file or built-in name).
    #[arg(long)]
    pub plant: String,
    /// Controller TOML (the keys of the `controller` JSON object).
    #[arg(long)]
    pub controller: String,
    /// Lowest frequency scanned (rad/s).
    #[arg(long, default_value_t = 1e-4, value_parser = parse_finite)]
    pub w_min: f64,
    /// Highest frequency scanned (rad/s).
    #[arg(long, default_value_t = 1e4, value_parser = parse_finite)]
    pub w_max: f64,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Runs `fractune analyze`.
pub fn run(a: AnalyzeArgs) -> Result<()> {
    let plant = load_plant(&a.plant)?;
    let controller = load_controller(&a.controller)?;
    let opts = MarginOptions {
        w_min: a.w_min,
        w_max: a.w_max,
        points_per_decade: 60,
    };
    let an = analyze(&plant, &controller, &opts)?;
    let mut v = serde_json::to_value(&an)?;
    if let Value::Object(map) = &mut v {
        map.insert("controller".into(), serde_json::to_value(&controller)?);
        if a.json {
            return print_json(map);
        }
    }
    println!("{}", describe(&controller));
    let f = |x: Option<f64>| x.map_or("none".to_string(), |v| format!("{v:.6}"));
    println!(
        "  gain margin   = {} at {} rad/s (how far the loop gain may rise)",
        margin_text(Some(an.margins.gain_margin_db)),
        f(an.margins.phase_crossover)
    );
    println!(
        "  gain decrease margin = {} (how far it may fall)",
        margin_text(Some(an.margins.gain_decrease_margin_db)),
    );
    println!(
        "  phase margin  = {} deg at {} rad/s",
        f(an.margins.phase_margin_deg),
        f(an.margins.gain_crossover)
    );
    println!(
        "  crossovers    = {} gain, {} phase in [{}, {}] rad/s",
        an.margins.gain_crossovers.len(),
        an.margins.phase_crossovers.len(),
        a.w_min,
        a.w_max
    );
    println!("  stable        = {}", an.stable);
    if let Some(ap) = an.argument_principle.ran() {
        println!(
            "  argument principle: {} RHP poles, modulus margin {:.4}",
            ap.unstable_poles, ap.modulus_margin
        );
    }
    match an.matignon.ran() {
        Some(m) => println!(
            "  Matignon: q = {}, margin {:.4} rad, {} RHP poles",
            m.commensurate_order, m.margin_rad, m.unstable_poles
        ),
        None => println!("  Matignon: not applicable"),
    }
    Ok(())
}
