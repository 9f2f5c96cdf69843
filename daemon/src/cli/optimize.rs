//! `fractune optimize robot2link`: per-joint FOPID for the two-link arm by a
//! seeded evolutionary search (Table 3 penalty + tracking), against an
//! integer PID optimised the same way (the shape of Table 5).

use super::output::print_json;
use crate::cli::robot::{self, ArmDesign, GAIN_BOUNDS};
use anyhow::{Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use fractune_drivers::sim::arm::ArmParameters;
use fractune_tuning::optimize::commensurate::Zones;
use fractune_tuning::optimize::{DeSettings, differential_evolution};
use serde_json::{Map, Value, json};

/// `fractune optimize`.
#[derive(Debug, Args)]
pub struct OptimizeArgs {
    /// Problem.
    #[command(subcommand)]
    pub problem: Problem,
}

/// Optimisation problems.
#[derive(Debug, Subcommand)]
pub enum Problem {
    /// FOPID for the two-link arm (fopid-multilink-robot-stability paper).
    Robot2link(Robot2linkArgs),
    /// The paper's task-space move as joint setpoints, a CSV for `ctl follow`
    /// (`t,joint1,joint2`: the quintic straight line (500, 320) mm → (200,
    /// 600) mm in 1 s through the inverse kinematics, eq. 4-5).
    ArmMove(ArmMoveArgs),
    /// One HTML page comparing live runs of the move (`ctl follow --arm
    /// --trace` traces): task-space MSE in x and y per run, the ratios to the
    /// first, the gripper's path and the errors over time.
    ArmReport(super::arm_report::ArmReportArgs),
}

/// `fractune optimize arm-move`.
#[derive(Debug, Args)]
pub struct ArmMoveArgs {
    /// Samples per second.
    #[arg(long, default_value_t = 1000.0, value_parser = super::parse_finite)]
    pub rate_hz: f64,
    /// Time at the start pose before the move (s).
    #[arg(long, default_value_t = 0.0, value_parser = super::parse_finite)]
    pub hold_s: f64,
    /// Time after the move (s): the paper's run is the move plus 0.5 s.
    #[arg(long, default_value_t = robot::RUN_TIME - robot::MOVE_TIME, value_parser = super::parse_finite)]
    pub settle_s: f64,
    /// Column names of the two joints' axes.
    #[arg(long, default_value = "joint1,joint2")]
    pub axes: String,
}

/// Penalty zones.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ZonesArg {
    /// Two-zone penalty (Table 3, left).
    Two,
    /// Three-zone penalty (Table 3, right).
    Three,
    /// Both, each its own search.
    Both,
}

