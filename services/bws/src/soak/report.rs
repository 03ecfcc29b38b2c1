//! The soak's report: a summary table for the terminal, and the same figures as a PNG (memory
//! of every process over time, the loop's lateness and late periods per minute, the force
//! error of each kind of episode) and as a Rerun recording (`soak-<seed>.rrd`, timeline
//! `soak_time`).

use super::watch::{Growth, MemPoint, Minute};
use anyhow::{anyhow, Context, Result};
use plotters::prelude::*;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;

/// The true force's error from the reference while the loop tracks it, of one kind of
/// episode.
#[derive(Debug, Default, Clone, Copy, Serialize, PartialEq)]
pub struct ForceError {
    /// Samples.
    pub samples: u64,
    sum_sq: f64,
    /// Largest |error|, N.
    pub max_abs_n: f64,
}

impl ForceError {
    /// Adds one sample's error, N.
    pub fn add(&mut self, e: f64) {
        if e.is_finite() {
            self.samples += 1;
            self.sum_sq += e * e;
            self.max_abs_n = self.max_abs_n.max(e.abs());
        }
    }

    /// RMS error, N.
    pub fn rms_n(&self) -> f64 {
        if self.samples == 0 {
            0.0
        } else {
            (self.sum_sq / self.samples as f64).sqrt()
        }
    }
}

/// What the report shows.
pub struct Figures<'a> {
    /// Memory of every process, every 10 s.
    pub memory: &'a [MemPoint],
    /// Timing per minute.
    pub minutes: &'a [Minute],
    /// Force error by kind of episode.
    pub errors: &'a BTreeMap<&'static str, ForceError>,
}

/// The summary table.
pub fn table(f: &Figures, growth: &BTreeMap<String, Growth>) -> String {
    let mut t = String::from(
        "process        lives  RSS first→last (MB)   growth (MB/h)  anon (MB/h)  files/h   fit (min)  \
         pooled (MB/h, lives, min)  long lives (MB/h, lives, min)  equal age (MB/h, lives, min)  \
         equal age anon (MB/h)\n",
    );
    for (name, g) in growth {
        t.push_str(&format!(
            "{name:<14} {:>5}  {:>8.1} → {:<8.1}  {:>13.2}  {:>11.2}  {:>7.1}   {:>9.1}  {:>8.2}, {:>3}, {:>5.1}     {:>8.2}, {:>3}, {:>5.1}          {:>8.2}, {:>3}, {:>5.1}  {:>21.2}\n",
            g.lives,
            g.rss_first_bytes as f64 / 1e6,
            g.rss_last_bytes as f64 / 1e6,
            g.rss_bytes_per_hour / 1e6,
            g.anon_bytes_per_hour / 1e6,
            g.fds_per_hour,
            g.minutes,
            g.pooled_rss_bytes_per_hour / 1e6,
            g.pooled_lives,
            g.pooled_minutes,
            g.long_rss_bytes_per_hour / 1e6,
            g.long_lives,
            g.long_minutes,
            g.equal_age_rss_bytes_per_hour / 1e6,
            g.equal_age_lives,
            g.equal_age_minutes,
            g.equal_age_anon_bytes_per_hour / 1e6
        ));
    }
    t.push_str(
        "\nminute  lateness p50/p99max (µs)  late periods  dropped  replies  reply p99/max (ms)  \
         I/O stale/gaps/longest (ms)  steal (ms)\n",
    );
    for m in f.minutes {
        t.push_str(&format!(
            "{:>6}  {:>9.0} / {:<12.0}  {:>12}  {:>7}  {:>7}  {:>7.2} / {:<9.2}  {:>5} / {:<3} / {:<7.1}  {:>9.0}\n",
            m.minute,
            m.lateness_p50_us,
            m.lateness_p99_max_us,
            m.late_periods,
            m.dropped_samples,
            m.replies,
            m.reply_p99_ms,
            m.reply_max_ms,
            m.io_stale_periods,
            m.io_gaps,
            m.io_arrival_gap_max_ms,
            m.steal_ms
        ));
    }
    t.push_str("\nepisode          samples   force error RMS / max (N)\n");
    for (k, e) in f.errors {
        t.push_str(&format!(
            "{k:<16} {:>8}   {:>6.3} / {:.2}\n",
            e.samples,
            e.rms_n(),
            e.max_abs_n
        ));
    }
    t
}

