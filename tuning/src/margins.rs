//! Gain and phase margins on exact fractional loop responses with dead time.
//!
//! Every gain crossover (`|L| = 1`) and every phase crossover
//! (`arg L = −180° mod 360°`) inside a frequency band is found by scanning a
//! grid that resolves the dead-time phase, subdividing where the response
//! moves fast, then refining each bracket to machine precision. An interval
//! in which `|L|` or `arg L` turns (a resonance's narrow bump over `|L| = 1`,
//! two crossovers closer than any grid) is split at the turning point, found
//! from the exact derivative, so that each part is monotone and no pair of
//! crossings hides between two samples. The phase margin is the smallest
//! over all gain crossovers.
//!
//! **One gain-margin convention** (issue #13). A conditionally stable loop
//! (a PI^λ with λ > 1, a lead that lifts the phase over −180° below ωc) has
//! phase crossovers on both sides of `|L| = 1`, so the gain has two margins:
//! * the **gain margin** `gain_margin_db` is the gain *increase* margin, how
//!   far the loop gain may rise: `min −20 log10 |L|` over the phase
//!   crossovers with `|L| < 1` (afopi eq. 24's GM for the loops it designs);
//! * the **gain decrease margin** `gain_decrease_margin_db`, how far it may
//!   fall: `min 20 log10 |L|` over the phase crossovers with `|L| > 1`.
//!
//! Each is `+∞` when no such crossover lies in the band (JSON: `"infinite"`),
//! and the same two names are used in every JSON object and text output.

use crate::controller::Controller;
use crate::error::{Result, TuningError, positive};
use crate::frequency::{FrequencyResponse, nearest_branch, wrap_pi};
use crate::numeric::illinois;
use crate::plant::Plant;
use num_complex::Complex64;
use serde::Serialize;
use std::f64::consts::{PI, TAU};

/// The open loop `L(s) = P(s)·C(s)`.
#[derive(Debug, Clone, Copy)]
pub struct OpenLoop<'a> {
    /// Plant `P`.
    pub plant: &'a Plant,
    /// Controller `C`.
    pub controller: &'a Controller,
}

impl<'a> OpenLoop<'a> {
    /// `L = P·C`.
    pub fn new(plant: &'a Plant, controller: &'a Controller) -> Self {
        Self { plant, controller }
    }

    /// Continuous loop phase: exact plant phase plus the controller phase on
    /// the branch nearest to `controller_reference`.
    pub fn phase_near(&self, w: f64, controller_reference: f64) -> (f64, f64) {
        let pc = nearest_branch(self.controller.response(w).arg(), controller_reference);
        (self.plant.phase(w) + pc, pc)
    }
}

impl FrequencyResponse for OpenLoop<'_> {
    fn response(&self, w: f64) -> Complex64 {
        self.plant.response(w) * self.controller.response(w)
    }
    fn derivative(&self, w: f64) -> Complex64 {
        self.plant.derivative(w) * self.controller.response(w)
            + self.plant.response(w) * self.controller.derivative(w)
    }
}

/// Scan settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MarginOptions {
    /// Lowest frequency scanned (rad/s).
    pub w_min: f64,
    /// Highest frequency scanned (rad/s).
    pub w_max: f64,
    /// Base grid density.
    pub points_per_decade: usize,
}

impl MarginOptions {
    /// A band of `decades` decades either side of `w_center`.
    pub fn around(w_center: f64, decades: f64) -> Self {
        let f = 10f64.powf(decades);
        Self {
            w_min: w_center / f,
            w_max: w_center * f,
            points_per_decade: 60,
        }
    }

    fn validate(&self) -> Result<()> {
        positive("w_min", self.w_min)?;
        positive("w_max", self.w_max)?;
        if self.w_max <= self.w_min {
            return Err(TuningError::OutOfRange {
                name: "w_max",
                value: self.w_max,
                expected: "> w_min",
            });
        }
        Ok(())
    }
}

impl Default for MarginOptions {
    fn default() -> Self {
        Self {
            w_min: 1e-4,
            w_max: 1e4,
            points_per_decade: 60,
        }
    }
}

/// One crossover.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Crossing {
    /// Frequency (rad/s).
    pub frequency: f64,
    /// `|L|` in dB there (`+∞`, JSON `"infinite"`, at a pole on the
    /// imaginary axis).
    #[serde(serialize_with = "margin_db")]
    pub magnitude_db: f64,
    /// Continuous `arg L` in degrees there.
    pub phase_deg: f64,
}

