//! Tests whose answer is known without computing it: scale the plant's gain,
//! negate it, scale time; and an exact, slow reference for AFOPI's criterion
//! (every λ of the grid, the general margin scan, the argument principle)
//! that the fast sweep must match.
//!
//! Plants are drawn over gains 1e-3..1e3 of both signs, time constants
//! 1e-3..1e3 s, dead times 0..5 τ, integrators, lightly damped and
//! third-order lags. A design that fails must fail the same way on the
//! transformed plant (and the reference must find nothing either): an error
//! is never a pass by itself.

use fractune_tuning::design::{AfopiDesign, AfopiSpec, afopi};
use fractune_tuning::margins::{MarginOptions, OpenLoop, margins};
use fractune_tuning::stability::argument_principle;
use fractune_tuning::{Controller, FrequencyResponse, Plant, TuningError};
use proptest::prelude::*;

/// A plant as numerator and denominator (descending powers of s) and delay.
#[derive(Debug, Clone)]
struct Tf {
    num: Vec<f64>,
    den: Vec<f64>,
    delay: f64,
}

impl Tf {
    fn plant(&self) -> Plant {
        Plant::tf(&self.num, &self.den, self.delay).expect("a valid plant")
    }

    /// `a·G(s)`.
    fn gain(&self, a: f64) -> Tf {
        Tf {
            num: self.num.iter().map(|c| a * c).collect(),
            ..self.clone()
        }
    }

    /// `G(s/b)`: every coefficient of s^k divided by b^k, the delay by b
    /// (the same plant b times faster).
    fn faster(&self, b: f64) -> Tf {
        let scale = |c: &[f64]| -> Vec<f64> {
            let n = c.len();
            c.iter()
                .enumerate()
                .map(|(i, v)| v / b.powi((n - 1 - i) as i32))
                .collect()
        };
        Tf {
            num: scale(&self.num),
            den: scale(&self.den),
            delay: self.delay / b,
        }
    }
}

fn log_uniform(lo: f64, hi: f64) -> impl Strategy<Value = f64> {
    (lo.ln()..hi.ln()).prop_map(f64::exp)
}

fn poly_mul(a: &[f64], b: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; a.len() + b.len() - 1];
    for (i, x) in a.iter().enumerate() {
        for (j, y) in b.iter().enumerate() {
            out[i + j] += x * y;
        }
    }
    out
}

/// Plants over the whole class: lags of order 1-3, lightly damped pairs,
/// integrators, dead times up to 5 τ, gains 1e-3..1e3 of either sign.
fn any_plant() -> impl Strategy<Value = Tf> {
    let shape = prop_oneof![
        // FOPDT: k/(τs + 1).
        (log_uniform(1e-3, 1e3), 0.0f64..5.0).prop_map(|(tau, d)| (vec![tau, 1.0], d * tau)),
        // Two lags.
        (log_uniform(1e-3, 1e3), 0.05f64..1.0, 0.0f64..2.0)
            .prop_map(|(tau, r, d)| (poly_mul(&[tau, 1.0], &[r * tau, 1.0]), d * tau)),
        // Three equal lags.
        (log_uniform(1e-3, 1e3), 0.0f64..1.0).prop_map(|(tau, d)| {
            let l = [tau, 1.0];
            (poly_mul(&poly_mul(&l, &l), &l), d * tau)
        }),
        // A lightly damped pair.
        (log_uniform(1e-3, 1e3), 0.1f64..0.4, 0.0f64..1.0)
            .prop_map(|(wn, z, d)| { (vec![1.0 / (wn * wn), 2.0 * z / wn, 1.0], d / wn) }),
        // An integrator with a lag and a dead time.
        (log_uniform(1e-3, 1e3), 0.0f64..1.0).prop_map(|(tau, d)| (vec![tau, 1.0, 0.0], d * tau)),
    ];
    (shape, log_uniform(1e-3, 1e3), any::<bool>()).prop_map(|((den, delay), k, negative)| Tf {
        num: vec![if negative { -k } else { k }],
        den,
        delay,
    })
}

