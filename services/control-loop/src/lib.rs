//! # bws-control-loop: the service that closes the force loop
//!
//! A dedicated OS thread ([`runner`]) runs the controller at a fixed rate against a
//! [`bws_hardware::Hardware`] (default: the simulated world of `bws-sim`, behind the `sim`
//! feature; or the I/O node link, [`io_node`]); the async side ([`bus`]) publishes samples and
//! statistics over Zenoh and feeds setpoints, heartbeats and controller changes back through
//! lock-free queues and atomics. [`engine`] is the per-period logic with the hard limits, in
//! one file per concern; [`assemble`] builds it from a configuration; [`timing`] holds the
//! lock-free statistics; [`history`] the recent samples a starting viewer asks for. [`service::run`] is the service, [`bench`] its benchmark, and
//! [`reports`] the offline walking and fall figures.

pub mod assemble;
pub mod bench;
pub mod bus;
pub mod engine;
pub mod history;
pub mod io_node;
#[cfg(feature = "sim")]
pub mod reports;
pub mod runner;
pub mod service;
pub mod timing;
