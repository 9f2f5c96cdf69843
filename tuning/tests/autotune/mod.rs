//! The autotune pipeline as pure code (`fractune_tuning::autotune`): an
//! experiment fed by an exactly sampled plant, then `design` and
//! `verify_design` — what the daemon's loop and worker thread do, with no
//! daemon, on the papers' plants and on one nobody wrote a paper about.

use fractune_tuning::Plant;
use fractune_tuning::TuningError;
use fractune_tuning::autotune::{
    AnyExperiment, Estimates, Finished, Method, Outcome, PLAN_MARGIN, Request, design,
    verify_design,
};
use fractune_tuning::experiment::{Envelope, Experiment, Step};
use fractune_tuning::simulate::ZohPlant;

fn request(method: Method, wc: f64, pm: f64, amplitude: f64, u_limit: f64) -> Request {
    let mut req = Request {
        method,
        wc,
        pm,
        ts: 0.001,
        amplitude,
        hysteresis: 0.0,
        envelope: Envelope {
            u_min: -u_limit,
            u_max: u_limit,
            max_deviation: 100.0,
            max_duration: f64::INFINITY,
        },
        sine_kp: None,
        through_controller: false,
        sine_periods: 20,
        settle_window: 1.0,
        noise_sigma: 0.0,
        output_span: 2.0 * u_limit,
    };
    req.envelope.max_duration = PLAN_MARGIN * req.plan().duration_s;
    req
}

/// Runs the experiment of `req` on `plant` from rest, then designs and
/// checks the design on the same plant.
fn autotune(req: &Request, plant: &Plant) -> Outcome {
    let mut exp = AnyExperiment::start(req, 0.0, 0.0).expect("start");
    let mut p = ZohPlant::new(plant, req.ts).expect("zoh");
    let limit = (req.envelope.max_duration / req.ts).ceil() as usize + 10;
    let finished: Finished = (0..limit)
        .find_map(|k| match exp.step(k as f64 * req.ts, p.output()) {
            Step::Output(u) => {
                p.step(u);
                None
            }
            Step::Done(r) => Some(r),
            Step::Aborted(a) => panic!("aborted: {:?} at {}", a.reason, a.at),
        })
        .expect("finished within the envelope");
    verify_design(req, design(req, finished).expect("design"), plant).expect("verify")
}

fn pm_of(o: &Outcome) -> f64 {
    o.verified.margins.phase_margin_deg.expect("a crossover")
}

/// The relay paper's servo: the relay search finds the point at ωc and the
/// PI^λD^μ meets the PM on the true plant.
#[test]
fn relay_on_the_servo_meets_its_phase_margin() {
    let servo = Plant::tf(&[0.55], &[0.6, 1.0, 0.0], 0.05).expect("servo");
    let req = request(Method::Relay, 2.3, 60.0, 1.0, 2.0);
    let o = autotune(&req, &servo);
    let Estimates::Relay(e) = &o.experiment.estimates else {
        panic!("relay estimates: {:?}", o.experiment.estimates)
    };
    assert!((e.omega - 2.3).abs() < 0.05, "ω at the target {}", e.omega);
    assert!((pm_of(&o) - 60.0).abs() < 5.0, "PM {}", pm_of(&o));
    assert_eq!(o.verified.margins.stable, Some(true));
    assert_eq!(o.baseline.as_ref().map(|b| b.rule), Some("ziegler-nichols"));
}

/// A step test on the AFOPI paper's VTOL identifies its SOPDT (K 4.27,
/// 0.8 s dead time) and the AFOPI FO-PI keeps its PM and a positive GM.
#[test]
fn step_on_the_vtol_identifies_its_sopdt_and_designs_afopi() {
    let vtol = Plant::tf(&[4.27], &[0.1817, 0.1449, 1.0], 0.8).expect("vtol");
    let mut req = request(Method::Step, 0.4, 75.0, 1.0, 12.0);
    req.ts = 0.01;
    req.settle_window = 3.0;
    req.envelope.max_duration = PLAN_MARGIN * req.plan().duration_s;
    let o = autotune(&req, &vtol);
    let Estimates::Step(e) = &o.experiment.estimates else {
        panic!("step estimates: {:?}", o.experiment.estimates)
    };
    let model = serde_json::to_value(&e.model).expect("json");
    assert!(
        (model["k"].as_f64().expect("k") - 4.27).abs() < 0.05,
        "{model}"
    );
    assert!(
        (model["delay"].as_f64().expect("delay") - 0.8).abs() < 0.05,
        "{model}"
    );
    assert!((o.predicted.phase_margin_deg.expect("pm") - 75.0).abs() < 1.0);
    assert!(
        (pm_of(&o) - 75.0).abs() < 3.0,
        "PM on the plant {}",
        pm_of(&o)
    );
    assert!(o.verified.margins.gain_margin_db.expect("gm") > 3.0);
}

/// A plant from no paper — a lag with a zero and dead time, 2/((s+1)(0.2s+1))
/// (0.5 s + 1) e^{-0.1 s} — through the sine test at 3 rad/s.
#[test]
fn a_sine_test_on_an_unpublished_plant_meets_its_phase_margin() {
    let plant = Plant::tf(&[1.0, 2.0], &[0.2, 1.2, 1.0], 0.1).expect("plant");
    let req = request(Method::Sine, 3.0, 55.0, 0.5, 2.0);
    let o = autotune(&req, &plant);
    assert!(matches!(o.experiment.estimates, Estimates::Sine(_)));
    assert!((pm_of(&o) - 55.0).abs() < 5.0, "PM {}", pm_of(&o));
    assert_eq!(o.verified.margins.stable, Some(true));
    assert!(
        o.verified.step.overshoot_pct < 40.0,
        "{:?}",
        o.verified.step
    );
}

/// An envelope that cannot hold the plan is refused before anything runs,
/// naming the limit as the caller spells it.
#[test]
fn an_envelope_shorter_than_the_plan_is_refused_with_the_figures() {
    let mut req = request(Method::Relay, 2.3, 60.0, 1.0, 2.0);
    req.envelope.max_duration = 10.0;
    match req.check_plan("--max-duration") {
        Err(e @ TuningError::PlanTooLong { needed_s, .. }) => {
            assert!((needed_s - 20.0 * std::f64::consts::TAU / 2.3).abs() < 1e-9);
            let text = e.to_string();
            assert!(
                text.contains("relay experiment needs ≈ 55 s")
                    && text.contains("--max-duration is 10"),
                "{text}"
            );
        }
        other => panic!("{other:?}"),
    }
}