/// The design point: where the plant's phase reaches `phase_deg` (−100 …
/// −160°), searched from its slowest time scale, so that the same rule picks
/// `b·ωc` on the plant b times faster.
fn design_point(p: &Plant, phase_deg: f64) -> Option<f64> {
    let sign_lag = if p.gain_sign() < 0.0 {
        std::f64::consts::PI
    } else {
        0.0
    };
    let target = phase_deg.to_radians();
    let mut w = 1e-7;
    while w < 1e7 {
        if p.phase(w) + sign_lag < target {
            return Some(w);
        }
        w *= 1.01;
    }
    None
}

fn fo_pi(c: &Controller) -> (f64, f64, f64) {
    match *c {
        Controller::FoPi { kp, ki, lambda } => (kp, ki, lambda),
        ref other => panic!("expected fo-pi, got {other:?}"),
    }
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-300)
}

/// `PROPTEST_CASES` when set (more cases for a deeper run), else `n`.
fn cases(n: u32) -> u32 {
    std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(n)
}

/// The coarser λ grid of these tests (the reference scans every point of it).
pub(crate) const STEP: f64 = 0.01;

pub(crate) fn spec(wc: f64, pm: f64) -> AfopiSpec {
    AfopiSpec {
        lambda_step: STEP,
        ..AfopiSpec::new(wc, pm)
    }
}

/// Two outcomes of AFOPI are the same design: λ* equal (the same grid
/// point), the margins within 0.01 dB, and the gains related by `kp_ratio`
/// and `ki_ratio`; or the same refusal.
fn same_design(
    a: &Result<AfopiDesign, TuningError>,
    b: &Result<AfopiDesign, TuningError>,
    kp_ratio: f64,
    ki_ratio: f64,
) -> Result<(), TestCaseError> {
    match (a, b) {
        (Ok(a), Ok(b)) => {
            let (kp_a, ki_a, l_a) = fo_pi(&a.controller);
            let (kp_b, ki_b, l_b) = fo_pi(&b.controller);
            if (l_a - l_b).abs() >= 0.5 * STEP {
                // Only a tie may pick another grid point (rounding decides).
                prop_assert!(
                    (a.gain_margin_db - b.gain_margin_db).abs() < 1e-6,
                    "λ* {l_a} vs {l_b} (GM {} vs {})",
                    a.gain_margin_db,
                    b.gain_margin_db
                );
                return Ok(());
            }
            prop_assert!(
                rel(kp_b, kp_ratio * kp_a) < 1e-6,
                "kp {kp_a} → {kp_b} (× {kp_ratio})"
            );
            prop_assert!(
                rel(ki_b, ki_ratio * ki_a) < 1e-6,
                "ki {ki_a} → {ki_b} (× {ki_ratio})"
            );
            if a.gain_margin_db.is_finite() {
                prop_assert!((a.gain_margin_db - b.gain_margin_db).abs() < 0.01);
            } else {
                prop_assert_eq!(a.gain_margin_db, b.gain_margin_db);
            }
        }
        (Err(a), Err(b)) => prop_assert_eq!(
            std::mem::discriminant(a),
            std::mem::discriminant(b),
            "{} vs {}",
            a,
            b
        ),
        (a, b) => prop_assert!(false, "one designs, the other not: {a:?} vs {b:?}"),
    }
    Ok(())
}

