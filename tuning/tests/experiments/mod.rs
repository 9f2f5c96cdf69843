//! The experiments against exactly sampled plants (issue #4 acceptance for the
//! state machines; the whole pipeline, pure, is in `autotune/`).

use fractune_tuning::experiment::*;
use fractune_tuning::frequency::FrequencyResponse;
use fractune_tuning::simulate::ZohPlant;
use fractune_tuning::{Plant, TuningError};
use num_complex::Complex64;

fn servo() -> Plant {
    Plant::tf(&[0.55], &[0.6, 1.0, 0.0], 0.05).expect("servo")
}

fn envelope(u: f64, dev: f64, duration: f64) -> Envelope {
    Envelope {
        u_min: -u,
        u_max: u,
        max_deviation: dev,
        max_duration: duration,
    }
}

/// Runs `exp` against `plant` at `ts` until it finishes or `limit` samples.
fn run<E: Experiment>(exp: &mut E, plant: &Plant, ts: f64, limit: usize) -> Step<E::Result> {
    let mut p = ZohPlant::new(plant, ts).expect("zoh");
    for k in 0..limit {
        let t = k as f64 * ts;
        match exp.step(t, p.output()) {
            Step::Output(u) => p.step(u),
            other => return other,
        }
    }
    panic!("experiment did not finish in {limit} samples")
}

/// Feeds `exp` samples `y(t)` every 10 ms until it aborts.
fn until_abort<E: Experiment>(exp: &mut E, y: impl Fn(f64) -> f64) -> Abort {
    for k in 0..1_000_000 {
        let t = k as f64 * 0.01;
        if let Step::Aborted(a) = exp.step(t, y(t)) {
            return a;
        }
    }
    panic!("no abort")
}

/// The UR10 joint model fitted to the FO-KC paper's point (errata).
fn ur10_joint() -> Plant {
    Plant::tf(&[0.42685], &[0.0026825, 1.0, 0.0], 0.0).expect("joint")
}

/// The paper's closed-loop sine test at 15.7 rad/s around kp = 1, unit
/// amplitude, over `periods` (the last 10 measured).
fn ur10_sine(periods: usize) -> SineSettings {
    SineSettings {
        u0: 0.0,
        y0: 0.0,
        amplitude: 1.0,
        omega: 15.7,
        mode: SineMode::Closed { kp: 1.0 },
        periods,
        measure_periods: 10,
        envelope: envelope(10.0, 5.0, 100.0),
    }
}

fn rel(a: Complex64, b: Complex64) -> f64 {
    (a - b).norm() / b.norm()
}

#[test]
fn relay_search_reaches_the_target_on_the_servo() {
    let relay = RelaySettings::new(0.0, 0.0, 1.0, envelope(2.0, 5.0, 600.0));
    let mut search = RelaySearch::new(RelaySearchSettings::new(relay, 2.3)).expect("settings");
    let Step::Done(r) = run(&mut search, &servo(), 0.001, 1_000_000) else {
        panic!("search failed")
    };
    let hit = r.tests[r.at_target];
    assert!((hit.omega - 2.3).abs() < 0.01 * 2.3, "ω = {}", hit.omega);
    // The first-harmonic ratio is the plant; the describing function is biased.
    let exact = servo().response(hit.omega);
    let harmonic = Complex64::new(hit.harmonic[0], hit.harmonic[1]);
    let df = Complex64::new(hit.describing_function[0], hit.describing_function[1]);
    assert!(
        rel(harmonic, exact) < 2e-3,
        "harmonic {harmonic} vs {exact}"
    );
    assert!(rel(df, exact) > rel(harmonic, exact), "DF {df}");
    // G(jωc) at exactly 2.3 and the phase slope (exact −0.25658 rad/(rad/s)).
    assert!(rel(r.plant_point(), servo().response(2.3)) < 2e-3);
    assert!(
        (r.phase_slope + 0.25658).abs() < 0.01,
        "slope {}",
        r.phase_slope
    );
    assert!(r.tests.len() <= 12 && r.tests[0].theta == 0.0);
    eprintln!(
        "relay search: {} tests, θ* = {:.4} s, ω = {:.5}, slope {:.5}, Ku {:.4}, Tu {:.4}",
        r.tests.len(),
        hit.theta,
        hit.omega,
        r.phase_slope,
        r.ultimate[0],
        r.ultimate[1]
    );
}

