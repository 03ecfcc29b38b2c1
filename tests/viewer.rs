//! Multi-process tests of the viewer: control loop and viewer on loopback, the `.rrd` read
//! back with Rerun's own Python SDK of the same release (`tests/read_rrd.py`, installed into
//! `~/.cache/bws/venv` by `tests/run.sh`; `BWS_PYTHON` overrides the interpreter).

use bws_messages::Sample;
use bws_system_tests::{free_port, python, read_back, unique_unit, Service, TempDir};
use std::sync::{Arc, Mutex};
use std::time::Duration;

struct Rig {
    loop_: Service,
    viewer: Service,
    rrd: std::path::PathBuf,
    /// The viewer's arguments but `--save` (to start another).
    viewer_args: Vec<String>,
    received: Arc<Mutex<Vec<Sample>>>,
    _session: zenoh::Session,
    _sub: zenoh::pubsub::Subscriber<()>,
    _dir: TempDir,
}

async fn rig(rate_hz: &str) -> Rig {
    let unit = unique_unit("view");
    let dir = TempDir::new(&unit);
    let rrd = dir.0.join("rec.rrd");
    let (pl, pv) = (free_port(), free_port());
    let (el, ev) = (format!("tcp/127.0.0.1:{pl}"), format!("tcp/127.0.0.1:{pv}"));
    let la = vec![
        "--unit".into(),
        unit.clone(),
        "--listen".into(),
        el.clone(),
        "--rate-hz".into(),
        rate_hz.to_string(),
    ];
    let loop_ = tokio::task::spawn_blocking(move || {
        Service::start("bws-control-loop", &la, Duration::from_secs(60))
    })
    .await
    .expect("loop");
    let session = bws_system_tests::rig::client_session(vec![el.clone()]).await;
    let (received, sub) = bws_system_tests::collect_samples(&session, &unit).await;
    let viewer_args = vec![
        "--unit".into(),
        unit.clone(),
        "--listen".into(),
        ev,
        "--connect".into(),
        el,
    ];
    let viewer = start_viewer(&viewer_args, &rrd).await;
    Rig {
        loop_,
        viewer,
        rrd,
        viewer_args,
        received,
        _session: session,
        _sub: sub,
        _dir: dir,
    }
}

async fn start_viewer(args: &[String], rrd: &std::path::Path) -> Service {
    let mut va = args.to_vec();
    va.extend(["--save".into(), rrd.display().to_string()]);
    tokio::task::spawn_blocking(move || Service::start("bws-viewer", &va, Duration::from_secs(60)))
        .await
        .expect("viewer")
}

