//! # bws-viewer: the unit's telemetry to Rerun
//!
//! [`service`] subscribes to the loop's samples and statistics and the supervisor's status and
//! events, and logs them to Rerun (headless `.rrd` recordings and/or a live viewer) on the
//! loop's own timeline, with the dashboard blueprint; it first records the loop's recent past
//! ([`backfill`]). It publishes nothing.

pub mod backfill;
pub mod service;
