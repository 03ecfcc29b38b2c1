//! Zenoh's link threads raised to `SCHED_FIFO` in a process whose real-time link runs through
//! them: the loop on the I/O node and the node itself. They are the receive and transmit
//! runtimes' threads (`rx-*`, `tx-*`) and the connector's and acceptor's (`net-*`, `acc-*`):
//! a link's socket stays registered with the reactor of the runtime that connected or
//! accepted it, so each frame's arrival is seen by a `net` thread (the side that connected: the
//! loop) or an `acc` thread (the side that accepted: the node), which then wakes the receive
//! task. Left time-shared, that one hop waited behind the host's other work for up to 3.3 ms
//! (p99.9 1.1 ms) while the raised receive threads beside it waited at most 2.1 ms (p99.9
//! 0.36 ms; ftrace, 130 s of the I/O-node soak), and such waits summed to stale readings
//! (SAFETY row 64).
//! Zenoh makes its runtimes' threads itself and lazily, with the time-sharing policy, so they
//! are found by name in `/proc/self/task` and raised once each ([`LinkThreads`]: when the
//! service knows the link is up, and by a task every 10 ms until a receive and a transmit
//! thread are there (for at most 5 s), then every second).

use std::collections::BTreeSet;

pub use bws_hardware::rt::{fifo_priority, set_fifo};

/// The name prefixes of Zenoh's link threads (zenoh 1.x: `rx-0`, `rx-1`, `tx-0`, `net-0`,
/// `acc-0`): the receive and transmit runtimes first (a pass is complete once both are seen),
/// then the connector's and the acceptor's, whose reactors watch the links' sockets.
pub const LINK_THREAD_PREFIXES: [&str; 4] = ["rx-", "tx-", "net-", "acc-"];

/// The threads of this process whose name starts with one of `prefixes`: (thread id, name).
pub fn threads_named(prefixes: &[&str]) -> Vec<(i32, String)> {
    let Ok(dir) = std::fs::read_dir("/proc/self/task") else {
        return Vec::new();
    };
    let mut out: Vec<(i32, String)> = dir
        .filter_map(|e| {
            let e = e.ok()?;
            let tid: i32 = e.file_name().to_str()?.parse().ok()?;
            let name = std::fs::read_to_string(e.path().join("comm")).ok()?;
            let name = name.trim_end().to_string();
            prefixes
                .iter()
                .any(|p| name.starts_with(p))
                .then_some((tid, name))
        })
        .collect();
    out.sort();
    out
}

/// The threads named by `prefixes` not yet in `seen`, each raised to `priority` (and added to
/// `seen`): what was raised (`Ok(name)`) and what was refused (`Err`, naming the thread).
pub fn raise_new(
    prefixes: &[&str],
    priority: i32,
    seen: &mut BTreeSet<i32>,
) -> Vec<Result<String, String>> {
    threads_named(prefixes)
        .into_iter()
        .filter(|(tid, _)| seen.insert(*tid))
        .map(|(tid, name)| {
            set_fifo(tid, priority).map(|()| name.clone()).map_err(|e| {
                format!("SCHED_FIFO {priority} for thread {name} ({tid}) refused: {e}")
            })
        })
        .collect()
}

/// How long [`LinkThreads::run`] passes every 10 ms while a receive or transmit thread is
/// still missing.
pub const FAST_PASSES_FOR: std::time::Duration = std::time::Duration::from_secs(5);

/// Zenoh's link threads of this process kept at `SCHED_FIFO` `priority`: each [`pass`]
/// raises the ones made since the last (each thread once); `who` names the service in the
/// log: each raise at debug level, the first refusal as a warning (the link runs on, at the
/// time-sharing policy). Priority 0 does nothing.
///
/// [`pass`]: LinkThreads::pass
#[derive(Debug)]
pub struct LinkThreads {
    priority: i32,
    who: &'static str,
    seen: BTreeSet<i32>,
    warned: bool,
    /// Of the receive and the transmit prefix ([`LINK_THREAD_PREFIXES`]' first two), whether
    /// a thread of it was raised (or refused).
    found: [bool; 2],
}

impl LinkThreads {
    /// Nothing raised yet.
    pub fn new(priority: i32, who: &'static str) -> Self {
        LinkThreads {
            priority,
            who,
            seen: BTreeSet::new(),
            warned: false,
            found: [false; 2],
        }
    }

    /// Raises the link threads made since the last pass; returns how many it raised.
    pub fn pass(&mut self) -> usize {
        if self.priority <= 0 {
            return 0;
        }
        let (who, priority) = (self.who, self.priority);
        let mut raised = 0;
        for r in raise_new(&LINK_THREAD_PREFIXES, priority, &mut self.seen) {
            let name = match &r {
                Ok(n) | Err(n) => n.as_str(),
            };
            for (found, p) in self.found.iter_mut().zip(LINK_THREAD_PREFIXES) {
                *found |= name.starts_with(p);
            }
            match r {
                Ok(name) => {
                    raised += 1;
                    tracing::debug!("{who}: Zenoh thread {name} at SCHED_FIFO {priority}");
                }
                Err(e) if !self.warned => {
                    self.warned = true;
                    tracing::warn!(
                        "{who}: {e}: the I/O link's threads stay time-shared and may wait \
                         behind the host's other work (io.link_fifo_priority)"
                    );
                }
                Err(_) => {}
            }
        }
        raised
    }