/// The exact reference of AFOPI's criterion: every λ of the grid, its gains
/// from eq. 21-23 (robust form), its gain margin from the general margin
/// scan over the same band (the smallest −20 log|L| over every phase
/// crossover), its stability by the argument principle; λ* = the largest
/// margin among stable loops. `None`: no λ with a positive margin is stable.
pub(crate) fn reference(plant: &Plant, wc: f64, pm: f64) -> Option<(f64, f64)> {
    let sign = plant.gain_sign();
    let g = plant.response(wc);
    let theta = std::f64::consts::PI - pm.to_radians() + plant.phase(wc)
        - if sign < 0.0 {
            std::f64::consts::PI
        } else {
            0.0
        };
    let theta =
        (theta + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
    let s = AfopiSpec::new(wc, pm);
    let mut best: Option<(f64, f64)> = None;
    let first = (s.lambda_min / STEP).ceil() as usize;
    let last = (s.lambda_max / STEP).floor() as usize;
    for i in first..=last {
        let lambda = i as f64 * STEP;
        let half = lambda * std::f64::consts::FRAC_PI_2;
        if !(half > theta && (half - theta).sin() > 0.0) || theta <= 0.0 {
            continue;
        }
        let r = theta.sin() / (half - theta).sin();
        let ki = r * wc.powf(lambda);
        let kp = 1.0 / (g.norm() * (1.0 + 2.0 * r * half.cos() + r * r).sqrt());
        let c = Controller::FoPi {
            kp: sign * kp,
            ki,
            lambda,
        };
        let Ok(m) = margins(
            &OpenLoop::new(plant, &c),
            &MarginOptions::around(wc, s.band_decades),
        ) else {
            continue;
        };
        let gm = m
            .phase_crossovers
            .iter()
            .map(|x| -x.magnitude_db)
            .fold(f64::INFINITY, f64::min);
        if gm.is_nan() || gm <= 0.0 || best.is_some_and(|(_, b)| gm <= b) {
            continue;
        }
        if argument_principle(plant, &c).is_ok_and(|a| a.stable) {
            best = Some((lambda, gm));
        }
    }
    best
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(64), ..ProptestConfig::default() })]

    /// a·G: the same λ*, the same margins, kp / a.
    #[test]
    fn afopi_scaling_the_plant_gain_scales_kp_only(
        tf in any_plant(), a in log_uniform(1e-3, 1e3), phase in -160.0f64..-100.0, pm in 35.0f64..75.0,
    ) {
        let p = tf.plant();
        let Some(wc) = design_point(&p, phase) else { return Ok(()) };
        let base = afopi(&p, &spec(wc, pm));
        let scaled = afopi(&tf.gain(a).plant(), &spec(wc, pm));
        same_design(&base, &scaled, 1.0 / a, 1.0)?;
    }

    /// −G: the same loop with −kp.
    #[test]
    fn afopi_negating_the_plant_negates_kp_only(
        tf in any_plant(), phase in -160.0f64..-100.0, pm in 35.0f64..75.0,
    ) {
        let p = tf.plant();
        let Some(wc) = design_point(&p, phase) else { return Ok(()) };
        let base = afopi(&p, &spec(wc, pm));
        let negated = afopi(&tf.gain(-1.0).plant(), &spec(wc, pm));
        same_design(&base, &negated, -1.0, 1.0)?;
    }

    /// G(s/b) at b·ωc: the same λ*, kp and margins, ki · b^λ.
    #[test]
    fn afopi_scaling_time_scales_ki_by_b_to_the_lambda(
        tf in any_plant(), b in log_uniform(1e-2, 1e2), phase in -160.0f64..-100.0, pm in 35.0f64..75.0,
    ) {
        let p = tf.plant();
        let Some(wc) = design_point(&p, phase) else { return Ok(()) };
        let base = afopi(&p, &spec(wc, pm));
        let fast = afopi(&tf.faster(b).plant(), &spec(b * wc, pm));
        let lambda = base.as_ref().map_or(1.0, |d| fo_pi(&d.controller).2);
        same_design(&base, &fast, 1.0, b.powf(lambda))?;
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(48), ..ProptestConfig::default() })]

    /// The fast sweep against the exact reference: λ* on the same grid point
    /// (or a tie within 0.01 dB), the gain margin within 0.01 dB, and a
    /// refusal only where the reference finds no stable λ either.
    #[test]
    fn afopi_matches_the_exact_reference(
        tf in any_plant(), phase in -160.0f64..-100.0, pm in 35.0f64..75.0,
    ) {
        let p = tf.plant();
        let Some(wc) = design_point(&p, phase) else { return Ok(()) };
        let fast = afopi(&p, &spec(wc, pm));
        let exact = reference(&p, wc, pm);
        match (&fast, exact) {
            (Ok(d), Some((lambda, gm))) => {
                let (_, _, l) = fo_pi(&d.controller);
                if gm.is_finite() {
                    prop_assert!(
                        (d.gain_margin_db - gm).abs() < 0.01,
                        "GM {} at λ {l} vs the reference's {gm} at λ {lambda}",
                        d.gain_margin_db
                    );
                } else {
                    prop_assert!(d.gain_margin_db.is_infinite());
                }
                prop_assert!(
                    (l - lambda).abs() < 0.5 * STEP || (d.gain_margin_db - gm).abs() < 0.01,
                    "λ* {l} vs {lambda}"
                );
            }
            (Err(TuningError::NoStabilisingSolution { .. } | TuningError::Infeasible { .. }), None) => {}
            (fast, exact) => prop_assert!(false, "fast {fast:?} vs reference {exact:?}"),
        }
    }
}

