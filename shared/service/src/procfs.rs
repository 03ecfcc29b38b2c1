//! A process's resource figures from Linux's `/proc`: resident memory, open files and CPU
//! time, for the soak's watcher and the benchmarks (any process, by id). `None` when the
//! process is gone or the file does not parse. And the allocator's hygiene: [`bound_arenas`],
//! which every service's [`crate::main`] calls first, [`release_free_memory`], for a
//! service that has just freed a large part of its heap, [`reserve_heap`], for one that locks
//! its memory, and [`heap`], what the allocator
//! holds, which every service logs every five minutes ([`report_heap`]).

/// Resident set size of process `pid`, bytes (`VmRSS` of `/proc/<pid>/status`).
pub fn rss_bytes(pid: u32) -> Option<u64> {
    status_kb(
        &std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?,
        "VmRSS:",
    )
    .map(|kb| kb * 1024)
}

/// The resident set of process `pid` by kind, bytes: anonymous (heap, stacks, anonymous
/// mappings: what a leak grows) and file-backed (the program's and its libraries' pages,
/// read in as their code first runs), `RssAnon` and `RssFile` of `/proc/<pid>/status`
/// (Linux 4.5+). `None` when the process is gone or the kernel has no such fields.
pub fn rss_split_bytes(pid: u32) -> Option<(u64, u64)> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    Some((
        status_kb(&status, "RssAnon:")? * 1024,
        status_kb(&status, "RssFile:")? * 1024,
    ))
}

/// The value of the `key` line (`"VmRSS:"`) of a `/proc/<pid>/status` text, kB.
fn status_kb(status: &str, key: &str) -> Option<u64> {
    status
        .lines()
        .find_map(|l| l.strip_prefix(key))?
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()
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

/// Heap each of the allocator's arenas is given at start-up by [`reserve_heap`], bytes: the
/// I/O node's heaps together reach about 2.3 MB mapped (1.6 MB main, 0.7 MB the other arena).
pub const HEAP_RESERVE_BYTES: usize = 4 << 20;

/// Makes the allocator's heaps resident up to `bytes` each at once, and keeps them, for a
/// process that locks its memory (the I/O node: `MCL_ONFAULT` locks each page when it is
/// first touched; the loop does not call it, see below). Without it a heap page is faulted in the first time an allocation lands
/// on it, by whichever thread (a minor fault in a link thread's latency), and resident memory
/// climbs to the heaps' high-water mark as rarer work first runs: the I/O node's went 18.1 →
/// 19.9 MB over the hour of 2026-12-22 while its heap in use stayed at 1.7-2.0 MB, and its
/// smaps (2026-12-22, 04:05) put the growth in the main heap (756 → 1 396 kB resident of
/// 1 608 kB mapped in its first 15 minutes) and the other arena (228 → 376 kB), a few kB in
/// thread stacks. This is the real-time recipe (touch the heap, then keep it): the calling
/// thread (the main thread: the main heap; another: its arena) and [`ARENAS`] new threads,
/// one after another (between them, every arena), each allocate `bytes` in 64 KiB blocks
/// (below the mmap threshold, so from the heap), write every page and free them. `M_TOP_PAD`
/// = `bytes` keeps that much free at a heap's top when it is trimmed, and `M_TRIM_THRESHOLD`
/// = 2 × `bytes` trims only beyond. Call before the other threads start; returns whether the
/// allocator took the settings (false off glibc, where it does nothing).
///
/// Setting `M_TRIM_THRESHOLD` turns off glibc's dynamic mmap threshold: a block over 128 KiB
/// that does not fit a heap's top is mapped on its own for as long as it lives. In the loop
/// (which called this in the I/O-node run of 2026-12-22, 05:19) some lives then kept a
/// 2.66 MB block mapped and others not, and its RSS at one minute of age went 24.0-27.8 MB
/// across its lives (+2.67 MB/h at equal age, against -0.56 without): the loop is left
/// without the reserve until that block is known.
#[allow(unsafe_code)]
pub fn reserve_heap(bytes: usize) -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        let Ok(pad) = i32::try_from(bytes) else {
            return false;
        };
        let Some(threshold) = pad.checked_mul(2) else {
            return false;
        };
        // SAFETY: mallopt only sets allocator parameters, under the allocator's lock.
        let set = unsafe {
            libc::mallopt(libc::M_TOP_PAD, pad) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, threshold) == 1
        };
        if !set {
            return false;
        }
        touch_heap(bytes);
        // A new thread takes an arena that no live thread holds, or makes one while fewer
        // than ARENAS exist, or else the next in turn: ARENAS new threads, one after another,
        // reach every arena. (One thread alone did not: the I/O node's second arena was made
        // before, by a thread still alive, and the helper took the main heap in turn.)
        for _ in 0..ARENAS {
            let _ = std::thread::Builder::new()
                .name("heap-reserve".into())
                .spawn(move || touch_heap(bytes))
                .map(|t| t.join());
        }
        true
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        let _ = bytes;
        false
    }
}