fn e(err: impl std::fmt::Display) -> anyhow::Error {
    anyhow!("{err}")
}

const COLORS: [RGBColor; 5] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
];

/// The three plots in one PNG.
pub fn png(path: &Path, font_path: &str, seed: u64, f: &Figures) -> Result<()> {
    crate::plot::register(font_path)?;
    let root = BitMapBackend::new(path, (1200, 1200)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let root = root
        .titled(&format!("bws soak, seed {seed}"), ("sans-serif", 28))
        .map_err(e)?;
    let parts = root.split_evenly((3, 1));
    // Memory.
    let t_end = f.memory.iter().map(|p| p.t_s).fold(60.0, f64::max) / 60.0;
    let mb_max = f
        .memory
        .iter()
        .map(|p| p.rss_bytes as f64 / 1e6)
        .fold(1.0, f64::max)
        * 1.1;
    let mut c = ChartBuilder::on(&parts[0])
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .caption("memory (RSS) of each process", ("sans-serif", 20))
        .build_cartesian_2d(0.0..t_end, 0.0..mb_max)
        .map_err(e)?;
    c.configure_mesh()
        .x_desc("soak time (min)")
        .y_desc("RSS (MB)")
        .draw()
        .map_err(e)?;
    let mut names: Vec<&str> = f.memory.iter().map(|p| p.name.as_str()).collect();
    names.sort();
    names.dedup();
    for (i, name) in names.iter().enumerate() {
        let col = COLORS[i % COLORS.len()];
        let mut pids: Vec<u32> = f
            .memory
            .iter()
            .filter(|p| p.name == *name)
            .map(|p| p.pid)
            .collect();
        pids.dedup();
        for (k, pid) in pids.iter().enumerate() {
            let s = c
                .draw_series(LineSeries::new(
                    f.memory
                        .iter()
                        .filter(|p| p.pid == *pid && p.name == *name)
                        .map(|p| (p.t_s / 60.0, p.rss_bytes as f64 / 1e6)),
                    col.stroke_width(2),
                ))
                .map_err(e)?;
            if k == 0 {
                s.label(*name).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(2))
                });
            }
        }
    }
    c.configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(e)?;
    // Lateness per minute.
    let n = f.minutes.len().max(1) as f64;
    let late_max = f
        .minutes
        .iter()
        .map(|m| m.lateness_p99_max_us)
        .fold(10.0, f64::max)
        * 1.1;
    let mut c = ChartBuilder::on(&parts[1])
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .right_y_label_area_size(70)
        .caption(
            "loop lateness per minute (p50, largest 1 s p99) and late periods",
            ("sans-serif", 20),
        )
        .build_cartesian_2d(0.0..n, 0.0..late_max)
        .map_err(e)?
        .set_secondary_coord(
            0.0..n,
            0.0..f
                .minutes
                .iter()
                .map(|m| m.late_periods as f64)
                .fold(10.0, f64::max)
                * 1.1,
        );
    c.configure_mesh()
        .x_desc("minute")
        .y_desc("lateness (µs)")
        .draw()
        .map_err(e)?;
    c.configure_secondary_axes()
        .y_desc("late periods")
        .draw()
        .map_err(e)?;
    let p99 = COLORS[1];
    c.draw_series(LineSeries::new(
        f.minutes
            .iter()
            .map(|m| (m.minute as f64 + 0.5, m.lateness_p99_max_us)),
        p99.stroke_width(2),
    ))
    .map_err(e)?
    .label("p99 (largest of the minute's seconds)")
    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], p99.stroke_width(2)));
    let p50 = COLORS[0];
    c.draw_series(LineSeries::new(
        f.minutes
            .iter()
            .map(|m| (m.minute as f64 + 0.5, m.lateness_p50_us)),
        p50.stroke_width(2),
    ))
    .map_err(e)?
    .label("p50")
    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], p50.stroke_width(2)));
    let bar = COLORS[2].mix(0.5);
    c.draw_secondary_series(f.minutes.iter().map(|m| {
        let x = m.minute as f64;
        Rectangle::new(
            [(x + 0.3, 0.0), (x + 0.7, m.late_periods as f64)],
            bar.filled(),
        )
    }))
    .map_err(e)?
    .label("late periods (right)")
    .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 20, y + 5)], bar.filled()));
    c.configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(e)?;
    // Force error by kind of episode.
    let kinds: Vec<(&str, ForceError)> = f.errors.iter().map(|(k, v)| (*k, *v)).collect();
    let k = kinds.len().max(1);
    let err_max = kinds.iter().map(|(_, v)| v.rms_n()).fold(0.1, f64::max) * 1.2;
    let mut c = ChartBuilder::on(&parts[2])
        .margin(12)
        .x_label_area_size(60)
        .y_label_area_size(70)
        .caption(
            "true force error while tracking, RMS per kind of episode",
            ("sans-serif", 20),
        )
        .build_cartesian_2d((0..k - 1).into_segmented(), 0.0..err_max)
        .map_err(e)?;
    let labels: Vec<String> = kinds.iter().map(|(n, _)| n.to_string()).collect();
    c.configure_mesh()
        .x_labels(k)
        .x_label_formatter(&|x| match x {
            SegmentValue::CenterOf(i) => labels.get(*i).cloned().unwrap_or_default(),
            _ => String::new(),
        })
        .y_desc("RMS error (N)")
        .draw()
        .map_err(e)?;
    c.draw_series(kinds.iter().enumerate().map(|(i, (_, v))| {
        Rectangle::new(
            [
                (SegmentValue::Exact(i), 0.0),
                (SegmentValue::Exact(i + 1), v.rms_n()),
            ],
            COLORS[0].mix(0.7).filled(),
        )
    }))
    .map_err(e)?;
    root.present()
        .with_context(|| format!("saving {}", path.display()))?;
    Ok(())
}

