//! The papers' worked examples and property tests of the design core.
//!
//! Published figures and tolerances are those of issue #2 and
//! `shared/notes/paper-errata.md`.

use fractune_tuning::analysis::analyze;
use fractune_tuning::design::*;
use fractune_tuning::frequency::{FrequencyResponse, phase_slope};
use fractune_tuning::margins::{MarginOptions, OpenLoop, margins};
use fractune_tuning::stability::{MatignonOptions, argument_principle, matignon};
use fractune_tuning::{Controller, Plant, TuningError};
use num_complex::Complex64;
use proptest::prelude::*;

mod autotune;
mod closed_loop;
mod experiments;
mod identification;
mod metamorphic;

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs()
}

fn fo_pi(c: &Controller) -> (f64, f64, f64) {
    match *c {
        Controller::FoPi { kp, ki, lambda } => (kp, ki, lambda),
        ref other => panic!("expected fo-pi, got {other:?}"),
    }
}

fn ur10_spec() -> FoKcSpec {
    FoKcSpec::new(
        15.7,
        60.0,
        Complex64::new(-0.001143, -0.02714),
        Complex64::new(-0.0006172, -0.001826),
    )
}

fn vtol() -> Plant {
    Plant::tf(&[4.27], &[0.1817, 0.1449, 1.0], 0.8).expect("vtol")
}

fn servo() -> Plant {
    Plant::tf(&[0.55], &[0.6, 1.0, 0.0], 0.05).expect("servo")
}

// ---------------------------------------------------------------- FO-KC

#[test]
fn fo_kc_ur10_forbidden_region_eq_2_4_22() {
    let d = fo_kc(&ur10_spec()).expect("design");
    assert!((d.forbidden_center + 2.0).abs() < 1e-12);
    assert!((d.forbidden_radius - 3f64.sqrt()).abs() < 1e-12);
    assert!((d.border_slope - 3f64.sqrt()).abs() < 1e-12);
    // eq. 22: C(jωc) = 32.62 − 17.05j
    assert!(
        (d.controller_point[0] - 32.628).abs() < 5e-3,
        "{:?}",
        d.controller_point
    );
    assert!((d.controller_point[1] + 17.049).abs() < 5e-3);
}

#[test]
fn fo_kc_ur10_numeric_derivative_reproduces_published_gains() {
    let mut spec = ur10_spec();
    spec.derivative = ControllerDerivative::Numeric { relative_step: 0.1 };
    let (kp, ki, lambda) = fo_pi(&fo_kc(&spec).expect("design").controller);
    assert!(rel(kp, 28.71) < 1e-3, "kp {kp}");
    assert!(rel(ki, 6.44) < 1e-3, "ki {ki}");
    assert!((lambda - 0.856).abs() < 1e-3, "lambda {lambda}");
}

#[test]
fn fo_kc_ur10_analytic_derivative() {
    let d = fo_kc(&ur10_spec()).expect("design");
    let (kp, ki, lambda) = fo_pi(&d.controller);
    assert!(rel(kp, 28.83) < 1e-3, "kp {kp}");
    assert!(rel(ki, 6.477) < 1e-3, "ki {ki}");
    assert!((lambda - 0.8604).abs() < 2e-4, "lambda {lambda}");
    // The optimum makes the loop slope equal the border slope.
    assert!(d.slope_error < 1e-9, "slope error {}", d.slope_error);
}

#[test]
fn fo_kc_rejects_point_needing_lead() {
    // P(jωc) at −170°: PM 60° needs +50° of lead, which an FO-PI cannot give.
    let spec = FoKcSpec::new(
        1.0,
        60.0,
        Complex64::from_polar(0.5, -170f64.to_radians()),
        Complex64::new(0.0, -0.1),
    );
    let e = fo_kc(&spec).expect_err("must be rejected");
    assert!(matches!(e, TuningError::Infeasible { .. }), "{e}");
}

// ---------------------------------------------------------------- AFOPI

