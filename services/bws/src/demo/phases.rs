//! The demo's phases and their figures: the loop's tracking error split at the phase starts,
//! RMS and peak per phase, in newtons and as a share of the phase's support target.

/// A phase of the script, in loop time.
#[derive(Debug, Clone)]
pub struct Phase {
    /// Name.
    pub name: &'static str,
    /// Loop time at its start, s.
    pub start_t: f64,
    /// Support target during it, N.
    pub target_n: f64,
}

/// Figures of one phase.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PhaseFigures {
    /// Name.
    pub phase: String,
    /// Length, s.
    pub seconds: f64,
    /// Samples.
    pub samples: usize,
    /// RMS of reference − force, N.
    pub rms_error_n: f64,
    /// Largest |reference − force|, N.
    pub peak_error_n: f64,
    /// RMS error as % of the phase's support target.
    pub rms_error_pct: f64,
}

/// Splits `(t, err)` points at the phase starts and computes each phase's figures.
pub fn figures(points: &[(f64, f64)], phases: &[Phase], end_t: f64) -> Vec<PhaseFigures> {
    let mut out = Vec::new();
    for (k, ph) in phases.iter().enumerate() {
        let stop = phases.get(k + 1).map_or(end_t, |n| n.start_t);
        let e = bws_control::metrics::ErrorStats::of(
            points
                .iter()
                .filter(|(t, _)| *t > ph.start_t && *t <= stop)
                .map(|(_, e)| *e),
        );
        let (n, rms, peak) = (e.count(), e.rms(), e.peak());
        out.push(PhaseFigures {
            phase: ph.name.to_string(),
            seconds: stop - ph.start_t,
            samples: n,
            rms_error_n: rms,
            peak_error_n: peak,
            rms_error_pct: if ph.target_n > 0.0 {
                100.0 * rms / ph.target_n
            } else {
                0.0
            },
        });
    }
    out
}