    /// Whether a receive and a transmit thread have both been seen (Zenoh makes its runtimes'
    /// threads when it first needs them: when the first link comes up, the busiest moment of a
    /// start). The connector's and acceptor's threads exist before any link does (a link is
    /// connected or accepted on them first).
    pub fn complete(&self) -> bool {
        self.found.iter().all(|f| *f)
    }

    /// Passes for as long as the task runs: every 10 ms until [`complete`](Self::complete)
    /// (for at most [`FAST_PASSES_FOR`]), then once a second.
    pub async fn run(mut self) {
        if self.priority <= 0 {
            return;
        }
        // A link comes up within a start's first seconds; a node still waiting for its loop
        // after them is looked at once a second, not 100 times.
        let fast_until = tokio::time::Instant::now() + FAST_PASSES_FOR;
        while !self.complete() && tokio::time::Instant::now() < fast_until {
            self.pass();
            tokio::time::sleep(std::time::Duration::from_millis(10)).await;
        }
        let mut tick = tokio::time::interval(std::time::Duration::from_secs(1));
        loop {
            tick.tick().await;
            self.pass();
        }
    }
}

#[cfg(test)]
#[allow(unsafe_code)]
mod tests {
    use super::*;

    #[test]
    fn a_named_thread_is_found_raised_once_and_reported() {
        let (tx, rx) = std::sync::mpsc::channel();
        let (stop_tx, stop_rx) = std::sync::mpsc::channel::<()>();
        let t = std::thread::Builder::new()
            .name("bwstest-rx-7".into())
            .spawn(move || {
                // SAFETY: gettid takes nothing.
                tx.send(unsafe { libc::gettid() }).expect("send");
                let _ = stop_rx.recv();
            })
            .expect("spawn");
        let tid = rx.recv().expect("tid");
        assert_eq!(
            threads_named(&["bwstest-rx-"]),
            vec![(tid, "bwstest-rx-7".to_string())]
        );
        assert!(threads_named(&["bwstest-none-"]).is_empty());
        assert_eq!(fifo_priority(tid), None, "a new thread is time-shared");
        let mut seen = BTreeSet::new();
        let first = raise_new(&["bwstest-rx-"], 3, &mut seen);
        assert_eq!(first.len(), 1);
        match &first[0] {
            Ok(name) => {
                assert_eq!(name, "bwstest-rx-7");
                assert_eq!(fifo_priority(tid), Some(3));
            }
            // Without root or CAP_SYS_NICE: refused, and the refusal names the thread.
            Err(e) => {
                assert!(
                    e.contains("bwstest-rx-7") && e.contains(&tid.to_string()),
                    "{e}"
                );
                assert_eq!(fifo_priority(tid), None);
            }
        }
        assert!(
            raise_new(&["bwstest-rx-"], 3, &mut seen).is_empty(),
            "each thread once"
        );
        stop_tx.send(()).expect("stop");
        t.join().expect("join");
        assert!(
            threads_named(&["bwstest-rx-"]).is_empty(),
            "gone when it ends"
        );
    }

    #[test]
    fn a_pass_raises_the_link_threads_and_completes_with_a_receive_and_a_transmit_one() {
        let (stop_tx, stop_rx) = std::sync::mpsc::channel::<()>();
        let stop_rx = std::sync::Arc::new(std::sync::Mutex::new(stop_rx));
        // Returns once the thread runs: a thread's name is set by the thread itself, as it
        // starts, so a pass right after `spawn` may not see it yet.
        let spawn = |name: &str| {
            let rx = stop_rx.clone();
            let (started_tx, started_rx) = std::sync::mpsc::channel();
            let t = std::thread::Builder::new()
                .name(name.into())
                .spawn(move || {
                    started_tx.send(()).expect("started");
                    let _ = rx.lock().expect("lock").recv();
                })
                .expect("spawn");
            started_rx.recv().expect("started");
            t
        };
        let mut off = LinkThreads::new(0, "test");
        let rx = spawn("rx-9");
        assert_eq!(off.pass(), 0, "priority 0 raises nothing");
        let mut t = LinkThreads::new(2, "test");
        t.pass();
        assert!(!t.complete(), "no transmit thread yet");
        let tx = spawn("tx-9");
        t.pass();
        assert!(t.complete());
        assert_eq!(t.pass(), 0, "each thread once");
        // The threads whose reactors watch the links' sockets are raised too; a thread whose
        // name merely contains a prefix is not.
        let net = spawn("net-9");
        let acc = spawn("acc-9");
        let other = spawn("my-rx-9");
        assert_eq!(t.pass(), 2, "net-9 and acc-9");
        // As root (or with CAP_SYS_NICE) they run at the priority.
        if let Ok(()) = set_fifo(threads_named(&["rx-9"])[0].0, 2) {
            for (tid, name) in threads_named(&["rx-9", "tx-9", "net-9", "acc-9"]) {
                assert_eq!(fifo_priority(tid), Some(2), "{name}");
            }
            let (tid, _) = threads_named(&["my-rx-9"])[0];
            assert_eq!(fifo_priority(tid), None, "not a link thread");
        }
        drop(stop_tx);
        for t in [rx, tx, net, acc, other] {
            t.join().expect("join");
        }
    }

    #[test]
    fn a_refused_priority_names_the_reason() {
        // Priority 100 is beyond SCHED_FIFO's range for anyone.
        // SAFETY: gettid takes nothing.
        let e = set_fifo(unsafe { libc::gettid() }, 100).expect_err("priority 100");
        assert!(e.contains("Invalid argument"), "{e}");
    }
}