#[test]
fn afopi_vtol_eq_36_37() {
    let d = afopi(&vtol(), &AfopiSpec::new(0.4, 75.0)).expect("design");
    let (kp, ki, lambda) = fo_pi(&d.controller);
    assert!((lambda - 0.932).abs() < 1e-9, "lambda {lambda}");
    assert!(rel(kp, 0.0025225) < 1e-3, "kp {kp}");
    assert!(rel(ki, 38.3771) < 1e-3, "ki {ki}");
    assert!(
        (d.gain_margin_db - 6.70).abs() < 0.01,
        "gm {}",
        d.gain_margin_db
    );
    // The fast sweep agrees with the general margin scan on the same band.
    let m = margins(
        &OpenLoop::new(&vtol(), &d.controller),
        &MarginOptions::around(0.4, 2.0),
    )
    .expect("m");
    assert!((m.gain_margin_db - d.gain_margin_db).abs() < 1e-9);
    assert!((m.phase_margin_deg.expect("pm") - 75.0).abs() < 1e-9);
    assert!((m.gain_crossover.expect("wc") - 0.4).abs() < 1e-9);
}

#[test]
fn afopi_reports_no_stabilising_solution() {
    // A huge dead time relative to 1/ωc: GM ≤ 0 for every feasible λ.
    let plant = Plant::fopdt(1.0, 0.1, 20.0).expect("plant");
    let e = afopi(&plant, &AfopiSpec::new(1.0, 5.0)).expect_err("must be rejected");
    assert!(
        matches!(
            e,
            TuningError::NoStabilisingSolution { .. } | TuningError::Infeasible { .. }
        ),
        "{e}"
    );
}

#[test]
fn afopi_infeasible_lead_is_typed() {
    // Integrator + lag: at ωc the plant is near −180°, an FO-PI cannot add lead.
    let plant = Plant::tf(&[1.0], &[1.0, 2.0, 1.0, 0.0], 0.0).expect("plant");
    let e = afopi(&plant, &AfopiSpec::new(3.0, 60.0)).expect_err("must be rejected");
    assert!(
        matches!(
            e,
            TuningError::Infeasible {
                method: "afopi",
                ..
            }
        ),
        "{e}"
    );
}

// ---------------------------------------------------------------- relay PI^λD^μ

fn servo_relay_spec() -> RelayFopidSpec {
    let g = servo().response(2.3);
    let v = phase_slope(g, servo().derivative(2.3));
    RelayFopidSpec::new(2.3, 72.0, g, v)
}

#[test]
fn relay_fopid_servo_pi_part() {
    let spec = servo_relay_spec();
    assert!(
        (spec.phase_slope + 0.25658).abs() < 1e-4,
        "slope {}",
        spec.phase_slope
    );
    let d = relay_fopid(&spec).expect("design");
    let Controller::PiLambdaDMu {
        lambda1, lambda, ..
    } = d.controller
    else {
        panic!("kind")
    };
    assert!((lambda1 - 0.4348).abs() < 1e-3);
    assert!((lambda - 1.1803).abs() < 1e-3);
    // With the published slope -0.2566 as input:
    let mut s2 = spec;
    s2.phase_slope = -0.2566;
    let Controller::PiLambdaDMu { lambda, .. } = relay_fopid(&s2).expect("design").controller
    else {
        panic!("kind")
    };
    assert!((lambda - 1.1803).abs() < 1e-3);
}

