//! `bws fleet status`: a station's live table of the fleet. It subscribes to every unit's
//! supervisor status (`bws/*/supervisor/status`, 10 Hz) as the station's own login (read-only
//! in the fleet's rules) and prints, once a second, a row per unit of the fleet description:
//! state, support target, measured force, fault, falls, last seen. A unit silent for more
//! than 1 s is shown as lost, with the last status it sent kept; a unit never heard of is
//! "not seen". At start it asks the router's store for every unit's last status, so a unit
//! that died before the station started is shown lost with what it last said, not unseen.

use anyhow::{anyhow, Result};
use bws_bus::Topology;
use bws_messages::Status;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// A unit is lost after this long without a status.
pub const LOST_AFTER: Duration = Duration::from_secs(1);

/// `bws fleet status`.
#[derive(Debug, Clone, clap::Args)]
pub struct StatusArgs {
    /// Print this many tables (one a second) and exit (default: until Ctrl-C).
    #[arg(long)]
    pub count: Option<u32>,
    /// One JSON object per table instead of text.
    #[arg(long)]
    pub json: bool,
}

/// What the station knows of one unit.
#[derive(Debug, Clone, Default)]
pub struct Seen {
    /// The newest status and when it came.
    pub last: Option<(Status, Instant)>,
}

/// The table's rows, `units` in the fleet's order (others heard of after them).
pub fn rows(
    units: &[String],
    seen: &BTreeMap<String, Seen>,
    now: Instant,
) -> Vec<serde_json::Value> {
    let mut names: Vec<String> = units.to_vec();
    names.extend(seen.keys().filter(|k| !units.contains(k)).cloned());
    names
        .iter()
        .map(|u| match seen.get(u).and_then(|s| s.last.as_ref()) {
            None => serde_json::json!({"unit": u, "link": "not seen"}),
            Some((st, at)) => {
                let age = now.saturating_duration_since(*at);
                serde_json::json!({
                    "unit": u,
                    "link": if age > LOST_AFTER { "lost" } else { "live" },
                    "last_seen_ms": age.as_millis() as u64,
                    "state": st.state,
                    "target_n": st.target_n,
                    "force_n": st.force_n,
                    "patient_mass_kg": st.patient_mass_kg,
                    "fault": st.fault,
                    "falls_arrested": st.falls_arrested,
                    "loop_flags": st.loop_flags,
                })
            }
        })
        .collect()
}

fn text_table(rows: &[serde_json::Value]) -> String {
    let mut out = format!(
        "{:<14} {:<9} {:<16} {:>9} {:>9} {:>6} {:>10}  {}\n",
        "unit", "link", "state", "target N", "force N", "falls", "seen ms ago", "fault"
    );
    for r in rows {
        let num = |k: &str| r[k].as_f64().map_or("-".into(), |v| format!("{v:.1}"));
        out.push_str(&format!(
            "{:<14} {:<9} {:<16} {:>9} {:>9} {:>6} {:>10}  {}\n",
            r["unit"].as_str().unwrap_or("?"),
            r["link"].as_str().unwrap_or("?"),
            r["state"].as_str().unwrap_or("-"),
            num("target_n"),
            num("force_n"),
            r["falls_arrested"]
                .as_u64()
                .map_or("-".into(), |v| v.to_string()),
            r["last_seen_ms"]
                .as_u64()
                .map_or("-".into(), |v| v.to_string()),
            r["fault"].as_str().unwrap_or("")
        ));
    }
    out
}

/// Runs the station until `--count` tables or Ctrl-C.
pub async fn run(cfg: &bws_config::Config, fleet: &Path, a: &StatusArgs) -> Result<i32> {
    let (f, _) = super::load(fleet)?;
    let units: Vec<String> = f.units.iter().map(|u| u.name.clone()).collect();
    let z = cfg.zenoh.client();
    let session = bws_bus::open(&z)
        .await
        .map_err(|e| anyhow!("opening the station's zenoh session: {e}"))?;
    let seen: Arc<Mutex<BTreeMap<String, Seen>>> = Arc::default();
    let s2 = seen.clone();
    let _sub = bws_bus::subscribe(
        &session,
        "bws/*/supervisor/status".to_string(),
        move |m: Result<Status, _>| {
            if let (Ok(st), Ok(mut g)) = (m, s2.lock()) {
                let unit = st.unit.clone();
                g.entry(unit).or_default().last = Some((st, Instant::now()));
            }
        },
    )
    .await?;
    // What the subscription cannot give: the last status of a unit that went silent before
    // this station started, from the router's store (`bws router`), aged by its timestamp.
    let _fill = fill_from_store(session.clone(), seen.clone(), units.clone());
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    tick.tick().await;
    let mut int = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt())?;
    let mut printed = 0u32;
    loop {
        tokio::select! {
            _ = int.recv() => break,
            _ = tick.tick() => {}
        }
        let r = {
            let g = seen.lock().map_err(|_| anyhow!("status table poisoned"))?;
            rows(&units, &g, Instant::now())
        };
        if a.json {
            println!("{}", serde_json::json!({"units": r}));
        } else {
            print!("{}", text_table(&r));
            println!();
        }
        printed += 1;
        if a.count.is_some_and(|c| printed >= c) {
            break;
        }
    }
    let _ = session.close().await;
    Ok(0)
}

