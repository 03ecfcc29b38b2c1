//! Key expressions.

/// Batches of control-loop samples.
pub fn samples(unit: &str) -> String {
    format!("bws/{unit}/loop/samples")
}
/// Loop timing statistics.
pub fn stats(unit: &str) -> String {
    format!("bws/{unit}/loop/stats")
}
/// The control loop's force setpoint (written only by the supervisor).
pub fn setpoint(unit: &str) -> String {
    format!("bws/{unit}/loop/setpoint")
}
/// The supervisor's heartbeat.
pub fn heartbeat(unit: &str) -> String {
    format!("bws/{unit}/supervisor/heartbeat")
}
/// The loop's last `loop.history_s` of published samples (queryable; replies are
/// [`crate::SampleBatch`]es in sequence order): what a starting viewer records first.
pub fn history(unit: &str) -> String {
    format!("bws/{unit}/loop/history")
}
/// Controller change requests (queryable).
pub fn controller(unit: &str) -> String {
    format!("bws/{unit}/loop/controller")
}
/// Simulated patient motion (simulated hardware only).
pub fn patient(unit: &str) -> String {
    format!("bws/{unit}/sim/patient")
}
/// Fault injection into the simulated SEA (simulated hardware only).
pub fn sim_fault(unit: &str) -> String {
    format!("bws/{unit}/sim/fault")
}
/// The simulated world's truth (true cable force, harness height) from `bws-sea-node`, once
/// a node period (simulation only).
pub fn sim_truth(unit: &str) -> String {
    format!("bws/{unit}/sim/truth")
}
/// Clear the loop's latched faults.
pub fn loop_reset(unit: &str) -> String {
    format!("bws/{unit}/loop/reset")
}
/// Emergency stop of the loop's motor.
pub fn loop_estop(unit: &str) -> String {
    format!("bws/{unit}/loop/estop")
}
/// Lower a patient the loop has caught in a fall.
pub fn loop_lower(unit: &str) -> String {
    format!("bws/{unit}/loop/lower")
}
/// Therapist commands (queryable).
pub fn command(unit: &str) -> String {
    format!("bws/{unit}/supervisor/command")
}
/// Supervisor status.
pub fn status(unit: &str) -> String {
    format!("bws/{unit}/supervisor/status")
}
/// Audit and state events.
pub fn events(unit: &str) -> String {
    format!("bws/{unit}/supervisor/events")
}
