//! Setpoint shaping: the control loop receives a smooth, rate-limited trajectory toward the
//! therapist's target, never a jump.
//!
//! A second-order profile: the setpoint's rate is limited to `rate` (N/s) and its change of
//! rate to `accel` (N/s²), and it brakes in time (`|v| <= sqrt(2 a |e|)`) so it arrives without
//! overshoot. Pure: time is an argument. As in the control core, the limits
//! ([`ShaperLimits`], configuration the therapist may change) are kept apart from the
//! trajectory's state ([`Shaper`]), which [`Shaper::step`] advances under them.

/// The limits of the trajectory.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShaperLimits {
    /// Rate limit, N/s.
    pub max_rate: f64,
    /// Acceleration limit, N/s².
    pub accel: f64,
}

/// The shaped trajectory's state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shaper {
    /// Current setpoint, N.
    pub value_n: f64,
    /// Current rate, N/s.
    pub rate_n_per_s: f64,
    /// Where it is going, N.
    pub target_n: f64,
}

impl Shaper {
    /// At rest at `value_n`.
    pub fn new(value_n: f64) -> Self {
        Shaper {
            value_n,
            rate_n_per_s: 0.0,
            target_n: value_n,
        }
    }

    /// Stops where it is (hold): target = value, rate = 0.
    pub fn freeze(&mut self) {
        self.target_n = self.value_n;
        self.rate_n_per_s = 0.0;
    }

    /// Jumps to `v` at rest (only for bumpless restarts at the measured force).
    pub fn reset_to(&mut self, v: f64) {
        self.value_n = v;
        self.target_n = v;
        self.rate_n_per_s = 0.0;
    }

    /// True when at the target and at rest.
    pub fn arrived(&self) -> bool {
        self.value_n == self.target_n && self.rate_n_per_s == 0.0
    }

    /// Advances by `dt` seconds under `lim` and returns the new setpoint.
    pub fn step(&mut self, lim: &ShaperLimits, dt: f64) -> f64 {
        let e = self.target_n - self.value_n;
        let dv = lim.accel * dt;
        if e.abs() <= (self.rate_n_per_s.abs() * dt).max(1e-9) && self.rate_n_per_s.abs() <= dv {
            self.value_n = self.target_n;
            self.rate_n_per_s = 0.0;
            return self.value_n;
        }
        // Fastest rate that can still brake to zero at the target in discrete steps:
        // v = sqrt(2 a (|e| - v dt))  =>  v = -a dt + sqrt((a dt)^2 + 2 a |e|).
        let a = lim.accel;
        let brake = -a * dt + ((a * dt).powi(2) + 2.0 * a * e.abs()).sqrt();
        let desired = e.signum() * lim.max_rate.min(brake);
        let v = self.rate_n_per_s + (desired - self.rate_n_per_s).clamp(-dv, dv);
        let mut next = self.value_n + v * dt;
        // Never pass the target.
        if (self.target_n - next) * e < 0.0 {
            next = self.target_n;
        }
        self.value_n = next;
        self.rate_n_per_s = v;
        next
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ramps_within_limits_without_overshoot() {
        let (rate, accel, dt) = (50.0, 400.0, 0.002);
        let lim = ShaperLimits {
            max_rate: rate,
            accel,
        };
        let mut s = Shaper::new(20.0);
        s.target_n = 220.0;
        let mut prev = s.value_n;
        let mut prev_v = 0.0;
        let mut t = 0.0;
        while !s.arrived() {
            let v = s.step(&lim, dt);
            let r = (v - prev) / dt;
            assert!(r <= rate + 1e-9 && r >= -1e-9, "rate {r}");
            assert!(
                (r - prev_v).abs() <= accel * dt + 1e-6,
                "accel {}",
                (r - prev_v) / dt
            );
            assert!(v <= 220.0);
            prev = v;
            prev_v = r;
            t += dt;
            assert!(t < 10.0, "never arrives");
        }
        // 200 N at 50 N/s: 4 s plus the acceleration phases (2 * 50/400 / 2 = 0.125 s)
        assert!((t - 4.125).abs() < 0.05, "{t}");
        assert_eq!(s.value_n, 220.0);
    }

    #[test]
    fn retargets_smoothly_and_freezes() {
        let lim = ShaperLimits {
            max_rate: 100.0,
            accel: 1000.0,
        };
        let mut s = Shaper::new(0.0);
        s.target_n = 100.0;
        for _ in 0..200 {
            s.step(&lim, 0.001);
        }
        let mid = s.value_n;
        assert!(mid > 0.0 && mid < 100.0);
        s.target_n = 0.0; // reverse: decelerates first, no jump
        let v1 = s.step(&lim, 0.001);
        assert!((v1 - mid).abs() < 0.2);
        s.freeze();
        let held = s.value_n;
        assert_eq!(s.step(&lim, 0.001), held);
        assert!(s.arrived());
    }
}
