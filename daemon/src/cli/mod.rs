//! Command-line interface: argument definitions and dispatch.

pub mod analyze;
pub mod arm_report;
pub mod autotune;
pub mod bench;
mod bench_axes;
pub mod bench_drive;
pub mod bench_retune;
pub mod csv;
pub mod ctl;
pub mod design;
pub mod discretize;
pub mod gateway;
pub mod generate;
pub mod identify;
pub mod load;
pub mod optimize;
pub mod output;
mod progress;
pub mod robot;
pub mod run;
pub mod sim_drive;
pub mod simulate;

use clap::{Parser, Subcommand};
use num_complex::Complex64;

/// fractune: auto-tunes and runs fractional-order controllers.
#[derive(Debug, Parser)]
#[command(name = "fractune", version, about, long_about = None, propagate_version = true)]
pub struct Cli {
    /// What to do (default: `run` on the embedded simulator).
    #[command(subcommand)]
    pub command: Option<Command>,
}

/// Top-level subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the daemon's control loops (default config: the embedded simulator).
    Run(run::RunArgs),
    /// Talk to a running daemon: status, setpoint, retunes (tune, abort, apply,
    /// rollback, report), live telemetry.
    Ctl(ctl::CtlArgs),
    /// Validate a daemon configuration, reporting every error with file:line:col and key.
    CheckConfig(run::CheckConfigArgs),
    /// Design a controller from a specification (ωc, PM) and plant data.
    Design(design::DesignArgs),
    /// Margins, crossovers and closed-loop stability of a plant and a controller.
    Analyze(analyze::AnalyzeArgs),
    /// Discrete IIR (second-order sections, eq. 28 recurrence) of a controller.
    Discretize(discretize::DiscretizeArgs),
    /// FOPDT/SOPDT model from a step-response record (CSV).
    Identify(identify::IdentifyArgs),
    /// Closed-loop step of a discrete controller against the continuous FO loop.
    Simulate(simulate::SimulateArgs),
    /// Auto-tune on the simulated drive: experiment → estimate → design → check → discretise.
    Autotune(autotune::AutotuneArgs),
    /// Controller optimisation problems (the two-link arm FOPID of the multilink paper).
    Optimize(optimize::OptimizeArgs),
    /// Benchmarks (`bench loop`: the loop thread's timing against a tokio interval).
    Bench(bench::BenchArgs),
    /// Serve a simulated drive as a real peer (Modbus TCP / RTU), with fault injection.
    SimDrive(sim_drive::SimDriveArgs),
    /// Serve one local client's `ctl` request on stdin/stdout (started by
    /// fractune-ctl.socket for users in the group `fractune`).
    Gateway(gateway::GatewayArgs),
    /// Write the man pages and shell completions (for packaging).
    Generate(generate::GenerateArgs),
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    let Some(command) = cli.command else {
        return run::run(run::RunArgs {
            config: None,
            duration: None,
            json: false,
            metrics: None,
        });
    };
    match command {
        Command::Run(a) => run::run(a),
        Command::CheckConfig(a) => run::check(a),
        Command::Ctl(a) => ctl::run(a),
        Command::Design(a) => design::run(a),
        Command::Analyze(a) => analyze::run(a),
        Command::Discretize(a) => discretize::run(a),
        Command::Identify(a) => identify::run(a),
        Command::Simulate(a) => simulate::run(a),
        Command::Autotune(a) => autotune::run(a),
        Command::Optimize(a) => optimize::run(a),
        Command::Bench(a) => bench::run(a),
        Command::SimDrive(a) => sim_drive::run(a),
        Command::Gateway(a) => gateway::serve(a),
        Command::Generate(a) => generate::run(a),
    }
}