/// The defects seen, as fixed points: the VTOL at 1/100 of its gain and
/// negated gives the paper's λ* and GM; a FOPDT at 1× and 1000× its gain
/// picks the same λ*; an integrator with dead time gets its stable optimum.
#[test]
fn afopi_on_the_plants_that_exposed_the_sweep_defects() {
    let vtol = Tf {
        num: vec![4.27],
        den: vec![0.1817, 0.1449, 1.0],
        delay: 0.8,
    };
    for (a, kp_want) in [(1.0, 0.002_522_5), (0.01, 0.252_25), (-1.0, -0.002_522_5)] {
        let d = afopi(&vtol.gain(a).plant(), &AfopiSpec::new(0.4, 75.0)).expect("design");
        let (kp, _, lambda) = fo_pi(&d.controller);
        assert!((lambda - 0.932).abs() < 1e-9, "a = {a}: λ* {lambda}");
        assert!(
            (d.gain_margin_db - 6.6985).abs() < 1e-3,
            "a = {a}: GM {}",
            d.gain_margin_db
        );
        assert!(rel(kp, kp_want) < 1e-4, "a = {a}: kp {kp}");
    }
    let fopdt = Tf {
        num: vec![2.0],
        den: vec![1.5, 1.0],
        delay: 0.1,
    };
    let one = afopi(&fopdt.plant(), &AfopiSpec::new(2.0, 60.0)).expect("design");
    let many = afopi(&fopdt.gain(1000.0).plant(), &AfopiSpec::new(2.0, 60.0)).expect("design");
    assert_eq!(fo_pi(&one.controller).2, fo_pi(&many.controller).2);
    assert!((fo_pi(&one.controller).2 - 0.637).abs() < 1e-9);
    let integrator = Tf {
        num: vec![1.0],
        den: vec![1.0, 0.0],
        delay: 1.0,
    };
    let p = integrator.plant();
    let d = afopi(&p, &AfopiSpec::new(0.3, 60.0)).expect("a stable optimum exists");
    assert!(argument_principle(&p, &d.controller).expect("ap").stable);
    assert!(d.gain_margin_db > 14.0, "GM {}", d.gain_margin_db);
}

// ------------------------------------------------ FO-KC, analyze, identify

use fractune_tuning::analysis::analyze;
use fractune_tuning::design::{FoKcSpec, fo_kc};
use fractune_tuning::identify::{IdentifyOptions, StepModel, identify};

/// FO-KC from `P(jωc)`, `dP/dω` of `p`.
fn fo_kc_on(p: &Plant, wc: f64, pm: f64) -> Result<Controller, TuningError> {
    fo_kc(&FoKcSpec::new(wc, pm, p.response(wc), p.derivative(wc))).map(|d| d.controller)
}

