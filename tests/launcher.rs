//! `bws up` and `bws demo` as users run them: each test writes its own configuration (unique
//! unit, free loopback ports, recordings and audit log in a temporary folder), starts the
//! real binary, waits for readiness lines, and kills whatever is left when it ends.

use bws_system_tests::{bws_in, demo, read_back, unique_unit, Service, TempDir, TestConfig};
use std::time::{Duration, Instant};

fn alive(pid: u64) -> bool {
    std::path::Path::new(&format!("/proc/{pid}")).exists()
}

/// The two demo tests take turns: each runs five debug-built processes at 1 kHz, and the link
/// of the I/O node demo is what the machine's load delays (SAFETY.md row 35).
static DEMOS: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[test]
fn demo_runs_a_whole_session_end_to_end() {
    let _turn = DEMOS.lock().unwrap_or_else(|e| e.into_inner());
    let dir = TempDir::new("demo");
    let cfg = TestConfig::write(&dir.0, &unique_unit("demo"));
    let (run, summary) = demo(
        &cfg,
        &dir.0,
        &[
            "--standing-s",
            "2",
            "--walking-s",
            "4",
            "--sine-s",
            "4",
            "--chirp-s",
            "5",
        ],
    );
    assert_eq!(summary["faults"], serde_json::json!([]));
    // The table is printed and has every phase, in order.
    let phases: Vec<&str> = summary["phases"]
        .as_array()
        .expect("phases")
        .iter()
        .map(|p| p["phase"].as_str().expect("name"))
        .collect();
    assert_eq!(
        phases,
        [
            "pretension",
            "ramp",
            "standing",
            "walking",
            "sine",
            "chirp",
            "refusal",
            "unloading"
        ]
    );
    assert!(run.stdout.contains("RMS error N"), "{}", run.stdout);
    let phase = |name: &str| {
        summary["phases"]
            .as_array()
            .expect("phases")
            .iter()
            .find(|p| p["phase"] == name)
            .cloned()
            .expect("phase")
    };
    for name in ["standing", "walking"] {
        let p = phase(name);
        assert!(p["samples"].as_u64().expect("n") > 1000, "{p}");
        // 30 % of 75 kg = 220.6 N held within 1 % RMS while standing and walking.
        assert!(p["rms_error_pct"].as_f64().expect("pct") < 1.0, "{p}");
    }
    // The refused request did not move the force.
    assert!(phase("refusal")["peak_error_n"].as_f64().expect("peak") < 2.0);
    assert!(run.stderr.contains("max_support_n"), "{}", run.stderr);
    // Everything the loop published reached the recording, which reads back.
    let rec = &summary["recording"];
    let dropped = summary["loop"]["dropped_samples"].as_u64().unwrap_or(0);
    assert!(
        rec["missing"].as_u64().expect("missing") <= dropped,
        "{rec}"
    );
    let path = rec["recording"].as_str().expect("path");
    let path = if std::path::Path::new(path).is_absolute() {
        path.to_string()
    } else {
        dir.0.join(path).display().to_string()
    };
    assert!(
        path.starts_with(&cfg.recordings.display().to_string()),
        "{path}"
    );
    let rows = read_back(std::path::Path::new(&path));
    let measured = rows["series"]["/force/measured"]
        .as_array()
        .expect("series")
        .len();
    assert_eq!(measured as u64, rec["samples"].as_u64().expect("n"));
    assert!(measured as u64 >= summary["samples_received"].as_u64().expect("n") - dropped);
    // The viewer, started after the loop, first recorded what the loop had published.
    assert!(rec["backfilled"].as_u64().unwrap_or(0) > 0, "{rec}");
    // The audit log has the session, the refusal and who sent it.
    let audit = std::fs::read_to_string(&cfg.audit).expect("audit");
    let refused = audit
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find(|e| e["accepted"] == false)
        .expect("a refused command in the audit log");
    assert_eq!(refused["client"], "bws-demo");
    assert_eq!(refused["reason"], "limit_exceeded");
}

