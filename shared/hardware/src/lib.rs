//! # bws-hardware: what the control loop runs against
//!
//! The [`Hardware`] trait and its [`Reading`], shared by the control loop (which drives it)
//! and every device behind it: the simulated SEA (`bws-sim`), the I/O node link, a real
//! driver. [`rt`] holds the Linux real-time calls (SCHED_FIFO, affinity, mlockall,
//! absolute-deadline sleep) that the loop's thread and a simulated device's physics thread
//! both use.
//!
//! The loop knows nothing of the hardware behind this trait: a real DAQ and servo driver
//! implements the same three calls, and nothing else in the service changes. Implementations
//! are called from the real-time thread once per period, in this order: [`Hardware::read`],
//! then [`Hardware::write`]; neither may block, allocate or lock.

pub mod rt;

/// One reading of the sensors.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Reading {
    /// Cable force: spring displacement times stiffness, N. May be non-finite on a fault.
    pub force_n: f64,
    /// The hardware reports a fault of its own (drive error, broken sensor wire).
    pub fault: bool,
    /// The motor encoder's angle, rad, if the drive reports one (servo drives do). Without
    /// it the loop runs its motor model open-loop for the detectors that need the cable's
    /// position, and fall detection is off.
    pub motor_angle_rad: Option<f64>,
    /// The drive's estimate of the cable force from its motor current, N, if it reports
    /// one: an independent force channel that also reads beyond the sensor's range.
    pub drive_force_n: Option<f64>,
    /// What only a simulation knows (true force, true harness height), for telemetry.
    pub truth: Option<Truth>,
    /// Time since the previous reading this hardware returned, by the hardware's own clock, s:
    /// `Some(0.0)` when nothing new arrived (the same reading again), `None` for exactly one
    /// loop period (hardware sampled by the loop itself). The detectors that differentiate
    /// (reading rate, stuck sensor, residual filters, fall) use it, so a reading that arrives
    /// late and then in a burst over a network is not taken for a jump.
    pub since_last_s: Option<f64>,
    /// The reading is older than the hardware's hold time (`io.command_hold_ms` on an I/O
    /// node link): the loop does not control on it and holds the cable (0 V) this period.
    pub late: bool,
}

/// The simulation's ground truth of one reading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Truth {
    /// The cable force without sensor error or end of range, N.
    pub force_n: f64,
    /// The patient's harness height, m (0 = standing).
    pub harness_m: f64,
}

/// A force sensor and a motor command output.
pub trait Hardware: Send {
    /// Reads the force sensor at loop time `t_s` (the start of this period).
    fn read(&mut self, t_s: f64) -> Reading;
    /// Sets the motor command, V, held until the next write.
    fn write(&mut self, command_v: f64);
    /// A short name for logs ("simulated-sea").
    fn name(&self) -> &'static str;
}

/// Boxed hardware, as the service opens it (the kind chosen by configuration).
impl Hardware for Box<dyn Hardware> {
    fn read(&mut self, t_s: f64) -> Reading {
        (**self).read(t_s)
    }
    fn write(&mut self, command_v: f64) {
        (**self).write(command_v)
    }
    fn name(&self) -> &'static str {
        (**self).name()
    }
}