#[test]
fn relay_fopid_servo_meets_spec_on_true_plant() {
    let d = relay_fopid(&servo_relay_spec()).expect("design");
    let plant = servo();
    let m = margins(
        &OpenLoop::new(&plant, &d.controller),
        &MarginOptions::around(2.3, 3.0),
    )
    .expect("m");
    let wc = m.gain_crossover.expect("wc");
    assert!(rel(wc, 2.3) < 5e-3, "wc {wc}");
    assert!((m.phase_margin_deg.expect("pm") - 72.0).abs() < 0.2);
    // Flat phase: the loop phase slope at ωc is a fraction of the plant's.
    let lp = OpenLoop::new(&plant, &d.controller);
    let loop_slope = phase_slope(lp.response(wc), lp.derivative(wc));
    assert!(loop_slope.abs() < 0.25 * 0.2566, "loop slope {loop_slope}");
    assert!(
        argument_principle(&plant, &d.controller)
            .expect("ap")
            .stable
    );
    // Standard form (eq. 13 with the errata's kp = k'·λ1^λ).
    let st = d.controller.standard_form().expect("std");
    let Controller::PiLambdaDMu {
        x,
        lambda1,
        lambda,
        lambda2,
        ..
    } = d.controller
    else {
        panic!("kind")
    };
    assert!((st.ti - lambda1).abs() < 1e-15);
    assert!((st.kp - lambda1.powf(lambda)).abs() < 1e-12);
    assert!((st.n - (1.0 - x) / x).abs() < 1e-9);
    assert!((st.td - lambda2 * (1.0 - x)).abs() < 1e-12);
}

/// A practical lead: with `max_hf_gain` = 20 |C(jωc)| the design keeps
/// |C(j∞)| within it (the paper's rule gives ~10³ on the servo) and still
/// meets PM 72° at ωc on the true plant, stable.
#[test]
fn relay_fopid_with_a_bounded_high_frequency_gain_still_meets_the_spec() {
    let plant = servo();
    let unbounded = relay_fopid(&servo_relay_spec()).expect("design");
    assert!(unbounded.hf_gain > 500.0, "{}", unbounded.hf_gain);
    let bound = 20.0 / plant.response(2.3).norm();
    let spec = RelayFopidSpec {
        max_hf_gain: bound,
        ..servo_relay_spec()
    };
    let d = relay_fopid(&spec).expect("design");
    assert!(
        d.hf_bound_met && d.hf_gain <= bound,
        "{} > {bound}",
        d.hf_gain
    );
    let m = margins(
        &OpenLoop::new(&plant, &d.controller),
        &MarginOptions::around(2.3, 3.0),
    )
    .expect("m");
    assert!(rel(m.gain_crossover.expect("wc"), 2.3) < 5e-3);
    assert!((m.phase_margin_deg.expect("pm") - 72.0).abs() < 0.2);
    assert!(
        argument_principle(&plant, &d.controller)
            .expect("ap")
            .stable
    );
}

/// A plant nobody wrote a paper about, (s + 1)⁻³ e^{−0.2 s}: cancelling its
/// phase slope needs λ = 2.2-3.4 (outside (0, 2)) and its design point lies
/// inside the unit circle, so the published method has no controller at any
/// ωc in 0.4-1.0. The relaxed design (λ clamped, k' freed) says what it gave
/// up and still meets the PM at ωc on the true plant, stable.
#[test]
fn relay_fopid_relaxes_where_the_method_has_no_solution() {
    let plant = Plant::tf(&[1.0], &[1.0, 3.0, 3.0, 1.0], 0.2).expect("lag");
    for wc in [0.4, 0.55, 0.7, 0.85, 1.0] {
        for pm in [45.0, 60.0, 72.0] {
            let g = plant.response(wc);
            let v = phase_slope(g, plant.derivative(wc));
            let d = relay_fopid(&RelayFopidSpec::new(wc, pm, g, v))
                .unwrap_or_else(|e| panic!("ωc {wc}, PM {pm}: {e}"));
            assert!(
                d.relaxed.iter().any(|r| r.what == "phase_slope"),
                "ωc {wc}: {:?}",
                d.relaxed
            );
            let m = margins(
                &OpenLoop::new(&plant, &d.controller),
                &MarginOptions::around(wc, 3.0),
            )
            .expect("margins");
            let got = m.phase_margin_deg.expect("pm");
            assert!((got - pm).abs() < 0.5, "ωc {wc}: PM {got} for {pm}");
            assert!(rel(m.gain_crossover.expect("wc"), wc) < 5e-3);
            assert!(
                argument_principle(&plant, &d.controller)
                    .expect("ap")
                    .stable,
                "ωc {wc}, PM {pm}: unstable"
            );
        }
    }
}

