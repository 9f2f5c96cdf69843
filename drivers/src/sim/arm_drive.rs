//! The two-link arm ([`super::arm`]) as a live plant shared by two axes,
//! exactly as two drives on one robot: the arm runs on its own thread and
//! clock, each joint's drive meets its loop in a [`ProcessImage`] (the loop
//! writes the joint torque, reads the joint angle), and the motion of one
//! joint pushes on the other through the arm's coupled dynamics (eq. 12-13).
//!
//! A joint whose drive is disabled (its axis in the safe state) is braked
//! where it stands, as a robot's holding brake does; a joint not yet
//! commanded is braked too, so the arm does not fall before its loops start.

use super::arm::{ArmParameters, TwoLinkArm};
use super::peer::PeerState;
use crate::can::bus::shared;
use crate::drive::{ImageDrive, ProcessImage};
use crate::error::{DriverError, Result};
use fractune_tuning::rng::Rng;
use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, OnceLock, Weak};
use std::time::{Duration, Instant};

/// How one arm is run: its pose at start, its step, its measurement noise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmSettings {
    /// Physical parameters.
    pub parameters: ArmParameters,
    /// Absolute joint angles at start (rad): the arm rests there, braked.
    pub start: [f64; 2],
    /// The arm's own integration step (s): it runs on this clock.
    pub period: f64,
    /// Joint angle measurement noise σ (rad).
    pub noise_sigma: f64,
    /// Noise seed.
    pub seed: u64,
}

impl ArmSettings {
    fn check(&self) -> Result<()> {
        let bad = |reason: String| {
            Err(DriverError::Config {
                what: "simulated arm".into(),
                reason,
            })
        };
        if !(self.period.is_finite() && self.period > 0.0 && self.period <= 0.1) {
            return bad(format!("its period {} s must be in (0, 0.1]", self.period));
        }
        if !self.start.iter().all(|b| b.is_finite()) {
            return bad(format!("start pose {:?} must be finite", self.start));
        }
        if !(self.noise_sigma.is_finite() && self.noise_sigma >= 0.0) {
            return bad(format!(
                "noise σ {} must be finite and ≥ 0",
                self.noise_sigma
            ));
        }
        Ok(())
    }
}

/// One running arm: its thread and the two joints' images.
#[derive(Debug)]
pub struct ArmCell {
    settings: ArmSettings,
    joints: [Arc<ProcessImage>; 2],
    stop: Arc<AtomicBool>,
    thread: Mutex<Option<std::thread::JoinHandle<()>>>,
}

impl ArmCell {
    /// The arm `name` of this process, started with `settings` by the first
    /// joint to ask; the other joint gets the same arm. It stops when both
    /// joints' drives are dropped.
    pub fn shared(name: &str, settings: ArmSettings) -> Result<Arc<ArmCell>> {
        settings.check()?;
        type Table = Mutex<HashMap<String, Weak<ArmCell>>>;
        static TABLE: OnceLock<Table> = OnceLock::new();
        let mut failed = None;
        let cell = shared(TABLE.get_or_init(Default::default), name.into(), || {
            ArmCell::start(name, settings)
                .map_err(|e| failed = Some(e))
                .ok()
        });
        match (cell, failed) {
            (Some(c), _) if c.settings != settings => Err(DriverError::Config {
                what: format!("simulated arm `{name}`"),
                reason: format!(
                    "its joints disagree on how it runs: {:?} and {settings:?}",
                    c.settings
                ),
            }),
            (Some(c), _) => Ok(c),
            (None, Some(e)) => Err(e),
            (None, None) => Err(DriverError::Config {
                what: format!("simulated arm `{name}`"),
                reason: "did not start".into(),
            }),
        }
    }

    fn start(name: &str, settings: ArmSettings) -> Result<ArmCell> {
        let joints = [ProcessImage::new(), ProcessImage::new()];
        let stop = Arc::new(AtomicBool::new(false));
        let (images, halt) = (joints.clone(), Arc::clone(&stop));
        let thread_name = format!("arm-{name}");
        let thread = std::thread::Builder::new()
            .name(thread_name.clone())
            .spawn(move || {
                crate::drive::run_backend_start_hook(&thread_name);
                for image in &images {
                    image.set_connected(true);
                }
                let mut links = images.map(|image| ImageLink {
                    image,
                    released: false,
                    seen: u64::MAX,
                });
                run(settings, &mut links, &halt);
            })
            .map_err(|e| DriverError::Config {
                what: format!("simulated arm `{name}`"),
                reason: format!("cannot start its thread: {e}"),
            })?;
        Ok(ArmCell {
            settings,
            joints,
            stop,
            thread: Mutex::new(Some(thread)),
        })
    }