#[test]
fn sine_test_on_the_ur10_joint_in_closed_loop() {
    let joint = ur10_joint();
    let w = 15.7;
    let mut test = SineTest::new(ur10_sine(100)).expect("settings");
    let Step::Done(r) = run(&mut test, &joint, 0.001, 1_000_000) else {
        panic!("sine failed")
    };
    let p = joint.response(w);
    let dp = joint.derivative(w);
    eprintln!(
        "sine: P {} vs {p} ({:.2e}), dP {} vs {dp} ({:.2e})",
        r.response(),
        rel(r.response(), p),
        r.slope(),
        rel(r.slope(), dp)
    );
    assert!(rel(r.response(), p) < 0.01);
    assert!(rel(r.slope(), dp) < 0.02);
}

#[test]
fn sine_test_open_loop_on_a_lag() {
    let lag = Plant::fopdt(2.0, 0.5, 0.1).expect("lag");
    let settings = SineSettings {
        u0: 0.5,
        y0: 1.0,
        amplitude: 0.2,
        omega: 3.0,
        mode: SineMode::Open,
        periods: 40,
        measure_periods: 8,
        envelope: envelope(1.0, 2.0, 100.0),
    };
    let mut test = SineTest::new(settings).expect("settings");
    let mut p = ZohPlant::new(&lag, 0.001).expect("zoh");
    // Start at the operating point: u0 = 0.5 held long before.
    for _ in 0..20_000 {
        p.step(0.5);
    }
    let mut k = 0;
    let r = loop {
        let t = k as f64 * 0.001;
        match test.step(t, p.output()) {
            Step::Output(u) => p.step(u),
            Step::Done(r) => break r,
            Step::Aborted(a) => panic!("{a:?}"),
        }
        k += 1;
    };
    assert!(
        rel(r.response(), lag.response(3.0)) < 2e-3,
        "{}",
        r.response()
    );
    assert!(rel(r.slope(), lag.derivative(3.0)) < 0.01, "{}", r.slope());
}

