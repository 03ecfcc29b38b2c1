//! `bws ctl identify`: an identification experiment on a live unit. The supervisor runs a
//! multisine on the setpoint (its own checks: state, amplitude, rate, a taut cable) with the
//! closed loop and every monitor running; this client records the loop's samples from the
//! moment it asks until the experiment has ended and the setpoint is back, and writes them as
//! `t_s,r_n,y_n,u_v` CSV (the columns `bws simulate --csv` writes, `t_s` from 0 at the first
//! sample), the input of `bws identify`. What was recorded is always written, also when the
//! run ended early (a fault, an emergency stop, `stop-profile`, Ctrl-C) or lost samples: the
//! exit code and the message say so.

use super::{print_reply, EXIT_REJECTED, EXIT_UNREACHABLE};
use crate::client::{Client, ClientError};
use anyhow::{anyhow, Context, Result};
use bws_messages::command::Command;
use bws_messages::{keys, SampleBatch, SessionState, Status};
use serde_json::json;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Most rows one experiment records (600 s at 5 kHz is 3 M): beyond it recording stops and
/// the run is reported incomplete.
pub const MAX_ROWS: usize = 4_000_000;

/// How long the recording goes on after the experiment ended: the setpoint's glide back and
/// the loop's settling are part of the record.
const TAIL: Duration = Duration::from_millis(500);

/// Statuses older than this after the command was accepted may have been published before it
/// ran (they are 10 Hz): they do not end the recording.
const STALE_STATUS: Duration = Duration::from_millis(300);

/// One recorded sample: what the CSV needs and what checks it.
#[derive(Debug, Clone, Copy)]
struct Row {
    seq: u64,
    t_s: f64,
    r_n: f64,
    y_n: f64,
    u_v: f64,
}

#[derive(Default)]
struct Rec {
    on: bool,
    rows: Vec<Row>,
    full: bool,
    /// The loop's dropped-sample count when recording began, and the latest.
    dropped: Option<(u64, u64)>,
    status: Option<(Instant, Status)>,
}

/// What the record shows about itself.
#[derive(Debug, PartialEq)]
struct Check {
    /// Samples missing between recorded ones (sequence gaps).
    missing: u64,
    /// Samples the loop's publisher dropped while recording.
    dropped: u64,
    /// Loop time of the first and the last sample, s.
    window: (f64, f64),
}

impl Check {
    /// Loop time covered, s.
    fn span_s(&self) -> f64 {
        self.window.1 - self.window.0
    }
}

fn check(rows: &[Row], dropped: Option<(u64, u64)>) -> Check {
    let missing = rows
        .windows(2)
        .map(|w| w[1].seq.saturating_sub(w[0].seq + 1))
        .sum();
    Check {
        missing,
        dropped: dropped.map_or(0, |(a, b)| b.saturating_sub(a)),
        window: match (rows.first(), rows.last()) {
            (Some(a), Some(b)) => (a.t_s, b.t_s),
            _ => (0.0, 0.0),
        },
    }
}

fn lock(r: &Mutex<Rec>) -> Result<std::sync::MutexGuard<'_, Rec>> {
    r.lock().map_err(|_| anyhow!("recording state poisoned"))
}

/// Writes the rows as `t_s,r_n,y_n,u_v` CSV, `t_s` from 0 at the first.
fn write_csv(path: &Path, rows: &[Row]) -> Result<()> {
    let t0 = rows.first().map_or(0.0, |r| r.t_s);
    let col = |f: &dyn Fn(&Row) -> f64| rows.iter().map(f).collect::<Vec<f64>>();
    crate::record::write_csv(
        path,
        &col(&|r| r.t_s - t0),
        &col(&|r| r.r_n),
        &col(&|r| r.y_n),
        &col(&|r| r.u_v),
    )
}