/// Allocates `bytes` in 64 KiB blocks from this thread's arena, writes every byte, frees them.
fn touch_heap(bytes: usize) {
    const BLOCK: usize = 64 << 10;
    // black_box: an optimized build may remove an allocation nothing reads back.
    let blocks: Vec<Vec<u8>> = std::hint::black_box(
        (0..bytes.div_ceil(BLOCK))
            .map(|_| vec![1u8; BLOCK])
            .collect(),
    );
    drop(blocks);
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

/// What the allocator holds ([`heap`]): how resident memory splits between blocks in use and
/// free space the allocator keeps (which a process that locks its memory, as the loop does,
/// cannot give back: the kernel refuses `MADV_DONTNEED` on locked pages).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Heap {
    /// Bytes in blocks in use, heaps and mmapped blocks together.
    pub in_use_bytes: u64,
    /// Bytes free inside the allocator's heaps.
    pub free_bytes: u64,
    /// Of the bytes in use, those in blocks mapped on their own (`mmap`, returned when freed).
    pub mmapped_bytes: u64,
}

/// This process's allocator figures (glibc's `mallinfo2`); `None` off glibc. It takes the
/// allocator's locks: not for a real-time thread.
#[allow(unsafe_code)]
pub fn heap() -> Option<Heap> {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: mallinfo2 only reads the allocator's counters, under its locks.
        let m = unsafe { libc::mallinfo2() };
        Some(Heap {
            in_use_bytes: (m.uordblks + m.hblkhd) as u64,
            free_bytes: m.fordblks as u64,
            mmapped_bytes: m.hblkhd as u64,
        })
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        None
    }
}

/// How often [`report_heap`] logs, s, unless `$BWS_HEAP_REPORT_S` says otherwise (a whole
/// number of seconds, at least 1; 0 turns the report off).
pub const HEAP_REPORT_S: u64 = 300;

/// Logs this process's resident memory and [`heap`] every [`HEAP_REPORT_S`] from a thread of
/// its own (`heap-report`): over hours, growth in use is a leak, growth in free space only the
/// allocator's high-water mark. Every service's [`crate::main`] starts it.
pub fn report_heap(service: &str) {
    let period = match std::env::var("BWS_HEAP_REPORT_S") {
        Err(_) => HEAP_REPORT_S,
        Ok(v) => match v.trim().parse::<u64>() {
            Ok(0) => return,
            Ok(s) => s,
            Err(_) => {
                tracing::warn!(
                    "{service}: BWS_HEAP_REPORT_S = {v:?} is not a whole number of seconds: \
                     reporting memory every {HEAP_REPORT_S} s"
                );
                HEAP_REPORT_S
            }
        },
    };
    let service = service.to_string();
    let _ = std::thread::Builder::new()
        .name("heap-report".into())
        .spawn(move || loop {
            std::thread::sleep(std::time::Duration::from_secs(period));
            // Started before a loop keeps its other threads off its CPU (`loop.cpu_affinity`,
            // set on the main thread and inherited by threads made after): take the main
            // thread's CPUs before running.
            follow_main_thread_cpus();
            let rss = rss_bytes(std::process::id()).unwrap_or(0);
            match heap() {
                Some(h) => tracing::info!(
                    "{service}: memory: {} kB resident; heap {} kB in use ({} kB of it \
                     mmapped), {} kB free",
                    rss / 1024,
                    h.in_use_bytes / 1024,
                    h.mmapped_bytes / 1024,
                    h.free_bytes / 1024
                ),
                None => tracing::info!("{service}: memory: {} kB resident", rss / 1024),
            }
        });
}

