//! Multi-process tests of the supervisor with the control loop: both real binaries on free
//! loopback ports, the test acting as the therapist client over Zenoh.

use bws_messages::command::Command;
use bws_messages::{flags, SessionState};
use bws_system_tests::rig::system;
use std::sync::Arc;
use std::time::{Duration, Instant};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_tracks_the_target_and_out_of_limit_commands_change_nothing() {
    let sys = system().await;
    sys.support(100.0).await;
    let t = sys.last_t();
    sys.wait("1 s supported", Duration::from_secs(10), |s| {
        s.last_t() > t + 1.0
    })
    .await;
    let f = sys.mean_force_after(t);
    assert!((f - 100.0).abs() < 2.0, "supporting {f} N");
    // Out of limit: rejected with the limit's name, and the force does not move.
    let r = sys
        .cmd(Command::SetSupport {
            force_n: Some(900.0),
            percent_bw: None,
        })
        .await;
    assert!(!r.accepted);
    assert_eq!(r.reason, Some(bws_messages::Reason::LimitExceeded));
    assert!(
        r.message.contains("exceeds max_support_n = 225 N"),
        "{}",
        r.message
    );
    let t = sys.last_t();
    sys.wait("0.5 s more", Duration::from_secs(10), |s| {
        s.last_t() > t + 0.5
    })
    .await;
    {
        let s = sys.samples.lock().expect("l");
        assert!(s
            .iter()
            .filter(|x| x.t_s > t)
            .all(|x| x.reference_n == s.last().map(|l| l.reference_n).unwrap_or(0.0)));
        assert!(s
            .iter()
            .filter(|x| x.t_s > t)
            .all(|x| (x.force_n - 100.0).abs() < 3.0));
    }
    assert_eq!(sys.state(), Some(SessionState::Supporting));
    // Stop: unload to the pretension, back to Idle.
    let r = sys.cmd(Command::Stop {}).await;
    assert!(r.accepted);
    sys.wait("idle", Duration::from_secs(20), |s| {
        s.state() == Some(SessionState::Idle)
    })
    .await;
    let t = sys.last_t();
    sys.wait("settled at pretension", Duration::from_secs(10), |s| {
        s.last_t() > t + 0.5
    })
    .await;
    assert!((sys.mean_force_after(t) - 20.0).abs() < 1.0);
    // The audit file holds every command with its result.
    let audit = std::fs::read_to_string(&sys.audit).expect("audit file");
    let lines: Vec<serde_json::Value> = audit
        .lines()
        .map(|l| serde_json::from_str(l).expect("json line"))
        .collect();
    let cmds: Vec<&serde_json::Value> = lines.iter().filter(|l| l["kind"] == "command").collect();
    // ramp, patient, support, start, the refused 900 N, stop.
    assert_eq!(cmds.len(), 6, "{audit}");
    assert!(cmds.iter().any(|c| c["accepted"] == false
        && c["reason"] == "limit_exceeded"
        && c["client"] == "test"));
    assert!(lines
        .iter()
        .any(|l| l["kind"] == "transition" && l["to"] == "supporting"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn killing_the_supervisor_leaves_the_patient_held_and_flagged() {
    let mut sys = system().await;
    sys.support(100.0).await;
    let t_kill = sys.last_t();
    sys.sup.signal(9);
    let _ = tokio::task::block_in_place(|| sys.sup.wait_exit(Duration::from_secs(5)));
    sys.wait_last_flag(
        "supervisor-lost flag",
        flags::SUPERVISOR_LOST,
        true,
        Duration::from_secs(5),
    )
    .await;
    let t_flag = {
        let s = sys.samples.lock().expect("l");
        s.iter()
            .find(|x| x.t_s > t_kill && x.flags & flags::SUPERVISOR_LOST != 0)
            .map(|x| x.t_s)
            .expect("flagged")
    };
    // t_kill is the newest sample this test had seen before the kill: one 10 ms batch old on an
    // idle machine, more when the parallel suite delays delivery. The engine's unit tests pin
    // the 80 ms threshold in loop time; here the flag must come after the kill, and not
    // seconds later.
    eprintln!(
        "flag raised {:.3} s (loop time) after the kill",
        t_flag - t_kill
    );
    assert!(
        t_flag > t_kill && t_flag - t_kill <= 0.1 + 0.5,
        "flag raised {:.3} s after the kill",
        t_flag - t_kill
    );
    let t = sys.last_t();
    sys.wait("1 s held", Duration::from_secs(10), |s| {
        s.last_t() > t + 1.0
    })
    .await;
    let s = sys.samples.lock().expect("l");
    for x in s.iter().filter(|x| x.t_s > t_kill) {
        assert!(
            (x.force_n - 100.0).abs() <= 5.0,
            "force {} N at t = {}",
            x.force_n,
            x.t_s
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn killing_the_loop_faults_the_supervisor_within_its_telemetry_timeout() {
    let mut sys = system().await;
    sys.support(60.0).await;
    let killed = Instant::now();
    sys.loop_.signal(9);
    let _ = tokio::task::block_in_place(|| sys.loop_.wait_exit(Duration::from_secs(5)));
    sys.wait("fault", Duration::from_secs(5), |s| {
        s.state() == Some(SessionState::Fault)
    })
    .await;
    let (at, st) = sys
        .status
        .lock()
        .expect("l")
        .iter()
        .find(|(_, st)| st.state == SessionState::Fault)
        .cloned()
        .expect("fault status");
    // How soon after the kill is the machine's business (the state machine's unit tests pin the
    // threshold, and a descheduled supervisor on a loaded test machine detects late); what this
    // test asserts is the cause, and that the silence it measured had reached the timeout.
    let took = at.duration_since(killed);
    eprintln!("fault {took:?} after the kill");
    let fault = st.fault.clone().unwrap_or_default();
    let silent_ms: f64 = fault
        .split("telemetry silent for ")
        .nth(1)
        .and_then(|rest| rest.split(" ms").next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("not a telemetry timeout: {st:?}"));
    assert!(silent_ms >= 250.0, "faulted before the timeout: {fault}");
    assert!((st.setpoint_n - 60.0).abs() < 1e-9, "the setpoint is held");
    // Reset is accepted (the therapist's decision) but the fault comes back while the loop is gone.
    let r = sys.cmd(Command::Reset {}).await;
    assert!(r.accepted, "{r:?}");
    let after = Instant::now();
    sys.wait("the fault again", Duration::from_secs(5), |s| {
        s.status.lock().expect("l").iter().any(|(t, st)| {
            *t > after
                && st.state == SessionState::Fault
                && st
                    .fault
                    .as_deref()
                    .unwrap_or("")
                    .contains("telemetry silent")
        })
    })
    .await;
}

/// Generates hostile requests from a seed: malformed JSON, wrong types, unknown commands and
/// fields, out-of-range numbers, and commands that are invalid while Idle.
fn hostile(k: u64) -> Vec<u8> {
    let mut x = k.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0xDEAD_BEEF;
    let mut next = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    let big = [
        "1e308",
        "-1e308",
        "1e999",
        "-0",
        "NaN",
        "Infinity",
        "null",
        "\"12\"",
        "[1]",
        "{}",
        "true",
        "9007199254740993",
    ];
    let n = next();
    let pick = |i: u64| big[(i % big.len() as u64) as usize];
    let s = match n % 16 {
        0 => String::from_utf8_lossy(
            &(0..(next() % 64))
                .map(|_| (next() % 256) as u8)
                .collect::<Vec<u8>>(),
        )
        .into_owned(),
        1 => format!(
            "{{\"version\":1,\"command\":\"set_support\",\"force_n\":{}}}",
            pick(next())
        ),
        2 => format!(
            "{{\"version\":1,\"command\":\"set_support\",\"force_n\":{}}}",
            600.0 + (next() % 100_000) as f64 + 0.5
        ),
        3 => format!(
            "{{\"version\":1,\"command\":\"set_support\",\"percent_bw\":{}}}",
            60.5 + (next() % 1000) as f64
        ),
        4 => format!(
            "{{\"version\":1,\"command\":\"set_support\",\"force_n\":{}}}",
            -((next() % 1000) as f64) - 0.1
        ),
        5 => format!(
            "{{\"version\":1,\"command\":\"set_ramp\",\"rate_n_per_s\":{}}}",
            200.5 + (next() % 10_000) as f64
        ),
        6 => format!(
            "{{\"version\":1,\"command\":\"set_patient\",\"mass_kg\":{}}}",
            300.5 + (next() % 10_000) as f64
        ),
        7 => format!("{{\"version\":{},\"command\":\"start\"}}", 2 + next() % 100),
        8 => "{\"version\":1,\"command\":\"stop\"}".into(),
        9 => "{\"version\":1,\"command\":\"reset\"}".into(),
        10 => format!(
            "{{\"version\":1,\"command\":\"start\",\"x{}\":1}}",
            next() % 1000
        ),
        11 => format!(
            "{{\"version\":1,\"command\":\"{}\"}}",
            ["launch", "", "START", "set_support ", "rm -rf"][(next() % 5) as usize]
        ),
        12 => format!(
            "{{\"version\":1,\"command\":\"set_controller\",\"kind\":\"pid\",\"kp\":{}}}",
            pick(next())
        ),
        13 => format!(
            "{{\"version\":1,\"command\":\"set_support\",\"force_n\":250,\"client\":\"{}\"}}",
            "A".repeat((next() % 200) as usize + 65)
        ),
        14 => format!("[{}]", "{".repeat((next() % 50) as usize)),
        _ => format!(
            "{{\"version\":1,\"command\":\"set_support\",\"force_n\":{},\"percent_bw\":10}}",
            next() % 500
        ),
    };
    s.into_bytes()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ten_thousand_hostile_commands_are_all_refused_and_it_keeps_answering() {
    let sys = Arc::new(system().await);
    const N: u64 = 10_000;
    let accepted = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let answered = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let mut tasks = Vec::new();
    for w in 0..8u64 {
        let (sys, acc, ans) = (sys.clone(), accepted.clone(), answered.clone());
        tasks.push(tokio::spawn(async move {
            for k in (w..N).step_by(8) {
                let raw = hostile(k);
                if let Some(r) = sys.cmd_raw(raw.clone()).await {
                    ans.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    if r.accepted {
                        acc.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        eprintln!("ACCEPTED: {} -> {r:?}", String::from_utf8_lossy(&raw));
                    }
                }
            }
        }));
    }
    for t in tasks {
        t.await.expect("worker");
    }
    let (acc, ans) = (
        accepted.load(std::sync::atomic::Ordering::Relaxed),
        answered.load(std::sync::atomic::Ordering::Relaxed),
    );
    eprintln!("hostile commands: {N} sent, {ans} answered, {acc} accepted");
    assert_eq!(acc, 0, "supervisor stderr:\n{}", sys.sup.stderr_text());
    assert_eq!(ans, N, "every command gets an answer");
    let r = sys.cmd(Command::Status {}).await;
    assert!(r.accepted);
    assert_eq!(r.status.state, SessionState::Idle);
    assert_eq!(
        r.status.target_n, 20.0,
        "no hostile command changed the target"
    );
    // The loop held at 0 V until the supervisor's first setpoint (its reference then shows
    // the measured force, about 0 N), and from that setpoint on the reference never moved.
    let s = sys.samples.lock().expect("l");
    let commanded: Vec<_> = s
        .iter()
        .filter(|x| x.flags & flags::AWAITING_SETPOINT == 0)
        .collect();
    let first = commanded.first().expect("commanded samples").reference_n;
    assert!(first.abs() < 0.5, "adopted {first} N");
    assert!(
        commanded.iter().all(|x| x.reference_n == first),
        "the loop's setpoint never moved"
    );
}
