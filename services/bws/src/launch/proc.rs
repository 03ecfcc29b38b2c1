//! One child service of `bws up`: started in its own process group (only the launcher sees a
//! terminal's Ctrl-C; a dead launcher's children get SIGTERM), waited for until its ready line,
//! its stderr kept in a tail for failure reports, signalled and reaped.

use anyhow::{bail, Context, Result};
use serde_json::Value;
use std::collections::VecDeque;
use std::io::BufRead;
use std::process::{Child, Command, Stdio};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};

/// Lines of a child's standard error kept for failure reports.
const TAIL: usize = 20;

/// One running service.
pub struct Proc {
    /// Short name (`control-loop`, `supervisor`, `viewer`).
    pub name: &'static str,
    child: Child,
    /// Its ready line.
    pub ready: Value,
    tail: Arc<Mutex<VecDeque<String>>>,
    events: Arc<Mutex<Vec<Value>>>,
    /// Set by the stdout reader at end of file: every line the process printed is in `events`.
    stdout_done: Arc<std::sync::atomic::AtomicBool>,
    exited: Option<std::process::ExitStatus>,
}

impl Proc {
    pub fn start(
        name: &'static str,
        exe: &std::path::Path,
        args: &[String],
        timeout: Duration,
        quiet: bool,
    ) -> Result<Proc> {
        let mut cmd = Command::new(exe);
        cmd.args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        isolate(&mut cmd);
        let mut child = cmd
            .spawn()
            .with_context(|| format!("starting {}", exe.display()))?;
        let tail = Arc::new(Mutex::new(VecDeque::with_capacity(TAIL)));
        let events = Arc::new(Mutex::new(Vec::new()));
        let (err, out) = (child.stderr.take(), child.stdout.take());
        let t = tail.clone();
        std::thread::spawn(move || {
            let Some(err) = err else { return };
            for line in std::io::BufReader::new(err).lines().map_while(Result::ok) {
                if !quiet {
                    eprintln!("[{name}] {line}");
                }
                if let Ok(mut q) = t.lock() {
                    if q.len() == TAIL {
                        q.pop_front();
                    }
                    q.push_back(line);
                }
            }
        });
        let (tx, rx) = mpsc::channel();
        let ev = events.clone();
        let stdout_done = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let done = stdout_done.clone();
        std::thread::spawn(move || {
            let _mark = DoneOnDrop(done);
            let Some(out) = out else { return };
            for line in std::io::BufReader::new(out).lines().map_while(Result::ok) {
                if let Ok(v) = serde_json::from_str::<Value>(&line) {
                    if v["event"] == "ready" {
                        let _ = tx.send(v.clone());
                    }
                    if let Ok(mut e) = ev.lock() {
                        e.push(v);
                    }
                }
            }
        });
        let mut p = Proc {
            name,
            child,
            ready: Value::Null,
            tail,
            events,
            stdout_done,
            exited: None,
        };
        let deadline = Instant::now() + timeout;
        loop {
            match rx.recv_timeout(Duration::from_millis(50)) {
                Ok(v) => {
                    p.ready = v;
                    return Ok(p);
                }
                Err(mpsc::RecvTimeoutError::Timeout) if Instant::now() < deadline => {
                    if let Some(why) = p.failed() {
                        bail!("{why}");
                    }
                }
                Err(_) => {
                    if let Some(why) = p.failed() {
                        bail!("{why}");
                    }
                    p.kill();
                    bail!(
                        "{name} was not ready within {:.0} s; its last lines:\n{}",
                        timeout.as_secs_f64(),
                        p.tail_text()
                    );
                }
            }
        }
    }

    fn tail_text(&self) -> String {
        self.tail
            .lock()
            .map(|q| q.iter().cloned().collect::<Vec<_>>().join("\n"))
            .unwrap_or_default()
    }

    /// The JSON lines it printed on stdout. Once the process has exited, it waits (up to 2 s)
    /// for the reader to reach the end of the pipe, so that the last line (a closing report)
    /// is there: the exit is seen before the pipe is drained.
    pub fn events(&self) -> Vec<Value> {
        if self.exited.is_some() {
            let deadline = Instant::now() + Duration::from_secs(2);
            while !self.stdout_done.load(std::sync::atomic::Ordering::Acquire)
                && Instant::now() < deadline
            {
                std::thread::sleep(Duration::from_millis(5));
            }
        }
        self.events.lock().map(|e| e.clone()).unwrap_or_default()
    }

    /// `Some(report)` if the process has exited (unexpectedly, when called while running).
    pub fn failed(&mut self) -> Option<String> {
        if self.exited.is_none() {
            self.exited = self.child.try_wait().ok().flatten();
        }
        let st = self.exited?;
        // Give the reader threads a moment to collect the last lines of a dying process.
        std::thread::sleep(Duration::from_millis(50));
        Some(format!(
            "{} exited ({}); its last lines:\n{}",
            self.name,
            describe(st),
            self.tail_text()
        ))
    }

    fn signal(&self, sig: i32) {
        send_signal(self.child.id(), sig);
    }

    /// SIGKILL and reap.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        self.exited = self.child.wait().ok();
    }

    /// Its process id while it runs.
    pub fn pid(&self) -> Option<u32> {
        self.exited.is_none().then(|| self.child.id())
    }

    /// SIGTERM, then SIGKILL after `grace`; returns how it ended.
    pub fn stop(&mut self, grace: Duration) -> String {
        if let Some(st) = self.exited {
            return format!("had exited ({})", describe(st));
        }
        self.signal(libc::SIGTERM);
        let deadline = Instant::now() + grace;
        while Instant::now() < deadline {
            if let Ok(Some(st)) = self.child.try_wait() {
                self.exited = Some(st);
                return format!("stopped ({})", describe(st));
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        self.kill();
        format!("killed after {:.0} s without exiting", grace.as_secs_f64())
    }
}

/// Sets its flag when dropped (the end of the reader thread, however it ends).
struct DoneOnDrop(Arc<std::sync::atomic::AtomicBool>);

impl Drop for DoneOnDrop {
    fn drop(&mut self) {
        self.0.store(true, std::sync::atomic::Ordering::Release);
    }
}

fn describe(st: std::process::ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (st.code(), st.signal()) {
        (Some(c), _) => format!("exit status {c}"),
        (None, Some(s)) => format!("killed by signal {s}"),
        _ => "unknown status".into(),
    }
}

/// Puts a child in its own process group, so that a terminal's Ctrl-C (sent to the whole
/// foreground group) reaches only `bws`, which then unloads and stops the services in order;
/// and asks the kernel to send the child SIGTERM if `bws` itself dies, so no service outlives
/// its launcher unnoticed.
#[allow(unsafe_code)]
fn isolate(cmd: &mut Command) {
    use std::os::unix::process::CommandExt;
    cmd.process_group(0);
    // SAFETY: the closure runs in the forked child before exec and only calls prctl(2), which
    // is async-signal-safe and allocates nothing.
    unsafe {
        cmd.pre_exec(|| {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM, 0, 0, 0) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
}

/// Sends `sig` to process `pid` (one of our own children).
#[allow(unsafe_code)]
fn send_signal(pid: u32, sig: i32) {
    let Ok(pid) = libc::pid_t::try_from(pid) else {
        return;
    };
    // SAFETY: kill(2) takes plain integers and touches no memory of ours; `pid` is a child
    // we spawned and have not yet reaped, so it cannot name another process.
    unsafe {
        libc::kill(pid, sig);
    }
}