#[test]
fn every_envelope_violation_aborts_in_the_sample_that_shows_it() {
    let env = envelope(2.0, 1.0, 10.0);
    let base = StepSettings {
        u0: 0.0,
        y0: 0.0,
        step: 1.0,
        pre_step: 0.1,
        settle_window: 1.0,
        min_duration: 0.5,
        settle_timeout: 5.0,
        envelope: env,
        return_to_start: false,
    };
    // Deviation: the 5th sample jumps past 1.0.
    let mut t = StepTest::new(base).expect("ok");
    for k in 0..4 {
        assert!(t.step(k as f64 * 0.01, 0.0).output().is_some());
    }
    match t.step(0.04, 1.5) {
        Step::Aborted(a) => {
            assert!(matches!(a.reason, AbortReason::Deviation { .. }), "{a:?}");
            assert_eq!(a.record.len(), 4, "the data so far");
            assert_eq!(a.at, 0.04);
        }
        s => panic!("{s:?}"),
    }
    // Afterwards the safe output, nothing recorded.
    assert_eq!(t.step(0.05, 0.0), Step::Output(0.0));
    // NaN sample, time going backwards.
    let mut t = StepTest::new(base).expect("ok");
    t.step(0.0, 0.0);
    assert!(matches!(
        t.step(0.01, f64::NAN),
        Step::Aborted(Abort {
            reason: AbortReason::BadSample { .. },
            ..
        })
    ));
    let mut t = StepTest::new(base).expect("ok");
    t.step(0.0, 0.0);
    assert!(matches!(
        t.step(0.0, 0.0),
        Step::Aborted(Abort {
            reason: AbortReason::BadTime { .. },
            ..
        })
    ));
    // Not settled: the output keeps ramping.
    let mut t = StepTest::new(StepSettings {
        envelope: envelope(2.0, 100.0, 100.0),
        ..base
    })
    .expect("ok");
    let reason = until_abort(&mut t, |tt| 0.1 * tt);
    assert!(
        matches!(reason.reason, AbortReason::NotSettled { .. }),
        "{reason:?}"
    );
    assert!(
        (reason.at - 5.11).abs() < 0.011,
        "aborts right after the timeout: {}",
        reason.at
    );
    // Timeout (max duration) on a sine test.
    let mut s = SineTest::new(SineSettings {
        u0: 0.0,
        y0: 0.0,
        amplitude: 0.5,
        omega: 1.0,
        mode: SineMode::Open,
        periods: 100,
        measure_periods: 5,
        envelope: envelope(2.0, 10.0, 1.0),
    })
    .expect("ok");
    let a = until_abort(&mut s, |_| 0.0);
    assert!(matches!(a.reason, AbortReason::Timeout { .. }));
    assert!(a.at > 1.0 && a.at <= 1.0 + 0.011);
    // Output limit: the closed-loop sine would command too much.
    let mut s = SineTest::new(SineSettings {
        mode: SineMode::Closed { kp: 10.0 },
        envelope: envelope(1.0, 10.0, 100.0),
        ..SineSettings {
            u0: 0.0,
            y0: 0.0,
            amplitude: 0.5,
            omega: 1.0,
            mode: SineMode::Open,
            periods: 100,
            measure_periods: 5,
            envelope: envelope(2.0, 10.0, 1.0),
        }
    })
    .expect("ok");
    let a = until_abort(&mut s, |_| 0.0);
    assert!(matches!(a.reason, AbortReason::OutputLimit { .. }), "{a:?}");
    // No oscillation: a relay on a plant that never crosses back.
    let relay = RelaySettings {
        oscillation_timeout: 2.0,
        ..RelaySettings::new(0.0, 0.0, 1.0, envelope(2.0, 100.0, 100.0))
    };
    let mut r = RelayTest::new(relay).expect("ok");
    let a = until_abort(&mut r, |_| -0.5);
    assert!(
        matches!(a.reason, AbortReason::NoOscillation { .. }),
        "{a:?}"
    );
    assert!(a.at > 2.0 && a.at <= 2.011);
    // Unreachable target: above the θ = 0 frequency.
    let relay = RelaySettings::new(0.0, 0.0, 1.0, envelope(2.0, 5.0, 600.0));
    let mut search = RelaySearch::new(RelaySearchSettings::new(relay, 50.0)).expect("ok");
    match run(&mut search, &servo(), 0.001, 1_000_000) {
        Step::Aborted(a) => assert!(matches!(a.reason, AbortReason::Unreachable { .. }), "{a:?}"),
        s => panic!("{s:?}"),
    }
    // Invalid settings are refused up front.
    let e = RelayTest::new(RelaySettings::new(0.0, 0.0, 3.0, envelope(2.0, 5.0, 10.0)))
        .expect_err("relay amplitude outside the output limits");
    assert!(matches!(e, TuningError::OutOfRange { .. }), "{e}");
}

