//! Benchmark: latency from a therapist command to the setpoint it produces, over 1000
//! commands, measured at each stage. Run with `cargo build --release --bins && cargo bench -p
//! bws-system-tests --bench latency` (the release binaries sit beside the bench executable).
//!
//! While supporting 100 N, each command moves the target by ±0.1 N (the supervisor publishes
//! the next point of the shaped trajectory as soon as it has handled the command). For each
//! command, from the instant before it is sent (CLOCK_MONOTONIC, the same clock in every
//! process on this host):
//! - `on the wire`: this process's setpoint subscriber receives the first new setpoint (one
//!   hop from the supervisor, as the loop is);
//! - `in the loop's queue`: the loop process's subscriber queued it for the real-time thread
//!   (`SetpointReceipt::queued_ns`, published back in the sample batches);
//! - `first sample`: the real-time thread computed the first sample that uses it
//!   (`SetpointReceipt::used_ns`: at most one period after the queue);
//! - `reply`: the command's reply arrived here (two hops: command in, reply out).
//!
//! First, the floor in the same run, with the services running: this process and a child
//! process of its own (`--echo`), bare Zenoh sessions over loopback TCP with the services'
//! settings, time one `put` hop (express, `RealTime`) and one `get` hop (to the queryable's
//! callback) one way, 1000 times each, from the child's receive stamps. A command crosses one
//! of each before the loop has it, plus the supervisor's own work. Then the same with Zenoh's
//! low-latency unicast transport (`transport/unicast/lowlatency`, which needs QoS off), for
//! comparison: the services do not use it (no priorities without QoS).

