//! # bws-sea-node: the simulated world as its own device
//!
//! [`service`] runs the simulated SEA and patient of `bws-sim` behind the I/O node protocol
//! (`bws_messages::io`): a physics thread on its own clock, the node's `CommandGate` (hold
//! time, watchdog, clamp, fresh-command rule), readings out, patient events and faults in. It
//! depends on the world and the hardware interface only, never on the control loop.

pub mod service;