/// The daemon's case: the search starts about a live operating point (a small
/// output bias, a non-zero setpoint) on a fast servo whose limit cycle spans
/// only ~120 samples, so its periods jitter by a sample.
#[test]
fn relay_search_converges_about_a_biased_operating_point() {
    let fast = Plant::tf(&[0.55], &[0.06, 1.0, 0.0], 0.005).expect("servo/10");
    let y0 = 1.0;
    let relay = RelaySettings::new(-0.0017, y0, 1.0, envelope(2.0, 1.0, 60.0));
    let mut search = RelaySearch::new(RelaySearchSettings::new(relay, 23.0)).expect("settings");
    let mut p = ZohPlant::new(&fast, 0.001).expect("zoh");
    let mut out = None;
    for k in 0..60_000 {
        let t = k as f64 * 0.001;
        match search.step(t, p.output() + y0) {
            Step::Output(u) => p.step(u),
            Step::Done(r) => {
                out = Some(r);
                break;
            }
            Step::Aborted(a) => panic!("aborted: {:?} after {} tests", a.reason, a.record.len()),
        }
    }
    let r = out.expect("finished within 60 s");
    assert!(
        (r.tests[r.at_target].omega - 23.0).abs() < 0.01 * 23.0,
        "{:?}",
        r.tests
    );
    assert!(rel(r.plant_point(), fast.response(23.0)) < 0.02);
}

/// A live step test hands the plant back at its operating point: after the
/// step up settles the output returns to u0 and the test ends only once y
/// is back near its baseline; the identification record is the step up.
#[test]
fn step_test_returns_the_plant_to_its_operating_point() {
    let plant = Plant::fopdt(2.0, 1.0, 0.2).expect("plant");
    let (u0, y0) = (1.5, 3.0);
    let ts = 0.01;
    let mut sim = ZohPlant::new(&plant, ts).expect("zoh");
    // Start at the steady state of u0 (y = K·u0 = 3).
    for _ in 0..2000 {
        sim.step(u0);
    }
    let mut test = StepTest::new(StepSettings {
        u0,
        y0,
        step: 0.5,
        pre_step: 0.5,
        settle_window: 1.0,
        min_duration: 1.0,
        settle_timeout: 60.0,
        envelope: envelope(3.0, 5.0, 120.0),
        return_to_start: true,
    })
    .expect("valid");
    let mut k = 0;
    let (result, y_end) = loop {
        let t = k as f64 * ts;
        let y = sim.output();
        match test.step(t, y) {
            Step::Output(u) => sim.step(u),
            Step::Done(r) => break (r, y),
            Step::Aborted(a) => panic!("{a:?}"),
        }
        k += 1;
        assert!(k < 20_000, "never finished");
    };
    assert!(
        (y_end - y0).abs() <= 0.05 * 1.0 + 0.01,
        "back at the operating point: y = {y_end} (y0 = {y0}, change 1.0)"
    );
    assert!(result.returned_after > 1.0, "{}", result.returned_after);
    // The identification record is the step up, ending at its settled level.
    let last_y = *result.record.y.last().expect("samples");
    assert!((last_y - 4.0).abs() < 0.05, "{last_y}");
    assert!(result.record.u.iter().all(|&u| u == u0 || u == u0 + 0.5));
}