/// Every sample the test received within the recording's span is in the recording, once,
/// with the same values and loop time, and the recording has no gaps.
fn check_complete(rec: &serde_json::Value, received: &[Sample]) -> (u64, u64) {
    let rows = rec["series"]["/force/measured"]
        .as_array()
        .expect("force series");
    assert!(rows.len() > 100, "only {} rows recorded", rows.len());
    let first = rows[0][0].as_u64().expect("seq");
    let last = rows[rows.len() - 1][0].as_u64().expect("seq");
    // Complete: every sample the loop published within the recording's span is recorded (the
    // loop itself may drop samples under load; those are missing for every subscriber and are
    // counted in `dropped_total`, not the viewer's loss).
    let recorded: std::collections::HashSet<u64> =
        rows.iter().filter_map(|r| r[0].as_u64()).collect();
    let lost: Vec<u64> = received
        .iter()
        .map(|s| s.seq)
        .filter(|q| (first..=last).contains(q) && !recorded.contains(q))
        .collect();
    assert!(
        lost.is_empty(),
        "{} published samples missing from the recording, first {:?}",
        lost.len(),
        lost.first()
    );
    let by_seq: std::collections::HashMap<u64, &Sample> =
        received.iter().map(|s| (s.seq, s)).collect();
    // The viewer starts with the loop's history (loop.history_s), which may reach back before
    // the test subscribed: those samples it cannot compare.
    let since = received.first().map_or(0, |s| s.seq);
    for (entity, get) in [
        (
            "/force/measured",
            (|s: &Sample| s.force_n) as fn(&Sample) -> f64,
        ),
        ("/force/reference", |s| s.reference_n),
        ("/command/u", |s| s.command_v),
        ("/error/force", |s| s.error_n),
    ] {
        let rows = rec["series"][entity].as_array().expect("series");
        for r in rows {
            let seq = r[0].as_u64().expect("seq");
            if seq < since {
                continue;
            }
            let s = by_seq
                .get(&seq)
                .unwrap_or_else(|| panic!("recorded seq {seq} was never published"));
            assert!(
                (r[1].as_f64().expect("t") - s.t_s).abs() < 1e-6,
                "{entity} seq {seq}: time"
            );
            assert_eq!(
                r[2].as_f64().expect("v"),
                get(s),
                "{entity} seq {seq}: value"
            );
        }
    }
    (first, last)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_flushes_a_complete_recording() {
    let mut r = rig("1000").await;
    tokio::time::sleep(Duration::from_secs(3)).await;
    let at_term = r
        .received
        .lock()
        .expect("l")
        .last()
        .map(|s| s.seq)
        .unwrap_or(0);
    r.viewer.signal(15);
    let code = tokio::task::block_in_place(|| r.viewer.wait_exit(Duration::from_secs(60)));
    assert_eq!(code, Some(0), "viewer stderr:\n{}", r.viewer.stderr_text());
    // Closed without Rerun's chunk index (`viewer.file_index = false`): an index would have
    // been held in the viewer's memory for as long as the file was open. Its stream footer
    // ends the file with the marker "FOOT" (rerun 0.36).
    let bytes = std::fs::read(&r.rrd).expect("rrd");
    let tail = &bytes[bytes.len().saturating_sub(64)..];
    assert!(
        !tail.windows(4).any(|w| w == b"FOOT"),
        "the file ends with an index footer: {tail:?}"
    );
    let rec = read_back(&r.rrd);
    let received = r.received.lock().expect("l").clone();
    let (first, last) = check_complete(&rec, &received);
    // Everything the loop published from the first recorded sample until the signal is there.
    assert!(
        last >= at_term,
        "recording ends at {last}, the loop had published {at_term} when the viewer was stopped"
    );
    assert!(last - first > 2000, "{first}..{last}");
    // The viewer reports what it recorded and how many sequence numbers it never saw: the
    // count is the recording's.
    let err = r.viewer.stderr_text();
    let recorded: u64 = err
        .split("recorded ")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no closing count: {err}"));
    assert!(err.contains("missing from the sequence"), "{err}");
    let rows = rec["series"]["/force/measured"]
        .as_array()
        .map_or(0, |a| a.len() as u64);
    assert_eq!(
        rows, recorded,
        "the closing count is what the recording holds"
    );
    assert!(
        rec["counts"]["/timing/overruns"].as_u64().unwrap_or(0) >= 1,
        "loop statistics recorded"
    );
    assert!(
        rec["blueprints"].as_u64().unwrap_or(0) >= 1,
        "the recording carries the dashboard"
    );
    r.loop_.signal(15);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_leaves_a_readable_partial_recording() {
    let mut r = rig("1000").await;
    tokio::time::sleep(Duration::from_secs(3)).await;
    let at_kill = r
        .received
        .lock()
        .expect("l")
        .last()
        .map(|s| s.t_s)
        .unwrap_or(0.0);
    r.viewer.signal(9);
    let _ = tokio::task::block_in_place(|| r.viewer.wait_exit(Duration::from_secs(10)));
    let rec = read_back(&r.rrd);
    let received = r.received.lock().expect("l").clone();
    check_complete(&rec, &received);
    let rows = rec["series"]["/force/measured"].as_array().expect("rows");
    let last_t = rows[rows.len() - 1][1].as_f64().expect("t");
    assert!(
        at_kill - last_t <= 1.5,
        "lost {:.2} s of data",
        at_kill - last_t
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_viewer_restarted_after_a_kill_records_what_no_viewer_saw() {
    let mut r = rig("1000").await;
    tokio::time::sleep(Duration::from_secs(2)).await;
    r.viewer.signal(9);
    let _ = tokio::task::block_in_place(|| r.viewer.wait_exit(Duration::from_secs(10)));
    let killed_at = r.received.lock().expect("l").last().map_or(0, |s| s.seq);
    // No viewer runs for a second and a half, then another starts (as `bws up` or systemd
    // would restart it) into its own file.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let second = r.rrd.with_file_name("after.rrd");
    let mut next = start_viewer(&r.viewer_args, &second).await;
    let started_at = r.received.lock().expect("l").last().map_or(0, |s| s.seq);
    assert!(started_at > killed_at + 1000, "{killed_at}..{started_at}");
    tokio::time::sleep(Duration::from_secs(2)).await;
    next.signal(15);
    let code = tokio::task::block_in_place(|| next.wait_exit(Duration::from_secs(60)));
    assert_eq!(code, Some(0), "viewer stderr:\n{}", next.stderr_text());
    let received = r.received.lock().expect("l").clone();
    let (a, b) = (read_back(&r.rrd), read_back(&second));
    check_complete(&a, &received);
    let (first, last) = check_complete(&b, &received);
    // The new file reaches back over the kill: nothing published while no viewer ran is
    // missing from both files.
    let seqs = |rec: &serde_json::Value| -> std::collections::HashSet<u64> {
        rec["series"]["/force/measured"]
            .as_array()
            .expect("rows")
            .iter()
            .filter_map(|x| x[0].as_u64())
            .collect()
    };
    let (sa, sb) = (seqs(&a), seqs(&b));
    assert!(
        first <= killed_at,
        "the new file starts at {first}, after the kill at {killed_at}"
    );
    let from = sa.iter().min().copied().expect("first file");
    let missing: Vec<u64> = received
        .iter()
        .map(|s| s.seq)
        .filter(|q| (from..=last).contains(q) && !sa.contains(q) && !sb.contains(q))
        .collect();
    assert!(
        missing.is_empty(),
        "{} samples in neither file, first {:?}",
        missing.len(),
        missing.first()
    );
    assert!(
        next.stderr_text().contains("the loop's history"),
        "{}",
        next.stderr_text()
    );
    r.loop_.signal(15);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_10_khz_stress_run_is_recorded_completely() {
    let mut r = rig("10000").await;
    tokio::time::sleep(Duration::from_secs(2)).await;
    r.viewer.signal(15);
    let code = tokio::task::block_in_place(|| r.viewer.wait_exit(Duration::from_secs(30)));
    assert_eq!(code, Some(0), "viewer stderr:\n{}", r.viewer.stderr_text());
    let rec = read_back(&r.rrd);
    let received = r.received.lock().expect("l").clone();
    let (first, last) = check_complete(&rec, &received);
    assert!(last - first > 10_000, "{first}..{last}");
}

#[test]
fn the_dashboard_file_is_a_blueprint_the_sdk_reads() {
    let dir = TempDir::new("dash");
    let path = dir.0.join("bws.rbl");
    let out = std::process::Command::new(bws_system_tests::binary("bws-viewer"))
        .arg("--write-dashboard")
        .arg(&path)
        .output()
        .expect("run bws-viewer");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rec = read_back(&path);
    assert_eq!(rec["blueprints"], 1, "{rec}");
    // The shipped file is one too.
    let shipped = std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../dashboards/bws.rbl"
    ));
    assert_eq!(read_back(shipped)["blueprints"], 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn live_mode_streams_to_a_headless_rerun_server() {
    // `rerun --bind --port --save` from the same wheel is a headless live endpoint.
    let dir = TempDir::new("live");
    let saved = dir.0.join("live.rrd");
    let port = free_port();
    let rerun = std::path::Path::new(&python()).with_file_name("rerun");
    // The wheel's `rerun` is a Python wrapper that runs the native server as its child: both
    // go in a process group of their own, and the group is signalled (a guard kills it if the
    // test fails), so no server outlives the test holding its port.
    use std::os::unix::process::CommandExt;
    let server = std::process::Command::new(&rerun)
        .args(["--bind", "127.0.0.1", "--port", &port.to_string(), "--save"])
        .arg(&saved)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .process_group(0)
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {} ({e}): run tests/run.sh", rerun.display()));
    struct Group(std::process::Child);
    impl Group {
        fn signal(&self, sig: &str) {
            let _ = std::process::Command::new("kill")
                .args([sig, "--", &format!("-{}", self.0.id())])
                .status();
        }
    }
    impl Drop for Group {
        fn drop(&mut self) {
            self.signal("-KILL");
            let _ = self.0.wait();
        }
    }
    let mut server = Group(server);
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            std::time::Instant::now() < deadline,
            "rerun server never listened on {port}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let unit = unique_unit("live");
    let (pl, pv) = (free_port(), free_port());
    let el = format!("tcp/127.0.0.1:{pl}");
    let la = vec!["--unit".into(), unit.clone(), "--listen".into(), el.clone()];
    let loop_ = tokio::task::spawn_blocking(move || {
        Service::start("bws-control-loop", &la, Duration::from_secs(60))
    })
    .await
    .expect("loop");
    let va = vec![
        "--unit".into(),
        unit.clone(),
        "--listen".into(),
        format!("tcp/127.0.0.1:{pv}"),
        "--connect".into(),
        el,
        "--no-save".into(),
        "--live".into(),
        format!("rerun+http://127.0.0.1:{port}/proxy"),
    ];
    let mut viewer = tokio::task::spawn_blocking(move || {
        Service::start("bws-viewer", &va, Duration::from_secs(60))
    })
    .await
    .expect("viewer");
    tokio::time::sleep(Duration::from_secs(2)).await;
    viewer.signal(15);
    let code = tokio::task::block_in_place(|| viewer.wait_exit(Duration::from_secs(60)));
    assert_eq!(code, Some(0), "{}", viewer.stderr_text());
    loop_.signal(15);
    // SIGINT to the group makes the server finish its file; the wrapper exits after it. Once in
    // 11 suite runs the native server did not exit within 60 s of SIGINT (cause unknown: its
    // output is not kept); it then gets SIGTERM after 30 s, and the recording must still hold
    // every sample the viewer logged.
    server.signal("-INT");
    let start = std::time::Instant::now();
    let mut termed = false;
    loop {
        if let Ok(Some(_)) = server.0.try_wait() {
            break;
        }
        if !termed && start.elapsed() > Duration::from_secs(30) {
            eprintln!("rerun server still running 30 s after SIGINT: SIGTERM");
            server.signal("-TERM");
            termed = true;
        }
        if start.elapsed() > Duration::from_secs(60) {
            panic!("rerun server did not exit within 60 s of SIGINT and SIGTERM");
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let recorded: u64 = viewer
        .stderr_text()
        .split("recorded ")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .expect("viewer's closing count");
    let rec = read_back(&saved);
    let rows = rec["series"]["/force/measured"].as_array().expect("rows");
    assert_eq!(
        rows.len() as u64,
        recorded,
        "the live endpoint got every sample the viewer logged"
    );
    assert!(recorded > 1000);
    assert_eq!(rec["blueprints"], 1);
}
