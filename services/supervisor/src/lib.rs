//! # bws-supervisor: the therapist's side of the BWS unit
//!
//! [`api`] parses therapist commands; [`machine`] is the session state machine with the
//! safety limits and the monitors; [`shaper`] turns targets into smooth, rate-limited setpoint
//! trajectories; [`profile`] generates the sine and chirp test profiles; [`audit`] writes the append-only audit log. All of it is pure logic with time
//! passed in; `main.rs` wires it to Zenoh. The supervisor is the only writer of the control
//! loop's setpoint.

pub mod api;
pub mod audit;
pub mod machine;
pub mod profile;
pub mod shaper;
