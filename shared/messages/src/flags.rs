//! Bits of [`Sample::flags`].

/// No supervisor heartbeat within the timeout: the loop holds the last setpoint.
pub const SUPERVISOR_LOST: u32 = 1 << 0;
/// A non-finite or implausible force reading: the motor is stopped (0 V).
pub const SENSOR_FAULT: u32 = 1 << 1;
/// The measured force exceeded `limits.max_force_n`: the motor is stopped (0 V).
pub const FORCE_LIMIT: u32 = 1 << 2;
/// The command was clipped by the actuator limit in this sample.
pub const SATURATED: u32 = 1 << 3;
/// The hardware (the servo drive) reports a fault of its own: the motor is stopped (0 V).
pub const HARDWARE_FAULT: u32 = 1 << 4;
/// The loop is shutting down (last samples of a run).
pub const SHUTDOWN: u32 = 1 << 5;
/// The setpoint was above `limits.max_setpoint_n` and was ignored.
pub const SETPOINT_REJECTED: u32 = 1 << 6;
/// Emergency stop: motor at 0 V until reset.
pub const ESTOP: u32 = 1 << 7;
/// No setpoint accepted since the loop started: the motor is held at 0 V (the winch
/// holds whatever the cable carries) and the reference shows the measured force.
pub const AWAITING_SETPOINT: u32 = 1 << 8;
/// The reading did not change while the motor moved the cable enough to change it by
/// `limits.stuck_force_n`: a stuck sensor; the motor is stopped (0 V).
pub const SENSOR_STUCK: u32 = 1 << 9;
/// The reading changed faster than the spring can (`limits.max_force_rate_n_per_s`):
/// a glitch or noise burst; the motor is stopped (0 V).
pub const SENSOR_RATE: u32 = 1 << 10;
/// The reading is at the end of the sensor's travel (`limits.sensor_range_m`): it is no
/// longer a force; the motor is stopped (0 V).
pub const SENSOR_SATURATED: u32 = 1 << 11;
/// The measured force left the motor model's prediction by more than
/// `limits.max_residual_n`: sensor offset drift, or the harness moved further than a
/// patient's body does; the motor is stopped (0 V).
pub const MODEL_RESIDUAL: u32 = 1 << 12;
/// Force near zero while the motor winds in (`limits.slack_*`): slack or broken cable;
/// the motor is stopped (0 V).
pub const CABLE_SLACK: u32 = 1 << 13;
/// A fall was detected (`[fall]`): the loop arrests it, holding the cable where it was
/// (it pays out only above `fall.peak_force_pct_bw` of body weight), latched until the
/// supervisor lowers the patient or resets.
pub const FALL: u32 = 1 << 14;
/// The loop knows no patient weight (no supervisor has sent one since it started): it
/// applies no setpoint above `supervisor.pretension_n` and arms no fall limit. A status, not
/// a fault.
pub const NO_PATIENT_WEIGHT: u32 = 1 << 15;
/// Faults that latch and stop the motor until a reset.
pub const LATCHED: u32 = SENSOR_FAULT
    | FORCE_LIMIT
    | HARDWARE_FAULT
    | ESTOP
    | SENSOR_STUCK
    | SENSOR_RATE
    | SENSOR_SATURATED
    | MODEL_RESIDUAL
    | CABLE_SLACK
    | FALL;
/// The latched flags under which a loop holding a fall does not command the motor (0 V: the
/// winch holds the cable where it is): an emergency stop, the drive's own fault, and a reading
/// that is missing, implausible or stuck. The arrest's lowering, take-up and force limit all
/// act on the reading; on a frozen one a lowering never meets the floor, and a force read
/// above the limit pays the cable out for ever (SAFETY row 57). A reset that keeps the fall
/// (`LoopCommand::keep_fall`) gives the motor back to the arrest.
pub const STOPS_ARREST: u32 = ESTOP | HARDWARE_FAULT | SENSOR_FAULT | SENSOR_STUCK;
/// The fall and what a caught patient hanging in the harness latches with it: the spring at the
/// end of the sensor's travel (`SENSOR_SATURATED`) and the force beyond the loop's limit
/// (`FORCE_LIMIT`). After a reset that keeps the fall, nothing else is latched.
pub const FALL_HELD: u32 = FALL | SENSOR_SATURATED | FORCE_LIMIT;
/// The latched faults the loop detects itself (all but the emergency stop).
pub const DETECTED: u32 = LATCHED & !ESTOP;
/// The names of `bits`' flags that stop a held fall's motor ([`STOPS_ARREST`]), joined with
/// ", ", for the therapist's messages; `None` when there are none.
pub fn stopping_arrest(bits: u32) -> Option<String> {
    let stopping = bits & STOPS_ARREST;
    (stopping != 0).then(|| names(stopping).join(", "))
}

/// Names of the set bits, for logs and tests.
pub fn names(bits: u32) -> Vec<&'static str> {
    let all = [
        (SUPERVISOR_LOST, "supervisor_lost"),
        (SENSOR_FAULT, "sensor_fault"),
        (FORCE_LIMIT, "force_limit"),
        (SATURATED, "saturated"),
        (HARDWARE_FAULT, "hardware_fault"),
        (SHUTDOWN, "shutdown"),
        (SETPOINT_REJECTED, "setpoint_rejected"),
        (ESTOP, "estop"),
        (AWAITING_SETPOINT, "awaiting_setpoint"),
        (SENSOR_STUCK, "sensor_stuck"),
        (SENSOR_RATE, "sensor_rate"),
        (SENSOR_SATURATED, "sensor_saturated"),
        (MODEL_RESIDUAL, "model_residual"),
        (CABLE_SLACK, "cable_slack"),
        (FALL, "fall"),
        (NO_PATIENT_WEIGHT, "no_patient_weight"),
    ];
    all.iter()
        .filter(|(b, _)| bits & b != 0)
        .map(|(_, n)| *n)
        .collect()
}
