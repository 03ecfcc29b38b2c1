//! The simulated world's inputs over Zenoh: patient events (`bws/<unit>/sim/patient`) and
//! injected faults (`bws/<unit>/sim/fault`), decoded and queued into [`SimInputs`]. The
//! control loop's in-process simulation and `bws-sea-node` subscribe the same way.

use crate::patient::PatientEvent;
use crate::sea::{FaultSpec, SimInputs};
use bws_messages::{keys, PatientCommand, SimFault};
use std::sync::Arc;

/// Subscribes to the unit's patient events and fault injections, queued into `sim`. `who`
/// names the service in logs.
pub async fn subscribe(
    session: &zenoh::Session,
    unit: &str,
    patient_cfg: bws_config::PatientConfig,
    sim: Arc<SimInputs>,
    who: &'static str,
) -> Result<[zenoh::pubsub::Subscriber<()>; 2], bws_bus::BusError> {
    let patient = sim.clone();
    let patient_sub = bws_bus::subscribe(
        session,
        keys::patient(unit),
        move |m: Result<PatientCommand, _>| match m
            .and_then(|p| PatientEvent::from_message(&p, &patient_cfg))
        {
            Ok(e) => match patient.event(e) {
                Ok(()) => tracing::info!("{who}: simulated patient: {e:?}"),
                Err(_) => tracing::warn!("{who}: patient event dropped: 16 already queued"),
            },
            Err(e) => tracing::warn!("{who}: ignored patient command: {e}"),
        },
    )
    .await?;
    let fault_sub = bws_bus::subscribe(
        session,
        keys::sim_fault(unit),
        move |m: Result<SimFault, _>| match m.and_then(|f| FaultSpec::from_message(&f)) {
            Ok(f) => match sim.inject(f) {
                Ok(()) => tracing::info!(
                    "{who}: simulated fault injected: {:?} magnitude {} after {} s for {} s",
                    f.kind,
                    f.magnitude,
                    f.delay_s,
                    f.duration_s
                ),
                Err(e) => tracing::warn!("{who}: simulated fault {:?} not injected: {e}", f.kind),
            },
            Err(e) => tracing::warn!("{who}: ignored simulated fault: {e}"),
        },
    )
    .await?;
    Ok([patient_sub, fault_sub])
}
