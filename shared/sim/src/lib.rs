//! # bws-sim: the simulated world of a bws unit
//!
//! What a real unit has outside the controller, as physics: the series-elastic actuator
//! ([`sea::SimulatedSea`]: motor, winch, spring, displacement sensor, drive), the patient in
//! the harness ([`patient::Body`]), and the world's inputs at run time, injected faults and
//! patient events ([`sea::SimInputs`], fed over Zenoh by [`subscribe::subscribe`]). It
//! implements [`bws_hardware::Hardware`], so the control loop runs against it as against a
//! real driver: in-process (the loop's default `sim` feature) or as its own process behind the
//! I/O node protocol (`bws-sea-node`). It knows nothing of the loop.

pub mod inputs;
pub mod patient;
pub mod sea;
pub mod subscribe;

pub use patient::{Body, PatientEvent};
pub use sea::{FaultKind, FaultSpec, SimInputs, SimulatedSea};
