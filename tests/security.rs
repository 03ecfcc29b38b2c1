//! Security on (config/zenoh: certificates from make-certs.sh, the router's access rules): the
//! services as clients of a `bws router` on loopback with mutual TLS and logins. A client
//! without credentials is refused; a process that is not the supervisor cannot move the
//! setpoint or stop the motor; the viewer cannot publish or command; the whole demo works.

use bws_messages::{encode, flags, keys, LoopCommand, SampleBatch, Setpoint, PROTOCOL_VERSION};
use bws_system_tests::{bws_in, demo, unique_unit, Service, TempDir, TestConfig};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

#[test]
fn the_demo_runs_with_security_on() {
    let dir = TempDir::new("secdemo");
    let cfg = TestConfig::write_secure(&dir.0, &unique_unit("secdemo"));
    let (run, summary) = demo(
        &cfg,
        &dir.0,
        &[
            "--standing-s",
            "2",
            "--walking-s",
            "3",
            "--sine-s",
            "4",
            "--chirp-s",
            "4",
        ],
    );
    assert!(
        run.stderr
            .contains("TLS on · logins on · access control on"),
        "{}",
        run.stderr
    );
    assert!(
        run.stderr.contains("router stopped (exit status 0)"),
        "{}",
        run.stderr
    );
    assert_eq!(summary["phases"].as_array().map(Vec::len), Some(8));
    let rec = &summary["recording"];
    assert!(
        rec["samples"].as_u64().unwrap_or(0) > 10_000,
        "{rec}\n{}",
        run.stderr
    );
    // Telemetry is droppable by design (a slow recorder must never hold up the supervisor's
    // monitors); through the QUIC router none was lost in runs alone, so allow 2 % for a
    // machine shared with the other tests.
    let missing = rec["missing"].as_u64().expect("missing");
    let samples = rec["samples"].as_u64().expect("samples");
    eprintln!(
        "secure demo: viewer recorded {samples} samples, {missing} missing from the sequence"
    );
    assert!(missing * 50 < samples, "{rec}");
    // The router's rules let the viewer ask the loop for its history (loop.history_s): the
    // samples the loop published before the viewer started are in the recording.
    assert!(rec["backfilled"].as_u64().unwrap_or(0) > 0, "{rec}");
}

/// Every loop sample seen by a therapist session.
fn watch(
    session: &zenoh::Session,
    unit: &str,
) -> (Arc<Mutex<Vec<bws_messages::Sample>>>, impl Drop) {
    let seen = Arc::new(Mutex::new(Vec::new()));
    let s = seen.clone();
    let sub = zenoh::Wait::wait(session.declare_subscriber(keys::samples(unit)).callback(
        move |m| {
            if let Ok(b) = bws_messages::decode::<SampleBatch>(&m.payload().to_bytes()) {
                s.lock().expect("l").extend(b.samples);
            }
        },
    ))
    .expect("subscribe");
    (seen, sub)
}

