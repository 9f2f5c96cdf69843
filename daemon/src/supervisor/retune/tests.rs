//! Every transition of the retune, without a daemon: events fed by hand (or
//! an experiment run on the axis's simulated plant), the state, the
//! outcome, the files and the commands the loop would have been sent
//! asserted.

use super::*;
use crate::config::{DEFAULT_CONFIG, load};
use crate::gate::Gate;
use crate::ipc::control::Code;
use fractune_tuning::experiment::{Experiment, Step};
use fractune_tuning::simulate::ZohPlant;
use std::path::Path;

/// A loop's command queue: records what it takes; `full` refuses.
#[derive(Default)]
struct Recorder {
    sent: Vec<Command>,
    full: bool,
}

impl LoopPort for Recorder {
    fn send(&mut self, command: Command) -> Result<(), Command> {
        if self.full {
            return Err(command);
        }
        self.sent.push(command);
        Ok(())
    }
}

impl Recorder {
    fn names(&self) -> Vec<&'static str> {
        self.sent
            .iter()
            .map(|c| match c {
                Command::Experiment { .. } => "experiment",
                Command::Abort => "abort",
                Command::Install { .. } => "install",
                Command::Rollback => "rollback",
                Command::Rearm => "rearm",
            })
            .collect()
    }
}