/// A relay search is short: on the papers' servo and two plants nobody wrote
/// a paper about it finishes within 20 periods of ωc (it took 62.8 on the
/// servo with the secant search and 6 + 4 periods a test), with `G(jωc)`
/// within 2e-3 (relative, complex) / 0.15° and the phase slope within 2 %.
#[test]
fn relay_search_finishes_within_twenty_periods_of_wc() {
    for (name, plant, wc) in [
        ("servo", servo(), 2.3),
        (
            "third-order lag",
            Plant::tf(&[1.0], &[1.0, 3.0, 3.0, 1.0], 0.2).expect("plant"),
            0.7,
        ),
        ("fopdt", Plant::fopdt(1.0, 2.0, 0.5).expect("plant"), 0.5),
    ] {
        let relay = RelaySettings::new(0.0, 0.0, 1.0, envelope(2.0, 5.0, 5000.0));
        let mut search = RelaySearch::new(RelaySearchSettings::new(relay, wc)).expect("settings");
        let Step::Done(r) = run(&mut search, &plant, 0.001, 10_000_000) else {
            panic!("{name}: the search failed")
        };
        let periods = r.record.duration() * wc / (2.0 * std::f64::consts::PI);
        let exact = plant.response(wc);
        let g = r.plant_point();
        let phase_err = (g.arg() - exact.arg()).to_degrees().abs();
        let h = 1e-4;
        let slope = (plant.phase(wc + h) - plant.phase(wc - h)) / (2.0 * h);
        eprintln!(
            "{name}: {} tests, {periods:.1} periods of ωc, |G| error {:.3} %, phase {phase_err:.3}°, slope {:.4} (exact {slope:.4})",
            r.tests.len(),
            100.0 * (g.norm() / exact.norm() - 1.0),
            r.phase_slope
        );
        assert!(periods <= 20.0, "{name}: {periods:.1} periods");
        assert!(rel(g, exact) < 2e-3, "{name}: G {g} vs {exact}");
        assert!(phase_err < 0.15, "{name}: phase off by {phase_err}°");
        assert!(
            ((r.phase_slope - slope) / slope).abs() < 0.02,
            "{name}: slope {} vs {slope}",
            r.phase_slope
        );
    }
}

/// Through a drive link (the feedback one or two samples late, quantised to
/// 1e-4) at 200 and 100 Hz, where the sampled cycle's frequency moves in
/// coarse steps (a delay search that keeps landing on one frequency): the
/// search still ends within 20 periods and `G(jωc)` of what it sees (the
/// plant behind the hold and the link's delay) is right to 1 % / 1°.
#[test]
fn relay_search_through_a_late_quantised_link_ends_and_is_right() {
    let plant = Plant::tf(&[0.55], &[0.15, 1.0, 0.0], 0.0125).expect("servo4");
    let wc = 9.2;
    for (ts, late) in [(0.005f64, 1usize), (0.005, 2), (0.01, 1)] {
        let relay = RelaySettings::new(0.0, 0.0, 1.0, envelope(2.0, 5.0, 5000.0));
        let mut search = RelaySearch::new(RelaySearchSettings::new(relay, wc)).expect("settings");
        let mut p = ZohPlant::new(&plant, ts).expect("zoh");
        let mut line = std::collections::VecDeque::from(vec![0.0; late]);
        let mut k = 0u64;
        let r = loop {
            let y = (line.pop_front().expect("line") / 1e-4f64).round() * 1e-4;
            line.push_back(p.output());
            match search.step(k as f64 * ts, y) {
                Step::Output(u) => p.step(u),
                Step::Done(r) => break r,
                Step::Aborted(a) => panic!("ts {ts}, {late} late: {a:?}"),
            }
            k += 1;
        };
        let periods = r.record.duration() * wc / (2.0 * std::f64::consts::PI);
        // What the relay sees: the plant behind the hold (half a sample)
        // and the link's late samples.
        let seen = plant.response(wc) * Complex64::from_polar(1.0, -wc * ts * (late as f64 + 0.5));
        let g = r.plant_point();
        let phase_err = (g / seen).arg().to_degrees().abs();
        let mag_err = (g.norm() / seen.norm() - 1.0).abs();
        eprintln!(
            "ts {ts}, {late} late: {} tests, {periods:.1} periods, |G| {:.2} %, phase {phase_err:.2}°",
            r.tests.len(),
            100.0 * mag_err
        );
        assert!(periods <= 20.0, "ts {ts}: {periods:.1} periods");
        assert!(
            mag_err < 0.01 && phase_err < 1.0,
            "ts {ts}: G {g} vs {seen}"
        );
    }
}

