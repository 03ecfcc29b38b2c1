//! From the raw form to the typed one: every key checked, errors naming it; the limits
//! checked against what the unit can physically do.

use crate::*;

impl RawConfig {
    /// Validates every key.
    pub fn validate(self) -> Result<Config, ConfigError> {
        let p = &self.plant;
        if p.motor_num.is_empty() || p.motor_num.iter().any(|x| !x.is_finite()) {
            return Err(invalid(
                "plant.motor_num",
                format!("{:?}", p.motor_num),
                "needs at least one finite coefficient",
            ));
        }
        if p.motor_den.is_empty()
            || p.motor_den.iter().any(|x| !x.is_finite())
            || p.motor_den[0] == 0.0
        {
            return Err(invalid(
                "plant.motor_den",
                format!("{:?}", p.motor_den),
                "needs finite coefficients and a non-zero leading one",
            ));
        }
        if p.motor_num.len() > p.motor_den.len() {
            return Err(invalid(
                "plant.motor_num",
                format!("{:?}", p.motor_num),
                "G(s) must be proper (no more coefficients than motor_den)",
            ));
        }
        let plant = SeaParams {
            motor_num: p.motor_num.clone(),
            motor_den: p.motor_den.clone(),
            winch_radius_m: pos("plant.winch_radius_m", p.winch_radius_m)?,
            gear_ratio: pos("plant.gear_ratio", p.gear_ratio)?,
            spring_n_per_m: pos("plant.spring_n_per_m", p.spring_n_per_m)?,
            printed_gain: match p.printed_gain {
                Some(g) => Some(pos("plant.printed_gain", g)?),
                None => None,
            },
        };
        plant
            .plant()
            .map_err(|e| invalid("plant", "", e.to_string()))?;
        let c = &self.controller;
        let dt_s = pos("controller.dt_s", c.dt_s)?;
        if dt_s > 0.1 {
            return Err(invalid(
                "controller.dt_s",
                dt_s,
                "must be <= 0.1 s (the loop's dynamics are at 10-100 rad/s)",
            ));
        }
        if let Some(f) = c.prewarp_hz {
            pos("controller.prewarp_hz", f)?;
            if f >= 0.5 / dt_s {
                return Err(invalid(
                    "controller.prewarp_hz",
                    f,
                    format!(
                        "must be below the Nyquist frequency 1/(2 dt) = {} Hz",
                        0.5 / dt_s
                    ),
                ));
            }
        }
        let twodof = TwoDofConfig {
            weights: validate_weights(
                "controller.twodof",
                c.twodof.rho,
                c.twodof.lambda,
                c.twodof.kappa,
            )?,
            anti_windup: match c.twodof.anti_windup.as_str() {
                "d_lambda_kappa" => AntiWindup::DLambdaKappa,
                "none" => AntiWindup::None,
                other => {
                    return Err(invalid(
                        "controller.twodof.anti_windup",
                        other,
                        "must be \"d_lambda_kappa\" or \"none\"",
                    ))
                }
            },
        };
        let pid = validate_pid(
            "controller.pid",
            c.pid.kp,
            c.pid.ki,
            c.pid.kd,
            c.pid.n_rad_s,
            c.pid.tracking_time_s,
        )?;
        let controller = ControllerConfig {
            kind: controller_kind("controller.kind", &c.kind)?,
            dt_s,
            discretization: parse_discretization(
                "controller.discretization",
                &c.discretization,
                c.prewarp_hz,
            )?,
            u_max_v: pos("controller.u_max_v", c.u_max_v)?,
            computation_delay: c.computation_delay,
            twodof,
            pid,
        };
        let s = &self.simulation;
        let simulation = SimulationConfig {
            duration_s: pos("simulation.duration_s", s.duration_s)?,
            step_n: fin("simulation.step_n", s.step_n)?,
            sine_hz: pos("simulation.sine_hz", s.sine_hz)?,
            chirp_f0_hz: nonneg("simulation.chirp_f0_hz", s.chirp_f0_hz)?,
            chirp_f1_hz: nonneg("simulation.chirp_f1_hz", s.chirp_f1_hz)?,
            chirp_sweep_s: pos("simulation.chirp_sweep_s", s.chirp_sweep_s)?,
            sigma_d_v: nonneg("simulation.sigma_d_v", s.sigma_d_v)?,
            sigma_n_n: nonneg("simulation.sigma_n_n", s.sigma_n_n)?,
            seed: s.seed,
        };
        let loop_ = service::validate_loop(&self.loop_)?;
        service::validate_limits(&self.limits)?;
        let limits = self.limits;
        if controller.u_max_v > limits.max_command_v {
            return Err(invalid(
                "controller.u_max_v",
                controller.u_max_v,
                format!(
                    "must not exceed limits.max_command_v = {}",
                    limits.max_command_v
                ),
            ));
        }
        service::validate_fall(&self.fall)?;
        let fall = self.fall;
        let supervisor = service::validate_supervisor(&self.supervisor, &limits, &fall)?;
        service::validate_sea(&self.sea)?;
        let sea = self.sea;
        check_physical_limits(&plant, &limits, &supervisor, &sea)?;
        service::require(
            fall.lowered_force_n <= supervisor.pretension_n,
            "fall.lowered_force_n",
            fall.lowered_force_n,
            &format!(
                "must not exceed supervisor.pretension_n = {} N (a session ends after a fall \
                 once the cable carries no more than the pretension)",
                supervisor.pretension_n
            ),
        )?;
        service::require(
            supervisor.max_lower_rate_m_per_s <= fall.max_lower_rate_m_per_s,
            "supervisor.max_lower_rate_m_per_s",
            supervisor.max_lower_rate_m_per_s,
            &format!(
                "must not exceed fall.max_lower_rate_m_per_s = {} m/s (the loop refuses faster)",
                fall.max_lower_rate_m_per_s
            ),
        )?;
        Ok(Config {
            plant,
            controller,
            simulation,
            font_path: self.plot.font_path,
            loop_,
            limits,
            sea,
            patient: service::validate_patient(&self.patient)?,
            fall,
            supervisor,
            viewer: service::validate_viewer(&self.viewer)?,
            zenoh: {
                let mut z = service::validate_zenoh(&self.zenoh)?;
                z.io_node = self.hardware.kind == service::HardwareKind::IoNode;
                z
            },
            hardware: self.hardware,
            io: {
                service::validate_io(&self.io, self.loop_.sched_fifo_priority)?;
                self.io
            },
            console: service::validate_console(&self.console)?,
        })
    }
}