#[test]
fn relay_fopid_published_controller_meets_spec() {
    // The paper's own PD^μ: (3.7282 s + 1)/(0.0037 s + 1) to the 1.158.
    let c = Controller::PiLambdaDMu {
        k_prime: 1.0,
        x: 0.0037 / 3.7282,
        lambda1: 0.4348,
        lambda: 1.1803,
        lambda2: 3.7282,
        mu: 1.158,
    };
    // The errata's 72.18° is arg L(j2.3) + 180°; |L(j2.3)| = 0.959, so the
    // true crossover sits at 2.215 rad/s with PM 71.91°, within the 0.2° spec.
    let l = servo().response(2.3) * c.response(2.3);
    assert!((180.0 + l.arg().to_degrees() - 72.18).abs() < 0.01);
    let m = margins(
        &OpenLoop::new(&servo(), &c),
        &MarginOptions::around(2.3, 3.0),
    )
    .expect("m");
    assert!(
        (m.gain_crossover.expect("wc") - 2.2149).abs() < 1e-3,
        "{:?}",
        m.gain_crossover
    );
    assert!(
        (m.phase_margin_deg.expect("pm") - 72.0).abs() < 0.2,
        "{:?}",
        m.phase_margin_deg
    );
}

// ---------------------------------------------------------------- integer baselines

#[test]
fn ziegler_nichols_matches_relay_paper_c_zn() {
    // Ultimate point of the servo plant, from the margins of a unit P loop.
    let p1 = Controller::Pid {
        kp: 1.0,
        ki: 0.0,
        kd: 0.0,
        tf: 0.0,
    };
    let m = margins(
        &OpenLoop::new(&servo(), &p1),
        &MarginOptions::around(2.3, 2.0),
    )
    .expect("m");
    let ku = 10f64.powf(m.gain_margin_db / 20.0);
    let tu = 2.0 * std::f64::consts::PI / m.phase_crossover.expect("wu");
    let c = ziegler_nichols(ku, tu, PidType::Pid, 0.0).expect("zn");
    let Controller::Pid { kp, ki, kd, .. } = c else {
        panic!()
    };
    // C_ZN = 22.1010(1 + 1/(0.55 s) + 0.1375 s)
    assert!(rel(kp, 22.101) < 5e-3, "kp {kp}");
    assert!(rel(kp / ki, 0.55) < 5e-3, "ti {}", kp / ki);
    assert!(rel(kd / kp, 0.1375) < 5e-3, "td {}", kd / kp);
}

#[test]
fn astrom_hagglund_pid_places_the_ultimate_point() {
    let (ku, tu, pm) = (4.0, 2.0, 45.0);
    let c = astrom_hagglund_pid(ku, tu, pm, 4.0, 0.0).expect("ah");
    let wu = 2.0 * std::f64::consts::PI / tu;
    let l = c.response(wu) * (-1.0 / ku);
    assert!((l.norm() - 1.0).abs() < 1e-12);
    assert!((l.arg().to_degrees() - (-180.0 + pm)).abs() < 1e-9);
}

#[test]
fn astrom_hagglund_pi_places_a_delayed_relay_point() {
    let g = servo().response(1.0); // phase ≈ −123°
    let c = astrom_hagglund_pi(g, 1.0, 45.0).expect("ah pi");
    let l = c.response(1.0) * g;
    assert!((l.norm() - 1.0).abs() < 1e-12);
    assert!((l.arg().to_degrees() + 135.0).abs() < 1e-9);
    // At the ultimate point a PI cannot add the lead the margin needs.
    assert!(matches!(
        astrom_hagglund_pi(Complex64::new(-0.1, 0.0), 5.0, 45.0),
        Err(TuningError::Infeasible {
            method: "astrom-hagglund pi",
            ..
        })
    ));
}