/// Issue #13: the sine test in 20 periods (it took 100). A sine from rest into
/// the UR10's P loop leaves a drift with a time constant of ~6 periods; it is
/// modelled rather than waited out, and the slope integral stops where the
/// transient does when there is no drift, so noise does not accumulate over
/// the run. Noise σ = 1 %
/// and 10 % of the output oscillation, 8 seeds each.
#[test]
fn sine_test_in_twenty_periods_under_noise() {
    let joint = ur10_joint();
    let w = 15.7;
    let (p, dp) = (joint.response(w), joint.derivative(w));
    let t_cl = p / (1.0 + p);
    // Noise-free the estimator is exact to the sampling; under noise P (which
    // sets the PM at ωc) stays within 0.2 % / 1.5 %, while the slope (which
    // shapes the flatness around ωc) is limited by how well 20 periods
    // separate the drift from P.
    for (share, p_tol, dp_tol) in [(0.0, 1e-5, 1e-3), (0.01, 2e-3, 0.2), (0.1, 0.015, 2.0)] {
        let sigma = share * t_cl.norm();
        let (mut worst_p, mut worst_dp) = (0f64, 0f64);
        for seed in 1..=8 {
            let mut rng = fractune_tuning::rng::Rng::new(seed);
            let mut test = SineTest::new(ur10_sine(20)).expect("settings");
            let mut plant = ZohPlant::new(&joint, 0.001).expect("zoh");
            let mut k = 0;
            let r = loop {
                let t = k as f64 * 0.001;
                match test.step(t, plant.output() + sigma * rng.normal()) {
                    Step::Output(u) => plant.step(u),
                    Step::Done(r) => break r,
                    Step::Aborted(a) => panic!("{a:?}"),
                }
                k += 1;
            };
            worst_p = worst_p.max(rel(r.response(), p));
            worst_dp = worst_dp.max(rel(r.slope(), dp));
        }
        eprintln!(
            "sine, 20 periods, noise {:.0} %: P error {worst_p:.2e}, dP/dω error {worst_dp:.2e}",
            100.0 * share
        );
        assert!(worst_p < p_tol, "noise {share}: P error {worst_p}");
        assert!(worst_dp < dp_tol, "noise {share}: dP/dω error {worst_dp}");
    }
}

/// A lag whose first θ guess is long (1/(s+1)e^{-0.1s}: ω0 = 16.4 rad/s, ωc
/// = 0.5): for θ after a retarget the relay replays the previous test's
/// switches, and counting those periods "converged" the new test on the old
/// oscillation and sent the next θ to 2 400 s (the search never ended).
#[test]
fn relay_search_does_not_measure_the_replayed_oscillation() {
    let plant = Plant::fopdt(1.0, 1.0, 0.1).expect("plant");
    let wc = 0.5;
    let relay = RelaySettings::new(0.0, 0.0, 1.0, envelope(10.0, 50.0, 600.0));
    let mut search = RelaySearch::new(RelaySearchSettings::new(relay, wc)).expect("settings");
    let Step::Done(r) = run(&mut search, &plant, 0.001, 600_000) else {
        panic!("search failed")
    };
    let hit = r.tests[r.at_target];
    assert!((hit.omega - wc).abs() < 0.01 * wc, "ω = {}", hit.omega);
    let periods = r.record.duration() * wc / std::f64::consts::TAU;
    assert!(periods <= 20.0, "{periods} periods of ωc");
    assert!(
        rel(r.plant_point(), plant.response(wc)) < 5e-3,
        "{:?}",
        r.plant_point()
    );
}

/// The arm's joint 1 at the paper's start pose (linearised: 1/(D11 s² + c s +
/// ∂G/∂β), an unstable pole at 4.5 rad/s) under its two-zone FOPID,
/// discretised at 1 kHz: the loop an experiment through the controller runs in.
fn unstable_joint_loop() -> (Plant, fractune_tuning::discrete::DiscreteCoefficients) {
    joint_loop(fractune_tuning::Controller::FoPid {
        kp: 5000.0,
        ki: 1.0,
        lambda: 0.1,
        kd: 0.04,
        mu: 0.7,
    })
}