#[test]
fn demo_runs_against_the_simulated_sea_as_its_own_io_node_process() {
    let _turn = DEMOS.lock().unwrap_or_else(|e| e.into_inner());
    let dir = TempDir::new("demo-io");
    let cfg = TestConfig::write(&dir.0, &unique_unit("demoio"));
    for (from, to) in bws_system_tests::rig::IO_NODE_EDITS {
        cfg.edit(from, to);
    }
    // With fall detection and every detector on: readings that reach the loop late and then
    // in a burst are judged on the node's own time (SAFETY.md row 35).
    let (run, summary) = demo(
        &cfg,
        &dir.0,
        &[
            "--standing-s",
            "1",
            "--walking-s",
            "3",
            "--sine-s",
            "2",
            "--chirp-s",
            "2",
        ],
    );
    assert_eq!(summary["faults"], serde_json::json!([]), "{}", run.stderr);
    // bws demo started bws-sea-node (its pid is in the launcher's ready line) before the loop.
    let up = run
        .stdout
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find(|v| v["event"] == "ready" && v["service"] == "bws-up")
        .expect("the launcher's ready line");
    assert!(up["pids"]["sea-node"].as_u64().is_some(), "{up}");
    let walking = summary["phases"]
        .as_array()
        .expect("phases")
        .iter()
        .find(|p| p["phase"] == "walking")
        .cloned()
        .expect("walking");
    assert!(
        walking["rms_error_pct"].as_f64().expect("pct") < 1.0,
        "{walking}"
    );
    let io = &summary["loop"]["io"];
    assert!(io["readings"].as_u64().expect("io readings") > 5000, "{io}");
    assert_eq!(io["gap_events"], 0, "{io}");
    assert_eq!(io["watchdog_periods"], 0, "{io}");
}

/// Starts `bws up` with `cfg`.
fn up(cfg: &TestConfig) -> Service {
    let args: Vec<String> = vec![
        "--config".into(),
        cfg.path.display().to_string(),
        "up".into(),
        "--quiet".into(),
    ];
    Service::start("bws", &args, Duration::from_secs(120))
}

fn ctl(cfg: &TestConfig, args: &[&str]) -> bws_system_tests::Run {
    ctl_within(&cfg.path, args, Duration::from_secs(30))
}

/// `bws --config <config> ctl <args>`, killed after `timeout`.
fn ctl_within(config: &std::path::Path, args: &[&str], timeout: Duration) -> bws_system_tests::Run {
    let conf = config.display().to_string();
    let mut all = vec!["--config", conf.as_str(), "ctl"];
    all.extend_from_slice(args);
    bws_in(&std::env::temp_dir(), &all, timeout)
}

#[test]
fn up_runs_until_ctrl_c_then_unloads_and_stops_everything() {
    let dir = TempDir::new("up");
    let cfg = TestConfig::write(&dir.0, &unique_unit("up"));
    let mut up = up(&cfg);
    assert_eq!(up.ready["unit"], cfg.unit.as_str());
    let pids: Vec<u64> = ["control-loop", "supervisor", "viewer"]
        .iter()
        .map(|n| up.ready["pids"][n].as_u64().expect("pid"))
        .collect();
    for r in [
        ctl(&cfg, &["ramp", "100N/s"]),
        ctl(&cfg, &["patient", "75kg"]),
        ctl(&cfg, &["set", "80N"]),
        ctl(&cfg, &["start"]),
    ] {
        assert_eq!(r.code, Some(0), "{}{}", r.stdout, r.stderr);
    }
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let r = ctl(&cfg, &["status", "--json"]);
        let v: serde_json::Value = serde_json::from_str(r.stdout.trim()).expect("json");
        if v["status"]["state"] == "supporting" {
            break;
        }
        assert!(Instant::now() < deadline, "never supporting: {v}");
    }
    // Ctrl-C: the patient is unloaded first, then every service stops.
    up.signal(libc::SIGINT);
    let code = up.wait_exit(Duration::from_secs(60));
    let err = up.stderr_text();
    assert_eq!(code, Some(0), "{err}");
    assert!(err.contains("unloaded"), "{err}");
    assert!(err.contains("viewer stopped (exit status 0)"), "{err}");
    for pid in pids {
        assert!(!alive(pid), "service {pid} still running");
    }
    let rec = up.ready["recording"].as_str().expect("recording");
    assert!(std::path::Path::new(rec).exists(), "{rec}");
}

#[test]
fn up_reports_a_service_that_dies_and_stops_the_others() {
    let dir = TempDir::new("updies");
    let cfg = TestConfig::write(&dir.0, &unique_unit("updies"));
    let mut up = up(&cfg);
    let sup = up.ready["pids"]["supervisor"].as_u64().expect("pid");
    let others: Vec<u64> = ["control-loop", "viewer"]
        .iter()
        .map(|n| up.ready["pids"][n].as_u64().expect("pid"))
        .collect();
    let _ = std::process::Command::new("kill")
        .args(["-KILL", &sup.to_string()])
        .status();
    let code = up.wait_exit(Duration::from_secs(60));
    let err = up.stderr_text();
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains("supervisor exited (killed by signal 9)"),
        "{err}"
    );
    for pid in others {
        assert!(!alive(pid), "service {pid} still running");
    }
}

