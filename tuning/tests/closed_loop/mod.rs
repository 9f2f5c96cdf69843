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
