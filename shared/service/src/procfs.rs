//! A process's resource figures from Linux's `/proc`: resident memory, open files and CPU
//! time, for the soak's watcher and the benchmarks (any process, by id). `None` when the
//! process is gone or the file does not parse. And the allocator's hygiene: [`bound_arenas`],
//! which every service's [`crate::main`] calls first, and [`release_free_memory`], for a
//! service that has just freed a large part of its heap.

/// Resident set size of process `pid`, bytes (`VmRSS` of `/proc/<pid>/status`).
pub fn rss_bytes(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let kb: u64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))?
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()?;
    Some(kb * 1024)
}

/// Open file descriptors of process `pid` (entries of `/proc/<pid>/fd`).
pub fn open_files(pid: u32) -> Option<u64> {
    Some(std::fs::read_dir(format!("/proc/{pid}/fd")).ok()?.count() as u64)
}

/// CPU time process `pid` has used, user and system, s (`/proc/<pid>/stat` fields 14 and
/// 15, in clock ticks of 1/100 s: `sysconf(_SC_CLK_TCK)` on Linux).
pub fn cpu_seconds(pid: u32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // After the command's closing parenthesis (the command may hold spaces and parentheses):
    // the state is field 3, utime 14, stime 15.
    let (_, rest) = stat.rsplit_once(')')?;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

/// The allocator arenas a service's threads share ([`bound_arenas`]).
pub const ARENAS: i32 = 2;

/// Bounds glibc's allocator to `n` arenas (`mallopt(M_ARENA_MAX)`; its default is eight per
/// CPU). A thread takes an arena when it first allocates, and keeps in it the high-water mark
/// of what it freed; Zenoh starts a thread for each new link (`rx-N`), so each reconnect of a
/// restarted peer could take one more: over a soak's first 28 minutes of supervisor and
/// viewer restarts the simulated loop went to 13 arenas and its resident memory grew 4 MB an
/// hour, the I/O node's likewise. Shared arenas reuse what any thread freed. The real-time
/// thread does not allocate per period, so it does not wait on their locks. Call before any
/// thread starts; returns whether the allocator took it (false off glibc).
#[allow(unsafe_code)]
pub fn bound_arenas(n: i32) -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets an allocator parameter, under the allocator's lock.
    unsafe {
        libc::mallopt(libc::M_ARENA_MAX, n) == 1
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        let _ = n;
        false
    }
}

/// Returns the allocator's free memory to the kernel (glibc's `malloc_trim(0)`, every arena):
/// glibc keeps what a thread freed in that thread's arena, so a service whose large, short-lived
/// buffers are freed by threads that come and go keeps growing its resident memory without
/// using it. A no-op elsewhere. It takes the allocator's locks: not for a real-time thread.
#[allow(unsafe_code)]
pub fn release_free_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only gives free pages of the allocator's own heaps back to the
    // kernel, under the allocator's locks; it touches no memory in use.
    unsafe {
        libc::malloc_trim(0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn glibc_takes_the_bound_on_its_arenas() {
        // The suite's own threads have their arenas already; the bound holds for new ones.
        assert_eq!(
            bound_arenas(ARENAS),
            cfg!(all(target_os = "linux", target_env = "gnu"))
        );
    }

    #[test]
    fn this_process_has_memory_files_and_cpu_time_and_a_gone_one_none() {
        let me = std::process::id();
        // Some work, so that the CPU time is not zero at the tick's resolution.
        let mut x = 0u64;
        for i in 0..50_000_000u64 {
            x = x.wrapping_mul(31).wrapping_add(i);
        }
        assert!(x != 1);
        assert!(rss_bytes(me).is_some_and(|b| b > 1 << 20));
        // stdin, stdout, stderr at least.
        assert!(open_files(me).is_some_and(|n| n >= 3));
        assert!(cpu_seconds(me).is_some_and(|s| s > 0.0));
        // Beyond pid_max (4194304 at most): no such process.
        assert_eq!(rss_bytes(u32::MAX), None);
        assert_eq!(open_files(u32::MAX), None);
        assert_eq!(cpu_seconds(u32::MAX), None);
    }

    #[test]
    fn freed_memory_goes_back_to_the_kernel() {
        let me = std::process::id();
        // 64 MiB in 4 KiB blocks (below the mmap threshold: from the heap), touched, then
        // all but the last freed: the heap's top cannot shrink past the one left.
        let mut blocks: Vec<Vec<u8>> = (0..16_384).map(|_| vec![1u8; 4096]).collect();
        let last = blocks.pop();
        let full = rss_bytes(me).expect("rss");
        drop(blocks);
        release_free_memory();
        let trimmed = rss_bytes(me).expect("rss");
        assert!(last.is_some_and(|b| b[0] == 1));
        assert!(
            trimmed + (32 << 20) < full,
            "{} MiB -> {} MiB",
            full >> 20,
            trimmed >> 20
        );
    }
}
