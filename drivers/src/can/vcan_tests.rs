//! Tests on a real CAN interface: the CiA 402 master against the simulated
//! node, the raw-frame drive against the raw peer, malformed frames. They
//! run where `FRACTUNE_CAN_IFACE` names a vcan interface (`tests/vcan/run`
//! sets it, in the qemu guest when the host has no CAN); there a missing
//! interface fails them. Without it they say they skipped.

use super::cia402::{Mode, PowerState};
use super::master::{Cia402Settings, start};
use super::raw_drive::{self, RawSettings};
use crate::cpu_time::cpu_over;
use crate::drive::{Drive, LinkError};
use crate::sim::SimOptions;
use crate::sim::can_peer::{self, FAULT_EMCY, RAW_COMMAND, RAW_FEEDBACK, TORQUE_SCALE};
use crate::sim::peer::{Faults, PeerState, PlantThread};
use fractune_tuning::Plant;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The interface to test on, or `None` (skipped, with a note for
/// `tests/summary` in `{target}/test-skips/`) outside the harness.
fn iface() -> Option<String> {
    let name = std::thread::current()
        .name()
        .unwrap_or("unnamed-test")
        .replace("::", ".");
    let note = std::env::var_os("CARGO_TARGET_DIR")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../target"))
        .join("test-skips")
        .join(format!("fractune_drivers.{name}"));
    match std::env::var("FRACTUNE_CAN_IFACE") {
        Ok(i) => {
            let _ = std::fs::remove_file(&note);
            Some(i)
        }
        Err(_) => {
            let line = format!(
                "skipped: fractune_drivers.{name}: no vcan interface (FRACTUNE_CAN_IFACE is not set) — run tests/vcan/run"
            );
            eprintln!("{line}");
            if let Some(dir) = note.parent() {
                let _ = std::fs::create_dir_all(dir);
            }
            let _ = std::fs::write(&note, format!("{line}\n"));
            None
        }
    }
}

fn wait(secs: f64, mut cond: impl FnMut() -> bool) -> bool {
    let start = Instant::now();
    while start.elapsed().as_secs_f64() < secs {
        if cond() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    false
}

/// Runs `serve` on its own runtime thread.
fn on_thread<F>(serve: impl FnOnce() -> F + Send + 'static)
where
    F: Future<Output = crate::Result<()>>,
{
    crate::runtime::spawn_on_own_thread("vcan-peer", serve).expect("thread");
}

/// Steps `plant` into `state` every millisecond (until dropped).
fn plant_thread(plant: &Plant, state: &Arc<PeerState>) -> PlantThread {
    PlantThread::spawn(
        plant,
        Duration::from_millis(1),
        SimOptions::default(),
        Arc::clone(state),
    )
    .expect("plant")
}

fn node(iface: &str, state: &Arc<PeerState>, id: u8) {
    let (iface, state) = (iface.to_string(), Arc::clone(state));
    on_thread(move || async move {
        let sock = super::open(&iface).expect("the vcan interface opens");
        can_peer::serve_cia402(sock, state, id).await
    });
}

fn settings(iface: &str, node: u8) -> Cia402Settings {
    Cia402Settings {
        interface: iface.into(),
        node,
        mode: Mode::Torque,
        feedback: Mode::Torque.own_feedback(),
        sync: true,
        period: Duration::from_millis(5),
        heartbeat_ms: 50,
        master_heartbeat_ms: 50,
        master_node: 127,
        sdo_timeout: Duration::from_millis(500),
        command_scale: TORQUE_SCALE,
        feedback_scale: TORQUE_SCALE,
    }
}

#[test]
fn vcan_cia402_master_drives_the_simulated_node_through_its_states_and_faults() {
    let Some(iface) = iface() else { return };
    let plant = Plant::fopdt(2.0, 0.05, 0.0).expect("plant");
    let state = PeerState::new(Faults {
        fault: Some(crate::sim::Window {
            start_s: 2.0,
            duration_s: 0.3,
        }),
        ..Faults::default()
    });
    let _plant = plant_thread(&plant, &state);
    node(&iface, &state, 5);
    let mut drive = start(settings(&iface, 5)).expect("master starts");
    // Configured, started, walked to operation enabled by the controlword.
    let pump = |drive: &mut dyn Drive, u: f64| {
        drive.write(u);
        std::thread::sleep(Duration::from_millis(5));
    };
    assert!(
        wait(5.0, || {
            pump(&mut drive, 0.5);
            PowerState::of(drive.health().status as u16) == PowerState::OperationEnabled
        }),
        "operation enabled: {:?}",
        drive.health()
    );
    assert!(state.enabled(), "the node's power stage is on");
    assert!(wait(2.0, || {
        pump(&mut drive, 0.5);
        (state.command() - 0.5).abs() < 1e-9
    }));
    // The plant follows (gain 2): feedback through TPDO1.
    assert!(
        wait(3.0, || {
            pump(&mut drive, 0.5);
            let r = drive.read();
            (r.value - 1.0).abs() < 0.01 && !r.fault
        }),
        "feedback {:?}",
        drive.read()
    );
    assert!(drive.health().connected);
    // The injected fault at t = 2 s: the statusword's fault, EMCY 0x2310.
    assert!(
        wait(5.0, || {
            pump(&mut drive, 0.5);
            drive.read().fault
        }),
        "fault seen"
    );
    assert_eq!(drive.health().emcy, FAULT_EMCY);
    assert!(!state.enabled(), "the node switched its power stage off");
    // It clears at 2.3 s, but the node stays in Fault: only an operator's
    // reset (a re-arm) clears it, and the EMCY code stays meanwhile.
    let held = Instant::now();
    while held.elapsed() < Duration::from_millis(1500) {
        pump(&mut drive, 0.5);
    }
    assert!(drive.read().fault, "still faulted: {:?}", drive.health());
    assert_eq!(
        PowerState::of(drive.health().status as u16),
        PowerState::Fault,
        "no automatic fault reset"
    );
    assert_eq!(drive.health().emcy, FAULT_EMCY, "the EMCY code is kept");
    drive.reset_fault();
    // One rising edge of bit 7 brings the node back and the controlword
    // walks it to operation enabled again.
    assert!(
        wait(5.0, || {
            pump(&mut drive, 0.5);
            let r = drive.read();
            !r.fault && state.enabled()
        }),
        "recovered: {:?}",
        drive.health()
    );
    assert_eq!(
        drive.health().emcy,
        0,
        "cleared once the drive left its fault"
    );
    // A torque target beyond INTEGER16 (40 / 10⁻³ = 40 000 counts) is an
    // error and the last target stays: never a wrap.
    let before = state.command();
    assert!(wait(2.0, || {
        pump(&mut drive, 40.0);
        drive.health().last_error == LinkError::Unencodable
    }));
    assert!(
        (state.command() - before).abs() < 1e-9,
        "{}",
        state.command()
    );
    // Disable: the node leaves operation enabled.
    drive.disable();
    assert!(wait(2.0, || {
        pump(&mut drive, 0.0);
        !state.enabled()
    }));
    drive.enable();
    assert!(wait(2.0, || {
        pump(&mut drive, 0.0);
        state.enabled()
    }));
}

#[test]
fn vcan_a_lost_heartbeat_is_a_fault_and_the_link_goes_down() {
    let Some(iface) = iface() else { return };
    let plant = Plant::fopdt(1.0, 0.05, 0.0).expect("plant");
    let state = PeerState::new(Faults {
        heartbeat_stop: Some(3.0),
        ..Faults::default()
    });
    let _plant = plant_thread(&plant, &state);
    node(&iface, &state, 6);
    let started = Instant::now();
    let mut drive = start(settings(&iface, 6)).expect("master starts");
    assert!(wait(5.0, || {
        drive.write(0.1);
        std::thread::sleep(Duration::from_millis(5));
        drive.health().connected && drive.read().fresh
    }));
    let baseline = cpu_over(1.0, || drive.write(0.1));
    assert!(
        started.elapsed() < Duration::from_secs(3),
        "the healthy baseline ran past the heartbeat's stop"
    );
    // From 3 s on no heartbeat: within 3 × 50 ms (plus scheduling) the
    // master flags a fault, though PDOs still flow.
    assert!(
        wait(5.0, || {
            drive.write(0.1);
            std::thread::sleep(Duration::from_millis(5));
            !drive.health().connected && drive.read().fault
        }),
        "{:?}",
        drive.health()
    );
    assert_eq!(drive.health().last_error, LinkError::Timeout);
    // While the heartbeat stays lost the master sleeps between cycles: the
    // process uses no more CPU than while the node was healthy (no busy
    // loop on a deadline in the past).
    let lost = cpu_over(1.0, || drive.write(0.1));
    assert!(
        lost <= 2.0 * baseline + 0.1,
        "CPU over 1 s: {lost:.2} s with the heartbeat lost, {baseline:.2} s healthy"
    );
}

#[test]
fn vcan_the_master_heartbeat_keeps_its_period() {
    let Some(iface) = iface() else { return };
    let plant = Plant::fopdt(1.0, 0.05, 0.0).expect("plant");
    let state = PeerState::new(Faults::default());
    let _plant = plant_thread(&plant, &state);
    node(&iface, &state, 10);
    let mut drive = start(Cia402Settings {
        master_node: 126,
        ..settings(&iface, 10)
    })
    .expect("master starts");
    // Listen as the node does, and time every master heartbeat (0x77E).
    let (tx, rx) = std::sync::mpsc::channel();
    {
        let iface = iface.clone();
        std::thread::spawn(move || {
            use socketcan::{EmbeddedFrame as _, Socket as _};
            let sock = socketcan::CanSocket::open(&iface).expect("opens");
            let t0 = Instant::now();
            while t0.elapsed() < Duration::from_secs(4) {
                if let Ok(f) = sock.read_frame()
                    && super::id_of(&f) == (0x77E, false)
                    && f.data() == [0x05]
                {
                    let _ = tx.send(Instant::now());
                }
            }
        });
    }
    // The loop writes at an uneven pace meanwhile.
    let t0 = Instant::now();
    let mut k = 0u64;
    while t0.elapsed() < Duration::from_secs(4) {
        drive.write(0.1);
        k += 1;
        std::thread::sleep(Duration::from_millis(if k.is_multiple_of(7) {
            40
        } else {
            3
        }));
    }
    let times: Vec<Instant> = rx.try_iter().collect();
    let mut gaps: Vec<f64> = times
        .windows(2)
        .map(|w| (w[1] - w[0]).as_secs_f64() * 1e3)
        .collect();
    assert!(gaps.len() >= 50, "{} heartbeats in 4 s", times.len());
    gaps.sort_by(f64::total_cmp);
    let p99 = gaps[(gaps.len() - 1) * 99 / 100];
    let mean = gaps.iter().sum::<f64>() / gaps.len() as f64;
    assert!(p99 <= 75.0, "p99 gap {p99:.1} ms for a 50 ms heartbeat");
    assert!((mean - 50.0).abs() < 5.0, "mean gap {mean:.1} ms");
}

#[test]
fn vcan_raw_frames_carry_command_and_feedback_and_malformed_ones_are_counted() {
    let Some(iface) = iface() else { return };
    let plant = Plant::fopdt(2.0, 0.05, 0.0).expect("plant");
    let state = PeerState::new(Faults::default());
    let _plant = plant_thread(&plant, &state);
    {
        let (iface, state) = (iface.clone(), Arc::clone(&state));
        on_thread(move || async move {
            let sock = super::open(&iface).expect("the vcan interface opens");
            can_peer::serve_raw(sock, state).await
        });
    }
    let mut drive = raw_drive::start(RawSettings {
        interface: iface.clone(),
        command: RAW_COMMAND,
        feedback: RAW_FEEDBACK,
        disabled_command: 0.0,
        period: Duration::from_millis(5),
    })
    .expect("starts");
    assert!(
        wait(5.0, || {
            drive.write(0.25);
            std::thread::sleep(Duration::from_millis(5));
            (drive.read().value - 0.5).abs() < 0.01
        }),
        "feedback {:?}",
        drive.read()
    );
    assert!((state.command() - 0.25).abs() < 1e-9);
    // A short frame with the feedback id from a third party: counted, no panic.
    let rt = crate::runtime::current_thread().expect("runtime");
    rt.block_on(async {
        let sock = super::open(&iface).expect("opens");
        let f = super::frame(RAW_FEEDBACK.id as u16, &[1, 2]).expect("frame");
        sock.write_frame(f).await.expect("sent");
    });
    assert!(
        wait(2.0, || drive.health().exceptions >= 1),
        "{:?}",
        drive.health()
    );
    assert_eq!(drive.health().last_error, LinkError::Malformed);
    // Disabled: the safe command goes out instead.
    drive.disable();
    assert!(wait(2.0, || {
        drive.write(0.25);
        std::thread::sleep(Duration::from_millis(5));
        state.command() == 0.0
    }));
}

#[test]
fn vcan_the_master_survives_its_interface_going_down_and_up() {
    let Some(iface) = iface() else { return };
    // A second interface of the harness, so the others' tests keep theirs.
    let iface = if iface == "vcan0" {
        "vcan1".to_string()
    } else {
        iface
    };
    let ip = |args: &[&str]| {
        std::process::Command::new("ip")
            .args(args)
            .status()
            .is_ok_and(|s| s.success())
    };
    let plant = Plant::fopdt(1.0, 0.05, 0.0).expect("plant");
    let state = PeerState::new(Faults::default());
    let _plant = plant_thread(&plant, &state);
    // The node reopens its socket when the interface comes back.
    {
        let (iface, state) = (iface.clone(), Arc::clone(&state));
        crate::runtime::spawn_on_own_thread("vcan-node", move || async move {
            {
                loop {
                    if let Ok(sock) = super::open(&iface) {
                        let _ = can_peer::serve_cia402(sock, Arc::clone(&state), 8).await;
                    }
                    tokio::time::sleep(Duration::from_millis(20)).await;
                }
            }
        })
        .expect("thread");
    }
    let mut drive = start(settings(&iface, 8)).expect("master starts");
    let mut pump_until = |secs: f64, cond: &dyn Fn(&dyn Drive) -> bool| {
        wait(secs, || {
            drive.write(0.1);
            std::thread::sleep(Duration::from_millis(5));
            cond(&drive)
        })
    };
    assert!(pump_until(5.0, &|d| d.health().connected));
    assert!(
        ip(&["link", "set", "dev", &iface, "down"]),
        "ip link set down (root in the guest)"
    );
    assert!(
        pump_until(5.0, &|d| !d.health().connected),
        "the link is reported down"
    );
    assert!(ip(&["link", "set", "dev", &iface, "up"]));
    assert!(
        pump_until(10.0, &|d| d.health().connected && d.health().connects >= 2),
        "reconnected: {:?}",
        drive.health()
    );
    // The node saw its master fall silent while the interface was down (a
    // heartbeat consumer fault, latched): the operator's re-arm resets it.
    drive.reset_fault();
    let mut pump_until = |secs: f64, cond: &dyn Fn(&dyn Drive) -> bool| {
        wait(secs, || {
            drive.write(0.1);
            std::thread::sleep(Duration::from_millis(5));
            cond(&drive)
        })
    };
    assert!(
        pump_until(5.0, &|_| state.enabled()),
        "operation enabled again"
    );
}