#[test]
fn simc_gives_the_fopdt_rule_and_refuses_other_models() {
    let p = Plant::fopdt(2.0, 10.0, 1.0).expect("p");
    let Controller::Pid { kp, ki, kd, .. } = simc(&p, None, 10.0).expect("simc") else {
        panic!()
    };
    assert!(rel(kp, 10.0 / (2.0 * 2.0)) < 1e-12);
    assert!(rel(kp / ki, 8.0) < 1e-12);
    assert_eq!(kd, 0.0);
    assert!(matches!(
        simc(&vtol(), None, 10.0),
        Err(TuningError::NotApplicable { test: "SIMC", .. })
    ));
}

// ---------------------------------------------------------------- analysis

#[test]
fn analyze_reports_both_checks_when_they_apply() {
    let plant = Plant::tf(&[1.0], &[1.0, 2.0, 1.0], 0.0).expect("p");
    let c = Controller::FoPi {
        kp: 1.5,
        ki: 0.8,
        lambda: 0.9,
    };
    let a = analyze(&plant, &c, &MarginOptions::default()).expect("a");
    let ap = a.argument_principle.ran().expect("ap ran");
    let mt = a.matignon.ran().expect("matignon ran");
    assert_eq!(ap.stable, mt.stable);
    assert!(a.stable);
    assert!((mt.commensurate_order - 0.1).abs() < 1e-15);
    // With dead time only the argument principle applies.
    let a = analyze(&vtol(), &c, &MarginOptions::default()).expect("a");
    assert!(a.matignon.ran().is_none());
}

// ---------------------------------------------------------------- properties

fn random_plant() -> impl Strategy<Value = Plant> {
    prop_oneof![
        (0.2f64..5.0, 0.1f64..5.0, 0.0f64..1.0)
            .prop_map(|(k, t, d)| Plant::fopdt(k, t, d).expect("p")),
        (0.2f64..5.0, 0.1f64..5.0, 0.1f64..5.0, 0.0f64..1.0)
            .prop_map(|(k, a, b, d)| Plant::sopdt_tau(k, a, b, d).expect("p")),
        (0.2f64..5.0, 0.3f64..5.0, 0.1f64..0.9, 0.0f64..0.5)
            .prop_map(|(k, wn, z, d)| Plant::sopdt_wn(k, wn, z, d).expect("p")),
    ]
}

/// Design frequency for a plant: where its phase is between −150° and −20°.
fn spec_point(plant: &Plant, frac: f64) -> Option<f64> {
    let target = -(20.0 + 100.0 * frac).to_radians();
    let mut w = 1e-3;
    while w < 1e3 {
        if plant.phase(w) < target {
            return Some(w);
        }
        w *= 1.02;
    }
    None
}

