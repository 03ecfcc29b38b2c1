//! The hazard table's multi-process tests (SAFETY.md): the real control loop and supervisor on
//! loopback, the test as therapist, rogue publisher and fault injector. Each test measures
//! what the patient feels: the largest change of the cable force in the 2 s after each
//! transition from the mean force of the 100 ms before it, which must stay within 5 % of the
//! support force, and, for every injected fault, that the loop holds the cable (0 V) in the
//! sample that detects it.

use bws_messages::command::{Command, Request};
use bws_messages::{encode, flags, keys, Sample, SessionState, Setpoint};
use bws_system_tests::rig::{system, system_with, System};
use std::time::{Duration, Instant};

/// Largest |force - F0| in the 2 s (2 000 samples) from sample index `at`, F0 being the mean
/// force of the 100 samples before it.
fn worst_change(s: &[Sample], at: usize) -> (f64, f64) {
    let at = at.min(s.len());
    let before = &s[at.saturating_sub(100)..at];
    assert!(!before.is_empty(), "no samples before the transition");
    let f0 = before.iter().map(|x| x.force_n).sum::<f64>() / before.len() as f64;
    let window = &s[at..(at + 2000).min(s.len())];
    let worst = window
        .iter()
        .map(|x| (x.force_n - f0).abs())
        .fold(0.0, f64::max);
    (worst, f0)
}

/// Waits for 2 s of samples after `at`, then checks the force stayed within 5 % of
/// `support_n`; returns the figure (N) and prints it for SAFETY.md.
async fn check_bumpless(sys: &System, what: &str, at: usize, support_n: f64) -> f64 {
    sys.wait_samples(at, 2000).await;
    let s = sys.samples_since(0);
    let (worst, f0) = worst_change(&s, at);
    eprintln!(
        "SAFETY {what}: largest force change {worst:.2} N around {f0:.1} N ({:.2} % of \
         {support_n} N)",
        100.0 * worst / support_n
    );
    assert!(
        worst <= 0.05 * support_n,
        "{what}: the force moved {worst:.1} N from {f0:.1} N (limit 5 % of {support_n} N)"
    );
    worst
}

/// Supports `force_n` and waits until the force has been steady for 0.5 s.
async fn settle(sys: &System) {
    let at = sys.sample_count();
    sys.wait_samples(at, 500).await;
}

/// Asks for `force_n` of support; it must be accepted.
async fn set_support(sys: &System, force_n: f64) {
    let r = cmd(
        sys,
        Command::SetSupport {
            force_n: Some(force_n),
            percent_bw: None,
        },
    )
    .await;
    assert!(r.accepted, "{r:?}");
}

/// The fault the supervisor's latest status names ("" if none).
fn current_fault(sys: &System) -> String {
    sys.status
        .lock()
        .expect("l")
        .last()
        .and_then(|(_, st)| st.fault.clone())
        .unwrap_or_default()
}

/// Sends `cmd` as the therapist client "safety-test".
async fn cmd(sys: &System, cmd: Command) -> bws_messages::CommandReply {
    sys.cmd_as("safety-test", cmd).await
}

/// A therapist's reset, again while a supervisor that just started refuses it as `no_patient`.
async fn reset(sys: &System) {
    let r = bws_system_tests::rig::again_while_no_patient(
        || cmd(sys, Command::Reset {}),
        |r| !r.accepted && r.reason == Some(bws_messages::Reason::NoPatient),
    )
    .await;
    assert!(r.accepted, "{r:?}");
}

async fn wait_state(sys: &System, st: SessionState) {
    sys.wait(&format!("{st:?}"), Duration::from_secs(20), |s| {
        s.state() == Some(st)
    })
    .await;
}

/// Starts a new control loop (the old one gone) and returns its first 2 s of samples and their
/// largest distance from `force_n`.
async fn restart_loop_under(sys: &mut System, force_n: f64) -> (Vec<Sample>, f64) {
    let at = sys.sample_count();
    sys.restart_loop().await;
    sys.wait_samples(at, 2000).await;
    let s = sys.samples_since(at);
    let worst = s
        .iter()
        .map(|x| (x.force_n - force_n).abs())
        .fold(0.0, f64::max);
    (s, worst)
}

