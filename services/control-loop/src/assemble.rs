//! One place that assembles the loop from a configuration: the discrete controller
//! (designed, discretized at the loop's rate, checked for sampled-loop stability, realized
//! within the command limit) and the engine on the configured hardware: the simulated world
//! (`bws-sim`, behind this crate's default `sim` feature) or the I/O node link. The service,
//! its controller swaps and the offline reports (walking, falls) all build theirs here. A
//! real driver is one more arm of [`hardware`], a sibling of the simulator.

use crate::engine::{EngineConfig, LoopEngine};
use anyhow::{anyhow, Result};
use bws_config::Config;
use bws_hardware::Hardware;
#[cfg(feature = "sim")]
use bws_sim::{SimInputs, SimulatedSea};
use std::sync::Arc;

/// Builds the real-time controller the configuration asks for, at the loop's rate.
pub fn controller(
    cfg: &Config,
    kind: bws_config::ControllerKind,
    twodof: &bws_config::TwoDofConfig,
    pid: &bws_control::PidParams,
) -> Result<bws_control::DiscreteController> {
    let plant = cfg.plant.plant()?;
    let ctl = bws_config::build_controller(kind, twodof, pid, &plant)?;
    let lim = cfg.controller.u_max_v.min(cfg.limits.max_command_v);
    let d = ctl.discretize(cfg.loop_.dt_s(), cfg.controller.discretization)?;
    let a = bws_control::analysis::analyze_discrete_poles(
        &plant,
        &d,
        cfg.controller.computation_delay,
    )?;
    if let Some(p) = a
        .iter()
        .find(|&&p| !bws_control::tf::delta_is_stable(p, cfg.loop_.dt_s()))
    {
        return Err(anyhow!(
            "the sampled loop at {} Hz would be unstable (pole at delta = {p})",
            cfg.loop_.rate_hz
        ));
    }
    Ok(d.realize(-lim, lim)?)
}

/// The engine running the configured controller (`kind`) on the simulated SEA of `cfg`, and
/// the inputs (patient events, faults) the simulation takes.
#[cfg(feature = "sim")]
pub fn simulated(
    cfg: &Config,
    kind: bws_config::ControllerKind,
) -> Result<(LoopEngine<SimulatedSea>, Arc<SimInputs>)> {
    let inputs = Arc::new(SimInputs::default());
    let sea = SimulatedSea::from_config(cfg, inputs.clone())?;
    Ok((engine(cfg, kind, sea)?, inputs))
}

/// The engine running the configured controller (`kind`) on hardware `hw`.
pub fn engine<H: Hardware>(
    cfg: &Config,
    kind: bws_config::ControllerKind,
    hw: H,
) -> Result<LoopEngine<H>> {
    let ctl = controller(cfg, kind, &cfg.controller.twodof, &cfg.controller.pid)?;
    Ok(LoopEngine::new(
        hw,
        ctl,
        kind,
        EngineConfig::from_config(cfg)?,
    ))
}

/// The simulated world's inputs when the loop runs it in-process (`None` without the `sim`
/// feature: there is no world to feed).
#[cfg(feature = "sim")]
pub type World = Arc<SimInputs>;
/// The simulated world's inputs when the loop runs it in-process: none without the `sim`
/// feature.
#[cfg(not(feature = "sim"))]
pub type World = std::convert::Infallible;

/// The opened hardware: what the loop drives, the in-process world's inputs (simulated SEA),
/// the I/O node link (io_node).
pub struct Opened {
    /// The hardware the real-time thread reads and writes.
    pub hw: Box<dyn Hardware>,
    /// The simulated world's inputs, fed over Zenoh ([`subscribe_world`]).
    pub world: Option<World>,
    /// The I/O node link the Zenoh side feeds.
    pub link: Option<Arc<crate::io_node::IoLink>>,
}

/// The hardware `[hardware] kind` names, boxed: the in-process simulated SEA (with the inputs
/// its patient events and faults go to) or the I/O node link (with the link the Zenoh side
/// feeds).
pub fn hardware(cfg: &Config) -> Result<Opened> {
    Ok(match cfg.hardware.kind {
        #[cfg(feature = "sim")]
        bws_config::HardwareKind::Simulated => {
            let inputs = Arc::new(SimInputs::default());
            inputs.set(cfg.patient.mode);
            let sea = SimulatedSea::from_config(cfg, inputs.clone())?;
            Opened {
                hw: Box::new(sea),
                world: Some(inputs),
                link: None,
            }
        }
        #[cfg(not(feature = "sim"))]
        bws_config::HardwareKind::Simulated => {
            return Err(anyhow!(
                "hardware.kind = \"simulated\": this bws-control-loop was built without the \
                 simulated world (cargo feature `sim`); use \"io_node\" or rebuild with it"
            ))
        }
        bws_config::HardwareKind::IoNode => {
            let link = Arc::new(crate::io_node::IoLink::new(crate::io_node::new_session()));
            let hw = crate::io_node::IoNodeHardware::new(link.clone(), &cfg.io);
            Opened {
                hw: Box::new(hw),
                world: None,
                link: Some(link),
            }
        }
    })
}

/// Subscribes the in-process world's inputs (patient events, injected faults) on the unit's
/// keys; nothing without a world. The subscriptions live as long as the returned value.
pub async fn subscribe_world(
    session: &zenoh::Session,
    cfg: &Config,
    world: Option<World>,
) -> Result<Vec<zenoh::pubsub::Subscriber<()>>> {
    match world {
        #[cfg(feature = "sim")]
        Some(inputs) => Ok(bws_sim::subscribe::subscribe(
            session,
            &cfg.loop_.unit,
            cfg.patient,
            inputs,
            "control-loop",
        )
        .await?
        .into()),
        #[cfg(not(feature = "sim"))]
        Some(never) => match never {},
        None => {
            let _ = (session, cfg);
            Ok(vec![])
        }
    }
}

/// The session epoch of the offline supervisor.
pub const OFFLINE_EPOCH: u64 = 1;

/// The offline supervisor of the reports, for period `i` (time `i · dt`): a heartbeat carrying
/// `patient`, and the setpoint `target` ramped up over `ramp_s` with a raised cosine, as the
/// supervisor shapes it. Returns the setpoint sent.
pub fn offline_supervisor<H: Hardware>(
    e: &mut LoopEngine<H>,
    i: usize,
    dt: f64,
    target: f64,
    ramp_s: f64,
    patient: bws_messages::PatientSettings,
) -> f64 {
    let t = i as f64 * dt;
    let sp = if t < ramp_s {
        target * 0.5 * (1.0 - (std::f64::consts::PI * t / ramp_s).cos())
    } else {
        target
    };
    e.offer_heartbeat(OFFLINE_EPOCH, t);
    if e.patient() != Some(patient) {
        if let Err(why) = e.set_patient(patient) {
            tracing::warn!("offline supervisor: the loop refused the patient {patient:?}: {why}");
        }
    }
    e.offer_setpoint(bws_messages::Setpoint {
        version: bws_messages::PROTOCOL_VERSION,
        epoch: OFFLINE_EPOCH,
        seq: i as u64 + 1,
        force_n: sp,
    });
    sp
}