/// Asks the router's store for the last status of the units in `want` that `seen` has none
/// of: at once, then every 2 s while one is missing (a query can race the session's start,
/// and a unit may die later unseen). An empty `want` asks once for every unit. The task ends
/// with the returned handle (dropped: aborted).
pub fn fill_from_store(
    session: zenoh::Session,
    seen: Arc<Mutex<BTreeMap<String, Seen>>>,
    want: Vec<String>,
) -> AbortOnDrop {
    let missing = {
        let seen = seen.clone();
        move || -> bool {
            seen.lock().is_ok_and(|g| {
                want.iter()
                    .any(|u| g.get(u).is_none_or(|s| s.last.is_none()))
            })
        }
    };
    let task = tokio::spawn(async move {
        let mut first = true;
        loop {
            if first || missing() {
                match last_statuses(&session).await {
                    Ok(last) => {
                        if let Ok(mut g) = seen.lock() {
                            for (st, at) in last {
                                let e = g.entry(st.unit.clone()).or_default();
                                if e.last.is_none() {
                                    e.last = Some((st, at));
                                }
                            }
                        }
                    }
                    Err(e) => tracing::debug!("no stored statuses: {e}"),
                }
            }
            first = false;
            tokio::time::sleep(Duration::from_secs(2)).await;
        }
    });
    AbortOnDrop(task)
}

/// A task aborted when this is dropped.
pub struct AbortOnDrop(pub(crate) tokio::task::JoinHandle<()>);

impl Drop for AbortOnDrop {
    fn drop(&mut self) {
        self.0.abort();
    }
}

/// Every unit's last status in the router's store, each with the local instant it was
/// published (from the router's timestamp; now, for a reply without one).
pub async fn last_statuses(session: &zenoh::Session) -> Result<Vec<(Status, Instant)>> {
    let replies = session
        .get(bws_messages::keys::status("*"))
        .timeout(Duration::from_secs(2))
        .await
        .map_err(|e| anyhow!("{e}"))?;
    let mut out = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        let Ok(sample) = reply.result() else { continue };
        let Ok(st) = bws_messages::decode::<Status>(&sample.payload().to_bytes()) else {
            continue;
        };
        let now = Instant::now();
        let at = sample
            .timestamp()
            .and_then(|t| t.get_time().to_system_time().elapsed().ok())
            .and_then(|age| now.checked_sub(age))
            .unwrap_or(now);
        out.push((st, at));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn status(unit: &str) -> Status {
        let mut s: Status = serde_json::from_value(serde_json::json!({
            "version": 1, "unit": unit, "state": "supporting", "target_n": 220.0,
            "setpoint_n": 220.0, "force_n": 219.5, "rate_n_per_s": 50.0,
            "patient_mass_kg": 75.0, "fall_limit_m": 0.07, "fall_limit_armed": true,
            "falls_arrested": 1, "fall_fraction": 0.1, "fault": null, "controller": null,
            "loop_flags": 0, "profile": null
        }))
        .expect("status");
        s.unit = unit.into();
        s
    }

    #[test]
    fn units_are_live_lost_after_a_second_or_not_seen() {
        let t0 = Instant::now();
        let mut seen = BTreeMap::new();
        seen.insert(
            "a".to_string(),
            Seen {
                last: Some((status("a"), t0)),
            },
        );
        seen.insert(
            "x".to_string(),
            Seen {
                last: Some((status("x"), t0)),
            },
        );
        let units = vec!["a".to_string(), "b".to_string()];
        let r = rows(&units, &seen, t0 + Duration::from_millis(500));
        assert_eq!(r[0]["link"], "live");
        assert_eq!(r[0]["force_n"], 219.5);
        assert_eq!(r[1]["link"], "not seen");
        assert_eq!(
            r[2]["unit"], "x",
            "a unit not in the fleet is listed after it"
        );
        let r = rows(&units, &seen, t0 + Duration::from_millis(1500));
        assert_eq!(r[0]["link"], "lost");
        assert_eq!(r[0]["state"], "supporting", "the last status is kept");
        assert!(text_table(&r).contains("lost"));
    }
}