#[test]
fn up_names_the_service_that_cannot_start_and_stops_the_rest() {
    let dir = TempDir::new("upfail");
    let cfg = TestConfig::write(&dir.0, &unique_unit("upfail"));
    // Something else holds the supervisor's port.
    let port: u16 = cfg.endpoints[1]
        .rsplit(':')
        .next()
        .and_then(|p| p.parse().ok())
        .expect("port");
    let _squatter = std::net::TcpListener::bind(("127.0.0.1", port)).expect("bind");
    let conf = cfg.path.display().to_string();
    let run = bws_in(
        &dir.0,
        &["--config", &conf, "up", "--quiet"],
        Duration::from_secs(120),
    );
    assert_eq!(run.code, Some(2), "{}", run.stderr);
    assert!(
        run.stderr.contains("supervisor failed to start"),
        "{}",
        run.stderr
    );
    assert!(
        run.stderr.contains("control-loop stopped"),
        "{}",
        run.stderr
    );
    // The loop that had started is gone: its port is free again.
    let loop_port: u16 = cfg.endpoints[0]
        .rsplit(':')
        .next()
        .and_then(|p| p.parse().ok())
        .expect("port");
    assert!(std::net::TcpListener::bind(("127.0.0.1", loop_port)).is_ok());
}

/// Status of `cfg`'s supervisor (through `bws ctl status --json`).
fn status(cfg: &TestConfig) -> serde_json::Value {
    let r = ctl(cfg, &["status", "--json"]);
    let v: serde_json::Value = serde_json::from_str(r.stdout.trim())
        .unwrap_or_else(|e| panic!("status json: {e}: {}{}", r.stdout, r.stderr));
    v["status"].clone()
}

