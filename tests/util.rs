//! Helpers for the system tests: find the built `bws` binaries and run them with a timeout.
//!
//! The binaries are those of the same cargo build as the test (`target/<profile>/`), found
//! from the test executable's own path, as ripgrep's tests do. `tests/run.sh` builds them
//! before running the tests.

pub mod console_rig;
pub mod fleet_rig;
pub mod rig;

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// What a test collects from one key: everything received so far, and the subscription that
/// keeps collecting as long as it lives.
pub type Collected<T> = (Arc<Mutex<Vec<T>>>, zenoh::pubsub::Subscriber<()>);

/// Collects what arrives on `key`: `take` turns each payload into entries of the shared list
/// (nothing for a payload it cannot read): for binary frames; versioned JSON messages go
/// through [`collect_messages`].
pub async fn collect<T: Send + 'static>(
    session: &zenoh::Session,
    key: String,
    take: impl Fn(&[u8], &mut Vec<T>) + Send + Sync + 'static,
) -> Collected<T> {
    let list = Arc::new(Mutex::new(Vec::new()));
    let l2 = list.clone();
    let sub = session
        .declare_subscriber(key.clone())
        .callback(move |s| take(&s.payload().to_bytes(), &mut l2.lock().expect("lock")))
        .await
        .unwrap_or_else(|e| panic!("subscribing to {key}: {e}"));
    (list, sub)
}

/// Collects the versioned messages of type `T` on `key`, decoded by the services' own
/// [`bws_bus::subscribe`] (what is not one is skipped): `take` turns each into entries.
pub async fn collect_messages<T, E>(
    session: &zenoh::Session,
    key: String,
    take: impl Fn(T, &mut Vec<E>) + Send + Sync + 'static,
) -> Collected<E>
where
    T: serde::de::DeserializeOwned + bws_messages::Versioned,
    E: Send + 'static,
{
    let list = Arc::new(Mutex::new(Vec::new()));
    let l2 = list.clone();
    let sub = bws_bus::subscribe(session, key.clone(), move |m: Result<T, String>| {
        if let Ok(m) = m {
            take(m, &mut l2.lock().expect("lock"));
        }
    })
    .await
    .unwrap_or_else(|e| panic!("subscribing to {key}: {e}"));
    (list, sub)
}

/// Every loop sample of `unit`, in arrival order (the batches flattened).
pub async fn collect_samples(
    session: &zenoh::Session,
    unit: &str,
) -> Collected<bws_messages::Sample> {
    collect_messages(
        session,
        bws_messages::keys::samples(unit),
        |b: bws_messages::SampleBatch, v| v.extend(b.samples),
    )
    .await
}

/// Every versioned message of type `T` on `key`, with its arrival time.
pub async fn collect_stamped<T>(session: &zenoh::Session, key: String) -> Collected<(Instant, T)>
where
    T: serde::de::DeserializeOwned + bws_messages::Versioned + Send + 'static,
{
    collect_messages(session, key, |m: T, v| v.push((Instant::now(), m))).await
}

/// Path of a workspace binary built by the same cargo invocation.
pub fn binary(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test>-<hash>  ->  target/<profile>/<name>
    let dir = exe
        .parent()
        .and_then(|d| d.parent())
        .expect("target directory");
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} not found: build the binaries of this test's profile first (cargo build \
         [--release] --workspace --bins), as tests/run.sh does",
        path.display()
    );
    path
}

/// Result of a finished command.
pub struct Run {
    /// Exit status code (None when killed by a signal).
    pub code: Option<i32>,
    /// Captured standard output.
    pub stdout: String,
    /// Captured standard error.
    pub stderr: String,
}

impl Run {
    /// Standard output parsed as JSON.
    pub fn json(&self) -> serde_json::Value {
        serde_json::from_str(&self.stdout).unwrap_or_else(|e| {
            panic!(
                "stdout is not JSON ({e}): {}\nstderr: {}",
                self.stdout, self.stderr
            )
        })
    }
}

/// Runs `bws` with `args`, killing it if it takes longer than `timeout`.
pub fn bws_with_timeout(args: &[&str], timeout: Duration) -> Run {
    bws_in(&std::env::current_dir().expect("cwd"), args, timeout)
}

/// Runs `bws` with a 120 s timeout.
pub fn bws(args: &[&str]) -> Run {
    bws_with_timeout(args, Duration::from_secs(120))
}