fn assert_design_point(
    plant: &Plant,
    c: &Controller,
    wc: f64,
    pm: f64,
) -> Result<(), TestCaseError> {
    let l = plant.response(wc) * c.response(wc);
    prop_assert!((l.norm() - 1.0).abs() < 1e-9, "|L| = {}", l.norm());
    let ph = l.arg().to_degrees();
    let want = -180.0 + pm;
    let d = (ph - want + 540.0).rem_euclid(360.0) - 180.0;
    prop_assert!(d.abs() < 1e-9, "arg L = {ph}, want {want}");
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn afopi_meets_magnitude_and_phase(plant in random_plant(), frac in 0.0f64..1.0, pm in 30.0f64..80.0) {
        let Some(wc) = spec_point(&plant, frac) else { return Ok(()) };
        // A refusal is a pass only where the exact reference finds no
        // stable λ either (on the reference's grid).
        match afopi(&plant, &metamorphic::spec(wc, pm)) {
            Ok(d) => assert_design_point(&plant, &d.controller, wc, pm)?,
            Err(e @ (TuningError::Infeasible { .. } | TuningError::NoStabilisingSolution { .. })) => {
                let exact = metamorphic::reference(&plant, wc, pm);
                prop_assert!(exact.is_none(), "refused ({e}) where the reference finds {exact:?}");
            }
            Err(e) => prop_assert!(false, "unexpected error {e}"),
        }
    }

    #[test]
    fn afopi_gain_margin_equals_general_scan(plant in random_plant(), frac in 0.0f64..1.0, pm in 30.0f64..80.0) {
        let Some(wc) = spec_point(&plant, frac) else { return Ok(()) };
        let d = match afopi(&plant, &AfopiSpec::new(wc, pm)) {
            Ok(d) => d,
            Err(e) => {
                // Only where the exact reference finds nothing either.
                let exact = metamorphic::reference(&plant, wc, pm);
                prop_assert!(exact.is_none(), "refused ({e}) where the reference finds {exact:?}");
                return Ok(());
            }
        };
        let m = margins(&OpenLoop::new(&plant, &d.controller), &MarginOptions::around(wc, 2.0)).expect("margins");
        let gm = m.gain_margin_db;
        if gm.is_finite() {
            prop_assert!((gm - d.gain_margin_db).abs() < 1e-6, "sweep {} vs scan {gm}", d.gain_margin_db);
        } else {
            prop_assert!(d.gain_margin_db.is_infinite());
        }
    }

    #[test]
    fn fo_kc_meets_magnitude_and_phase(plant in random_plant(), frac in 0.0f64..1.0, pm in 30.0f64..80.0) {
        let Some(wc) = spec_point(&plant, frac) else { return Ok(()) };
        let spec = FoKcSpec::new(wc, pm, plant.response(wc), plant.derivative(wc));
        match fo_kc(&spec) {
            Ok(d) => assert_design_point(&plant, &d.controller, wc, pm)?,
            Err(TuningError::Infeasible { .. }) => {}
            Err(e) => prop_assert!(false, "unexpected error {e}"),
        }
    }

    #[test]
    fn relay_fopid_meets_magnitude_and_phase(plant in random_plant(), frac in 0.0f64..1.0, pm in 30.0f64..80.0) {
        let Some(wc) = spec_point(&plant, frac) else { return Ok(()) };
        let g = plant.response(wc);
        let spec = RelayFopidSpec::new(wc, pm, g, phase_slope(g, plant.derivative(wc)));
        match relay_fopid(&spec) {
            Ok(d) => assert_design_point(&plant, &d.controller, wc, pm)?,
            Err(TuningError::Infeasible { .. }) => {}
            Err(e) => prop_assert!(false, "unexpected error {e}"),
        }
    }

    #[test]
    fn margins_agree_with_dense_scan(plant in random_plant(), kp in 0.2f64..4.0, ki in 0.05f64..2.0, lambda in 0.3f64..1.5) {
        let c = Controller::FoPi { kp, ki, lambda };
        let opts = MarginOptions { w_min: 1e-2, w_max: 1e2, points_per_decade: 60 };
        let m = margins(&OpenLoop::new(&plant, &c), &opts).expect("margins");
        // Brute force: 400k log points, sign changes, linear interpolation.
        let n = 400_000;
        let lp = OpenLoop::new(&plant, &c);
        let (mut gm, mut gm_decrease, mut pm) = (f64::INFINITY, f64::INFINITY, f64::INFINITY);
        let (mut n_gc, mut n_pc) = (0, 0);
        let mut prev: Option<(f64, f64)> = None;
        for i in 0..=n {
            let w = 1e-2 * 1e4f64.powf(i as f64 / n as f64);
            let l = lp.response(w);
            let h = (plant.phase(w) + c.response(w).arg() + std::f64::consts::PI) / std::f64::consts::TAU;
            let lm = l.norm().ln();
            if let Some((pl, ph)) = prev {
                if (pl > 0.0) != (lm > 0.0) {
                    n_gc += 1;
                    // linear interpolation of the phase at ln|L| = 0
                    let t = pl / (pl - lm);
                    let hx = ph + t * (h - ph);
                    let p = (360.0 * hx).rem_euclid(360.0);
                    pm = pm.min(if p > 180.0 { p - 360.0 } else { p });
                }
                if ph.floor() != h.floor() {
                    n_pc += 1;
                    let k = ph.max(h).floor();
                    let t = (k - ph) / (h - ph);
                    let lx = pl + t * (lm - pl);
                    let db = 20.0 * lx / std::f64::consts::LN_10;
                    if db < 0.0 {
                        gm = gm.min(-db);
                    } else {
                        gm_decrease = gm_decrease.min(db);
                    }
                }
            }
            prev = Some((lm, h));
        }
        prop_assert_eq!(m.gain_crossovers.len(), n_gc);
        prop_assert_eq!(m.phase_crossovers.len(), n_pc);
        if gm.is_finite() { prop_assert!((m.gain_margin_db - gm).abs() < 1e-4, "gm {:?} vs {gm}", m.gain_margin_db); }
        if gm_decrease.is_finite() { prop_assert!((m.gain_decrease_margin_db - gm_decrease).abs() < 1e-4, "gm down {:?} vs {gm_decrease}", m.gain_decrease_margin_db); }
        if n_gc > 0 { prop_assert!((m.phase_margin_deg.expect("pm") - pm).abs() < 1e-4, "pm {:?} vs {pm}", m.phase_margin_deg); }
    }

    #[test]
    fn matignon_agrees_with_argument_principle(
        den in prop::collection::vec(-2.0f64..4.0, 2..4),
        kp in 0.1f64..20.0, ki in 0.0f64..5.0, kd in 0.0f64..2.0,
        l10 in 1u32..20, m10 in 0u32..10,
    ) {
        let mut d = vec![1.0];
        d.extend(den);
        let plant = Plant::tf(&[1.0], &d, 0.0).expect("plant");
        let c = Controller::FoPid { kp, ki, lambda: l10 as f64 / 10.0, kd, mu: m10 as f64 / 10.0 };
        let ap = argument_principle(&plant, &c);
        let mt = matignon(&plant, &c, &MatignonOptions::default()).expect("matignon");
        // Skip loops within numerical reach of the stability boundary.
        prop_assume!(mt.margin_rad.abs() > 1e-3);
        let ap = match ap { Ok(a) => a, Err(TuningError::Numerical { .. }) => return Ok(()), Err(e) => return Err(TestCaseError::fail(e.to_string())) };
        prop_assert_eq!(ap.stable, mt.stable, "ap {:?} matignon {:?}", ap, mt);
        prop_assert_eq!(ap.unstable_poles, mt.unstable_poles);
    }
}