/// Two FO-KC outcomes are the same design up to the gain ratios, or the
/// same refusal.
fn same_fo_pi(
    a: &Result<Controller, TuningError>,
    b: &Result<Controller, TuningError>,
    kp_ratio: f64,
    ki_ratio: f64,
) -> Result<(), TestCaseError> {
    match (a, b) {
        (Ok(a), Ok(b)) => {
            let (kp_a, ki_a, l_a) = fo_pi(a);
            let (kp_b, ki_b, l_b) = fo_pi(b);
            prop_assert!((l_a - l_b).abs() < 2e-3, "λ {l_a} vs {l_b}");
            prop_assert!(
                rel(kp_b, kp_ratio * kp_a) < 1e-2,
                "kp {kp_a} → {kp_b} (× {kp_ratio})"
            );
            prop_assert!(
                rel(ki_b, ki_ratio * ki_a) < 2e-2,
                "ki {ki_a} → {ki_b} (× {ki_ratio})"
            );
        }
        (Err(a), Err(b)) => prop_assert_eq!(std::mem::discriminant(a), std::mem::discriminant(b)),
        (a, b) => prop_assert!(false, "one designs, the other not: {a:?} vs {b:?}"),
    }
    Ok(())
}

/// `c` with its gain scaled by `g` and its time by `b` (`C(s/b)` for an
/// FO-PI is `kp(1 + ki b^λ s^−λ)`).
fn scaled_fo_pi(c: &Controller, g: f64, b: f64) -> Controller {
    let (kp, ki, lambda) = fo_pi(c);
    Controller::FoPi {
        kp: g * kp,
        ki: ki * b.powf(lambda),
        lambda,
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(48), ..ProptestConfig::default() })]

    /// FO-KC: a·G gives kp / a; G(s/b) at b·ωc gives ki·b^λ; the same λ.
    #[test]
    fn fo_kc_scales_with_the_plant(
        tf in any_plant(), a in log_uniform(1e-3, 1e3), b in log_uniform(1e-2, 1e2),
        phase in -160.0f64..-100.0, pm in 35.0f64..75.0,
    ) {
        let p = tf.plant();
        let Some(wc) = design_point(&p, phase) else { return Ok(()) };
        let base = fo_kc_on(&p, wc, pm);
        same_fo_pi(&base, &fo_kc_on(&tf.gain(a).plant(), wc, pm), 1.0 / a, 1.0)?;
        let lambda = base.as_ref().map_or(1.0, |c| fo_pi(c).2);
        same_fo_pi(&base, &fo_kc_on(&tf.faster(b).plant(), b * wc, pm), 1.0, b.powf(lambda))?;
    }

    /// analyze: the loop a·G · C/a, −G · −C and G(s/b) · C(s/b) are the
    /// same loop: the same margins and stability, crossovers × b.
    #[test]
    fn analyze_is_invariant_under_gain_sign_and_time_scaling(
        tf in any_plant(), a in log_uniform(1e-3, 1e3), b in log_uniform(1e-2, 1e2),
        phase in -160.0f64..-100.0, pm in 35.0f64..75.0,
    ) {
        let p = tf.plant();
        let Some(wc) = design_point(&p, phase) else { return Ok(()) };
        // A stabilising FO-PI to analyse (AFOPI's, whose existence the
        // property tests above cover); none: nothing to compare.
        let Ok(d) = afopi(&p, &spec(wc, pm)) else { return Ok(()) };
        let c = d.controller;
        let opts = |w: f64| MarginOptions::around(w, 3.0);
        let base = analyze(&p, &c, &opts(wc)).map_err(|e| TestCaseError::fail(e.to_string()))?;
        for (what, plant, controller, speed) in [
            ("gain", tf.gain(a).plant(), scaled_fo_pi(&c, 1.0 / a, 1.0), 1.0),
            ("sign", tf.gain(-1.0).plant(), scaled_fo_pi(&c, -1.0, 1.0), 1.0),
            ("time", tf.faster(b).plant(), scaled_fo_pi(&c, 1.0, b), b),
        ] {
            let other = analyze(&plant, &controller, &opts(speed * wc))
                .map_err(|e| TestCaseError::fail(format!("{what}: {e}")))?;
            prop_assert_eq!(base.stable, other.stable, "{}", what);
            let (pa, pb) = (base.margins.phase_margin_deg, other.margins.phase_margin_deg);
            prop_assert!(
                pa.zip(pb).is_some_and(|(x, y)| (x - y).abs() < 1e-6) || (pa.is_none() && pb.is_none()),
                "{what}: PM {pa:?} vs {pb:?}"
            );
            for (x, y) in [
                (base.margins.gain_margin_db, other.margins.gain_margin_db),
                (base.margins.gain_decrease_margin_db, other.margins.gain_decrease_margin_db),
            ] {
                prop_assert!(x == y || (x - y).abs() < 1e-4, "{what}: GM {x} vs {y}");
            }
            if let (Some(x), Some(y)) = (base.margins.gain_crossover, other.margins.gain_crossover) {
                prop_assert!(rel(y, speed * x) < 1e-6, "{what}: ωc {x} vs {y}");
            }
        }
    }

    /// identify: y scaled by c scales K by c; t shifted, an operating point
    /// added and the input step scaled by `du` change nothing else (K / du).
    #[test]
    fn identify_transforms_with_its_record(
        k in log_uniform(1e-2, 1e2), tau in log_uniform(1e-2, 1e2), d in 0.0f64..2.0,
        c in log_uniform(1e-3, 1e3), t0 in -1e3f64..1e3, y0 in -1e3f64..1e3, du in log_uniform(1e-2, 1e2),
    ) {
        let exp = crate::identification::Experiment {
            truth: StepModel::Fopdt { k, tau, delay: d * tau },
            ts: tau / 50.0,
            duration: 12.0 * tau + d * tau,
            t_step: tau,
            u0: 0.0,
            du: 1.0,
            y0: 0.0,
        };
        let (t, u, y) = exp.record(0.01, 7);
        let opts = IdentifyOptions::default();
        let base = identify(&t, &u, &y, &opts).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let params = |m: &StepModel| match *m {
            StepModel::Fopdt { k, tau, delay } => (k, tau, delay),
            StepModel::Sopdt { .. } => (f64::NAN, f64::NAN, f64::NAN),
        };
        let (kb, taub, db) = params(&base.model);
        let ys: Vec<f64> = y.iter().map(|v| c * v + y0).collect();
        let ts: Vec<f64> = t.iter().map(|v| v + t0).collect();
        let us: Vec<f64> = u.iter().map(|v| du * v).collect();
        let other = identify(&ts, &us, &ys, &opts).map_err(|e| TestCaseError::fail(e.to_string()))?;
        prop_assert_eq!(
            std::mem::discriminant(&base.model),
            std::mem::discriminant(&other.model)
        );
        if base.model.gain().is_finite() {
            let (ko, tauo, dob) = params(&other.model);
            if kb.is_finite() {
                prop_assert!(rel(ko, c * kb / du) < 1e-3, "K {kb} → {ko} (× {})", c / du);
                prop_assert!(rel(tauo, taub) < 1e-3, "τ {taub} → {tauo}");
                prop_assert!((dob - db).abs() < 1e-3 * taub, "delay {db} → {dob}");
            } else {
                prop_assert!(rel(other.model.gain(), c * base.model.gain() / du) < 1e-3);
            }
        }
    }
}