/// A fresh temporary directory for one test (removed on drop).
pub struct TempDir(pub PathBuf);

impl TempDir {
    /// Creates `$TMPDIR/bws-test-<name>-<pid>-<nanos>`.
    pub fn new(name: &str) -> Self {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        let p =
            std::env::temp_dir().join(format!("bws-test-{name}-{}-{nanos}", std::process::id()));
        std::fs::create_dir_all(&p).expect("temp dir");
        TempDir(p)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A complete configuration file for one test: the built-in defaults with the unit, free
/// loopback ports for the three services, and the recordings and audit log inside `dir`.
pub struct TestConfig {
    /// The written file.
    pub path: PathBuf,
    /// Unit name.
    pub unit: String,
    /// `tcp/127.0.0.1:<port>` of the control loop, supervisor and viewer.
    pub endpoints: [String; 3],
    /// Recordings folder.
    pub recordings: PathBuf,
    /// Audit log.
    pub audit: PathBuf,
    /// The router's endpoint (secure configurations).
    pub router: Option<String>,
    /// Certificates and passwords (secure configurations).
    pub certs: Option<PathBuf>,
}

impl TestConfig {
    /// Writes `<dir>/bws.toml` with security on: client mode through a router on a free
    /// `quic/localhost` port that `bws up` starts, mutual TLS, logins and the shipped access
    /// rules, with certificates made by `config/zenoh/make-certs.sh` in `<dir>/certs`.
    pub fn write_secure(dir: &std::path::Path, unit: &str) -> TestConfig {
        let certs = dir.join("certs");
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/zenoh/make-certs.sh");
        let out = Command::new("bash")
            .arg(script)
            .arg(&certs)
            .output()
            .expect("run make-certs.sh");
        assert!(
            out.status.success(),
            "make-certs.sh failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let mut cfg = TestConfig::write(dir, unit);
        let router = format!("quic/localhost:{}", free_port());
        let acl = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/zenoh/acl.json5");
        let mut text = std::fs::read_to_string(&cfg.path).expect("config");
        for (from, to) in [
            (
                "mode = \"peer\"".to_string(),
                "mode = \"client\"".to_string(),
            ),
            ("routers = []".into(), format!("routers = [\"{router}\"]")),
            (
                "launch_router = false".into(),
                "launch_router = true".into(),
            ),
            ("tls = false".into(), "tls = true".into()),
            ("auth = false".into(), "auth = true".into()),
            (
                "certs_dir = \"../out/certs\"".into(),
                format!("certs_dir = \"{}\"", certs.display()),
            ),
            (
                "acl_file = \"zenoh/acl.json5\"".into(),
                format!("acl_file = \"{acl}\""),
            ),
        ] {
            assert!(text.contains(&from), "default.toml no longer has {from}");
            text = text.replacen(&from, &to, 1);
        }
        std::fs::write(&cfg.path, text).expect("write config");
        cfg.router = Some(router);
        cfg.certs = Some(certs);
        cfg
    }

    /// A client session of this deployment as `name` (security as configured); `Err` when
    /// the router refuses it.
    pub async fn session_as(
        &self,
        name: &str,
        tls: bool,
        auth: bool,
    ) -> Result<zenoh::Session, String> {
        let z = bws_bus::ZenohConfig {
            mode: "client".into(),
            listen: vec![],
            connect: vec![self.router.clone().expect("a secure config")],
            multicast_scouting: false,
            identity: Some(bws_bus::Identity {
                name: name.into(),
                tls,
                auth,
                certs_dir: self.certs.clone().expect("a secure config"),
            }),
        };
        match tokio::time::timeout(Duration::from_secs(15), bws_bus::open(&z)).await {
            Ok(r) => r.map_err(|e| e.to_string()),
            Err(_) => Err("timed out".into()),
        }
    }

    /// The same deployment with the certificates and passwords of `certs` (to try wrong ones).
    pub fn clone_with_certs(&self, certs: &std::path::Path) -> TestConfig {
        TestConfig {
            path: self.path.clone(),
            unit: self.unit.clone(),
            endpoints: self.endpoints.clone(),
            recordings: self.recordings.clone(),
            audit: self.audit.clone(),
            router: self.router.clone(),
            certs: Some(certs.to_path_buf()),
        }
    }

    /// Replaces `from` (which must be there) by `to` in the written file.
    pub fn edit(&self, from: &str, to: &str) {
        let text = std::fs::read_to_string(&self.path).expect("read config");
        assert!(text.contains(from), "the test configuration has no {from}");
        std::fs::write(&self.path, text.replacen(from, to, 1)).expect("write config");
    }

    /// Writes `<dir>/bws.toml`.
    pub fn write(dir: &std::path::Path, unit: &str) -> TestConfig {
        let endpoints = [0; 3].map(|_| format!("tcp/127.0.0.1:{}", free_port()));
        let recordings = dir.join("recordings");
        let audit = dir.join("audit.jsonl");
        let mut text = bws_config::DEFAULT_TOML.to_string();
        for (from, to) in [
            ("unit = \"bws1\"".to_string(), format!("unit = \"{unit}\"")),
            (
                "control_loop_listen = \"tcp/127.0.0.1:7447\"".into(),
                format!("control_loop_listen = \"{}\"", endpoints[0]),
            ),
            (
                "supervisor_listen = \"tcp/127.0.0.1:7448\"".into(),
                format!("supervisor_listen = \"{}\"", endpoints[1]),
            ),
            (
                "viewer_listen = \"tcp/127.0.0.1:7449\"".into(),
                format!("viewer_listen = \"{}\"", endpoints[2]),
            ),
            (
                "io_node_listen = \"tcp/127.0.0.1:7450\"".into(),
                format!("io_node_listen = \"tcp/127.0.0.1:{}\"", free_port()),
            ),
            (
                "recordings_dir = \"../out/recordings\"".into(),
                format!("recordings_dir = \"{}\"", recordings.display()),
            ),
            (
                "audit_path = \"../out/audit.jsonl\"".into(),
                format!("audit_path = \"{}\"", audit.display()),
            ),
            // Parallel tests run up to ten debug-built processes on two cores with a kernel
            // that is not PREEMPT_RT: even a SCHED_FIFO loop then misses bursts of deadlines
            // (hundreds per second while the processes start). The overrun monitor would trip on
            // the machine, not on the software; it is tested on its own in the supervisor.
            (
                "max_overruns_per_s = 50".into(),
                "max_overruns_per_s = 500".into(),
            ),
        ] {
            assert!(text.contains(&from), "default.toml no longer has {from}");
            text = text.replacen(&from, &to, 1);
        }
        let path = dir.join("bws.toml");
        std::fs::write(&path, text).expect("write config");
        TestConfig {
            path,
            unit: unit.to_string(),
            endpoints,
            recordings,
            audit,
            router: None,
            certs: None,
        }
    }
}

/// Runs `bws` with `args` to completion from `cwd`; kills it and fails the test after
/// `timeout`. Output is read while it runs (a chatty child never blocks on a full pipe).
pub fn bws_in(cwd: &std::path::Path, args: &[&str], timeout: Duration) -> Run {
    use std::io::Read;
    let mut child = Command::new(binary("bws"))
        .args(args)
        .current_dir(cwd)
        .env_remove("BWS_CONFIG")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn bws");
    let drain = |mut r: Box<dyn Read + Send>| {
        std::thread::spawn(move || {
            let mut v = Vec::new();
            let _ = r.read_to_end(&mut v);
            String::from_utf8_lossy(&v).into_owned()
        })
    };
    let out = drain(Box::new(child.stdout.take().expect("stdout")));
    let err = drain(Box::new(child.stderr.take().expect("stderr")));
    let deadline = Instant::now() + timeout;
    let status = loop {
        match child.try_wait().expect("wait") {
            Some(st) => break st,
            None if Instant::now() > deadline => {
                let _ = child.kill();
                let _ = child.wait();
                panic!(
                    "bws {args:?} timed out after {timeout:?}; stderr: {}",
                    err.join().unwrap_or_default()
                );
            }
            None => std::thread::sleep(Duration::from_millis(5)),
        }
    };
    Run {
        code: status.code(),
        stdout: out.join().unwrap_or_default(),
        stderr: err.join().unwrap_or_default(),
    }
}

/// The Python of the test virtual environment (rerun-sdk, eclipse-zenoh): `$BWS_PYTHON`, else
/// `~/.cache/bws/venv/bin/python` as `tests/run.sh` makes it.
pub fn python() -> String {
    std::env::var("BWS_PYTHON").unwrap_or_else(|_| {
        let home = std::env::var("HOME").unwrap_or_else(|_| "/root".into());
        format!("{home}/.cache/bws/venv/bin/python")
    })
}

/// `{"series": {entity: [[seq, t, value], ...]}, "counts": {...}}` of a recording, read back by
/// Rerun's own Python SDK (`tests/read_rrd.py`).
pub fn read_back(path: &std::path::Path) -> serde_json::Value {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/read_rrd.py");
    let out = Command::new(python())
        .arg(script)
        .arg(path)
        .output()
        .unwrap_or_else(|e| {
            panic!(
                "cannot run {} ({e}): run tests/run.sh, which installs rerun-sdk into a virtual \
                 environment",
                python()
            )
        });
    assert!(
        out.status.success(),
        "read_rrd.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("json")
}

/// Runs `bws --config <cfg> demo --quiet <args>` in `cwd` (5 min at most) and returns the run
/// and its summary line, after checking it exited 0 with `"ok": true`.
pub fn demo(cfg: &TestConfig, cwd: &std::path::Path, args: &[&str]) -> (Run, serde_json::Value) {
    let conf = cfg.path.display().to_string();
    let mut all = vec!["--config", conf.as_str(), "demo", "--quiet"];
    all.extend_from_slice(args);
    let run = bws_in(cwd, &all, Duration::from_secs(300));
    let last = run.stdout.lines().last().unwrap_or_default();
    let summary: serde_json::Value = serde_json::from_str(last)
        .unwrap_or_else(|e| panic!("no summary line ({e}):\n{}\n{}", run.stdout, run.stderr));
    assert_eq!(run.code, Some(0), "{}\n{}", run.stdout, run.stderr);
    assert_eq!(summary["ok"], true, "{summary}");
    (run, summary)
}

/// A free TCP port on 127.0.0.1 for a service to listen on, below the kernel's ephemeral
/// range (`/proc/sys/net/ipv4/ip_local_port_range`). A port the kernel hands out for `bind(0)`
/// is in that range, and so is the local port of every outgoing connection: between the test
/// releasing it and the service binding it, any Zenoh session connecting somewhere could take
/// it ("Address already in use"). Below the range only another listener can: within this
/// process every port is handed out once (a counter), and across the test processes of every
/// suite running on the machine each port is claimed once ([`claim_port`]), so no two tests
/// are ever given the same port, even with several suites in parallel.
pub fn free_port() -> u16 {
    use std::sync::atomic::{AtomicU32, Ordering};
    static NEXT: AtomicU32 = AtomicU32::new(0);
    const LOW: u32 = 10_000;
    let ephemeral_low = std::fs::read_to_string("/proc/sys/net/ipv4/ip_local_port_range")
        .ok()
        .and_then(|t| {
            t.split_whitespace()
                .next()
                .and_then(|x| x.parse::<u32>().ok())
        })
        .filter(|&p| p > LOW + 1000)
        .unwrap_or(32_768);
    let span = ephemeral_low - LOW;
    let seed = std::process::id().wrapping_mul(7919) % span;
    for _ in 0..span {
        let k = NEXT.fetch_add(1, Ordering::Relaxed);
        let port = (LOW + (seed + k * 13) % span) as u16;
        if claim_port(port) && std::net::TcpListener::bind(("127.0.0.1", port)).is_ok() {
            return port;
        }
    }
    panic!("no free port below the ephemeral range {ephemeral_low}")
}

/// How long a port claim holds: longer than any test, so a killed suite's claims expire.
const CLAIM_FOR: Duration = Duration::from_secs(15 * 60);

/// Claims `port` for this process among all bws test processes on the machine: a file created
/// atomically (`create_new`) in `$TMPDIR/bws-test-ports`. A claim older than [`CLAIM_FOR`] is
/// stale (its test is long over) and taken over.
fn claim_port(port: u16) -> bool {
    let dir = std::env::temp_dir().join("bws-test-ports");
    if std::fs::create_dir_all(&dir).is_err() {
        return true; // no shared folder: the bind check alone
    }
    let file = dir.join(port.to_string());
    let create = || {
        std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&file)
            .is_ok()
    };
    if create() {
        return true;
    }
    let stale = std::fs::metadata(&file)
        .and_then(|m| m.modified())
        .ok()
        .and_then(|t| t.elapsed().ok())
        .is_some_and(|age| age > CLAIM_FOR);
    stale && std::fs::remove_file(&file).is_ok() && create()
}

/// A unique unit name for one test, so parallel tests never share Zenoh keys.
pub fn unique_unit(name: &str) -> String {
    static N: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    format!(
        "t{}-{}-{}",
        std::process::id(),
        name,
        N.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
    )
}

/// A running service process, killed (SIGKILL) on drop if still alive.
pub struct Service {
    /// The child process.
    pub child: std::process::Child,
    /// The `{"event":"ready",...}` line it printed.
    pub ready: serde_json::Value,
    /// Standard error lines, collected in the background.
    pub stderr: std::sync::Arc<std::sync::Mutex<Vec<String>>>,
}

impl Service {
    /// Starts `name` with `args` and waits (up to `timeout`) for its ready line on stdout.
    pub fn start(name: &str, args: &[String], timeout: Duration) -> Service {
        Service::start_program(&binary(name), name, args, timeout)
    }

    /// Starts `program` (named `name` in messages) with `args` and waits (up to `timeout`)
    /// for its ready line (`{"event":"ready",...}`) on stdout.
    pub fn start_program(
        program: &std::path::Path,
        name: &str,
        args: &[String],
        timeout: Duration,
    ) -> Service {
        use std::io::BufRead;
        let mut child = Command::new(program)
            .args(args)
            .env_remove("BWS_CONFIG")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("spawn {name}: {e}"));
        let stderr = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let err_pipe = child.stderr.take().expect("stderr");
        let sink = stderr.clone();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(err_pipe)
                .lines()
                .map_while(Result::ok)
            {
                if let Ok(mut v) = sink.lock() {
                    v.push(line);
                }
            }
        });
        let out = child.stdout.take().expect("stdout");
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(out).lines().map_while(Result::ok) {
                if let Ok(v) = serde_json::from_str::<serde_json::Value>(&line) {
                    if v["event"] == "ready" {
                        let _ = tx.send(v);
                    }
                }
            }
        });
        match rx.recv_timeout(timeout) {
            Ok(ready) => Service {
                child,
                ready,
                stderr,
            },
            Err(_) => {
                let _ = child.kill();
                let _ = child.wait();
                let log = stderr.lock().map(|v| v.join("\n")).unwrap_or_default();
                panic!("{name} not ready within {timeout:?}; stderr:\n{log}");
            }
        }
    }

    /// Sends a signal (e.g. libc::SIGTERM).
    pub fn signal(&self, sig: i32) {
        let pid = self.child.id() as i32;
        // SIGTERM/SIGKILL to our own child, through the `kill` command to keep tests free of unsafe code.
        let name = match sig {
            libc::SIGTERM => "TERM",
            libc::SIGKILL => "KILL",
            libc::SIGINT => "INT",
            libc::SIGSTOP => "STOP",
            libc::SIGCONT => "CONT",
            _ => panic!("Service::signal: signal {sig} is not one the tests send"),
        };
        let _ = Command::new("kill")
            .arg(format!("-{name}"))
            .arg(pid.to_string())
            .status();
    }

    /// Waits for exit up to `timeout`; returns the exit code (None = signal or timeout).
    pub fn wait_exit(&mut self, timeout: Duration) -> Option<i32> {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if let Ok(Some(st)) = self.child.try_wait() {
                return st.code();
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        None
    }

    /// Collected standard error.
    pub fn stderr_text(&self) -> String {
        self.stderr.lock().map(|v| v.join("\n")).unwrap_or_default()
    }
}

impl Drop for Service {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// CPU seconds (user + system) and resident memory (kB) of `pid`; zeros once it is gone.
pub fn proc_usage(pid: u32) -> (f64, u64) {
    (
        bws_service::procfs::cpu_seconds(pid).unwrap_or(0.0),
        bws_service::procfs::rss_bytes(pid).map_or(0, |b| b / 1024),
    )
}

/// The `q` quantile (0..=1) of `xs` by nearest rank (`bws_control::metrics::quantile`), NaN
/// when empty.
pub fn percentile(xs: &[f64], q: f64) -> f64 {
    bws_control::metrics::quantile(&mut xs.to_vec(), q).unwrap_or(f64::NAN)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_port_is_handed_out_once_across_processes() {
        let p = free_port();
        // Claimed: no other test process (nor this one) can claim it again.
        assert!(!claim_port(p));
        let q = free_port();
        assert_ne!(p, q);
        assert!(std::env::temp_dir()
            .join("bws-test-ports")
            .join(q.to_string())
            .exists());
    }
}
