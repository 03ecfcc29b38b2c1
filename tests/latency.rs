//! Benchmark: latency from a therapist command to the setpoint it produces on the wire, over
//! 1000 commands. Run with `cargo build --release --bins && cargo bench -p bws-system-tests
//! --bench latency` (the release binaries sit beside the bench executable).
//!
//! While supporting 100 N, each command moves the target by ±0.1 N; the latency is the time
//! from sending the command to receiving the first setpoint that differs from the steady one
//! (the supervisor publishes the next point of the shaped trajectory as soon as it has handled
//! the command). The loop applies a setpoint at its next period, at most one period later.

use bws_messages::command::Command;
use bws_messages::{decode, keys, Setpoint};
use bws_system_tests::system::system;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

fn main() {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    rt.block_on(async {
        let sys = system().await;
        sys.support(100.0).await;
        let last: Arc<Mutex<Option<(Instant, f64)>>> = Arc::new(Mutex::new(None));
        let l2 = last.clone();
        let _sub = sys
            .session
            .declare_subscriber(keys::setpoint(&sys.unit))
            .callback(move |s| {
                if let Ok(sp) = decode::<Setpoint>(&s.payload().to_bytes()) {
                    *l2.lock().expect("l") = Some((Instant::now(), sp.force_n));
                }
            })
            .await
            .expect("sub");
        let mut lat = Vec::new();
        let mut target = 100.0;
        for k in 0..1000 {
            // Wait until the setpoint is steady at the current target.
            loop {
                let v = last.lock().expect("l").map(|x| x.1);
                if v == Some(target) {
                    break;
                }
                tokio::time::sleep(Duration::from_millis(1)).await;
            }
            target = if k % 2 == 0 { 100.1 } else { 100.0 };
            let sent = Instant::now();
            let r = sys
                .cmd(Command::SetSupport {
                    force_n: Some(target),
                    percent_bw: None,
                })
                .await;
            assert!(r.accepted, "{r:?}");
            loop {
                if let Some((at, v)) = *last.lock().expect("l") {
                    if at > sent && v != if target == 100.1 { 100.0 } else { 100.1 } {
                        lat.push(at.duration_since(sent).as_secs_f64() * 1e6);
                        break;
                    }
                }
                tokio::time::sleep(Duration::from_micros(200)).await;
            }
        }
        lat.sort_by(|a, b| a.total_cmp(b));
        let q = |p: f64| lat[((p * lat.len() as f64).ceil() as usize).clamp(1, lat.len()) - 1];
        println!(
            "command -> setpoint latency over {} commands: p50 {:.0} us, p99 {:.0} us, max \
             {:.0} us",
            lat.len(),
            q(0.5),
            q(0.99),
            lat[lat.len() - 1]
        );
    });
}
