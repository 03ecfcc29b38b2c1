//! Reads the control loop's samples back from a `bws-viewer` recording (`.rrd`): the
//! `force/reference`, `force/measured` and `command/u` series on the `loop_seq` and
//! `loop_time` timelines, joined on the loop's sequence number, optionally within a window of
//! loop time: the input of `bws identify --rrd`, the same samples `bws ctl identify` writes to
//! CSV.

use crate::record::Record;
use anyhow::{anyhow, bail, Context, Result};
use rerun::external::re_log_encoding::DecoderApp;
use rerun::log::{Chunk, LogMsg};
use std::collections::BTreeMap;
use std::path::Path;

/// The series a record needs: (entity path, what it is).
const SERIES: [(&str, &str); 3] = [
    ("force/reference", "r_n"),
    ("force/measured", "y_n"),
    ("command/u", "u_v"),
];

/// One sample: its loop time, and its reference, force and command as far as found.
type Row = (f64, [Option<f64>; 3]);

/// Reads the loop samples of `path` with loop time in `[from_s, to_s]` (each unbounded when
/// `None`), in sequence order, `t_s` from 0 at the first.
pub fn read_rrd(path: &Path, from_s: Option<f64>, to_s: Option<f64>) -> Result<Record> {
    let file = std::fs::File::open(path).with_context(|| format!("reading {path:?}"))?;
    let mut rows: BTreeMap<i64, Row> = BTreeMap::new();
    let scalars = rerun::archetypes::Scalars::descriptor_scalars().component;
    let (seq_tl, time_tl) = (
        rerun::TimelineName::from_static_str("loop_seq"),
        rerun::TimelineName::from_static_str("loop_time"),
    );
    for msg in DecoderApp::decode_lazy(std::io::BufReader::new(file)) {
        let msg = msg.map_err(|e| anyhow!("{path:?} is not a readable Rerun recording: {e}"))?;
        let LogMsg::ArrowMsg(store, arrow) = msg else {
            continue;
        };
        if store.kind() != rerun::StoreKind::Recording {
            continue;
        }
        let chunk = Chunk::from_arrow_msg(&arrow)
            .map_err(|e| anyhow!("{path:?}: a chunk that does not decode: {e}"))?;
        let entity = chunk.entity_path().to_string();
        let Some(col) = SERIES
            .iter()
            .position(|(p, _)| entity.trim_start_matches('/') == *p)
        else {
            continue;
        };
        let (Some(seqs), Some(times)) = (
            chunk.timelines().get(&seq_tl),
            chunk.timelines().get(&time_tl),
        ) else {
            bail!("{path:?}: {entity} has no loop_seq / loop_time timeline: not a bws-viewer recording");
        };
        let values: Vec<f64> = chunk
            .iter_slices::<f64>(scalars)
            .map(|s| s.first().copied().unwrap_or(f64::NAN))
            .collect();
        if values.len() != seqs.times_raw().len() {
            bail!(
                "{path:?}: {entity}: {} values for {} rows",
                values.len(),
                seqs.times_raw().len()
            );
        }
        for ((seq, t_ns), v) in seqs.times_raw().iter().zip(times.times_raw()).zip(values) {
            let t = *t_ns as f64 * 1e-9;
            let row = rows.entry(*seq).or_insert((t, [None; 3]));
            if (row.0 - t).abs() > 1e-6 {
                bail!(
                    "{path:?}: sample {seq} appears at loop times {:.3} s and {t:.3} s: the \
                     recording holds more than one control-loop run; record the experiment on \
                     its own or use the CSV of `bws ctl identify`",
                    row.0
                );
            }
            row.1[col] = Some(v);
        }
    }
    if rows.is_empty() {
        bail!(
            "{path:?} holds no control-loop samples (force/reference, force/measured, command/u)"
        );
    }
    // The recording keeps loop time in whole nanoseconds: the window's ends are taken within
    // a microsecond, so a window printed from the loop's own times selects the same samples.
    let inside =
        |t: f64| from_s.is_none_or(|a| t >= a - 1e-6) && to_s.is_none_or(|b| t <= b + 1e-6);
    let mut rec = Record::with_capacity(rows.len());
    let mut incomplete = 0usize;
    for &(t, v) in rows.values().filter(|(t, _)| inside(*t)) {
        match v {
            [Some(r), Some(y), Some(u)] => rec.push(t, r, y, u),
            _ => incomplete += 1,
        }
    }
    if incomplete > 0 {
        let missing: Vec<&str> = SERIES.iter().map(|(_, n)| *n).collect();
        bail!(
            "{path:?}: {incomplete} samples in the window lack one of {} (the viewer dropped \
             part of a batch?): record again",
            missing.join(", ")
        );
    }
    if rec.t.is_empty() {
        bail!(
            "{path:?}: no samples with loop time in [{}, {}] s",
            from_s.map_or("-inf".into(), |v| v.to_string()),
            to_s.map_or("inf".into(), |v| v.to_string())
        );
    }
    let t0 = rec.t[0];
    for t in &mut rec.t {
        *t -= t0;
    }
    Ok(rec)
}

