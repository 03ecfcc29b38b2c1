//! `bws-control-loop bench`: the service run for a while with a telemetry subscriber
//! attached, on either hardware kind, interleaved with a bare loop on the same clock (the
//! machine's floor, [`floor`]); timing, CPU and memory reported as figures and as ratios to
//! that floor ([`ratios`]).

pub mod floor;
pub mod ratios;

use crate::service::{self, RunArgs};
use anyhow::{anyhow, bail, Result};
use bws_config::Config;
use bws_hardware::rt;
use floor::{bare_loop, start_node, steal_since};
use ratios::{per_cpu_ms, KindRuns, Ratios};
use std::sync::atomic::Ordering::*;
use std::sync::Arc;
use std::time::Duration;

/// The hardware a benchmark runs against.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum BenchHardware {
    /// The in-process simulated SEA.
    Simulated,
    /// `bws-sea-node` in its own process, over the I/O node protocol.
    IoNode,
    /// Both, one after the other, side by side.
    Both,
}

/// `bench`'s flags.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    /// The service's flags.
    #[command(flatten)]
    pub run: RunArgs,
    /// Length of the measurement, s.
    #[arg(long, default_value_t = 60.0)]
    pub seconds: f64,
    /// Rounds the measurement is split into, each a bare loop then the service (the host's
    /// noise comes and goes: interleaved, both see the same host).
    #[arg(long, default_value_t = 4)]
    pub rounds: u32,
    /// Hardware (default: `[hardware] kind`); `io-node` starts `bws-sea-node` (beside this
    /// binary) on `zenoh.io_node_listen`.
    #[arg(long, value_enum)]
    pub hardware: Option<BenchHardware>,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// `bench`: `--rounds` rounds, each a bare loop then the service on each hardware kind, for
