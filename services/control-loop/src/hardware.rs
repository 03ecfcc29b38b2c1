//! The hardware interface the loop runs against.
//!
//! The loop knows nothing of the hardware behind this trait: a real DAQ and servo driver
//! implements the same three calls, and nothing else in the service changes. Implementations
//! are called from the real-time thread once per period, in this order: [`Hardware::read`],
//! then [`Hardware::write`]; neither may block, allocate or lock.

/// One reading of the force sensor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reading {
    /// Cable force: spring displacement times stiffness, N. May be non-finite on a fault.
    pub force_n: f64,
    /// The hardware reports a fault of its own (drive error, broken sensor wire).
    pub fault: bool,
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