/// All crossovers in the band and the resulting margins.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Margins {
    /// Every `|L| = 1` crossing, ascending in frequency.
    pub gain_crossovers: Vec<Crossing>,
    /// Every `arg L = −180° mod 360°` crossing, ascending.
    pub phase_crossovers: Vec<Crossing>,
    /// Gain (increase) margin: `min −20 log10 |L|` over the phase crossovers
    /// with `|L| < 1`; `+∞` without one.
    #[serde(serialize_with = "margin_db")]
    pub gain_margin_db: f64,
    /// Gain decrease margin: `min 20 log10 |L|` over the phase crossovers
    /// with `|L| > 1` (a conditionally stable loop); `+∞` without one.
    #[serde(serialize_with = "margin_db")]
    pub gain_decrease_margin_db: f64,
    /// Frequency of the phase crossover that sets the gain margin.
    pub phase_crossover: Option<f64>,
    /// `min (180° + arg L)` (wrapped to (−180°, 180°]) over gain crossovers.
    pub phase_margin_deg: Option<f64>,
    /// Frequency of the gain crossover that sets the phase margin.
    pub gain_crossover: Option<f64>,
}

#[derive(Debug, Clone, Copy)]
struct Sample {
    w: f64,
    ln_mag: f64,
    phase: f64,
    ctrl_phase: f64,
    /// `d ln L / d ln ω = ω L'/L`: its real part is the slope of `ln |L|`,
    /// its imaginary part the slope of `arg L`.
    slope: Complex64,
}

/// Most points a frequency scan may take (a band and a dead time that need
/// more are refused before anything is allocated or evaluated).
pub const MAX_SCAN_POINTS: f64 = 5e6;

/// Base grid: log spacing, plus linear fill where the dead time turns the
/// phase by more than `max_delay_step` rad between points.
///
/// # Errors
/// [`TuningError::OutOfRange`] when the grid would exceed
/// [`MAX_SCAN_POINTS`] (counted before it is built): a dead time of 1e5 s
/// over a band to 100 rad/s needs 5e7 points.
pub(crate) fn base_grid(
    w_min: f64,
    w_max: f64,
    ppd: usize,
    delay: f64,
    max_delay_step: f64,
) -> Result<Vec<f64>> {
    let decades = (w_max / w_min).log10();
    let log_points = decades * ppd as f64;
    // The fill adds about (w_max − w_min)·delay/step points.
    let fill_points = (w_max - w_min) * delay / max_delay_step;
    let total = log_points + fill_points;
    if !(total.is_finite() && total <= MAX_SCAN_POINTS) {
        return Err(TuningError::OutOfRange {
            name: if fill_points > log_points {
                "delay"
            } else {
                "w_max"
            },
            value: if fill_points > log_points {
                delay
            } else {
                w_max
            },
            expected: "a band and dead time that resolve in at most 5e6 frequency points (the dead time's phase turns 0.2 rad per point): narrow the band (w_max) or check the dead time",
        });
    }
    let n = ((decades * ppd as f64).ceil() as usize).max(2);
    let ratio = (w_max / w_min).powf(1.0 / n as f64);
    let mut out = Vec::with_capacity(n + 1);
    let mut w = w_min;
    out.push(w);
    for i in 1..=n {
        let next = if i == n { w_max } else { w * ratio };
        if delay > 0.0 {
            let fill = ((next - w) * delay / max_delay_step).floor() as usize;
            for k in 1..=fill {
                out.push(w + (next - w) * k as f64 / (fill + 1) as f64);
            }
        }
        out.push(next);
        w = next;
    }
    Ok(out)
}