/// Parses `RE,IM` into a complex number.
pub fn parse_complex(s: &str) -> Result<Complex64, String> {
    let mut parts = s.split(',');
    let (Some(re), Some(im), None) = (parts.next(), parts.next(), parts.next()) else {
        return Err(format!(
            "expected RE,IM (two numbers separated by a comma), got `{s}`"
        ));
    };
    let num = |t: &str| {
        t.trim()
            .parse::<f64>()
            .map_err(|_| format!("`{}` is not a number", t.trim()))
            .and_then(|v| {
                if v.is_finite() {
                    Ok(v)
                } else {
                    Err(format!("`{}` is not finite", t.trim()))
                }
            })
    };
    Ok(Complex64::new(num(re)?, num(im)?))
}

/// A positive finite number (durations, periods).
pub fn parse_positive(s: &str) -> Result<f64, String> {
    let v = parse_finite(s)?;
    if v > 0.0 {
        Ok(v)
    } else {
        Err(format!("`{s}` must be positive"))
    }
}

/// The sampling periods the tools accept (s): below 1 µs every pole of a
/// discretisation sits on z = 1 in f64 and the sample counts overflow;
/// above 10 s no drive loop runs.
pub const PERIOD_RANGE: [f64; 2] = [1e-6, 10.0];

/// Refuses a sampling period outside [`PERIOD_RANGE`], naming the flag.
pub fn check_period(flag: &str, ts: f64) -> anyhow::Result<()> {
    let [lo, hi] = PERIOD_RANGE;
    if !(lo..=hi).contains(&ts) {
        anyhow::bail!("{flag} {ts:e} s is outside [{lo:e}, {hi}] s");
    }
    Ok(())
}

/// Refuses a band centre `wc` that the period `ts` cannot resolve
/// meaningfully: ωc·ts must lie in [1e-6, π) (below, the band is a
/// millionth of Nyquist and the fit is rounding; above, beyond Nyquist).
pub fn check_band(wc_flag: &str, wc: f64, ts: f64) -> anyhow::Result<()> {
    let r = wc * ts;
    if !(1e-6..std::f64::consts::PI).contains(&r) {
        anyhow::bail!(
            "{wc_flag} {wc:e} rad/s at ts = {ts:e} s gives ωc·ts = {r:e}: it must be in [1e-6, π) (below, the band is a millionth of the Nyquist frequency; above, beyond it)"
        );
    }
    Ok(())
}

/// A count of at least 1.
pub fn parse_count(s: &str) -> Result<usize, String> {
    match s.trim().parse::<usize>() {
        Ok(n) if n >= 1 => Ok(n),
        Ok(_) => Err(format!("`{s}` must be at least 1")),
        Err(_) => Err(format!("`{s}` is not a whole number")),
    }
}

/// Parses a finite `f64`.
pub fn parse_finite(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("`{s}` is not a number"))?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(format!("`{s}` is not finite"))
    }
}

/// Collapses a clap error to one line (the usage block is left out).
pub fn one_line_clap_error(e: &clap::Error) -> String {
    let text = e.render().to_string();
    let head = text
        .split("\n\nUsage:")
        .next()
        .unwrap_or(&text)
        .split("\n\nFor more information")
        .next()
        .unwrap_or(&text);
    let joined = head.split_whitespace().collect::<Vec<_>>().join(" ");
    format!("{joined} (see --help)")
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn cli_definition_is_consistent() {
        Cli::command().debug_assert();
    }

    #[test]
    fn a_complex_point_parses_as_re_comma_im_or_is_refused_naming_why() {
        assert_eq!(
            parse_complex("-0.5,-0.25").expect("ok"),
            Complex64::new(-0.5, -0.25)
        );
        for (bad, says) in [
            ("1", "expected RE,IM"),
            ("1,2,3", "expected RE,IM"),
            ("1,x", "`x` is not a number"),
            ("1,nan", "nan"),
        ] {
            let e = parse_complex(bad).expect_err(bad);
            assert!(e.contains(says), "{bad}: {e}");
        }
    }

    #[test]
    fn missing_flag_is_one_line() {
        let e = Cli::try_parse_from(["fractune", "design", "zn", "--ku", "3"])
            .expect_err("must be rejected");
        let line = one_line_clap_error(&e);
        assert!(!line.contains('\n'));
        assert!(line.contains("--tu"), "{line}");
    }
}
