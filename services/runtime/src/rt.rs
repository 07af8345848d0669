//! CPU pinning and SCHED_FIFO, taken from `[processes.<name>]`. Where the OS
//! refuses (no CAP_SYS_NICE, a core that does not exist) the process runs
//! without and says so: a warning, never a failure.

use flight_settings::config::ProcessPlacement;

/// What [`apply`] achieved.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Applied {
    pub pinned_core: Option<usize>,
    pub fifo_priority: Option<u8>,
    pub memory_locked: bool,
    pub warnings: Vec<String>,
}

/// Locks memory and tightens the timer slack (real-time placements), pins
/// the calling thread, then raises it to SCHED_FIFO. In that order: locking
/// faults in every page mapped so far, which at SCHED_FIFO on a shared core
/// would hold off the stages below for as long.
pub fn apply(placement: &ProcessPlacement) -> Applied {
    let mut a = Applied::default();
    if placement.priority > 0 {
        // SAFETY: plain syscalls without pointers.
        unsafe {
            a.memory_locked = libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) == 0;
            // 1 ns slack: wake-ups as close to the deadline as the kernel can.
            libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0);
        }
        if !a.memory_locked {
            a.warnings
                .push("mlockall refused: page faults may add latency (LimitMEMLOCK)".into());
        }
    }
    if placement.core >= 0 {
        let core = placement.core as usize;
        let online = num_cpus_online();
        if core >= online {
            a.warnings.push(format!(
                "core {core} does not exist (this machine has {online}); running unpinned"
            ));
        } else if core_affinity::set_for_current(core_affinity::CoreId { id: core }) {
            // Built from the configured number, not get_core_ids(): a child of a
            // pinned parent only "sees" the inherited mask (PLATFORM-NOTES).
            a.pinned_core = Some(core);
        } else {
            a.warnings.push(format!(
                "pinning to core {core} was refused; running unpinned"
            ));
        }
    }
    if placement.priority > 0 {
        use thread_priority::*;
        let prio = ThreadPriorityValue::try_from(placement.priority.min(99))
            .map(ThreadPriority::Crossplatform);
        let result = prio.map_err(|e| format!("{e:?}")).and_then(|p| {
            set_thread_priority_and_policy(
                thread_native_id(),
                p,
                ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
            )
            .map_err(|e| format!("{e:?}"))
        });
        match result {
            Ok(()) => a.fifo_priority = Some(placement.priority),
            Err(e) => a.warnings.push(format!(
                "SCHED_FIFO priority {} was refused ({e}); running with normal scheduling \
                 (needs root, CAP_SYS_NICE or LimitRTPRIO)",
                placement.priority
            )),
        }
    }
    a
}

/// Returns the calling thread to normal scheduling on every online core: a
/// helper thread of a real-time process (it inherits SCHED_FIFO and the
/// pinning) that does blocking work off the pipeline. Best effort.
pub fn leave_real_time() {
    use thread_priority::*;
    let _ = set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(ThreadPriorityValue::try_from(0u8).unwrap_or_default()),
        ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Other),
    );
    // SAFETY: a zeroed cpu_set_t filled by CPU_SET, passed with its size.
    unsafe {
        let mut set: libc::cpu_set_t = core::mem::zeroed();
        for cpu in 0..num_cpus_online().min(libc::CPU_SETSIZE as usize) {
            libc::CPU_SET(cpu, &mut set);
        }
        libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set);
    }
}

/// Holds a PM QoS CPU latency request of `us` µs for as long as this
/// process lives: the kernel keeps every CPU out of idle states whose exit
/// latency exceeds the smallest request held (`/dev/cpu_dma_latency`, the
/// file cyclictest uses; the request ends when the descriptor closes, so a
/// crashed process cannot leave it behind). Where there is no cpuidle
/// driver (`/sys/devices/system/cpu/cpuidle/current_driver` = none, e.g. a
/// VM that halts) it changes nothing.
pub fn hold_cpu_wakeup_latency(us: u32) -> Result<(), String> {
    use std::io::Write;
    use std::sync::OnceLock;
    static HELD: OnceLock<std::fs::File> = OnceLock::new();
    const PATH: &str = "/dev/cpu_dma_latency";
    let value = i32::try_from(us).map_err(|_| format!("{us} µs is out of range for {PATH}"))?;
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .open(PATH)
        .map_err(|e| {
            format!("cannot open {PATH} ({e}): the CPUs may sleep deeply between cycles")
        })?;
    // The kernel takes the request as a binary s32 (or hex text).
    f.write_all(&value.to_ne_bytes())
        .map_err(|e| format!("cannot write {PATH} ({e})"))?;
    HELD.set(f)
        .map_err(|_| "a CPU wake-up latency request is already held".to_string())
}

pub fn num_cpus_online() -> usize {
    // SAFETY: sysconf takes no pointers.
    let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
    if n > 0 {
        n as usize
    } else {
        1
    }
}

/// Whether this process may use SCHED_FIFO at `priority` (preflight check).
pub fn realtime_permitted(priority: u8) -> bool {
    // SAFETY: getrlimit writes the struct it is given; geteuid takes nothing.
    unsafe {
        if libc::geteuid() == 0 {
            return true;
        }
        let mut r: libc::rlimit = core::mem::zeroed();
        libc::getrlimit(libc::RLIMIT_RTPRIO, &mut r) == 0 && r.rlim_cur >= priority as libc::rlim_t
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_cpu_wakeup_latency_request_is_held_or_refused_by_name() {
        match super::hold_cpu_wakeup_latency(1000) {
            // The device reads the smallest request held (binary s32).
            Ok(()) => {
                let b = std::fs::read("/dev/cpu_dma_latency").unwrap();
                let v = i32::from_ne_bytes(b[..4].try_into().unwrap());
                assert!((0..=1000).contains(&v), "request in force: {v} µs");
                let again = super::hold_cpu_wakeup_latency(0).unwrap_err();
                assert!(again.contains("already held"), "{again}");
            }
            Err(e) => assert!(e.contains("/dev/cpu_dma_latency"), "{e}"),
        }
    }
}
