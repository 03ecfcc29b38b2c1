//! One place that builds the loop from a configuration: the discrete controller (designed,
//! discretized at the loop's rate, checked for sampled-loop stability, realized within the
//! command limit) and the engine on the configured hardware (the simulated SEA or an I/O node). The service, its controller swaps and
//! the offline reports (walking, falls) all build theirs here.

use crate::engine::{EngineConfig, LoopEngine};
use crate::hardware::Hardware;
use crate::sim_sea::{SimInputs, SimulatedSea};
use anyhow::{anyhow, Result};
use bws_config::Config;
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

/// Opened hardware: the boxed hardware, the simulation's inputs (in-process simulated SEA) and
/// the I/O node link (io_node).
pub type Opened = (
    Box<dyn Hardware>,
    Option<Arc<SimInputs>>,
    Option<Arc<crate::io_node::IoLink>>,
);

/// The hardware `[hardware] kind` names, boxed: the in-process simulated SEA (with the inputs
/// its patient events and faults go to) or the I/O node link (with the link the Zenoh side
/// feeds).
pub fn hardware(cfg: &Config) -> Result<Opened> {
    Ok(match cfg.hardware.kind {
        bws_config::HardwareKind::Simulated => {
            let inputs = Arc::new(SimInputs::default());
            inputs.set(cfg.patient.mode);
            let sea = SimulatedSea::from_config(cfg, inputs.clone())?;
            (Box::new(sea), Some(inputs), None)
        }
        bws_config::HardwareKind::IoNode => {
            let link = Arc::new(crate::io_node::IoLink::new(crate::io_node::new_session()));
            let hw = crate::io_node::IoNodeHardware::new(link.clone(), &cfg.io);
            (Box::new(hw), None, Some(link))
        }
    })
}

/// The session epoch of the offline supervisor.
pub const OFFLINE_EPOCH: u64 = 1;

/// The offline supervisor of the reports, for period `i` (time `i · dt`): a heartbeat, and the
/// setpoint `target` ramped up over `ramp_s` with a raised cosine, as the supervisor shapes it.
/// Returns the setpoint sent.
pub fn offline_supervisor<H: Hardware>(
    e: &mut LoopEngine<H>,
    i: usize,
    dt: f64,
    target: f64,
    ramp_s: f64,
) -> f64 {
    let t = i as f64 * dt;
    let sp = if t < ramp_s {
        target * 0.5 * (1.0 - (std::f64::consts::PI * t / ramp_s).cos())
    } else {
        target
    };
    e.offer_heartbeat(OFFLINE_EPOCH, t);
    e.offer_setpoint(bws_messages::Setpoint {
        version: bws_messages::PROTOCOL_VERSION,
        epoch: OFFLINE_EPOCH,
        seq: i as u64 + 1,
        force_n: sp,
    });
    sp
}
