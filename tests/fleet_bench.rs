//! Benchmark: how many simulated units this machine runs at 1 kHz behind one router. Run with
//! `cargo build --release --bins && cargo bench -p bws-system-tests --bench fleet` (the
//! release binaries sit beside the bench executable). `BWS_FLEET_SIZES` sets the fleet sizes
//! tried (default `1,2,3,4,6,8,10,12`), `BWS_FLEET_SECONDS` the measured window (30).
//!
//! For each size N: `bws fleet up` with N units (each its loop on the in-process simulated
//! SEA, supervisor and viewer; the router; security on: QUIC, mutual TLS, logins, the fleet's
//! generated rules), a therapist starts a session at 100 N on every unit, and a station (its
//! own login) watches. After 5 s of settling, over the window:
//! - **the loops' lateness p99**: each loop's own figure over each second
//!   (`bws/<unit>/loop/stats`, `lateness_recent_p99_us`), the median over the window's
//!   seconds per unit, then the median and the worst over the units; overruns are the
//!   window's own (the counter's increase);
//! - **the router's CPU** and the machine's (`/proc/<pid>/stat`, `/proc/stat`);
//! - **the station's lag**: for every status it receives, its arrival time minus the
//!   supervisor's Zenoh timestamp (same clock: one machine), p50 and p99;
//! - **force error** of every unit against its 100 N (worst unit's RMS), to see the loops
//!   still hold their patients.
//!
//! It stops at the first N whose median lateness p99 is at least twice N = 1's, measured in
//! the same run (the baseline: this host's own floor); with `BWS_FLEET_ALL=1` it goes on
//! through every size.

use bws_client::Client;
use bws_messages::{LoopStats, SampleBatch, SessionState, Status};
use bws_system_tests::{fleet_rig, percentile, proc_usage, TempDir};
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};

/// Per-second lateness p50 and p99 of one unit, µs.
type Series = (Vec<f64>, Vec<f64>);

#[derive(Default)]
struct Watch {
    stats: BTreeMap<String, LoopStats>,
    /// Per unit: the per-second lateness p50 and p99 within the window, µs.
    recent: BTreeMap<String, Series>,
    /// Per unit: overruns at the window's start.
    overruns0: BTreeMap<String, u64>,
    status: BTreeMap<String, Status>,
    lag_ms: Vec<f64>,
    err2: BTreeMap<String, (f64, u64)>,
    measuring: bool,
}

/// Busy and total jiffies of the whole machine.
fn machine_jiffies() -> (f64, f64) {
    let s = std::fs::read_to_string("/proc/stat").unwrap_or_default();
    let f: Vec<f64> = s
        .lines()
        .next()
        .unwrap_or("")
        .split_whitespace()
        .skip(1)
        .filter_map(|x| x.parse().ok())
        .collect();
    let total: f64 = f.iter().sum();
    let idle = f.get(3).copied().unwrap_or(0.0) + f.get(4).copied().unwrap_or(0.0);
    (total - idle, total)
}

struct Row {
    n: usize,
    lateness_p99_median_us: f64,
    lateness_p99_worst_us: f64,
    lateness_p50_median_us: f64,
    overruns: u64,
    router_cpu_pct: f64,
    machine_cpu_pct: f64,
    lag_p50_ms: f64,
    lag_p99_ms: f64,
    force_rms_worst_n: f64,
    dropped: u64,
}

