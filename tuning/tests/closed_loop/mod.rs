//! Discrete controllers in closed loop against the near-continuous FO loop.

use fractune_tuning::discrete::{DiscreteCoefficients, DiscretizeSpec, Method, discretize};
use fractune_tuning::simulate::{SimulationSpec, closed_loop, continuous_reference, output_mse};
use fractune_tuning::{Controller, Plant};

fn run(
    plant: &Plant,
    c: &Controller,
    ts: f64,
    wc: f64,
    order: usize,
    duration: f64,
) -> (f64, f64, f64) {
    let d = discretize(
        c,
        &DiscretizeSpec {
            ts,
            wc,
            order,
            method: Method::Oustaloup,
            alpha: None,
            memory: None,
        },
    )
    .expect("discretize");
    let coeffs = DiscreteCoefficients::new(d.sections, ts, -1e9, 1e9).expect("coefficients");
    let spec = SimulationSpec {
        step: 1.0,
        duration,
        noise_sigma: 0.0,
        seed: 1,
    };
    let discrete = closed_loop(plant, &coeffs, &spec).expect("discrete loop");
    let reference = continuous_reference(plant, c, wc, ts, (-1e9, 1e9), &spec).expect("reference");
    let mse = output_mse(&discrete, &reference);
    eprintln!(
        "ts {ts}: discrete overshoot {:.2} % settle {:?} | continuous overshoot {:.2} % settle {:?} | MSE {mse:.3e}",
        discrete.metrics.overshoot_pct,
        discrete.metrics.settling_time,
        reference.metrics.overshoot_pct,
        reference.metrics.settling_time
    );
    (
        discrete.metrics.final_output,
        mse,
        (discrete.metrics.overshoot_pct - reference.metrics.overshoot_pct).abs(),
    )
}

#[test]
fn afopi_vtol_discrete_loop_tracks_the_continuous_one() {
    let vtol = Plant::tf(&[4.27], &[0.1817, 0.1449, 1.0], 0.8).expect("plant");
    let c = Controller::FoPi {
        kp: 0.0025,
        ki: 38.3771,
        lambda: 0.932,
    };
    let (last, mse, d_os) = run(&vtol, &c, 0.0065, 0.4, 5, 60.0);
    assert!(
        (last - 1.0).abs() < 0.01,
        "settles at the reference: {last}"
    );
    assert!(mse < 1e-5, "closed-loop MSE {mse}");
    assert!(d_os < 0.5, "overshoot differs by {d_os} points");
}

#[test]
fn fo_kc_ur10_discrete_loop_at_0_1_s() {
    // ωc = 15.7 rad/s at Ts = 0.1 s is half the Nyquist frequency: the hold
    // alone delays by Ts/2 (45° at ωc), so the sampled loop overshoots far more
    // than the continuous one (measured 88.7 % vs 21.5 %) yet stays stable.
    let joint = Plant::tf(&[0.42685], &[0.0026825, 1.0, 0.0], 0.0).expect("plant");
    let c = Controller::FoPi {
        kp: 28.71,
        ki: 6.44,
        lambda: 0.85,
    };
    let (last, _, _) = run(&joint, &c, 0.1, 15.7, 4, 10.0);
    assert!((last - 1.0).abs() < 0.02, "stable and settled: {last}");
    // Against the continuous loop that includes the hold's Ts/2 delay, the
    // loops agree in shape (measured overshoot 88.7 % vs 93.8 %, MSE 2.1e-2:
    // at PM ≈ 10° small phase differences show as large output differences).
    let held = Plant::tf(&[0.42685], &[0.0026825, 1.0, 0.0], 0.05).expect("plant");
    let d = discretize(
        &c,
        &DiscretizeSpec {
            ts: 0.1,
            wc: 15.7,
            order: 4,
            method: Method::Oustaloup,
            alpha: None,
            memory: None,
        },
    )
    .expect("discretize");
    let coeffs = DiscreteCoefficients::new(d.sections, 0.1, -1e9, 1e9).expect("coefficients");
    let spec = SimulationSpec {
        step: 1.0,
        duration: 10.0,
        noise_sigma: 0.0,
        seed: 1,
    };
    let discrete = closed_loop(&joint, &coeffs, &spec).expect("discrete loop");
    let reference =
        continuous_reference(&held, &c, 15.7, 0.1, (-1e9, 1e9), &spec).expect("reference");
    let mse = output_mse(&discrete, &reference);
    eprintln!(
        "with Ts/2 delay: continuous overshoot {:.2} %, MSE {mse:.3e}",
        reference.metrics.overshoot_pct
    );
    assert!(mse < 0.04, "closed-loop MSE {mse}");
    let d_os = (discrete.metrics.overshoot_pct - reference.metrics.overshoot_pct).abs();
    assert!(d_os < 10.0, "overshoot differs by {d_os} points");
}