// ------------------------------------------------------------ neutral loops

/// The (n, n) Padé approximant of e^{−sT}: numerator and denominator,
/// descending powers of s.
fn pade(n: usize, t: f64) -> (Vec<f64>, Vec<f64>) {
    let fact = |k: usize| (1..=k).map(|i| i as f64).product::<f64>();
    let c = |k: usize| fact(2 * n - k) * fact(n) / (fact(2 * n) * fact(k) * fact(n - k));
    let mut num = Vec::new();
    let mut den = Vec::new();
    for k in (0..=n).rev() {
        let tk = c(k) * t.powi(k as i32);
        num.push(if k % 2 == 1 { -tk } else { tk });
        den.push(tk);
    }
    (num, den)
}

/// An ideal PID (no derivative filter) on a FOPDT is a neutral loop:
/// biproper with dead time, |L(j∞)| = kd·K/τ. Below 1 the argument
/// principle decides it, and its verdict and root count agree with the same
/// loop whose dead time is a high-order Padé approximant (a rational loop,
/// independent of the neutral handling); at or above 1 it is refused with
/// that figure.
#[test]
fn neutral_loops_are_decided_and_agree_with_a_pade_approximant() {
    let (k, tau, delay) = (1.0, 1.0, 0.1);
    let p = Plant::fopdt(k, tau, delay).expect("plant");
    let (pn, pd) = pade(8, delay);
    let rational =
        Plant::tf(&poly_mul(&[k], &pn), &poly_mul(&[tau, 1.0], &pd), 0.0).expect("padé plant");
    let mut decided = 0;
    let mut unstable = 0;
    for kp in [-2.0, 0.5, 2.0, 5.0] {
        for ki in [0.2, 1.0, 3.0] {
            for kd in [0.1, 0.5, 0.9] {
                let c = Controller::Pid {
                    kp,
                    ki,
                    kd,
                    tf: 0.0,
                };
                let neutral = argument_principle(&p, &c).expect("decided below |L(j∞)| = 1");
                let reference = argument_principle(&rational, &c).expect("rational loop");
                assert_eq!(
                    (neutral.stable, neutral.unstable_poles),
                    (reference.stable, reference.unstable_poles),
                    "kp {kp}, ki {ki}, kd {kd}"
                );
                decided += 1;
                unstable += usize::from(!neutral.stable);
            }
        }
    }
    assert_eq!(decided, 36);
    assert!(
        unstable > 0 && unstable < decided,
        "both verdicts occur: {unstable}"
    );
    let c = Controller::Pid {
        kp: 2.0,
        ki: 1.0,
        kd: 1.5,
        tf: 0.0,
    };
    let e = argument_principle(&p, &c)
        .expect_err("|L(j∞)| = 1.5")
        .to_string();
    assert!(e.contains("|L(j∞)| = 1.5000"), "{e}");
}