async fn one(dir: &TempDir, n: usize, window: Duration, certs: Option<&std::path::Path>) -> Row {
    let units: Vec<String> = (1..=n).map(|i| format!("bench-u{i}")).collect();
    let d = dir.0.clone();
    let us = units.clone();
    let name = format!("fleet{n}");
    let certs = certs.map(|c| c.to_path_buf());
    let fleet = tokio::task::spawn_blocking(move || {
        fleet_rig::start(
            &d,
            &name,
            us.clone(),
            &[("therapist-all", us)],
            &["desk"],
            None,
            certs.as_deref(),
        )
    })
    .await
    .expect("fleet up");
    let desk = fleet.session_as("desk").await;
    let t = fleet.session_as("therapist-all").await;
    let w: Arc<Mutex<Watch>> = Arc::default();
    let w1 = w.clone();
    let _stats = desk
        .declare_subscriber("bws/*/loop/stats")
        .callback(move |m| {
            if let Ok(s) = bws_messages::decode::<LoopStats>(&m.payload().to_bytes()) {
                if let Ok(mut g) = w1.lock() {
                    if g.measuring {
                        let e = g.recent.entry(s.unit.clone()).or_default();
                        e.0.push(s.lateness_recent_p50_us);
                        e.1.push(s.lateness_recent_p99_us);
                    } else if g.recent.is_empty() {
                        g.overruns0.insert(s.unit.clone(), s.overruns);
                    }
                    g.stats.insert(s.unit.clone(), s);
                }
            }
        })
        .await
        .expect("stats");
    let w2 = w.clone();
    let _status = desk
        .declare_subscriber("bws/*/supervisor/status")
        .callback(move |m| {
            let arrived = SystemTime::now();
            if let Ok(s) = bws_messages::decode::<Status>(&m.payload().to_bytes()) {
                if let Ok(mut g) = w2.lock() {
                    if g.measuring {
                        if let Some(ts) = m.timestamp() {
                            let sent = ts.get_time().to_system_time();
                            if let Ok(d) = arrived.duration_since(sent) {
                                g.lag_ms.push(d.as_secs_f64() * 1e3);
                            }
                        }
                    }
                    g.status.insert(s.unit.clone(), s);
                }
            }
        })
        .await
        .expect("status");
    let w3 = w.clone();
    let _samples = desk
        .declare_subscriber("bws/*/loop/samples")
        .callback(move |m| {
            if let Ok(b) = bws_messages::decode::<SampleBatch>(&m.payload().to_bytes()) {
                if let Ok(mut g) = w3.lock() {
                    if g.measuring {
                        let e = g.err2.entry(b.unit.clone()).or_default();
                        for s in &b.samples {
                            e.0 += (s.force_n - 100.0).powi(2);
                            e.1 += 1;
                        }
                    }
                }
            }
        })
        .await
        .expect("samples");
    for u in &units {
        let c = Client::on_session(t.clone(), u, "therapist-all", Duration::from_secs(5));
        fleet_rig::start_session(&c, u, 100.0).await;
    }
    fleet_rig::until("every unit supporting", 60, || {
        let g = w.lock().expect("w");
        units.iter().all(|u| {
            g.status.get(u).is_some_and(|s| {
                s.state == SessionState::Supporting
                    && s.force_n.is_some_and(|f| (f - 100.0).abs() < 2.0)
            })
        })
    })
    .await;
    tokio::time::sleep(Duration::from_secs(5)).await;
    let router = fleet.router_pid();
    let (r0, _) = proc_usage(router);
    let (b0, t0) = machine_jiffies();
    let c0 = Instant::now();
    w.lock().expect("w").measuring = true;
    tokio::time::sleep(window).await;
    w.lock().expect("w").measuring = false;
    let secs = c0.elapsed().as_secs_f64();
    let (r1, _) = proc_usage(router);
    let (b1, t1) = machine_jiffies();
    // The stats of the window's end (published once a second).
    tokio::time::sleep(Duration::from_millis(1100)).await;
    let row = {
        let g = w.lock().expect("w");
        let per_unit = |pick: fn(&Series) -> &Vec<f64>| -> Vec<f64> {
            units
                .iter()
                .map(|u| {
                    g.recent
                        .get(u)
                        .map_or(f64::NAN, |r| percentile(pick(r), 0.5))
                })
                .collect()
        };
        let p99 = per_unit(|r| &r.1);
        let p50 = per_unit(|r| &r.0);
        let row = Row {
            n,
            lateness_p99_median_us: percentile(&p99, 0.5),
            lateness_p99_worst_us: p99.iter().copied().fold(0.0, f64::max),
            lateness_p50_median_us: percentile(&p50, 0.5),
            overruns: units
                .iter()
                .filter_map(|u| Some(g.stats.get(u)?.overruns - g.overruns0.get(u)?))
                .sum(),
            router_cpu_pct: (r1 - r0) / secs * 100.0,
            machine_cpu_pct: if t1 > t0 {
                (b1 - b0) / (t1 - t0) * 100.0
            } else {
                f64::NAN
            },
            lag_p50_ms: percentile(&g.lag_ms, 0.5),
            lag_p99_ms: percentile(&g.lag_ms, 0.99),
            force_rms_worst_n: units
                .iter()
                .map(|u| {
                    g.err2
                        .get(u)
                        .map_or(f64::NAN, |(s, k)| (s / (*k).max(1) as f64).sqrt())
                })
                .fold(0.0, f64::max),
            dropped: units
                .iter()
                .filter_map(|u| g.stats.get(u))
                .map(|s| s.dropped_samples)
                .sum(),
        };
        row
    };
    let _ = desk.close().await;
    let _ = t.close().await;
    drop(fleet);
    row
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    // `cargo bench` passes --bench; a filter that is not ours means another bench was asked for.
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    if args
        .iter()
        .any(|a| !a.starts_with('-') && !"fleet".contains(a.as_str()))
    {
        return;
    }
    let sizes: Vec<usize> = std::env::var("BWS_FLEET_SIZES")
        .unwrap_or_else(|_| "1,2,3,4,6,8,10,12".into())
        .split(',')
        .filter_map(|x| x.trim().parse().ok())
        .collect();
    let window = Duration::from_secs(
        std::env::var("BWS_FLEET_SECONDS")
            .ok()
            .and_then(|x| x.parse().ok())
            .unwrap_or(30),
    );
    let dir = TempDir::new("fleet-bench");
    // One set of certificates for the largest fleet; smaller ones use a subset of its logins.
    let biggest = sizes.iter().copied().max().unwrap_or(1);
    let names: Vec<String> = (1..=biggest).map(|i| format!("bench-u{i}")).collect();
    let base = bws_system_tests::TestConfig::write_secure(&dir.0, "bench-base");
    let file = dir.0.join("all.toml");
    std::fs::write(
        &file,
        fleet_rig::description(
            &base.path,
            &names,
            &[("therapist-all", names.clone())],
            &["desk"],
        ),
    )
    .expect("description");
    let certs = dir.0.join("all").join("certs");
    fleet_rig::make_certs(&file, &certs, &[]);
    println!(
        "{:>3} {:>14} {:>14} {:>13} {:>9} {:>11} {:>12} {:>12} {:>12} {:>13} {:>8}",
        "N",
        "late p99 med",
        "late p99 max",
        "late p50 med",
        "overruns",
        "router CPU",
        "machine CPU",
        "lag p50 ms",
        "lag p99 ms",
        "force RMS N",
        "dropped"
    );
    let mut base_p99 = None;
    let mut doubled = None;
    for n in sizes {
        let r = one(&dir, n, window, Some(&certs)).await;
        println!(
            "{:>3} {:>11.0} µs {:>11.0} µs {:>10.0} µs {:>9} {:>10.1}% {:>11.1}% {:>12.2} {:>12.2} {:>13.3} {:>8}",
            r.n,
            r.lateness_p99_median_us,
            r.lateness_p99_worst_us,
            r.lateness_p50_median_us,
            r.overruns,
            r.router_cpu_pct,
            r.machine_cpu_pct,
            r.lag_p50_ms,
            r.lag_p99_ms,
            r.force_rms_worst_n,
            r.dropped
        );
        let b = *base_p99.get_or_insert(r.lateness_p99_median_us);
        let ratio = r.lateness_p99_median_us / b;
        println!("    lateness p99 / N=1's: {ratio:.2}");
        if ratio >= 2.0 && doubled.is_none() {
            println!("FLEET lateness p99 doubled at N = {n} (N = 1: {b:.0} µs)");
            doubled = Some(n);
            if std::env::var_os("BWS_FLEET_ALL").is_none() {
                return;
            }
        }
    }
    if doubled.is_none() {
        println!("FLEET lateness p99 did not double up to the largest N tried");
    }
}
