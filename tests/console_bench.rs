//! Benchmark: the therapist's console with two browsers on its page. Run with `cargo build
//! --release --bins && cargo bench -p bws-system-tests --bench console` (the release binaries
//! sit beside the bench executable; Chromium, node and the driver as `tests/run.sh` installs
//! them). `BWS_CLICKS` sets the number of clicks (200).
//!
//! The real services (simulated SEA) and `bws console` on loopback; two headless Chromium
//! browsers (`tests/browser/console.mjs bench`), logged in as two therapists, hold the page
//! with its event stream. Measured:
//! - **the console's CPU and memory** with both browsers connected and the unit supporting
//!   the patient, over 20 s (`/proc/<pid>/stat` and `status`), and again while one browser
//!   clicks;
//! - **click → reply**: in the page, from the click on "Set limit" (the fall limit, alternating
//!   7 and 8 cm) to the supervisor's reply on screen (`performance.now()`);
//! - **status → page**: for every status the page's handler rendered, the wall-clock time it
//!   finished minus the time this process's own Zenoh subscriber received the same status
//!   (matched by its force: the latest arrival of that value before the render) from the
//!   supervisor: the console's
//!   50 ms event cadence, the browser and the render.
//!
//! Goals (issue 25): click → reply p99 <= 50 ms, status → page p99 <= 200 ms.

use bws_system_tests::console_rig::{browser, console_of, go, next};
use bws_system_tests::rig::system;
use bws_system_tests::{percentile as pct, proc_usage as usage, TempDir};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

fn unix_ms(t: SystemTime) -> f64 {
    t.duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64() * 1e3)
}

/// CPU share and RSS of `pid` over `secs`.
async fn window(pid: u32, secs: u64) -> (f64, u64) {
    let (c0, _) = usage(pid);
    let t0 = Instant::now();
    tokio::time::sleep(Duration::from_secs(secs)).await;
    let (c1, rss) = usage(pid);
    (100.0 * (c1 - c0) / t0.elapsed().as_secs_f64(), rss)
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    let sys = system().await;
    let dir = TempDir::new(&sys.unit);
    let (console, addr) = console_of(&sys, &dir).await;
    let pid = console.child.id();
    // The wall clock of this process's status arrivals (stamped with Instant).
    let (i0, w0) = (Instant::now(), SystemTime::now());
    let wall = |i: Instant| unix_ms(w0) + (i.saturating_duration_since(i0)).as_secs_f64() * 1e3;
    let (_, rss_idle) = usage(pid);
    let shot = dir.0.join("bench.png");
    let (rx, mut stdin) = browser(&sys.unit, &addr, "bench", &shot);
    tokio::task::block_in_place(|| next(&rx, "bench-ready"));
    sys.support(220.0).await;
    sys.wait("supporting", Duration::from_secs(30), |s| {
        matches!(s.state(), Some(bws_messages::SessionState::Supporting))
    })
    .await;
    let (cpu_watch, rss_watch) = window(pid, 20).await;
    let (c0, _) = usage(pid);
    let t0 = Instant::now();
    go(&mut stdin);
    let clicks = tokio::task::block_in_place(|| next(&rx, "clicks"));
    let (c1, rss_click) = usage(pid);
    let cpu_click = 100.0 * (c1 - c0) / t0.elapsed().as_secs_f64();
    let renders = tokio::task::block_in_place(|| next(&rx, "renders"));
    // Join each render with this process's arrival of the same status.
    let arrivals: Vec<(f64, f64)> = sys
        .status
        .lock()
        .expect("status")
        .iter()
        .filter_map(|(at, st)| Some((st.force_n?, wall(*at))))
        .collect();
    println!("bws console benchmark: two headless Chromium browsers on the page, the unit supporting 220 N");
    println!(
        "  console RSS: {:.1} MB before any browser, {:.1} MB with two watching, {:.1} MB after the clicks",
        rss_idle as f64 / 1024.0,
        rss_watch as f64 / 1024.0,
        rss_click as f64 / 1024.0
    );
    println!(
        "  console CPU: {cpu_watch:.1} % of one core with two browsers watching (20 s), {cpu_click:.1} % while one clicks"
    );
    println!(
        "  click -> reply on the page: {} clicks, p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms (goal p99 <= 50 ms)",
        clicks["n"], clicks["p50_ms"].as_f64().unwrap_or(f64::NAN),
        clicks["p99_ms"].as_f64().unwrap_or(f64::NAN),
        clicks["max_ms"].as_f64().unwrap_or(f64::NAN)
    );
    for (i, r) in renders["renders"]
        .as_array()
        .map(Vec::as_slice)
        .unwrap_or_default()
        .iter()
        .enumerate()
    {
        let lags: Vec<f64> = r
            .as_array()
            .map(Vec::as_slice)
            .unwrap_or_default()
            .iter()
            .filter_map(|x| {
                // The force is quantized (the sensor's 0.1 mm is 0.046 N), so a value recurs:
                // the latest arrival of it before the render (1 ms of clock granularity).
                let (t, f) = (x[0].as_f64()?, x[1].as_f64()?);
                let at = arrivals
                    .iter()
                    .filter(|(g, a)| *g == f && *a <= t + 1.0)
                    .map(|(_, a)| *a)
                    .fold(f64::NAN, f64::max);
                at.is_finite().then_some(t - at)
            })
            .collect();
        println!(
            "  status -> page, browser {}: {} statuses matched, p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms (goal p99 <= 200 ms)",
            i + 1,
            lags.len(),
            pct(&lags, 0.5),
            pct(&lags, 0.99),
            lags.iter().copied().fold(f64::NAN, f64::max)
        );
    }
    drop(console);
}
