//! The soak's end-of-run audits: the supervisor's audit file against what the soak sent and
//! saw (every command once, in order, with its outcome; every transition once, in a chain that
//! breaks only where a supervisor started), and the viewer's recordings against the samples
//! the loop published (every file readable, nothing missing inside a file, files of one
//! viewer joining without a gap; what a viewer restart did not record, counted).

use crate::rrd::FileSamples;
use anyhow::{Context, Result};
use bws_messages::{AuditEvent, SessionState};
use serde::Serialize;
use std::collections::HashSet;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

/// What the audit file said about the soak.
#[derive(Debug, Default, Clone, Serialize)]
pub struct AuditReport {
    /// Records written during the soak.
    pub records: usize,
    /// The soak's commands among them (status queries left out).
    pub commands: usize,
    /// Transitions and faults.
    pub transitions: usize,
    /// Supervisor starts.
    pub starts: usize,
    /// What does not add up (empty: complete).
    pub problems: Vec<String>,
}

/// Reads the audit file from byte `from` (its length when the soak began).
pub fn read_audit(path: &Path, from: u64) -> Result<Vec<Result<AuditEvent, String>>> {
    let mut f = std::fs::File::open(path).with_context(|| format!("reading {path:?}"))?;
    f.seek(SeekFrom::Start(from))?;
    let mut text = String::new();
    f.read_to_string(&mut text)
        .with_context(|| format!("reading {path:?}"))?;
    Ok(text
        .lines()
        .map(|l| serde_json::from_str::<AuditEvent>(l).map_err(|e| format!("{e}: {l}")))
        .collect())
}

/// Checks the audit `records` against the commands the soak sent (`sent`: command name and
/// whether it was accepted, in order, status queries left out), the states it saw (`seen`, in
/// order) and the client name it sent under.
pub fn check_audit(
    records: &[Result<AuditEvent, String>],
    client: &str,
    sent: &[(String, bool)],
    seen: &[SessionState],
) -> AuditReport {
    let mut r = AuditReport {
        records: records.len(),
        ..AuditReport::default()
    };
    let mut ids = HashSet::new();
    let mut logged: Vec<(String, bool)> = Vec::new();
    // The chain of states the transitions walk, each supervisor's life from its start.
    let mut chain: Vec<SessionState> = Vec::new();
    let mut state: Option<SessionState> = None;
    for (i, rec) in records.iter().enumerate() {
        let ev = match rec {
            Ok(ev) => ev,
            Err(e) => {
                r.problems
                    .push(format!("record {i} is not an audit record: {e}"));
                continue;
            }
        };
        match ev.kind.as_str() {
            "start" => {
                r.starts += 1;
                state = Some(ev.to);
                chain.push(ev.to);
            }
            "stop" => {}
            "transition" | "fault" => {
                r.transitions += 1;
                match state {
                    Some(s) if s != ev.from => r.problems.push(format!(
                        "record {i}: a {} from {:?}, but the last state was {s:?} ({})",
                        ev.kind, ev.from, ev.message
                    )),
                    None => r.problems.push(format!(
                        "record {i}: a {} before any supervisor start ({})",
                        ev.kind, ev.message
                    )),
                    _ => {}
                }
                state = Some(ev.to);
                if chain.last() != Some(&ev.to) {
                    chain.push(ev.to);
                }
            }
            "command" => {
                let raw: Option<serde_json::Value> = ev
                    .command
                    .as_deref()
                    .and_then(|c| serde_json::from_str(c).ok());
                let Some(raw) = raw else {
                    r.problems
                        .push(format!("record {i}: a command that is not JSON"));
                    continue;
                };
                if raw["client"] != client {
                    continue;
                }
                let name = raw["command"].as_str().unwrap_or("").to_string();
                if name == "status" {
                    continue;
                }
                if let Some(id) = raw["request_id"].as_str() {
                    if !ids.insert(id.to_string()) {
                        r.problems.push(format!(
                            "record {i}: request {id} ({name}) is in the audit twice"
                        ));
                    }
                }
                logged.push((name, ev.accepted.unwrap_or(false)));
            }
            other => r
                .problems
                .push(format!("record {i}: an unknown kind {other:?}")),
        }
    }
    r.commands = logged.len();
    if logged != sent {
        let at = logged
            .iter()
            .zip(sent)
            .position(|(a, b)| a != b)
            .unwrap_or(logged.len().min(sent.len()));
        r.problems.push(format!(
            "the audit holds {} of the soak's commands, the soak sent {}; first difference at \
             {at}: audit {:?}, sent {:?}",
            logged.len(),
            sent.len(),
            logged.get(at),
            sent.get(at)
        ));
    }
    // Every state the soak saw, in its order, is on the audit's chain (the status stream may
    // skip a state the supervisor passed quickly; it may not show one the audit lacks).
    let mut k = 0;
    for s in seen {
        while k < chain.len() && chain[k] != *s {
            k += 1;
        }
        if k == chain.len() {
            r.problems.push(format!(
                "the soak saw the supervisor {s:?} where the audit's transitions do not pass"
            ));
            break;
        }
    }
    r
}