/// `--seconds / --rounds` each. The host's noise (steal, other tenants) comes and goes over
/// seconds; interleaved, the bare loop and the service see the same host, where one long bare
/// run followed by one long service run compared two different minutes (ratios of 0.7× and 13×
/// in two runs of one build, with 60 and 730 ms of steal). Reported: the pooled figures of all
/// rounds and their ratios, and the median over rounds of each round's ratios.
pub fn run(
    cfg: Config,
    zcfg: bws_bus::ZenohConfig,
    b: &BenchArgs,
    config: Option<&std::path::Path>,
) -> Result<()> {
    use crate::timing::Histogram;
    use bws_config::HardwareKind;
    if !(b.rounds >= 1 && b.seconds / b.rounds as f64 >= 1.0) {
        bail!(
            "--rounds {}: must be at least 1, with rounds of at least 1 s (--seconds {})",
            b.rounds,
            b.seconds
        );
    }
    let block = b.seconds / b.rounds as f64;
    let period_us = (1e6 / cfg.loop_.rate_hz).round() as u64;
    let kinds = match b.hardware {
        Some(BenchHardware::Simulated) => vec![HardwareKind::Simulated],
        Some(BenchHardware::IoNode) => vec![HardwareKind::IoNode],
        Some(BenchHardware::Both) => vec![HardwareKind::Simulated, HardwareKind::IoNode],
        None => vec![cfg.hardware.kind],
    };
    let bare = Histogram::default();
    let mut runs: Vec<KindRuns> = kinds
        .iter()
        .map(|&kind| KindRuns {
            kind,
            pooled: Histogram::default(),
            rounds: Vec::new(),
            ratios: Vec::new(),
            last: serde_json::Value::Null,
        })
        .collect();
    for r in 0..b.rounds {
        let steal0 = rt::steal_ns_per_cpu();
        let h = bare_loop(&cfg, block)?;
        let bare_steal = steal_since(&steal0);
        let bw = h.wakeups(block, period_us);
        bare.add(&h);
        if !b.json {
            println!(
                "round {}/{}: bare loop (the machine's floor, same clock, priority, CPU and PM \
                 QoS, {block} s): wake-up late p50 {:.0} µs, p99 {:.0} µs, p99.9 {:.0} µs, max \
                 {:.0} µs, {:.2} late periods/s; steal {} ms per CPU",
                r + 1,
                b.rounds,
                bw.p50_us,
                bw.p99_us,
                bw.p999_us,
                bw.max_us,
                bw.late_per_s,
                per_cpu_ms(&bare_steal)
            );
        }
        for k in runs.iter_mut() {
            let mut c = cfg.clone();
            let mut z = zcfg.clone();
            c.hardware.kind = k.kind;
            let _node = match k.kind {
                HardwareKind::IoNode => {
                    let ep = c.zenoh.io_node_listen.clone();
                    if !z.connect.contains(&ep) {
                        z.connect.push(ep.clone());
                    }
                    Some(start_node(config, &c.loop_.unit, &ep)?)
                }
                HardwareKind::Simulated => None,
            };
            let (v, h) = bench(c, z, b, block)?;
            k.pooled.add(&h);
            let w = h.wakeups(block, period_us);
            let rr = Ratios::of(&w, &bw);
            if !b.json {
                println!(
                    "round {}/{}: {} vs this round's bare loop: p50 {:.2}×, p99 {:.2}×, late \
                     periods/s {:.2} vs {:.2}",
                    r + 1,
                    b.rounds,
                    k.kind.name(),
                    rr.p50,
                    rr.p99,
                    w.late_per_s,
                    bw.late_per_s
                );
            }
            k.rounds.push(serde_json::json!({
                "bare_loop": bw,
                "bare_steal_ms_per_cpu": bare_steal,
                "service": {
                    "wakeups": w,
                    "vs_bare_loop": rr,
                    "steal_ms_per_cpu": v["hypervisor_steal_ms_per_cpu"],
                },
            }));
            k.ratios.push(rr);
            k.last = v;
        }
    }
    let seconds = block * b.rounds as f64;
    let baseline = bare.wakeups(seconds, period_us);
    if !b.json {
        println!(
            "\nall {} rounds ({seconds} s of each): bare loop wake-up late p50 {:.0} µs, p99 {:.0} µs, \
             p99.9 {:.0} µs, max {:.0} µs, {:.2} late periods/s",
            b.rounds,
            baseline.p50_us,
            baseline.p99_us,
            baseline.p999_us,
            baseline.max_us,
            baseline.late_per_s
        );
    }
    let met = |yes: bool| if yes { "met" } else { "not met" };
    let mut results = Vec::new();
    for k in runs {
        let w = k.pooled.wakeups(seconds, period_us);
        let r = Ratios::of(&w, &baseline);
        let med = Ratios::median(&k.ratios);
        if !b.json {
            println!(
                "{}: wake-up late p50 {:.0} µs, p99 {:.0} µs, p99.9 {:.0} µs, max {:.0} µs, {:.2} \
                 late periods/s\n  vs the bare loop, pooled: p50 {:.2}×, p99 {:.2}×, p99.9 {:.2}×, \
                 max {:.2}×, late periods/s {:.2}×\n  median of the rounds' ratios: p50 {:.2}×, \
                 p99 {:.2}×, late periods/s {:.2}×\n  goal (≤ 1.2× p50 and p99, ≤ 1.5× late \
                 periods/s): pooled {}, median {}",
                k.kind.name(),
                w.p50_us,
                w.p99_us,
                w.p999_us,
                w.max_us,
                w.late_per_s,
                r.p50,
                r.p99,
                r.p999,
                r.max,
                r.late_per_s,
                med.p50,
                med.p99,
                med.late_per_s,
                met(r.meets_goal()),
                met(med.meets_goal()),
            );
        }
        let mut v = k.last;
        v["rounds"] = serde_json::json!(b.rounds);
        v["round_seconds"] = serde_json::json!(block);
        v["wakeups_all_rounds"] = serde_json::to_value(w)?;
        v["vs_bare_loop"] = serde_json::to_value(r)?;
        v["vs_bare_loop_median_of_rounds"] = serde_json::to_value(med)?;
        v["goal_met"] =
            serde_json::json!({"pooled": r.meets_goal(), "median_of_rounds": med.meets_goal()});
        v["bare_loop"] = serde_json::to_value(baseline)?;
        v["per_round"] = serde_json::Value::Array(k.rounds);
        results.push(v);
    }
    let f = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    if results.len() == 2 {
        let (a, n) = (&results[0], &results[1]);
        if b.json {
            println!(
                "{}",
                serde_json::to_string_pretty(&serde_json::json!({
                    "simulated": a, "io_node": n,
                }))?
            );
        } else {
            println!("\nside by side (the last round, {block} s each)");
            println!(
                "{:<28}{:>14}{:>14}{:>10}",
                "", "in-process", "io node", "ratio"
            );
            for k in [
                "lateness_p50_us",
                "lateness_p99_us",
                "period_error_p99_us",
                "step_cpu_mean_ns",
                "process_cpu_share_of_one_core",
            ] {
                println!(
                    "{k:<28}{:>14.2}{:>14.2}{:>10.2}",
                    f(a, k),
                    f(n, k),
                    f(n, k) / f(a, k)
                );
            }
            let io = &n["io"];
            println!(
                "io node: reading age p50 {} µs p99 {} µs max {} µs; round trip (reading out → \
                 command in, the node's clock) p50 {} µs p99 {} µs max {} µs, jitter {} µs; \
                 {} readings, {} missed",
                io["reading_age_p50_us"],
                io["reading_age_p99_us"],
                io["reading_age_max_us"],
                io["round_trip_p50_us"],
                io["round_trip_p99_us"],
                io["round_trip_max_us"],
                io["round_trip_jitter_us"],
                io["readings"],
                io["missed"]
            );
        }
    } else if let Some(v) = results.first() {
        if b.json {
            println!("{}", serde_json::to_string_pretty(v)?);
        }
    }
    Ok(())
}