/// Waits for a loop sample flagged `flag` after index `from` and checks the cable was held
/// (0 V) in that very sample; returns its index.
async fn held_on_detection(sys: &System, from: usize, flag: u32, what: &str) -> usize {
    let k = sys
        .wait_flag_since(what, from, flag, Duration::from_secs(20))
        .await;
    let s = sys.samples_since(from);
    assert_eq!(
        s[k].command_v, 0.0,
        "{what}: detected but still driving the motor"
    );
    assert!(
        s[k..(k + 50).min(s.len())]
            .iter()
            .all(|x| x.command_v == 0.0),
        "{what}: the motor moved after detection"
    );
    eprintln!(
        "SAFETY {what}: flagged {:?}, command 0 V from the detecting sample (seq {})",
        flags::names(s[k].flags & flags::DETECTED),
        s[k].seq
    );
    from + k
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_loop_that_restarts_under_200_n_holds_the_patient() {
    // The simulated harness starts hanging at 200 N, as when the loop (re)starts with a
    // patient in it: the loop must hold the cable until the supervisor commands it, and the
    // supervisor must take over at the measured force.
    let mut sys = system_with(&[("initial_force_n = 0.0", "initial_force_n = 200.0")]).await;
    // The loop's own start: held at 0 V until the supervisor's first setpoint.
    let ready_state = sys.loop_.ready["state"].clone();
    assert_eq!(ready_state, "awaiting_setpoint", "{}", sys.loop_.ready);
    wait_state(&sys, SessionState::Fault).await;
    let fault = current_fault(&sys);
    // "supervisor started while the control loop held 199.9 N: ..." (the measured force).
    let held: f64 = fault
        .split(" held ")
        .nth(1)
        .and_then(|rest| rest.split(" N").next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no held force in the fault: {fault}"));
    assert!((held - 200.0).abs() <= 10.0, "{fault}");
    settle(&sys).await;
    let first = sys.samples_since(0);
    let worst = first
        .iter()
        .map(|x| (x.force_n - 200.0).abs())
        .fold(0.0, f64::max);
    assert!(
        worst <= 10.0,
        "start under load moved the force {worst:.1} N"
    );
    let at = sys.sample_count();
    reset(&sys).await;
    wait_state(&sys, SessionState::Supporting).await;
    check_bumpless(&sys, "reset after a loaded start", at, 200.0).await;

    // kill -9 the loop while supporting; a new loop starts with the patient still at 200 N.
    sys.loop_.signal(9);
    let _ = tokio::task::block_in_place(|| sys.loop_.wait_exit(Duration::from_secs(5)));
    wait_state(&sys, SessionState::Fault).await;
    let (_, worst) = restart_loop_under(&mut sys, 200.0).await;
    eprintln!("SAFETY loop restart under 200 N: largest force change {worst:.2} N in 2 s");
    assert!(
        worst <= 10.0,
        "the restarted loop moved the force {worst:.1} N"
    );
    let fault = current_fault(&sys);
    assert!(
        fault.contains("restarted") || fault.contains("telemetry silent"),
        "{fault}"
    );
    let at = sys.sample_count();
    reset(&sys).await;
    wait_state(&sys, SessionState::Supporting).await;
    check_bumpless(&sys, "reset after a loop restart", at, 200.0).await;
}

/// One fault drill: support `support_n`, inject, see it held on detection, clear, reset,
/// check the reset is bumpless.
async fn drill(sys: &System, kind: &str, magnitude: f64, duration_s: f64, flag: u32) {
    settle(sys).await;
    let from = sys.sample_count();
    sys.inject(kind, magnitude, duration_s).await;
    if kind == "stuck" {
        // A stuck reading shows only when the cable moves: ask for more support.
        set_support(sys, 130.0).await;
    }
    held_on_detection(sys, from, flag, kind).await;
    wait_state(sys, SessionState::Fault).await;
    sys.inject("clear", 0.0, 0.0).await;
    // Let the reading settle (the drive or the sensor back), then reset.
    let t = sys.sample_count();
    sys.wait_samples(t, 300).await;
    let at = sys.sample_count();
    reset(sys).await;
    let s = sys.status.lock().expect("l").last().map(|(_, s)| s.force_n);
    check_bumpless(
        sys,
        &format!("reset after {kind}"),
        at,
        s.flatten().unwrap_or(100.0).max(100.0),
    )
    .await;
    // Back to 100 N for the next drill.
    back_to_support(sys, 100.0).await;
}

/// After a reset: out of fault, then supporting `force_n` again (a new session if the reset
/// left the supervisor idle).
async fn back_to_support(sys: &System, force_n: f64) {
    sys.wait("out of fault", Duration::from_secs(10), |s| {
        s.state() != Some(SessionState::Fault)
    })
    .await;
    let state = sys.state();
    if state == Some(SessionState::Idle) {
        sys.support(force_n).await;
    } else {
        set_support(sys, force_n).await;
        wait_state(sys, SessionState::Supporting).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sensor_faults_are_held_on_detection_and_reset_bumplessly() {
    let sys = system().await;
    sys.support(100.0).await;
    drill(&sys, "jump", 15.0, 0.0, flags::SENSOR_RATE).await;
    drill(&sys, "noise_burst", 20.0, 0.3, flags::SENSOR_RATE).await;
    drill(&sys, "dropout", 0.0, 0.2, flags::SENSOR_FAULT).await;
    drill(&sys, "drift", 20.0, 0.0, flags::MODEL_RESIDUAL).await;
    drill(&sys, "stuck", 0.0, 0.0, flags::SENSOR_STUCK).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cable_and_drive_faults_are_held_and_a_slip_is_wound_back_in() {
    let sys = system().await;
    sys.support(100.0).await;
    drill(&sys, "drive_fault", 0.0, 0.3, flags::HARDWARE_FAULT).await;
    drill(&sys, "cable_break", 0.0, 0.0, flags::CABLE_SLACK).await;
    // 0.1 m of cable slips: both force channels (sensor, drive) see the same drop, the
    // harness estimate rises (not a fall); the force loop winds the slip back in.
    settle(&sys).await;
    let from = sys.sample_count();
    sys.inject("slack", 0.1, 0.0).await;
    let t = sys.sample_count();
    sys.wait_samples(t, 1500).await;
    let s = sys.samples_since(from);
    let low = s
        .iter()
        .filter_map(|x| x.true_force_n)
        .fold(f64::INFINITY, f64::min);
    let back = s
        .iter()
        .position(|x| x.true_force_n.is_some_and(|f| f < 95.0))
        .and_then(|k| {
            s[k..]
                .iter()
                .position(|x| x.true_force_n.is_some_and(|f| (f - 100.0).abs() < 5.0))
                .map(|j| s[k + j].t_s - s[k].t_s)
        })
        .expect("the force came back within 5 %");
    eprintln!(
        "SAFETY slip of 0.1 m at 100 N: true force down to {low:.1} N, back within 5 % after \
         {:.0} ms",
        back * 1000.0
    );
    assert!(low > 40.0, "the slip took the force to {low} N");
    assert!(back < 0.5, "re-tensioned after {back} s");
    assert!(s.iter().all(|x| x.flags & flags::LATCHED == 0));
    assert_eq!(sys.state(), Some(SessionState::Supporting));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sitting_down_and_standing_up_is_neither_a_fault_nor_a_fall() {
    // The dynamic patient sits 0.45 m down onto a seat over 2.5 s and stands up again: the
    // harness moves further than any sensor fault the residual watches for (it compares the
    // sensor with the drive's force, which the motion moves alike).
    let sys = system().await;
    sys.support(100.0).await;
    // The therapist lets the patient sit (else the fall limit holds them 7 cm down, issue 24).
    let r = sys.cmd(Command::AllowSit {}).await;
    assert!(r.accepted, "{r:?}");
    let from = sys.sample_count();
    for mode in ["sit", "stand"] {
        sys.patient(mode).await;
        let t = sys.sample_count();
        sys.wait_samples(t, 4000).await;
    }
    let s = sys.samples_since(from);
    let z: Vec<f64> = s.iter().filter_map(|x| x.harness_m).collect();
    let lowest = z.iter().copied().fold(f64::INFINITY, f64::min);
    assert!(lowest < -0.4, "the patient sat down ({lowest} m)");
    assert!(z.last().is_some_and(|z| z.abs() < 0.02), "and stood up");
    let flagged = s.iter().fold(0, |a, x| a | (x.flags & flags::LATCHED));
    assert_eq!(flagged, 0, "{:?}", flags::names(flagged));
    assert_eq!(sys.state(), Some(SessionState::Supporting));
    let err = s
        .iter()
        .map(|x| (x.reference_n - x.force_n).abs())
        .fold(0.0, f64::max);
    eprintln!(
        "SAFETY sit down 0.45 m and stand up at 100 N: no fault, largest force error {err:.1} N"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn host_stalls_while_sitting_down_are_no_fall() {
    // The hypervisor stalls the whole machine now and then (this suite saw 250 ms); on waking,
    // the loop skips the periods it slept through. The simulated world is in the loop's process
    // and stalls with it: it must come back as it was left. It did not: the patient's posture
    // path ran on the loop's clock while the body moved one period per read, so each stall
    // moved the sit target ahead under a body standing still, which then dropped onto it like a
    // fall and was arrested (SAFETY row 40). Here both services stop together for 150 ms (below
    // the 250 ms telemetry timeout: a longer stall is a fault, rightly), four times in the sit.
    let sys = system().await;
    sys.support(100.0).await;
    let r = sys.cmd(Command::AllowSit {}).await;
    assert!(r.accepted, "{r:?}");
    let from = sys.sample_count();
    sys.patient("sit").await;
    for _ in 0..4 {
        // A stall every 0.4 s of loop samples (the 2.5 s sit crosses its fastest part).
        sys.wait_samples(sys.sample_count(), 400).await;
        sys.loop_.signal(libc::SIGSTOP);
        sys.sup.signal(libc::SIGSTOP);
        // The stall itself: a length of time is what is simulated here.
        tokio::time::sleep(Duration::from_millis(150)).await;
        sys.loop_.signal(libc::SIGCONT);
        sys.sup.signal(libc::SIGCONT);
    }
    sys.wait_samples(sys.sample_count(), 2000).await;
    let s = sys.samples_since(from);
    let lowest = s
        .iter()
        .filter_map(|x| x.harness_m)
        .fold(f64::INFINITY, f64::min);
    let flagged = s.iter().fold(0, |a, x| a | (x.flags & flags::LATCHED));
    assert_eq!(flagged, 0, "{:?}", flags::names(flagged));
    assert_eq!(sys.state(), Some(SessionState::Supporting));
    assert!(lowest < -0.4, "the patient sat down ({lowest} m)");
    let skipped = s.windows(2).filter(|w| w[1].t_s - w[0].t_s > 0.1).count();
    assert!(
        skipped >= 4,
        "the loop slept through the stalls ({skipped} gaps > 0.1 s)"
    );
    eprintln!("SAFETY sitting down through 4 host stalls of 150 ms at 100 N: no fault, no fall");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_controller_swap_is_bumpless() {
    // The loop swaps controllers only unloaded (below 5 N): start with 4 N on the cable.
    let sys = system_with(&[("initial_force_n = 0.0", "initial_force_n = 4.0")]).await;
    wait_state(&sys, SessionState::Idle).await;
    use bws_messages::ControllerKind::{Pid, TwoDof};
    for kind in [Pid, TwoDof, Pid] {
        settle(&sys).await;
        let at = sys.sample_count();
        let r = cmd(&sys, Command::set_controller(kind)).await;
        assert!(r.accepted, "{r:?}");
        // 5 % of the pretension a session would start with.
        check_bumpless(&sys, &format!("swap to {kind}"), at, 20.0).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_rogue_setpoint_neither_moves_the_force_nor_locks_the_supervisor_out() {
    let sys = system().await;
    sys.support(150.0).await;
    settle(&sys).await;
    let rogue = |epoch: u64, seq: u64, force_n: f64| {
        encode(&Setpoint {
            version: 1,
            epoch,
            seq,
            force_n,
        })
    };
    let at = sys.sample_count();
    // Another "supervisor" (epoch 1) and the real one's epoch, read off the wire: seq = MAX.
    for epoch in [1, sys.epoch] {
        sys.session
            .put(keys::setpoint(&sys.unit), rogue(epoch, u64::MAX, 0.0))
            .await
            .expect("put");
    }
    // A rogue heartbeat and reset of another epoch change nothing either.
    sys.session
        .put(
            keys::heartbeat(&sys.unit),
            encode(&bws_messages::Heartbeat {
                version: 1,
                epoch: 1,
                seq: 1,
                // Its patient is not taken either (the loop keeps the followed one's).
                patient: Some(bws_messages::PatientSettings {
                    mass_kg: 300.0,
                    fall_limit_m: 0.3,
                }),
            }),
        )
        .await
        .expect("put");
    check_bumpless(&sys, "rogue setpoint seq = u64::MAX, 0 N", at, 150.0).await;
    let s = sys.samples_since(at);
    let moved = s
        .iter()
        .map(|x| (x.reference_n - s[0].reference_n).abs())
        .fold(0.0, f64::max);
    assert!(moved < 1e-9, "the reference moved {moved} N");
    // The supervisor still commands the loop.
    set_support(&sys, 160.0).await;
    sys.wait("160 N tracked", Duration::from_secs(20), |s| {
        s.samples_since(at).last().is_some_and(|x| {
            (x.reference_n - 160.0).abs() < 1e-9 && (x.force_n - 160.0).abs() < 2.0
        })
    })
    .await;
    // An emergency stop, then a reset from another epoch: the loop stays stopped.
    let before = sys.sample_count();
    let r = cmd(&sys, Command::Estop {}).await;
    assert!(r.accepted, "{r:?}");
    // From the first sample that shows it (the supervisor confirmed on a sample this test's
    // own subscription may not have had yet: counting from here once failed under load).
    let k = sys
        .wait_sample("the estop shown", before, Duration::from_secs(5), |x| {
            x.flags & flags::ESTOP != 0
        })
        .await;
    let from = before + k;
    sys.session
        .put(
            keys::loop_reset(&sys.unit),
            encode(&bws_messages::LoopCommand {
                version: 1,
                epoch: 1,
                reason: "rogue".into(),
                keep_fall: false,
            }),
        )
        .await
        .expect("put");
    sys.wait_samples(from, 500).await;
    assert!(sys
        .samples_since(from)
        .iter()
        .all(|x| x.flags & flags::ESTOP != 0 && x.command_v == 0.0));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_estop_under_a_command_flood_is_confirmed_by_the_loop() {
    // The loop's heartbeat timeout is 80 ms in service; on a test machine running the parallel
    // suite's debug builds on two cores, the supervisor can be descheduled that long with no
    // flood at all. 400 ms still catches what this test is for: heartbeats queued behind the
    // 1 000 commands (each a parse, an audit line and a reply) would be late by far more.
    let sys = system_with(&[("heartbeat_timeout_ms = 80", "heartbeat_timeout_ms = 400")]).await;
    sys.support(150.0).await;
    settle(&sys).await;
    // 1 000 status queries in flight from a second session while the e-stop goes out.
    let flood_session = bws_system_tests::rig::client_session(sys.endpoints.clone()).await;
    let key = keys::command(&sys.unit);
    let mut flood = Vec::new();
    for k in 0..1000 {
        let (s, key) = (flood_session.clone(), key.clone());
        flood.push(tokio::spawn(async move {
            let body = Request::new(Command::Status {})
                .from_client("flood")
                .with_id(format!("f{k}"))
                .to_json();
            if let Ok(r) = s
                .get(&key)
                .payload(body.to_string())
                .timeout(Duration::from_secs(10))
                .await
            {
                let _ = tokio::time::timeout(Duration::from_secs(10), r.recv_async()).await;
            }
        }));
    }
    let at = sys.sample_count();
    let t0 = Instant::now();
    let r = cmd(&sys, Command::Estop {}).await;
    let took = t0.elapsed();
    assert!(r.accepted, "{r:?}");
    assert!(r.message.contains("confirmed"), "{}", r.message);
    assert_eq!(r.status.state, SessionState::EmergencyStop);
    eprintln!("SAFETY e-stop under a 1000-command flood: confirmed reply after {took:?}");
    // The reply says the loop showed the stop (the supervisor confirms on an ESTOP sample, as
    // its unit tests check); this test's own subscription may be a batch behind it.
    sys.wait("an ESTOP sample", Duration::from_secs(10), |s| {
        s.samples_since(at)
            .iter()
            .any(|x| x.flags & flags::ESTOP != 0)
    })
    .await;
    check_bumpless(&sys, "e-stop under a 1000-command flood", at, 150.0).await;
    // Heartbeats got through the flood as well: the loop never lost its supervisor.
    assert!(sys
        .samples_since(at)
        .iter()
        .all(|x| x.flags & flags::SUPERVISOR_LOST == 0));
    for f in flood {
        let _ = f.await;
    }
    let at = sys.sample_count();
    reset(&sys).await;
    check_bumpless(&sys, "reset after the e-stop", at, 150.0).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_reused_request_id_never_hides_an_estop_or_another_command() {
    let sys = system().await;
    sys.support(100.0).await;
    let with_id = |c: Command| Request::new(c).from_client("ui").with_id("r-1");
    let r = sys.request(with_id(Command::Status {})).await;
    assert!(r.accepted);
    // The same id for an e-stop: it runs (never answered from the cache).
    let r = sys.request(with_id(Command::Estop {})).await;
    assert!(r.accepted, "{r:?}");
    assert_eq!(r.status.state, SessionState::EmergencyStop);
    sys.wait_last_flag("loop e-stopped", flags::ESTOP, true, Duration::from_secs(5))
        .await;
    // And once more: a reused id with another command is refused, nothing done.
    let r = sys.request(with_id(Command::Reset {})).await;
    assert!(!r.accepted);
    assert_eq!(
        r.reason,
        Some(bws_messages::Reason::RequestIdReused),
        "{r:?}"
    );
    assert_eq!(r.status.state, SessionState::EmergencyStop);
    // A retransmission of the very first request gets its first answer.
    let r = sys.request(with_id(Command::Status {})).await;
    assert!(r.accepted);
    assert_eq!(r.message, "status");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_estop_the_loop_cannot_confirm_says_so() {
    let mut sys = system().await;
    sys.support(100.0).await;
    sys.loop_.signal(9);
    let _ = tokio::task::block_in_place(|| sys.loop_.wait_exit(Duration::from_secs(5)));
    let t0 = Instant::now();
    let r = cmd(&sys, Command::Estop {}).await;
    assert!(!r.accepted, "{r:?}");
    assert_eq!(
        r.reason,
        Some(bws_messages::Reason::LoopUnavailable),
        "{r:?}"
    );
    assert!(
        r.message.contains("no control-loop sample showed it"),
        "{}",
        r.message
    );
    assert_eq!(r.status.state, SessionState::EmergencyStop);
    // Answered after the confirmation window (1 s in the rig), not at once and not never.
    assert!(
        t0.elapsed() >= Duration::from_millis(900),
        "{:?}",
        t0.elapsed()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stalled_supervisor_does_not_step_the_setpoint() {
    // A stall longer than the telemetry timeout faults the supervisor (its setpoint frozen):
    // safe, and not what is tested here; the timeout is raised above the 0.5 s stall.
    let sys = system_with(&[("telemetry_timeout_ms = 250", "telemetry_timeout_ms = 1000")]).await;
    sys.support(50.0).await;
    set_support(&sys, 150.0).await;
    // Mid-ramp, the supervisor process is stopped for 0.5 s and continued.
    let t = sys.sample_count();
    sys.wait_samples(t, 300).await;
    let at = sys.sample_count();
    let pid = sys.sup.child.id().to_string();
    let run = |sig: &str| {
        std::process::Command::new("kill")
            .args([sig, &pid])
            .status()
            .expect("kill")
    };
    assert!(run("-STOP").success());
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert!(run("-CONT").success());
    sys.wait_samples(at, 1500).await;
    // Over any 100 ms the reference moves no more than the supervisor's ramp allows (200 N/s:
    // 20 N, plus a tick or two of scheduling jitter): the stalled time is not made up in one
    // tick, which the loop's own 400 N/s slew limit would turn into 40 N per 100 ms.
    let s = sys.samples_since(at);
    let step = s
        .windows(101)
        .filter(|w| (w[100].t_s - w[0].t_s - 0.1).abs() < 1e-6)
        .map(|w| (w[100].reference_n - w[0].reference_n).abs())
        .fold(0.0, f64::max);
    eprintln!("SAFETY supervisor stalled 0.5 s: largest reference change {step:.2} N per 100 ms");
    assert!(step <= 25.0, "reference moved {step:.2} N in 100 ms");
    // and the session went on: the ramp resumed where it was and reached the target.
    wait_state(&sys, SessionState::Supporting).await;
    assert!(sys
        .status
        .lock()
        .expect("l")
        .iter()
        .all(|(_, st)| st.fault.is_none()));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_second_supervisor_cannot_take_the_loop_from_a_live_one() {
    let sys = system().await;
    sys.support(100.0).await;
    settle(&sys).await;
    let at = sys.sample_count();
    // The same unit, another supervisor process (its own port and audit file), started by
    // mistake while the first one runs.
    let mut args = sys.sup_args.clone();
    let i = args.iter().position(|a| a == "--listen").expect("listen") + 1;
    args[i] = format!("tcp/127.0.0.1:{}", bws_system_tests::free_port());
    let i = args.iter().position(|a| a == "--audit").expect("audit") + 1;
    args[i] = format!("{}.second", args[i]);
    let second = tokio::task::spawn_blocking(move || {
        bws_system_tests::Service::start("bws-supervisor", &args, Duration::from_secs(60))
    })
    .await
    .expect("second supervisor");
    let second_epoch = second.ready["epoch"].as_u64().expect("epoch");
    assert_ne!(second_epoch, sys.epoch);
    check_bumpless(&sys, "a second supervisor starts", at, 100.0).await;
    // The loop still follows the first: the second one's setpoints (at the 100 N it adopted,
    // in fault) are ignored and the first one's epoch is the one in the loop's statistics.
    // (Both answer on the command key, so a therapist query may reach either: the second
    // refuses everything while in fault, and the loop ignores its resets.)
    let s = sys.samples_since(at);
    assert!(s.iter().all(|x| (x.reference_n - 100.0).abs() < 1e-9));
    // The second one knows: it faults on the loop's statistics naming the other epoch.
    let deadline = Instant::now() + Duration::from_secs(30);
    while !second.stderr_text().contains("follows another supervisor") {
        assert!(
            Instant::now() < deadline,
            "the second supervisor never noticed:\n{}",
            second.stderr_text()
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_supervisor_killed_and_restarted_under_load_never_moves_the_force() {
    let mut sys = system().await;
    sys.support(150.0).await;
    settle(&sys).await;
    let at = sys.sample_count();
    sys.sup.signal(9);
    let _ = tokio::task::block_in_place(|| sys.sup.wait_exit(Duration::from_secs(5)));
    sys.restart_supervisor().await;
    check_bumpless(&sys, "supervisor kill -9 and restart", at, 150.0).await;
    sys.wait("new supervisor in fault", Duration::from_secs(20), |s| {
        s.status.lock().expect("l").last().is_some_and(|(_, st)| {
            st.state == SessionState::Fault
                && st.fault.as_deref().unwrap_or_default().contains("150.")
        })
    })
    .await;
    // The loop follows the new supervisor's epoch.
    let at = sys.sample_count();
    reset(&sys).await;
    check_bumpless(&sys, "reset under the new supervisor", at, 150.0).await;
    set_support(&sys, 160.0).await;
    sys.wait(
        "160 N under the new supervisor",
        Duration::from_secs(20),
        |s| {
            s.samples_since(at)
                .last()
                .is_some_and(|x| (x.reference_n - 160.0).abs() < 1e-9)
        },
    )
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_reading_at_the_end_of_the_sensor_is_not_taken_for_a_force() {
    // 220 N is 2 N under the 230 N the paper's sensor can read: a 10 N glitch puts the reading
    // at the end of its travel.
    let sys = system().await;
    sys.support(220.0).await;
    settle(&sys).await;
    let from = sys.sample_count();
    sys.inject("jump", 10.0, 0.0).await;
    held_on_detection(&sys, from, flags::SENSOR_SATURATED, "saturated sensor").await;
    wait_state(&sys, SessionState::Fault).await;
}

/// The I/O node rigs take turns (each is three processes exchanging 2 000 frames/s in debug
/// builds besides the telemetry; two at once on two cores delayed readings by tens of ms).
static IO_RIGS: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

/// The I/O node's readings received after `since`, in order.
fn readings_since(sys: &System, since: Instant) -> Vec<(Instant, bws_messages::io::Reading)> {
    sys.readings
        .lock()
        .expect("l")
        .iter()
        .filter(|(t, _)| *t >= since)
        .copied()
        .collect()
}

/// Waits until the node has sent readings for `span` after `since`.
async fn wait_readings(sys: &System, since: Instant, span: Duration) {
    sys.wait("node readings", Duration::from_secs(20), |s| {
        readings_since(s, since)
            .last()
            .is_some_and(|(t, _)| t.duration_since(since) >= span)
    })
    .await;
}

/// The latest loop statistics' I/O link figures.
fn io_stats(sys: &System) -> bws_messages::IoLinkStats {
    sys.stats
        .lock()
        .expect("l")
        .iter()
        .rev()
        .find_map(|s| s.io.clone())
        .expect("loop statistics with I/O link figures")
}

/// Zenoh's link threads (`rx-*`, `tx-*`, `net-*`, `acc-*`) of process `pid`: name, scheduling
/// policy and real-time priority (`/proc/<pid>/task/*/stat` fields 41 and 40).
fn link_threads(pid: u32) -> Vec<(String, u32, u32)> {
    let Ok(dir) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return Vec::new();
    };
    dir.filter_map(|e| {
        let stat = std::fs::read_to_string(e.ok()?.path().join("stat")).ok()?;
        let (head, rest) = stat.rsplit_once(')')?;
        let name = head.split_once('(')?.1.to_string();
        if !["rx-", "tx-", "net-", "acc-"]
            .iter()
            .any(|p| name.starts_with(p))
        {
            return None;
        }
        // `rest` starts at field 3.
        let f: Vec<&str> = rest.split_whitespace().collect();
        Some((name, f.get(38)?.parse().ok()?, f.get(37)?.parse().ok()?))
    })
    .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_io_links_zenoh_threads_run_at_the_link_priority_in_the_loop_and_the_node() {
    // SAFETY row 59: time-shared, Zenoh's receive and transmit threads waited behind the
    // host's other work for 10 ms and more, a stale reading (sensor_fault) for the loop and a
    // watchdog trip for the node, in the middle of a session. SAFETY row 64: the link's
    // sockets are watched by the thread of the runtime that connected (the loop: `net-*`) or
    // accepted (the node: `acc-*`) them, which wakes the receive threads for every frame.
    let _turn = IO_RIGS.lock().await;
    use bws_system_tests::rig::{system_on, Node};
    let sys = system_on(&[], Some(Node::Sea)).await;
    let node = sys.node.as_ref().expect("node");
    assert_eq!(node.ready["link_fifo_priority"], 70, "{}", node.ready);
    for (who, pid, watcher) in [
        ("loop", sys.loop_.child.id(), "net-"),
        ("node", node.child.id(), "acc-"),
    ] {
        sys.wait(
            &format!("the {who}'s Zenoh link threads (rx, tx, {watcher}) at SCHED_FIFO 70"),
            Duration::from_secs(10),
            |_| {
                let t = link_threads(pid);
                ["rx-", "tx-", watcher]
                    .iter()
                    .all(|p| t.iter().any(|x| x.0.starts_with(p)))
                    && t.iter().all(|&(_, policy, prio)| policy == 1 && prio == 70)
            },
        )
        .await;
        eprintln!("{who} link threads: {:?}", link_threads(pid));
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_loop_killed_under_200_n_leaves_the_io_node_holding_and_a_new_loop_adopts_the_force() {
    let _turn = IO_RIGS.lock().await;
    use bws_messages::io::faults;
    use bws_system_tests::rig::{system_on, Node};
    // The patient hangs at 200 N in the I/O node's own process (bws-sea-node): killing the
    // loop does not restart the patient, as on a real unit.
    let mut sys = system_on(
        &[("initial_force_n = 0.0", "initial_force_n = 200.0")],
        Some(Node::Sea),
    )
    .await;
    assert_eq!(
        sys.loop_.ready["hardware"], "io-node",
        "{}",
        sys.loop_.ready
    );
    wait_state(&sys, SessionState::Fault).await;
    // The supervisor can be in fault (it saw the loop's first samples) before this test's own
    // subscriber has any: the force before the reset is judged on the test's samples.
    sys.wait_samples(0, 100).await;
    let at = sys.sample_count();
    reset(&sys).await;
    wait_state(&sys, SessionState::Supporting).await;
    check_bumpless(&sys, "io node: reset after a loaded start", at, 200.0).await;

    // kill -9 the loop: the node drives its last command for io.command_hold_ms (5 ms), then
    // 0 V, and its watchdog trips (500 ms in the test rig); the patient stays within 5 % of
    // 200 N.
    let killed = Instant::now();
    sys.loop_.signal(9);
    let _ = tokio::task::block_in_place(|| sys.loop_.wait_exit(Duration::from_secs(5)));
    wait_readings(&sys, killed, Duration::from_millis(1500)).await;
    // (the watchdog is the rig's 500 ms; the force is judged over all 1.5 s)
    let r = readings_since(&sys, killed);
    let worst = r
        .iter()
        .map(|(_, x)| (f64::from(x.force_n) - 200.0).abs())
        .fold(0.0, f64::max);
    let tripped = r
        .iter()
        .find(|(_, x)| x.faults & faults::WATCHDOG != 0)
        .map(|(t, x)| (t.duration_since(killed), *x))
        .expect("the node's watchdog tripped");
    eprintln!(
        "SAFETY io node, loop killed under 200 N: watchdog after {:?}, force within {worst:.2} N \
         over 1.5 s",
        tripped.0
    );
    let worst_at = r
        .iter()
        .max_by(|a, b| {
            (f64::from(a.1.force_n) - 200.0)
                .abs()
                .total_cmp(&(f64::from(b.1.force_n) - 200.0).abs())
        })
        .map(|(t, x)| (t.duration_since(killed), *x));
    assert!(
        worst <= 10.0,
        "the node let the force move {worst:.1} N: {worst_at:?}"
    );
    assert_eq!(tripped.1.output_v, 0.0, "the tripped node drives 0 V");
    assert!(
        r.iter()
            .skip_while(|(_, x)| x.faults & faults::WATCHDOG == 0)
            .all(|(_, x)| x.output_v == 0.0 && x.faults & faults::WATCHDOG != 0),
        "once tripped the node holds at 0 V until a new loop commands it"
    );
    let holding = r
        .iter()
        .find(|(_, x)| x.faults & faults::HOLDING != 0)
        .expect("the node held at 0 V before the watchdog");
    assert_eq!(holding.1.output_v, 0.0);

    // A new loop (a new session) adopts the held force: no fault of its own from the old
    // watchdog bit, no force change; the supervisor resumes after a reset.
    wait_state(&sys, SessionState::Fault).await;
    let (s, worst) = restart_loop_under(&mut sys, 200.0).await;
    eprintln!("SAFETY io node, new loop under 200 N: largest force change {worst:.2} N in 2 s");
    assert!(worst <= 10.0, "the new loop moved the force {worst:.1} N");
    assert!(
        s.iter().all(|x| x.flags & flags::DETECTED == 0),
        "the old loop's watchdog is not the new loop's fault: {:?}",
        s.iter()
            .map(|x| flags::names(x.flags))
            .find(|f| !f.is_empty())
    );
    let at = sys.sample_count();
    reset(&sys).await;
    wait_state(&sys, SessionState::Supporting).await;
    check_bumpless(&sys, "io node: reset after a loop restart", at, 200.0).await;
    let io = io_stats(&sys);
    eprintln!(
        "io link: round trip p50 {} µs p99 {} µs, reading age p50 {} µs p99 {} µs",
        io.round_trip_p50_us, io.round_trip_p99_us, io.reading_age_p50_us, io.reading_age_p99_us
    );
    assert!(io.readings > 1000 && io.round_trip_p50_us > 0.0, "{io:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_io_node_watchdog_stale_readings_and_sequence_gaps_each_hold_the_cable() {
    let _turn = IO_RIGS.lock().await;
    use bws_messages::io::faults;
    use bws_system_tests::rig::{system_on, Node};
    let sys = system_on(&[], Some(Node::Sea)).await;
    sys.support(100.0).await;
    // A stalled link: no readings for 2 s (io.max_reading_age_ms is 1 s in the rig).
    // A sequence gap: 500 readings skipped (io.max_missed is 100 in the rig).
    let stale = |io: &bws_messages::IoLinkStats| io.stale_periods;
    let gaps = |io: &bws_messages::IoLinkStats| io.gap_events;
    for (kind, magnitude, duration_s, cause, count) in [
        ("io_stall", 0.0, 2.0, "stale", &stale as &dyn Fn(&_) -> u64),
        ("io_gap", 500.0, 0.0, "gap", &gaps),
    ] {
        settle(&sys).await;
        let before = count(&io_stats(&sys));
        let from = sys.sample_count();
        sys.inject(kind, magnitude, duration_s).await;
        held_on_detection(&sys, from, flags::SENSOR_FAULT, kind).await;
        wait_state(&sys, SessionState::Fault).await;
        sys.wait(
            &format!("loop statistics counting {cause}"),
            Duration::from_secs(10),
            |s| {
                s.stats
                    .lock()
                    .expect("l")
                    .last()
                    .and_then(|st| st.io.as_ref())
                    .is_some_and(|io| count(io) > before)
            },
        )
        .await;
        // The link back: 300 ms of readings after the fault was seen (a stall outlasts the
        // loop's staleness limit; a reset before its end would fault again).
        let n0 = sys.readings.lock().expect("l").len();
        sys.wait("readings again", Duration::from_secs(20), |s| {
            s.readings.lock().expect("l").len() >= n0 + 300
        })
        .await;
        let t = sys.sample_count();
        sys.wait_samples(t, 300).await;
        // What the patient felt across the fault: the loop did not control on the frozen
        // reading (0 V once it was older than io.command_hold_ms), so the force the readings
        // show afterwards is the force before.
        let mean = |s: &[Sample]| s.iter().map(|x| x.force_n).sum::<f64>() / s.len() as f64;
        let all = sys.samples_since(0);
        let f_before = mean(&all[from.saturating_sub(100)..from]);
        let f_after = mean(&all[all.len() - 100..]);
        eprintln!("SAFETY {kind}: force {f_before:.1} N before, {f_after:.1} N after");
        assert!(
            (f_after - f_before).abs() <= 5.0,
            "{kind}: the force moved from {f_before:.1} N to {f_after:.1} N"
        );
        let at = sys.sample_count();
        reset(&sys).await;
        check_bumpless(&sys, &format!("io node: reset after {kind}"), at, 100.0).await;
        back_to_support(&sys, 100.0).await;
    }
    // The node's watchdog: the loop frozen (SIGSTOP) for 2.5 s sends no commands; the node
    // holds at 0 V within its watchdog; the loop, thawed, sees its own commands timed out
    // (or its readings stale) and holds too.
    settle(&sys).await;
    let from = sys.sample_count();
    let f0 = sys
        .samples_since(from - 100)
        .iter()
        .map(|x| x.force_n)
        .sum::<f64>()
        / 100.0;
    let frozen = Instant::now();
    sys.loop_.signal(libc::SIGSTOP);
    wait_readings(&sys, frozen, Duration::from_millis(2500)).await;
    sys.loop_.signal(libc::SIGCONT);
    let r = readings_since(&sys, frozen);
    let trip = r
        .iter()
        .position(|(_, x)| x.faults & faults::WATCHDOG != 0)
        .expect("the node's watchdog tripped while the loop was frozen");
    assert!(r[trip..]
        .iter()
        .take_while(|(_, x)| x.faults & faults::WATCHDOG != 0)
        .all(|(_, x)| x.output_v == 0.0));
    let worst = r
        .iter()
        .map(|(_, x)| (f64::from(x.force_n) - f0).abs())
        .fold(0.0, f64::max);
    eprintln!(
        "SAFETY io node watchdog: tripped {:?} after the freeze, force within {worst:.2} N of \
         {f0:.1} N",
        r[trip].0.duration_since(frozen)
    );
    assert!(worst <= 5.0, "the node let the force move {worst:.1} N");
    held_on_detection(
        &sys,
        from,
        flags::HARDWARE_FAULT | flags::SENSOR_FAULT,
        "thawed loop",
    )
    .await;
    wait_state(&sys, SessionState::Fault).await;
    let t = sys.sample_count();
    sys.wait_samples(t, 300).await;
    let at = sys.sample_count();
    reset(&sys).await;
    check_bumpless(&sys, "io node: reset after the watchdog", at, 100.0).await;
}
