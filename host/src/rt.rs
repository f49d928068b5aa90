//! Real-time set-up of the control thread: SCHED_FIFO priority, locked memory and CPU
//! pinning where the OS allows, a warning (never an error) where it does not.

/// What the set-up achieved (logged at start and recorded in the session log's header).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RtStatus {
    /// SCHED_FIFO was granted.
    pub fifo: bool,
    /// mlockall succeeded.
    pub locked: bool,
    /// Pinned to this CPU.
    pub cpu: Option<usize>,
}

/// Applies the real-time settings to the calling thread. `cpu`: pin to this CPU (default:
/// the last one). Each step that fails logs a warning.
pub fn make_current_thread_realtime(priority: i32, cpu: Option<usize>) -> RtStatus {
    let mut st = RtStatus::default();
    #[cfg(target_os = "linux")]
    {
        // SAFETY: sched_param is a plain C struct; zero-initialising it and setting the
        // priority field is how it is meant to be filled. pthread_self() is always a
        // valid handle to the calling thread.
        let rc = unsafe {
            let mut p: libc::sched_param = std::mem::zeroed();
            p.sched_priority = priority;
            libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &p)
        };
        if rc == 0 {
            st.fifo = true;
        } else {
            log::warn!("SCHED_FIFO priority {priority} refused (error {rc}); running with normal scheduling (grant CAP_SYS_NICE or an rtprio limit)");
        }
        // SAFETY: mlockall takes flags only and touches no Rust-managed memory.
        if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
            st.locked = true;
        } else {
            log::warn!(
                "mlockall refused ({}); memory may be paged (raise RLIMIT_MEMLOCK)",
                std::io::Error::last_os_error()
            );
        }
        let ncpu = std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1);
        let target = cpu.unwrap_or(ncpu.saturating_sub(1));
        match pin_current_thread(target) {
            Ok(()) => st.cpu = Some(target),
            Err(e) => log::warn!("cannot pin the control thread to CPU {target}: {e}"),
        }
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = (priority, cpu);
        log::warn!(
            "real-time scheduling, memory locking and CPU pinning are only implemented on Linux"
        );
    }
    st
}

/// Pins the calling thread to CPU `cpu` (Linux; elsewhere an error).
pub fn pin_current_thread(cpu: usize) -> std::io::Result<()> {
    #[cfg(target_os = "linux")]
    {
        if cpu >= libc::CPU_SETSIZE as usize {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!(
                    "CPU {cpu} is beyond the {} a CPU set holds",
                    libc::CPU_SETSIZE
                ),
            ));
        }
        // SAFETY: cpu_set_t is a plain bit set; CPU_ZERO/CPU_SET write within it (cpu is
        // below CPU_SETSIZE, checked above), and the size passed is its own size. Pid 0
        // means the calling thread.
        let rc = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_ZERO(&mut set);
            libc::CPU_SET(cpu, &mut set);
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
        };
        if rc == 0 {
            Ok(())
        } else {
            Err(std::io::Error::last_os_error())
        }
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = cpu;
        Err(std::io::Error::other(
            "CPU pinning is only implemented on Linux",
        ))
    }
}

/// CPU time the calling thread has run (Linux: `CLOCK_THREAD_CPUTIME_ID`); `None`
/// elsewhere or on error. Set against wall time it tells computation from the time the
/// thread was not running (preemption, or a hypervisor's steal on a virtual machine).
pub fn thread_cpu_time() -> Option<std::time::Duration> {
    #[cfg(target_os = "linux")]
    {
        let mut ts = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: `ts` is a valid, writable timespec that outlives the call; the clock id
        // is a constant the kernel knows.
        let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
        (rc == 0).then(|| std::time::Duration::new(ts.tv_sec as u64, ts.tv_nsec as u32))
    }
    #[cfg(not(target_os = "linux"))]
    {
        None
    }
}

/// Time CPU `cpu` spent stolen by the hypervisor since boot (the `steal` column of its
/// `cpuN` line in `/proc/stat`, Linux), as a fraction-ready pair (steal, total) of clock
/// ticks; `guest` and `guest_nice`, which `user` and `nice` already count, are left out
/// of the total.
pub fn steal_ticks(cpu: usize) -> Option<(u64, u64)> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    let label = format!("cpu{cpu} ");
    let line = stat.lines().find_map(|l| l.strip_prefix(label.as_str()))?;
    let ticks: Vec<u64> = line
        .split_whitespace()
        .take(8)
        .filter_map(|v| v.parse().ok())
        .collect();
    let steal = *ticks.get(7)?;
    Some((steal, ticks.iter().sum()))
}
