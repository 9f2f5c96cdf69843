//! What the CiA 402 masters on one CAN interface share: the SYNC and our
//! heartbeat are bus objects (CiA 301 §7.2.5, §7.2.8.3.2.2), one producer
//! per bus however many nodes it carries.
//!
//! - [`SyncRounds`]: a round opens with the first RPDO after a SYNC and
//!   closes with the next SYNC, sent by the master whose RPDO completes the
//!   round (every member's RPDO is on the bus before it), or, when a member
//!   is late or gone, by the first master that finds the round `grace` old.
//!   Exactly one SYNC per round, whoever sends it; a member that leaves (its
//!   node lost, its session restarting) no longer holds the others back.
//! - [`MasterHeartbeat`]: our heartbeat on the interface, produced by one
//!   thread for every master that asks for the same node id and period.
//!
//! Both are kept in a process-wide table by interface (a bus is a process-
//! wide thing) and live as long as a master holds them.

use super::cia402::NmtState;
use super::frame;
use std::collections::HashMap;
use std::hash::Hash;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, OnceLock, PoisonError, Weak};
use std::time::Duration;
use tokio::time::Instant;

/// What a master does with the SYNC after sending its RPDO.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SyncCall {
    /// Send it now: this RPDO completed the round.
    Now,
    /// Another member's RPDO is awaited: ask again at `deadline` with
    /// [`SyncMember::overdue`] (`round` identifies the round).
    By {
        /// When the round is `grace` old.
        deadline: Instant,
        /// The round.
        round: u64,
    },
}

#[derive(Debug, Default)]
struct Rounds {
    members: Vec<u8>,
    sent: Vec<u8>,
    opened: Option<Instant>,
    round: u64,
}

impl Rounds {
    fn close(&mut self) -> SyncCall {
        self.round += 1;
        self.sent.clear();
        self.opened = None;
        SyncCall::Now
    }
}

/// The SYNC rounds of one bus.
#[derive(Debug)]
pub struct SyncRounds {
    grace: Duration,
    state: Mutex<Rounds>,
}

impl SyncRounds {
    fn lock(&self) -> std::sync::MutexGuard<'_, Rounds> {
        // A panic elsewhere leaves the rounds consistent (each change is one
        // assignment under the lock).
        self.state.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Joins node `node` (until the member is dropped).
    pub fn join(self: &Arc<Self>, node: u8) -> SyncMember {
        let mut r = self.lock();
        if !r.members.contains(&node) {
            r.members.push(node);
        }
        SyncMember {
            rounds: Arc::clone(self),
            node,
        }
    }

    /// Members now.
    pub fn members(&self) -> usize {
        self.lock().members.len()
    }
}

/// One master's place in its bus's SYNC rounds; leaves when dropped.
#[derive(Debug)]
pub struct SyncMember {
    rounds: Arc<SyncRounds>,
    node: u8,
}

impl SyncMember {
    /// This member sent its RPDO at `now`.
    pub fn submitted(&self, now: Instant) -> SyncCall {
        let grace = self.rounds.grace;
        let mut r = self.rounds.lock();
        // A second RPDO in one round: the round is a period late.
        if r.sent.contains(&self.node) {
            return r.close();
        }
        r.sent.push(self.node);
        let opened = *r.opened.get_or_insert(now);
        if r.members.iter().all(|m| r.sent.contains(m)) {
            return r.close();
        }
        SyncCall::By {
            deadline: opened + grace,
            round: r.round,
        }
    }

    /// Whether this member must send round `round`'s SYNC now: it is still
    /// open (nobody sent it) and `grace` old.
    pub fn overdue(&self, round: u64, now: Instant) -> bool {
        let grace = self.rounds.grace;
        let mut r = self.rounds.lock();
        if r.round == round && r.opened.is_some_and(|o| now >= o + grace) {
            r.close();
            return true;
        }
        false
    }
}

impl Drop for SyncMember {
    fn drop(&mut self) {
        let mut r = self.rounds.lock();
        r.members.retain(|&m| m != self.node);
        r.sent.retain(|&m| m != self.node);
        if r.sent.is_empty() {
            r.opened = None;
        }
    }
}

/// A process-wide table of bus objects that live while someone holds them.
pub(crate) fn shared<K: Eq + Hash, V>(
    table: &Mutex<HashMap<K, Weak<V>>>,
    key: K,
    make: impl FnOnce() -> Option<V>,
) -> Option<Arc<V>> {
    let mut t = table.lock().unwrap_or_else(PoisonError::into_inner);
    t.retain(|_, w| w.strong_count() > 0);
    if let Some(v) = t.get(&key).and_then(Weak::upgrade) {
        return Some(v);
    }
    let v = Arc::new(make()?);
    t.insert(key, Arc::downgrade(&v));
    Some(v)
}

/// The SYNC rounds of `interface`: a round waits at most half a `period`
/// for a late member (the first master to ask sets it; the configuration
/// requires one rate for the axes of a bus).
pub fn sync_rounds(interface: &str, period: Duration) -> Arc<SyncRounds> {
    static TABLE: OnceLock<Mutex<HashMap<String, Weak<SyncRounds>>>> = OnceLock::new();
    let make = || SyncRounds {
        grace: period / 2,
        state: Mutex::default(),
    };
    shared(
        TABLE.get_or_init(Default::default),
        interface.to_string(),
        || Some(make()),
    )
    .unwrap_or_else(|| Arc::new(make()))
}

