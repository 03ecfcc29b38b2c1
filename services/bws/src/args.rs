//! Command-line arguments (raw form, before merging with the configuration).

use clap::{Args, Parser, Subcommand, ValueEnum};
use std::path::PathBuf;

/// Force control of an SEA body-weight-support unit: design, simulation, paper results.
#[derive(Debug, Parser)]
#[command(name = "bws", version, about, long_about = None)]
pub struct Cli {
    /// Configuration file (default: $BWS_CONFIG, else the built-in config/default.toml).
    #[arg(long, global = true, value_name = "FILE")]
    pub config: Option<PathBuf>,
    #[command(subcommand)]
    pub command: Subcmd,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Subcmd {
    /// Run the five-step 2-DOF design and print polynomials, controllers, poles and margins.
    Design(DesignArgs),
    /// Simulate the closed loop for one scenario and print its figures.
    Simulate(SimulateArgs),
    /// Run the paper's simulations with its printed parameters and compare with its tables.
    Reproduce(ReproduceArgs),
    /// Find the largest rho whose step response meets the given targets.
    Tune(TuneArgs),
    /// Identify the motor model G(s) from a recorded closed-loop excitation run (CSV).
    Identify(IdentifyArgs),
    /// Start the control loop, supervisor and viewer (simulated SEA) and run until Ctrl-C.
    Up(crate::launch::UpArgs),
    /// `up`, then a scripted therapist session, a summary table, and a clean stop.
    Demo(crate::demo::DemoArgs),
    /// `up`, then a seeded random schedule of sessions, patient events, faults and process
    /// kills, each outcome checked; memory, files and timing watched (an hour at the treadmill).
    Soak(crate::soak::SoakArgs),
    /// The therapist client: start, set 250N / 30%, ramp 50N/s, stop, estop, reset, status, watch.
    Ctl(crate::ctl::CtlArgs),
    /// The therapist's console: a web page for one unit (login, live status and force trace,
    /// the session's commands, the emergency stop).
    #[command(after_help = "Start it:\n  \
        echo 'a long passphrase' | bws console --hash-password   # a hash for the users file\n  \
        printf '[[user]]\\nname = \"t1\"\\nhash = \"<the hash>\"\\n' > users.toml\n  \
        bws console --users users.toml        # serves console.listen (127.0.0.1:8480)\n  \
        then open http://127.0.0.1:8480/ and log in as t1.\n\n\
        HTTPS with [console.tls] cert/key; with zenoh.security on the console logs in to Zenoh \
        as console.zenoh_user. Details: docs/operating.md, \"The therapist's console\".")]
    Console(crate::console::ConsoleArgs),
    /// A clinic's fleet (config/fleet.toml): generate the router's rules (acl), start every
    /// unit behind one router (up), watch them all from a station (status).
    Fleet(crate::fleet::FleetArgs),
    /// A Zenoh router for client mode (multi-host), enforcing [zenoh.security].
    Router(crate::router::RouterArgs),
}

