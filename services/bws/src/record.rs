//! A closed-loop record on a time grid: the `t_s,r_n,y_n,u_v` columns (reference, measured
//! force, command), read from and written to CSV, and put on the loop's period grid. What
//! `bws identify` reads (from CSV, or a viewer recording through [`crate::rrd`]), what `bws ctl
//! identify` and `bws simulate --csv` write.

use anyhow::{anyhow, bail, Context, Result};
use std::path::Path;

/// The record's columns.
#[derive(Debug)]
pub struct Record {
    /// Time, s.
    pub t: Vec<f64>,
    /// Reference the loop tracked, N.
    pub r: Vec<f64>,
    /// Measured force, N.
    pub y: Vec<f64>,
    /// Command, V.
    pub u: Vec<f64>,
}

impl Record {
    /// An empty record with room for `n` samples.
    pub fn with_capacity(n: usize) -> Self {
        Record {
            t: Vec::with_capacity(n),
            r: Vec::with_capacity(n),
            y: Vec::with_capacity(n),
            u: Vec::with_capacity(n),
        }
    }

    /// Appends one sample.
    pub fn push(&mut self, t: f64, r: f64, y: f64, u: f64) {
        self.t.push(t);
        self.r.push(r);
        self.y.push(y);
        self.u.push(u);
    }
}

/// Writes `t_s,r_n,y_n,u_v` rows (what [`read_csv`] reads).
pub fn write_csv(path: &Path, t: &[f64], r: &[f64], y: &[f64], u: &[f64]) -> Result<()> {
    use std::io::Write;
    let mut f = std::io::BufWriter::new(
        std::fs::File::create(path).with_context(|| format!("writing {path:?}"))?,
    );
    writeln!(f, "t_s,r_n,y_n,u_v")?;
    for i in 0..t.len() {
        writeln!(f, "{},{},{},{}", t[i], r[i], y[i], u[i])?;
    }
    f.flush()?;
    Ok(())
}

/// Reads a `t_s,r_n,y_n,u_v` CSV (columns found by name, any order, others ignored).
pub fn read_csv(path: &Path) -> Result<Record> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {path:?}"))?;
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let (_, header) = lines
        .next()
        .ok_or_else(|| anyhow!("{path:?} is empty: expected the header t_s,r_n,y_n,u_v"))?;
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    let col = |name: &str| {
        names.iter().position(|n| *n == name).ok_or_else(|| {
            anyhow!(
                "{path:?} has no column {name:?} (header: {header:?}; expected t_s,r_n,y_n,u_v)"
            )
        })
    };
    let idx = [col("t_s")?, col("r_n")?, col("y_n")?, col("u_v")?];
    let mut cols: [Vec<f64>; 4] = Default::default();
    for (line_no, line) in lines {
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        for (c, &i) in idx.iter().enumerate() {
            let f = fields.get(i).ok_or_else(|| {
                anyhow!(
                    "{path:?} line {}: {} fields, column {:?} missing",
                    line_no + 1,
                    fields.len(),
                    names[i]
                )
            })?;
            let v: f64 = f.parse().map_err(|_| {
                anyhow!(
                    "{path:?} line {}: {:?} is not a number ({:?})",
                    line_no + 1,
                    f,
                    names[i]
                )
            })?;
            cols[c].push(v);
        }
    }
    let [t, r, y, u] = cols;
    Ok(Record { t, r, y, u })
}

/// Longest run of missing periods [`regularize`] fills.
pub const MAX_FILL: usize = 250;
/// Largest share of filled samples in a record, %.
pub const MAX_FILLED_PCT: f64 = 15.0;

/// The record on a uniform time grid, and which samples were filled in.
///
/// A control loop that wakes up a whole period late skips that period's deadline: its samples
/// are a period apart except there (`t_s` is each period's deadline). The command of the sample
/// before a skipped one stayed on the servo through it for at most `hold_s` (the drive's
/// `io.command_hold_ms`, then 0 V), so the filled samples hold it that long and are 0 V after
/// (the reference is held); the force, not measured, is interpolated linearly (its change in
/// one period is far below the sensor noise; the estimator leaves out the equations that see
/// longer runs).
/// The sample time is the median step; every step must be a whole number of it (within 5 %),
/// a gap at most [`MAX_FILL`] periods, and at most [`MAX_FILLED_PCT`] % of the samples filled.
pub fn regularize(rec: &Record, hold_s: f64) -> Result<(f64, Record, Vec<bool>)> {
    let t = &rec.t;
    if t.len() < 2 {
        bail!("too short: {} samples", t.len());
    }
    let mut steps: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
    if let Some(i) = steps.iter().position(|d| !(*d > 0.0)) {
        bail!(
            "t_s does not increase at sample {}: {} then {}",
            i + 1,
            t[i],
            t[i + 1]
        );
    }
    steps.sort_by(f64::total_cmp);
    let dt = steps[steps.len() / 2];
    let mut out = Record::with_capacity(t.len());
    let mut mask = Vec::with_capacity(t.len());
    for i in 0..t.len() {
        if i > 0 {
            let step = t[i] - t[i - 1];
            let k = (step / dt).round();
            if k < 1.0 || (step - k * dt).abs() > 0.05 * dt {
                bail!(
                    "t_s is not uniformly sampled: step {step} s at sample {i}, not a whole \
                     number of the record's period {dt} s"
                );
            }
            let k = k as usize;
            if k > MAX_FILL + 1 {
                bail!(
                    "the record has a gap of {step:.4} s ({} samples missing) at t_s = {}: \
                     samples lost on the way; record again",
                    k - 1,
                    t[i - 1]
                );
            }
            for j in 1..k {
                let a = j as f64 / k as f64;
                let held = j as f64 * dt <= hold_s + 1e-9 * dt;
                out.push(
                    t[i - 1] + j as f64 * dt,
                    rec.r[i - 1],
                    rec.y[i - 1] + a * (rec.y[i] - rec.y[i - 1]),
                    if held { rec.u[i - 1] } else { 0.0 },
                );
                mask.push(true);
            }
        }
        out.push(t[i], rec.r[i], rec.y[i], rec.u[i]);
        mask.push(false);
    }
    let filled = mask.iter().filter(|f| **f).count();
    let pct = 100.0 * filled as f64 / out.t.len() as f64;
    if pct > MAX_FILLED_PCT {
        bail!(
            "{filled} of {} samples ({pct:.1} %) are periods the loop skipped (it woke up late): \
             more than {MAX_FILLED_PCT} %; record again with the loop's real-time settings \
             (release build, SCHED_FIFO, an isolated CPU)",
            out.t.len()
        );
    }
    Ok((dt, out, mask))
}