/// Runs the experiment `cmd` (a multisine `start_profile`) and records it to `out`; returns
/// the exit code: 0 complete and contiguous, 1 rejected, ended early or with gaps, 3 no
/// supervisor.
pub async fn run(
    client: &Client,
    cmd: Command,
    out: &Path,
    seconds: f64,
    as_json: bool,
) -> Result<i32> {
    // A path that cannot be written fails before the patient is excited, not after.
    std::fs::File::create(out).with_context(|| format!("cannot write --out {out:?}"))?;
    let rec = Arc::new(Mutex::new(Rec::default()));
    let _samples = client
        .subscribe(
            keys::samples(client.unit()),
            rec.clone(),
            |b: SampleBatch, g: &mut Rec| {
                if !g.on {
                    return;
                }
                let d = g.dropped.get_or_insert((b.dropped_total, b.dropped_total));
                d.1 = b.dropped_total;
                for s in &b.samples {
                    if g.rows.len() >= MAX_ROWS {
                        g.full = true;
                        return;
                    }
                    g.rows.push(Row {
                        seq: s.seq,
                        t_s: s.t_s,
                        r_n: s.reference_n,
                        y_n: s.force_n,
                        u_v: s.command_v,
                    });
                }
            },
        )
        .await?;
    let _status = client
        .subscribe(
            keys::status(client.unit()),
            rec.clone(),
            |st: Status, g: &mut Rec| g.status = Some((Instant::now(), st)),
        )
        .await?;
    lock(&rec)?.on = true;
    let reply = match client.send(cmd).await {
        Ok(r) => r,
        Err(e @ ClientError::Unreachable { .. }) => {
            let _ = std::fs::remove_file(out);
            eprintln!("error: {e}");
            return Ok(EXIT_UNREACHABLE);
        }
        Err(e) => return Err(e.into()),
    };
    if !reply.accepted {
        // Nothing ran: no record (an empty file would pass for one).
        let _ = std::fs::remove_file(out);
        return Ok(print_reply(&reply, as_json));
    }
    let accepted = Instant::now();
    if !as_json {
        println!(
            "accepted: {} — recording to {}",
            reply.message,
            out.display()
        );
    }
    let deadline = accepted + Duration::from_secs_f64(seconds + 10.0);
    let mut int = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt())?;
    let mut every = tokio::time::interval(Duration::from_millis(50));
    let mut interrupted = false;
    let mut last_state = reply.status.state;
    loop {
        tokio::select! {
            _ = int.recv(), if !interrupted => {
                interrupted = true;
                eprintln!("interrupted: stopping the excitation (stop_profile)");
                match client.send(Command::StopProfile {}).await {
                    Ok(r) if r.accepted => {}
                    Ok(r) => { print_reply(&r, false); }
                    Err(e) => eprintln!("error: stop_profile: {e}"),
                }
            }
            _ = every.tick() => {}
        }
        let ended = {
            let g = lock(&rec)?;
            if let Some((_, st)) = &g.status {
                last_state = st.state;
            }
            g.full
                || g.status
                    .as_ref()
                    .is_some_and(|(at, st)| *at >= accepted + STALE_STATUS && st.profile.is_none())
        };
        if ended || Instant::now() >= deadline {
            break;
        }
    }
    tokio::time::sleep(TAIL).await;
    let (rows, full, dropped) = {
        let mut g = lock(&rec)?;
        g.on = false;
        (std::mem::take(&mut g.rows), g.full, g.dropped)
    };
    write_csv(out, &rows)?;
    let c = check(&rows, dropped);
    let finished = c.span_s() >= seconds - 0.05
        && matches!(last_state, SessionState::Idle | SessionState::Supporting)
        && !interrupted
        && !full;
    let contiguous = c.missing == 0 && c.dropped == 0 && !rows.is_empty();
    let mut problems = Vec::new();
    if !finished {
        problems.push(if interrupted {
            "stopped by Ctrl-C".to_string()
        } else if full {
            format!("recording full at {MAX_ROWS} rows")
        } else {
            format!(
                "the experiment ended early: {:.1} s of {seconds} s recorded, supervisor {:?}",
                c.span_s(),
                last_state
            )
        });
    }
    if !contiguous {
        problems.push(format!(
            "{} samples missing between recorded ones, {} dropped by the loop's publisher: \
             bws identify needs a contiguous record (run again)",
            c.missing, c.dropped
        ));
    }
    if as_json {
        println!(
            "{}",
            json!({
                "out": out.display().to_string(),
                "samples": rows.len(),
                "span_s": c.span_s(),
                "finished": finished,
                "missing": c.missing,
                "dropped": c.dropped,
                "state": last_state,
                "loop_time_s": [c.window.0, c.window.1],
                "problems": problems,
            })
        );
    } else {
        println!(
            "wrote {} samples ({:.2} s, loop time {:.3}-{:.3} s: `bws identify --rrd` takes \
             the same from the recording with --from-s/--to-s) to {}",
            rows.len(),
            c.span_s(),
            c.window.0,
            c.window.1,
            out.display()
        );
    }
    if problems.is_empty() {
        Ok(0)
    } else {
        for p in &problems {
            eprintln!("error: {p}");
        }
        Ok(EXIT_REJECTED)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(seq: u64) -> Row {
        Row {
            seq,
            t_s: seq as f64 * 0.001,
            r_n: 20.0,
            y_n: 20.1,
            u_v: -0.25,
        }
    }

    #[test]
    fn gaps_and_drops_are_counted() {
        let rows: Vec<Row> = [5, 6, 7, 10, 11].into_iter().map(row).collect();
        let c = check(&rows, Some((3, 5)));
        assert_eq!((c.missing, c.dropped), (2, 2));
        assert!((c.span_s() - 0.006).abs() < 1e-12);
        let whole: Vec<Row> = (0..100).map(row).collect();
        assert_eq!(check(&whole, Some((0, 0))).missing, 0);
        assert_eq!(check(&[], None).span_s(), 0.0);
    }

    #[test]
    fn the_csv_is_what_bws_identify_reads() {
        let dir = std::env::temp_dir().join(format!("bws-exp-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("run.csv");
        let rows: Vec<Row> = (1000..1100).map(row).collect();
        write_csv(&path, &rows).expect("write");
        let r = crate::record::read_csv(&path).expect("read");
        assert_eq!(r.t.len(), 100);
        assert_eq!(r.t[0], 0.0, "time from the first sample");
        assert_eq!((r.r[3], r.y[3], r.u[3]), (20.0, 20.1, -0.25));
        let (dt, _, filled) = crate::record::regularize(&r, 0.005).expect("uniform");
        assert!((dt - 0.001).abs() < 1e-12);
        assert!(filled.iter().all(|f| !f));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