/// The relay paper's PI^λD^μ for the servo (eq. 1, the published design).
fn servo_relay_design() -> Controller {
    Controller::PiLambdaDMu {
        k_prime: 1.0,
        x: 0.0010368,
        lambda1: 0.434783,
        lambda: 1.1648,
        lambda2: 3.946786,
        mu: 1.144,
    }
}

/// A swap in mid-run is bumpless: the relay paper's PI^λD^μ for the servo
/// (eq. 1; a lead with x = 0.001 makes its high-frequency gain ~10³), started
/// with `bumpless_state(u0, e0)` and fed the same error, stays at `u0` up to
/// its integral action instead of kicking by that gain.
#[test]
fn bumpless_swap_does_not_kick_a_high_gain_lead() {
    let c = servo_relay_design();
    let ts = 0.001;
    let d = fractune_tuning::auto_discrete::select(&c, ts, 2.3, None)
        .expect("discretises")
        .chosen;
    let coeffs = DiscreteCoefficients::with_fir(d.sections, d.fir, ts, -10.0, 10.0).expect("valid");
    let (u0, e0) = (0.5, 0.1);
    let mut st = coeffs.bumpless_state(u0, e0);
    let first = coeffs.process(&mut st, e0);
    assert!((first - u0).abs() < 1e-9, "first output {first}");
    let mut worst: f64 = 0.0;
    for _ in 0..100 {
        worst = worst.max((coeffs.process(&mut st, e0) - u0).abs());
    }
    // The kick it must not give is the lead's high-frequency gain × e0:
    // k'·λ1^λ·x^-μ·e0 ≈ 100. What it may do is integrate e0: the PI^λ's
    // rate k'·λ1^λ·λ/λ1·e0 ≈ 0.1 /s, which its lead turns into an offset of
    // about λ2^μ × that rate (≈ 0.5) within a few of its 4 ms time constant.
    let kick = fractune_tuning::frequency::FrequencyResponse::response(&c, 1e6).norm() * e0;
    assert!(kick > 50.0, "{kick}");
    assert!(
        worst < 0.5,
        "moved {worst} within 0.1 s (a kick would be {kick})"
    );
}

/// The switch of a tracked bumpless transfer: a controller that has run on
/// the real error for a while is shifted to the output in use; its next
/// outputs continue from there without a kick and keep its own dynamics.
#[test]
fn shift_to_keeps_the_dynamics_and_moves_the_output() {
    let c = servo_relay_design();
    let ts = 0.001;
    let d = fractune_tuning::auto_discrete::select(&c, ts, 2.3, None)
        .expect("discretises")
        .chosen;
    let coeffs =
        DiscreteCoefficients::with_fir(d.sections, d.fir, ts, -100.0, 100.0).expect("valid");
    // Two copies track the same error history (a slow sine) for 1 s.
    let e = |k: usize| 0.1 * (k as f64 * ts * 3.0).sin();
    let mut a = coeffs.zero_state();
    for k in 0..1000 {
        coeffs.process(&mut a, e(k));
    }
    let mut b = a.clone();
    let u0 = 0.7;
    coeffs.shift_to(&mut b, u0, e(1000));
    let (ua, ub) = (
        coeffs.process(&mut a, e(1000)),
        coeffs.process(&mut b, e(1000)),
    );
    assert!((ub - u0).abs() < 1e-9, "first output {ub}");
    // From then on the shifted copy is the original plus a constant offset.
    for k in 1001..1300 {
        let (xa, xb) = (coeffs.process(&mut a, e(k)), coeffs.process(&mut b, e(k)));
        let offset = (xb - xa) - (ub - ua);
        assert!(
            offset.abs() < 1e-4 * (1.0 + (ub - ua).abs()),
            "drift {offset} at {k}"
        );
    }
}

