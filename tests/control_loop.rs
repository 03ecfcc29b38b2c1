//! Multi-process tests of the control-loop service: the real binary on a free loopback port,
//! talked to over Zenoh by the test acting as supervisor and viewer.

use bws_messages::{
    decode, encode, flags, keys, ControllerReply, ControllerRequest, Heartbeat, LoopState, Sample,
    SampleBatch, Setpoint, PROTOCOL_VERSION,
};
use bws_system_tests::{free_port, unique_unit, Service};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The epoch this test's stand-in supervisor stamps on its heartbeats and setpoints.
const EPOCH: u64 = 4242;

struct Rig {
    service: Service,
    session: zenoh::Session,
    unit: String,
    samples: Arc<Mutex<Vec<Sample>>>,
    dropped: Arc<Mutex<u64>>,
    _sub: zenoh::pubsub::Subscriber<()>,
}

async fn rig(extra: &[&str]) -> Rig {
    rig_with(extra, true).await
}

async fn rig_with(extra: &[&str], no_rt: bool) -> Rig {
    let port = free_port();
    let unit = unique_unit("loop");
    let ep = format!("tcp/127.0.0.1:{port}");
    let mut args: Vec<String> = vec!["--unit".into(), unit.clone(), "--listen".into(), ep.clone()];
    if no_rt {
        args.push("--no-rt".into());
    }
    args.extend(extra.iter().map(|s| s.to_string()));
    let service = tokio::task::spawn_blocking(move || {
        Service::start("bws-control-loop", &args, Duration::from_secs(60))
    })
    .await
    .expect("start");
    let session = bws_system_tests::rig::client_session(vec![ep]).await;
    let samples = Arc::new(Mutex::new(Vec::new()));
    let dropped = Arc::new(Mutex::new(0));
    let (s2, d2) = (samples.clone(), dropped.clone());
    let sub = session
        .declare_subscriber(keys::samples(&unit))
        .callback(move |s| {
            let b: SampleBatch = decode(&s.payload().to_bytes()).expect("batch");
            *d2.lock().expect("lock") = b.dropped_total;
            s2.lock().expect("lock").extend(b.samples);
        })
        .await
        .expect("subscribe");
    Rig {
        service,
        session,
        unit,
        samples,
        dropped,
        _sub: sub,
    }
}

impl Rig {
    /// Waits until `pred` holds for the received samples, or panics after `timeout`.
    /// Loop time of the newest sample received (0 before any).
    fn last_t(&self) -> f64 {
        self.samples
            .lock()
            .expect("lock")
            .last()
            .map(|s| s.t_s)
            .unwrap_or(0.0)
    }

