//! The seeded soak as CI runs it: `bws soak --minutes 3 --seed 7` on the whole stack with the
//! simulated SEA (loop, supervisor, viewer), its own configuration (unique unit, free loopback
//! ports, recordings rotated every minute, audit log in a temporary folder). Seed 7's three
//! minutes hold a supervisor kill, a fall lowered to the floor, an e-stop, a stumble, two
//! viewer kills, a sensor fault and walking. The 60-minute runs are the `soak` benchmark.

use bws_system_tests::{bws_in, unique_unit, TempDir, TestConfig};
use std::time::Duration;

/// The report: the last line of standard output that is JSON.
fn report(stdout: &str) -> serde_json::Value {
    stdout
        .lines()
        .rev()
        .find_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v.get("seed").is_some())
        .unwrap_or_else(|| panic!("no report on stdout: {stdout}"))
}

#[test]
fn a_three_minute_seeded_soak_passes_every_check() {
    let dir = TempDir::new("soak");
    let cfg = TestConfig::write(&dir.0, &unique_unit("soak"));
    cfg.edit("rotate_minutes = 15.0", "rotate_minutes = 1.0");
    let out = dir.0.join("soak");
    let args = [
        "soak",
        "--config",
        cfg.path.to_str().expect("path"),
        "--minutes",
        "3",
        "--seed",
        "7",
        "--out",
        out.to_str().expect("path"),
        "--quiet",
    ];
    let run = bws_in(&dir.0, &args, Duration::from_secs(900));
    let r = report(&run.stdout);
    assert_eq!(run.code, Some(0), "{r:#}\n{}", run.stderr);
    assert_eq!(r["passed"], r["episodes"], "{r:#}");
    assert_eq!(r["problems"], serde_json::json!([]), "{r:#}");
    assert_eq!(r["samples_missing"], 0);
    assert_eq!(r["samples_dropped_by_loop"], 0);
    // About 170 000 samples in three minutes and more at 1 kHz, every one received.
    assert!(
        r["samples_received"].as_u64().expect("n") > 150_000,
        "{r:#}"
    );
    // The audit holds every command the soak sent, the supervisor's two lives.
    let audit = &r["audit"];
    assert!(
        audit["commands"].as_u64().expect("commands") >= 20,
        "{audit:#}"
    );
    assert_eq!(audit["starts"], 2, "{audit:#}");
    // Recordings: a file a minute and one per viewer start, nothing lost.
    let rec = &r["recordings"];
    assert!(
        rec["files"].as_array().expect("files").len() >= 5,
        "{rec:#}"
    );
    assert_eq!(rec["lost_while_recording"], 0, "{rec:#}");
    let received = r["samples_received"].as_u64().expect("n");
    let recorded = rec["recorded"].as_u64().expect("n");
    // Across the viewer kills too: each new viewer records the loop's history first.
    assert_eq!(rec["not_recorded_during_restarts"], 0, "{rec:#}");
    assert!(recorded >= received, "{rec:#}");
    // Each minute's figures, each process's memory, each kind of episode's force error.
    assert!(
        r["per_minute"].as_array().expect("minutes").len() >= 3,
        "{r:#}"
    );
    for name in ["control-loop", "supervisor"] {
        assert!(r["memory_growth_after_first_minute"][name]["points"].as_u64() >= Some(3));
    }
    assert!(r["force_error_by_episode"]["walk"]["samples"].as_u64() > Some(1000));
    for f in ["soak-7.json", "soak-7.png", "soak-7.rrd"] {
        let len = std::fs::metadata(out.join(f)).map_or(0, |m| m.len());
        assert!(len > 1000, "{f}: {len} bytes");
    }
    assert!(run.stderr.contains("growth (MB/h)"), "{}", run.stderr);
}

#[test]
fn the_same_seed_gives_the_same_schedule() {
    let plan = |seed: &str, hw: &[&str]| {
        let mut args = vec!["soak", "--plan", "--minutes", "60", "--seed", seed];
        args.extend(hw);
        let r = bws_in(&std::env::temp_dir(), &args, Duration::from_secs(60));
        assert_eq!(r.code, Some(0), "{}", r.stderr);
        r.stdout
    };
    let a = plan("11", &[]);
    assert_eq!(a, plan("11", &[]));
    assert_ne!(a, plan("12", &[]));
    assert!(a.lines().count() > 100, "{a}");
    assert!(
        !a.contains("kill_loop"),
        "the loop's kill needs an I/O node"
    );
}

#[test]
fn a_soak_stopped_by_hand_writes_its_report() {
    use std::io::BufRead;
    let dir = TempDir::new("soak-int");
    let cfg = TestConfig::write(&dir.0, &unique_unit("soakint"));
    let out = dir.0.join("soak");
    let mut child = std::process::Command::new(bws_system_tests::binary("bws"))
        .args(["soak", "--config", cfg.path.to_str().expect("path")])
        .args(["--minutes", "10", "--seed", "7", "--out"])
        .arg(&out)
        .current_dir(&dir.0)
        .env_remove("BWS_CONFIG")
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn bws soak");
    let err = child.stderr.take().expect("stderr");
    let (tx, rx) = std::sync::mpsc::channel();
    let reader = std::thread::spawn(move || {
        let mut all = Vec::new();
        for line in std::io::BufReader::new(err).lines().map_while(Result::ok) {
            // The second episode has begun: the first one passed.
            if line.starts_with("[soak 2 at") {
                let _ = tx.send(());
            }
            all.push(line);
        }
        all.join("\n")
    });
    let started = rx.recv_timeout(Duration::from_secs(300)).is_ok();
    let _ = std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status();
    let deadline = std::time::Instant::now() + Duration::from_secs(120);
    let status = loop {
        if let Some(st) = child.try_wait().expect("wait") {
            break Some(st);
        }
        if std::time::Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let stderr = reader.join().unwrap_or_default();
    assert!(started, "no second episode: {stderr}");
    let status = status.unwrap_or_else(|| panic!("no exit within 120 s of SIGINT: {stderr}"));
    // A run stopped by hand did not pass: exit 1, with the report of what ran.
    assert_eq!(status.code(), Some(1), "{stderr}");
    let text = std::fs::read_to_string(out.join("soak-7.json"))
        .unwrap_or_else(|e| panic!("no report after SIGINT ({e}): {stderr}"));
    let r: serde_json::Value = serde_json::from_str(&text).expect("report JSON");
    assert_eq!(r["stopped_by_signal"], "SIGINT", "{r:#}");
    assert_eq!(r["failure"]["index"], 1, "{r:#}");
    assert!(
        r["failure"]["error"]
            .as_str()
            .is_some_and(|e| e.contains("stopped by hand")),
        "{r:#}"
    );
    assert_eq!(r["passed"], 1, "{r:#}");
    assert!(r["samples_received"].as_u64() > Some(1000), "{r:#}");
    // Everything the services recorded up to the signal is checked as after a whole run.
    assert_eq!(r["recordings"]["lost_while_recording"], 0, "{r:#}");
    assert!(out.join("soak-7-last-30s.csv").exists());
}