    /// The drive of joint `joint` (0: the inner link, 1: the outer).
    pub fn joint(self: &Arc<Self>, joint: usize) -> Result<ArmJoint> {
        let image = self.joints.get(joint).ok_or_else(|| DriverError::Config {
            what: "simulated arm".into(),
            reason: format!("it has joints 1 and 2, not {}", joint + 1),
        })?;
        Ok(ArmJoint {
            drive: ImageDrive::new(Arc::clone(image)),
            _cell: Arc::clone(self),
        })
    }
}

impl Drop for ArmCell {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        let thread = self
            .thread
            .get_mut()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .take();
        if let Some(t) = thread {
            let _ = t.join();
        }
    }
}

/// Where the arm's thread meets one joint's drive.
trait JointLink {
    /// The joint's torque now, `None` while it is braked; `t` is the arm's
    /// time (s).
    fn torque(&mut self, t: f64) -> Option<f64>;
    /// Publishes the joint's measured angle at arm time `t`.
    fn publish(&self, beta: f64, t: f64);
}

/// A joint in this process: the loop's process image. Released by its
/// first command while enabled; braked while disabled.
struct ImageLink {
    image: Arc<ProcessImage>,
    released: bool,
    seen: u64,
}

impl JointLink for ImageLink {
    fn torque(&mut self, _: f64) -> Option<f64> {
        let (u, seq) = self.image.take_command();
        self.released |= seq != self.seen && self.seen != u64::MAX && self.image.enabled();
        self.seen = seq;
        (self.released && self.image.enabled() && u.is_finite()).then_some(u)
    }
    fn publish(&self, beta: f64, _: f64) {
        self.image.publish_feedback(beta, false);
    }
}

/// A joint served as a real peer (`fractune sim-drive --plant arm2`): its
/// protocol server's [`PeerState`], with the peer's injected faults on the
/// arm's clock. Braked while its power stage is off or in fault.
struct PeerLink {
    state: Arc<PeerState>,
}

impl JointLink for PeerLink {
    fn torque(&mut self, t: f64) -> Option<f64> {
        self.state.follow_faults(t);
        (self.state.enabled() && !self.state.fault()).then(|| self.state.command())
    }
    fn publish(&self, beta: f64, t: f64) {
        self.state.set_y(beta);
        self.state.set_time(t);
    }
}

/// The arm's own clock: it steps every `period` on absolute deadlines; a
/// late wake-up is caught up (at most a second of steps at once) so that
/// simulated time stays wall-clock time.
fn run(settings: ArmSettings, joints: &mut [impl JointLink; 2], stop: &AtomicBool) {
    let mut arm = TwoLinkArm::at_rest(settings.parameters, settings.start);
    let mut rng = Rng::new(settings.seed);
    let period = Duration::from_secs_f64(settings.period);
    let catch_up = (1.0 / settings.period).ceil() as u32;
    let mut t = 0.0;
    let mut next = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        let mut steps = 0;
        while Instant::now() >= next && steps < catch_up {
            let mut tau = [0.0; 2];
            let mut braked = [true; 2];
            for (k, joint) in joints.iter_mut().enumerate() {
                if let Some(u) = joint.torque(t) {
                    (tau[k], braked[k]) = (u, false);
                }
            }
            step_braked(&mut arm, tau, braked, settings.period);
            t += settings.period;
            for (k, joint) in joints.iter().enumerate() {
                let noise = if settings.noise_sigma > 0.0 {
                    settings.noise_sigma * rng.normal()
                } else {
                    0.0
                };
                joint.publish(arm.beta[k] + noise, t);
            }
            next += period;
            steps += 1;
        }
        if steps == catch_up {
            // Too far behind: start the clock afresh rather than race.
            next = Instant::now() + period;
        }
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        }
    }
}

