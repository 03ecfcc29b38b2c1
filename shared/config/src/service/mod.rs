//! The service sections of the configuration, one file per section group: [`loop_`] (`[loop]`,
//! `[limits]`, `[hardware]`, `[io]`, `[fall]`), [`world`] (`[sea]`, `[patient]`), [`zenoh`]
//! (`[zenoh]`, `[zenoh.security]`), [`supervisor`], [`viewer`] and [`console`]. Each has its form as
//! written (`Raw*`), its validated form and the validation naming the key.

pub mod console;
pub mod loop_;
pub mod supervisor;
pub mod viewer;
pub mod world;
pub mod zenoh;

pub use console::*;
pub use loop_::*;
pub use supervisor::*;
pub use viewer::*;
pub use world::*;
pub use zenoh::*;

use crate::{invalid, ConfigError};

/// The bws services, for their Zenoh endpoints and identities.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Service {
    /// The control loop.
    ControlLoop,
    /// The supervisor.
    Supervisor,
    /// The viewer.
    Viewer,
    /// The I/O node (`bws-sea-node`, or a unit's firmware).
    IoNode,
}

impl Service {
    /// The role name: the user name it logs in with and its certificate's common name.
    pub fn name(self) -> &'static str {
        match self {
            Service::ControlLoop => "control-loop",
            Service::Supervisor => "supervisor",
            Service::Viewer => "viewer",
            Service::IoNode => "io-node",
        }
    }
}

/// `Ok` when `ok` holds, else the error naming `key`, its value and the rule it breaks.
pub(crate) fn require(
    ok: bool,
    key: &str,
    value: impl std::fmt::Display,
    rule: &str,
) -> Result<(), ConfigError> {
    if ok {
        Ok(())
    } else {
        Err(invalid(key, value, rule))
    }
}

/// Checks a Zenoh endpoint's form (`proto/host:port`).
pub fn check_endpoint(key: &str, ep: &str) -> Result<(), ConfigError> {
    let ok = ep.split_once('/').is_some_and(|(proto, addr)| {
        !proto.is_empty()
            && addr
                .rsplit_once(':')
                .is_some_and(|(h, p)| !h.is_empty() && p.parse::<u16>().is_ok())
    });
    if ok {
        Ok(())
    } else {
        Err(invalid(key, ep, "must look like tcp/127.0.0.1:7447"))
    }
}