/// Anti-windup by conditioning: the relay paper's servo design (a lead with
/// x = 0.001 kicks every step into the limits) with its output limited to
/// ±10 overshoots a 0.2 step by ~12 %, as without limits, where holding every
/// section's state during the kick froze the lead's memory and gave ~200 %.
#[test]
fn saturated_servo_step_keeps_its_shape() {
    let c = servo_relay_design();
    let ts = 0.001;
    let plant = Plant::tf(&[0.55], &[0.6, 1.0, 0.0], 0.05).expect("servo");
    let d = fractune_tuning::auto_discrete::select(&c, ts, 2.3, None)
        .expect("discretises")
        .chosen;
    let limited =
        DiscreteCoefficients::with_fir(d.sections, d.fir, ts, -10.0, 10.0).expect("valid");
    let run = closed_loop(
        &plant,
        &limited,
        &SimulationSpec {
            step: 0.2,
            duration: 20.0,
            noise_sigma: 0.0,
            seed: 1,
        },
    )
    .expect("runs");
    let m = run.metrics;
    assert!(m.overshoot_pct < 15.0, "overshoot {} %", m.overshoot_pct);
    assert!(
        (m.final_output - 0.2).abs() < 0.002,
        "final {}",
        m.final_output
    );
    assert_eq!(m.peak_control, 10.0, "the kick does reach the limit");
}

/// A PI^λ with λ > 1 (AFOPI picks 1.056 on a third-order lag at 0.4 rad/s):
/// split as s^-2 · s^0.944 its Oustaloup sum lost the near-cancelling pair to
/// rounding and every loop "diverged" within a second; split as
/// s^-1 · s^-0.056 it is exact to the band and the loop settles.
#[test]
fn an_integration_order_above_one_discretises_stably() {
    let plant = Plant::sopdt_wn(0.9948, 0.68677, 0.89356, 0.55227).expect("plant");
    let c = Controller::FoPi {
        kp: 0.88417,
        ki: 0.40811,
        lambda: 1.056,
    };
    let spec = SimulationSpec {
        step: 1.0,
        duration: 60.0,
        noise_sigma: 0.0,
        seed: 1,
    };
    let reference = continuous_reference(
        &plant,
        &c,
        0.4,
        0.005,
        (f64::NEG_INFINITY, f64::INFINITY),
        &spec,
    )
    .expect("the continuous loop runs");
    assert!(
        (reference.metrics.final_output - 1.0).abs() < 0.01,
        "{:?}",
        reference.metrics
    );
    let (last, mse, _) = run(&plant, &c, 0.005, 0.4, 6, 60.0);
    assert!(
        (last - 1.0).abs() < 0.01 && mse < 1e-5,
        "final {last}, closed-loop MSE {mse}"
    );
}

/// Issue #14: the published FO-KC controller 28.71(1 + 6.44 s^-0.856) at the
/// UR10's Ts = 0.26825 ms. Expanded into one polynomial, the recurrence of
/// an order-5+ cascade has a root outside the unit circle in f64 and grows
/// without bound; it is withheld (with the reason) wherever it does not
/// reproduce the sections, and published where it does.
#[test]
fn an_unstable_expanded_recurrence_is_withheld() {
    let c = Controller::FoPi {
        kp: 28.71,
        ki: 6.44,
        lambda: 0.856,
    };
    let mut withheld = 0;
    for order in [2, 3, 5, 8] {
        for method in [Method::Oustaloup, Method::Nrtf, Method::Cfe] {
            let Ok(d) = discretize(
                &c,
                &DiscretizeSpec {
                    ts: 0.00026825,
                    wc: 15.7,
                    order,
                    method,
                    alpha: None,
                    memory: None,
                },
            ) else {
                continue;
            };
            match (&d.recurrence, &d.recurrence_withheld) {
                (Some(r), None) => {
                    // Published: it runs as the sections do for 20 000 samples.
                    assert_eq!(r.a.len(), r.b.len() + 1);
                }
                (None, Some(why)) => {
                    withheld += 1;
                    eprintln!("{method:?} {order}: {why}");
                    assert!(why.contains("run the sections"), "{why}");
                }
                other => panic!("{method:?} {order}: {other:?}"),
            }
            eprintln!(
                "{method:?} order {order}: withheld {}",
                d.recurrence.is_none()
            );
        }
    }
    assert!(withheld > 0, "the published case is withheld at some order");
}
