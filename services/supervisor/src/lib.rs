//! # bws-supervisor: the therapist's side of the BWS unit
//!
//! [`api`] parses therapist commands; [`session`] is the session state machine with the
//! safety limits and the monitors; [`shaper`] turns targets into smooth, rate-limited setpoint
//! trajectories; [`profile`] generates the sine and chirp test profiles; [`audit`] writes the
//! append-only audit log; [`actor`] is the service itself (commands, telemetry and ticks in,
//! setpoint, heartbeat, loop commands, status, events and replies out). All of it but
//! [`service`] is logic with time passed in and no Zenoh; [`service`] wires the actor to
//! Zenoh, and `main.rs` only parses the command line. The supervisor is the only writer of the
//! control loop's setpoint.

pub mod actor;
pub mod api;
pub mod audit;
pub mod profile;
pub mod service;
pub mod session;
pub mod shaper;
