//! Multi-process fall drills: the real control loop (simulated SEA with the dynamic patient),
//! supervisor and viewer on loopback. The patient's legs give way through `sim/patient`; the
//! loop catches and holds them, the supervisor enters `fall_arrested`, the therapist lowers
//! them to the floor or, once they stand again, resumes; the recording shows the patient's
//! height. Figures are the simulation's truth carried in the samples (`true_force_n`,
//! `harness_m`).

use bws_messages::command::Command;
use bws_messages::{flags, LoopState, SessionState};
use bws_system_tests::rig::{system, system_on, Node, System};
use bws_system_tests::{free_port, read_back, Service, TempDir};
use std::time::Duration;

/// 30 % of the default 75 kg patient's weight, N.
const SUPPORT_N: f64 = 220.0;
const WEIGHT_N: f64 = 75.0 * 9.806_65;

/// Sends `cmd` as the therapist client "fall-test".
async fn cmd(sys: &System, cmd: Command) -> bws_messages::CommandReply {
    sys.cmd_as("fall-test", cmd).await
}

async fn wait_state(sys: &System, st: SessionState, secs: u64) {
    sys.wait(&format!("{st:?}"), Duration::from_secs(secs), |s| {
        s.state() == Some(st)
    })
    .await;
}

/// Supports the patient at 30 % and lets them stand for a second; returns the sample index
/// and the true harness height there.
async fn supported(sys: &System) -> (usize, f64) {
    sys.support(SUPPORT_N).await;
    let t = sys.sample_count();
    sys.wait_samples(t, 1000).await;
    let from = sys.sample_count();
    let z0 = sys.samples_since(from - 1)[0]
        .harness_m
        .expect("simulated height");
    (from, z0)
}

/// Makes the patient fall and waits for the loop's arrest and the supervisor's state.
async fn fall(sys: &System, from: usize, z0: f64) -> usize {
    fall_of(sys, from, z0, WEIGHT_N, 0.12).await.0
}

/// [`fall`] of a patient weighing `weight_n`, dropping less than `max_drop_m`; the index of
/// the `FALL` sample and the largest drop (true height), m.
async fn fall_of(
    sys: &System,
    from: usize,
    z0: f64,
    weight_n: f64,
    max_drop_m: f64,
) -> (usize, f64) {
    sys.patient("fall").await;
    let k = sys
        .wait_sample("FALL flag", from, Duration::from_secs(20), |x| {
            x.flags & flags::FALL != 0
        })
        .await;
    wait_state(sys, SessionState::FallArrested, 20).await;
    // Let the catch settle, then read the figures off the true height and force.
    let t = sys.sample_count();
    sys.wait_samples(t, 1500).await;
    let s = sys.samples_since(from);
    let drop = s
        .iter()
        .filter_map(|x| x.harness_m)
        .map(|z| z0 - z)
        .fold(0.0, f64::max);
    let peak = s.iter().filter_map(|x| x.true_force_n).fold(0.0, f64::max);
    eprintln!(
        "SAFETY fall at {SUPPORT_N} N of {:.0} kg: FALL after {:.0} ms, max drop {:.1} cm, peak \
         {:.0} N = {:.2} x body weight",
        weight_n / 9.806_65,
        (s[k].t_s - s[0].t_s) * 1000.0,
        drop * 100.0,
        peak,
        peak / weight_n
    );
    // The offline figures (fall-report) are 9.8 cm and 1.76 x at 75 kg, 10.9 cm and 1.70 x at
    // 95 kg; the same code runs here.
    assert!(drop < max_drop_m, "dropped {drop} m");
    assert!(peak < 1.9 * weight_n, "peak {peak} N");
    let last = *s.last().expect("sample");
    assert_eq!(last.state, LoopState::Arrested);
    assert!(
        (last.true_force_n.expect("true force") - weight_n).abs() < 0.05 * weight_n,
        "held {last:?}"
    );
    let st = sys
        .status
        .lock()
        .expect("l")
        .last()
        .expect("status")
        .1
        .clone();
    assert!(st.fault.as_deref().unwrap_or("").contains("fall"), "{st:?}");
    // What the therapist sees.
    let r = sys.ctl("fall-test", &["status"]).await;
    assert!(
        r.stdout.contains("state fall_arrested") && r.stdout.contains("FAULT: fall"),
        "{}",
        r.stdout
    );
    (k, drop)
}