/// Our heartbeat on one interface, produced by its own thread on absolute
/// deadlines (a late wake-up is caught up by the next deadline, never shifts
/// the ones after it), whatever the exchanges are doing; it stops when the
/// last master holding it lets go.
#[derive(Debug)]
pub struct MasterHeartbeat {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl MasterHeartbeat {
    /// The heartbeat of node `node` every `period_ms` on `interface`,
    /// shared with every master asking for the same; `None` (logged) if the
    /// socket cannot be opened.
    pub fn shared(interface: &str, node: u8, period_ms: u16) -> Option<Arc<Self>> {
        type Table = Mutex<HashMap<(String, u8, u16), Weak<MasterHeartbeat>>>;
        static TABLE: OnceLock<Table> = OnceLock::new();
        shared(
            TABLE.get_or_init(Default::default),
            (interface.to_string(), node, period_ms),
            || Self::start(interface, node, period_ms),
        )
    }

    fn start(interface: &str, node: u8, period_ms: u16) -> Option<Self> {
        use socketcan::Socket as _;
        let sock = match socketcan::CanSocket::open(interface) {
            Ok(sock) => sock,
            Err(e) => {
                tracing::warn!(
                    "CiA 402 master heartbeat on {interface}: {}",
                    super::open_error(interface, &e)
                );
                return None;
            }
        };
        let period = Duration::from_millis(u64::from(period_ms));
        let beat = frame(0x700 + u16::from(node), &[NmtState::Operational.byte()])?;
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        // Spawned from a backend thread: it inherits its (real-time)
        // scheduling.
        let thread = std::thread::Builder::new()
            .name(format!("can-hb-{node}"))
            .spawn(move || {
                let mut deadline = std::time::Instant::now();
                while !flag.load(Ordering::Relaxed) {
                    let _ = sock.write_frame(&beat);
                    deadline += period;
                    let now = std::time::Instant::now();
                    if now > deadline {
                        // Behind by more than a period: the next one is due now.
                        deadline = now;
                    }
                    std::thread::sleep(deadline.saturating_duration_since(now));
                }
            })
            .ok()?;
        Some(MasterHeartbeat {
            stop,
            thread: Some(thread),
        })
    }
}

impl Drop for MasterHeartbeat {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rounds(grace_ms: u64) -> Arc<SyncRounds> {
        Arc::new(SyncRounds {
            grace: Duration::from_millis(grace_ms),
            state: Mutex::default(),
        })
    }

    #[test]
    fn the_last_members_rpdo_sends_the_one_sync_of_a_round() {
        let r = rounds(5);
        let (a, b, c) = (r.join(1), r.join(2), r.join(3));
        let t = Instant::now();
        let mut syncs = 0;
        for period in 0..100u32 {
            let now = t + Duration::from_millis(10) * period;
            // Any order, any phase within the grace.
            let order = [&a, &b, &c];
            let mut calls = Vec::new();
            for (k, m) in order.iter().enumerate() {
                let at = now + Duration::from_micros(((period as u64 * 7 + k as u64) % 3) * 1000);
                calls.push(m.submitted(at));
            }
            syncs += calls.iter().filter(|c| **c == SyncCall::Now).count();
            assert_eq!(calls.last(), Some(&SyncCall::Now), "period {period}");
        }
        assert_eq!(syncs, 100);
    }

    #[test]
    fn a_silent_member_delays_the_sync_by_the_grace_only_and_one_that_left_not_at_all() {
        let r = rounds(5);
        let (a, b) = (r.join(1), r.join(2));
        let t = Instant::now();
        let SyncCall::By { deadline, round } = a.submitted(t) else {
            panic!("b has not sent")
        };
        assert_eq!(deadline, t + Duration::from_millis(5));
        assert!(!a.overdue(round, t + Duration::from_millis(4)));
        assert!(a.overdue(round, deadline), "a sends it once overdue");
        assert!(!b.overdue(round, deadline), "and only a");
        // b's node is lost and its master leaves: a alone completes rounds.
        drop(b);
        assert_eq!(r.members(), 1);
        assert_eq!(a.submitted(t + Duration::from_millis(10)), SyncCall::Now);
        // A second RPDO in a round closes it at once.
        let c = r.join(3);
        assert!(matches!(c.submitted(t), SyncCall::By { .. }));
        assert_eq!(c.submitted(t + Duration::from_millis(1)), SyncCall::Now);
    }

    #[test]
    fn one_table_entry_per_interface_while_held() {
        let a = sync_rounds("fractune-test-bus", Duration::from_millis(2));
        let b = sync_rounds("fractune-test-bus", Duration::from_millis(8));
        assert!(Arc::ptr_eq(&a, &b));
        assert_eq!(a.grace, Duration::from_millis(1));
        let other = sync_rounds("fractune-test-bus2", Duration::from_millis(2));
        assert!(!Arc::ptr_eq(&a, &other));
        drop((a, b));
        let fresh = sync_rounds("fractune-test-bus", Duration::from_millis(8));
        assert_eq!(fresh.grace, Duration::from_millis(4), "made anew");
    }
}