/// The same joint under a well-damped PID (PM ≈ 60° at 40 rad/s): a relay
/// through a loop needs one whose |T| has no resonant peak for the relay's
/// harmonics to excite (the FOPID above peaks near 3.7).
fn damped_joint_loop() -> (Plant, fractune_tuning::discrete::DiscreteCoefficients) {
    joint_loop(fractune_tuning::Controller::FoPid {
        kp: 2025.0,
        ki: 1.0,
        lambda: 1.0,
        kd: 0.0433,
        mu: 1.0,
    })
}

fn joint_loop(
    c: fractune_tuning::Controller,
) -> (Plant, fractune_tuning::discrete::DiscreteCoefficients) {
    use fractune_tuning::discrete::{DiscreteCoefficients, DiscretizeSpec, discretize};
    let joint = Plant::tf(&[1.0], &[2.498, 0.5, -51.4], 0.0).expect("joint");
    let d = discretize(&c, &DiscretizeSpec::oustaloup(0.001, 20.0, 4)).expect("discretize");
    let k = DiscreteCoefficients::with_fir(d.sections, d.fir, 0.001, -500.0, 500.0)
        .expect("coefficients");
    (joint, k)
}

/// Runs `exp` as the reference of `controller` around `plant` (held at rest at
/// 0), and returns the result.
fn run_through<E: Experiment>(
    exp: &mut E,
    plant: &Plant,
    controller: &fractune_tuning::discrete::DiscreteCoefficients,
    limit: usize,
) -> E::Result {
    let ts = controller.ts();
    let mut p = ZohPlant::new(plant, ts).expect("zoh");
    let mut state = controller.zero_state();
    for k in 0..limit {
        let y = p.output();
        match exp.step(k as f64 * ts, y) {
            Step::Output(r) => p.step(controller.process(&mut state, r - y)),
            Step::Done(r) => return r,
            Step::Aborted(a) => panic!("aborted: {:?} at {}", a.reason, a.at),
        }
    }
    panic!("experiment did not finish in {limit} samples")
}

/// Through the controller the relay search measures the closed loop T; the
/// plant recovered from it is the open-loop plant's own response — on a
/// plant that open loop runs away within a second (the answer is the
/// plant's frequency response, known without the experiment).
#[test]
fn a_relay_through_the_controller_measures_the_unstable_plant() {
    use fractune_tuning::autotune::{Finished, ThroughLoop};
    let (joint, c) = damped_joint_loop();
    for wc in [12.0, 20.0, 35.0] {
        let relay = RelaySettings::new(0.0, 0.0, 0.004, envelope(0.3, 0.3, 120.0));
        let settings = RelaySearchSettings {
            initial_theta: std::f64::consts::PI / wc,
            ..RelaySearchSettings::new(relay, wc)
        };
        let mut search = RelaySearch::new(settings).expect("settings");
        let r = run_through(&mut search, &joint, &c, 200_000);
        let closed = r.plant_point();
        let Finished::Relay(p) = ThroughLoop::new(&c)
            .plant_side(Finished::Relay(r))
            .expect("plant side")
        else {
            unreachable!()
        };
        // The relay's harmonic ratio (trapezoids on the samples) measures
        // the plant with its hold, P·H, open loop as through the loop.
        let hold = |w: f64| {
            (1.0 - Complex64::from_polar(1.0, -w * 0.001)) / Complex64::new(0.0, w * 0.001)
        };
        let truth = joint.response(wc) * hold(wc);
        let slope_truth = {
            let h = 1e-4 * wc;
            let ph = |w: f64| (joint.response(w) * hold(w)).arg();
            (ph(wc + h) - ph(wc - h)) / (2.0 * h)
        };
        eprintln!(
            "ωc {wc}: T {closed:.4}, P {:.4e} (truth {truth:.4e}), slope {:.5} (truth {slope_truth:.5})",
            p.plant_point(),
            p.phase_slope
        );
        assert!(
            rel(p.plant_point(), truth) < 0.03,
            "ωc {wc}: P {} vs {truth}",
            p.plant_point()
        );
        // The phase is nearly flat here (≈ −π): the slope as d∠/d ln ω
        // within 0.05 rad (under 0.3° across the ±10 % slope tests).
        assert!(
            ((p.phase_slope - slope_truth) * wc).abs() < 0.05,
            "ωc {wc}: slope {} vs {slope_truth}",
            p.phase_slope
        );
    }
}