/// `fractune optimize robot2link`.
#[derive(Debug, Args)]
pub struct Robot2linkArgs {
    /// Seed of the evolutionary search.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Penalty zones.
    #[arg(long, value_enum, default_value = "both")]
    pub zones: ZonesArg,
    /// Candidates per generation (4 to 1000: differential evolution mixes
    /// three others into each).
    #[arg(long, default_value_t = 24, value_parser = parse_population)]
    pub population: usize,
    /// Generations (1 to 10000).
    #[arg(long, default_value_t = 40, value_parser = parse_generations)]
    pub generations: usize,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

fn parse_in(s: &str, lo: usize, hi: usize, why: &str) -> Result<usize, String> {
    let n = super::parse_count(s)?;
    if (lo..=hi).contains(&n) {
        Ok(n)
    } else {
        Err(format!("`{s}` must be in {lo}..={hi}{why}"))
    }
}

fn parse_population(s: &str) -> Result<usize, String> {
    parse_in(
        s,
        4,
        1000,
        " (differential evolution mixes three other candidates into each)",
    )
}

fn parse_generations(s: &str) -> Result<usize, String> {
    parse_in(s, 1, 10_000, "")
}

/// Runs `fractune optimize`.
pub fn run(a: OptimizeArgs) -> Result<()> {
    match a.problem {
        Problem::Robot2link(r) => robot2link(r),
        Problem::ArmMove(m) => arm_move(&m),
        Problem::ArmReport(r) => super::arm_report::run(&r),
    }
}

/// Prints the paper's move as joint setpoints (CSV on stdout).
fn arm_move(m: &ArmMoveArgs) -> Result<()> {
    if !(1.0..=20_000.0).contains(&m.rate_hz) {
        bail!("--rate-hz {} must be in [1, 20000]", m.rate_hz);
    }
    for (flag, v) in [("--hold-s", m.hold_s), ("--settle-s", m.settle_s)] {
        if !(0.0..=3600.0).contains(&v) {
            bail!("{flag} {v} must be in [0, 3600]");
        }
    }
    let names: Vec<&str> = m.axes.split(',').map(str::trim).collect();
    if names.len() != 2 || names.iter().any(|n| n.is_empty()) {
        bail!(
            "--axes `{}` must name two axes: joint 1's, joint 2's",
            m.axes
        );
    }
    let p = ArmParameters::default();
    let total = m.hold_s + robot::MOVE_TIME + m.settle_s;
    let n = (total * m.rate_hz).round() as usize;
    let mut out = format!("t,{},{}\n", names[0], names[1]);
    for k in 0..=n {
        let t = k as f64 / m.rate_hz;
        let q = robot::joints_at(&p, (t - m.hold_s).max(0.0))?;
        out.push_str(&format!("{t},{},{}\n", q[0], q[1]));
    }
    print!("{out}");
    Ok(())
}

fn describe(p: &ArmParameters, d: &ArmDesign, zones: Zones, evaluations: usize) -> Result<Value> {
    let Some(t) = robot::track(p, d)? else {
        bail!("the optimised design runs away on the trajectory");
    };
    let (margin, penalty, roots) = robot::stability(p, d, zones)?;
    // How the fractional design was run (the realisation a live axis must
    // pin to reproduce these figures); the integer PID runs as written.
    let discretization = (d.lambda != 1.0 || d.mu != 1.0).then(|| {
        json!({"method": "oustaloup", "order": robot::DISCRETE_ORDER, "wc_rad_s": robot::DISCRETE_WC})
    });
    Ok(json!({
        "discretization": discretization,
        "joints": d.joints,
        "lambda": d.lambda,
        "mu": d.mu,
        "mse_x": t.mse_x,
        "mse_y": t.mse_y,
        "max_error_m": t.max_error,
        "matignon_margin_rad": margin,
        "stable": margin > 0.0,
        "penalty": penalty,
        "roots": roots,
        "evaluations": evaluations,
    }))
}

fn robot2link(a: Robot2linkArgs) -> Result<()> {
    let p = ArmParameters::default();
    let settings = DeSettings {
        population: a.population,
        generations: a.generations,
        seed: a.seed,
        ..DeSettings::default()
    };
    let mut out = Map::new();
    let zones: Vec<(Zones, &str)> = match a.zones {
        ZonesArg::Two => vec![(Zones::Two, "fopid_two_zone")],
        ZonesArg::Three => vec![(Zones::Three, "fopid_three_zone")],
        ZonesArg::Both => vec![
            (Zones::Two, "fopid_two_zone"),
            (Zones::Three, "fopid_three_zone"),
        ],
    };
    let mut fo_bounds = GAIN_BOUNDS.to_vec();
    fo_bounds.push([0.05, 0.95]);
    fo_bounds.push([0.05, 0.95]);
    for (z, key) in &zones {
        let best = differential_evolution(&fo_bounds, &settings, |x| {
            robot::cost(&p, &robot::fractional(x), *z)
        });
        out.insert(
            (*key).into(),
            describe(&p, &robot::fractional(&best.x), *z, best.evaluations)?,
        );
    }
    let pid_zones = zones[0].0;
    let best = differential_evolution(&GAIN_BOUNDS, &settings, |x| {
        robot::cost(&p, &robot::integer(x), pid_zones)
    });
    out.insert(
        "pid".into(),
        describe(&p, &robot::integer(&best.x), pid_zones, best.evaluations)?,
    );
    out.insert(
        "arm".into(),
        json!({"l1": p.l1, "l2": p.l2, "m1": p.m1, "m2": p.m2, "m3": p.m3, "damping": p.damping,
               "trajectory": {"from_m": robot::START, "to_m": robot::END, "move_s": robot::MOVE_TIME, "run_s": robot::RUN_TIME},
               "ts": robot::TS}),
    );
    out.insert("seed".into(), json!(a.seed));
    if a.json {
        return print_json(&out);
    }
    println!(
        "two-link arm, trajectory (500, 320) mm → (200, 600) mm in 1 s; mean squared tracking errors (m²):"
    );
    println!(
        "  {:<18} {:>12} {:>12} {:>10} {:>8} {:>8}",
        "controller", "MSE x", "MSE y", "margin", "λ", "μ"
    );
    for (k, v) in &out {
        if let Some(mx) = v.get("mse_x").and_then(Value::as_f64) {
            println!(
                "  {:<18} {:>12.4e} {:>12.4e} {:>10.4} {:>8} {:>8}",
                k,
                mx,
                v["mse_y"].as_f64().unwrap_or(f64::NAN),
                v["matignon_margin_rad"].as_f64().unwrap_or(f64::NAN),
                v["lambda"],
                v["mu"]
            );
        }
    }
    Ok(())
}