/// The late periods of a run by cause, the worst of the latest, and the hypervisor's steal.
fn print_late(late: &bws_messages::LateStats, steal_ms: &[f64]) {
    let causes: Vec<String> = bws_messages::LateCause::ALL
        .iter()
        .map(|&c| format!("{} {}", c.name(), late.count(c)))
        .filter(|s| !s.ends_with(" 0"))
        .collect();
    println!(
        "late periods (≥ 1 period): {}{}; loop thread: {} minor / {} major page faults, {} \
         times preempted",
        late.events,
        if causes.is_empty() {
            String::new()
        } else {
            format!(" ({})", causes.join(", "))
        },
        late.minor_faults,
        late.major_faults,
        late.involuntary_switches
    );
    let mut worst = late.recent.clone();
    worst.sort_by(|a, b| b.lateness_us.total_cmp(&a.lateness_us));
    for e in worst.iter().take(5) {
        println!(
            "  at {:.3} s: {:.0} µs late, {} (step before {:.0} µs, {} faults, {} preempted, \
             publisher {})",
            e.t_s,
            e.lateness_us,
            e.cause.name(),
            e.prev_step_us,
            e.minor_faults + e.major_faults,
            e.involuntary_switches,
            if e.publishing { "busy" } else { "idle" }
        );
    }
    if !steal_ms.is_empty() {
        println!(
            "hypervisor steal during the run: {} ms per CPU (time the machine's CPUs did not run)",
            per_cpu_ms(steal_ms)
        );
    }
}