/// The same for the sine test run on the reference: `P` and `dP/dω` of the
/// unstable joint from `T`, `T'`, and scaling the plant's gain by 3 scales
/// the recovered `P` by 3 (the controller and the loop are not the plant).
#[test]
fn a_sine_through_the_controller_measures_the_plant_and_scales_with_it() {
    use fractune_tuning::autotune::{Finished, ThroughLoop};
    let (_, c) = unstable_joint_loop();
    let w = 20.0;
    let mut found = Vec::new();
    for gain in [1.0, 3.0] {
        let plant = Plant::tf(&[gain], &[2.498, 0.5, -51.4], 0.0).expect("joint");
        let mut test = SineTest::new(SineSettings {
            u0: 0.0,
            y0: 0.0,
            amplitude: 0.02,
            omega: w,
            mode: SineMode::Open,
            periods: 20,
            measure_periods: 10,
            envelope: envelope(0.3, 0.3, 60.0),
        })
        .expect("settings");
        let r = run_through(&mut test, &plant, &c, 100_000);
        let Finished::Sine(p) = ThroughLoop::new(&c)
            .plant_side(Finished::Sine(r))
            .expect("plant side")
        else {
            unreachable!()
        };
        let (truth, dtruth) = (plant.response(w), plant.derivative(w));
        assert!(
            rel(p.response(), truth) < 0.02,
            "P {} vs {truth}",
            p.response()
        );
        assert!(rel(p.slope(), dtruth) < 0.1, "P' {} vs {dtruth}", p.slope());
        found.push(p.response());
    }
    assert!(rel(found[1], 3.0 * found[0]) < 0.02, "{found:?}");
}

/// A step test through the controller would identify the closed loop: refused.
#[test]
fn a_step_through_the_controller_is_refused() {
    use fractune_tuning::autotune::{AnyExperiment, Finished, Method, ThroughLoop};
    let (_, c) = unstable_joint_loop();
    let mut req = fractune_tuning_request(Method::Step);
    req.through_controller = true;
    let e = AnyExperiment::start(&req, 0.0, 0.0).expect_err("refused");
    assert!(e.to_string().contains("closed loop, not the plant"), "{e}");
    let step = StepTest::new(StepSettings {
        u0: 0.0,
        y0: 0.0,
        step: 0.1,
        pre_step: 0.1,
        settle_window: 0.1,
        min_duration: 0.1,
        settle_timeout: 10.0,
        envelope: envelope(1.0, 1.0, 20.0),
        return_to_start: false,
    })
    .expect("settings");
    let mut step = step;
    let r = run(
        &mut step,
        &Plant::fopdt(1.0, 0.05, 0.0).expect("lag"),
        0.001,
        100_000,
    );
    let Step::Done(r) = r else { panic!("{r:?}") };
    assert!(ThroughLoop::new(&c).plant_side(Finished::Step(r)).is_err());
}

fn fractune_tuning_request(
    method: fractune_tuning::autotune::Method,
) -> fractune_tuning::autotune::Request {
    fractune_tuning::autotune::Request {
        method,
        wc: 20.0,
        pm: 60.0,
        ts: 0.001,
        amplitude: 0.02,
        hysteresis: 0.0,
        envelope: envelope(0.3, 0.3, 60.0),
        sine_kp: None,
        through_controller: false,
        sine_periods: 20,
        settle_window: 1.0,
        noise_sigma: 0.0,
        output_span: 1000.0,
    }
}