    async fn wait_for(&self, what: &str, timeout: Duration, pred: impl Fn(&[Sample]) -> bool) {
        let deadline = Instant::now() + timeout;
        loop {
            if pred(&self.samples.lock().expect("lock")) {
                return;
            }
            if Instant::now() > deadline {
                let n = self.samples.lock().expect("lock").len();
                panic!(
                    "timed out waiting for {what} ({n} samples); service stderr:\n{}",
                    self.service.stderr_text()
                );
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }

    fn heartbeats(&self) -> tokio::task::JoinHandle<()> {
        let (s, key) = (self.session.clone(), keys::heartbeat(&self.unit));
        tokio::spawn(async move {
            for seq in 0.. {
                if s.put(
                    &key,
                    encode(&Heartbeat {
                        version: PROTOCOL_VERSION,
                        epoch: EPOCH,
                        seq,
                        // The test is the supervisor: it says who the loop carries.
                        patient: Some(bws_messages::PatientSettings {
                            mass_kg: 75.0,
                            fall_limit_m: 0.07,
                        }),
                    }),
                )
                .await
                .is_err()
                {
                    return;
                }
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        })
    }

    async fn setpoint(&self, seq: u64, force_n: f64) {
        self.session
            .put(
                keys::setpoint(&self.unit),
                encode(&Setpoint {
                    version: PROTOCOL_VERSION,
                    epoch: EPOCH,
                    seq,
                    force_n,
                }),
            )
            .await
            .expect("put");
    }

    async fn controller(&self, req: &ControllerRequest) -> ControllerReply {
        let replies = self
            .session
            .get(keys::controller(&self.unit))
            .payload(encode(req))
            .timeout(Duration::from_secs(5))
            .await
            .expect("get");
        let r = tokio::time::timeout(Duration::from_secs(10), replies.recv_async())
            .await
            .expect("reply timeout")
            .expect("reply");
        let bytes = r.result().expect("ok reply").payload().to_bytes();
        decode(&bytes).expect("reply json")
    }
}

fn req(kind: &str) -> ControllerRequest {
    ControllerRequest::to(kind.parse().expect("a controller kind"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn samples_arrive_at_rate_consecutively_and_force_tracks_the_setpoint() {
    let mut r = rig(&[]).await;
    let hb = r.heartbeats();
    r.wait_for("first samples", Duration::from_secs(10), |s| s.len() > 100)
        .await;
    r.setpoint(1, 50.0).await;
    r.wait_for("setpoint applied", Duration::from_secs(10), |s| {
        s.last().is_some_and(|x| x.reference_n == 50.0)
    })
    .await;
    let t0 = r.last_t();
    r.wait_for("3 s of tracking", Duration::from_secs(20), |s| {
        s.last().is_some_and(|x| x.t_s > t0 + 3.0)
    })
    .await;
    // The loop runs on the wall clock: its time advances as the wall's (a period it wakes
    // too late for is skipped, not stretched). How many it skips is the machine's (the
    // benchmarks measure it; here it is printed): on a host taking back 20 % of the CPU a
    // release loop skipped 16 %.
    let count_and_time = |r: &Rig| {
        let s = r.samples.lock().expect("lock");
        (s.len(), s.last().map_or(0.0, |x| x.t_s))
    };
    let wall = Instant::now();
    let (n0, l0) = count_and_time(&r);
    tokio::time::sleep(Duration::from_secs(2)).await;
    let (n1, l1) = count_and_time(&r);
    let wall_s = wall.elapsed().as_secs_f64();
    eprintln!(
        "{:.0} samples/s received, loop time {:.3} s in {wall_s:.3} s of wall time",
        (n1 - n0) as f64 / wall_s,
        l1 - l0
    );
    assert!(
        (l1 - l0 - wall_s).abs() < 0.2,
        "loop time advanced {:.3} s in {wall_s:.3} s",
        l1 - l0
    );
    {
        let s = r.samples.lock().expect("lock");
        let dropped = *r.dropped.lock().expect("lock");
        assert_eq!(dropped, 0, "publisher dropped samples");
        check_spacing(&s, 0.001);
        let tail: Vec<&Sample> = s.iter().filter(|x| x.t_s > t0 + 2.0).collect();
        let mean = tail.iter().map(|x| x.force_n).sum::<f64>() / tail.len() as f64;
        assert!((mean - 50.0).abs() < 0.5, "mean force {mean} N");
        assert!(tail
            .iter()
            .all(|x| x.state == LoopState::Tracking && x.flags & flags::SUPERVISOR_LOST == 0));
    }
    hb.abort();
    // Supervisor lost: the loop holds the setpoint and flags it within the timeout (80 ms).
    let lost_at = r.last_t();
    r.wait_for("supervisor-lost flag", Duration::from_secs(5), |s| {
        s.last()
            .is_some_and(|x| x.flags & flags::SUPERVISOR_LOST != 0 && x.state == LoopState::Holding)
    })
    .await;
    {
        let s = r.samples.lock().expect("lock");
        let first = s
            .iter()
            .find(|x| x.t_s > lost_at && x.flags & flags::SUPERVISOR_LOST != 0)
            .expect("flagged sample");
        assert!(
            first.t_s - lost_at < 0.5,
            "flagged {} s after the last heartbeat",
            first.t_s - lost_at
        );
        let last = s.last().expect("sample");
        assert_eq!(last.reference_n, 50.0);
        assert!(
            (last.force_n - 50.0).abs() < 2.5,
            "holding {} N",
            last.force_n
        );
    }
    // SIGTERM: hold, final sample, clean exit.
    r.service.signal(15);
    let code = tokio::task::block_in_place(|| r.service.wait_exit(Duration::from_secs(10)));
    assert_eq!(code, Some(0), "stderr:\n{}", r.service.stderr_text());
    r.wait_for("final sample", Duration::from_secs(5), |s| {
        s.last().is_some_and(|x| x.flags & flags::SHUTDOWN != 0)
    })
    .await;
    let last = *r.samples.lock().expect("lock").last().expect("sample");
    assert_eq!(last.state, LoopState::Shutdown);
    assert_eq!(last.command_v, 0.0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stale_setpoints_are_ignored_and_controller_changes_only_while_unloaded() {
    let r = rig(&[]).await;
    let _hb = r.heartbeats();
    r.wait_for("first samples", Duration::from_secs(10), |s| s.len() > 50)
        .await;
    // Unloaded: a change to PID is accepted.
    let rep = r.controller(&req("pid")).await;
    assert!(rep.accepted, "{rep:?}");
    let bad = ControllerRequest {
        rho: Some(-1.0),
        ..req("twodof")
    };
    let rep = r.controller(&bad).await;
    assert!(!rep.accepted);
    assert_eq!(rep.reason.as_deref(), Some("invalid_parameters"));
    assert!(rep.message.contains("rho"), "{rep:?}");
    r.setpoint(10, 40.0).await;
    r.setpoint(9, 70.0).await; // out of order: ignored
    r.setpoint(10, 80.0).await; // duplicate: ignored
    r.wait_for("force near 40 N", Duration::from_secs(10), |s| {
        s.last().is_some_and(|x| (x.force_n - 40.0).abs() < 2.0)
    })
    .await;
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert_eq!(
        r.samples
            .lock()
            .expect("lock")
            .last()
            .expect("s")
            .reference_n,
        40.0
    );
    // Loaded: a change is refused with the reason.
    let rep = r.controller(&req("twodof")).await;
    assert!(!rep.accepted);
    assert_eq!(rep.reason.as_deref(), Some("supporting_patient"), "{rep:?}");
    assert!(rep.message.contains("unloaded_threshold_n"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn runs_at_5_khz() {
    // With the real-time requests of the default configuration (SCHED_FIFO, mlockall): the
    // ready line says what was granted.
    let r = rig_with(&["--rate-hz", "5000"], false).await;
    eprintln!("5 kHz loop granted: {}", r.service.ready["rt"]);
    r.wait_for("one second at 5 kHz", Duration::from_secs(20), |s| {
        s.len() > 5000
    })
    .await;
    check_spacing(&r.samples.lock().expect("lock"), 0.0002);
}

/// Consecutive sequence numbers; loop times one period apart except where the loop overran
/// (then a whole number of periods, the skipped deadlines counted as overruns). How often that
/// happens is a benchmark figure (`bws-control-loop bench`), not a test assertion: here only a
/// loop that overruns most periods fails.
///
/// The first 100 ms the test receives are left out: twice under the parallel suite (once in
/// CI, once here; 5 kHz, gaps after seq 50 and
/// 95, with congestion control `Block`, so not a drop under load) batches went missing right
/// after the test's session connected, while Zenoh was still setting up the route to its new
/// subscriber. From then on every sequence number must arrive.
fn check_spacing(s: &[Sample], dt: f64) {
    let start = s.first().map_or(0.0, |x| x.t_s) + 0.1;
    let s: Vec<Sample> = s.iter().copied().filter(|x| x.t_s >= start).collect();
    let s = &s[..];
    let mut gaps = 0;
    for w in s.windows(2) {
        assert_eq!(w[1].seq, w[0].seq + 1, "gap in sequence numbers");
        let periods = (w[1].t_s - w[0].t_s) / dt;
        assert!(
            periods >= 1.0 - 1e-6 && (periods - periods.round()).abs() < 1e-6,
            "spacing {periods} periods"
        );
        if periods.round() > 1.0 {
            gaps += 1;
        }
    }
    eprintln!("{gaps} skipped-period gaps in {} samples", s.len());
    assert!(
        gaps * 2 <= s.len(),
        "{gaps} overrun gaps in {} samples",
        s.len()
    );
}

#[test]
fn bench_interleaves_bare_loop_and_service_rounds() {
    // Two rounds of 1 s: each a bare loop, then the service with a subscriber attached. The
    // figures are the benchmark's (not judged here); the report's structure and its pooling
    // are: every round's bare loop and service are in it, and the pooled counts are their sums.
    let port = free_port();
    let out = std::process::Command::new(bws_system_tests::binary("bws-control-loop"))
        .args([
            "bench",
            "--no-rt",
            "--unit",
            &unique_unit("bench"),
            "--listen",
        ])
        .arg(format!("tcp/127.0.0.1:{port}"))
        .args(["--seconds", "2", "--rounds", "2", "--json"])
        .output()
        .expect("run bench");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    assert_eq!(v["rounds"], 2);
    let rounds = v["per_round"].as_array().expect("per_round");
    assert_eq!(rounds.len(), 2);
    let count = |w: &serde_json::Value| w["count"].as_u64().expect("count");
    let bare: u64 = rounds.iter().map(|r| count(&r["bare_loop"])).sum();
    let service: u64 = rounds.iter().map(|r| count(&r["service"]["wakeups"])).sum();
    assert_eq!(count(&v["bare_loop"]), bare);
    assert_eq!(count(&v["wakeups_all_rounds"]), service);
    // A bare loop round is exactly its 1000 periods; the service skips the periods it overslept.
    assert_eq!(bare, 2000);
    assert!(service > 1000, "{service} service periods in 2 s");
    // A ratio is a number, except over a floor of 0 (a bare loop with no late period in a 1 s
    // round is common): undefined, and written as null, never as a made-up figure.
    let floor_zero = |w: &serde_json::Value, k: &str| w[k].as_f64() == Some(0.0);
    let all_rounds_zero = |k: &str| rounds.iter().all(|r| floor_zero(&r["bare_loop"], k));
    for k in ["p50", "p99", "p999", "max", "late_per_s"] {
        let pooled = &v["vs_bare_loop"][k];
        assert!(
            pooled.is_number() || (pooled.is_null() && floor_zero(&v["bare_loop"], k)),
            "vs_bare_loop.{k} = {pooled} over a floor of {}",
            v["bare_loop"][k]
        );
        let median = &v["vs_bare_loop_median_of_rounds"][k];
        assert!(
            median.is_number() || (median.is_null() && all_rounds_zero(k)),
            "median {k} = {median}"
        );
    }
    assert!(v["goal_met"]["pooled"].is_boolean());
    // Bad rounds are a clear error naming the option.
    let bad = std::process::Command::new(bws_system_tests::binary("bws-control-loop"))
        .args(["bench", "--no-rt", "--seconds", "2", "--rounds", "0"])
        .output()
        .expect("run bench");
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--rounds 0"));
}
