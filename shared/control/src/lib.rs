//! # bws-control: the control core of the bws body-weight-support unit
//!
//! Pure control mathematics for the series-elastic cable actuator: no I/O, no clock, no
//! threads, no async runtime. Services (`services/`) call it to design controllers at start-up
//! and run [`DiscreteController::step`] in their real-time loops; the `bws` command line uses
//! it for design, simulation and the paper's results.
//!
//! | module | what it is for |
//! |---|---|
//! | [`poly`] | real polynomials, arithmetic, roots |
//! | [`spectral`] | spectral factorization `f = g(-s) g(s)` |
//! | [`tf`] | transfer functions and state space, exact ZOH |
//! | [`plant`] | the SEA plant `P(s)` from its physical parameters |
//! | [`motor`] | the motor-angle model `G(s)/s` stepped per sample without allocation |
//! | [`twodof`] | the paper's five-step 2-DOF design |
//! | [`pid`] | the PID baseline |
//! | [`controller`] | two-input controllers, discretization, the real-time realization with anti-windup |
//! | [`analysis`] | closed-loop poles, margins, peak sensitivity |
//! | [`signals`], [`noise`], [`sim`], [`metrics`] | simulation of the loop and its figures |
//! | [`tune`] | choosing `rho` for step-response targets |
//! | [`ident`] | the motor model `G(s)` from a closed-loop excitation run (instrumental variables) |
//!
//! Units: force in N, command in V, time in s, frequency in rad/s unless a name says `_hz`.

pub mod analysis;
pub mod controller;
pub mod error;
pub mod ident;
pub mod metrics;
pub mod motor;
pub mod noise;
pub mod pid;
pub mod plant;
pub mod poly;
pub mod signals;
pub mod sim;
pub mod spectral;
pub mod tf;
pub mod tune;
pub mod twodof;

pub use controller::{
    ControllerOutput, ControllerState, DiscreteController, DiscreteTf, Discretization,
    LinearController, MAX_CONTROLLER_ORDER,
};
pub use error::{ControlError, Result};
pub use motor::MotorModel;
pub use pid::PidParams;
pub use plant::SeaParams;
pub use poly::{Poly, C64};
pub use signals::Reference;
pub use sim::{simulate, simulate_into, SimMode, SimSpec, SimTrace};
pub use tf::{StateSpace, TransferFunction};
pub use twodof::{design, TwoDofDesign, Weights};
