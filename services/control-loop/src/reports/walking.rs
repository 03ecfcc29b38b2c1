//! The walking-disturbance report: the loop engine and the simulated SEA run offline (as fast
//! as the CPU goes, same code as in real time) through pretension, a ramp to the support
//! force, standing, and walking; the force error over the walking phase is reported as a
//! percentage of the setpoint, for the 2-DOF controller and the PID.

use anyhow::Result;
use bws_config::{Config, PatientMode};

/// Figures of one controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WalkingFigures {
    /// Support setpoint, N.
    pub setpoint_n: f64,
    /// RMS force error while walking, % of the setpoint.
    pub rms_error_pct: f64,
    /// Peak |force error| while walking, % of the setpoint.
    pub peak_error_pct: f64,
    /// RMS error while standing, % of the setpoint.
    pub standing_rms_error_pct: f64,
    /// Largest |command| while walking, V.
    pub max_command_v: f64,
    /// Samples saturated while walking.
    pub saturated_samples: usize,
}

/// Runs the scenario: `support_fraction` of the configured patient's weight, `walk_s` seconds
/// of walking after 3 s of ramp and 2 s standing. Errors are the true cable force (without
/// sensor noise) against the setpoint, after 1 s of walking so the start transient is out.
pub fn run(
    cfg: &Config,
    kind: bws_config::ControllerKind,
    support_fraction: f64,
    walk_s: f64,
) -> Result<WalkingFigures> {
    let dt = cfg.loop_.dt_s();
    let (mut e, switch) = crate::assemble::simulated(cfg, kind)?;
    let target = support_fraction * cfg.patient.weight_n();
    // The therapist entered the simulated patient's own mass.
    let patient = bws_messages::PatientSettings {
        mass_kg: cfg.patient.mass_kg,
        fall_limit_m: cfg.fall.default_limit_m,
    };
    let ramp_s = 3.0;
    let (t_stand, t_walk, t_end) = (ramp_s, ramp_s + 2.0, ramp_s + 2.0 + walk_s);
    let n = (t_end / dt).round() as usize;
    use bws_control::metrics::ErrorStats;
    let (mut standing, mut walking, mut command) = (
        ErrorStats::default(),
        ErrorStats::default(),
        ErrorStats::default(),
    );
    let mut sat = 0usize;
    for i in 0..n {
        let t = i as f64 * dt;
        let sp = crate::assemble::offline_supervisor(&mut e, i, dt, target, ramp_s, patient);
        if (t - t_walk).abs() < dt / 2.0 {
            switch.set(PatientMode::Walking);
        }
        let s = e.tick(t, false);
        let err = sp - e.hardware().true_force_n;
        if t >= t_stand + 1.0 && t < t_walk {
            standing.add(err);
        }
        if t >= t_walk + 1.0 {
            walking.add(err);
            command.add(s.command_v);
            if s.flags & bws_messages::flags::SATURATED != 0 {
                sat += 1;
            }
        }
    }
    Ok(WalkingFigures {
        setpoint_n: target,
        rms_error_pct: 100.0 * walking.rms() / target,
        peak_error_pct: 100.0 * walking.peak() / target,
        standing_rms_error_pct: 100.0 * standing.rms() / target,
        max_command_v: command.peak(),
        saturated_samples: sat,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_2dof_meets_the_walking_targets_and_beats_the_pid() {
        // Deterministic: seeded sensor noise, simulated time. Targets from the issue: below
        // 1 % RMS and 3 % peak at 30 % body weight of a 75 kg patient.
        let cfg = bws_config::default_config().expect("config");
        let two = run(&cfg, bws_config::ControllerKind::TwoDof, 0.3, 10.0).expect("2-DOF");
        let pid = run(&cfg, bws_config::ControllerKind::Pid, 0.3, 10.0).expect("PID");
        assert!((two.setpoint_n - 0.3 * 75.0 * 9.806_65).abs() < 1e-9);
        assert!(
            two.rms_error_pct < 1.0 && two.peak_error_pct < 3.0,
            "{two:?}"
        );
        assert!(
            two.rms_error_pct < pid.rms_error_pct,
            "2-DOF {two:?} vs PID {pid:?}"
        );
        assert_eq!(two.saturated_samples, 0);
        // Without walking the error is the sensor-noise floor only.
        assert!(two.standing_rms_error_pct < 0.1, "{two:?}");
    }
}