/// The limits checked against what the unit can physically do: the sensor's travel bounds
/// the force it can measure, the motor's top speed bounds how fast the force can change, and
/// the loop's slew limit must leave room for the supervisor's ramps.
fn check_physical_limits(
    plant: &SeaParams,
    limits: &Limits,
    sup: &SupervisorConfig,
    sea: &SeaSimConfig,
) -> Result<(), ConfigError> {
    let ks = plant.spring_n_per_m;
    let range_n = limits.sensor_range_m * ks;
    let sensor = format!(
        "the sensor measures at most limits.sensor_range_m × plant.spring_n_per_m = {} m × {ks} \
         N/m = {range_n:.1} N",
        limits.sensor_range_m
    );
    service::require(
        sup.max_support_n < range_n,
        "supervisor.max_support_n",
        sup.max_support_n,
        &format!("the sensor cannot measure it: {sensor}"),
    )?;
    service::require(
        limits.max_force_n < range_n,
        "limits.max_force_n",
        limits.max_force_n,
        &format!("must be below the sensor's end of range: {sensor}"),
    )?;
    service::require(
        limits.max_setpoint_rate_n_per_s > sup.max_rate_n_per_s,
        "limits.max_setpoint_rate_n_per_s",
        limits.max_setpoint_rate_n_per_s,
        &format!(
            "must be above supervisor.max_rate_n_per_s = {} N/s (the loop's slew limit backs up \
             the supervisor's ramps)",
            sup.max_rate_n_per_s
        ),
    )?;
    // |dF/dt| from the motor alone: K_s (r/K_g) |G(0)| u_max.
    let g0 = plant
        .motor_tf()
        .map(|g| g.dc_gain().abs())
        .unwrap_or(f64::INFINITY);
    if g0.is_finite() {
        let motor_rate = ks * plant.winch_radius_m / plant.gear_ratio * g0 * limits.max_command_v;
        service::require(
            limits.max_force_rate_n_per_s > motor_rate,
            "limits.max_force_rate_n_per_s",
            limits.max_force_rate_n_per_s,
            &format!(
                "must be above what the motor alone can do at limits.max_command_v: K_s r/K_g \
                 |G(0)| u_max = {motor_rate:.0} N/s"
            ),
        )?;
    }
    service::require(
        sea.initial_force_n <= limits.max_setpoint_n,
        "sea.initial_force_n",
        sea.initial_force_n,
        &format!(
            "must not exceed limits.max_setpoint_n = {}",
            limits.max_setpoint_n
        ),
    )
}
