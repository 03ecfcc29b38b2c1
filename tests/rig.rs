//! The two-service rig (control loop + supervisor) shared by the supervisor tests and the
//! command-latency benchmark.

use crate::{free_port, unique_unit, Service, TempDir};
use bws_messages::command::{Command, Request};
use bws_messages::{decode, keys, CommandReply, SessionState, Status};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The control loop and the supervisor on free loopback ports, and a client session.
pub struct System {
    /// The control-loop process.
    pub loop_: Service,
    /// The supervisor process.
    pub sup: Service,
    /// The test's own session, connected to both.
    pub session: zenoh::Session,
    /// Unique unit name.
    pub unit: String,
    /// Every loop sample received.
    pub samples: Arc<Mutex<Vec<bws_messages::Sample>>>,
    /// Every supervisor status received, with its arrival time.
    pub status: Arc<Mutex<Vec<(Instant, Status)>>>,
    /// The supervisor's audit file.
    pub audit: std::path::PathBuf,
    /// The supervisor's arguments (for restarts).
    pub sup_args: Vec<String>,
    /// The control loop's arguments (for restarts).
    pub loop_args: Vec<String>,
    /// The supervisor's session epoch (from its ready line).
    pub epoch: u64,
    /// The control loop's and the supervisor's endpoints.
    pub endpoints: Vec<String>,
    /// The I/O node process, when the loop runs against one.
    pub node: Option<Service>,
    /// The I/O node's endpoint.
    pub node_endpoint: Option<String>,
    /// Every I/O node reading received, with its arrival time.
    pub readings: Arc<Mutex<Vec<(Instant, bws_messages::io::Reading)>>>,
    /// Every loop statistics message received.
    pub stats: Arc<Mutex<Vec<bws_messages::LoopStats>>>,
    /// The patient mass [`System::support`] enters (`set_patient`), kg: the simulated
    /// patient's own (75 kg) unless a test enters another.
    pub entered_mass_kg: f64,
    _dir: TempDir,
    _subs: Vec<zenoh::pubsub::Subscriber<()>>,
}

