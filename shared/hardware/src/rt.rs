//! Real-time facilities of Linux: SCHED_FIFO, CPU affinity, mlockall, absolute-deadline sleep
//! on CLOCK_MONOTONIC and thread CPU time. The only `unsafe` code of the service lives here,
//! each call a plain libc system call on values owned by the caller.
#![allow(unsafe_code)]

use bws_messages::RtGrant;

/// CLOCK_MONOTONIC now, ns.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes into the timespec we own; CLOCK_MONOTONIC always exists.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// CPU time consumed by the calling thread, ns.
pub fn thread_cpu_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: as above, for the calling thread's CPU-time clock.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until the absolute CLOCK_MONOTONIC time `deadline_ns` (retrying on signals).
pub fn sleep_until(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: the request timespec is valid for the call; the remainder pointer may be
        // null with TIMER_ABSTIME.
        let r = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if r != libc::EINTR {
            return;
        }
    }
}

/// A sender thread's loop beside a real-time thread: runs `drain` each time the thread is
/// woken (`unpark`, the real-time side's only call: an atomic and at most one futex wake) and
/// at least every 100 ms, until `stop` is set; the pass after `stop` is seen still drains,
/// so what was queued before the stop goes out.
pub fn drain_when_woken(stop: &std::sync::atomic::AtomicBool, mut drain: impl FnMut()) {
    loop {
        let stopping = stop.load(std::sync::atomic::Ordering::Acquire);
        drain();
        if stopping {
            return;
        }
        std::thread::park_timeout(std::time::Duration::from_millis(100));
    }
}

/// `MCL_ONFAULT` (Linux 4.4+, `<linux/mman.h>`; not in the libc crate for glibc targets).
const MCL_ONFAULT: libc::c_int = 4;

/// Locks current and future memory (process-wide). Returns the refusal if any.
///
/// `MCL_ONFAULT`: pages are locked as they are first touched, not populated when mapped.
/// Without it every later mapping is faulted in whole inside `mmap`: each Zenoh or tokio
/// thread's 8 MiB stack, each allocator arena, in the kernel, with `mmap_lock` held, which on a
/// kernel without preemption (`PREEMPT_NONE`) runs ahead of the real-time thread on its CPU.
/// What the loop thread touches is touched before its first period (the stack is pre-faulted,
/// the queues and histograms are written when made), so it takes no faults in its periods
/// either way; the statistics count its faults (`late.minor_faults`) to show it.
pub fn lock_memory() -> Result<(), String> {
    // SAFETY: mlockall takes flags only.
    let mut r = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE | MCL_ONFAULT) };
    if r != 0 && std::io::Error::last_os_error().raw_os_error() == Some(libc::EINVAL) {
        // A kernel before 4.4: without MCL_ONFAULT.
        // SAFETY: as above.
        r = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    }
    if r == 0 {
        Ok(())
    } else {
        Err(format!(
            "mlockall refused: {}",
            std::io::Error::last_os_error()
        ))
    }
}

/// Sets thread `tid` (0: the calling thread) to `SCHED_FIFO` at `priority` (1..=99); `Err` is
/// the system's reason (no root or CAP_SYS_NICE, a priority out of range, a thread gone).
pub fn set_fifo(tid: i32, priority: i32) -> Result<(), String> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: param lives across the call; tid names a thread (a stale id fails with ESRCH).
    if unsafe { libc::sched_setscheduler(tid, libc::SCHED_FIFO, &param) } == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error().to_string())
    }
}

/// Whether thread `tid` (0: the calling thread) runs under `SCHED_FIFO`, and at which priority
/// (`None`: another policy, or the thread is gone).
pub fn fifo_priority(tid: i32) -> Option<i32> {
    // SAFETY: sched_getscheduler takes a thread id only.
    if unsafe { libc::sched_getscheduler(tid) } != libc::SCHED_FIFO {
        return None;
    }
    let mut p = libc::sched_param { sched_priority: 0 };
    // SAFETY: p lives across the call.
    (unsafe { libc::sched_getparam(tid, &mut p) } == 0).then_some(p.sched_priority)
}

/// Applies the requests to the calling thread and reports what was granted.
pub fn apply_to_current_thread(
    fifo_priority: i32,
    cpu: Option<usize>,
    memory_locked: Option<Result<(), String>>,
) -> RtGrant {
    let mut g = RtGrant::default();
    if fifo_priority > 0 {
        match set_fifo(0, fifo_priority) {
            Ok(()) => g.fifo_priority = fifo_priority,
            Err(e) => g
                .refused
                .push(format!("SCHED_FIFO priority {fifo_priority} refused: {e}")),
        }
    }
    if let Some(c) = cpu.filter(|&c| c >= libc::CPU_SETSIZE as usize) {
        g.refused.push(format!(
            "affinity to CPU {c} refused: beyond CPU_SETSIZE {}",
            libc::CPU_SETSIZE
        ));
    } else if let Some(c) = cpu {
        // SAFETY: cpu_set_t is plain data, zero-initialised then set through the libc macros.
        let r = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(c, &mut set);
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
        };
        if r == 0 {
            g.cpu = Some(c);
        } else {
            g.refused.push(format!(
                "affinity to CPU {c} refused: {}",
                std::io::Error::last_os_error()
            ));
        }
    }
    match memory_locked {
        Some(Ok(())) => g.memory_locked = true,
        Some(Err(e)) => g.refused.push(e),
        None => {}
    }
    g
}

/// Writes page-sized strides of a `bytes`-long buffer on the calling thread's stack, so that
/// its pages are mapped (and, with `MCL_FUTURE`, locked) before the first period instead of
/// faulting in during one.
#[inline(never)]
pub fn prefault_stack<const BYTES: usize>() {
    let mut buf = [0u8; BYTES];
    for i in (0..BYTES).step_by(4096) {
        buf[i] = 1;
    }
    std::hint::black_box(&buf);
}