fn wait_for(cfg: &TestConfig, what: &str, ok: impl Fn(&serde_json::Value) -> bool) {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let st = status(cfg);
        if ok(&st) {
            return;
        }
        assert!(Instant::now() < deadline, "never {what}: {st}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn commissioning_identifies_a_non_default_motor_on_the_running_unit() {
    // Issue 14's whole path on the simulated SEA (dynamic patient, 0.05 N sensor noise) with a
    // motor that is not the paper's: excite the running unit (`bws ctl identify`), identify
    // G(s) from the record, design for it, and compare with the true motor's design.
    let _turn = DEMOS.lock().unwrap_or_else(|e| e.into_inner());
    let dir = TempDir::new("commission");
    let cfg = TestConfig::write(&dir.0, &unique_unit("commission"));
    cfg.edit("motor_num = [69788.0]", "motor_num = [52000.0]");
    // Skipped loop periods pass in the simulated physics, as they do on a unit.
    cfg.edit(
        "skipped_periods_pass = false",
        "skipped_periods_pass = true",
    );
    cfg.edit(
        "motor_den = [1.0, 39.2, 840.0]",
        "motor_den = [1.0, 55.0, 1300.0]",
    );
    let mut up = up(&cfg);
    let csv = dir.0.join("run.csv");
    let csv_s = csv.display().to_string();
    // Before any session the cable is slack: refused, nothing written.
    wait_for(&cfg, "reporting a force", |st| st["force_n"].is_number());
    let experiment = [
        "identify",
        "--amplitude",
        "4N",
        "--seconds",
        "30",
        "--out",
        &csv_s,
        "--json",
    ];
    // (as text: a rejection's reason goes to stderr)
    let r = ctl(&cfg, &experiment[..experiment.len() - 1]);
    assert_eq!(r.code, Some(1), "{}{}", r.stdout, r.stderr);
    assert!(r.stderr.contains("min_pretension_n"), "{}", r.stderr);
    assert!(!csv.exists(), "no record of a run that did not happen");
    for r in [
        ctl(&cfg, &["patient", "75kg"]),
        ctl(&cfg, &["set", "100N"]),
        ctl(&cfg, &["start"]),
    ] {
        assert_eq!(r.code, Some(0), "{}{}", r.stdout, r.stderr);
    }
    let ident = dir.0.join("identified.toml");
    let conf = cfg.path.display().to_string();
    // A record in which too many periods were skipped is refused with "record again" (this
    // VM's host at times takes back half its CPU; three of nine records were refused on
    // 2026-12-17):
    // the test does what the commissioning engineer would, up to three runs.
    let mut attempt = 0;
    let (window, j) = loop {
        attempt += 1;
        wait_for(&cfg, "supporting, no profile", |st| {
            st["state"] == "supporting" && st["profile"].is_null()
        });
        let r = ctl_within(&cfg.path, &experiment, Duration::from_secs(90));
        assert_eq!(r.code, Some(0), "{}{}", r.stdout, r.stderr);
        let run = r.json();
        assert_eq!(run["finished"], true, "{run}");
        assert_eq!(run["missing"], 0, "{run}");
        let window: Vec<f64> = run["loop_time_s"]
            .as_array()
            .expect("loop time window")
            .iter()
            .map(|v| v.as_f64().expect("s"))
            .collect();
        assert!(window[1] - window[0] >= 30.0, "{run}");
        let id = bws_in(
            &std::env::temp_dir(),
            &[
                "--config",
                &conf,
                "identify",
                "--csv",
                &csv_s,
                "--json",
                "--write-config",
                &ident.display().to_string(),
            ],
            Duration::from_secs(120),
        );
        if attempt < 3 && id.code == Some(2) && id.stderr.contains("periods the loop skipped") {
            eprintln!(
                "run {attempt} refused, recording again: {}",
                id.stderr.trim()
            );
            continue;
        }
        assert_eq!(id.code, Some(0), "{}", id.stderr);
        break (window, id.json());
    };
    eprintln!("identified (run {attempt}): {j}");
    let rel = |a: f64, b: f64| ((a - b) / b).abs();
    let gain = j["dc_gain"].as_f64().expect("gain");
    assert!(rel(gain, 40.0) < 0.03, "DC gain {gain} vs 40: {j}");
    for p in j["poles"].as_array().expect("poles") {
        let m = p["magnitude"].as_f64().expect("m");
        assert!(rel(m, 1300f64.sqrt()) < 0.03, "pole magnitude {m}: {j}");
    }
    let margins = |c: &str| {
        let d = bws_in(
            &std::env::temp_dir(),
            &["--config", c, "design", "--json"],
            Duration::from_secs(60),
        );
        assert_eq!(d.code, Some(0), "{}", d.stderr);
        d.json()["discrete"]["margins"].clone()
    };
    let (truth, designed) = (margins(&conf), margins(&ident.display().to_string()));
    for key in ["gain_margin_db", "phase_margin_deg", "peak_sensitivity"] {
        let (a, b) = (
            designed[key].as_f64().expect("margin"),
            truth[key].as_f64().expect("margin"),
        );
        assert!(rel(a, b) < 0.10, "{key}: {a} designed vs {b} true");
    }
    // Stoppable at any time: stop-profile ends it, what was recorded is written, exit 1.
    let cfg2 = cfg.path.clone();
    let early = dir.0.join("early.csv");
    let early_s = early.display().to_string();
    let run = std::thread::spawn(move || {
        ctl_within(
            &cfg2,
            &["identify", "--seconds", "30", "--out", &early_s],
            Duration::from_secs(90),
        )
    });
    wait_for(&cfg, "exciting", |st| st["profile"].is_string());
    std::thread::sleep(Duration::from_millis(1500));
    let r = ctl(&cfg, &["stop-profile"]);
    assert_eq!(r.code, Some(0), "{}{}", r.stdout, r.stderr);
    let r = run.join().expect("identify thread");
    assert_eq!(r.code, Some(1), "{}{}", r.stdout, r.stderr);
    assert!(r.stderr.contains("ended early"), "{}", r.stderr);
    let rows = std::fs::read_to_string(&early)
        .expect("partial record")
        .lines()
        .count();
    assert!(rows > 1000, "{rows} rows kept");
    wait_for(&cfg, "back at the target", |st| {
        st["state"] == "supporting" && st["setpoint_n"] == 100.0
    });
    up.signal(libc::SIGINT);
    assert_eq!(
        up.wait_exit(Duration::from_secs(60)),
        Some(0),
        "{}",
        up.stderr_text()
    );
    // The recording holds the same run: identified from it (the experiment's loop-time
    // window), the estimate is the CSV's: the same to rounding when both hold the same
    // samples, else (the viewer or the client lost a batch under load and that period was
    // filled) within 0.5 %, and as near the true motor.
    let rec = up.ready["recording"]
        .as_str()
        .expect("recording")
        .to_string();
    let (from, to) = (format!("{}", window[0]), format!("{}", window[1]));
    let again = bws_in(
        &std::env::temp_dir(),
        &[
            "--config", &conf, "identify", "--rrd", &rec, "--from-s", &from, "--to-s", &to,
            "--json",
        ],
        Duration::from_secs(120),
    );
    assert_eq!(again.code, Some(0), "{}", again.stderr);
    let k = again.json();
    let same = k["samples"] == j["samples"];
    for key in ["dc_gain", "fit_percent"] {
        let (a, b) = (k[key].as_f64().expect("rrd"), j[key].as_f64().expect("csv"));
        assert!(
            rel(a, b) < if same { 1e-9 } else { 5e-3 },
            "{key}: {a} from the recording, {b} from the CSV ({} vs {})",
            k["samples"],
            j["samples"]
        );
    }
    let gain = k["dc_gain"].as_f64().expect("gain");
    assert!(rel(gain, 40.0) < 0.03, "DC gain {gain} vs 40: {k}");
}