/// The name an episode's span takes when a stall of the host interrupted it (its faults are
/// the stale I/O link's, or the supervisor's overrun monitor's: `soak::host`).
pub const HOST_STALL: &str = "host_stall";

/// The episodes whose fault records the soak caused: a fault injected, a fall or a stumble,
/// a supervisor that starts while the loop holds a patient, a loop that restarts under one;
/// and those a measured stall of the host interrupted.
pub const FAULTING: [&str; 7] = [
    HOST_STALL,
    "sensor_fault",
    "fall_lowered",
    "fall_resumed",
    "stumble",
    "kill_supervisor",
    "kill_loop",
];

/// The audit's fault records during an episode that causes none (`episodes`: name, start and
/// end in Unix time, s; spans may overlap): each named with its episode. A record in two
/// spans is expected when either causes faults (a host-stall episode's span reaches back
/// over the end of the one before: `soak::host::OUTAGE_LOOKBACK_S`).
pub fn unexpected_faults(
    records: &[Result<AuditEvent, String>],
    episodes: &[(String, f64, f64)],
) -> (usize, Vec<String>) {
    let mut n = 0;
    let mut out = Vec::new();
    for ev in records.iter().filter_map(|r| r.as_ref().ok()) {
        if ev.kind != "fault" {
            continue;
        }
        n += 1;
        let during: Vec<&str> = episodes
            .iter()
            .filter(|(_, a, b)| (*a..=*b).contains(&ev.time_unix_s))
            .map(|(e, _, _)| e.as_str())
            .collect();
        if !during.iter().any(|e| FAULTING.contains(e)) {
            out.push(format!(
                "a fault during {}: {}",
                during.first().unwrap_or(&"no episode"),
                ev.message
            ));
        }
    }
    (n, out)
}

/// One recording file's part of the audit.
#[derive(Debug, Clone, Serialize)]
pub struct FileReport {
    /// The file.
    pub path: PathBuf,
    /// Samples in it.
    pub samples: usize,
    /// First and last sequence numbers.
    pub first_seq: Option<i64>,
    /// See `first_seq`.
    pub last_seq: Option<i64>,
    /// Samples missing inside it (forward jumps of the sequence).
    pub missing_inside: u64,
    /// The file starts a viewer's life (else it continues the previous file).
    pub starts_viewer: bool,
    /// Samples between the previous file's last and this one's first: a restart's (not
    /// recorded while no viewer ran) or, for a continued file, lost in the rotation.
    pub gap_before: u64,
    /// Where it could not be read to its end (a killed viewer's last write).
    pub cut: Option<String>,
}

/// What the recordings hold against what the loop published.
#[derive(Debug, Default, Clone, Serialize)]
pub struct RecordingReport {
    /// Every file, in order.
    pub files: Vec<FileReport>,
    /// Samples in all files.
    pub recorded: u64,
    /// Samples missing inside files or lost between the files of one viewer.
    pub lost_while_recording: u64,
    /// Samples published while no viewer ran (between a killed viewer's last file and its
    /// successor's first) and not in the successor's history either.
    pub not_recorded_during_restarts: u64,
    /// What does not add up (empty: nothing lost while a viewer ran).
    pub problems: Vec<String>,
}

