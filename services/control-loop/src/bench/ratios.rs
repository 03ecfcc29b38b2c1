//! The benchmark's figures against the same run's floor: [`Ratios`] of the service's wake-up
//! lateness over the bare loop's, and one hardware kind's rounds ([`KindRuns`]).

/// Service figures over the bare loop's (NaN where the bare loop's is 0).
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct Ratios {
    /// Wake-up lateness at p50.
    pub p50: f64,
    /// At p99.
    pub p99: f64,
    /// At p99.9.
    pub p999: f64,
    /// The largest.
    pub max: f64,
    /// Late periods per second.
    pub late_per_s: f64,
}

impl Ratios {
    /// The ratios of `w` over the floor `base`.
    pub fn of(w: &crate::timing::Wakeups, base: &crate::timing::Wakeups) -> Self {
        let ratio = |x: f64, base: f64| if base > 0.0 { x / base } else { f64::NAN };
        Ratios {
            p50: ratio(w.p50_us, base.p50_us),
            p99: ratio(w.p99_us, base.p99_us),
            p999: ratio(w.p999_us, base.p999_us),
            max: ratio(w.max_us, base.max_us),
            late_per_s: ratio(w.late_per_s, base.late_per_s),
        }
    }

    /// Each figure's median over `rounds` (NaNs left out; NaN if none is left).
    pub fn median(rounds: &[Ratios]) -> Self {
        let m = |f: fn(&Ratios) -> f64| {
            let mut v: Vec<f64> = rounds.iter().map(f).filter(|x| !x.is_nan()).collect();
            v.sort_by(f64::total_cmp);
            match v.len() {
                0 => f64::NAN,
                n if n % 2 == 1 => v[n / 2],
                n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
            }
        };
        Ratios {
            p50: m(|r| r.p50),
            p99: m(|r| r.p99),
            p999: m(|r| r.p999),
            max: m(|r| r.max),
            late_per_s: m(|r| r.late_per_s),
        }
    }

    /// Issue 15's goal on this machine: ≤ 1.2× at p50 and p99, ≤ 1.5× late periods/s.
    pub fn meets_goal(&self) -> bool {
        self.p50 <= 1.2 && self.p99 <= 1.2 && self.late_per_s <= 1.5
    }
}

/// Steal per CPU as "a / b" ms.
pub fn per_cpu_ms(ms: &[f64]) -> String {
    ms.iter()
        .map(|m| format!("{m:.0}"))
        .collect::<Vec<_>>()
        .join(" / ")
}

/// One hardware kind's runs in `bench`: its pooled lateness, each round's figures, the last
/// round's report.
pub struct KindRuns {
    /// The hardware kind.
    pub kind: bws_config::HardwareKind,
    /// Lateness of all rounds pooled.
    pub pooled: crate::timing::Histogram,
    /// Each round's figures.
    pub rounds: Vec<serde_json::Value>,
    /// Each round's ratios to its floor.
    pub ratios: Vec<Ratios>,
    /// The last round's report.
    pub last: serde_json::Value,
}