/// Scans the loop and returns every crossover with the margins.
pub fn margins(lp: &OpenLoop<'_>, opts: &MarginOptions) -> Result<Margins> {
    opts.validate()?;
    let grid = base_grid(
        opts.w_min,
        opts.w_max,
        opts.points_per_decade,
        lp.plant.delay(),
        0.2,
    )?;
    let sample = |w: f64, ctrl_ref: f64| -> Sample {
        let l = lp.response(w);
        let (phase, ctrl_phase) = lp.phase_near(w, ctrl_ref);
        Sample {
            w,
            ln_mag: l.norm().ln(),
            phase,
            ctrl_phase,
            slope: w * lp.derivative(w) / l,
        }
    };

    let mut gain = Vec::new();
    let mut phase = Vec::new();
    let first_ctrl = lp.controller.response(grid[0]).arg();
    let mut prev = sample(grid[0], first_ctrl);
    check_finite(&prev)?;
    for &w in &grid[1..] {
        let next = sample(w, prev.ctrl_phase);
        check_finite(&next)?;
        // Subdivide fast-moving intervals so that no crossing hides inside.
        let mut stack = vec![next];
        let mut left = prev;
        while let Some(right) = stack.pop() {
            let fast =
                (right.phase - left.phase).abs() > 0.3 || (right.ln_mag - left.ln_mag).abs() > 0.3;
            if fast && right.w / left.w > 1.0 + 1e-9 {
                let mid = sample((left.w * right.w).sqrt(), left.ctrl_phase);
                stack.push(right);
                stack.push(mid);
                continue;
            }
            for (a, b) in monotone_parts(lp, left, right, &sample) {
                crossings_in(lp, &a, &b, &mut gain, &mut phase);
            }
            left = right;
        }
        prev = left;
    }

    let pm = gain
        .iter()
        .map(|c: &Crossing| {
            (
                wrap_pi(c.phase_deg.to_radians() + PI).to_degrees(),
                c.frequency,
            )
        })
        .min_by(|a, b| a.0.total_cmp(&b.0));
    let gm = phase
        .iter()
        .filter(|c| c.magnitude_db < 0.0)
        .map(|c: &Crossing| (-c.magnitude_db, c.frequency))
        .min_by(|a, b| a.0.total_cmp(&b.0));
    let decrease = phase
        .iter()
        .filter(|c| c.magnitude_db > 0.0)
        .map(|c| c.magnitude_db)
        .fold(f64::INFINITY, f64::min);
    Ok(Margins {
        gain_crossovers: gain,
        phase_crossovers: phase,
        gain_margin_db: gm.map_or(f64::INFINITY, |g| g.0),
        gain_decrease_margin_db: decrease,
        phase_crossover: gm.map(|g| g.1),
        phase_margin_deg: pm.map(|p| p.0),
        gain_crossover: pm.map(|p| p.1),
    })
}

/// `|L|` above this (1e12) at a crossing is a pole on the imaginary axis.
const POLE_DB: f64 = 240.0;

/// A margin in dB as JSON: the number, or `"infinite"` (never `null`).
pub fn margin_db<S: serde::Serializer>(v: &f64, s: S) -> std::result::Result<S::Ok, S::Error> {
    if v.is_finite() {
        s.serialize_f64(*v)
    } else {
        s.serialize_str(if *v > 0.0 { "infinite" } else { "-infinite" })
    }
}

/// A margin in dB for people: `21.35 dB`, or `infinite`.
pub fn margin_text(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.2} dB")
    } else {
        "infinite".into()
    }
}

fn check_finite(s: &Sample) -> Result<()> {
    if s.ln_mag.is_finite() && s.phase.is_finite() {
        Ok(())
    } else {
        Err(TuningError::Numerical {
            what: "loop response",
            reason: format!("non-finite L(jω) at ω = {}", s.w),
        })
    }
}

/// Turning points of `ln |L|` and of `arg L` strictly inside `(a, b)`, found
/// where the sign of their slope changes (exact derivative), sorted; at most
/// one of each, since the interval is already one that moves slowly.
fn turning_points(lp: &OpenLoop<'_>, a: &Sample, b: &Sample) -> Vec<f64> {
    let (ua, ub) = (a.w.ln(), b.w.ln());
    let slope = |u: f64, part: fn(Complex64) -> f64| {
        let w = u.exp();
        part(w * lp.derivative(w) / lp.response(w))
    };
    let mut out = Vec::with_capacity(2);
    for part in [|z: Complex64| z.re, |z: Complex64| z.im] {
        let (sa, sb) = (part(a.slope), part(b.slope));
        if sa.is_finite() && sb.is_finite() && sa * sb < 0.0 {
            let u = illinois(|u| slope(u, part), ua, ub, 1e-15);
            if u > ua && u < ub {
                out.push(u.exp());
            }
        }
    }
    out.sort_by(f64::total_cmp);
    out
}

/// `(a, b)` cut at its turning points into parts on which `|L|` and `arg L`
/// are monotone, so that a sign test at the ends of each part sees every
/// crossing (a bump over `|L| = 1` between two samples is two crossings).
fn monotone_parts(
    lp: &OpenLoop<'_>,
    a: Sample,
    b: Sample,
    sample: &impl Fn(f64, f64) -> Sample,
) -> Vec<(Sample, Sample)> {
    let mut parts = Vec::with_capacity(3);
    let mut left = a;
    for w in turning_points(lp, &a, &b) {
        let mid = sample(w, left.ctrl_phase);
        if !(mid.ln_mag.is_finite() && mid.phase.is_finite()) {
            continue;
        }
        parts.push((left, mid));
        left = mid;
    }
    parts.push((left, b));
    parts
}

