//! Design-method timings: `cargo bench -p fractune-tuning`.
//!
//! Targets (issue #2): AFOPI sweep (λ step 0.001, exact GM) < 5 ms,
//! FO-KC < 1 ms. Figures are recorded in the README.

use divan::black_box;
use fractune_tuning::design::*;
use fractune_tuning::frequency::{FrequencyResponse, phase_slope};
use fractune_tuning::{MarginOptions, OpenLoop, Plant, analyze, margins::margins};
use num_complex::Complex64;

fn main() {
    divan::main();
}

fn vtol() -> Plant {
    Plant::tf(&[4.27], &[0.1817, 0.1449, 1.0], 0.8).expect("vtol")
}

#[divan::bench]
fn afopi_vtol(b: divan::Bencher) {
    let plant = vtol();
    let spec = AfopiSpec::new(0.4, 75.0);
    b.bench(|| afopi(black_box(&plant), black_box(&spec)).expect("design"));
}

#[divan::bench(args = ["analytic", "numeric"])]
fn fo_kc_ur10(b: divan::Bencher, derivative: &str) {
    let mut spec = FoKcSpec::new(
        15.7,
        60.0,
        Complex64::new(-0.001143, -0.02714),
        Complex64::new(-0.0006172, -0.001826),
    );
    if derivative == "numeric" {
        spec.derivative = ControllerDerivative::Numeric { relative_step: 0.1 };
    }
    b.bench(|| fo_kc(black_box(&spec)).expect("design"));
}

#[divan::bench]
fn relay_fopid_servo(b: divan::Bencher) {
    let plant = Plant::tf(&[0.55], &[0.6, 1.0, 0.0], 0.05).expect("servo");
    let g = plant.response(2.3);
    let spec = RelayFopidSpec::new(2.3, 72.0, g, phase_slope(g, plant.derivative(2.3)));
    b.bench(|| relay_fopid(black_box(&spec)).expect("design"));
}

#[divan::bench]
fn margins_vtol_wide_band(b: divan::Bencher) {
    let plant = vtol();
    let c = afopi(&plant, &AfopiSpec::new(0.4, 75.0))
        .expect("design")
        .controller;
    let opts = MarginOptions::around(0.4, 3.0);
    b.bench(|| margins(&OpenLoop::new(black_box(&plant), &c), &opts).expect("margins"));
}

#[divan::bench]
fn analyze_vtol(b: divan::Bencher) {
    let plant = vtol();
    let c = afopi(&plant, &AfopiSpec::new(0.4, 75.0))
        .expect("design")
        .controller;
    let opts = MarginOptions::around(0.4, 3.0);
    b.bench(|| analyze(black_box(&plant), &c, &opts).expect("analysis"));
}

/// One tick of the runtime controller: the AFOPI FO-PI at 6.5 ms, Oustaloup order 8
/// (9 sections). Issue #3 target: < 1 µs.
#[divan::bench]
fn discrete_tick_order_8(b: divan::Bencher) {
    use fractune_tuning::Controller;
    use fractune_tuning::discrete::{DiscreteCoefficients, DiscretizeSpec, Method, discretize};
    let c = Controller::FoPi {
        kp: 0.0025,
        ki: 38.3771,
        lambda: 0.932,
    };
    let d = discretize(
        &c,
        &DiscretizeSpec {
            ts: 0.0065,
            wc: 0.4,
            order: 8,
            method: Method::Oustaloup,
            alpha: None,
            memory: None,
        },
    )
    .expect("discretize");
    let coeffs = DiscreteCoefficients::new(d.sections, 0.0065, -10.0, 10.0).expect("coeffs");
    let mut st = coeffs.zero_state();
    let mut e = 0.1;
    b.bench_local(|| {
        e = -e;
        coeffs.process(&mut st, black_box(e))
    });
}

/// `--method auto` on the AFOPI controller at 6.5 ms: every method and order
/// ranked by band error (no plant). Issue #3 target: < 100 ms.
#[divan::bench(sample_count = 10)]
fn discretize_auto_afopi(b: divan::Bencher) {
    use fractune_tuning::Controller;
    use fractune_tuning::auto_discrete::select;
    let c = Controller::FoPi {
        kp: 0.0025,
        ki: 38.3771,
        lambda: 0.932,
    };
    b.bench(|| select(black_box(&c), 0.0065, 0.4, None).expect("auto"));
}

/// Step identification of a noisy SOPDT record (VTOL-like, 5 ms, 2 %
/// noise, step at t = 0, so the baseline is fitted too). Issue #13 target:
/// 8 000 samples < 3 ms.
#[divan::bench(sample_count = 20, args = [8_000, 10_000])]
fn identify_samples(b: divan::Bencher, samples: u32) {
    use fractune_tuning::identify::{IdentifyOptions, StepModel, identify};
    let truth = StepModel::Sopdt {
        k: 4.27,
        wn: 2.346,
        zeta: 0.17,
        delay: 0.8,
    };
    let mut rng = fractune_tuning::rng::Rng::new(1);
    let t: Vec<f64> = (0..samples).map(|i| f64::from(i) * 0.005).collect();
    let u = vec![6.3; t.len()];
    let y: Vec<f64> = t
        .iter()
        .map(|&v| 6.3 * truth.response(v) + 0.02 * 6.3 * 4.27 * rng.normal())
        .collect();
    let opts = IdentifyOptions::default();
    b.bench(|| identify(black_box(&t), &u, &y, &opts).expect("identify"));
}
