//! The benchmark's surroundings: the machine's own floor (a bare loop on the same clock, the
//! hypervisor's steal) and the I/O node process a benchmark starts.

use anyhow::{anyhow, Context, Result};
use bws_config::Config;
use bws_hardware::rt;
use std::time::Duration;

/// `bws-sea-node` started for a benchmark, stopped (killed) when dropped.
pub struct BenchNode(std::process::Child);

impl Drop for BenchNode {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts `bws-sea-node` beside this binary on `listen` and waits for its ready line.
pub fn start_node(config: Option<&std::path::Path>, unit: &str, listen: &str) -> Result<BenchNode> {
    use std::io::BufRead;
    let exe = std::env::current_exe()?
        .parent()
        .map(|d| d.join("bws-sea-node"))
        .ok_or_else(|| anyhow!("this binary has no folder"))?;
    let mut cmd = std::process::Command::new(&exe);
    if let Some(c) = config {
        cmd.arg("--config").arg(c);
    }
    let mut child = cmd
        .args(["--unit", unit, "--listen", listen, "--log-level", "warn"])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .with_context(|| format!("starting {} (build every binary first)", exe.display()))?;
    let out = child.stdout.take().ok_or_else(|| anyhow!("no stdout"))?;
    let node = BenchNode(child);
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(out).lines().map_while(Result::ok) {
            if line.contains("\"event\":\"ready\"") {
                let _ = tx.send(());
            }
        }
    });
    rx.recv_timeout(Duration::from_secs(30))
        .map_err(|_| anyhow!("bws-sea-node was not ready within 30 s"))?;
    Ok(node)
}

/// The machine's own floor, measured in the same run: a bare loop on the same clock (absolute
/// `CLOCK_MONOTONIC` sleeps), at the same SCHED_FIFO priority, on the same CPU, under the same PM
/// QoS request, with nothing else in the period (cyclictest's measurement, without rt-tests),
/// for `seconds`; its wake-up lateness.
pub fn bare_loop(cfg: &Config, seconds: f64) -> Result<crate::timing::Histogram> {
    let rate = cfg.loop_.rate_hz;
    let (prio, cpu) = (cfg.loop_.sched_fifo_priority, cfg.loop_.cpu_affinity);
    let dma = cfg
        .loop_
        .cpu_dma_latency_us
        .and_then(|us| rt::request_cpu_dma_latency(us).ok());
    let t = std::thread::Builder::new()
        .name("bws-bare-loop".into())
        .spawn(move || {
            let _ = rt::apply_to_current_thread(prio, cpu, None);
            rt::prefault_stack::<{ 256 * 1024 }>();
            let h = crate::timing::Histogram::default();
            let period_ns = (1e9 / rate).round() as u64;
            let n = (seconds * rate).round() as u64;
            let mut deadline = rt::monotonic_ns() + period_ns;
            for _ in 0..n {
                rt::sleep_until(deadline);
                let wake = rt::monotonic_ns();
                h.record(wake.saturating_sub(deadline));
                deadline += period_ns;
                if deadline < wake {
                    deadline = wake + period_ns;
                }
            }
            h
        })?;
    let h = t.join().map_err(|_| anyhow!("the bare loop panicked"))?;
    drop(dma);
    Ok(h)
}

/// Hypervisor steal since `from` (`rt::steal_ns_per_cpu`), ms per CPU.
pub fn steal_since(from: &[u64]) -> Vec<f64> {
    rt::steal_ns_per_cpu()
        .iter()
        .zip(from)
        .map(|(a, b)| a.saturating_sub(*b) as f64 * 1e-6)
        .collect()
}
