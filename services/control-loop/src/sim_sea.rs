//! The simulated series-elastic actuator: the default hardware.
//!
//! Motor command (V) → servo input limit (±10 V) → identified motor dynamics `G(s)` → motor
//! angle → winch and gear (`r / K_g` m of cable per rad) → spring (`K_s` N/m) → cable force,
//! with the same parameters as the control core's plant `P(s)` (exact ZOH in delta form,
//! stepped once per loop period). The cable pulls but never pushes: when the harness point
//! rises above the cable end the cable goes slack and the force is zero. The displacement
//! sensor adds Gaussian noise and quantization. The patient either stands or walks, moving the
//! harness point vertically at the step cadence.

use crate::hardware::{Hardware, Reading};
use bws_config::{PatientConfig, PatientMode, SeaSimConfig};
use bws_control::noise::Rng;
use bws_control::tf::delta_matrices;
use bws_control::{ControlError, Poly, SeaParams, TransferFunction};
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::Arc;

/// Largest order of the motor-angle model held in fixed arrays.
const MAX_STATES: usize = 6;

/// Patient mode shared with the async side (0 = standing, 1 = walking).
#[derive(Debug, Default)]
pub struct PatientSwitch(AtomicU8);

impl PatientSwitch {
    /// Sets the mode.
    pub fn set(&self, m: PatientMode) {
        self.0.store(
            if m == PatientMode::Walking { 1 } else { 0 },
            Ordering::Relaxed,
        );
    }
    /// Reads the mode.
    pub fn get(&self) -> PatientMode {
        if self.0.load(Ordering::Relaxed) == 1 {
            PatientMode::Walking
        } else {
            PatientMode::Standing
        }
    }
}

/// The simulated SEA and patient.
pub struct SimulatedSea {
    n: usize,
    /// `T A_δ`, row-major.
    a: [f64; MAX_STATES * MAX_STATES],
    /// `T B_δ`.
    b: [f64; MAX_STATES],
    /// Output row: motor angle.
    c: [f64; MAX_STATES],
    x: [f64; MAX_STATES],
    dt_s: f64,
    metres_per_rad: f64,
    spring_n_per_m: f64,
    command_v: f64,
    sea: SeaSimConfig,
    patient: PatientConfig,
    switch: Arc<PatientSwitch>,
    walk_phase: f64,
    rng: Rng,
    /// Harness displacement (up) of the last step, m.
    pub harness_m: f64,
    /// True cable force of the last step (without sensor errors), N.
    pub true_force_n: f64,
}

/// The hard input range of the servo drive, V.
pub const SERVO_LIMIT_V: f64 = bws_config::service::SERVO_INPUT_LIMIT_V;

impl SimulatedSea {
    /// A simulated SEA stepped every `dt_s`.
    pub fn new(
        params: &SeaParams,
        sea: SeaSimConfig,
        patient: PatientConfig,
        switch: Arc<PatientSwitch>,
        dt_s: f64,
    ) -> Result<Self, ControlError> {
        params.validate()?;
        // Motor angle per volt: G(s)/s.
        let g = params.motor_tf()?;
        let angle = TransferFunction::continuous(g.num.clone(), &g.den * &Poly::s())?;
        let ss = angle.to_state_space()?;
        let n = ss.order();
        if n > MAX_STATES {
            return Err(ControlError::OrderTooHigh {
                order: n,
                max: MAX_STATES,
            });
        }
        let (ad, bd) = delta_matrices(&ss.a, &ss.b, dt_s);
        let mut s = SimulatedSea {
            n,
            a: [0.0; MAX_STATES * MAX_STATES],
            b: [0.0; MAX_STATES],
            c: [0.0; MAX_STATES],
            x: [0.0; MAX_STATES],
            dt_s,
            metres_per_rad: params.winch_radius_m / params.gear_ratio,
            spring_n_per_m: params.spring_n_per_m,
            command_v: 0.0,
            sea,
            patient,
            switch,
            walk_phase: 0.0,
            rng: Rng::new(sea.seed),
            harness_m: 0.0,
            true_force_n: 0.0,
        };
        for i in 0..n {
            for j in 0..n {
                s.a[i * n + j] = ad[(i, j)] * dt_s;
            }
            s.b[i] = bd[(i, 0)] * dt_s;
            s.c[i] = ss.c[(0, i)];
        }
        Ok(s)
    }

    /// Motor angle, rad.
    pub fn motor_angle_rad(&self) -> f64 {
        (0..self.n).map(|i| self.c[i] * self.x[i]).sum()
    }