/// Lowers the caught patient at 10 cm/s until the loop holds again (cable force below
/// `fall.lowered_force_n`); returns the sample index of the command, and the indices (from
/// it) where lowering began and where it ended.
async fn lower(sys: &System, secs: u64) -> (usize, usize, usize) {
    let at = sys.sample_count();
    // As a therapist would: `bws ctl lower --rate 10cm/s`.
    let r = sys.ctl("fall-test", &["lower", "--rate", "10cm/s"]).await;
    assert_eq!(r.code, Some(0), "{}{}", r.stdout, r.stderr);
    assert!(r.stdout.contains("lowering at 0.1 m/s"), "{}", r.stdout);
    let k = sys
        .wait_sample("lowering", at, Duration::from_secs(10), |x| {
            x.state == LoopState::Lowering
        })
        .await;
    let done = sys
        .wait_sample("lowered", at + k, Duration::from_secs(secs), |x| {
            x.state == LoopState::Arrested
        })
        .await;
    (at, k, done)
}

/// A viewer recording the unit to `rrd`.
fn viewer(sys: &System, rrd: &std::path::Path) -> Service {
    let args = vec![
        "--unit".into(),
        sys.unit.clone(),
        "--listen".into(),
        format!("tcp/127.0.0.1:{}", free_port()),
        "--connect".into(),
        sys.endpoints[0].clone(),
        "--save".into(),
        rrd.display().to_string(),
    ];
    Service::start("bws-viewer", &args, Duration::from_secs(60))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fall_is_caught_held_lowered_to_the_floor_and_recorded() {
    let sys = system().await;
    let dir = TempDir::new(&sys.unit);
    let rrd = dir.0.join("fall.rrd");
    let path = rrd.clone();
    let sys_ref = &sys;
    let mut view = tokio::task::block_in_place(|| viewer(sys_ref, &path));
    let (from, z0) = supported(&sys).await;
    fall(&sys, from, z0).await;
    // Resuming a patient who hangs in the harness is refused, with the reason.
    let r = cmd(&sys, Command::Resume {}).await;
    assert!(!r.accepted);
    assert_eq!(
        r.reason,
        Some(bws_messages::Reason::PatientNotStanding),
        "{r:?}"
    );
    // Lowering faster than supervisor.max_lower_rate_m_per_s is refused.
    let r = cmd(&sys, Command::Lower { rate_m_per_s: 0.5 }).await;
    assert_eq!(r.reason, Some(bws_messages::Reason::LimitExceeded), "{r:?}");
    // On the floor: the winch holds again once the cable force is below fall.lowered_force_n.
    let (at, k, done) = lower(&sys, 60).await;
    let s = sys.samples_since(at);
    let lowering = &s[k..k + done + 1];
    let peak = lowering
        .iter()
        .filter_map(|x| x.true_force_n)
        .fold(0.0, f64::max);
    let floor = lowering.last().and_then(|x| x.harness_m).expect("height");
    let secs = lowering.last().expect("s").t_s - lowering[0].t_s;
    eprintln!(
        "SAFETY lowering at 10 cm/s: on the floor after {secs:.1} s, harness {:.1} cm, peak \
         {peak:.0} N",
        floor * 100.0
    );
    // Within the arrest's force limit (fall.peak_force_pct_bw, 130 %): the catch may still ring.
    assert!(peak < 1.3 * WEIGHT_N, "lowering peaked at {peak} N");
    assert!((floor - z0 + 0.9).abs() < 0.05, "on the floor at {floor} m");
    assert!(lowering.last().expect("s").force_n < 35.0);
    assert_eq!(sys.state(), Some(SessionState::FallArrested));

    // The patient on the floor: the session ends, the loop back to force control.
    let at = sys.sample_count();
    let r = cmd(&sys, Command::Stop {}).await;
    assert!(r.accepted, "{r:?}");
    assert_eq!(r.status.state, SessionState::Idle);
    sys.wait_sample("force control again", at, Duration::from_secs(10), |x| {
        x.flags & flags::FALL == 0 && x.state == LoopState::Tracking
    })
    .await;
    let audit = std::fs::read_to_string(&sys.audit).expect("audit");
    assert!(
        audit.contains("lowering at 0.1 m/s until the patient is on the floor"),
        "the lowering is audited:\n{audit}"
    );
    // The recording has the patient's height through it all.
    view.signal(15);
    let code = tokio::task::block_in_place(|| view.wait_exit(Duration::from_secs(60)));
    assert_eq!(code, Some(0), "viewer: {}", view.stderr_text());
    let rec = tokio::task::block_in_place(|| read_back(&rrd));
    let h = rec["series"]["/patient/height"]
        .as_array()
        .expect("height series");
    let lowest = h
        .iter()
        .filter_map(|r| r[2].as_f64())
        .fold(f64::INFINITY, f64::min);
    assert!(lowest < z0 - 0.85, "lowest recorded height {lowest} m");
    assert!(rec["series"]["/patient/height_estimate"]
        .as_array()
        .is_some_and(|r| !r.is_empty()));
    assert!(rec["series"]["/force/true"]
        .as_array()
        .is_some_and(|r| !r.is_empty()));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sensor_fault_while_lowering_holds_the_patient_and_a_reset_keeps_the_fall() {
    // SAFETY rows 56 and 57, through the real services: the sensor's reading goes missing
    // for a second while a caught patient is lowered. The loop holds the cable (0 V, not
    // lowering on a frozen reading), the therapist is told, `lower` is refused until a
    // reset, the reset keeps the fall held where the patient is, and the lowering goes on to
    // the floor.
    let sys = system().await;
    let (from, z0) = supported(&sys).await;
    fall(&sys, from, z0).await;
    let at = sys.sample_count();
    let r = cmd(&sys, Command::Lower { rate_m_per_s: 0.1 }).await;
    assert!(r.accepted, "{r:?}");
    let k = sys
        .wait_sample("lowering", at, Duration::from_secs(10), |x| {
            x.state == LoopState::Lowering
        })
        .await;
    // 0.5 s into the lowering, the reading is gone for 1 s.
    sys.wait_samples(at + k, 500).await;
    let faulted = sys.sample_count();
    sys.inject("dropout", 0.0, 1.0).await;
    let d = sys
        .wait_sample("sensor fault", faulted, Duration::from_secs(10), |x| {
            x.flags & flags::SENSOR_FAULT != 0
        })
        .await;
    sys.wait("the fault told", Duration::from_secs(10), |s| {
        s.status
            .lock()
            .expect("l")
            .last()
            .is_some_and(|(_, st)| st.fault.as_deref().unwrap_or("").contains("sensor_fault"))
    })
    .await;
    assert_eq!(sys.state(), Some(SessionState::FallArrested));
    // Held for 2 s: the motor stopped, the harness where it was.
    sys.wait_samples(faulted + d, 2000).await;
    let held = sys.samples_since(faulted + d);
    assert!(
        held.iter()
            .all(|x| x.command_v == 0.0 && x.state == LoopState::MotorStopped),
        "held at 0 V"
    );
    let h0 = held[0].harness_m.expect("height");
    let moved = held
        .iter()
        .filter_map(|x| x.harness_m)
        .fold(0.0_f64, |m, z| m.max((z - h0).abs()));
    assert!(
        moved < 0.02,
        "the harness moved {moved} m while the motor was stopped"
    );
    let r = cmd(&sys, Command::Lower { rate_m_per_s: 0.1 }).await;
    assert_eq!(r.reason, Some(bws_messages::Reason::InvalidState), "{r:?}");
    assert!(r.message.contains("reset first"), "{r:?}");
    // The reset keeps the fall: the loop holds again, nothing else latched.
    let at = sys.sample_count();
    let r = cmd(&sys, Command::Reset {}).await;
    assert!(r.accepted, "{r:?}");
    assert_eq!(r.status.state, SessionState::FallArrested);
    let own = flags::FALL_HELD;
    let k = sys
        .wait_sample("held again", at, Duration::from_secs(10), |x| {
            x.state == LoopState::Arrested && x.flags & flags::LATCHED & !own == 0
        })
        .await;
    let after = sys.samples_since(at)[k];
    assert_ne!(after.flags & flags::FALL, 0, "{after:?}");
    assert!(
        (after.harness_m.expect("height") - h0).abs() < 0.03,
        "held where they were: {after:?}"
    );
    let (at, k, done) = lower(&sys, 60).await;
    let last = sys.samples_since(at)[k + done];
    let floor = last.harness_m.expect("height");
    assert!((floor - z0 + 0.9).abs() < 0.05, "on the floor at {floor} m");
    assert!(last.force_n < 35.0, "{last:?}");
    assert_eq!(sys.state(), Some(SessionState::FallArrested));
    let audit = std::fs::read_to_string(&sys.audit).expect("audit");
    assert!(
        audit.contains("the loop holds the fall where the patient is"),
        "the reset is audited:\n{audit}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_patient_who_stands_again_is_unloaded_and_resumed() {
    let sys = system().await;
    let (from, z0) = supported(&sys).await;
    fall(&sys, from, z0).await;
    // The legs come back and the patient rises against the held cable.
    sys.patient("stand").await;
    let t = sys.sample_count();
    sys.wait_samples(t, 4000).await;
    // Still held at the end of the sensor's range: lower a little until they stand unloaded.
    lower(&sys, 30).await;
    let at = sys.sample_count();
    let r = sys.ctl("fall-test", &["resume"]).await;
    assert_eq!(r.code, Some(0), "{}{}", r.stdout, r.stderr);
    assert!(r.stdout.contains("state ramping"), "{}", r.stdout);
    // The loop takes over at the force it measures (bumpless) and the session ramps back.
    let k = sys
        .wait_sample("force control again", at, Duration::from_secs(10), |x| {
            x.flags & flags::FALL == 0 && x.state == LoopState::Tracking
        })
        .await;
    let first = sys.samples_since(at)[k];
    assert!(
        (first.reference_n - first.force_n).abs() < 2.0,
        "takeover at the measured force: {first:?}"
    );
    wait_state(&sys, SessionState::Supporting, 30).await;
    let t = sys.sample_count();
    sys.wait_samples(t, 500).await;
    let s = sys.samples_since(t);
    assert!(
        s.iter().all(|x| x.flags & flags::LATCHED == 0),
        "no fault after resuming"
    );
    let mean = s.iter().map(|x| x.force_n).sum::<f64>() / s.len() as f64;
    assert!((mean - SUPPORT_N).abs() < 2.0, "supporting {mean} N");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_95_kg_patient_on_an_io_node_is_caught_with_the_weight_the_therapist_entered() {
    // The I/O node's world carries 95 kg; the loop's configuration still says 75 kg
    // ([patient] describes only an in-process world). The therapist enters 95 kg: the loop
    // catches with that weight (SAFETY row 41). With the configuration's 75 kg it dropped
    // 21 cm offline (16 cm through the services, issue 24). The figures are the node's truth,
    // carried in the loop's samples (bws/<unit>/sim/truth).
    const WORLD: &[(&str, &str)] = &[("mass_kg = 75.0", "mass_kg = 95.0")];
    let mut sys = system_on(&[], Some(Node::SeaWorld(WORLD))).await;
    sys.entered_mass_kg = 95.0;
    let (from, z0) = supported(&sys).await;
    let stats = sys.stats.lock().expect("l").last().cloned().expect("stats");
    assert_eq!(
        stats.patient_mass_kg,
        Some(95.0),
        "the loop reports the weight it holds"
    );
    let w = 95.0 * 9.806_65;
    let (k, _) = fall_of(&sys, from, z0, w, 0.13).await;
    let st = sys
        .status
        .lock()
        .expect("l")
        .last()
        .expect("status")
        .1
        .clone();
    assert_eq!(st.falls_arrested, 1, "{st:?}");
    let r = sys.ctl("fall-test", &["status"]).await;
    assert!(r.stdout.contains("falls arrested 1"), "{}", r.stdout);
    assert!(k > 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_patient_entered_20_percent_light_is_still_held_and_drops_further() {
    // What a wrong entry costs, through the services: the world's patient is 75 kg, the
    // therapist entered 60 kg. The loop catches with 115 % of 60 kg and limits the force to
    // 130 % of it: the patient drops further than the 9.7 cm of a right entry (17 cm offline,
    // fall-report), and is still held (SAFETY row 41).
    let mut sys = system().await;
    sys.entered_mass_kg = 60.0;
    let (from, z0) = supported(&sys).await;
    let st = sys
        .status
        .lock()
        .expect("l")
        .last()
        .expect("status")
        .1
        .clone();
    assert_eq!(st.patient_mass_kg, Some(60.0), "{st:?}");
    let (_, drop) = fall_of(&sys, from, z0, WEIGHT_N, 0.25).await;
    assert!(drop > 0.12, "a light entry drops further: {drop} m");
}