/// One benchmark run; prints its text report unless `--json`, returns the figures.
fn bench(
    cfg: Config,
    zcfg: bws_bus::ZenohConfig,
    b: &BenchArgs,
    seconds: f64,
) -> Result<(serde_json::Value, crate::timing::Histogram)> {
    let hardware = cfg.hardware.kind;
    let unit = cfg.loop_.unit.clone();
    let rate = cfg.loop_.rate_hz;
    let (tx, rx) = tokio::sync::oneshot::channel();
    let listen = zcfg.listen.clone();
    // The subscriber's threads, like the service's, off a pinned loop's CPU.
    if let Some(c) = cfg.loop_.cpu_affinity {
        if let Err(e) = rt::avoid_cpu(c) {
            tracing::warn!("bws-control-loop bench: {e}");
        }
    }
    let service = std::thread::spawn(move || service::run(cfg, zcfg, Some(seconds), Some(tx)));
    // A subscriber in its own session, connected over loopback TCP like a viewer would be.
    // Zenoh needs the multi-thread scheduler; one worker is enough for the subscriber.
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    let (received, shared) = rt.block_on(async move {
        let shared = rx.await.map_err(|_| anyhow!("service failed to start"))?;
        let sub_cfg = bws_bus::ZenohConfig {
            mode: "peer".into(),
            listen: vec![],
            connect: listen,
            multicast_scouting: false,
            identity: None,
        };
        let session = bws_bus::open(&sub_cfg).await?;
        let count = Arc::new(std::sync::atomic::AtomicU64::new(0));
        let c = count.clone();
        let _sub = session
            .declare_subscriber(bws_messages::keys::samples(&unit))
            .callback(move |s| {
                if let Ok(batch) =
                    bws_messages::decode::<bws_messages::SampleBatch>(&s.payload().to_bytes())
                {
                    c.fetch_add(batch.samples.len() as u64, Relaxed);
                }
            })
            .await
            .map_err(|e| anyhow!("{e}"))?;
        let cpu0 = rt::process_cpu_ns();
        let steal0 = rt::steal_ns_per_cpu();
        let t0 = std::time::Instant::now();
        let mut rss_max = 0;
        while !shared.stop.load(Acquire) {
            rss_max = rss_max.max(rt::rss_bytes());
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
        let cpu = (rt::process_cpu_ns() - cpu0) as f64 / t0.elapsed().as_nanos() as f64;
        let steal = steal_since(&steal0);
        tokio::time::sleep(Duration::from_millis(300)).await;
        Ok::<_, anyhow::Error>(((count.load(Relaxed), cpu, rss_max, steal), shared))
    })?;
    service
        .join()
        .map_err(|_| anyhow!("service thread panicked"))??;
    let (received, cpu_share, rss, steal_ms) = received;
    let cfg2 = bws_config::default_config()?;
    let mut st = crate::bus::stats(&shared, &cfg2, &mut Default::default());
    st.rate_hz = rate;
    let wakeups = shared
        .timing
        .lateness
        .wakeups(seconds, (1e6 / rate).round() as u64);
    let lateness = crate::timing::Histogram::default();
    lateness.add(&shared.timing.lateness);
    let out = serde_json::json!({
        "rate_hz": rate,
        "seconds": seconds,
        "periods": st.periods,
        "period_error_p50_us": st.period_error_p50_us,
        "period_error_p99_us": st.period_error_p99_us,
        "period_error_max_us": st.period_error_max_us,
        "lateness_p50_us": st.lateness_p50_us,
        "lateness_p99_us": st.lateness_p99_us,
        "lateness_max_us": st.lateness_max_us,
        "overruns": st.overruns,
        "dropped_samples": st.dropped_samples,
        "samples_received_by_subscriber": received,
        "step_cpu_mean_ns": st.step_cpu_mean_ns,
        "step_cpu_max_ns": st.step_cpu_max_ns,
        "process_cpu_share_of_one_core": cpu_share,
        "rss_max_bytes": rss,
        "rt": st.rt,
        "hardware": hardware.name(),
        "io": st.io,
        "wakeups": wakeups,
        "late": st.late,
        "hypervisor_steal_ms_per_cpu": steal_ms,
    });
    if !b.json {
        println!(
            "{} periods at {rate} Hz in {} s ({})",
            st.periods,
            seconds,
            hardware.name()
        );
        println!(
            "period error  p50 {:.1} µs  p99 {:.1} µs  max {:.1} µs",
            st.period_error_p50_us, st.period_error_p99_us, st.period_error_max_us
        );
        println!(
            "wake-up late  p50 {:.1} µs  p99 {:.1} µs  max {:.1} µs",
            st.lateness_p50_us, st.lateness_p99_us, st.lateness_max_us
        );
        println!(
            "overruns {}  dropped {}  received by the subscriber {received}",
            st.overruns, st.dropped_samples
        );
        println!(
            "step CPU mean {:.0} ns max {:.0} ns; process CPU {:.1} % of one core; RSS max \
             {:.1} MiB",
            st.step_cpu_mean_ns,
            st.step_cpu_max_ns,
            100.0 * cpu_share,
            rss as f64 / (1024.0 * 1024.0)
        );
        println!("real-time grant: {}", serde_json::to_string(&st.rt)?);
        print_late(&st.late, &steal_ms);
        if let Some(io) = &st.io {
            println!("io link: {}", serde_json::to_string(io)?);
        }
    }
    Ok((out, lateness))
}
