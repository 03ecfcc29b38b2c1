//! The paper's parameter tables and reported figures (`config/paper.toml`).

use crate::{invalid, validate_pid, validate_weights, ConfigError, PAPER_TOML};
use bws_control::{PidParams, Weights};
use serde::Deserialize;

/// 2-DOF weights as written.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct RawWeights {
    pub rho: f64,
    pub kappa: f64,
    pub lambda: f64,
}

/// PID gains as written (the paper gives no derivative filter; ours comes from `n_rad_s`).
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct RawGains {
    pub kp: f64,
    pub ki: f64,
    pub kd: f64,
}

/// Table II figures as printed.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct Reported {
    pub rise_time_s: f64,
    pub settling_time_s: f64,
    pub overshoot_n: f64,
    pub overshoot_pct: f64,
    pub steady_state_n: f64,
    pub steady_state_error_n: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawGroup {
    group: String,
    twodof: RawWeights,
    pid: RawGains,
    reported_twodof: Reported,
    reported_pid: Reported,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSim2 {
    group: String,
    sigma_d_v: f64,
    sigma_n_n: f64,
    seed: u64,
    duration_s: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSim3 {
    group: String,
    amplitude_n: f64,
    offset_n: f64,
    f0_hz: f64,
    f1_hz: f64,
    sweep_s: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawExperiment {
    twodof: RawWeights,
    pid: RawGains,
    sine_hz: f64,
    amplitude_n: f64,
    offset_n: f64,
    duration_s: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPaper {
    simulation1: Vec<RawGroup>,
    simulation2: RawSim2,
    simulation3: RawSim3,
    experiment: RawExperiment,
}

/// One parameter group of the first simulation.
#[derive(Debug, Clone, PartialEq)]
pub struct Group {
    /// "A" or "B".
    pub name: String,
    /// Printed 2-DOF weights.
    pub twodof: Weights,
    /// Printed PID gains (with the configured derivative filter).
    pub pid: PidParams,
    /// Printed 2-DOF figures.
    pub reported_twodof: Reported,
    /// Printed PID figures.
    pub reported_pid: Reported,
}

/// The validated paper file.
#[derive(Debug, Clone, PartialEq)]
#[allow(missing_docs)]
pub struct Paper {
    pub groups: Vec<Group>,
    pub sim2_group: usize,
    pub sim2_sigma_d_v: f64,
    pub sim2_sigma_n_n: f64,
    pub sim2_seed: u64,
    pub sim2_duration_s: f64,
    pub sim3_group: usize,
    pub chirp_amplitude_n: f64,
    pub chirp_offset_n: f64,
    pub chirp_f0_hz: f64,
    pub chirp_f1_hz: f64,
    pub chirp_sweep_s: f64,
    pub experiment_twodof: Weights,
    pub experiment_pid: PidParams,
    pub sine_hz: f64,
    pub sine_amplitude_n: f64,
    pub sine_offset_n: f64,
    pub sine_duration_s: f64,
}

/// Parses and validates a paper file; `n_rad_s` is the PID derivative filter to use.
pub fn parse_paper(text: &str, origin: &str, n_rad_s: f64) -> Result<Paper, ConfigError> {
    let raw: RawPaper = toml::from_str(text).map_err(|e| ConfigError::Parse {
        origin: origin.into(),
        message: e.to_string(),
    })?;
    let mut groups = Vec::new();
    for (i, g) in raw.simulation1.iter().enumerate() {
        let k = format!("simulation1[{i}]");
        groups.push(Group {
            name: g.group.clone(),
            twodof: validate_weights(
                &format!("{k}.twodof"),
                g.twodof.rho,
                g.twodof.lambda,
                g.twodof.kappa,
            )?,
            pid: validate_pid(
                &format!("{k}.pid"),
                g.pid.kp,
                g.pid.ki,
                g.pid.kd,
                n_rad_s,
                None,
            )?,
            reported_twodof: g.reported_twodof,
            reported_pid: g.reported_pid,
        });
    }
    let find = |key: &str, name: &str| {
        groups
            .iter()
            .position(|g| g.name == name)
            .ok_or_else(|| invalid(key, name, "names no group of simulation1"))
    };
    let e = &raw.experiment;
    let pos = |key: &str, v: f64| {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(invalid(key, v, "must be finite and > 0"))
        }
    };
    Ok(Paper {
        sim2_group: find("simulation2.group", &raw.simulation2.group)?,
        sim2_sigma_d_v: raw.simulation2.sigma_d_v,
        sim2_sigma_n_n: raw.simulation2.sigma_n_n,
        sim2_seed: raw.simulation2.seed,
        sim2_duration_s: pos("simulation2.duration_s", raw.simulation2.duration_s)?,
        sim3_group: find("simulation3.group", &raw.simulation3.group)?,
        chirp_amplitude_n: raw.simulation3.amplitude_n,
        chirp_offset_n: raw.simulation3.offset_n,
        chirp_f0_hz: raw.simulation3.f0_hz,
        chirp_f1_hz: raw.simulation3.f1_hz,
        chirp_sweep_s: pos("simulation3.sweep_s", raw.simulation3.sweep_s)?,
        experiment_twodof: validate_weights(
            "experiment.twodof",
            e.twodof.rho,
            e.twodof.lambda,
            e.twodof.kappa,
        )?,
        experiment_pid: validate_pid(
            "experiment.pid",
            e.pid.kp,
            e.pid.ki,
            e.pid.kd,
            n_rad_s,
            None,
        )?,
        sine_hz: pos("experiment.sine_hz", e.sine_hz)?,
        sine_amplitude_n: e.amplitude_n,
        sine_offset_n: e.offset_n,
        sine_duration_s: pos("experiment.duration_s", e.duration_s)?,
        groups,
    })
}

/// The built-in paper file.
pub fn paper(n_rad_s: f64) -> Result<Paper, ConfigError> {
    parse_paper(PAPER_TOML, "built-in config/paper.toml", n_rad_s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_file_parses() {
        let p = paper(1000.0).expect("paper");
        assert_eq!(p.groups.len(), 2);
        assert_eq!(p.groups[0].twodof.rho, 0.091);
        // The copy error the developers' guide points out: Table I repeats Table II.
        for g in &p.groups {
            assert_eq!(g.twodof.rho, g.reported_twodof.rise_time_s);
            assert_eq!(g.twodof.kappa, g.reported_twodof.settling_time_s);
            assert_eq!(g.twodof.lambda, g.reported_twodof.overshoot_n);
        }
        assert_eq!(p.experiment_twodof.rho, 3.0);
    }
}