/// The arm served as two real peers (`fractune sim-drive --plant arm2`):
/// its thread steps the arm with each joint's command from its protocol
/// server's [`PeerState`] (joint 1, joint 2) and publishes each joint's
/// angle there; it stops when dropped.
#[derive(Debug)]
pub struct ArmPeers {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl ArmPeers {
    /// Starts the arm of `settings` behind `states`.
    pub fn spawn(settings: ArmSettings, states: [Arc<PeerState>; 2]) -> Result<Self> {
        settings.check()?;
        let stop = Arc::new(AtomicBool::new(false));
        let halt = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("sim-arm".into())
            .spawn(move || {
                let mut links = states.map(|state| PeerLink { state });
                run(settings, &mut links, &halt);
            })
            .map_err(|e| DriverError::Config {
                what: "simulated arm".into(),
                reason: format!("cannot start its thread: {e}"),
            })?;
        Ok(ArmPeers {
            stop,
            thread: Some(thread),
        })
    }
}

impl Drop for ArmPeers {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// One step of `dt` with `tau` held; a braked joint is held where it is
/// (its rate zeroed, its angle restored: the brake takes whatever torque
/// the other joint's motion puts on it).
fn step_braked(arm: &mut TwoLinkArm, tau: [f64; 2], braked: [bool; 2], dt: f64) {
    let held = arm.beta;
    arm.step(tau, dt, 2);
    for k in 0..2 {
        if braked[k] {
            arm.beta[k] = held[k];
            arm.dbeta[k] = 0.0;
        }
    }
}

/// One joint's drive: the loop's end of its process image, holding the arm.
#[derive(Debug)]
pub struct ArmJoint {
    drive: ImageDrive,
    _cell: Arc<ArmCell>,
}

crate::drive::delegate_drive!(ArmJoint, drive);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drive::Drive;

    fn settings(name_seed: u64) -> ArmSettings {
        let p = ArmParameters::default();
        ArmSettings {
            parameters: p,
            start: p.inverse([0.5, 0.32], 1.0).expect("reachable"),
            period: 0.001,
            noise_sigma: 0.0,
            seed: name_seed,
        }
    }

    /// Waits for a fresh reading of `j` and returns it.
    fn fresh(j: &mut ArmJoint) -> f64 {
        let t = Instant::now();
        loop {
            let r = j.read();
            if r.fresh {
                return r.value;
            }
            assert!(t.elapsed() < Duration::from_secs(2), "no fresh reading");
            std::thread::sleep(Duration::from_micros(200));
        }
    }

    #[test]
    fn both_joints_share_one_arm_held_by_its_brakes_until_commanded() {
        let s = settings(1);
        let cell = ArmCell::shared("test-arm-a", s).expect("arm");
        let again = ArmCell::shared("test-arm-a", s).expect("same arm");
        assert!(Arc::ptr_eq(&cell, &again));
        let other = ArmSettings { seed: 2, ..s };
        let err = ArmCell::shared("test-arm-a", other).expect_err("disagreeing joints");
        assert!(err.to_string().contains("disagree"), "{err}");
        let (mut j1, mut j2) = (cell.joint(0).expect("j1"), cell.joint(1).expect("j2"));
        assert!(cell.joint(2).is_err());
        std::thread::sleep(Duration::from_millis(50));
        // Braked: at the start pose exactly.
        assert_eq!(fresh(&mut j1), s.start[0]);
        assert_eq!(fresh(&mut j2), s.start[1]);
    }

    #[test]
    fn gravity_torque_holds_the_arm_and_one_joint_pushes_the_other() {
        let s = settings(3);
        let cell = ArmCell::shared("test-arm-b", s).expect("arm");
        let (mut j1, mut j2) = (cell.joint(0).expect("j1"), cell.joint(1).expect("j2"));
        let g = s.parameters.gravity(s.start);
        // The gravity torques hold it: released, it stays (to integration error).
        for _ in 0..100 {
            j1.write(g[0]);
            j2.write(g[1]);
            std::thread::sleep(Duration::from_millis(1));
        }
        assert!((fresh(&mut j1) - s.start[0]).abs() < 1e-6);
        assert!((fresh(&mut j2) - s.start[1]).abs() < 1e-6);
        // Joint 1 gets 20 N·m more, joint 2 keeps its gravity torque: joint 2
        // moves too (the coupling of D(β) and G(β)), the other way.
        for _ in 0..100 {
            j1.write(g[0] + 20.0);
            j2.write(g[1]);
            std::thread::sleep(Duration::from_millis(1));
        }
        let (b1, b2) = (fresh(&mut j1), fresh(&mut j2));
        assert!(b1 - s.start[0] > 0.01, "joint 1 accelerates: {b1}");
        assert!(b2 - s.start[1] < -0.001, "joint 2 is pushed back: {b2}");
        // Disabled: braked where it is.
        j2.disable();
        std::thread::sleep(Duration::from_millis(20));
        let held = fresh(&mut j2);
        std::thread::sleep(Duration::from_millis(50));
        assert_eq!(fresh(&mut j2), held);
    }

    #[test]
    fn bad_settings_are_refused_by_name() {
        let s = ArmSettings {
            period: 0.0,
            ..settings(4)
        };
        let err = ArmCell::shared("test-arm-c", s).expect_err("refused");
        assert!(err.to_string().contains("period"), "{err}");
    }
}