/// Issue #13: where no λ makes the loop tangent to the forbidden region, the
/// FO-KC design still meets the PM at ωc with the closest λ and names what it
/// gave up; where one does, nothing is relaxed.
#[test]
fn fo_kc_names_a_tangency_it_cannot_reach() {
    let p = Complex64::new(-0.001143, -0.02714);
    let exact = fo_kc(&ur10_spec()).expect("paper");
    assert!(exact.relaxed.is_empty(), "{:?}", exact.relaxed);
    let spec = FoKcSpec::new(15.7, 60.0, p, Complex64::new(0.01, 0.01));
    let d = fo_kc(&spec).expect("relaxed, not refused");
    assert_eq!(d.relaxed.len(), 1);
    assert_eq!(d.relaxed[0].what, "tangency");
    assert!(d.slope_error > 0.1, "{}", d.slope_error);
    let l = d.controller.response(15.7) * p;
    assert!((l.norm() - 1.0).abs() < 1e-9);
    assert!((180.0 + l.arg().to_degrees() - 60.0).abs() < 1e-7);
}

/// Issue #14: an FO-PI without integral action is the pure gain it is (it
/// was "unstable, 0 unstable poles, modulus margin 0": a spurious root at
/// the origin from the common factor s^λ); the same loop as a `pid`.
#[test]
fn an_fo_pi_without_integral_action_is_a_gain() {
    let plant = Plant::fopdt(1.0, 1.0, 0.1).expect("plant");
    let fo = argument_principle(
        &plant,
        &Controller::FoPi {
            kp: 0.5,
            ki: 0.0,
            lambda: 0.7,
        },
    )
    .expect("fo-pi");
    let pid = argument_principle(
        &plant,
        &Controller::Pid {
            kp: 0.5,
            ki: 0.0,
            kd: 0.0,
            tf: 0.0,
        },
    )
    .expect("pid");
    assert!(fo.stable && pid.stable, "{fo:?} {pid:?}");
    assert_eq!(fo.unstable_poles, 0);
    assert!(
        (fo.modulus_margin - pid.modulus_margin).abs() < 1e-9,
        "{fo:?} {pid:?}"
    );
    assert!(fo.modulus_margin > 0.5, "{fo:?}");
}

