//! PNG plots of simulation traces (plotters, bitmap backend, TrueType font from config).

use anyhow::{anyhow, Context, Result};
use bws_control::SimTrace;
use plotters::prelude::*;
use std::path::Path;
use std::sync::OnceLock;

static FONT: OnceLock<std::result::Result<(), String>> = OnceLock::new();

/// Registers the TrueType font at `font_path` as plotters' "sans-serif" (once per process).
pub fn register(font_path: &str) -> Result<()> {
    FONT.get_or_init(|| {
        let bytes = std::fs::read(font_path).map_err(|e| {
            format!(
                "plots need a TrueType font at {font_path} ({e}); install Debian's \
             fonts-dejavu-core or set plot.font_path"
            )
        })?;
        let leaked: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, leaked)
            .map_err(|_| format!("{font_path} is not a usable TrueType font"))
    })
    .clone()
    .map_err(|e| anyhow!(e))
}

const COLORS: [RGBColor; 4] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
];

/// Draws reference and force (top) and command (bottom) of one or more labelled traces.
pub fn trace_png(
    path: &Path,
    font_path: &str,
    title: &str,
    traces: &[(&str, &SimTrace)],
) -> Result<()> {
    register(font_path)?;
    let first = traces.first().ok_or_else(|| anyhow!("nothing to plot"))?.1;
    let t_end = *first.t_s.last().unwrap_or(&1.0);
    let range = |f: &dyn Fn(&SimTrace) -> Vec<f64>| {
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for (_, t) in traces {
            for v in f(t) {
                if v.is_finite() {
                    lo = lo.min(v);
                    hi = hi.max(v);
                }
            }
        }
        let pad = ((hi - lo) * 0.05).max(1e-6);
        (lo - pad, hi + pad)
    };
    let (flo, fhi) = range(&|t| t.y_n.iter().chain(&t.r_n).copied().collect());
    let (ulo, uhi) = range(&|t| t.u_v.clone());
    let root = BitMapBackend::new(path, (1200, 900)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let root = root
        .titled(title, ("sans-serif", 28))
        .map_err(|e| anyhow!("{e}"))?;
    let (top, bottom) = root.split_vertically(520);
    let mut c = ChartBuilder::on(&top)
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..t_end, flo..fhi)
        .map_err(|e| anyhow!("{e}"))?;
    c.configure_mesh()
        .x_desc("time (s)")
        .y_desc("force (N)")
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    c.draw_series(LineSeries::new(
        first.t_s.iter().zip(&first.r_n).map(|(a, b)| (*a, *b)),
        BLACK.stroke_width(2),
    ))
    .map_err(|e| anyhow!("{e}"))?
    .label("reference")
    .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
    for (i, (name, t)) in traces.iter().enumerate() {
        let col = COLORS[i % COLORS.len()];
        c.draw_series(LineSeries::new(
            t.t_s.iter().zip(&t.y_n).map(|(a, b)| (*a, *b)),
            col.stroke_width(2),
        ))
        .map_err(|e| anyhow!("{e}"))?
        .label(format!("force, {name}"))
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], col));
    }
    c.configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    let mut c = ChartBuilder::on(&bottom)
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..t_end, ulo..uhi)
        .map_err(|e| anyhow!("{e}"))?;
    c.configure_mesh()
        .x_desc("time (s)")
        .y_desc("command (V)")
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    for (i, (name, t)) in traces.iter().enumerate() {
        let col = COLORS[i % COLORS.len()];
        c.draw_series(LineSeries::new(
            t.t_s.iter().zip(&t.u_v).map(|(a, b)| (*a, *b)),
            col.stroke_width(1),
        ))
        .map_err(|e| anyhow!("{e}"))?
        .label(format!("command, {name}"))
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], col));
    }
    c.configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    root.present()
        .with_context(|| format!("saving {}", path.display()))?;
    Ok(())
}

/// The identification's plot: measured and model force over the held-out part (top), and
/// the Bode magnitude of the identified `G(s)` (bottom).
pub fn identification_png(
    path: &Path,
    font_path: &str,
    title: &str,
    t: &[f64],
    measured: &[f64],
    model: &[f64],
    motor: &bws_control::TransferFunction,
) -> Result<()> {
    register(font_path)?;
    let err = |e: &dyn std::fmt::Display| anyhow!("{e}");
    let (t0, t1) = (
        *t.first().ok_or_else(|| anyhow!("nothing to plot"))?,
        *t.last().unwrap_or(&1.0),
    );
    let (lo, hi) = measured
        .iter()
        .chain(model)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| {
            (l.min(*v), h.max(*v))
        });
    let pad = ((hi - lo) * 0.05).max(1e-6);
    let root = BitMapBackend::new(path, (1200, 900)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let root = root
        .titled(title, ("sans-serif", 28))
        .map_err(|e| err(&e))?;
    let (top, bottom) = root.split_vertically(470);
    let mut c = ChartBuilder::on(&top)
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(t0..t1.max(t0 + 1e-9), (lo - pad)..(hi + pad))
        .map_err(|e| err(&e))?;
    c.configure_mesh()
        .x_desc("time (s), held-out part")
        .y_desc("force (N)")
        .draw()
        .map_err(|e| err(&e))?;
    for (i, (name, v)) in [("measured", measured), ("model", model)]
        .iter()
        .enumerate()
    {
        let col = COLORS[i % COLORS.len()];
        c.draw_series(LineSeries::new(
            t.iter().zip(v.iter()).map(|(a, b)| (*a, *b)),
            col.stroke_width(2),
        ))
        .map_err(|e| err(&e))?
        .label(*name)
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], col));
    }
    c.configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| err(&e))?;
    let (w_lo, w_hi) = (0.1_f64, 1e4_f64);
    let pts: Vec<(f64, f64)> = (0..=400)
        .map(|i| {
            let w = w_lo * (w_hi / w_lo).powf(i as f64 / 400.0);
            (w, 20.0 * motor.freq(w).norm().log10())
        })
        .collect();
    let (mlo, mhi) = pts
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), p| {
            (l.min(p.1), h.max(p.1))
        });
    let mut c = ChartBuilder::on(&bottom)
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d((w_lo..w_hi).log_scale(), (mlo - 3.0)..(mhi + 3.0))
        .map_err(|e| err(&e))?;
    c.configure_mesh()
        .x_desc("frequency (rad/s)")
        .y_desc("|G(jw)| (dB, rad/s per V)")
        .draw()
        .map_err(|e| err(&e))?;
    c.draw_series(LineSeries::new(pts, COLORS[0].stroke_width(2)))
        .map_err(|e| err(&e))?;
    root.present()
        .with_context(|| format!("saving {}", path.display()))?;
    Ok(())
}