/// Moves the calling thread onto the CPUs the process's main thread may run on.
#[allow(unsafe_code)]
fn follow_main_thread_cpus() {
    #[cfg(target_os = "linux")]
    // SAFETY: cpu_set_t is plain data, filled by the kernel for the main thread (the process
    // id is its thread id) and handed back for this one.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        let size = std::mem::size_of::<libc::cpu_set_t>();
        if libc::sched_getaffinity(std::process::id() as libc::pid_t, size, &mut set) == 0 {
            libc::sched_setaffinity(0, size, &set);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The tests that measure this process's memory run one at a time (the harness runs tests
    /// on threads of one process).
    static MEMORY: std::sync::Mutex<()> = std::sync::Mutex::new(());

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
        // Anonymous, file-backed and shared memory make up the resident set (one reading).
        let (anon, file) = rss_split_bytes(me).expect("RssAnon, RssFile");
        assert!(anon > 0 && file > 0, "{anon} {file}");
        let st = std::fs::read_to_string("/proc/self/status").expect("status");
        let kb = |k: &str| status_kb(&st, k).expect(k);
        assert_eq!(
            kb("RssAnon:") + kb("RssFile:") + kb("RssShmem:"),
            kb("VmRSS:")
        );
        assert_eq!(rss_split_bytes(u32::MAX), None);
        assert_eq!(
            status_kb("VmRSS:\t  1234 kB\nRssAnon:\t 56 kB\n", "RssAnon:"),
            Some(56)
        );
        assert_eq!(status_kb("VmRSS:\t  1234 kB\n", "RssFile:"), None);
        assert_eq!(open_files(u32::MAX), None);
        assert_eq!(cpu_seconds(u32::MAX), None);
    }

    /// The test that runs [`reserved_heap_in_a_fresh_process`] in a child of its own.
    const RESERVE_TEST: &str =
        "procfs::tests::a_reserved_heap_is_resident_and_later_blocks_land_in_it";

    #[test]
    fn a_reserved_heap_is_resident_and_later_blocks_land_in_it() {
        if std::env::var_os("BWS_RESERVE_HEAP_CHILD").is_some() {
            return reserved_heap_in_a_fresh_process();
        }
        if heap().is_none() {
            assert!(!reserve_heap(1 << 20), "off glibc it does nothing");
            return;
        }
        // The allocator's settings are process-wide and the other tests' freed memory would
        // blur the figures: the same test binary, this test alone, on one thread.
        let exe = std::env::current_exe().expect("the test binary");
        let out = std::process::Command::new(exe)
            .args([RESERVE_TEST, "--exact", "--test-threads=1", "--nocapture"])
            .env("BWS_RESERVE_HEAP_CHILD", "1")
            .output()
            .expect("the test binary runs");
        let said = format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(out.status.success(), "{said}");
        assert!(said.contains("1 passed"), "{said}");
    }

    fn reserved_heap_in_a_fresh_process() {
        let me = std::process::id();
        let rss = || rss_bytes(me).expect("rss") as i64;
        // black_box: an optimized build may remove an allocation nothing reads back.
        let blocks = |n: usize| -> Vec<Vec<u8>> {
            std::hint::black_box((0..n).map(|_| vec![2u8; 64 << 10]).collect())
        };
        // Without a reserve, 8 MiB of blocks are 8 MiB of new resident pages.
        let r0 = rss();
        let b = blocks(128);
        let grown = rss() - r0;
        drop(b);
        assert!(
            grown >= 6 << 20,
            "8 MiB of blocks added {} kB",
            grown / 1024
        );
        // Reserved: 16 MiB written, freed and kept...
        assert!(reserve_heap(16 << 20));
        let h = heap().expect("heap");
        assert!(h.free_bytes >= 16 << 20, "{h:?}");
        // ...so the same blocks land in pages already resident.
        let r1 = rss();
        let b = blocks(128);
        let grown = rss() - r1;
        assert!(b.iter().all(|b| b[0] == 2));
        drop(b);
        assert!(grown < 1 << 20, "8 MiB of blocks added {} kB", grown / 1024);
        // Too large for the allocator's settings: refused.
        assert!(!reserve_heap(usize::MAX));
        println!("reserved heap: 8 MiB of blocks added {} kB", grown / 1024);
    }

    #[test]
    fn the_heap_counts_blocks_in_use_and_frees_them() {
        let _one = MEMORY.lock().unwrap_or_else(|e| e.into_inner());
        // Figures on glibc, none elsewhere.
        assert_eq!(
            heap().is_some(),
            cfg!(all(target_os = "linux", target_env = "gnu"))
        );
        let Some(before) = heap() else {
            return;
        };
        // 8 MiB in 1 KiB blocks (from the heaps, not mmapped); other test threads allocate
        // too, but not 8 MiB and back within this test.
        // black_box: an optimized build may remove an allocation nothing reads back.
        let blocks: Vec<Vec<u8>> =
            std::hint::black_box((0..8192).map(|_| vec![1u8; 1024]).collect());
        let full = heap().expect("heap");
        assert!(
            full.in_use_bytes >= before.in_use_bytes + (8 << 20) - (1 << 20),
            "{before:?} -> {full:?}"
        );
        assert!(blocks.iter().all(|b| b[0] == 1));
        drop(blocks);
        let after = heap().expect("heap");
        assert!(
            after.in_use_bytes + (7 << 20) <= full.in_use_bytes,
            "{full:?} -> {after:?}"
        );
        // One block of 64 MiB is mapped on its own.
        let big = std::hint::black_box(vec![1u8; 64 << 20]);
        let mapped = heap().expect("heap");
        assert!(
            mapped.mmapped_bytes >= after.mmapped_bytes + (64 << 20),
            "{after:?} -> {mapped:?}"
        );
        assert_eq!(big[big.len() - 1], 1);
    }

    #[test]
    fn freed_memory_goes_back_to_the_kernel() {
        let _one = MEMORY.lock().unwrap_or_else(|e| e.into_inner());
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
