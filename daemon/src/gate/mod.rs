//! The gate: a controller drives an axis only if its margins pass the
//! axis's `[axis.apply]` minimums and its loop is known to be stable
//! ([`judge`]); [`door`] is the one function every controller goes through
//! on its way to an axis (the configured one, a restored one, a staged
//! design, a rollback target).
//!
//! The margins come from the best evidence available: an identified model
//! (step test), else the one measured point (relay, sine: phase margin only),
//! completed and checked by the axis's own model (the simulator's plant or a
//! real drive's configured `model`). A quantity nobody can check (gain margin
//! and stability of a one-point design on a real drive without a model)
//! fails the gate unless `allow_unknown_gm` is set.

pub mod door;

use crate::config::ApplyConfig;
use fractune_tuning::autotune::LoopMargins;
use fractune_tuning::simulate::StepMetrics;
use serde::Serialize;

/// The design's discrete loop run with the axis's output limits.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SaturatedCheck {
    /// Setpoint step.
    pub step: f64,
    /// Output limits.
    pub u_limits: (f64, f64),
    /// What it did.
    pub metrics: StepMetrics,
    /// Longest settling time allowed (s): `apply.max_settling_periods` ×
    /// 2π/ωc.
    pub settling_limit_s: f64,
}

/// The control effort of a design: what noise and a setpoint step make the
/// output do.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Effort {
    /// Peak gain of the discrete controller over `(0, π/Ts]`: what the
    /// output sees of measurement noise (and of a late or wrong sample).
    pub noise_gain: f64,
    /// Measurement noise σ the loop sees (0: none measured).
    pub noise_sigma: f64,
    /// Largest `noise_sigma × noise_gain` allowed: 5 % of the output span.
    pub noise_limit: f64,
    /// Peak |u| of the linear (unlimited) loop for the check step.
    pub peak_output: f64,
    /// Largest `peak_output` allowed: `apply.max_kick_ratio` × |C(jωc)| ×
    /// |check step| (the kick of a derivative term against the loop's gain).
    pub peak_limit: f64,
}

impl Effort {
    /// The effort of `d` (the discrete controller, whose gain at ωc is
    /// `gain_at_wc`) with the linear peak output `peak_output` of a check
    /// step `step`, on an axis with `u_limits`.
    pub fn of(
        (sections, fir, ts): (&[fractune_tuning::discrete::Section], &[f64], f64),
        noise_sigma: f64,
        (peak_output, step): (f64, f64),
        gain_at_wc: f64,
        u_limits: (f64, f64),
        max_kick_ratio: f64,
    ) -> Self {
        let nyquist = std::f64::consts::PI / ts;
        let noise_gain = (0..=400)
            .map(|i| nyquist * 10f64.powf(-4.0 * (1.0 - f64::from(i) / 400.0)))
            .map(|w| fractune_tuning::discrete::structure_response(sections, fir, w, ts).norm())
            .fold(0.0, f64::max);
        Effort {
            noise_gain,
            noise_sigma,
            noise_limit: fractune_tuning::autotune::NOISE_SHARE * (u_limits.1 - u_limits.0),
            peak_output,
            peak_limit: max_kick_ratio * gain_at_wc * step.abs(),
        }
    }
}

/// The gate's verdict.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Gate {
    /// Whether `apply` may install the design.
    pub passed: bool,
    /// Phase margin used (deg).
    pub phase_margin_deg: Option<f64>,
    /// Gain margin used (dB): how far the loop gain may rise (`+∞`: no
    /// limit; `None`: unknown).
    #[serde(serialize_with = "fractune_tuning::autotune::serialize_margin_db")]
    pub gain_margin_db: Option<f64>,
    /// Gain decrease margin used (dB): how far it may fall.
    #[serde(serialize_with = "fractune_tuning::autotune::serialize_margin_db")]
    pub gain_decrease_margin_db: Option<f64>,
    /// Closed-loop stability used.
    pub stable: Option<bool>,
    /// Where the margins come from.
    pub basis: String,
    /// The saturated step check, when a plant or model was available.
    pub saturated: Option<SaturatedCheck>,
    /// The control effort check.
    pub effort: Option<Effort>,
    /// Why it failed (empty when passed).
    pub reasons: Vec<String>,
    /// Every check made, passed or not, in order.
    pub checks: Vec<Check>,
}