/// The loop samples one recording file holds, for an audit of what was recorded.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FileSamples {
    /// `force/measured` rows in the order they were written: (loop sequence number, loop time
    /// in ns).
    pub rows: Vec<(i64, i64)>,
    /// Where reading stopped early: something that does not decode. Everything before it is
    /// in `rows`. (A file that merely ends inside a message, its viewer killed while writing,
    /// reads quietly up to the cut: its lost tail shows as a gap before the next file.)
    pub error: Option<String>,
}

/// Reads the sequence numbers of every loop sample in `path` (the `force/measured` series,
/// which every sample has), in the order written; a file cut short is read up to the cut.
pub fn recorded_samples(path: &Path) -> Result<FileSamples> {
    let file = std::fs::File::open(path).with_context(|| format!("reading {path:?}"))?;
    let (seq_tl, time_tl) = (
        rerun::TimelineName::from_static_str("loop_seq"),
        rerun::TimelineName::from_static_str("loop_time"),
    );
    let mut out = FileSamples::default();
    for msg in DecoderApp::decode_lazy(std::io::BufReader::new(file)) {
        let msg = match msg {
            Ok(m) => m,
            Err(e) => {
                out.error = Some(format!("after {} samples: {e}", out.rows.len()));
                break;
            }
        };
        let LogMsg::ArrowMsg(store, arrow) = msg else {
            continue;
        };
        if store.kind() != rerun::StoreKind::Recording {
            continue;
        }
        let chunk = match Chunk::from_arrow_msg(&arrow) {
            Ok(c) => c,
            Err(e) => {
                out.error = Some(format!("after {} samples: {e}", out.rows.len()));
                break;
            }
        };
        if chunk.entity_path().to_string().trim_start_matches('/') != "force/measured" {
            continue;
        }
        if let (Some(seqs), Some(times)) = (
            chunk.timelines().get(&seq_tl),
            chunk.timelines().get(&time_tl),
        ) {
            out.rows.extend(
                seqs.times_raw()
                    .iter()
                    .copied()
                    .zip(times.times_raw().iter().copied()),
            );
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Writes a recording the way `bws-viewer` logs loop samples: one run per `(first seq,
    /// first loop time, samples)`, each series in columns on `loop_time` and `loop_seq`.
    fn write(path: &Path, runs: &[(i64, f64, usize)], series: &[&str]) {
        let rec = rerun::RecordingStreamBuilder::new("bws-test")
            .save(path)
            .expect("recording");
        for &(seq0, t0, n) in runs {
            let t = |i: usize| t0 + i as f64 * 1e-3;
            let times = rerun::TimeColumn::new_duration_secs("loop_time", (0..n).map(t));
            let seqs = rerun::TimeColumn::new_sequence("loop_seq", (0..n).map(|i| seq0 + i as i64));
            for (k, p) in series.iter().enumerate() {
                let values: Vec<f64> = (0..n).map(|i| 100.0 * k as f64 + t(i)).collect();
                let cols = rerun::Scalars::new(values)
                    .columns_of_unit_batches()
                    .expect("columns");
                rec.send_columns(*p, [times.clone(), seqs.clone()], cols)
                    .expect("send");
            }
        }
        rec.flush_blocking().expect("flush");
    }

    const ALL: [&str; 4] = [
        "force/reference",
        "force/measured",
        "command/u",
        "error/force",
    ];

    #[test]
    fn the_loop_series_are_read_back_joined_on_the_sequence() {
        let dir = std::env::temp_dir().join(format!("bws-rrd-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("one.rrd");
        write(&path, &[(500, 12.0, 3000)], &ALL);
        let r = read_rrd(&path, None, None).expect("read");
        assert_eq!(r.t.len(), 3000);
        assert_eq!(r.t[0], 0.0);
        assert!((r.t[2999] - 2.999).abs() < 1e-9);
        // reference, force, command in their columns (values 0, 100, 200 + loop time).
        assert!((r.r[10] - 12.01).abs() < 1e-9);
        assert!((r.y[10] - 112.01).abs() < 1e-9);
        assert!((r.u[10] - 212.01).abs() < 1e-9);
        // A window of loop time, its ends included (the recording keeps whole nanoseconds).
        let w = read_rrd(&path, Some(12.5), Some(13.0)).expect("window");
        assert_eq!(w.t.len(), 501);
        assert!((w.r[0] - 12.5).abs() < 1e-9);
        let e = read_rrd(&path, Some(20.0), None).expect_err("empty window");
        assert!(e.to_string().contains("no samples with loop time"), "{e}");
        // Two loop runs in one recording: the sequence numbers repeat.
        let two = dir.join("two.rrd");
        write(&two, &[(0, 1.0, 100), (0, 50.0, 100)], &ALL);
        let e = read_rrd(&two, None, None).expect_err("two runs");
        assert!(
            e.to_string().contains("more than one control-loop run"),
            "{e}"
        );
        // A series missing: named.
        let part = dir.join("part.rrd");
        write(&part, &[(0, 1.0, 100)], &ALL[..2]);
        let e = read_rrd(&part, None, None).expect_err("no command");
        assert!(e.to_string().contains("u_v"), "{e}");
        // Not a recording at all.
        let text = dir.join("not.rrd");
        std::fs::write(&text, "t_s,r_n,y_n,u_v\n").expect("write");
        assert!(read_rrd(&text, None, None).is_err());
        // The sequence audit: every row in the order written, two runs included.
        let f = recorded_samples(&two).expect("seqs");
        assert_eq!(f.rows.len(), 200);
        assert_eq!(f.rows[0], (0, 1_000_000_000));
        assert_eq!(f.rows[100], (0, 50_000_000_000));
        assert!(f.error.is_none());
        // A file cut in the middle of a message (a viewer killed while writing): read up to
        // the cut (Rerun's decoder ends quietly at a message cut short).
        let three = dir.join("three.rrd");
        write(
            &three,
            &[(0, 1.0, 1000), (1000, 2.0, 1000), (2000, 3.0, 1000)],
            &ALL,
        );
        let bytes = std::fs::read(&three).expect("read");
        let cut = dir.join("cut.rrd");
        std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).expect("write");
        let f = recorded_samples(&cut).expect("cut");
        assert!(
            !f.rows.is_empty() && f.rows.len() < 3000,
            "{}",
            f.rows.len()
        );
        assert_eq!(f.rows[0].0, 0);
        assert!(f.rows.windows(2).all(|w| w[1].0 == w[0].0 + 1));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