    fn advance(&mut self) {
        let n = self.n;
        let u = self.command_v;
        let mut dx = [0.0; MAX_STATES];
        for (i, d) in dx.iter_mut().enumerate().take(n) {
            let mut acc = self.b[i] * u;
            for j in 0..n {
                acc += self.a[i * n + j] * self.x[j];
            }
            *d = acc;
        }
        for (x, d) in self.x.iter_mut().zip(dx).take(n) {
            *x += d;
        }
        if self.switch.get() == PatientMode::Walking {
            self.walk_phase += std::f64::consts::TAU * self.patient.cadence_steps_per_s * self.dt_s;
            if self.walk_phase > std::f64::consts::TAU {
                self.walk_phase -= std::f64::consts::TAU;
            }
            self.harness_m = self.patient.amplitude_m * self.walk_phase.sin();
        } else {
            // Standing: the harness settles back to rest smoothly from wherever walking left it.
            self.harness_m *= 0.99;
            self.walk_phase = 0.0;
        }
    }
}

impl Hardware for SimulatedSea {
    fn read(&mut self, _t_s: f64) -> Reading {
        self.advance();
        let stretch = (self.motor_angle_rad() * self.metres_per_rad - self.harness_m).max(0.0);
        self.true_force_n = self.spring_n_per_m * stretch;
        let mut measured =
            stretch + self.sea.sensor_noise_n / self.spring_n_per_m * self.rng.gaussian();
        let res = self.sea.sensor_resolution_m;
        if res > 0.0 {
            measured = (measured / res).round() * res;
        }
        Reading {
            force_n: self.spring_n_per_m * measured,
            fault: false,
        }
    }

    fn write(&mut self, command_v: f64) {
        self.command_v = if command_v.is_finite() {
            command_v.clamp(-SERVO_LIMIT_V, SERVO_LIMIT_V)
        } else {
            0.0
        };
    }

    fn name(&self) -> &'static str {
        "simulated-sea"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sea(dt: f64) -> SimulatedSea {
        let sea = SeaSimConfig {
            sensor_noise_n: 0.0,
            sensor_resolution_m: 0.0,
            seed: 1,
        };
        let patient = PatientConfig {
            mode: PatientMode::Standing,
            mass_kg: 75.0,
            cadence_steps_per_s: 1.8,
            amplitude_m: 0.025,
        };
        SimulatedSea::new(
            &SeaParams::default(),
            sea,
            patient,
            Arc::new(PatientSwitch::default()),
            dt,
        )
        .expect("sea")
    }

    #[test]
    fn matches_the_control_core_plant() {
        // The SEA's force response to a command equals P(s)'s exact ZOH response while taut.
        let dt = 1e-3;
        let mut s = sea(dt);
        let plant = SeaParams::default().plant().expect("plant");
        let (_, want) = bws_control::sim::step_response(&plant, 0.5, dt, 0.5).expect("step");
        s.write(0.5);
        for (k, w) in want.iter().enumerate().skip(1) {
            let got = s.read(k as f64 * dt).force_n;
            assert!(
                (got - w).abs() < 1e-6 * w.abs().max(1.0),
                "k={k}: {got} vs {w}"
            );
            s.write(0.5);
        }
    }

    #[test]
    fn cable_goes_slack_and_never_pushes() {
        let mut s = sea(1e-3);
        s.write(-2.0);
        for k in 0..500 {
            let r = s.read(k as f64 * 1e-3);
            assert_eq!(r.force_n, 0.0);
            s.write(-2.0);
        }
        assert!(s.motor_angle_rad() < 0.0);
    }

    #[test]
    fn servo_input_is_limited_and_nan_is_zero() {
        let mut s = sea(1e-3);
        s.write(1e6);
        assert_eq!(s.command_v, SERVO_LIMIT_V);
        s.write(f64::NAN);
        assert_eq!(s.command_v, 0.0);
    }

    #[test]
    fn walking_moves_the_harness_at_the_cadence() {
        let mut s = sea(1e-3);
        s.switch.set(PatientMode::Walking);
        let mut peak: f64 = 0.0;
        let mut crossings = 0;
        let mut prev = 0.0;
        for k in 0..10_000 {
            s.read(k as f64 * 1e-3);
            peak = peak.max(s.harness_m.abs());
            if prev < 0.0 && s.harness_m >= 0.0 {
                crossings += 1;
            }
            prev = s.harness_m;
        }
        assert!((peak - 0.025).abs() < 1e-4);
        // 1.8 oscillations per second for 10 s: 17 or 18 upward crossings
        assert!((17..=18).contains(&crossings), "{crossings}");
    }
}