async fn wait_for(what: &str, secs: u64, pred: impl Fn() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(secs);
    while !pred() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_the_right_roles_get_through() {
    let dir = TempDir::new("secroles");
    let cfg = TestConfig::write_secure(&dir.0, &unique_unit("secroles"));
    let args: Vec<String> = vec![
        "--config".into(),
        cfg.path.display().to_string(),
        "up".into(),
        "--quiet".into(),
    ];
    let mut up =
        tokio::task::spawn_blocking(move || Service::start("bws", &args, Duration::from_secs(120)))
            .await
            .expect("up");
    let conf = cfg.path.display().to_string();
    let ctl = |a: &[&str]| {
        let mut all = vec!["--config", conf.as_str(), "ctl"];
        all.extend_from_slice(a);
        let all: Vec<String> = all.iter().map(|s| s.to_string()).collect();
        let d = dir.0.clone();
        async move {
            tokio::task::spawn_blocking(move || {
                let refs: Vec<&str> = all.iter().map(String::as_str).collect();
                bws_in(&d, &refs, Duration::from_secs(60))
            })
            .await
            .expect("ctl")
        }
    };

    // The therapist, with certificate and password, runs a session.
    for a in [
        &["ramp", "200N/s"][..],
        &["patient", "75kg"],
        &["set", "100N"],
        &["start"],
    ] {
        let r = ctl(a).await;
        assert_eq!(r.code, Some(0), "{a:?}: {}{}", r.stdout, r.stderr);
    }
    let therapist = cfg
        .session_as("therapist", true, true)
        .await
        .expect("therapist");
    let (seen, _sub) = watch(&therapist, &cfg.unit);
    wait_for("100 N", 30, || {
        seen.lock()
            .expect("l")
            .last()
            .is_some_and(|s| (s.reference_n - 100.0).abs() < 1e-9)
    })
    .await;

    // Refused at the door: no password, a wrong password, a missing certificate file, a
    // certificate from another CA, no client certificate.
    let e = cfg
        .session_as("therapist", true, false)
        .await
        .expect_err("no password");
    eprintln!("no password: {e}");
    let bad = dir.0.join("bad");
    std::fs::create_dir_all(&bad).expect("dir");
    for f in ["ca.pem", "therapist.pem", "therapist-key.pem"] {
        std::fs::copy(cfg.certs.as_ref().expect("certs").join(f), bad.join(f)).expect("copy");
    }
    std::fs::write(bad.join("therapist.password"), "guessed").expect("write");
    let e = cfg
        .clone_with_certs(&bad)
        .session_as("therapist", true, true)
        .await
        .expect_err("wrong password");
    eprintln!("wrong password: {e}");
    let e = cfg
        .session_as("nobody", true, true)
        .await
        .expect_err("no certificate");
    assert!(e.contains("nobody.pem"), "{e}");
    // The right password but a certificate from another CA: the TLS handshake fails.
    let other = dir.0.join("other-ca");
    let out = std::process::Command::new("bash")
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../config/zenoh/make-certs.sh"
        ))
        .arg(&other)
        .output()
        .expect("make-certs");
    assert!(out.status.success());
    std::fs::copy(
        cfg.certs
            .as_ref()
            .expect("certs")
            .join("therapist.password"),
        other.join("therapist.password"),
    )
    .expect("copy");
    let e = cfg
        .clone_with_certs(&other)
        .session_as("therapist", true, true)
        .await
        .expect_err("foreign CA");
    eprintln!("foreign CA: {e}");
    // The right password and CA but no client certificate: mutual TLS refuses it.
    let mut c = zenoh::Config::default();
    let certs = cfg.certs.clone().expect("certs");
    let pw = std::fs::read_to_string(certs.join("therapist.password")).expect("pw");
    for (k, v) in [
        ("mode", "\"client\"".to_string()),
        (
            "connect/endpoints",
            format!("[\"{}\"]", cfg.router.clone().expect("router")),
        ),
        ("scouting/multicast/enabled", "false".into()),
        // Give up on a refused connection instead of retrying: a refusal is an error, and a
        // session that just hangs is not counted as one.
        ("connect/timeout_ms", "3000".into()),
        ("connect/exit_on_failure", "true".into()),
        (
            "transport/link/tls/root_ca_certificate",
            format!("\"{}\"", certs.join("ca.pem").display()),
        ),
        ("transport/auth/usrpwd/user", "\"therapist\"".into()),
        (
            "transport/auth/usrpwd/password",
            format!("\"{}\"", pw.trim()),
        ),
    ] {
        c.insert_json5(k, &v).expect(k);
    }
    let opened = tokio::time::timeout(Duration::from_secs(15), zenoh::open(c))
        .await
        .expect("the refused session must end in an error, not hang");
    assert!(
        opened.is_err(),
        "a client without a certificate must not open a session"
    );
    // ... and bws ctl with logins off (the access rules still on) is refused on load, naming
    // both keys: the router would otherwise deny every message without a word.
    let text =
        std::fs::read_to_string(&cfg.path)
            .expect("cfg")
            .replacen("auth = true", "auth = false", 1);
    let noauth = dir.0.join("noauth.toml");
    std::fs::write(&noauth, text).expect("write");
    let na = noauth.display().to_string();
    let d = dir.0.clone();
    let r = tokio::task::spawn_blocking(move || {
        bws_in(
            &d,
            &["--config", &na, "ctl", "--timeout-s", "2", "status"],
            Duration::from_secs(60),
        )
    })
    .await
    .expect("ctl");
    assert_ne!(r.code, Some(0), "{}", r.stdout);
    assert!(
        r.stderr.contains("zenoh.security.acl_file") && r.stderr.contains("zenoh.security.auth"),
        "{}",
        r.stderr
    );

    // Not the supervisor: a therapist's setpoints and estop never reach the loop. The
    // setpoints carry the supervisor's own epoch (the loop's statistics name it) and sequence
    // numbers spread so that one of them falls inside the loop's window: if the router let them
    // through, the loop would apply it.
    let (stats, _stats) = bws_system_tests::collect_stamped::<bws_messages::LoopStats>(
        &therapist,
        keys::stats(&cfg.unit),
    )
    .await;
    let last_epoch = || {
        stats
            .lock()
            .expect("l")
            .last()
            .map_or(0, |(_, st)| st.epoch)
    };
    wait_for("the loop's epoch", 20, || last_epoch() != 0).await;
    let epoch = last_epoch();
    let t0 = seen.lock().expect("l").last().map(|s| s.t_s).unwrap_or(0.0);
    for k in 1..=200u64 {
        therapist
            .put(
                keys::setpoint(&cfg.unit),
                encode(&Setpoint {
                    version: PROTOCOL_VERSION,
                    epoch,
                    seq: k * (bws_messages::MAX_SEQ_STEP / 2),
                    force_n: 150.0,
                }),
            )
            .await
            .expect("put");
    }
    therapist
        .put(
            keys::loop_estop(&cfg.unit),
            encode(&LoopCommand {
                version: PROTOCOL_VERSION,
                epoch,
                reason: "not the supervisor".into(),
                keep_fall: false,
            }),
        )
        .await
        .expect("put");
    // The viewer: may not publish, stop the motor or command the supervisor.
    let viewer = cfg.session_as("viewer", true, true).await.expect("viewer");
    viewer
        .put(
            keys::loop_estop(&cfg.unit),
            encode(&LoopCommand {
                version: PROTOCOL_VERSION,
                epoch,
                reason: "viewer".into(),
                keep_fall: false,
            }),
        )
        .await
        .expect("put");
    let fake = serde_json::json!({"version": 1, "unit": cfg.unit, "dropped_total": 0, "samples": [
        {"seq": 0, "t_s": 0.0, "reference_n": 12345.0, "force_n": 12345.0, "command_v": 0.0,
         "error_n": 0.0, "state": "tracking", "flags": 0}]});
    viewer
        .put(keys::samples(&cfg.unit), fake.to_string())
        .await
        .expect("put");
    let replies = viewer
        .get(keys::command(&cfg.unit))
        .payload(r#"{"version":1,"client":"viewer-intruder","command":"estop"}"#)
        .timeout(Duration::from_secs(2))
        .await
        .expect("get");
    assert!(
        tokio::time::timeout(Duration::from_secs(4), replies.recv_async())
            .await
            .map_or(true, |r| r.is_err()),
        "the viewer's command must not reach the supervisor"
    );
    // Two seconds of loop samples later: still 100 N, tracking, no estop, no fake sample.
    wait_for("2 s of samples", 20, || {
        seen.lock()
            .expect("l")
            .last()
            .is_some_and(|s| s.t_s > t0 + 2.0)
    })
    .await;
    {
        let s = seen.lock().expect("l");
        let after: Vec<_> = s.iter().filter(|x| x.t_s > t0).collect();
        assert!(
            after.iter().all(|x| (x.reference_n - 100.0).abs() < 1e-9),
            "setpoint moved"
        );
        assert!(
            after.iter().all(|x| x.flags & flags::ESTOP == 0),
            "motor stopped"
        );
        assert!(
            s.iter().all(|x| x.force_n != 12345.0),
            "the viewer's fake sample got through"
        );
    }
    let audit = std::fs::read_to_string(&cfg.audit).expect("audit");
    assert!(!audit.contains("viewer-intruder"), "{audit}");
    let r = ctl(&["status", "--json"]).await;
    let v: serde_json::Value = serde_json::from_str(r.stdout.trim()).expect("json");
    assert_eq!(v["status"]["state"], "supporting", "{v}");

    drop((_sub, therapist, viewer));
    up.signal(libc::SIGINT);
    assert_eq!(
        up.wait_exit(Duration::from_secs(60)),
        Some(0),
        "{}",
        up.stderr_text()
    );
}
