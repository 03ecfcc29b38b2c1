//! # bws-control-loop: the service that closes the force loop
//!
//! A dedicated OS thread ([`runner`]) runs the controller at a fixed rate against a
//! [`hardware::Hardware`] (default: [`sim_sea::SimulatedSea`]); the async side ([`bus`])
//! publishes samples and statistics over Zenoh and feeds setpoints, heartbeats and controller
//! changes back through lock-free queues and atomics. [`engine`] is the per-period logic with
//! the hard limits; [`timing`] the lock-free statistics; [`rt`] the Linux real-time calls;
//! [`walking`] the offline walking-disturbance report.

pub mod build;
pub mod bus;
pub mod engine;
pub mod fall;
pub mod hardware;
pub mod io_node;
pub mod patient;
pub mod rt;
pub mod runner;
pub mod sim_sea;
pub mod timing;
pub mod walking;