impl Gate {
    /// One more check, made outside [`judge`] (the coupled arm at a pose):
    /// recorded in order, and a failure fails the gate with its reason.
    pub fn add_check(&mut self, name: &str, value: String, limit: String, failure: Option<String>) {
        self.checks.push(Check {
            name: name.to_string(),
            value,
            limit,
            passed: failure.is_none(),
        });
        if let Some(why) = failure {
            self.passed = false;
            self.reasons.push(why);
        }
    }
}

/// One check of the gate: what was compared with what.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Check {
    /// What is checked (`phase margin`, `gain margin`, `stability`,
    /// `stability on the simulated plant`, …).
    pub name: String,
    /// The figure found, for people (`62.3°`, `infinite`, `unknown`).
    pub value: String,
    /// What it must be (`≥ 45°`).
    pub limit: String,
    /// Whether it passed (an unknown figure the config allows passes).
    pub passed: bool,
}

/// What the margins of a controller are known from.
#[derive(Debug, Clone, Copy)]
pub enum Evidence<'a> {
    /// An experiment's estimate (`predicted`: an identified model's margins,
    /// or one measured point's), checked again on the axis's model when
    /// there is one (`on`: its margins and what it is, e.g. `simulated plant`).
    Experiment {
        /// Margins the experiment's data predict.
        predicted: &'a LoopMargins,
        /// The same controller on the axis's model.
        on: Option<(&'a LoopMargins, &'a str)>,
    },
    /// No experiment (a configured or restored controller): the axis's
    /// model alone.
    Model(&'a LoopMargins, &'a str),
}

/// Which figures of an independent model the gate checks as well.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Also {
    /// Its stability, gain margins and phase margin (an identified model's
    /// design on the axis's model).
    Everything,
    /// Its phase margin (a measured point's design: stability and the gain
    /// margins already come from the model).
    PhaseMargin,
}

/// `unstable (2 RHP poles)`, or `unstable` where the count is not known.
fn unstable_text(m: &LoopMargins) -> String {
    match m.unstable_poles {
        Some(n) => format!("unstable ({n} RHP pole{})", if n == 1 { "" } else { "s" }),
        None => "unstable".into(),
    }
}