// ------------------------------------------- the integer rules, flat FO-PI

use fractune_tuning::design::{PidType, flat_fo_pi, simc, ziegler_nichols};
use fractune_tuning::frequency::phase_slope;

/// The parallel gains of an integer PID.
fn pid(c: &Controller) -> (f64, f64, f64, f64) {
    match *c {
        Controller::Pid { kp, ki, kd, tf } => (kp, ki, kd, tf),
        ref other => panic!("expected pid, got {other:?}"),
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(64), ..ProptestConfig::default() })]

    /// ZN and SIMC: a plant a times stronger gets gains / a; b times faster
    /// gets ki × b, kd / b, tf / b (the same loop in scaled time).
    #[test]
    fn integer_rules_scale_with_the_plant(
        k in log_uniform(1e-3, 1e3), tau in log_uniform(1e-3, 1e3), d in 0.05f64..3.0,
        a in log_uniform(1e-3, 1e3), b in log_uniform(1e-2, 1e2),
    ) {
        let close = |x: f64, y: f64| x == y || rel(x, y) < 1e-9;
        // ZN from the ultimate point of the plant: Ku / a, Tu / b.
        let (ku, tu) = (1.0 / k, 4.0 * d * tau);
        for kind in [PidType::Pi, PidType::Pid] {
            let base = pid(&ziegler_nichols(ku, tu, kind, 10.0).expect("zn"));
            let strong = pid(&ziegler_nichols(ku / a, tu, kind, 10.0).expect("zn"));
            let fast = pid(&ziegler_nichols(ku, tu / b, kind, 10.0).expect("zn"));
            prop_assert!(close(strong.0, base.0 / a) && close(strong.1, base.1 / a) && close(strong.2, base.2 / a));
            prop_assert!(close(fast.0, base.0) && close(fast.1, base.1 * b) && close(fast.2, base.2 / b));
            prop_assert!(close(fast.3, base.3 / b), "tf {} → {}", base.3, fast.3);
        }
        let p = |k: f64, tau: f64, delay: f64| Plant::fopdt(k, tau, delay).expect("plant");
        let base = pid(&simc(&p(k, tau, d * tau), None, 10.0).expect("simc"));
        let strong = pid(&simc(&p(a * k, tau, d * tau), None, 10.0).expect("simc"));
        let fast = pid(&simc(&p(k, tau / b, d * tau / b), None, 10.0).expect("simc"));
        prop_assert!(rel(strong.0, base.0 / a) < 1e-9 && rel(strong.1, base.1 / a) < 1e-9);
        prop_assert!(rel(fast.0, base.0) < 1e-9 && rel(fast.1, base.1 * b) < 1e-9);
    }

    /// The flat FO-PI (the relay fallback): a·G gives kp / a; G(s/b) at b·ωc
    /// gives ki·b^λ; λ and kp otherwise unchanged.
    #[test]
    fn flat_fo_pi_scales_with_the_plant(
        tf in any_plant(), a in log_uniform(1e-3, 1e3), b in log_uniform(1e-2, 1e2),
        phase in -160.0f64..-100.0, pm in 35.0f64..75.0,
    ) {
        let p = tf.plant();
        let Some(wc) = design_point(&p, phase) else { return Ok(()) };
        let on = |p: &Plant, w: f64| {
            flat_fo_pi(w, pm, p.response(w), phase_slope(p.response(w), p.derivative(w)))
                .map(|d| d.controller)
        };
        let base = on(&p, wc);
        same_fo_pi(&base, &on(&tf.gain(a).plant(), wc), 1.0 / a, 1.0)?;
        let lambda = base.as_ref().map_or(1.0, |c| fo_pi(c).2);
        same_fo_pi(&base, &on(&tf.faster(b).plant(), b * wc), 1.0, b.powf(lambda))?;
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(48), ..ProptestConfig::default() })]

    /// A far pole (1000 × the gain crossover ωg) added to the loop lowers
    /// the phase margin by atan(ωg/p), and keeps a stable loop stable. The
    /// pole also lowers |L| by (ωg/p)²/2, which moves the crossover: on a
    /// flat |L| with a long dead time that shift costs phase of its own
    /// (at 50 × ωg, 11 % of the drop on 1/(s+1) e^{−4.8 s}); at 1000 × it
    /// is 20 times smaller than the tolerance.
    #[test]
    fn analyze_a_far_pole_costs_the_phase_it_adds_at_crossover(
        tf in any_plant(), phase in -160.0f64..-100.0, pm in 35.0f64..75.0,
    ) {
        let p = tf.plant();
        let Some(wc) = design_point(&p, phase) else { return Ok(()) };
        let Ok(d) = afopi(&p, &spec(wc, pm)) else { return Ok(()) };
        let opts = MarginOptions::around(wc, 3.0);
        let base = analyze(&p, &d.controller, &opts).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let (Some(pm0), Some(wg)) = (base.margins.phase_margin_deg, base.margins.gain_crossover) else {
            return Ok(());
        };
        let pole = 1000.0 * wg;
        let slower = Tf {
            den: poly_mul(&tf.den, &[1.0 / pole, 1.0]),
            ..tf.clone()
        };
        let other = analyze(&slower.plant(), &d.controller, &opts)
            .map_err(|e| TestCaseError::fail(e.to_string()))?;
        // One crossover on both sides: where |L| touches 1 near a resonance,
        // the ~1e-6 change of |L| can add or remove a crossing, and the
        // margin (the worst crossing's) jumps: a different question.
        if base.margins.gain_crossovers.len() != 1 || other.margins.gain_crossovers.len() != 1 {
            return Ok(());
        }
        let expected = (wg / pole).atan().to_degrees();
        let pm1 = other.margins.phase_margin_deg.expect("a crossover still");
        prop_assert!(
            ((pm0 - pm1) - expected).abs() < 0.1 * expected + 1e-3,
            "PM {pm0} → {pm1}, expected a drop of {expected}"
        );
        if base.stable && pm1 > 5.0 {
            prop_assert!(other.stable, "a far pole destabilised a loop with PM {pm1}");
        }
    }
}