/// The same figures as a Rerun recording: `memory/<process>` (MB), `timing/lateness_p50_us`,
/// `timing/lateness_p99_max_us`, `timing/late_periods`, `timing/reply_p99_ms` on the
/// `soak_time` timeline, and `force_error` as a bar chart of RMS per kind of episode.
pub fn rrd(path: &Path, seed: u64, f: &Figures) -> Result<()> {
    let rec = rerun::RecordingStreamBuilder::new("bws-soak")
        .recording_id(format!("bws-soak-{seed}"))
        .save(path)
        .with_context(|| format!("creating {}", path.display()))?;
    for p in f.memory {
        rec.set_duration_secs("soak_time", p.t_s);
        rec.log(
            format!("memory/{}", p.name),
            &rerun::Scalars::new([p.rss_bytes as f64 / 1e6]),
        )?;
        rec.log(
            format!("files/{}", p.name),
            &rerun::Scalars::new([p.fds as f64]),
        )?;
    }
    for m in f.minutes {
        rec.set_duration_secs("soak_time", 60.0 * (m.minute + 1) as f64);
        rec.log(
            "timing/lateness_p50_us",
            &rerun::Scalars::new([m.lateness_p50_us]),
        )?;
        rec.log(
            "timing/lateness_p99_max_us",
            &rerun::Scalars::new([m.lateness_p99_max_us]),
        )?;
        rec.log(
            "timing/late_periods",
            &rerun::Scalars::new([m.late_periods as f64]),
        )?;
        rec.log(
            "timing/reply_p99_ms",
            &rerun::Scalars::new([m.reply_p99_ms]),
        )?;
    }
    let rms: Vec<f64> = f.errors.values().map(ForceError::rms_n).collect();
    let names: Vec<&str> = f.errors.keys().copied().collect();
    rec.log_static("force_error/rms_n", &rerun::BarChart::new(rms))?;
    rec.log_static(
        "force_error/episodes",
        &rerun::TextDocument::new(names.join(", ")),
    )?;
    rec.flush_blocking().map_err(|e| anyhow!("{e}"))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn force_error_rms_and_max() {
        let mut f = ForceError::default();
        for e in [3.0, -4.0, f64::NAN] {
            f.add(e);
        }
        assert_eq!(f.samples, 2);
        assert!((f.rms_n() - (12.5f64).sqrt()).abs() < 1e-12);
        assert_eq!(f.max_abs_n, 4.0);
        assert_eq!(ForceError::default().rms_n(), 0.0);
    }
}