/// Issue #14: the modulus margin is the refined minimum of |1 + L(jω)|, not
/// the nearest grid sample (that read 0.3-1.6 % high on sharp minima):
/// against a dense scan around the minimum, on loops with dead time.
#[test]
fn the_modulus_margin_is_refined() {
    let loops = [
        (
            Plant::tf(&[4.27], &[0.1817, 0.1449, 1.0], 0.8).expect("vtol"),
            Controller::FoPi {
                kp: 0.0025,
                ki: 38.3771,
                lambda: 0.932,
            },
        ),
        (
            Plant::fopdt(1.0, 1.0, 0.5).expect("lag"),
            Controller::FoPi {
                kp: 1.8,
                ki: 1.1,
                lambda: 1.2,
            },
        ),
    ];
    for (plant, c) in loops {
        let ap = argument_principle(&plant, &c).expect("argument principle");
        let lp = OpenLoop::new(&plant, &c);
        let coarse: Vec<f64> = (0..20_000)
            .map(|i| 1e-3 * 1e6f64.powf(f64::from(i) / 20_000.0))
            .collect();
        let (i, _) = coarse
            .iter()
            .map(|&w| (lp.response(w) + 1.0).norm())
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .expect("grid");
        let (lo, hi) = (
            coarse[i.saturating_sub(1)],
            coarse[(i + 1).min(coarse.len() - 1)],
        );
        let dense = (0..=200_000)
            .map(|k| lo * (hi / lo).powf(f64::from(k) / 200_000.0))
            .map(|w| (lp.response(w) + 1.0).norm())
            .fold(f64::INFINITY, f64::min);
        assert!(
            (ap.modulus_margin - dense).abs() <= 1e-9 * dense,
            "{c:?}: {} vs dense {dense}",
            ap.modulus_margin
        );
    }
}

/// Issue #14: a loop with a finite high-frequency gain (a biproper plant
/// under an FO-PI) is analysed: the contour's large arc maps to the point
/// 1 + L(∞). (s+2)/(s+1)·1: closed-loop pole −1.5, stable, modulus margin
/// 2 (at ω → ∞); (s−2)/(s+1)·1: pole +0.5, one unstable pole.
#[test]
fn a_biproper_loop_is_analysed() {
    let gain = Controller::FoPi {
        kp: 1.0,
        ki: 0.0,
        lambda: 0.5,
    };
    let stable = Plant::tf(&[1.0, 2.0], &[1.0, 1.0], 0.0).expect("plant");
    let ap = argument_principle(&stable, &gain).expect("applies");
    assert!(ap.stable && ap.unstable_poles == 0, "{ap:?}");
    assert!((ap.modulus_margin - 2.0).abs() < 1e-6, "{ap:?}");
    let unstable = Plant::tf(&[1.0, -2.0], &[1.0, 1.0], 0.0).expect("plant");
    let ap = argument_principle(&unstable, &gain).expect("applies");
    assert!(!ap.stable && ap.unstable_poles == 1, "{ap:?}");
    let a = analyze(
        &stable,
        &Controller::FoPi {
            kp: 0.5,
            ki: 1.0,
            lambda: 0.6,
        },
        &MarginOptions::default(),
    )
    .expect("analysed");
    assert!(a.stable);
    assert_eq!(a.stability_test, "argument-principle");
}
