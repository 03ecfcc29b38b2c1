//! Offline reports on the simulated world, in simulated time as fast as the CPU goes: the
//! walking disturbance of both controllers ([`walking`]) and the falls, stumbles, sitting and
//! long walks of the dynamic patient with and without the arrest ([`fall`]); [`print`] is
//! their command-line front (`walking-report`, `fall-report`).

pub mod fall;
pub mod print;
pub mod walking;
