//! Optional real-time settings of the loop threads: SCHED_FIFO priority, CPU
//! affinity, locked memory. Each falls back with a warning when not
//! permitted (e.g. without CAP_SYS_NICE / RLIMIT_RTPRIO), never fails the run.

/// Per-thread settings.
#[derive(Debug, Clone, Copy, Default)]
pub struct ThreadSettings {
    /// SCHED_FIFO priority (1-99).
    pub priority: Option<i32>,
    /// CPU to pin to.
    pub cpu: Option<usize>,
}

/// Applies `s` to the calling thread, warning on what the system refuses;
/// `who` names what the thread runs (`axis servo`, `axes a, b`).
pub fn apply_to_current_thread(who: &str, s: ThreadSettings) {
    if let Some(priority) = s.priority {
        let param = libc::sched_param {
            sched_priority: priority,
        };
        // SAFETY: `param` is a valid sched_param for the duration of the call;
        // pid 0 names the calling thread; the call only changes its policy.
        let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        // One warning per daemon, not one per loop thread.
        static WARNED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);
        if rc != 0 && !WARNED.swap(true, std::sync::atomic::Ordering::Relaxed) {
            tracing::warn!(
                "{who}: SCHED_FIFO priority {priority} refused ({}); the loops run with normal scheduling (set [daemon] realtime = false to not ask)",
                std::io::Error::last_os_error()
            );
        }
    }
    if let Some(cpu) = s.cpu {
        // SAFETY: `set` is a zero-initialised cpu_set_t owned by this frame;
        // CPU_SET writes inside it (cpu is range-checked against CPU_SETSIZE);
        // sched_setaffinity reads `size_of::<cpu_set_t>()` bytes from it.
        let rc = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            if cpu >= libc::CPU_SETSIZE as usize {
                -1
            } else {
                libc::CPU_SET(cpu, &mut set);
                libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
            }
        };
        if rc != 0 {
            tracing::warn!(
                "{who}: pinning to CPU {cpu} refused ({}); running unpinned",
                std::io::Error::last_os_error()
            );
        }
    }
}

/// `mlockall(MCL_CURRENT | MCL_FUTURE)`, warning if refused.
pub fn lock_memory() {
    // SAFETY: mlockall takes flags only and has no memory-safety preconditions.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if rc != 0 {
        tracing::warn!(
            "locking memory refused ({}); pages may be swapped",
            std::io::Error::last_os_error()
        );
    }
}

/// SCHED_FIFO priority of the drives' I/O threads (0: normal scheduling).
static BACKEND_PRIORITY: std::sync::atomic::AtomicI32 = std::sync::atomic::AtomicI32::new(0);

/// Gives every drive backend thread started from now on SCHED_FIFO
/// `loop_priority − 1`: just below the loops, above everything else (the
/// feedback a loop reads is only as fresh as its backend is scheduled).
pub fn prioritise_backends(loop_priority: Option<i32>) {
    let p = loop_priority.map_or(0, |p| (p - 1).max(1));
    BACKEND_PRIORITY.store(p, std::sync::atomic::Ordering::Relaxed);
    fractune_drivers::on_backend_thread_start(|name| {
        let p = BACKEND_PRIORITY.load(std::sync::atomic::Ordering::Relaxed);
        if p > 0 {
            apply_to_current_thread(
                name,
                ThreadSettings {
                    priority: Some(p),
                    cpu: None,
                },
            );
        }
    });
}