fn crossings_in(
    lp: &OpenLoop<'_>,
    a: &Sample,
    b: &Sample,
    gain: &mut Vec<Crossing>,
    phase: &mut Vec<Crossing>,
) {
    let (ua, ub) = (a.w.ln(), b.w.ln());
    let at = |w: f64| -> Crossing {
        let (mut ph, _) = lp.phase_near(w, a.ctrl_phase);
        if !ph.is_finite() {
            // Exactly on a pole: the phase just below it.
            ph = lp.phase_near(w * (1.0 - 1e-9), a.ctrl_phase).0;
        }
        let db = 20.0 * lp.response(w).norm().log10();
        Crossing {
            frequency: w,
            // A crossing on a pole of the imaginary axis: |L| is infinite
            // there, whatever rounding made of it (it printed −302.96 dB).
            magnitude_db: if db.is_nan() || db > POLE_DB {
                f64::INFINITY
            } else {
                db
            },
            phase_deg: ph.to_degrees(),
        }
    };
    // Gain crossover: ln|L| changes sign in (a, b].
    if (a.ln_mag > 0.0) != (b.ln_mag > 0.0) {
        let u = illinois(|u| lp.response(u.exp()).norm().ln(), ua, ub, 1e-15);
        gain.push(at(u.exp()));
    }
    // Phase crossovers: h = (φ + π)/2π passes an integer in (a, b].
    let ha = (a.phase + PI) / TAU;
    let hb = (b.phase + PI) / TAU;
    // Integers passed going from a to b: (ha, hb] upwards, [hb, ha) downwards,
    // so a crossing exactly on a grid point is counted once.
    let (mut n, last) = if hb >= ha {
        (ha.floor() + 1.0, hb.floor())
    } else {
        (hb.ceil(), ha.ceil() - 1.0)
    };
    while n <= last {
        let target = n * TAU - PI;
        let u = illinois(
            |u| lp.phase_near(u.exp(), a.ctrl_phase).0 - target,
            ua,
            ub,
            1e-15,
        );
        phase.push(at(u.exp()));
        n += 1.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_textbook_third_order_loop_has_its_published_margins() {
        // L = k/(s+1)^3 : phase crossover at √3, |G| = 1/8 there, GM = 20log(8/k).
        let plant = Plant::tf(&[1.0], &[1.0, 3.0, 3.0, 1.0], 0.0).expect("plant");
        let c = Controller::Pid {
            kp: 4.0,
            ki: 0.0,
            kd: 0.0,
            tf: 0.0,
        };
        let m = margins(&OpenLoop::new(&plant, &c), &MarginOptions::default()).expect("margins");
        assert!((m.phase_crossover.expect("pc") - 3f64.sqrt()).abs() < 1e-10);
        assert!((m.gain_margin_db - 20.0 * 2f64.log10()).abs() < 1e-10);
        assert!(m.gain_decrease_margin_db.is_infinite());
        // gain crossover: |4/(jw+1)^3| = 1 → (1+w²)^{3/2} = 4
        let wc = (4f64.powf(2.0 / 3.0) - 1.0).sqrt();
        assert!((m.gain_crossover.expect("gc") - wc).abs() < 1e-10);
        let pm = 180.0 - 3.0 * wc.atan().to_degrees();
        assert!((m.phase_margin_deg.expect("pm") - pm).abs() < 1e-8);
    }

    #[test]
    fn a_bump_over_unit_gain_narrower_than_the_grid_is_two_crossovers() {
        // L = k ωn²/(s² + 2ζωn s + ωn²), k a hair over 2ζ√(1−ζ²): |L| rises
        // above 1 only within ~1e-4 of the resonance ωn√(1−2ζ²), between two
        // grid points. |L|² = 1 ⇔ x² − 2ωn²(1−2ζ²) x + ωn⁴(1−k²) = 0, x = ω².
        let (wn, zeta) = (7.0f64, 0.3f64);
        let k = 2.0 * zeta * (1.0 - zeta * zeta).sqrt() * (1.0 + 1e-8);
        let (bh, ch) = (
            -2.0 * wn * wn * (1.0 - 2.0 * zeta * zeta),
            wn.powi(4) * (1.0 - k * k),
        );
        let disc = (bh * bh - 4.0 * ch).sqrt();
        let expected = [((-bh - disc) / 2.0).sqrt(), ((-bh + disc) / 2.0).sqrt()];
        for scale in [1.0, 1e-3, 1e3] {
            // The same loop as a·P · C/a: the same crossovers whatever a.
            let scaled = Plant::tf(
                &[scale * k * wn * wn],
                &[1.0, 2.0 * zeta * wn, wn * wn],
                0.0,
            )
            .expect("plant");
            let c = Controller::Pid {
                kp: 1.0 / scale,
                ki: 0.0,
                kd: 0.0,
                tf: 0.0,
            };
            let m =
                margins(&OpenLoop::new(&scaled, &c), &MarginOptions::default()).expect("margins");
            let found: Vec<f64> = m.gain_crossovers.iter().map(|c| c.frequency).collect();
            assert_eq!(found.len(), 2, "scale {scale}: {found:?}");
            for (f, e) in found.iter().zip(expected) {
                assert!((f - e).abs() < 1e-6 * e, "scale {scale}: {f} vs {e}");
            }
            // The phase lag grows with ω: the margin is at the second.
            let w = expected[1];
            let pm = 180.0 - (2.0 * zeta * wn * w).atan2(wn * wn - w * w).to_degrees();
            assert!((m.phase_margin_deg.expect("pm") - pm).abs() < 1e-3, "{m:?}");
        }
    }

    #[test]
    fn a_conditionally_stable_loop_has_two_gain_margins() {
        // L = 2 (s+1)²/s³: arg L = −270° + 2 atan ω crosses −180° at ω = 1,
        // where |L| = 4: the gain may fall 12.04 dB, and rise without limit.
        let plant = Plant::tf(&[1.0, 2.0, 1.0], &[1.0, 0.0, 0.0, 0.0], 0.0).expect("plant");
        let c = Controller::Pid {
            kp: 2.0,
            ki: 0.0,
            kd: 0.0,
            tf: 0.0,
        };
        let m = margins(&OpenLoop::new(&plant, &c), &MarginOptions::default()).expect("margins");
        assert!(
            (m.gain_decrease_margin_db - 20.0 * 4f64.log10()).abs() < 1e-9,
            "{m:?}"
        );
        assert!(m.gain_margin_db.is_infinite() && m.phase_crossover.is_none());
        let json = serde_json::to_value(&m).expect("json");
        assert_eq!(json["gain_margin_db"], "infinite");
        assert!((json["gain_decrease_margin_db"].as_f64().expect("number") - 12.0412).abs() < 1e-3);
        assert_eq!(margin_text(m.gain_margin_db), "infinite");
    }

    #[test]
    fn a_pole_on_the_imaginary_axis_is_an_infinite_magnitude() {
        // L = (1 + s^-0.5)/(s² + 1): the phase jumps through −180° at the
        // pole ω = 1, where |L| is infinite (it printed GM −302.96 dB).
        let plant = Plant::tf(&[1.0], &[1.0, 0.0, 1.0], 0.0).expect("plant");
        let c = Controller::FoPi {
            kp: 1.0,
            ki: 1.0,
            lambda: 0.5,
        };
        let m = margins(&OpenLoop::new(&plant, &c), &MarginOptions::default()).expect("margins");
        let pole = m
            .phase_crossovers
            .iter()
            .find(|x| (x.frequency - 1.0).abs() < 1e-6)
            .unwrap_or_else(|| panic!("a crossing at the pole: {m:?}"));
        assert!(
            pole.magnitude_db.is_infinite() && pole.magnitude_db > 0.0,
            "{m:?}"
        );
        assert!(m.gain_decrease_margin_db.is_infinite(), "{m:?}");
        let json = serde_json::to_value(&m).expect("json");
        assert!(
            json.to_string().contains("\"magnitude_db\":\"infinite\""),
            "{json}"
        );
    }

    #[test]
    fn dead_time_gives_many_phase_crossovers() {
        // k e^{-s}/(s+1): crossings at ω + atan ω = π(2n+1).
        let plant = Plant::fopdt(1.0, 1.0, 1.0).expect("plant");
        let c = Controller::Pid {
            kp: 0.5,
            ki: 0.0,
            kd: 0.0,
            tf: 0.0,
        };
        let m = margins(
            &OpenLoop::new(&plant, &c),
            &MarginOptions {
                w_min: 1e-3,
                w_max: 100.0,
                points_per_decade: 40,
            },
        )
        .expect("margins");
        // count: ω + atan ω = (2n+1)π with ω ≤ 100 → n = 0..15
        assert_eq!(m.phase_crossovers.len(), 16);
        let w0 = m.phase_crossovers[0].frequency;
        assert!((w0 + w0.atan() - PI).abs() < 1e-10);
        assert!(m.gain_crossovers.is_empty());
        let gm = m.gain_margin_db;
        assert!((gm - (-20.0 * (0.5 / (1.0 + w0 * w0).sqrt()).log10())).abs() < 1e-9);
    }
}