/// Forward jumps in the sequence of `rows`, in file order. Each row continues the loop run
/// whose last sequence number is the nearest below it (what lies between is missing); a row
/// below every run's last is a new run (a restarted loop), not a gap. A file can hold two runs'
/// samples interleaved, as when a viewer starts with the history of a loop that is killed while
/// its last live batches are still on their way (the history's reply delays them on that
/// loop's link, and the next loop's first batches arrive first).
fn gaps(rows: &[(i64, i64)]) -> u64 {
    // The last sequence number of each run.
    let mut runs: Vec<i64> = Vec::new();
    let mut missing = 0;
    for &(seq, _) in rows {
        match runs.iter_mut().filter(|last| **last < seq).max() {
            Some(last) => {
                missing += (seq - *last - 1) as u64;
                *last = seq;
            }
            None => runs.push(seq),
        }
    }
    missing
}

/// One recording file of the run, read back.
#[derive(Debug, Clone)]
pub struct Recording {
    /// The file.
    pub path: PathBuf,
    /// What it holds.
    pub samples: FileSamples,
    /// It is the first of a viewer's life (else it continues the file before it).
    pub starts_viewer: bool,
    /// Its viewer was killed while writing it, so its end may be cut.
    pub killed: bool,
}

/// Audits the recording `files`, in the order they were written.
pub fn check_recordings(files: &[Recording]) -> RecordingReport {
    let mut r = RecordingReport::default();
    let mut prev_last: Option<i64> = None;
    for rec in files {
        let (path, f, starts_viewer, killed) =
            (&rec.path, &rec.samples, rec.starts_viewer, rec.killed);
        let first = f.rows.first().map(|x| x.0);
        let gap_before = match (prev_last, first) {
            (Some(a), Some(b)) if b > a => (b - a - 1) as u64,
            _ => 0,
        };
        let inside = gaps(&f.rows);
        r.recorded += f.rows.len() as u64;
        r.lost_while_recording += inside;
        if inside > 0 {
            r.problems.push(format!(
                "{}: {inside} samples missing inside the file",
                path.display()
            ));
        }
        if starts_viewer {
            // A starting viewer records the loop's history first (loop.history_s): what was
            // published while no viewer ran is in its file, unless the restart took longer.
            r.not_recorded_during_restarts += gap_before;
            if gap_before > 0 {
                r.problems.push(format!(
                    "{}: {gap_before} samples published before its viewer started are in no                      file (the restart took longer than the loop's history?)",
                    path.display()
                ));
            }
        } else if gap_before > 0 {
            r.lost_while_recording += gap_before;
            r.problems.push(format!(
                "{}: {gap_before} samples lost between it and the file before (one viewer's \
                 rotation)",
                path.display()
            ));
        }
        if let Some(e) = &f.error {
            if !killed {
                r.problems.push(format!(
                    "{}: cut short although its viewer was not killed: {e}",
                    path.display()
                ));
            }
        }
        if f.rows.is_empty() && !killed {
            r.problems
                .push(format!("{}: holds no samples", path.display()));
        }
        prev_last = f.rows.last().map(|x| x.0).or(prev_last);
        r.files.push(FileReport {
            path: path.clone(),
            samples: f.rows.len(),
            first_seq: first,
            last_seq: f.rows.last().map(|x| x.0),
            missing_inside: inside,
            starts_viewer,
            gap_before,
            cut: f.error.clone(),
        });
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;
    use bws_messages::PROTOCOL_VERSION;

    fn ev(kind: &str, from: SessionState, to: SessionState, command: Option<&str>) -> AuditEvent {
        AuditEvent {
            version: PROTOCOL_VERSION,
            time_unix_s: 0.0,
            kind: kind.into(),
            client: None,
            command: command.map(str::to_string),
            accepted: Some(true),
            reason: None,
            message: String::new(),
            from,
            to,
        }
    }

    #[test]
    fn a_files_forward_jumps_are_counted_across_interleaved_loop_runs() {
        let rows = |v: &[(i64, i64)]| -> Vec<(i64, i64)> {
            v.iter()
                .flat_map(|&(a, b)| (a..=b).map(|s| (s, 0)))
                .collect()
        };
        // One run, two samples missing.
        assert_eq!(gaps(&rows(&[(0, 10), (13, 20)])), 2);
        // A restarted loop: a step back, nothing missing.
        assert_eq!(gaps(&rows(&[(5000, 5100), (0, 50)])), 0);
        // Seen in the I/O-node soak (seed 1, 06:04 UTC): a viewer's file held the history of a
        // loop (0..13096), the next loop's first batch (0..17), the first loop's last live
        // batch (13097..13320) and the next loop's rest (18..): every sample once.
        assert_eq!(
            gaps(&rows(&[(0, 13096), (0, 17), (13097, 13320), (18, 52228)])),
            0
        );
        // A jump in either run is still a loss, also after an interleaving: 9 in the second
        // run, 4 in the first.
        assert_eq!(
            gaps(&rows(&[
                (0, 100),
                (0, 17),
                (101, 120),
                (18, 30),
                (40, 50),
                (125, 130)
            ])),
            13
        );
    }

    fn cmd(name: &str, id: &str) -> String {
        format!(r#"{{"client":"soak","command":"{name}","request_id":"{id}","version":1}}"#)
    }

    #[test]
    fn a_complete_audit_passes_and_each_gap_is_named() {
        use SessionState::*;
        let start = cmd("start", "a-1");
        let stop = cmd("stop", "a-2");
        let status = cmd("status", "a-0");
        let good: Vec<Result<AuditEvent, String>> = vec![
            Ok(ev("start", Idle, Idle, None)),
            Ok(ev("command", Idle, Idle, Some(&status))),
            Ok(ev("command", Idle, Pretensioning, Some(&start))),
            Ok(ev("transition", Idle, Pretensioning, None)),
            Ok(ev("transition", Pretensioning, Ramping, None)),
            Ok(ev("transition", Ramping, Supporting, None)),
            // The supervisor killed and started again: the chain starts anew.
            Ok(ev("start", Idle, Idle, None)),
            Ok(ev("fault", Idle, Fault, None)),
            Ok(ev("command", Fault, Idle, Some(&stop))),
            Ok(ev("transition", Fault, Idle, None)),
        ];
        let sent = vec![("start".to_string(), true), ("stop".to_string(), true)];
        let seen = [Idle, Ramping, Supporting, Fault, Idle];
        let r = check_audit(&good, "soak", &sent, &seen);
        assert!(r.problems.is_empty(), "{:?}", r.problems);
        assert_eq!((r.commands, r.transitions, r.starts), (2, 5, 2));
        // A command missing, one twice, a transition that skips, a state the audit lacks.
        let mut bad = good.clone();
        let _ = bad.remove(8);
        let r = check_audit(&bad, "soak", &sent, &seen);
        assert!(
            r.problems[0].contains("holds 1 of the soak's commands"),
            "{:?}",
            r.problems
        );
        let mut twice = good.clone();
        twice.insert(3, Ok(ev("command", Idle, Idle, Some(&start))));
        let r = check_audit(&twice, "soak", &sent, &seen);
        assert!(
            r.problems.iter().any(|p| p.contains("twice")),
            "{:?}",
            r.problems
        );
        let mut skip = good.clone();
        let _ = skip.remove(4);
        let r = check_audit(&skip, "soak", &sent, &seen);
        assert!(
            r.problems
                .iter()
                .any(|p| p.contains("last state was Pretensioning")),
            "{:?}",
            r.problems
        );
        let r = check_audit(&good, "soak", &sent, &[Idle, EmergencyStop]);
        assert!(
            r.problems.iter().any(|p| p.contains("EmergencyStop")),
            "{:?}",
            r.problems
        );
        // Another client's commands are not the soak's; a line that is not a record is named.
        let mut other = good.clone();
        other.push(Ok(ev(
            "command",
            Idle,
            Idle,
            Some(&cmd("stop", "b"))
                .map(|c| c.replace("soak", "anna"))
                .as_deref(),
        )));
        other.push(Err("expected value".into()));
        let r = check_audit(&other, "soak", &sent, &seen);
        assert_eq!(r.problems.len(), 1, "{:?}", r.problems);
        assert!(r.problems[0].contains("not an audit record"));
    }

    #[test]
    fn a_fault_is_expected_only_in_an_episode_that_causes_one() {
        use SessionState::*;
        let at = |t: f64, msg: &str| {
            Ok(AuditEvent {
                time_unix_s: t,
                message: msg.into(),
                ..ev("fault", Supporting, Fault, None)
            })
        };
        let episodes = vec![
            ("walk".to_string(), 100.0, 140.0),
            ("sensor_fault".to_string(), 140.0, 150.0),
        ];
        let records = vec![
            at(145.0, "control loop reports sensor_rate"),
            at(120.0, "control loop reports sensor_fault"),
            at(500.0, "after the end"),
            Ok(ev("transition", Fault, Supporting, None)),
        ];
        let (n, bad) = unexpected_faults(&records, &episodes);
        assert_eq!(n, 3);
        assert_eq!(bad.len(), 2, "{bad:?}");
        assert!(bad[0].contains("during walk"), "{bad:?}");
        assert!(bad[1].contains("no episode"), "{bad:?}");
        // A stale reading at the end of a walk whose checks had passed latched the fault the
        // next episode failed on, the host's: its span reaches back over the walk's end.
        let episodes = vec![
            ("walk".to_string(), 100.0, 140.0),
            (HOST_STALL.to_string(), 130.0, 150.0),
        ];
        let records = vec![
            at(138.0, "control loop reports sensor_fault"),
            at(120.0, "control loop reports sensor_fault"),
        ];
        let (n, bad) = unexpected_faults(&records, &episodes);
        assert_eq!((n, bad.len()), (2, 1), "{bad:?}");
        assert!(bad[0].contains("during walk"), "{bad:?}");
    }

    fn rows(seqs: std::ops::Range<i64>) -> Vec<(i64, i64)> {
        seqs.map(|s| (s, s * 1_000_000)).collect()
    }

    #[test]
    fn recordings_lose_nothing_while_a_viewer_runs() {
        let f = |path: &str, rows, error: Option<&str>, starts_viewer, killed| Recording {
            path: PathBuf::from(path),
            samples: FileSamples {
                rows,
                error: error.map(str::to_string),
            },
            starts_viewer,
            killed,
        };
        // Viewer 1 rotates once (0..1000, 1000..2000), is killed (its end cut), viewer 2
        // starts with the loop's history from 1500 (overlapping what viewer 1 recorded); the
        // loop restarts (seq 0).
        let files = [
            f("a", rows(0..1000), None, true, false),
            f("b", rows(1000..2000), Some("cut"), false, true),
            f(
                "c",
                [rows(1500..3000), rows(0..500)].concat(),
                None,
                true,
                false,
            ),
        ];
        let r = check_recordings(&files);
        assert!(r.problems.is_empty(), "{:?}", r.problems);
        assert_eq!(r.recorded, 4000);
        assert_eq!(r.not_recorded_during_restarts, 0);
        assert_eq!(r.lost_while_recording, 0);
        // Viewer 2 started too late for the history: 300 samples are in no file.
        let files = [
            f("a", rows(0..2000), Some("cut"), true, true),
            f("c", rows(2300..3000), None, true, false),
        ];
        let r = check_recordings(&files);
        assert_eq!(r.not_recorded_during_restarts, 300);
        assert_eq!(r.problems.len(), 1, "{:?}", r.problems);
        // A rotation that lost 10 samples, a gap inside a file, a cut file whose viewer ran on.
        let files = [
            f("a", rows(0..1000), Some("cut"), true, false),
            f(
                "b",
                [rows(1010..1500), rows(1502..2000)].concat(),
                None,
                false,
                false,
            ),
        ];
        let r = check_recordings(&files);
        assert_eq!(r.lost_while_recording, 12);
        assert_eq!(r.problems.len(), 3, "{:?}", r.problems);
    }
}