/// Judges a controller on `evidence` with the saturated step and the effort
/// checks where a plant or model was available; every check is recorded.
pub fn judge(
    cfg: &ApplyConfig,
    evidence: Evidence,
    saturated: Option<SaturatedCheck>,
    effort: Option<Effort>,
) -> Gate {
    // `source`: where stability and the gain margins come from; `also`: an
    // independent model whose figures must pass too, and which of them.
    let (predicted, source, basis, also) = match evidence {
        Evidence::Experiment { predicted, on } if predicted.stable.is_some() => (
            predicted,
            Some(predicted),
            "identified model".to_string(),
            on.map(|on| (on, Also::Everything)),
        ),
        Evidence::Experiment {
            predicted,
            on: Some((p, checked_on)),
        } => (
            predicted,
            Some(p),
            format!("measured point; gain margin and stability on the {checked_on}"),
            Some(((p, checked_on), Also::PhaseMargin)),
        ),
        Evidence::Experiment {
            predicted,
            on: None,
        } => (predicted, None, "measured point only".to_string(), None),
        Evidence::Model(m, name) => (m, Some(m), name.to_string(), None),
    };
    let stable = source.and_then(|m| m.stable);
    // Both directions: the gain may rise (phase crossovers with |L| < 1) and,
    // in a conditionally stable loop, fall (crossovers with |L| > 1).
    let (up, down) = source.map_or((None, None), |m| {
        (m.gain_margin_db, m.gain_decrease_margin_db)
    });
    let pm = predicted.phase_margin_deg;
    let mut reasons = Vec::new();
    let mut checks = Vec::new();
    let mut check = |name: &str, value: String, limit: String, failure: Option<String>| {
        checks.push(Check {
            name: name.to_string(),
            value,
            limit,
            passed: failure.is_none(),
        });
        reasons.extend(failure);
    };
    let db = |v: Option<f64>| {
        v.map_or("unknown".to_string(), |x| {
            if x.is_finite() {
                format!("{x:.1} dB")
            } else {
                "infinite".into()
            }
        })
    };
    check(
        "phase margin",
        pm.map_or("unknown".into(), |p| format!("{p:.1}°")),
        format!("≥ {}°", cfg.min_pm_deg),
        match pm {
            Some(pm) if pm >= cfg.min_pm_deg => None,
            Some(pm) => Some(format!(
                "phase margin {pm:.1}° is below the minimum {}°",
                cfg.min_pm_deg
            )),
            None => Some("no gain crossover: phase margin unknown".into()),
        },
    );
    check(
        "stability",
        stable.map_or("unknown".into(), |s| if s { "stable".into() } else { "unstable".into() }),
        if cfg.allow_unknown_gm {
            "stable, or unknown (apply.allow_unknown_gm)".into()
        } else {
            "stable".into()
        },
        match stable {
            Some(true) => None,
            Some(false) => Some(format!(
                "the closed loop is {}",
                source.map_or("unstable".into(), unstable_text)
            )),
            None if cfg.allow_unknown_gm => None,
            None => Some(
                "stability unknown (one-point design, no model): run a step test or set apply.allow_unknown_gm"
                    .into(),
            ),
        },
    );
    // Both directions: the gain may rise (phase crossovers with |L| < 1) and,
    // in a conditionally stable loop, fall (crossovers with |L| > 1).
    for (margin, name, way) in [
        (up, "gain margin", "rise"),
        (down, "gain decrease margin", "fall"),
    ] {
        let failure = match margin {
            Some(m) if m >= cfg.min_gm_db => None,
            Some(m) => Some(format!(
                "{name} {m:.1} dB (how far the loop gain may {way}) is below the minimum {} dB",
                cfg.min_gm_db
            )),
            None if cfg.allow_unknown_gm => None,
            None if way == "fall" && up.is_none() => None,
            None => Some(format!("{name} unknown")),
        };
        check(name, db(margin), format!("≥ {} dB", cfg.min_gm_db), failure);
    }
    if let Some(((m, name), what)) = also {
        if what == Also::Everything {
            check(
                &format!("stability on the {name}"),
                match m.stable {
                    Some(true) => "stable".into(),
                    Some(false) => unstable_text(m),
                    None => "unknown".into(),
                },
                "stable".into(),
                (m.stable != Some(true))
                    .then(|| format!("on the {name} the closed loop is {}", unstable_text(m))),
            );
            for (margin, label, way) in [
                (m.gain_margin_db, "gain margin", "rise"),
                (m.gain_decrease_margin_db, "gain decrease margin", "fall"),
            ] {
                check(
                    &format!("{label} on the {name}"),
                    db(margin),
                    format!("≥ {} dB", cfg.min_gm_db),
                    margin.filter(|g| *g < cfg.min_gm_db).map(|g| {
                        format!(
                            "on the {name}, the {label} {g:.1} dB (how far the loop gain may {way}) is below the minimum {} dB",
                            cfg.min_gm_db
                        )
                    }),
                );
            }
        }
        check(
            &format!("phase margin on the {name}"),
            m.phase_margin_deg
                .map_or("unknown".into(), |p| format!("{p:.1}°")),
            format!("≥ {}°", cfg.min_pm_deg),
            match m.phase_margin_deg {
                Some(p) if p >= cfg.min_pm_deg => None,
                Some(p) => Some(format!(
                    "on the {name}, the phase margin {p:.1}° is below the minimum {}°",
                    cfg.min_pm_deg
                )),
                None => Some(format!(
                    "on the {name}, no gain crossover: phase margin unknown"
                )),
            },
        );
    }
    if let Some(s) = &saturated {
        let m = &s.metrics;
        let settled = (m.final_output - s.step).abs() <= 0.05 * s.step.abs();
        let ends = !settled || !m.final_output.is_finite();
        check(
            "saturated step settles",
            format!("ends at {:.4}", m.final_output),
            format!("within 5 % of {}", s.step),
            ends.then(|| {
                format!(
                    "with the output limited to [{}, {}], a step of {} ends at {:.4}: the saturated loop does not settle",
                    s.u_limits.0, s.u_limits.1, s.step, m.final_output
                )
            }),
        );
        if !ends {
            check(
                "saturated step settling time",
                m.settling_time
                    .map_or("never (2 % band)".into(), |t| format!("{t:.3} s")),
                format!(
                    "≤ {:.3} s (apply.max_settling_periods {} × 2π/ωc)",
                    s.settling_limit_s, cfg.max_settling_periods
                ),
                match m.settling_time {
                    Some(t) if t <= s.settling_limit_s => None,
                    Some(t) => Some(format!(
                        "a step of {} settles (2 %) only after {t:.3} s, beyond {:.3} s (apply.max_settling_periods {} × 2π/ωc)",
                        s.step, s.settling_limit_s, cfg.max_settling_periods
                    )),
                    None => Some(format!(
                        "a step of {} does not settle into its 2 % band within the check's window ({} periods of 2π/ωc; it ends at {:.4})",
                        s.step,
                        fractune_tuning::autotune::check_periods(cfg.max_settling_periods),
                        m.final_output
                    )),
                },
            );
            check(
                "saturated step overshoot",
                format!("{:.1} %", m.overshoot_pct),
                format!("≤ {} %", cfg.max_overshoot_pct),
                (m.overshoot_pct > cfg.max_overshoot_pct).then(|| {
                    format!(
                        "with the output limited to [{}, {}], a step of {} overshoots {:.1} % (maximum {} %)",
                        s.u_limits.0, s.u_limits.1, s.step, m.overshoot_pct, cfg.max_overshoot_pct
                    )
                }),
            );
        }
    }
    if let Some(f) = &effort {
        check(
            "noise gain",
            format!("σ × gain = {:.3}", f.noise_sigma * f.noise_gain),
            format!("≤ {:.3} (5 % of the output span)", f.noise_limit),
            (f.noise_sigma * f.noise_gain > f.noise_limit).then(|| {
                format!(
                    "noise gain {:.1}: measurement noise σ {:.3e} moves the output by {:.3} (σ × gain), above 5 % of the output span ({:.3})",
                    f.noise_gain,
                    f.noise_sigma,
                    f.noise_sigma * f.noise_gain,
                    f.noise_limit
                )
            }),
        );
        check(
            "control effort",
            format!("peak output {:.1}", f.peak_output),
            format!("≤ {:.1} (apply.max_kick_ratio × |C(jωc)| × step)", f.peak_limit),
            (f.peak_output.is_nan() || f.peak_output > f.peak_limit).then(|| {
                format!(
                    "control effort: a step of {} asks for a peak output of {:.1}, above apply.max_kick_ratio × |C(jωc)| × the step ({:.1}): a derivative kick that large is noise and late samples amplified",
                    saturated.as_ref().map_or(1.0, |s| s.step),
                    f.peak_output,
                    f.peak_limit
                )
            }),
        );
    }
    Gate {
        passed: reasons.is_empty(),
        phase_margin_deg: pm,
        gain_margin_db: up,
        gain_decrease_margin_db: down,
        stable,
        basis,
        saturated,
        effort,
        reasons,
        checks,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn exp<'a>(predicted: &'a LoopMargins, on: Option<(&'a LoopMargins, &'a str)>) -> Evidence<'a> {
        Evidence::Experiment { predicted, on }
    }

    fn margins(pm: f64, gm: Option<f64>, stable: Option<bool>) -> LoopMargins {
        LoopMargins {
            phase_margin_deg: Some(pm),
            gain_crossover: Some(1.0),
            gain_margin_db: gm,
            gain_decrease_margin_db: gm.map(|_| f64::INFINITY),
            stable,
            loop_magnitude_at_wc: None,
            unstable_poles: None,
        }
    }

    #[test]
    fn passes_only_what_is_checked_and_good() {
        let cfg = ApplyConfig::default();
        assert!(
            judge(
                &cfg,
                exp(&margins(60.0, Some(10.0), Some(true)), None),
                None,
                None
            )
            .passed
        );
        let low_pm = judge(
            &cfg,
            exp(&margins(20.0, Some(10.0), Some(true)), None),
            None,
            None,
        );
        assert!(!low_pm.passed && low_pm.reasons[0].contains("phase margin 20.0°"));
        let low_gm = judge(
            &cfg,
            exp(&margins(60.0, Some(3.0), Some(true)), None),
            None,
            None,
        );
        assert!(!low_gm.passed && low_gm.reasons[0].contains("gain margin 3.0 dB"));
        assert!(
            !judge(
                &cfg,
                exp(&margins(60.0, Some(10.0), Some(false)), None),
                None,
                None
            )
            .passed
        );
        // A one-point design: unknown unless the plant is known or allowed.
        let point = margins(70.0, None, None);
        let g = judge(&cfg, exp(&point, None), None, None);
        assert!(!g.passed && g.reasons.iter().any(|r| r.contains("stability unknown")));
        let on_plant = margins(71.0, Some(12.0), Some(true));
        let g = judge(
            &cfg,
            exp(&point, Some((&on_plant, "simulated plant"))),
            None,
            None,
        );
        assert!(g.passed, "{g:?}");
        assert_eq!(g.phase_margin_deg, Some(70.0));
        let allow = ApplyConfig {
            allow_unknown_gm: true,
            ..ApplyConfig::default()
        };
        assert!(judge(&allow, exp(&point, None), None, None).passed);
        // A conditionally stable loop (integration order above 1): the gain
        // may rise 20 dB and fall 47 dB.
        let conditional = LoopMargins {
            gain_margin_db: Some(20.0),
            gain_decrease_margin_db: Some(47.0),
            ..margins(70.0, None, Some(true))
        };
        let g = judge(&cfg, exp(&conditional, None), None, None);
        assert!(g.passed, "{g:?}");
        assert_eq!(g.gain_margin_db, Some(20.0));
        assert_eq!(g.gain_decrease_margin_db, Some(47.0));
        let fragile = LoopMargins {
            gain_decrease_margin_db: Some(3.0),
            ..conditional
        };
        let g = judge(&cfg, exp(&fragile, None), None, None);
        assert!(!g.passed && g.reasons[0].contains("may fall"), "{g:?}");
        // No phase crossover at all: both infinite, and the JSON says so.
        let open = LoopMargins {
            gain_margin_db: Some(f64::INFINITY),
            gain_decrease_margin_db: Some(f64::INFINITY),
            ..conditional
        };
        let g = judge(&cfg, exp(&open, None), None, None);
        assert!(g.passed, "{g:?}");
        let v = serde_json::to_value(&g).expect("json");
        assert_eq!(v["gain_margin_db"], "infinite");
        assert_eq!(v["gain_decrease_margin_db"], "infinite");
    }

    /// The effort check: the paper's relay lead on the servo kicks ~140 ×
    /// |C(jωc)| and amplifies noise ~10³×: refused with the figures; the
    /// practical design (~20×) passes.
    #[test]
    fn refuses_kicks_and_noise_gains_with_their_figures() {
        let cfg = ApplyConfig::default();
        let good = margins(70.0, Some(12.0), Some(true));
        let effort = |peak: f64, noise_gain: f64| Effort {
            noise_gain,
            noise_sigma: 0.001,
            noise_limit: 1.0,
            peak_output: peak,
            peak_limit: 40.0 * 7.2,
        };
        let ok = judge(&cfg, exp(&good, None), None, Some(effort(139.0, 139.0)));
        assert!(ok.passed, "{ok:?}");
        let kick = judge(&cfg, exp(&good, None), None, Some(effort(1000.0, 139.0)));
        assert!(
            !kick.passed && kick.reasons[0].contains("peak output of 1000.0"),
            "{kick:?}"
        );
        let noisy = judge(&cfg, exp(&good, None), None, Some(effort(139.0, 2000.0)));
        assert!(
            !noisy.passed && noisy.reasons[0].contains("noise gain 2000.0"),
            "{noisy:?}"
        );
    }

    /// A check step that creeps (never settles into its 2 % band, or only
    /// after `max_settling_periods` × 2π/ωc) is refused with the figure, like
    /// one that overshoots; one that settles in time passes.
    #[test]
    fn a_check_step_that_does_not_settle_in_time_is_refused() {
        let cfg = ApplyConfig::default();
        let good = margins(60.0, Some(10.0), Some(true));
        let step = |settling_time: Option<f64>, final_output: f64| SaturatedCheck {
            step: 1.0,
            u_limits: (-10.0, 10.0),
            metrics: StepMetrics {
                overshoot_pct: 5.0,
                rise_time: Some(1.0),
                settling_time,
                iae: 1.0,
                ise: 1.0,
                itae: 1.0,
                control_tv: 1.0,
                peak_control: 1.0,
                final_output,
            },
            settling_limit_s: 18.85,
        };
        let ok = judge(&cfg, exp(&good, None), Some(step(Some(15.4), 0.999)), None);
        assert!(ok.passed, "{ok:?}");
        let slow = judge(&cfg, exp(&good, None), Some(step(Some(25.0), 0.99)), None);
        assert!(
            !slow.passed
                && slow.reasons[0].contains("settles (2 %) only after 25.000 s, beyond 18.850 s"),
            "{slow:?}"
        );
        // 95.6 % after the whole window: within 5 % of the step, never settled.
        let creeping = judge(&cfg, exp(&good, None), Some(step(None, 0.956)), None);
        assert!(
            !creeping.passed && creeping.reasons[0].contains("does not settle into its 2 % band"),
            "{creeping:?}"
        );
    }
}
