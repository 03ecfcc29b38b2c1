//! Benchmark: the hour-long soak. Run with
//! `cargo build --release --bins && cargo bench -p bws-system-tests --bench soak`.
//! For each hardware kind in `BWS_SOAK_HARDWARE` (default `simulated,io_node`) it runs
//! `bws soak --minutes $BWS_SOAK_MINUTES (60) --seed $BWS_SOAK_SEED (1)` on its own
//! configuration (unique unit, free loopback ports, recordings rotated every 15 minutes) and
//! keeps each run's report, plots and recordings in `$BWS_SOAK_OUT` (default
//! `out/soak-bench/<hardware>`). It prints each run's summary table and a line of figures:
//! episodes passed, samples received / recorded / missing, the largest RSS growth after the
//! first minute (bytes per hour, of the longest life of each process), the largest lateness
//! p99 of any minute. The soak itself decides pass or fail (its exit status), as in CI.

use bws_system_tests::{bws_in, unique_unit, TestConfig};
use std::time::Duration;

fn main() {
    let kinds = std::env::var("BWS_SOAK_HARDWARE").unwrap_or("simulated,io_node".into());
    let minutes: f64 = std::env::var("BWS_SOAK_MINUTES")
        .ok()
        .and_then(|m| m.parse().ok())
        .unwrap_or(60.0);
    let seed = std::env::var("BWS_SOAK_SEED").unwrap_or("1".into());
    let base =
        std::path::PathBuf::from(std::env::var("BWS_SOAK_OUT").unwrap_or("out/soak-bench".into()));
    let mut failed = false;
    for kind in kinds.split(',').map(str::trim).filter(|k| !k.is_empty()) {
        let dir = std::fs::canonicalize(".")
            .expect("cwd")
            .join(&base)
            .join(kind);
        std::fs::create_dir_all(&dir).expect("out dir");
        let cfg = TestConfig::write(&dir, &unique_unit("soakbench"));
        cfg.edit("kind = \"simulated\"", &format!("kind = \"{kind}\""));
        let m = minutes.to_string();
        let args = [
            "soak",
            "--config",
            cfg.path.to_str().expect("path"),
            "--minutes",
            &m,
            "--seed",
            &seed,
            "--out",
            dir.to_str().expect("path"),
            "--quiet",
        ];
        eprintln!(
            "soak bench: {kind}, {minutes} min, seed {seed}, in {}",
            dir.display()
        );
        let run = bws_in(
            &dir,
            &args,
            Duration::from_secs_f64(minutes * 60.0 * 1.5 + 600.0),
        );
        let r: serde_json::Value = run
            .stdout
            .lines()
            .rev()
            .find_map(|l| serde_json::from_str(l).ok())
            .unwrap_or_default();
        let table: String = run
            .stderr
            .lines()
            .skip_while(|l| !l.starts_with("process"))
            .take_while(|l| !l.starts_with("bws soak:"))
            .map(|l| format!("{l}\n"))
            .collect();
        println!("== {kind}\n{table}");
        let growth = r["memory_growth_after_first_minute"]
            .as_object()
            .map(|g| {
                g.values()
                    .filter_map(|v| v["rss_bytes_per_hour"].as_f64())
                    .fold(f64::MIN, f64::max)
            })
            .unwrap_or(f64::NAN);
        let late = r["per_minute"]
            .as_array()
            .map(|m| {
                m.iter()
                    .filter_map(|x| x["lateness_p99_max_us"].as_f64())
                    .fold(0.0, f64::max)
            })
            .unwrap_or(f64::NAN);
        println!(
            "soak {kind}: exit {:?}, {}/{} episodes, samples received {} recorded {} missing {}, \
             not recorded during viewer restarts {}, largest RSS growth {:.2} MB/h, worst minute's \
             lateness p99 {late:.0} µs, problems {}",
            run.code,
            r["passed"],
            r["episodes"],
            r["samples_received"],
            r["recordings"]["recorded"],
            r["samples_missing"],
            r["recordings"]["not_recorded_during_restarts"],
            growth / 1e6,
            r["problems"]
        );
        if run.code != Some(0) {
            failed = true;
            eprintln!("{}", run.stderr);
        }
    }
    if failed {
        std::process::exit(1);
    }
}
