//! `[supervisor]`: the session's limits, shaping, monitors and audit.

use super::*;
use crate::{invalid, nonneg, pos, ConfigError};
use serde::Deserialize;

/// `[supervisor]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct RawSupervisor {
    pub max_support_n: f64,
    pub max_support_pct_bw: f64,
    pub pretension_n: f64,
    pub min_pretension_n: f64,
    pub default_rate_n_per_s: f64,
    pub max_rate_n_per_s: f64,
    pub accel_n_per_s2: f64,
    pub max_tracking_error_n: f64,
    pub max_tracking_error_s: f64,
    pub force_band_min_n: f64,
    pub force_band_max_n: f64,
    pub telemetry_timeout_ms: f64,
    pub estop_confirm_ms: f64,
    pub max_overruns_per_s: f64,
    pub heartbeat_hz: f64,
    pub tick_hz: f64,
    pub audit_path: String,
    pub max_lower_rate_m_per_s: f64,
    pub resume_height_m: f64,
    pub max_excitation_n: f64,
}

/// Validated `[supervisor]`.
#[derive(Debug, Clone, PartialEq)]
#[allow(missing_docs)]
pub struct SupervisorConfig {
    pub max_support_n: f64,
    pub max_support_pct_bw: f64,
    pub pretension_n: f64,
    pub min_pretension_n: f64,
    pub default_rate_n_per_s: f64,
    pub max_rate_n_per_s: f64,
    pub accel_n_per_s2: f64,
    pub max_tracking_error_n: f64,
    pub max_tracking_error_s: f64,
    pub force_band_min_n: f64,
    pub force_band_max_n: f64,
    pub telemetry_timeout_s: f64,
    /// How long an emergency stop is repeated to the loop while waiting for a sample that
    /// shows it, s.
    pub estop_confirm_s: f64,
    pub max_overruns_per_s: f64,
    pub heartbeat_hz: f64,
    pub tick_hz: f64,
    /// `None` = no audit file.
    pub audit_path: Option<String>,
    /// Fastest lowering a therapist may command after a fall, m/s.
    pub max_lower_rate_m_per_s: f64,
    /// `resume` after a fall needs the loop's harness estimate within this of where the
    /// session started (the patient stands again), m.
    pub resume_height_m: f64,
    /// Largest peak of an identification excitation around the operating point, N.
    pub max_excitation_n: f64,
    /// The fall limit a session starts with, and the range a therapist may set, m (from
    /// `[fall]`: the loop arms it).
    pub default_fall_limit_m: f64,
    #[allow(missing_docs)]
    pub min_fall_limit_m: f64,
    #[allow(missing_docs)]
    pub max_fall_limit_m: f64,
}

