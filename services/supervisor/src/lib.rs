//! # bws-supervisor: the therapist's side of the BWS unit
//!
//! [`api`] parses therapist commands; [`machine`] is the session state machine with the
//! safety limits and the monitors; [`shaper`] turns targets into smooth, rate-limited setpoint
//! trajectories; [`profile`] generates the sine and chirp test profiles; [`audit`] writes the
//! append-only audit log; [`actor`] is the service itself (commands, telemetry and ticks in,
//! setpoint, heartbeat, loop commands, status, events and replies out). All of it is logic
//! with time passed in and no Zenoh; `main.rs` wires the actor to Zenoh. The supervisor is the
//! only writer of the control loop's setpoint.

pub mod actor;
pub mod api;
pub mod audit;
pub mod machine;
pub mod profile;
pub mod shaper;