fn scratch(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("fractune-retune-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// An idle retune of the default config's axis `index` (0 servo, 1 vtol),
/// running its configured controller, with its store under `state`.
fn retune_of(index: usize, state: &Path) -> Retune {
    retune_in(DEFAULT_CONFIG, "sim.toml", index, state)
}

/// An idle retune of axis `index` of the config `text`.
fn retune_in(text: &str, source: &str, index: usize, state: &Path) -> Retune {
    let axis = load(text, source)
        .expect("the config loads")
        .axes
        .remove(index);
    let standing = Standing::Passed {
        basis: "simulated plant".into(),
    };
    let current = super::super::restore::configured(&axis, &standing);
    let store = Store::new(state, &axis.config.name);
    let controllers = Controllers {
        current,
        standing,
        previous: None,
        persisted_id: 0,
        persisted: true,
    };
    Retune::new(axis, store, controllers, Some(1), 10, String::new())
}

/// Settled at rest, running its controller.
fn at_rest() -> OperatingPoint {
    OperatingPoint {
        mean_output: 0.0,
        mean_abs_error: 0.0,
        measurement: 0.0,
        setpoint: 0.0,
        noise_sigma: 0.0,
        settled: true,
        controller_running: true,
        validating: false,
        following: false,
    }
}

/// A gate verdict with its margins.
fn gate(passed: bool) -> Gate {
    Gate {
        passed,
        phase_margin_deg: Some(60.0),
        gain_margin_db: Some(12.0),
        gain_decrease_margin_db: Some(f64::INFINITY),
        stable: Some(passed),
        basis: "simulated plant".into(),
        saturated: None,
        effort: None,
        reasons: if passed {
            vec![]
        } else {
            vec!["phase margin 20° < 45°".into()]
        },
        checks: vec![],
    }
}

/// Stage `id`: the axis's configured controller under a new id.
fn staged(r: &Retune, id: u64, passed: bool) -> Staged {
    let mut applied = r.controllers().current.clone();
    applied.id = id;
    applied.checked_for = None;
    Staged {
        id,
        applied,
        gate: gate(passed),
        identified: None,
    }
}

/// Runs the experiment `command` carries on the axis's simulated plant,
/// from rest, to its end.
fn run_on_plant(r: &Retune, command: Command) -> (u64, Finished) {
    let Command::Experiment { id, mut running } = command else {
        panic!("not an experiment: {command:?}");
    };
    let axis = r.axis();
    let plant = axis.plant.as_ref().expect("a simulated axis has a plant");
    let ts = 1.0 / axis.config.rate_hz;
    let mut zoh = ZohPlant::new(plant, ts).expect("the plant discretises");
    let mut u = running.safe_output();
    for k in 0..2_000_000u64 {
        zoh.step(u);
        match running.step(k as f64 * ts, zoh.output()) {
            Step::Output(next) => u = next,
            Step::Done(finished) => return (id, finished),
            Step::Aborted(a) => panic!("the experiment aborted: {:?}", a.reason),
        }
    }
    panic!("the experiment did not end");
}

/// The whole happy path on the VTOL's simulated plant: a step experiment
/// run for real, designed and gated by the real job, applied, installed,
/// persisted and validated; the loop is sent exactly one experiment and one
/// install, and a restart's store holds the applied id.
#[test]
fn a_retune_goes_from_idle_through_every_state_to_a_validated_controller() {
    let state = scratch("happy");
    let mut r = retune_of(1, &state);
    let mut port = Recorder::default();
    let said = r
        .start(&TuneParams::default(), at_rest(), &mut port)
        .expect("starts");
    assert!(said.starts_with("retune #1 of `vtol` started"), "{said}");
    assert!(matches!(r.state(), State::Running { id: 1, .. }));
    assert_eq!(port.names(), ["experiment"]);
    assert_eq!(r.view().code, RetuneState::Running);
    assert!(r.view().planned_s > 0.0);

    let (id, finished) = run_on_plant(&r, port.sent.remove(0));
    let job = r.on_experiment_done(id, finished).expect("a design job");
    assert!(matches!(r.state(), State::Designing { id: 1, .. }));
    assert_eq!(job.dir, state.join("axes/vtol/stages/1"));
    let result = run_design(job);
    let staged = result.as_ref().expect("designed");
    assert!(staged.gate.passed, "the gate: {:?}", staged.gate.reasons);
    assert_eq!(r.on_design(1, result), Notice::Staged);
    assert!(matches!(r.state(), State::Staged(s) if s.id == 1));
    assert!(state.join("axes/vtol/stages/1/report.json").is_file());
    let view = r.view();
    assert_eq!(
        (view.code, view.stage_id, view.gate_passed),
        (RetuneState::Staged, 1, true)
    );
    assert!(view.margins.0 > 0.0, "{view:?}");
    assert!(r.last_retune_s().expect("timed") >= 0.0);

    let said = r.apply(Some(1), &mut port).expect("applies");
    assert!(said.starts_with("applying #1 (PM "), "{said}");
    assert_eq!(port.names(), ["install"]);
    let Command::Install { active, validation } = &port.sent[0] else {
        unreachable!()
    };
    assert_eq!(active.id, 1);
    assert_eq!(
        validation.expect("a window").ticks,
        (20.0 * 153.846f64).ceil() as u64,
        "apply.validation_s 20 at 153.846 Hz"
    );
    assert_eq!(r.outcome().code, WireOutcome::Applying);
    assert!(matches!(r.state(), State::Installing(_)));

    assert!(r.on_installed(1));
    assert!(matches!(r.state(), State::Validating(w) if w.id == 1));
    let c = r.controllers();
    assert_eq!((c.current.id, c.persisted_id, c.persisted), (1, 1, true));
    assert_eq!(c.previous.as_ref().map(|p| p.0.id), Some(0));
    assert_eq!(
        r.outcome(),
        Outcome {
            code: WireOutcome::Applied,
            id: 1
        }
    );
    let stored = Store::new(&state, "vtol").restore(&|_| Ok(()));
    assert_eq!(
        stored.applied.map(|(a, ())| a.id),
        Some(1),
        "a restart runs #1"
    );

    r.sample(0.5, 0.49, 6.0);
    r.on_validated(1);
    assert!(matches!(r.state(), State::Idle));
    assert_eq!(
        r.outcome(),
        Outcome {
            code: WireOutcome::Validated,
            id: 1
        }
    );
    assert_eq!(
        r.validations(),
        Validations {
            passed: 1,
            rolled_back: 0
        }
    );
    assert_eq!(port.sent.len(), 1, "nothing else was sent");
    let _ = std::fs::remove_dir_all(&state);
}

/// A second tune while one runs, a tune while validating or off the
/// controller, a bad parameter and an unsettled loop are each refused with
/// their own variant and code, and send nothing.
#[test]
fn a_tune_is_refused_without_a_command_while_busy_unsettled_or_out_of_bounds() {
    let state = scratch("busy");
    let mut r = retune_of(0, &state);
    let mut port = Recorder::default();
    let p = TuneParams::default();
    let bad = TuneParams {
        wc_rad_s: Some(1e9),
        ..TuneParams::default()
    };
    let e = r.start(&bad, at_rest(), &mut port).expect_err("wc 1e9");
    assert!(
        matches!(&e, Refusal::BadRequest(RequestError::Crossover { wc, .. }) if *wc == 1e9),
        "{e:?}"
    );
    assert!(
        e.to_string()
            .contains("below half the Nyquist frequency (1570.8 rad/s)"),
        "{e}"
    );
    assert_eq!(e.code(), Code::Invalid);
    // A bad request is reported before "not settled", which waiting never cures.
    let unsettled = OperatingPoint {
        settled: false,
        mean_abs_error: 0.3,
        ..at_rest()
    };
    assert!(matches!(
        r.start(&bad, unsettled, &mut port),
        Err(Refusal::BadRequest { .. })
    ));
    let e = r.start(&p, unsettled, &mut port).expect_err("unsettled");
    assert!(
        matches!(e, Refusal::NotSettled { mean_error, .. } if mean_error == 0.3),
        "{e}"
    );
    assert_eq!(e.code(), Code::NotSettled);
    let off = OperatingPoint {
        controller_running: false,
        ..at_rest()
    };
    assert_eq!(
        r.start(&p, off, &mut port).expect_err("safe"),
        Refusal::NotRunningController {
            axis: "servo".into()
        }
    );
    let validating = OperatingPoint {
        validating: true,
        ..at_rest()
    };
    assert_eq!(
        r.start(&p, validating, &mut port)
            .expect_err("validating")
            .code(),
        Code::Busy
    );
    assert!(port.sent.is_empty());
    assert!(matches!(r.state(), State::Idle));
    let following = OperatingPoint {
        following: true,
        ..at_rest()
    };
    assert_eq!(
        r.start(&p, following, &mut port).expect_err("following"),
        Refusal::Following {
            axis: "servo".into()
        }
    );
    assert!(port.sent.is_empty());

    r.start(&p, at_rest(), &mut port).expect("starts");
    let e = r.start(&p, at_rest(), &mut port).expect_err("in progress");
    assert_eq!(
        e,
        Refusal::InProgress {
            axis: "servo".into(),
            id: 1
        }
    );
    assert_eq!(e.code(), Code::Busy);
    assert_eq!(port.names(), ["experiment"]);
    let _ = std::fs::remove_dir_all(&state);
}

/// A loop that does not take the command leaves the retune idle and the id
/// unused; the last stage id refuses further tunes naming the bound.
#[test]
fn a_command_the_loop_does_not_take_changes_nothing_and_ids_end_at_the_bound() {
    let state = scratch("full");
    let mut r = retune_of(0, &state);
    let mut port = Recorder {
        full: true,
        ..Recorder::default()
    };
    let p = TuneParams::default();
    assert_eq!(
        r.start(&p, at_rest(), &mut port).expect_err("full"),
        Refusal::LoopNotTaking {
            axis: "servo".into()
        }
    );
    assert!(matches!(r.state(), State::Idle));
    port.full = false;
    r.start(&p, at_rest(), &mut port).expect("starts");
    assert!(
        matches!(r.state(), State::Running { id: 1, .. }),
        "id 1 was not used up"
    );

    let mut last = retune_of(0, &state);
    last.next_id = Some(store::MAX_STAGE_ID);
    last.start(&p, at_rest(), &mut port).expect("the last id");
    last.on_experiment_aborted(store::MAX_STAGE_ID, None, false);
    let e = last
        .start(&p, at_rest(), &mut port)
        .expect_err("no id left");
    assert_eq!(
        e,
        Refusal::IdsExhausted {
            axis: "servo".into(),
            max: store::MAX_STAGE_ID
        }
    );
    assert_eq!(e.code(), Code::Failed);
    let _ = std::fs::remove_dir_all(&state);
}

/// Abort asks the loop; the loop's answer fails the retune with the reason
/// on record in `failed.json`; a failed design fails it too, and a new tune
/// starts over from a failure.
#[test]
fn an_aborted_experiment_or_a_failed_design_leaves_the_retune_failed_with_its_reason() {
    let state = scratch("abort");
    let mut r = retune_of(0, &state);
    let mut port = Recorder::default();
    assert_eq!(
        r.abort(&mut port).expect_err("nothing runs"),
        Refusal::NoExperiment {
            axis: "servo".into()
        }
    );
    r.start(&TuneParams::default(), at_rest(), &mut port)
        .expect("starts");
    assert_eq!(r.abort(&mut port).expect("asks"), "aborting retune #1");
    assert_eq!(port.names(), ["experiment", "abort"]);
    assert!(r.experiment_running(), "running until the loop answers");
    r.on_experiment_aborted(1, None, false);
    assert!(
        matches!(r.state(), State::Failed { id: 1, message } if message == "experiment aborted on request")
    );
    let failed = std::fs::read_to_string(state.join("axes/servo/stages/1/failed.json"))
        .expect("failed.json");
    assert!(failed.contains("experiment aborted on request"), "{failed}");
    assert_eq!(r.view().code, RetuneState::Failed);
    assert!(r.report().expect("a report").ends_with("stages/1"));
    assert!(matches!(
        r.apply(None, &mut port),
        Err(Refusal::NothingStaged {
            why: NotStaged::Failed(1),
            ..
        })
    ));

    r.start(&TuneParams::default(), at_rest(), &mut port)
        .expect("starts over");
    let Some(Command::Experiment { id: 2, running }) = port.sent.pop() else {
        panic!("experiment #2")
    };
    let (id, finished) = run_on_plant(&r, Command::Experiment { id: 2, running });
    assert!(
        r.on_experiment_done(7, finished.clone()).is_none(),
        "not the one running"
    );
    assert!(r.on_experiment_done(id, finished).is_some());
    assert_eq!(
        r.on_design(2, Err(DesignError::Gate("no crossover".into()))),
        Notice::Failed
    );
    assert!(
        matches!(r.state(), State::Failed { id: 2, message } if message == "the gate's checks: no crossover")
    );
    assert_eq!(
        r.message(),
        "retune #2 failed: the gate's checks: no crossover"
    );
    let _ = std::fs::remove_dir_all(&state);
}

/// `apply` is refused with nothing staged (saying what runs instead), for
/// another stage id, and for a design the gate refused (then the outcome is
/// `refused` and the stage stays); none of them sends anything.
#[test]
fn apply_is_refused_unless_the_stage_asked_for_is_staged_and_passed() {
    let state = scratch("apply");
    let mut r = retune_of(0, &state);
    let mut port = Recorder::default();
    let e = r.apply(None, &mut port).expect_err("nothing");
    assert_eq!(
        e,
        Refusal::NothingStaged {
            axis: "servo".into(),
            why: NotStaged::Nothing
        }
    );
    assert_eq!(e.code(), Code::NothingStaged);
    assert_eq!(e.to_string(), "nothing is staged on `servo`");
    r.start(&TuneParams::default(), at_rest(), &mut port)
        .expect("starts");
    let e = r.apply(None, &mut port).expect_err("running");
    assert!(
        e.to_string()
            .contains("retune #1 is still running its experiment"),
        "{e}"
    );
    port.sent.clear();

    let refused = staged(&r, 1, false);
    r.state = State::Designing {
        id: 1,
        started: Instant::now(),
    };
    assert!(matches!(
        r.apply(None, &mut port),
        Err(Refusal::NothingStaged {
            why: NotStaged::Designing(1),
            ..
        })
    ));
    r.on_design(1, Ok(refused));
    assert_eq!(
        r.apply(Some(3), &mut port).expect_err("another id"),
        Refusal::WrongStage {
            axis: "servo".into(),
            want: 3,
            staged: 1
        }
    );
    let e = r.apply(Some(1), &mut port).expect_err("the gate");
    assert_eq!(e.code(), Code::Refused);
    assert_eq!(
        e.to_string(),
        "#1 refused by the gate: phase margin 20° < 45°"
    );
    assert_eq!(
        r.outcome(),
        Outcome {
            code: WireOutcome::Refused,
            id: 1
        }
    );
    assert!(matches!(r.state(), State::Staged(s) if s.id == 1));
    assert!(r.message().starts_with("#1 refused by the gate"));
    assert!(port.sent.is_empty());
    let _ = std::fs::remove_dir_all(&state);
}

/// A fault while an apply installs cancels it and keeps the stage (apply
/// again works); a fault while validating ends the window; the loop handing
/// an install back restores the stage with the outcome `refused`.
#[test]
fn a_fault_or_a_refused_install_puts_the_stage_back_and_a_fault_ends_the_window() {
    let state = scratch("fault");
    let mut r = retune_of(0, &state);
    let mut port = Recorder::default();
    r.state = State::Staged(Box::new(staged(&r, 4, true)));
    r.apply(None, &mut port).expect("applies");
    assert_eq!(
        r.apply(None, &mut port).expect_err("twice"),
        Refusal::ApplyInProgress
    );
    assert_eq!(
        r.rollback(&mut port).expect_err("none yet"),
        Refusal::NoPrevious {
            axis: "servo".into()
        }
    );
    r.on_fault("the drive reports a fault".into());
    assert!(matches!(r.state(), State::Staged(s) if s.id == 4));
    assert_eq!(
        r.last_event(),
        "safe state: the drive reports a fault; the apply of #4 was cancelled"
    );
    assert!(!r.on_installed(4), "no apply in progress");

    r.apply(Some(4), &mut port).expect("again");
    let Some(command) = port.sent.pop() else {
        panic!("install")
    };
    assert_eq!(
        r.on_refused("the axis is in its safe state", &command),
        Some(Notice::Failed)
    );
    assert!(matches!(r.state(), State::Staged(s) if s.id == 4));
    assert_eq!(
        r.outcome(),
        Outcome {
            code: WireOutcome::Refused,
            id: 4
        }
    );

    r.apply(Some(4), &mut port).expect("a third time");
    assert!(r.on_installed(4));
    assert!(matches!(r.state(), State::Validating(_)));
    assert_eq!(
        r.rollback(&mut port).expect("a target"),
        "rolling back to #0"
    );
    r.on_fault("no fresh feedback".into());
    assert!(
        matches!(r.state(), State::Idle),
        "the window ends in the safe state"
    );
    assert_eq!(r.view().code, RetuneState::Idle);
    let _ = std::fs::remove_dir_all(&state);
}

/// The validation window rolling back puts the previous controller back,
/// persisted, counts the rollback, and names the figure; a rollback that
/// cannot be persisted says so and what a restart runs.
#[test]
fn a_validation_rollback_restores_the_previous_controller_and_says_what_a_restart_runs() {
    let state = scratch("rollback");
    let mut r = retune_of(0, &state);
    let mut port = Recorder::default();
    r.state = State::Staged(Box::new(staged(&r, 2, true)));
    r.apply(None, &mut port).expect("applies");
    assert!(r.on_installed(2));
    assert!(r.on_rolled_back(
        2,
        0,
        RollbackReason::Error {
            error: 0.75,
            limit: 0.5
        }
    ));
    assert!(matches!(r.state(), State::Idle));
    assert_eq!(
        r.outcome(),
        Outcome {
            code: WireOutcome::ValidationRollback,
            id: 2
        }
    );
    assert_eq!(
        r.validations(),
        Validations {
            passed: 0,
            rolled_back: 1
        }
    );
    let c = r.controllers();
    assert_eq!((c.current.id, c.persisted_id, c.persisted), (0, 0, true));
    assert!(c.previous.is_none());
    assert_eq!(
        r.last_event(),
        "validation-rollback (error 0.7500 beyond apply.max_error 0.5): #2 → #0"
    );
    assert!(
        !r.on_rolled_back(2, 0, RollbackReason::Requested),
        "no target left"
    );

    // A state dir that cannot be written: applied but not persisted.
    let blocked = scratch("blocked");
    std::fs::write(&blocked, b"a file where the state dir should be").expect("write");
    let mut r = retune_of(0, &blocked);
    r.state = State::Staged(Box::new(staged(&r, 3, true)));
    r.apply(None, &mut port).expect("applies");
    assert!(r.on_installed(3));
    assert_eq!(
        r.outcome(),
        Outcome {
            code: WireOutcome::NotPersisted,
            id: 3
        }
    );
    assert!(!r.controllers().persisted);
    assert!(
        r.last_event().contains("a restart would run #0"),
        "{}",
        r.last_event()
    );
    assert!(r.on_rolled_back(3, 0, RollbackReason::Requested));
    assert!(r.controllers().persisted, "#0 is what a restart runs");
    assert_eq!(r.controllers().current.id, 0);
    let _ = std::fs::remove_file(&blocked);
    let _ = std::fs::remove_dir_all(&state);
}

/// An idle retune of `configs/arm.toml`'s joint `index`.
fn arm_retune_of(index: usize, state: &Path) -> Retune {
    retune_in(
        include_str!("../../../../configs/arm.toml"),
        "arm.toml",
        index,
        state,
    )
}

/// Through the controller on the arm's joint 1, unstable open loop: the
/// sine moves the running controller's reference about the setpoint (the
/// experiment's `u0` is the setpoint, not a torque), the loop the test runs
/// in is the joint's model under that controller, the job recovers the
/// joint from the closed loop, checks the design on the joint linearised at
/// the pose it started from, names that pose, and the gate passes it; a
/// step test is refused before anything runs.
#[test]
fn a_retune_through_the_controller_of_an_unstable_joint_stages_a_design_checked_at_its_pose() {
    let state = scratch("through");
    let mut r = arm_retune_of(0, &state);
    let beta = 1.25;
    let at = OperatingPoint {
        mean_output: 17.13,
        measurement: beta,
        setpoint: r.axis().config.setpoint,
        ..at_rest()
    };
    let mut port = Recorder::default();
    let step = TuneParams {
        method: Some(fractune_tuning::autotune::Method::Step),
        ..TuneParams::default()
    };
    let e = r
        .start(&step, at, &mut port)
        .expect_err("a step through the controller");
    assert!(
        matches!(
            e,
            Refusal::BadRequest(RequestError::StepThroughController { .. })
        ),
        "{e}"
    );
    assert!(port.sent.is_empty());
    // Joint 2 as it stands: at its setpoint under its configured controller.
    let other_state = scratch("through-joint2");
    let other = arm_retune_of(1, &other_state);
    let partner = ArmPartner {
        axis: other.name().to_string(),
        angle: other.axis().config.setpoint,
        controller: other.controllers().current.controller.clone(),
    };
    r.start_beside(&TuneParams::default(), at, Some(partner.clone()), &mut port)
        .expect("starts");
    let Command::Experiment { id, mut running } = port.sent.remove(0) else {
        panic!("not an experiment")
    };
    let setpoint = r.axis().config.setpoint;
    assert_eq!(running.safe_output(), setpoint, "the reference's rest");
    // The loop: the joint's model (at the setpoint, in deviations from it)
    // under the running controller.
    let (c, _) = coefficients_of(&r.controllers().current, r.axis()).expect("coefficients");
    let plant = r.axis().plant.clone().expect("the joint's model");
    let ts = c.ts();
    let mut zoh = ZohPlant::new(&plant, ts).expect("zoh");
    let mut st = c.zero_state();
    let finished = (0..200_000u64)
        .find_map(|k| {
            let y = setpoint + zoh.output();
            match running.step(k as f64 * ts, y) {
                Step::Output(reference) => {
                    zoh.step(c.process(&mut st, reference - y));
                    None
                }
                Step::Done(f) => Some(f),
                Step::Aborted(a) => panic!("aborted: {:?}", a.reason),
            }
        })
        .expect("the sine ends");
    let job = r.on_experiment_done(id, finished).expect("a design job");
    assert!(job.through.is_some());
    assert_eq!(
        job.plant_source,
        "joint 1 of arm `arm` linearised at its pose when the experiment started (β1 = 1.2500 rad)"
    );
    let want = crate::config::joint_model(
        &fractune_drivers::sim::arm::ArmParameters::default(),
        0,
        beta,
    )
    .expect("model");
    assert_eq!(job.plant.as_ref(), Some(&want));
    let coupled = job.coupled.clone().expect("the coupled arm at the pose");
    assert_eq!(coupled.pose, [beta, partner.angle]);
    let staged = run_design(job).expect("designed");
    assert!(staged.gate.passed, "{:?}", staged.gate.reasons);
    // Also checked on the coupled arm at the pose, named, and passed.
    let pose = format!("at its pose (β1 = 1.2500, β2 = {:.4} rad)", partner.angle);
    let check = staged
        .gate
        .checks
        .iter()
        .find(|c| c.name.starts_with("stability of arm `arm`"))
        .expect("the coupled check");
    assert!(check.passed && check.name.contains(&pose), "{check:?}");
    // With joint 2 under a controller of the wrong sign (a stiffness of
    // −10⁴ N·m/rad, far beyond gravity's), the same design is refused on
    // the coupled arm, naming the pose.
    let weak = CoupledAt {
        partner: ArmPartner {
            controller: fractune_tuning::Controller::Pid {
                kp: -1e4,
                ki: 0.0,
                kd: 0.0,
                tf: 0.0,
            },
            ..partner
        },
        ..coupled
    };
    let mut gate = staged.gate.clone();
    weak.check(&staged.applied.controller, &mut gate);
    assert!(!gate.passed);
    let why = gate.reasons.last().expect("a reason");
    assert!(
        why.contains(&pose.replace("at its pose ", "linearised at its pose "))
            && why.contains("root(s) in the right half-plane"),
        "{why}"
    );
    let _ = std::fs::remove_dir_all(&other_state);
    assert!(
        staged.gate.basis.contains("β1 = 1.2500 rad"),
        "{}",
        staged.gate.basis
    );
    // The measured point is the joint's own response (the model at the
    // setpoint drove the loop; 5 mrad from the checked pose changes it by
    // well under 1 %).
    let report: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(state.join("axes/joint1/stages/1/report.json")).expect("report"),
    )
    .expect("json");
    let p = &report["experiment"]["estimates"]["plant_response"];
    let got = num_complex::Complex64::new(p[0].as_f64().expect("re"), p[1].as_f64().expect("im"));
    use fractune_tuning::FrequencyResponse;
    let truth = plant.response(20.0);
    assert!(
        (got - truth).norm() < 0.01 * truth.norm(),
        "{got} vs {truth}"
    );
}

/// A relay through the arm's lightly damped FOPID loop (|T| peaks ≈ 3.7)
/// locks onto the loop's resonance whatever its delay: the search says so
/// and ends within seconds, not after the envelope's minute.
#[test]
fn a_relay_through_a_resonant_loop_ends_early_naming_the_resonance() {
    let state = scratch("relay-resonant");
    let mut r = arm_retune_of(0, &state);
    let beta = r.axis().config.setpoint;
    let at = OperatingPoint {
        mean_output: 17.13,
        measurement: beta,
        setpoint: beta,
        ..at_rest()
    };
    let mut port = Recorder::default();
    let relay = TuneParams {
        method: Some(fractune_tuning::autotune::Method::Relay),
        ..TuneParams::default()
    };
    r.start(&relay, at, &mut port).expect("starts");
    let Command::Experiment { mut running, .. } = port.sent.remove(0) else {
        panic!("not an experiment")
    };
    let (c, _) = coefficients_of(&r.controllers().current, r.axis()).expect("coefficients");
    let plant = r.axis().plant.clone().expect("the joint's model");
    let ts = c.ts();
    let mut zoh = ZohPlant::new(&plant, ts).expect("zoh");
    let mut st = c.zero_state();
    let limit = r.axis().config.safety.max_duration_s.expect("an envelope");
    let abort = (0..((limit / ts) as u64 + 10))
        .find_map(|k| {
            let y = beta + zoh.output();
            match running.step(k as f64 * ts, y) {
                Step::Output(reference) => {
                    zoh.step(c.process(&mut st, reference - y));
                    None
                }
                Step::Done(_) => panic!("a relay through this loop cannot reach 20 rad/s"),
                Step::Aborted(a) => Some((a, k as f64 * ts)),
            }
        })
        .expect("it ends");
    let (a, at_s) = abort;
    assert!(at_s < 10.0, "ended only after {at_s} s of {limit}");
    let why = format!("{:?}", a.reason);
    assert!(
        why.contains("locks the relay onto its resonance") && why.contains("use the sine test"),
        "{why}"
    );
    let _ = std::fs::remove_dir_all(&state);
}