/// The kernel's PM QoS request for CPU wake-up latency (`/dev/cpu_dma_latency`): held while the
/// returned file stays open, released when it is dropped. `Err` says why it was refused.
pub fn request_cpu_dma_latency(us: i32) -> Result<std::fs::File, String> {
    use std::io::Write;
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/cpu_dma_latency")
        .map_err(|e| format!("/dev/cpu_dma_latency {us} µs refused: {e}"))?;
    // The interface takes a binary 32-bit value.
    f.write_all(&us.to_ne_bytes())
        .map_err(|e| format!("/dev/cpu_dma_latency {us} µs refused: {e}"))?;
    Ok(f)
}

/// The calling thread's page faults and context switches so far (`getrusage(RUSAGE_THREAD)`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ThreadUsage {
    /// Minor page faults.
    pub minor_faults: u64,
    /// Major page faults.
    pub major_faults: u64,
    /// Voluntary context switches (sleeps, blocking calls).
    pub voluntary_switches: u64,
    /// Involuntary context switches (preempted).
    pub involuntary_switches: u64,
}

impl ThreadUsage {
    /// The calling thread's, now.
    pub fn now() -> Self {
        // SAFETY: getrusage writes into the rusage we own.
        let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
        unsafe { libc::getrusage(libc::RUSAGE_THREAD, &mut ru) };
        ThreadUsage {
            minor_faults: ru.ru_minflt as u64,
            major_faults: ru.ru_majflt as u64,
            voluntary_switches: ru.ru_nvcsw as u64,
            involuntary_switches: ru.ru_nivcsw as u64,
        }
    }

    /// What happened between `earlier` and `self`.
    pub fn since(&self, earlier: &ThreadUsage) -> ThreadUsage {
        ThreadUsage {
            minor_faults: self.minor_faults.saturating_sub(earlier.minor_faults),
            major_faults: self.major_faults.saturating_sub(earlier.major_faults),
            voluntary_switches: self
                .voluntary_switches
                .saturating_sub(earlier.voluntary_switches),
            involuntary_switches: self
                .involuntary_switches
                .saturating_sub(earlier.involuntary_switches),
        }
    }
}

/// Restricts the calling thread (and the threads it creates later, which inherit its mask)
/// to every online CPU but `cpu`: the process's other threads kept off the real-time thread's
/// CPU. `Err` says why not (one CPU only, or refused).
pub fn avoid_cpu(cpu: usize) -> Result<(), String> {
    // SAFETY: sysconf takes a constant.
    let online = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
    let online = usize::try_from(online)
        .unwrap_or(0)
        .min(libc::CPU_SETSIZE as usize);
    if online < 2 || cpu >= online {
        return Err(format!(
            "keeping the other threads off CPU {cpu}: {online} CPU(s) online, nowhere else to \
             run them"
        ));
    }
    // SAFETY: cpu_set_t is plain data, zero-initialised then set through the libc macros.
    let r = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for c in (0..online).filter(|&c| c != cpu) {
            libc::CPU_SET(c, &mut set);
        }
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    if r == 0 {
        Ok(())
    } else {
        Err(format!(
            "keeping the other threads off CPU {cpu} refused: {}",
            std::io::Error::last_os_error()
        ))
    }
}

/// Time the hypervisor ran something else while each CPU had work (`steal` in `/proc/stat`),
/// ns per CPU in CPU order; empty where the kernel does not say.
pub fn steal_ns_per_cpu() -> Vec<u64> {
    // SAFETY: sysconf takes a constant.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as u64;
    std::fs::read_to_string("/proc/stat")
        .map(|s| {
            s.lines()
                .filter(|l| l.starts_with("cpu") && !l.starts_with("cpu "))
                .filter_map(|l| l.split_whitespace().nth(8)?.parse::<u64>().ok())
                .map(|ticks| ticks * 1_000_000_000 / hz)
                .collect()
        })
        .unwrap_or_default()
}

/// Process CPU time (user + system), ns, from getrusage.
pub fn process_cpu_ns() -> u64 {
    // SAFETY: getrusage writes into the rusage we own.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) };
    let us = |t: libc::timeval| t.tv_sec as u64 * 1_000_000 + t.tv_usec as u64;
    (us(ru.ru_utime) + us(ru.ru_stime)) * 1000
}

/// Resident set size, bytes, from /proc/self/statm (0 if unavailable).
pub fn rss_bytes() -> u64 {
    let pages = std::fs::read_to_string("/proc/self/statm")
        .ok()
        .and_then(|s| {
            s.split_whitespace()
                .nth(1)
                .and_then(|v| v.parse::<u64>().ok())
        })
        .unwrap_or(0);
    // SAFETY: sysconf takes a constant.
    let page = unsafe { libc::sysconf(libc::_SC_PAGESIZE) };
    pages * page.max(0) as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clocks_advance_and_sleep_reaches_the_deadline() {
        let a = monotonic_ns();
        sleep_until(a + 2_000_000);
        let b = monotonic_ns();
        assert!(b >= a + 2_000_000);
        assert!(thread_cpu_ns() > 0);
        assert!(rss_bytes() > 0);
    }

    #[test]
    fn refusals_are_reported_not_fatal() {
        // CPU 1000 does not exist here (the kernel says no); 100000 is beyond the CPU set.
        for cpu in [1000, 100_000] {
            let g = apply_to_current_thread(0, Some(cpu), None);
            assert_eq!(g.cpu, None);
            assert!(
                g.refused[0].contains(&format!("CPU {cpu}")),
                "{:?}",
                g.refused
            );
        }
    }
}