use bws_control::metrics::quantile;
use bws_messages::command::Command;
use bws_messages::{decode, keys, SampleBatch, Setpoint, SetpointReceipt};
use bws_system_tests::rig::system;
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// CLOCK_MONOTONIC, ns: the clock the loop stamps its receipts with (std's `Instant` is the
/// same clock but does not show its value).
#[allow(unsafe_code)]
fn monotonic_ns() -> u64 {
    // SAFETY: clock_gettime writes into the timespec we own.
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// A bare session for the floor; `lowlatency`: Zenoh's low-latency unicast transport (QoS off,
/// which it requires: no priorities, one queue), both ends alike, for comparison.
async fn floor_session(
    listen: Vec<String>,
    connect: Vec<String>,
    lowlatency: bool,
) -> zenoh::Session {
    let mut c = bws_bus::zenoh_config(&bws_bus::ZenohConfig {
        mode: "peer".into(),
        listen,
        connect,
        multicast_scouting: false,
        identity: None,
    })
    .expect("config");
    if lowlatency {
        c.insert_json5("transport/unicast/lowlatency", "true")
            .expect("lowlatency");
        c.insert_json5("transport/unicast/qos/enabled", "false")
            .expect("qos");
    }
    zenoh::open(c).await.expect("session")
}

/// The command in flight: sent at `sent_ns` with the setpoint at `old_n`; `first` is the
/// first setpoint after it that moves the force (arrival ns, seq).
struct Armed {
    sent_ns: u64,
    old_n: f64,
    first: Option<(u64, u64)>,
}

/// The echo side of the floor measurement, run as a child process of this bench
/// (`latency --echo ENDPOINT`): answers each `ping` with a `pong` and each query with a reply,
/// both carrying the CLOCK_MONOTONIC instant it received them.
fn echo(endpoint: &str, lowlatency: bool) {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .expect("runtime");
    rt.block_on(async {
        let s = floor_session(vec![], vec![endpoint.to_string()], lowlatency).await;
        let pong = s
            .declare_publisher("bws/floor/pong")
            .priority(bws_bus::CONTROL_PRIORITY)
            .express(true)
            .await
            .expect("pong");
        let _ping = s
            .declare_subscriber("bws/floor/ping")
            .callback(move |_| {
                use zenoh::Wait;
                let _ = pong.put(monotonic_ns().to_le_bytes().to_vec()).wait();
            })
            .await
            .expect("ping");
        let _q = s
            .declare_queryable("bws/floor/cmd")
            .callback(move |q| {
                use zenoh::Wait;
                let at = monotonic_ns().to_le_bytes().to_vec();
                let _ = q.reply("bws/floor/cmd", at).express(true).wait();
            })
            .await
            .expect("queryable");
        println!("ready");
        // Until the bench closes our stdin.
        let _ = tokio::task::spawn_blocking(|| {
            let mut line = String::new();
            let _ = std::io::stdin().read_line(&mut line);
        })
        .await;
    });
}

/// One-way times of the two hops a command takes, bare, between this process and a child
/// process (the echo): `put` hops and `get` hops (to the queryable's callback), µs, from the
/// child's receive stamps on the shared monotonic clock.
async fn zenoh_floor(lowlatency: bool) -> (Vec<f64>, Vec<f64>) {
    use std::io::BufRead;
    let port = bws_system_tests::free_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let a = floor_session(vec![ep.clone()], vec![], lowlatency).await;
    let mut child = std::process::Command::new(std::env::current_exe().expect("exe"))
        .args(["--echo", &ep])
        .args(lowlatency.then_some("--lowlatency"))
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("echo process");
    let mut out = std::io::BufReader::new(child.stdout.take().expect("stdout"));
    let mut line = String::new();
    out.read_line(&mut line).expect("echo ready");
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<u64>();
    let _back = a
        .declare_subscriber("bws/floor/pong")
        .callback(move |s| {
            let b = s.payload().to_bytes();
            if let Ok(at) = <[u8; 8]>::try_from(b.as_ref()) {
                let _ = tx.send(u64::from_le_bytes(at));
            }
        })
        .await
        .expect("pong sub");
    let ping = a
        .declare_publisher("bws/floor/ping")
        .priority(bws_bus::CONTROL_PRIORITY)
        .express(true)
        .await
        .expect("ping");
    // Until both directions are routed.
    loop {
        ping.put(vec![0u8; 64]).await.expect("put");
        if tokio::time::timeout(Duration::from_millis(100), rx.recv())
            .await
            .is_ok()
        {
            break;
        }
    }
    while rx.try_recv().is_ok() {}
    let (mut put_hop, mut get_hop) = (vec![], vec![]);
    for _ in 0..1000 {
        let t = monotonic_ns();
        ping.put(vec![0u8; 64]).await.expect("put");
        if let Ok(Some(at)) = tokio::time::timeout(Duration::from_secs(1), rx.recv()).await {
            put_hop.push(at.saturating_sub(t) as f64 / 1000.0);
        }
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    for _ in 0..1000 {
        let t = monotonic_ns();
        let replies = a
            .get("bws/floor/cmd")
            .payload(vec![0u8; 64])
            .priority(bws_bus::CONTROL_PRIORITY)
            .express(true)
            .congestion_control(bws_bus::COMMAND_CONGESTION)
            .timeout(Duration::from_secs(1))
            .await
            .expect("get");
        if let Ok(r) = replies.recv_async().await {
            if let Ok(s) = r.result() {
                if let Ok(at) = <[u8; 8]>::try_from(s.payload().to_bytes().as_ref()) {
                    get_hop.push(u64::from_le_bytes(at).saturating_sub(t) as f64 / 1000.0);
                }
            }
        }
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    drop(child.stdin.take());
    let _ = child.wait();
    (put_hop, get_hop)
}

fn summary(name: &str, mut v: Vec<f64>) -> serde_json::Value {
    let mut q = |p| quantile(&mut v, p).unwrap_or(f64::NAN);
    let (p50, p99, max) = (q(0.5), q(0.99), q(1.0));
    println!("{name:<34} p50 {p50:>6.0} µs   p99 {p99:>6.0} µs   max {max:>6.0} µs");
    serde_json::json!({"p50_us": p50, "p99_us": p99, "max_us": max, "count": v.len()})
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--echo") {
        return echo(&args[i + 1], args.iter().any(|a| a == "--lowlatency"));
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    rt.block_on(async {
        let sys = system().await;
        sys.support(100.0).await;
        // The floor with the services running (the same load on the machine's two cores).
        let (put_hop, get_hop) = zenoh_floor(false).await;
        println!("the floor, this run (bare Zenoh, this process and a child, loopback TCP):");
        let mut floor = serde_json::json!({
            "put_hop": summary("one put hop, to another process", put_hop),
            "get_hop": summary("one get hop, to another's queryable", get_hop),
        });
        // What Zenoh's low-latency transport would change (the services keep QoS: e-stops
        // and setpoints go at RealTime priority, ahead of telemetry on a shared link).
        let (put_ll, get_ll) = zenoh_floor(true).await;
        floor["lowlatency_put_hop"] = summary("  low-latency transport, QoS off: put", put_ll);
        floor["lowlatency_get_hop"] = summary("  low-latency transport, QoS off: get", get_ll);
        // The newest setpoint seen here: (arrival ns, seq, force); and, for the command in
        // flight, the first setpoint after it that moves the force, taken in the callback
        // itself. Polled from here after the reply, the newest was often the next tick's
        // setpoint instead (the supervisor ticks every 2 ms): until 2026-12-18 the figures
        // timed that one (on the wire p50 806-810 µs in two runs that day, 543-595 µs in three
        // runs after the change, each with its own floor).
        let last: Arc<Mutex<Option<(u64, u64, f64)>>> = Arc::new(Mutex::new(None));
        let armed: Arc<Mutex<Option<Armed>>> = Arc::new(Mutex::new(None));
        let (l2, a2) = (last.clone(), armed.clone());
        let _sub = sys
            .session
            .declare_subscriber(keys::setpoint(&sys.unit))
            .callback(move |s| {
                let at = monotonic_ns();
                if let Ok(sp) = decode::<Setpoint>(&s.payload().to_bytes()) {
                    *l2.lock().expect("l") = Some((at, sp.seq, sp.force_n));
                    if let Some(a) = &mut *a2.lock().expect("a") {
                        if a.first.is_none() && at > a.sent_ns && sp.force_n != a.old_n {
                            a.first = Some((at, sp.seq));
                        }
                    }
                }
            })
            .await
            .expect("sub");
        let receipts: Arc<Mutex<BTreeMap<u64, SetpointReceipt>>> = Arc::default();
        let r2 = receipts.clone();
        let _samples = sys
            .session
            .declare_subscriber(keys::samples(&sys.unit))
            .callback(move |s| {
                if let Ok(b) = decode::<SampleBatch>(&s.payload().to_bytes()) {
                    let mut m = r2.lock().expect("r");
                    for r in b.setpoints {
                        m.insert(r.seq, r);
                    }
                }
            })
            .await
            .expect("samples sub");
        let (mut wire, mut queue, mut used, mut reply, mut in_loop) =
            (vec![], vec![], vec![], vec![], vec![]);
        let mut superseded = 0usize;
        let mut target = 100.0;
        for k in 0..1000 {
            // Wait until the setpoint is steady at the current target.
            loop {
                let v = last.lock().expect("l").map(|x| x.2);
                if v == Some(target) {
                    break;
                }
                tokio::time::sleep(Duration::from_millis(1)).await;
            }
            let old = target;
            target = if k % 2 == 0 { 100.1 } else { 100.0 };
            let sent = monotonic_ns();
            *armed.lock().expect("a") = Some(Armed {
                sent_ns: sent,
                old_n: old,
                first: None,
            });
            let r = sys
                .cmd(Command::SetSupport {
                    force_n: Some(target),
                    percent_bw: None,
                })
                .await;
            let replied = monotonic_ns();
            assert!(r.accepted, "{r:?}");
            let (arrived, seq) = loop {
                if let Some(first) = armed.lock().expect("a").as_ref().and_then(|a| a.first) {
                    break first;
                }
                tokio::time::sleep(Duration::from_micros(200)).await;
            };
            // Its receipt comes back with the next sample batch. A setpoint overwritten by a
            // newer one (a tick's) within the same loop period gets none: the newer one's
            // receipt stands for it (later, so the figures err on the slow side), counted.
            let wait_from = std::time::Instant::now();
            let receipt = loop {
                if let Some((&s, &r)) = receipts.lock().expect("r").range(seq..).next() {
                    superseded += usize::from(s != seq);
                    break Some(r);
                }
                if wait_from.elapsed() > Duration::from_secs(2) {
                    break None;
                }
                tokio::time::sleep(Duration::from_millis(1)).await;
            };
            let us = |ns: u64| ns.saturating_sub(sent) as f64 / 1000.0;
            wire.push(us(arrived));
            reply.push(us(replied));
            if let Some(r) = receipt {
                queue.push(us(r.queued_ns));
                used.push(us(r.used_ns));
                in_loop.push(r.used_ns.saturating_sub(r.queued_ns) as f64 / 1000.0);
            }
        }
        let n = wire.len();
        println!(
            "therapist command -> setpoint, {n} commands (from the instant before sending; \
             {superseded} overwritten within their loop period, timed by the setpoint after them):"
        );
        let j = serde_json::json!({
            "floor": floor,
            "commands": n,
            "superseded_within_a_period": superseded,
            "on_the_wire": summary("on the wire (this process)", wire),
            "in_the_loop_queue": summary("in the loop process's queue", queue),
            "first_sample": summary("first sample that uses it", used),
            "queue_to_first_sample": summary("  of which queue -> first sample", in_loop),
            "reply": summary("reply received (two hops)", reply),
        });
        if std::env::args().any(|a| a == "--json") {
            println!("{}", serde_json::to_string_pretty(&j).expect("json"));
        }
    });
}