/// `bws identify`.
#[derive(Debug, Clone, Args)]
pub struct IdentifyArgs {
    /// The run's samples: a CSV with the columns t_s,r_n,y_n,u_v (as `bws ctl identify` and
    /// `bws simulate --csv` write, or any record of the command and the measured force: steps,
    /// a PRBS or a sweep on the command or the reference, under any controller). The winch,
    /// gear and spring are taken from [plant] (--config), and its motor is the first start.
    #[arg(
        long,
        value_name = "FILE",
        required_unless_present = "rrd",
        conflicts_with = "rrd"
    )]
    pub csv: Option<PathBuf>,
    /// Or a bws-viewer recording: the loop samples in it (with --from-s/--to-s, a window of
    /// loop time; `bws ctl identify` prints the experiment's).
    #[arg(long, value_name = "FILE.rrd")]
    pub rrd: Option<PathBuf>,
    /// Start of the window in the recording, loop time, s.
    #[arg(long, requires = "rrd")]
    pub from_s: Option<f64>,
    /// End of the window in the recording, loop time, s.
    #[arg(long, requires = "rrd")]
    pub to_s: Option<f64>,
    /// Order of G(s).
    #[arg(long, default_value_t = 2)]
    pub order: usize,
    /// The estimator: output error (any informative record, any controller) or refined
    /// instrumental variables (bws's own experiment: needs the controller that ran, from the
    /// configuration, and the loop's sample time).
    #[arg(long, value_enum, default_value_t = IdentMethod::Oe)]
    pub method: IdentMethod,
    /// Write the configuration with the identified [plant] to FILE.
    #[arg(long, value_name = "FILE")]
    pub write_config: Option<PathBuf>,
    /// Draw the measured and model force on the held-out part and the Bode magnitude of
    /// the identified G(s).
    #[arg(long, value_name = "FILE.png")]
    pub plot: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// `bws identify --method`.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum IdentMethod {
    /// Output error (prediction error with the output-error model), Levenberg-Marquardt.
    Oe,
    /// Refined instrumental variables with closed-loop instruments.
    Riv,
}

/// Discretization for `design`.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum DiscArg {
    /// Bilinear transform.
    Tustin,
    /// Zero-order-hold equivalent.
    Zoh,
}

/// Simulation mode for `simulate`.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum SimDiscArg {
    /// Exact continuous-time loop (linear).
    Continuous,
    /// Sampled loop, Tustin controller.
    Tustin,
    /// Sampled loop, ZOH controller.
    Zoh,
}

/// Reference scenario.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum ScenarioArg {
    /// Step of --amplitude from --offset at t = 0.
    Step,
    /// --offset + --amplitude sin(2 pi --frequency t).
    Sine,
    /// Linear chirp --f0 to --f1 over --sweep seconds.
    Chirp,
    /// Step with Gaussian input disturbance and measurement noise.
    Noise,
    /// Constant setpoint --offset (pair with --sigma-d to study disturbance rejection).
    Constant,
}

/// 2-DOF weights; unset ones come from the configuration.
#[derive(Debug, Clone, Args)]
pub struct WeightArgs {
    /// Weight on the control effort (rho > 0).
    #[arg(long)]
    pub rho: Option<f64>,
    /// Weight on the disturbance (lambda > 0).
    #[arg(long)]
    pub lambda: Option<f64>,
    /// Weight on the noise (kappa, the paper's k, > 0).
    #[arg(long, alias = "k")]
    pub kappa: Option<f64>,
}

/// PID gains; unset ones come from the configuration.
#[derive(Debug, Clone, Args)]
pub struct PidArgs {
    /// Proportional gain, V/N.
    #[arg(long)]
    pub kp: Option<f64>,
    /// Integral gain, V/(N s).
    #[arg(long)]
    pub ki: Option<f64>,
    /// Derivative gain, V s/N.
    #[arg(long)]
    pub kd: Option<f64>,
    /// Derivative filter bandwidth N, rad/s.
    #[arg(long = "n")]
    pub n: Option<f64>,
}

