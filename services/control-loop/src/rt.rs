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

/// Locks current and future memory (process-wide). Returns the refusal if any.
pub fn lock_memory() -> Result<(), String> {
    // SAFETY: mlockall takes flags only.
    let r = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if r == 0 {
        Ok(())
    } else {
        Err(format!(
            "mlockall refused: {}",
            std::io::Error::last_os_error()
        ))
    }
}

/// Applies the requests to the calling thread and reports what was granted.
pub fn apply_to_current_thread(
    fifo_priority: i32,
    cpu: Option<usize>,
    memory_locked: Option<Result<(), String>>,
) -> RtGrant {
    let mut g = RtGrant::default();
    if fifo_priority > 0 {
        let param = libc::sched_param {
            sched_priority: fifo_priority,
        };
        // SAFETY: pid 0 is the calling thread; param lives across the call.
        let r = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        if r == 0 {
            g.fifo_priority = fifo_priority;
        } else {
            g.refused.push(format!(
                "SCHED_FIFO priority {fifo_priority} refused: {}",
                std::io::Error::last_os_error()
            ));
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
