//! The therapist client against the real services: `bws ctl` (every action, rejections with
//! their reasons, a stopped supervisor, two clients at once), a supervisor restart while the
//! loop holds the patient, and the Python example of docs/protocol.md with the `eclipse-zenoh` package.

use bws_messages::{flags, SessionState};
use bws_system_tests::rig::{system, System};
use bws_system_tests::{bws_in, unique_unit, Run, TempDir, TestConfig};
use std::time::{Duration, Instant};

fn run_bws(all: &[String]) -> Run {
    let refs: Vec<&str> = all.iter().map(String::as_str).collect();
    bws_in(&std::env::temp_dir(), &refs, Duration::from_secs(30))
}

/// `bws ctl` against the rig's services.
async fn ctl_async(sys: &System, client: &str, args: &[&str]) -> Run {
    sys.ctl(client, args).await
}

#[test]
fn ctl_names_a_stopped_supervisor_and_does_not_hang() {
    let dir = TempDir::new("nosup");
    let cfg = TestConfig::write(&dir.0, &unique_unit("nosup"));
    let conf = cfg.path.display().to_string();
    let t0 = Instant::now();
    let r = bws_in(
        &dir.0,
        &["--config", &conf, "ctl", "--timeout-s", "1", "status"],
        Duration::from_secs(30),
    );
    assert_eq!(r.code, Some(3), "{}", r.stderr);
    assert!(r.stderr.contains("no supervisor answered"), "{}", r.stderr);
    assert!(
        r.stderr
            .contains(&format!("bws/{}/supervisor/command", cfg.unit)),
        "{}",
        r.stderr
    );
    assert!(r.stderr.contains(&cfg.endpoints[1]), "{}", r.stderr);
    // Bounded by the 30 s kill above; reported, not asserted, so a loaded machine cannot fail it.
    eprintln!("gave up after {:.1} s", t0.elapsed().as_secs_f64());
    // Typing errors are caught before anything is sent.
    let r = bws_in(
        &dir.0,
        &["--config", &conf, "ctl", "set", "30kg"],
        Duration::from_secs(30),
    );
    assert_eq!(r.code, Some(2));
    assert!(
        r.stderr.contains("250N or a share of body weight like 30%"),
        "{}",
        r.stderr
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ctl_runs_a_session_and_prints_every_reply() {
    let sys = system().await;
    let r = ctl_async(&sys, "nurse", &["patient", "80kg"]).await;
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert!(
        r.stdout.contains("accepted: patient mass 80 kg"),
        "{}",
        r.stdout
    );
    let r = ctl_async(&sys, "nurse", &["set", "25%"]).await;
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert!(r.stdout.contains("196.1 N"), "25 % of 80 kg: {}", r.stdout);
    let r = ctl_async(&sys, "nurse", &["set", "120N"]).await;
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let r = ctl_async(&sys, "nurse", &["ramp", "150N/s"]).await;
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let r = ctl_async(&sys, "nurse", &["start"]).await;
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    sys.wait("supporting", Duration::from_secs(20), |s| {
        s.state() == Some(SessionState::Supporting)
    })
    .await;
    // A rejection exits 1 and names the limit; the force does not move.
    let t = sys.last_t();
    let r = ctl_async(&sys, "nurse", &["set", "900N"]).await;
    assert_eq!(r.code, Some(1), "{}", r.stdout);
    assert!(
        r.stderr.contains("rejected (limit_exceeded)"),
        "{}",
        r.stderr
    );
    assert!(r.stderr.contains("max_support_n = 225 N"), "{}", r.stderr);
    let r = ctl_async(&sys, "nurse", &["ramp", "500N/s"]).await;
    assert_eq!(r.code, Some(1));
    assert!(r.stderr.contains("max_rate_n_per_s"), "{}", r.stderr);
    sys.wait("samples after the rejection", Duration::from_secs(5), |s| {
        s.last_t() > t + 0.5
    })
    .await;
    assert!((sys.mean_force_after(t) - 120.0).abs() < 2.0);
    // JSON replies for scripts.
    let r = ctl_async(&sys, "nurse", &["status", "--json"]).await;
    let v: serde_json::Value = serde_json::from_str(r.stdout.trim()).expect("json");
    assert_eq!(v["status"]["state"], "supporting");
    assert_eq!(v["status"]["target_n"], 120.0);
    // A sine profile, then a chirp that the acceleration limit refuses with the amplitude that fits.
    let r = ctl_async(
        &sys,
        "nurse",
        &["sine", "10N", "--hz", "0.5", "--seconds", "2"],
    )
    .await;
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let r = ctl_async(&sys, "nurse", &["chirp", "10N"]).await;
    assert_eq!(r.code, Some(1));
    assert!(
        r.stderr.contains("invalid_state"),
        "one profile at a time: {}",
        r.stderr
    );
    let r = ctl_async(&sys, "nurse", &["stop-profile"]).await;
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    sys.wait("back to supporting", Duration::from_secs(10), |s| {
        s.state() == Some(SessionState::Supporting)
    })
    .await;
    let r = ctl_async(&sys, "nurse", &["chirp", "10N"]).await;
    assert_eq!(r.code, Some(1));
    assert!(r.stderr.contains("accel_n_per_s2"), "{}", r.stderr);
    // watch prints live lines and ends on its own.
    let r = ctl_async(&sys, "nurse", &["watch", "--seconds", "1.5", "--hz", "4"]).await;
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let lines: Vec<&str> = r.stdout.lines().collect();
    assert!(lines.len() >= 2, "{}", r.stdout);
    assert!(
        lines
            .iter()
            .all(|l| l.contains("force") && l.contains("state supporting")),
        "{}",
        r.stdout
    );
    // Emergency stop and reset.
    let r = ctl_async(&sys, "nurse", &["estop"]).await;
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    sys.wait("estop", Duration::from_secs(5), |s| {
        s.state() == Some(SessionState::EmergencyStop)
    })
    .await;
    let r = ctl_async(&sys, "nurse", &["reset"]).await;
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let r = ctl_async(&sys, "nurse", &["stop"]).await;
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    sys.wait("idle", Duration::from_secs(20), |s| {
        s.state() == Some(SessionState::Idle)
    })
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_clients_at_once_are_both_answered_and_audited() {
    let sys = system().await;
    let run = |who: &'static str, n: usize| {
        let base = sys.ctl_args(who, &["set"]);
        std::thread::spawn(move || {
            (0..n)
                .map(|k| {
                    let mut a = base.clone();
                    a.push(format!("{}N", 100 + 10 * k));
                    run_bws(&a)
                })
                .collect::<Vec<Run>>()
        })
    };
    let (a, b) = (run("nurse-a", 5), run("nurse-b", 5));
    let (a, b) = (a.join().expect("a"), b.join().expect("b"));
    for r in a.iter().chain(&b) {
        assert_eq!(r.code, Some(0), "{}{}", r.stdout, r.stderr);
        assert!(
            r.stdout.contains("accepted: support target"),
            "{}",
            r.stdout
        );
    }
    // The supervisor's state is one of the values sent, and the audit log has all ten.
    let r = ctl_async(&sys, "nurse-c", &["status", "--json"]).await;
    let v: serde_json::Value = serde_json::from_str(r.stdout.trim()).expect("json");
    let target = v["status"]["target_n"].as_f64().expect("target");
    assert!(
        [100.0, 110.0, 120.0, 130.0, 140.0].contains(&target),
        "{target}"
    );
    let audit = std::fs::read_to_string(&sys.audit).expect("audit");
    for who in ["nurse-a", "nurse-b"] {
        let n = audit
            .lines()
            .filter(|l| l.contains(&format!("\"client\":\"{who}\"")) && l.contains("set_support"))
            .count();
        assert_eq!(n, 5, "{who} in\n{audit}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_supervisor_restart_keeps_the_patient_held_and_resumes_bumplessly() {
    let mut sys = system().await;
    sys.support(100.0).await;
    let t_kill = sys.last_t();
    sys.sup.signal(libc::SIGKILL);
    let _ = sys.sup.wait_exit(Duration::from_secs(5));
    sys.wait_last_flag(
        "the loop flags the lost supervisor",
        flags::SUPERVISOR_LOST,
        true,
        Duration::from_secs(5),
    )
    .await;
    sys.restart_supervisor().await;
    sys.wait(
        "the new supervisor holds in Fault",
        Duration::from_secs(20),
        |s| {
            s.status.lock().expect("l").last().is_some_and(|(_, st)| {
                st.state == SessionState::Fault
                    && st
                        .fault
                        .as_deref()
                        .is_some_and(|f| f.contains("held 100.0 N"))
            })
        },
    )
    .await;
    // The heartbeat is back: the loop tracks again, and it never let go of the patient.
    sys.wait_last_flag(
        "the loop tracks the new supervisor",
        flags::SUPERVISOR_LOST,
        false,
        Duration::from_secs(5),
    )
    .await;
    let worst = sys
        .samples
        .lock()
        .expect("l")
        .iter()
        .filter(|x| x.t_s > t_kill)
        .map(|x| (x.force_n - 100.0).abs())
        .fold(0.0, f64::max);
    assert!(
        worst < 5.0,
        "force left 100 N by {worst:.1} N across the restart"
    );
    // A therapist reset resumes the session where it is; new setpoints are accepted. The new
    // supervisor refuses it as `no_patient` for up to a second (SAFETY row 55): a therapist
    // resets again, and so does this test.
    let r = bws_system_tests::rig::again_while_no_patient(
        || ctl_async(&sys, "nurse", &["reset"]),
        |r| r.code == Some(1) && r.stderr.contains("rejected (no_patient)"),
    )
    .await;
    assert_eq!(r.code, Some(0), "{}{}", r.stdout, r.stderr);
    assert!(r.stdout.contains("state supporting"), "{}", r.stdout);
    let r = ctl_async(&sys, "nurse", &["set", "130N"]).await;
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    sys.wait("supporting 130 N", Duration::from_secs(20), |s| {
        s.state() == Some(SessionState::Supporting)
            && s.status
                .lock()
                .expect("l")
                .last()
                .is_some_and(|(_, st)| st.target_n == 130.0)
    })
    .await;
    let t = sys.last_t();
    sys.wait("samples", Duration::from_secs(5), |s| s.last_t() > t + 0.5)
        .await;
    assert!((sys.mean_force_after(t) - 130.0).abs() < 2.0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_documented_python_example_runs_against_the_system() {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/python/therapist.py");
    let text = std::fs::read_to_string(script).expect("example");
    let readme =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/protocol.md"))
            .expect("docs/protocol.md");
    assert!(
        readme.contains(text.trim()),
        "docs/protocol.md must show tests/python/therapist.py verbatim"
    );
    let sys = system().await;
    let python = bws_system_tests::python();
    let (unit, ep) = (sys.unit.clone(), sys.endpoints[1].clone());
    let out = tokio::task::spawn_blocking(move || {
        std::process::Command::new(python)
            .arg(script)
            .env("BWS_UNIT", unit)
            .env("BWS_CONNECT", ep)
            .output()
            .expect("python")
    })
    .await
    .expect("join");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("set 30 %: accepted"), "{stdout}");
    assert!(
        stdout.contains("set 900 N: rejected - support 900.0 N exceeds max_support_n = 225 N"),
        "{stdout}"
    );
    assert!(stdout.contains("target 220.6 N"), "{stdout}");
    assert!(stdout.contains("live status: state idle"), "{stdout}");
    let audit = std::fs::read_to_string(&sys.audit).expect("audit");
    assert!(audit.contains("\"client\":\"python-example\""));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_retransmitted_command_runs_once() {
    let sys = system().await;
    let patient = br#"{"version":1,"client":"nurse","request_id":"r-0","command":"set_patient","mass_kg":75}"#;
    assert!(sys.cmd_raw(patient.to_vec()).await.expect("reply").accepted);
    let start = br#"{"version":1,"client":"nurse","request_id":"r-1","command":"start"}"#;
    let first = sys.cmd_raw(start.to_vec()).await.expect("reply");
    assert!(first.accepted, "{first:?}");
    // The same request again (its reply was lost, say): the same answer, not a second start.
    let again = sys.cmd_raw(start.to_vec()).await.expect("reply");
    assert_eq!(again, first);
    // A new request is a new command: a second start is refused.
    let other = sys
        .cmd_raw(br#"{"version":1,"client":"nurse","request_id":"r-2","command":"start"}"#.to_vec())
        .await
        .expect("reply");
    assert!(!other.accepted);
    assert_eq!(other.reason, Some(bws_messages::Reason::InvalidState));
    let audit = std::fs::read_to_string(&sys.audit).expect("audit");
    let starts = audit
        .lines()
        .filter(|l| l.contains(r#"\"command\":\"start\""#) && l.contains("r-1"))
        .count();
    assert_eq!(starts, 1, "{audit}");
}