/// `bws design`.
#[derive(Debug, Clone, Args)]
#[command(allow_negative_numbers = true)]
pub struct DesignArgs {
    #[command(flatten)]
    pub weights: WeightArgs,
    /// Sample time of the discrete controller, s.
    #[arg(long)]
    pub dt: Option<f64>,
    /// Discretization of the controller.
    #[arg(long, value_enum)]
    pub discretization: Option<DiscArg>,
    /// Tustin prewarp frequency, Hz.
    #[arg(long)]
    pub prewarp_hz: Option<f64>,
    /// Analyse the sampled loop with a one-sample computation delay.
    #[arg(long)]
    pub delay: bool,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// `bws simulate`.
#[derive(Debug, Clone, Args)]
#[command(allow_negative_numbers = true)]
pub struct SimulateArgs {
    /// Controller: twodof or pid (default: the configuration's controller.kind).
    #[arg(long)]
    pub controller: Option<bws_messages::ControllerKind>,
    #[command(flatten)]
    pub weights: WeightArgs,
    #[command(flatten)]
    pub pid: PidArgs,
    /// Reference scenario.
    #[arg(long, value_enum, default_value = "step")]
    pub scenario: ScenarioArg,
    /// Step size or signal amplitude, N (default: simulation.step_n).
    #[arg(long)]
    pub amplitude: Option<f64>,
    /// Initial or mean force, N.
    #[arg(long, default_value_t = 0.0)]
    pub offset: f64,
    /// Sine frequency, Hz (default: simulation.sine_hz).
    #[arg(long)]
    pub frequency: Option<f64>,
    /// Chirp start frequency, Hz.
    #[arg(long)]
    pub f0: Option<f64>,
    /// Chirp end frequency, Hz.
    #[arg(long)]
    pub f1: Option<f64>,
    /// Chirp sweep time, s.
    #[arg(long)]
    pub sweep: Option<f64>,
    /// Record length, s (default: simulation.duration_s; chirp: its sweep time).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Time step, s (default: controller.dt_s).
    #[arg(long)]
    pub dt: Option<f64>,
    /// Simulation mode.
    #[arg(long, value_enum, default_value = "tustin")]
    pub discretization: SimDiscArg,
    /// Symmetric command limit, V (default: none, as in the paper's simulations).
    #[arg(long)]
    pub u_max: Option<f64>,
    /// Input disturbance sigma, V (noise scenario default: simulation.sigma_d_v).
    #[arg(long)]
    pub sigma_d: Option<f64>,
    /// Measurement noise sigma, N (noise scenario default: simulation.sigma_n_n).
    #[arg(long)]
    pub sigma_n: Option<f64>,
    /// Noise seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// One-sample computation delay.
    #[arg(long)]
    pub delay: bool,
    /// Write the trace as CSV (t_s, r_n, y_n, u_v).
    #[arg(long, value_name = "FILE")]
    pub csv: Option<PathBuf>,
    /// Draw reference, force and command to a PNG.
    #[arg(long, value_name = "FILE.png")]
    pub plot: Option<PathBuf>,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// `bws reproduce`.
#[derive(Debug, Clone, Args)]
pub struct ReproduceArgs {
    /// Paper parameter file (default: the built-in config/paper.toml).
    #[arg(long, value_name = "FILE")]
    pub paper: Option<PathBuf>,
    /// Also write one PNG per simulation into this folder.
    #[arg(long, value_name = "DIR")]
    pub plots: Option<PathBuf>,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// `bws tune`.
#[derive(Debug, Clone, Args)]
#[command(allow_negative_numbers = true)]
pub struct TuneArgs {
    /// Controller to tune: twodof (only the 2-DOF has a one-parameter tracking response).
    #[arg(long, default_value = "twodof")]
    pub controller: bws_messages::ControllerKind,
    /// Longest acceptable time from the step to 90 %, s.
    #[arg(long)]
    pub target_time_to_90: f64,
    /// Largest acceptable overshoot, %.
    #[arg(long)]
    pub target_overshoot_pct: Option<f64>,
    /// Largest acceptable |u| on the step, V.
    #[arg(long)]
    pub max_u: Option<f64>,
    /// Step size the targets refer to, N (default: simulation.step_n).
    #[arg(long)]
    pub step: Option<f64>,
    /// Disturbance weight kept for the result (default: configuration).
    #[arg(long)]
    pub lambda: Option<f64>,
    /// Noise weight kept for the result (default: configuration).
    #[arg(long, alias = "k")]
    pub kappa: Option<f64>,
    /// Sample time of the verifying discrete simulation, s.
    #[arg(long)]
    pub dt: Option<f64>,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}
