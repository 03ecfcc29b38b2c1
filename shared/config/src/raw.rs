//! The configuration as written: one `Raw*` struct per section, unknown keys refused. The
//! service sections' raw forms are beside their validation in [`crate::service`].

use crate::service;
use serde::Deserialize;

/// `[plant]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct RawPlant {
    pub motor_num: Vec<f64>,
    pub motor_den: Vec<f64>,
    pub winch_radius_m: f64,
    pub gear_ratio: f64,
    pub spring_n_per_m: f64,
    pub printed_gain: Option<f64>,
}

/// `[controller.twodof]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct RawTwoDof {
    pub rho: f64,
    pub lambda: f64,
    pub kappa: f64,
    #[serde(default = "default_aw")]
    pub anti_windup: String,
}

fn default_aw() -> String {
    "d_lambda_kappa".into()
}

/// `[controller.pid]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct RawPid {
    pub kp: f64,
    pub ki: f64,
    pub kd: f64,
    #[serde(default = "default_n")]
    pub n_rad_s: f64,
    pub tracking_time_s: Option<f64>,
}

fn default_n() -> f64 {
    1000.0
}

/// `[controller]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct RawController {
    pub kind: String,
    pub dt_s: f64,
    pub discretization: String,
    pub prewarp_hz: Option<f64>,
    pub u_max_v: f64,
    #[serde(default)]
    pub computation_delay: bool,
    pub twodof: RawTwoDof,
    pub pid: RawPid,
}

/// `[simulation]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct RawSimulation {
    pub duration_s: f64,
    pub step_n: f64,
    pub sine_hz: f64,
    pub chirp_f0_hz: f64,
    pub chirp_f1_hz: f64,
    pub chirp_sweep_s: f64,
    pub sigma_d_v: f64,
    pub sigma_n_n: f64,
    pub seed: u64,
}

/// `[plot]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct RawPlot {
    pub font_path: String,
}

/// A whole `config/default.toml`-style file as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct RawConfig {
    pub plant: RawPlant,
    pub controller: RawController,
    pub simulation: RawSimulation,
    pub plot: RawPlot,
    #[serde(rename = "loop")]
    pub loop_: service::RawLoop,
    pub limits: service::Limits,
    pub sea: service::SeaSimConfig,
    pub patient: service::RawPatient,
    pub fall: service::FallConfig,
    pub supervisor: service::RawSupervisor,
    pub viewer: service::RawViewer,
    pub zenoh: service::RawZenoh,
    #[serde(default)]
    pub hardware: service::HardwareConfig,
    #[serde(default)]
    pub io: service::IoConfig,
    #[serde(default)]
    pub console: service::RawConsole,
}