/// A therapist's command that a supervisor which just started may refuse as `no_patient`
/// until the loop's statistics (once a second) have told it whom the loop carries (SAFETY row
/// 55): `attempt` is tried again, as a therapist would, every 0.5 s for at most 5 s, while
/// `no_patient` says it was refused so; the last answer is returned.
pub async fn again_while_no_patient<T, F: std::future::Future<Output = T>>(
    mut attempt: impl FnMut() -> F,
    no_patient: impl Fn(&T) -> bool,
) -> T {
    let mut r = attempt().await;
    for _ in 0..10 {
        if !no_patient(&r) {
            break;
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
        r = attempt().await;
    }
    r
}

/// The test's own Zenoh session: a peer that only connects to `endpoints` (10 s timeout).
pub async fn client_session(endpoints: Vec<String>) -> zenoh::Session {
    let zc = bws_bus::ZenohConfig {
        mode: "peer".into(),
        listen: vec![],
        connect: endpoints,
        multicast_scouting: false,
        identity: None,
    };
    tokio::time::timeout(Duration::from_secs(10), bws_bus::open(&zc))
        .await
        .expect("open timeout")
        .expect("open")
}

/// Starts both services and waits until the supervisor sees loop telemetry.
pub async fn system() -> System {
    system_with(&[]).await
}

/// The configuration of a two-service rig: the built-in defaults with `edits` (each
/// `(text, replacement)` must match once), the overrun monitor set for a loaded test machine
/// and a longer emergency-stop confirmation window.
pub fn rig_config(dir: &std::path::Path, edits: &[(&str, &str)]) -> std::path::PathBuf {
    let mut text = bws_config::DEFAULT_TOML.to_string();
    let fixed = [
        // Parallel tests run up to ten debug-built processes on two cores without a PREEMPT_RT
        // kernel: the loop overruns in bursts the overrun monitor would trip on (the machine,
        // not the software; the monitor has unit tests of its own).
        ("max_overruns_per_s = 50", "max_overruns_per_s = 500"),
        // Sample batches take longer through a loaded machine; the window is tested as such.
        ("estop_confirm_ms = 250", "estop_confirm_ms = 1000"),
    ];
    for (from, to) in fixed.iter().chain(edits.iter()) {
        assert!(text.contains(from), "default.toml no longer has {from}");
        text = text.replacen(from, to, 1);
    }
    let path = dir.join("rig.toml");
    std::fs::write(&path, text).expect("write config");
    bws_config::load_file(&path).expect("the test configuration is valid");
    path
}

/// Starts both services with the configuration edits of [`rig_config`] and waits until the
/// supervisor sees loop telemetry.
pub async fn system_with(edits: &[(&str, &str)]) -> System {
    system_on(edits, None).await
}

/// The I/O node a rig's loop runs against.
pub enum Node {
    /// `bws-sea-node`, the simulated SEA as its own process.
    Sea,
    /// `bws-sea-node` whose world differs from the loop's configuration by these edits (a
    /// patient the loop's `[patient]` does not describe).
    SeaWorld(&'static [(&'static str, &'static str)]),
    /// Another program taking `--unit U --listen E` after its own arguments (the Python node).
    Program(std::path::PathBuf, Vec<String>),
}

/// The configuration edits of a rig with an I/O node: `hardware.kind = "io_node"`, and link
/// limits for a loaded test machine. Parallel debug-built rigs on two cores delay the node's
/// readings by tens of ms now and then (once by more than 100 ms, then 250 ms, in a suite run)
/// and Zenoh's `Drop` congestion control drops some; the defaults (10 ms, 5 readings) are for a
/// unit's own computer. While readings are late the loop holds the cable anyway
/// (`io.command_hold_ms`, here 10 ms), so the longer limits only delay the latched fault. Each
/// test of a link fault makes the fault larger than these.
pub const IO_NODE_EDITS: [(&str, &str); 6] = [
    ("kind = \"simulated\"", "kind = \"io_node\""),
    ("command_hold_ms = 5.0", "command_hold_ms = 10.0"),
    ("max_reading_age_ms = 10.0", "max_reading_age_ms = 1000.0"),
    ("max_missed = 5", "max_missed = 100"),
    ("watchdog_ms = 50.0", "watchdog_ms = 500.0"),
    ("max_answer_lag = 20", "max_answer_lag = 2000"),
];

/// Starts the rig (with an I/O node first when `node` says so, the loop connected to it) and
/// waits until the supervisor sees loop telemetry.
pub async fn system_on(edits: &[(&str, &str)], node: Option<Node>) -> System {
    let unit = unique_unit("sup");
    let dir = TempDir::new(&unit);
    let audit = dir.0.join("audit.jsonl");
    let all_edits: Vec<(&str, &str)> = match node {
        Some(_) => IO_NODE_EDITS.iter().chain(edits).copied().collect(),
        None => edits.to_vec(),
    };
    let conf = rig_config(&dir.0, &all_edits).display().to_string();
    let (pl, ps) = (free_port(), free_port());
    let (el, es) = (format!("tcp/127.0.0.1:{pl}"), format!("tcp/127.0.0.1:{ps}"));
    let node_endpoint = node
        .as_ref()
        .map(|_| format!("tcp/127.0.0.1:{}", free_port()));
    let node = match (node, &node_endpoint) {
        (Some(n), Some(en)) => {
            let own = vec![
                "--unit".to_string(),
                unit.clone(),
                "--listen".into(),
                en.clone(),
            ];
            let (program, name, mut args) = match n {
                Node::Sea => (
                    crate::binary("bws-sea-node"),
                    "bws-sea-node".to_string(),
                    vec!["--config".to_string(), conf.clone()],
                ),
                Node::SeaWorld(world) => {
                    let own = dir.0.join("node");
                    std::fs::create_dir_all(&own).expect("node dir");
                    let e: Vec<(&str, &str)> = all_edits.iter().chain(world).copied().collect();
                    let c = rig_config(&own, &e).display().to_string();
                    (
                        crate::binary("bws-sea-node"),
                        "bws-sea-node".to_string(),
                        vec!["--config".to_string(), c],
                    )
                }
                Node::Program(p, a) => (p.clone(), p.display().to_string(), a),
            };
            args.extend(own);
            Some(
                tokio::task::spawn_blocking(move || {
                    Service::start_program(&program, &name, &args, Duration::from_secs(60))
                })
                .await
                .expect("node"),
            )
        }
        _ => None,
    };
    // The loop asks for real-time scheduling as in service: without it, a debug build sharing
    // two cores with several parallel rigs overruns enough to trip the supervisor's monitor.
    let la: Vec<String> = vec![
        "--config".into(),
        conf.clone(),
        "--unit".into(),
        unit.clone(),
        "--listen".into(),
        el.clone(),
    ];
    let mut la = la;
    if let Some(en) = &node_endpoint {
        la.extend(["--connect".into(), en.clone()]);
    }
    let loop_args = la.clone();
    let loop_ = tokio::task::spawn_blocking(move || {
        Service::start("bws-control-loop", &la, Duration::from_secs(60))
    })
    .await
    .expect("loop");
    let sa: Vec<String> = vec![
        "--config".into(),
        conf,
        "--unit".into(),
        unit.clone(),
        "--listen".into(),
        es.clone(),
        "--connect".into(),
        el.clone(),
        "--audit".into(),
        audit.display().to_string(),
    ];
    let sup_args = sa.clone();
    let sup = tokio::task::spawn_blocking(move || {
        Service::start("bws-supervisor", &sa, Duration::from_secs(60))
    })
    .await
    .expect("sup");
    let epoch = sup.ready["epoch"]
        .as_u64()
        .expect("epoch in the ready line");
    let endpoints = vec![el, es];
    let session = client_session(
        endpoints
            .iter()
            .chain(node_endpoint.iter())
            .cloned()
            .collect(),
    )
    .await;
    let (samples, a) = crate::collect_samples(&session, &unit).await;
    let (status, b) = crate::collect_stamped::<Status>(&session, keys::status(&unit)).await;
    let (readings, c) = crate::collect(&session, bws_messages::io::reading_key(&unit), |b, v| {
        if let Ok(r) = bws_messages::io::Reading::decode(b) {
            v.push((Instant::now(), r));
        }
    })
    .await;
    let (stats, d) = crate::collect_messages(
        &session,
        keys::stats(&unit),
        |st: bws_messages::LoopStats, v| v.push(st),
    )
    .await;
    let sys = System {
        loop_,
        sup,
        session,
        unit,
        samples,
        status,
        audit,
        sup_args,
        loop_args,
        epoch,
        endpoints,
        node,
        node_endpoint,
        readings,
        stats,
        entered_mass_kg: 75.0,
        _dir: dir,
        _subs: vec![a, b, c, d],
    };
    // Ready when the supervisor sees loop telemetry (a start would otherwise be refused).
    sys.wait("supervisor sees the loop", Duration::from_secs(20), |s| {
        s.status
            .lock()
            .expect("l")
            .last()
            .is_some_and(|(_, st)| st.force_n.is_some())
    })
    .await;
    sys
}

impl System {
    /// Starts a new supervisor with the same arguments (the old one must be gone).
    pub async fn restart_supervisor(&mut self) {
        let sa = self.sup_args.clone();
        self.sup = tokio::task::spawn_blocking(move || {
            Service::start("bws-supervisor", &sa, Duration::from_secs(60))
        })
        .await
        .expect("sup");
        self.epoch = self.sup.ready["epoch"].as_u64().expect("epoch");
    }

    /// Starts a new control loop with the same arguments (the old one must be gone).
    pub async fn restart_loop(&mut self) {
        let la = self.loop_args.clone();
        self.loop_ = tokio::task::spawn_blocking(move || {
            Service::start("bws-control-loop", &la, Duration::from_secs(60))
        })
        .await
        .expect("loop");
    }

    /// Number of samples received so far (an index for [`System::samples_since`]).
    pub fn sample_count(&self) -> usize {
        self.samples.lock().expect("l").len()
    }

    /// The samples received after index `from`.
    pub fn samples_since(&self, from: usize) -> Vec<bws_messages::Sample> {
        let s = self.samples.lock().expect("l");
        s[from.min(s.len())..].to_vec()
    }

    /// Waits for `n` more samples after index `from`.
    pub async fn wait_samples(&self, from: usize, n: usize) {
        self.wait(&format!("{n} samples"), Duration::from_secs(30), |s| {
            s.sample_count() >= from + n
        })
        .await;
    }

    /// Sends `cmd` as the therapist client "test" (`bws-client`: a fresh `request_id`, resent
    /// with the same id if a reply is lost) and returns the supervisor's reply.
    pub async fn cmd(&self, cmd: Command) -> CommandReply {
        self.cmd_as("test", cmd).await
    }

    /// Sends `cmd` as the therapist client `client`.
    pub async fn cmd_as(&self, client: &str, cmd: Command) -> CommandReply {
        let c = bws_client::Client::on_session(
            self.session.clone(),
            &self.unit,
            client,
            Duration::from_secs(15),
        );
        c.send(cmd).await.expect("the supervisor answers")
    }

    /// Sends exactly this request (its client and `request_id` as given, no resend): for the
    /// tests of the reply cache.
    pub async fn request(&self, req: Request) -> CommandReply {
        self.cmd_raw(req.to_json().to_string().into_bytes())
            .await
            .expect("the supervisor answers")
    }

    /// See the tests.
    pub async fn cmd_raw(&self, raw: Vec<u8>) -> Option<CommandReply> {
        let replies = self
            .session
            .get(keys::command(&self.unit))
            .payload(raw)
            .timeout(Duration::from_secs(5))
            .await
            .ok()?;
        let r = tokio::time::timeout(Duration::from_secs(10), replies.recv_async())
            .await
            .ok()?
            .ok()?;
        decode(&r.result().ok()?.payload().to_bytes()).ok()
    }

    /// See the tests.
    pub async fn wait(&self, what: &str, timeout: Duration, pred: impl Fn(&System) -> bool) {
        let deadline = Instant::now() + timeout;
        while !pred(self) {
            if Instant::now() > deadline {
                panic!(
                    "timed out waiting for {what}; supervisor stderr:\n{}\nloop stderr:\n{}",
                    self.sup.stderr_text(),
                    self.loop_.stderr_text()
                );
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    }

    /// Waits until the newest sample has `flag` set (`set`) or clear (`!set`).
    pub async fn wait_last_flag(&self, what: &str, flag: u32, set: bool, timeout: Duration) {
        self.wait(what, timeout, |s| {
            s.samples
                .lock()
                .expect("l")
                .last()
                .is_some_and(|x| (x.flags & flag != 0) == set)
        })
        .await;
    }

    /// Waits for a sample since index `from` that satisfies `pred`; returns the first one's
    /// index (counted from `from`).
    pub async fn wait_sample(
        &self,
        what: &str,
        from: usize,
        timeout: Duration,
        pred: impl Fn(&bws_messages::Sample) -> bool,
    ) -> usize {
        self.wait(what, timeout, |s| s.samples_since(from).iter().any(&pred))
            .await;
        self.samples_since(from)
            .iter()
            .position(pred)
            .expect("found")
    }

    /// Waits for a sample since index `from` with `flag` set; returns its index from `from`.
    pub async fn wait_flag_since(
        &self,
        what: &str,
        from: usize,
        flag: u32,
        timeout: Duration,
    ) -> usize {
        self.wait_sample(what, from, timeout, |x| x.flags & flag != 0)
            .await
    }

    /// See the tests.
    pub fn state(&self) -> Option<SessionState> {
        self.status.lock().expect("l").last().map(|(_, s)| s.state)
    }

    /// Mean force over samples newer than `since_t` (loop time).
    /// See the tests.
    pub fn mean_force_after(&self, since_t: f64) -> f64 {
        let s = self.samples.lock().expect("l");
        let v: Vec<f64> = s
            .iter()
            .filter(|x| x.t_s > since_t)
            .map(|x| x.force_n)
            .collect();
        v.iter().sum::<f64>() / v.len().max(1) as f64
    }

    /// See the tests.
    pub fn last_t(&self) -> f64 {
        self.samples
            .lock()
            .expect("l")
            .last()
            .map(|s| s.t_s)
            .unwrap_or(0.0)
    }

    /// The `bws` arguments of `bws ctl <args>` against this rig's services as `client`.
    pub fn ctl_args(&self, client: &str, args: &[&str]) -> Vec<String> {
        let mut all: Vec<String> = vec!["ctl".into(), "--unit".into(), self.unit.clone()];
        for e in &self.endpoints {
            all.extend(["--connect".into(), e.clone()]);
        }
        all.extend(["--client".into(), client.into()]);
        all.extend(args.iter().map(|s| s.to_string()));
        all
    }

    /// `bws ctl <args>` against this rig's services as `client` (off the async runtime).
    pub async fn ctl(&self, client: &str, args: &[&str]) -> crate::Run {
        let all = self.ctl_args(client, args);
        tokio::task::spawn_blocking(move || {
            let refs: Vec<&str> = all.iter().map(String::as_str).collect();
            crate::bws_in(&std::env::temp_dir(), &refs, Duration::from_secs(30))
        })
        .await
        .expect("ctl")
    }

    /// Tells the simulated patient what to do (`sim/patient`: walking, fall, sit, stand ...).
    pub async fn patient(&self, mode: &str) {
        let m = bws_messages::PatientCommand {
            version: 1,
            mode: mode.into(),
            duration_s: 0.0,
        };
        self.session
            .put(keys::patient(&self.unit), bws_messages::encode(&m))
            .await
            .expect("put patient");
    }

    /// Injects a fault into the simulated SEA (`sim/fault`: `dropout`, `drive_fault`,
    /// `io_stall` ... for `duration_s`, 0 until `clear`).
    pub async fn inject(&self, kind: &str, magnitude: f64, duration_s: f64) {
        let f = bws_messages::SimFault {
            version: 1,
            kind: kind.into(),
            magnitude,
            delay_s: 0.0,
            duration_s,
        };
        self.session
            .put(keys::sim_fault(&self.unit), bws_messages::encode(&f))
            .await
            .expect("put fault");
    }

    /// See the tests.
    pub async fn support(&self, force_n: f64) {
        for c in [
            Command::SetRamp {
                rate_n_per_s: 200.0,
            },
            Command::SetPatient {
                mass_kg: self.entered_mass_kg,
            },
            Command::SetSupport {
                force_n: Some(force_n),
                percent_bw: None,
            },
            Command::Start {},
        ] {
            let r = self.cmd(c).await;
            assert!(r.accepted, "{r:?}");
        }
        self.wait("supporting", Duration::from_secs(20), |s| {
            s.state() == Some(SessionState::Supporting)
        })
        .await;
    }
}