pub(crate) fn validate_supervisor(
    s: &RawSupervisor,
    limits: &Limits,
    fall: &FallConfig,
) -> Result<SupervisorConfig, ConfigError> {
    let max_support = pos("supervisor.max_support_n", s.max_support_n)?;
    if max_support > limits.max_setpoint_n {
        return Err(invalid(
            "supervisor.max_support_n",
            max_support,
            format!(
                "must not exceed limits.max_setpoint_n = {}",
                limits.max_setpoint_n
            ),
        ));
    }
    let pct = pos("supervisor.max_support_pct_bw", s.max_support_pct_bw)?;
    if pct > 100.0 {
        return Err(invalid(
            "supervisor.max_support_pct_bw",
            pct,
            "must be <= 100",
        ));
    }
    let pre = pos("supervisor.pretension_n", s.pretension_n)?;
    let min_pre = pos("supervisor.min_pretension_n", s.min_pretension_n)?;
    require(
        min_pre <= pre,
        "supervisor.min_pretension_n",
        min_pre,
        "must not exceed supervisor.pretension_n",
    )?;
    require(
        pre < max_support,
        "supervisor.pretension_n",
        pre,
        "must be below supervisor.max_support_n",
    )?;
    let rate = pos("supervisor.default_rate_n_per_s", s.default_rate_n_per_s)?;
    let max_rate = pos("supervisor.max_rate_n_per_s", s.max_rate_n_per_s)?;
    require(
        rate <= max_rate,
        "supervisor.default_rate_n_per_s",
        rate,
        "must not exceed supervisor.max_rate_n_per_s",
    )?;
    let band_min = nonneg("supervisor.force_band_min_n", s.force_band_min_n)?;
    let band_max = pos("supervisor.force_band_max_n", s.force_band_max_n)?;
    require(
        band_min < band_max,
        "supervisor.force_band_min_n",
        band_min,
        "must be below supervisor.force_band_max_n",
    )?;
    require(
        band_min <= min_pre,
        "supervisor.force_band_min_n",
        band_min,
        "must not exceed supervisor.min_pretension_n: a session ramps up from its pretension, \
         and the band holds while it ramps (above it, every session would fault as it starts)",
    )?;
    require(
        band_max >= max_support,
        "supervisor.force_band_max_n",
        band_max,
        "must be at least supervisor.max_support_n",
    )?;
    let hz = |key: &str, v: f64| -> Result<f64, ConfigError> {
        let v = pos(key, v)?;
        if v > 1000.0 {
            return Err(invalid(key, v, "must be within 1..=1000"));
        }
        Ok(v)
    };
    Ok(SupervisorConfig {
        max_support_n: max_support,
        max_support_pct_bw: pct,
        pretension_n: pre,
        min_pretension_n: min_pre,
        default_rate_n_per_s: rate,
        max_rate_n_per_s: max_rate,
        accel_n_per_s2: pos("supervisor.accel_n_per_s2", s.accel_n_per_s2)?,
        max_tracking_error_n: pos("supervisor.max_tracking_error_n", s.max_tracking_error_n)?,
        max_tracking_error_s: pos("supervisor.max_tracking_error_s", s.max_tracking_error_s)?,
        force_band_min_n: band_min,
        force_band_max_n: band_max,
        telemetry_timeout_s: pos("supervisor.telemetry_timeout_ms", s.telemetry_timeout_ms)?
            / 1000.0,
        estop_confirm_s: pos("supervisor.estop_confirm_ms", s.estop_confirm_ms)? / 1000.0,
        max_lower_rate_m_per_s: pos(
            "supervisor.max_lower_rate_m_per_s",
            s.max_lower_rate_m_per_s,
        )?,
        resume_height_m: pos("supervisor.resume_height_m", s.resume_height_m)?,
        max_excitation_n: {
            let v = pos("supervisor.max_excitation_n", s.max_excitation_n)?;
            require(
                v < s.max_tracking_error_n,
                "supervisor.max_excitation_n",
                v,
                "must be below supervisor.max_tracking_error_n (the excitation alone would \
                 trip the tracking monitor)",
            )?;
            v
        },
        max_overruns_per_s: pos("supervisor.max_overruns_per_s", s.max_overruns_per_s)?,
        default_fall_limit_m: fall.default_limit_m,
        min_fall_limit_m: fall.min_limit_m,
        max_fall_limit_m: fall.max_limit_m,
        heartbeat_hz: hz("supervisor.heartbeat_hz", s.heartbeat_hz)?,
        tick_hz: if s.heartbeat_hz > s.tick_hz {
            // The heartbeat goes out on a tick: it cannot be faster.
            return Err(invalid(
                "supervisor.heartbeat_hz",
                s.heartbeat_hz,
                format!(
                    "must not exceed supervisor.tick_hz = {} (heartbeats are sent on ticks)",
                    s.tick_hz
                ),
            ));
        } else {
            hz("supervisor.tick_hz", s.tick_hz)?
        },
        audit_path: if s.audit_path.is_empty() {
            None
        } else {
            Some(s.audit_path.clone())
        },
    })
}
