//! The session state machine, the safety limits and the monitors: pure logic, time passed in.
//!
//! | state \ command | set_support | set_ramp | set_patient | start | stop | estop | reset | set_controller | start_profile | stop_profile | lower | resume | status |
//! |---|---|---|---|---|---|---|---|---|---|---|---|---|---|
//! | Idle | store target | yes | yes | → Pretensioning (refused while an excitation runs) | refused | → EmergencyStop | refused | forwarded to loop | excitation only, at the held pretension (stays) | stays | refused | refused | yes |
//! | Pretensioning | store target | yes | refused | refused | → Unloading | → EmergencyStop | refused | refused | refused | refused | refused | refused | yes |
//! | Ramping | retarget | yes | refused | refused | → Unloading | → EmergencyStop | refused | refused | refused | refused | refused | refused | yes |
//! | Supporting | → Ramping (refused while a profile runs) | yes | refused | refused | → Unloading | → EmergencyStop | refused | refused | yes (stays) | → Ramping if one runs | refused | refused | yes |
//! | Unloading | refused | yes | refused | refused | yes (no-op) | → EmergencyStop | refused | refused | refused | refused | refused | refused | yes |
//! | Fault | refused | yes | refused | refused | refused | → EmergencyStop | → Supporting / Idle | refused | refused | refused | refused | refused | yes |
//! | EmergencyStop | refused | yes | refused | refused | refused | yes (again) | → Supporting / Idle | refused | refused | refused | refused | refused | yes |
//! | FallArrested | refused | yes | refused | refused | → Idle (once lowered) | → EmergencyStop | refused (lower or resume) | refused | refused | refused | forwarded to loop (stays) | → Ramping (patient standing) | yes |
//!
//! A profile (sine or chirp, [`crate::profile`]) runs on the setpoint around the target while
//! Supporting; it ends by itself (an event says so), by stop_profile (the setpoint glides back
//! to the target), or by leaving Supporting (stop unloads from where the setpoint is; a fault
//! or emergency stop freezes it there). An identification excitation (multisine) runs the same
//! way around the support target while Supporting, or in Idle around the pretension the loop
//! holds after a session (the cable taut: its trough stays above `min_pretension_n`); it is
//! held to `max_excitation_n` and `max_rate_n_per_s` instead of the acceleration limit, and it
//! hands the shaper no rate when it ends (the setpoint glides back from rest, within the
//! excitation's amplitude of the operating point). While one runs in Idle the tracking monitor
//! is on as it is while supporting, and start is refused until it ends.
//!
//! Automatic transitions: Pretensioning → Ramping (or Supporting when the target is the
//! pretension) when the shaped setpoint reaches the pretension; Ramping → Supporting at the
//! target; Unloading → Idle at the pretension; any state but EmergencyStop → Fault when a
//! monitor trips. In Fault the setpoint is frozen where it was (the patient is held, not
//! released) until a therapist reset; a reset resumes from the held setpoint (Fault) or from
//! the measured force (EmergencyStop, where the motor was stopped), so nothing jumps.
//!
//! Start-up: the first loop sample is adopted. A loop at rest is taken over in Idle with the
//! setpoint where the loop is; a loop that carries load (the supervisor restarted while a
//! patient hangs in the harness) is held at that force in Fault until a therapist reset.
//! Nothing is published to the loop before that first sample.
//!
//! Falls: a loop sample flagged `FALL` moves any state but EmergencyStop to FallArrested: the
//! loop has caught the patient and holds them; the setpoint is frozen, and the supervisor's
//! monitors only record what they see (the loop keeps holding). `lower` (at most
//! `max_lower_rate_m_per_s`) has the loop lower the patient to the floor; `resume` is taken
//! once the loop's harness estimate is back within `resume_height_m` of where the session
//! started and the force within `max_support_n` (the patient stands again): the loop resets
//! to force control at the measured force and the session ramps from there to its target.
//! `stop` ends the session once the patient is lowered (the cable carries no more than the
//! pretension): the loop resets to force control at the measured force, the supervisor is Idle.
//!
//! Monitors: tracking error above `max_tracking_error_n` for longer than
//! `max_tracking_error_s` (in the ramping and supporting states); force outside
//! `[force_band_min_n, force_band_max_n]` while ramping or supporting; telemetry silent past
//! `telemetry_timeout_ms` (once telemetry has been seen); loop overruns above
//! `max_overruns_per_s` averaged over [`OVERRUN_WINDOW_S`]; the loop's own fault flags.

use crate::api::{reject, Command, Rejection};
use crate::profile::Profile;
use crate::shaper::{Shaper, ShaperLimits};
use bws_config::SupervisorConfig;
use bws_messages::{
    flags, ControllerRequest, LoopStats, Sample, SessionState, Status, PROTOCOL_VERSION,
};

/// The overrun rate is averaged over this window, s: a non-real-time host misses bursts of
/// deadlines (while other processes start, say) that say nothing about the loop keeping up.
pub const OVERRUN_WINDOW_S: f64 = 5.0;
/// Shortest span the rate is computed over, s.
pub const OVERRUN_MIN_SPAN_S: f64 = 1.0;

/// Standard gravity, m/s².
pub const G: f64 = 9.806_65;
/// Accepted patient masses, kg.
pub const MASS_RANGE_KG: (f64, f64) = (10.0, 300.0);

/// What the shell must do besides replying.
#[derive(Debug, Clone, PartialEq)]
pub enum Effect {
    /// Nothing.
    None,
    /// Tell the loop to stop the motor.
    EStop,
    /// Tell the loop to clear its latched faults.
    Reset,
    /// Tell the loop to lower the caught patient at this rate, m/s.
    Lower(f64),
    /// Forward a controller change to the loop and relay its answer.
    Controller(ControllerRequest),
}

/// A state change, for the event stream.
#[derive(Debug, Clone, PartialEq)]
pub struct Transition {
    /// Before.
    pub from: SessionState,
    /// After.
    pub to: SessionState,
    /// Why, in words.
    pub why: String,
    /// True when a monitor caused it.
    pub fault: bool,
}

/// The supervisor's logic.
#[derive(Debug, Clone)]
pub struct Supervisor {
    cfg: SupervisorConfig,
    unit: String,
    state: SessionState,
    target_n: f64,
    shaper: Shaper,
    /// The shaper's limits (the rate changes with `set_ramp`).
    ramp: ShaperLimits,
    mass_kg: f64,
    fault: Option<String>,
    force_n: Option<f64>,
    last_telemetry_s: Option<f64>,
    error_since_s: Option<f64>,
    loop_flags: u32,
    /// (loop time, overrun count) of recent statistics, for the windowed overrun rate.
    overruns: std::collections::VecDeque<(f64, u64)>,
    controller: Option<bws_messages::ControllerKind>,
    transitions: Vec<Transition>,
    /// Running profile.
    profile: Option<Running>,
    /// This supervisor's session epoch (stamped on everything it sends the loop).
    epoch: u64,
    /// Consecutive loop statistics that named another epoch.
    foreign_stats: u32,
    /// When a reset was sent to the loop (command time), until a sample shows it applied.
    reset_sent_s: Option<f64>,
    /// The loop's current wait for a first setpoint has been taken over already (later
    /// samples of the same wait, still on their way, change nothing).
    awaiting_adopted: bool,
    /// The loop's harness estimate in its last sample, m.
    harness_est_m: Option<f64>,
}

/// A profile that runs.
#[derive(Debug, Clone, Copy)]
struct Running {
    p: Profile,
    /// Elapsed time, s.
    t: f64,
    /// The operating point it runs around, N.
    centre_n: f64,
}

/// How long after a reset the loop's samples may still carry the faults it cleared (they were
/// on their way), s. A fault still flagged after that is a fault again.
pub const RESET_GRACE_S: f64 = 0.5;

/// Consecutive loop statistics (about 1 Hz) naming another supervisor's epoch before this
/// one faults: a takeover takes one heartbeat timeout, so two reports are transitional.
pub const FOREIGN_EPOCH_REPORTS: u32 = 3;

impl Supervisor {
    /// A supervisor in Idle with setpoint 0.
    pub fn new(cfg: SupervisorConfig, unit: &str, mass_kg: f64) -> Self {
        let shaper = Shaper::new(0.0);
        let limits = ShaperLimits {
            max_rate: cfg.default_rate_n_per_s,
            accel: cfg.accel_n_per_s2,
        };
        Supervisor {
            target_n: cfg.pretension_n,
            cfg,
            unit: unit.to_string(),
            state: SessionState::Idle,
            shaper,
            ramp: limits,
            mass_kg,
            fault: None,
            force_n: None,
            last_telemetry_s: None,
            error_since_s: None,
            loop_flags: 0,
            overruns: std::collections::VecDeque::new(),
            controller: None,
            transitions: Vec::new(),
            profile: None,
            epoch: 1,
            foreign_stats: 0,
            reset_sent_s: None,
            awaiting_adopted: false,
            harness_est_m: None,
        }
    }

    /// Sets this supervisor's session epoch (non-zero; drawn once at start).
    pub fn set_epoch(&mut self, epoch: u64) {
        self.epoch = epoch.max(1);
    }

    /// This supervisor's session epoch.
    pub fn epoch(&self) -> u64 {
        self.epoch
    }

    /// Current state.
    pub fn state(&self) -> SessionState {
        self.state
    }

    /// Current shaped setpoint, N.
    pub fn setpoint_n(&self) -> f64 {
        self.shaper.value_n
    }

    /// Support target, N.
    pub fn target_n(&self) -> f64 {
        self.target_n
    }

    /// Takes the transitions since the last call.
    pub fn drain_transitions(&mut self) -> Vec<Transition> {
        std::mem::take(&mut self.transitions)
    }

    /// Ends a running profile, handing its current value and rate to the shaper (an
    /// excitation hands no rate: [`Profile::handoff_rate`]); the shaper's target is the
    /// profile's operating point.
    fn end_profile(&mut self) {
        if let Some(r) = self.profile.take() {
            self.shaper.reset_to(r.centre_n + r.p.value(r.t));
            self.shaper.rate_n_per_s = r.p.handoff_rate(r.t);
            self.shaper.target_n = r.centre_n;
        }
    }

    fn go(&mut self, to: SessionState, why: impl Into<String>, fault: bool) {
        if to != SessionState::Supporting {
            self.end_profile();
        }
        if self.state != to {
            self.transitions.push(Transition {
                from: self.state,
                to,
                why: why.into(),
                fault,
            });
            self.state = to;
        }
    }

    fn trip(&mut self, cause: String) {
        let fall_cause_only = self.fault.as_deref().is_none_or(|f| f.starts_with("fall:"));
        if self.state == SessionState::FallArrested && fall_cause_only {
            // The loop holds the caught patient: the state stays, the therapist sees the first
            // monitor that tripped since (once: a silence's cause changes with every tick).
            self.transitions.push(Transition {
                from: self.state,
                to: self.state,
                why: cause.clone(),
                fault: true,
            });
            self.fault = Some(cause);
            return;
        }
        if matches!(
            self.state,
            SessionState::Fault | SessionState::EmergencyStop | SessionState::FallArrested
        ) {
            return;
        }
        self.end_profile();
        self.shaper.freeze();
        self.fault = Some(cause.clone());
        self.go(SessionState::Fault, cause, true);
    }

    /// Status for replies and the status stream.
    pub fn status(&self) -> Status {
        Status {
            version: PROTOCOL_VERSION,
            unit: self.unit.clone(),
            state: self.state,
            target_n: self.target_n,
            setpoint_n: self.shaper.value_n,
            force_n: self.force_n,
            rate_n_per_s: self.ramp.max_rate,
            patient_mass_kg: self.mass_kg,
            fault: self.fault.clone(),
            controller: self.controller,
            loop_flags: self.loop_flags,
            profile: self.profile.as_ref().map(|r| r.p.describe()),
        }
    }

    fn invalid(&self, cmd: &Command, why: &str) -> Rejection {
        reject(
            bws_messages::Reason::InvalidState,
            format!(
                "{} is not allowed in state {:?}: {why}",
                cmd.name(),
                self.state
            ),
        )
    }

    fn check_support(&self, f: f64) -> Result<f64, Rejection> {
        let c = &self.cfg;
        if f > c.max_support_n {
            return Err(reject(
                bws_messages::Reason::LimitExceeded,
                format!(
                    "support {f:.1} N exceeds max_support_n = {} N",
                    c.max_support_n
                ),
            ));
        }
        if f < c.pretension_n {
            return Err(reject(
                bws_messages::Reason::LimitExceeded,
                format!(
                    "support {f:.1} N is below pretension_n = {} N (the cable must stay taut)",
                    c.pretension_n
                ),
            ));
        }
        let pct = 100.0 * f / (self.mass_kg * G);
        if pct > c.max_support_pct_bw {
            return Err(reject(
                bws_messages::Reason::LimitExceeded,
                format!(
                    "support {f:.1} N is {pct:.1} % of the {} kg patient's weight, above \
                     max_support_pct_bw = {} %",
                    self.mass_kg, c.max_support_pct_bw
                ),
            ));
        }
        Ok(f)
    }

    /// Handles one command at time `now_s`: the reply text or a rejection, and an effect.
    pub fn command(&mut self, cmd: &Command, now_s: f64) -> (Result<String, Rejection>, Effect) {
        use SessionState::*;
        let s = self.state;
        let r = match cmd {
            Command::Status => Ok("status".to_string()),
            Command::EStop => {
                self.end_profile();
                self.shaper.freeze();
                self.go(EmergencyStop, "emergency stop by the therapist", false);
                return (
                    Ok(
                        "emergency stop: motor stopped, the winch holds the cable; reset to resume"
                            .into(),
                    ),
                    Effect::EStop,
                );
            }
            Command::SetRamp(r) => {
                if !(*r > 0.0) {
                    Err(reject(
                        bws_messages::Reason::LimitExceeded,
                        format!("rate {r} N/s must be > 0"),
                    ))
                } else if *r > self.cfg.max_rate_n_per_s {
                    Err(reject(
                        bws_messages::Reason::LimitExceeded,
                        format!(
                            "rate {r} N/s exceeds max_rate_n_per_s = {} N/s",
                            self.cfg.max_rate_n_per_s
                        ),
                    ))
                } else {
                    self.ramp.max_rate = *r;
                    Ok(format!("setpoint rate {r} N/s"))
                }
            }
            Command::SetSupportN(_) | Command::SetSupportPct(_) if self.profile.is_some() => {
                Err(self.invalid(cmd, "a profile is running: stop_profile first"))
            }
            Command::StartProfile(p) => {
                let idle_excitation = s == Idle && p.is_excitation();
                if self.profile.is_some() {
                    Err(self.invalid(cmd, "a profile is running: one at a time"))
                } else if s != Supporting && !idle_excitation {
                    Err(self.invalid(
                        cmd,
                        "profiles run while supporting (an identification excitation also in \
                         idle, at the pretension)",
                    ))
                } else {
                    // Supporting: around the target; idle: around what the loop holds.
                    let centre = if s == Supporting {
                        self.target_n
                    } else {
                        self.shaper.value_n
                    };
                    self.check_profile(p, centre).map(|()| {
                        self.profile = Some(Running {
                            p: *p,
                            t: 0.0,
                            centre_n: centre,
                        });
                        format!("{} around {centre:.1} N", p.describe())
                    })
                }
            }
            Command::StopProfile => {
                if self.profile.is_none() {
                    Err(self.invalid(cmd, "no profile is running"))
                } else {
                    self.end_profile();
                    if s == Supporting {
                        self.go(Ramping, "profile stopped: back to the target", false);
                    }
                    Ok("profile stopped".into())
                }
            }
            // In idle a running profile is always an excitation.
            Command::Start if s == Idle && self.profile.is_some() => Err(self.invalid(
                cmd,
                "an identification excitation is running: stop_profile first",
            )),
            Command::SetSupportN(_) | Command::SetSupportPct(_) => {
                if !matches!(s, Idle | Pretensioning | Ramping | Supporting) {
                    Err(self.invalid(cmd, "set the support while idle or supporting"))
                } else {
                    let f = match cmd {
                        Command::SetSupportPct(p) => {
                            if !(*p > 0.0) {
                                Err(reject(
                                    bws_messages::Reason::LimitExceeded,
                                    format!("support {p} % must be > 0"),
                                ))
                            } else if *p > self.cfg.max_support_pct_bw {
                                Err(reject(
                                    bws_messages::Reason::LimitExceeded,
                                    format!(
                                        "support {p} % of body weight exceeds \
                                     max_support_pct_bw = {} %",
                                        self.cfg.max_support_pct_bw
                                    ),
                                ))
                            } else {
                                Ok(p / 100.0 * self.mass_kg * G)
                            }
                        }
                        Command::SetSupportN(f) => Ok(*f),
                        _ => Ok(0.0),
                    };
                    match f.and_then(|f| self.check_support(f)) {
                        Err(e) => Err(e),
                        Ok(f) => {
                            self.target_n = f;
                            match s {
                                Supporting => {
                                    self.shaper.target_n = f;
                                    self.go(Ramping, format!("new support target {f:.1} N"), false);
                                }
                                Ramping => self.shaper.target_n = f,
                                _ => {}
                            }
                            Ok(format!(
                                "support target {f:.1} N ({:.1} % of body weight)",
                                100.0 * f / (self.mass_kg * G)
                            ))
                        }
                    }
                }
            }
            Command::SetPatient(m) => {
                if s != Idle {
                    Err(self.invalid(cmd, "the patient is set between sessions"))
                } else if !(*m >= MASS_RANGE_KG.0 && *m <= MASS_RANGE_KG.1) {
                    Err(reject(
                        bws_messages::Reason::LimitExceeded,
                        format!(
                            "mass_kg = {m} is outside {}..={} kg",
                            MASS_RANGE_KG.0, MASS_RANGE_KG.1
                        ),
                    ))
                } else {
                    let old = self.mass_kg;
                    self.mass_kg = *m;
                    match self.check_support(self.target_n) {
                        Ok(_) => Ok(format!("patient mass {m} kg")),
                        Err(e) => {
                            self.mass_kg = old;
                            Err(reject(
                                e.reason,
                                format!(
                                    "with mass {m} kg the current target would break a limit: {}",
                                    e.message
                                ),
                            ))
                        }
                    }
                }
            }
            Command::Start => {
                if s != Idle {
                    Err(self.invalid(cmd, "a session is already running or needs a reset"))
                } else if !self.telemetry_fresh(now_s) {
                    Err(reject(
                        bws_messages::Reason::LoopUnavailable,
                        "no telemetry from the control loop: it is not running or not reachable",
                    ))
                } else {
                    self.shaper.target_n = self.cfg.pretension_n;
                    self.go(
                        Pretensioning,
                        format!(
                            "start: pretension {} N, then {:.1} N",
                            self.cfg.pretension_n, self.target_n
                        ),
                        false,
                    );
                    Ok("session started".into())
                }
            }
            Command::Stop => match s {
                Pretensioning | Ramping | Supporting => {
                    // A running profile ends first (its value handed to the shaper), then the
                    // target is the pretension: ended after, it set the shaper's target back
                    // to the support and the session went Idle at the support force.
                    self.end_profile();
                    self.shaper.target_n = self.cfg.pretension_n;
                    self.go(Unloading, "stop: unloading to the pretension", false);
                    Ok("unloading".into())
                }
                Unloading => Ok("already unloading".into()),
                FallArrested => {
                    // The session ends once the patient is on the floor (or out of the
                    // harness): the loop back to force control at what the cable carries.
                    let f = self.force_n.unwrap_or(f64::INFINITY);
                    if f > self.cfg.pretension_n + 1.0 {
                        Err(reject(
                            bws_messages::Reason::PatientNotLowered,
                            format!(
                                "the cable carries {f:.1} N, above the pretension ({} N): lower \
                                 the patient first",
                                self.cfg.pretension_n
                            ),
                        ))
                    } else {
                        self.shaper.reset_to(f.max(0.0));
                        self.fault = None;
                        self.error_since_s = None;
                        self.reset_sent_s = Some(now_s);
                        self.go(
                            Idle,
                            format!("session ended after the fall at {f:.1} N"),
                            false,
                        );
                        return (Ok("session ended".into()), Effect::Reset);
                    }
                }
                _ => Err(self.invalid(cmd, "no session is running")),
            },
            Command::Reset => match s {
                Fault | EmergencyStop => {
                    // The loop re-seeds its setpoint at the measured force and restarts its
                    // controller at equilibrium there; the supervisor resumes from the same
                    // force, so nothing jumps, and later commands ramp from it.
                    let f = self.force_n.unwrap_or(self.shaper.value_n).max(0.0);
                    self.shaper.reset_to(f);
                    self.fault = None;
                    self.error_since_s = None;
                    self.reset_sent_s = Some(now_s);
                    let v = self.shaper.value_n;
                    if v > self.cfg.pretension_n + 1.0 {
                        self.target_n = v;
                        self.go(Supporting, format!("reset: holding {v:.1} N"), false);
                    } else {
                        self.go(Idle, "reset", false);
                    }
                    return (Ok("reset".into()), Effect::Reset);
                }
                _ => Err(self.invalid(cmd, "there is no fault to reset")),
            },
            Command::Lower(rate) => {
                if s != FallArrested {
                    Err(self.invalid(cmd, "lowering is for a patient the loop caught in a fall"))
                } else if !(*rate > 0.0 && *rate <= self.cfg.max_lower_rate_m_per_s) {
                    Err(reject(
                        bws_messages::Reason::LimitExceeded,
                        format!(
                            "rate_m_per_s = {rate} must be > 0 and at most \
                             max_lower_rate_m_per_s = {} m/s",
                            self.cfg.max_lower_rate_m_per_s
                        ),
                    ))
                } else {
                    self.transitions.push(Transition {
                        from: s,
                        to: s,
                        why: format!("lowering the patient at {rate} m/s"),
                        fault: false,
                    });
                    return (
                        Ok(format!(
                            "lowering at {rate} m/s until the patient is on the floor"
                        )),
                        Effect::Lower(*rate),
                    );
                }
            }
            Command::Resume => {
                if s != FallArrested {
                    Err(self.invalid(cmd, "resume follows a fall"))
                } else if let Err(why) = self.standing() {
                    Err(reject(bws_messages::Reason::PatientNotStanding, why))
                } else {
                    let f = self.force_n.unwrap_or(self.shaper.value_n).max(0.0);
                    self.shaper.reset_to(f);
                    self.shaper.target_n = self.target_n;
                    self.fault = None;
                    self.error_since_s = None;
                    self.reset_sent_s = Some(now_s);
                    self.go(
                        Ramping,
                        format!(
                            "resume after the fall: from {f:.1} N to {:.1} N",
                            self.target_n
                        ),
                        false,
                    );
                    return (Ok("resumed".into()), Effect::Reset);
                }
            }
            Command::SetController(req) => {
                if s != Idle {
                    Err(self.invalid(cmd, "controllers change only while idle"))
                } else {
                    return (
                        Ok("forwarded to the control loop".into()),
                        Effect::Controller(req.clone()),
                    );
                }
            }
        };
        (r, Effect::None)
    }

    /// A profile must keep the setpoint inside the support limits and the shaper's rate and
    /// acceleration limits; an excitation inside `max_excitation_n`, `max_rate_n_per_s` and a
    /// taut cable (`min_pretension_n`) instead.
    fn check_profile(&self, p: &Profile, centre: f64) -> Result<(), Rejection> {
        let hi = centre + p.amplitude_n;
        let lo = centre - p.amplitude_n;
        let limit = |m: String| reject(bws_messages::Reason::LimitExceeded, m);
        if p.is_excitation() {
            if p.amplitude_n > self.cfg.max_excitation_n {
                return Err(limit(format!(
                    "excitation amplitude {} N exceeds max_excitation_n = {} N",
                    p.amplitude_n, self.cfg.max_excitation_n
                )));
            }
            if lo < self.cfg.min_pretension_n {
                return Err(limit(format!(
                    "excitation trough {lo:.1} N is below min_pretension_n = {} N: the cable \
                     must stay taut (the loop holds {centre:.1} N; start a session to \
                     pretension it, or identify while supporting)",
                    self.cfg.min_pretension_n
                )));
            }
        }
        self.check_support(hi).map_err(|e| {
            reject(
                e.reason,
                format!("profile peak {hi:.1} N breaks a limit: {}", e.message),
            )
        })?;
        if p.is_excitation() {
            return p
                .check_excitation_rate(self.cfg.max_rate_n_per_s)
                .map_err(limit);
        }
        if lo < self.cfg.pretension_n {
            return Err(reject(
                bws_messages::Reason::LimitExceeded,
                format!(
                    "profile trough {lo:.1} N is below pretension_n = {} N",
                    self.cfg.pretension_n
                ),
            ));
        }
        p.check_limits(self.ramp.max_rate, self.cfg.accel_n_per_s2)
            .map_err(|m| reject(bws_messages::Reason::LimitExceeded, m))
    }

    /// Whether the loop's telemetry shows a patient standing again after a fall.
    fn standing(&self) -> Result<(), String> {
        let f = self.force_n.unwrap_or(f64::INFINITY);
        if f > self.cfg.max_support_n {
            return Err(format!(
                "the cable carries {f:.1} N, above max_support_n = {} N: the patient is not \
                 standing on their own (lower them first)",
                self.cfg.max_support_n
            ));
        }
        match self.harness_est_m {
            Some(z) if z.abs() <= self.cfg.resume_height_m => Ok(()),
            Some(z) => Err(format!(
                "the harness is {:.0} cm {} where the session started (resume_height_m = {} m): \
                 the patient is not standing",
                z.abs() * 100.0,
                if z < 0.0 { "below" } else { "above" },
                self.cfg.resume_height_m
            )),
            None => Err("the loop reports no harness height (no motor encoder)".into()),
        }
    }

    fn telemetry_fresh(&self, now_s: f64) -> bool {
        self.last_telemetry_s
            .is_some_and(|t| now_s - t <= self.cfg.telemetry_timeout_s)
    }

    /// Longest time step the shaper and a profile advance in one tick, s: two tick periods.
    /// A supervisor that stalled (scheduling, swap, a debugger) resumes where it was instead
    /// of jumping the setpoint by the stalled time's worth of ramp.
    pub fn max_tick_dt_s(&self) -> f64 {
        2.0 / self.cfg.tick_hz
    }

    /// Advances the shaped setpoint by `dt_s` (clamped to [`Supervisor::max_tick_dt_s`]) and
    /// runs the time-based monitors.
    pub fn tick(&mut self, now_s: f64, dt_s: f64) -> f64 {
        use SessionState::*;
        let dt_s = dt_s.clamp(0.0, self.max_tick_dt_s());
        if let Some(t) = self.last_telemetry_s {
            let silent = now_s - t;
            if silent > self.cfg.telemetry_timeout_s {
                self.trip(format!(
                    "control-loop telemetry silent for {:.0} ms (telemetry_timeout_ms = {:.0})",
                    silent * 1000.0,
                    self.cfg.telemetry_timeout_s * 1000.0
                ));
            }
        }
        if let Some(r) = &mut self.profile {
            r.t += dt_s;
            if r.t >= r.p.duration_s {
                let done = r.p.describe();
                // Handed to the shaper with its value and rate: it glides to the target.
                self.end_profile();
                self.transitions.push(Transition {
                    from: self.state,
                    to: self.state,
                    why: format!("profile finished: {done}"),
                    fault: false,
                });
            } else {
                let v = r.centre_n + r.p.value(r.t);
                let rate = r.p.rate(r.t);
                self.shaper.reset_to(v);
                self.shaper.rate_n_per_s = rate;
            }
            return self.shaper.value_n;
        }
        // Idle too: after an excitation there, the setpoint glides back to the pretension
        // (everywhere else in Idle the shaper is at rest on its target, and stepping it is
        // nothing).
        if matches!(
            self.state,
            Idle | Pretensioning | Ramping | Unloading | Supporting
        ) {
            self.shaper.step(&self.ramp, dt_s);
            if self.shaper.arrived() {
                match self.state {
                    Pretensioning => {
                        if self.target_n > self.cfg.pretension_n {
                            self.shaper.target_n = self.target_n;
                            self.go(
                                Ramping,
                                format!("pretension reached: ramping to {:.1} N", self.target_n),
                                false,
                            );
                        } else {
                            self.go(Supporting, "pretension reached", false);
                        }
                    }
                    Ramping => self.go(
                        Supporting,
                        format!("support {:.1} N reached", self.target_n),
                        false,
                    ),
                    Unloading => self.go(Idle, "unloaded to the pretension", false),
                    _ => {}
                }
            }
        }
        self.shaper.value_n
    }

    /// True once a control-loop sample has been seen: only then may setpoints be published
    /// (a restarted supervisor must not command anything before it knows what the loop holds).
    pub fn has_telemetry(&self) -> bool {
        self.last_telemetry_s.is_some()
    }

    /// The first sample after start-up: the supervisor takes over what the loop holds. A loop
    /// that carries load (a supervisor restart while a patient hangs in the harness) is held
    /// there in Fault until a therapist reset resumes the session bumplessly; never released.
    fn adopt(&mut self, s: &Sample) {
        let held = s.reference_n.max(0.0);
        self.take_over(
            held,
            held > self.cfg.pretension_n + 1.0,
            format!(
                "supervisor started while the control loop held {held:.1} N: holding it; \
             reset to resume the session"
            ),
        );
    }

    /// A loop waiting for its first setpoint (it started, or restarted, since the supervisor
    /// last commanded it) holds the cable at 0 V: the supervisor's next setpoint starts at the
    /// force it measures. A session in progress is held there in Fault until a reset.
    fn readopt(&mut self, s: &Sample) {
        use SessionState::*;
        let f = s.force_n.max(0.0);
        let (loaded, what) = match self.state {
            Pretensioning | Ramping | Supporting | Unloading => (true, "restarted"),
            Fault | EmergencyStop | FallArrested => (false, ""),
            Idle => (f > self.cfg.pretension_n + 1.0, "started"),
        };
        self.take_over(
            f,
            loaded,
            format!(
                "the control loop {what} while the cable carried {f:.1} N: holding it; \
             reset to resume the session"
            ),
        );
    }

    /// The setpoint jumps to `f` at rest (what the loop holds, so the patient feels nothing);
    /// a loaded cable is held there in Fault with `cause` until a reset.
    fn take_over(&mut self, f: f64, loaded: bool, cause: String) {
        self.shaper.reset_to(f);
        self.profile = None;
        if loaded {
            self.target_n = f;
            self.trip(cause);
        }
    }

    /// Feeds one control-loop sample (arrival time `now_s`).
    pub fn on_sample(&mut self, s: &Sample, now_s: f64) {
        use SessionState::*;
        let awaiting = s.flags & flags::AWAITING_SETPOINT != 0;
        if self.last_telemetry_s.is_none() && self.state == Idle {
            self.adopt(s);
        } else if awaiting && !self.awaiting_adopted {
            self.readopt(s);
        }
        self.awaiting_adopted = awaiting;
        self.last_telemetry_s = Some(now_s);
        self.force_n = Some(s.force_n);
        self.harness_est_m = s.harness_est_m;
        self.loop_flags = s.flags;
        let fell = s.flags & flags::FALL != 0;
        let fresh = self.reset_sent_s.is_none_or(|t| now_s - t >= RESET_GRACE_S);
        if fell && fresh && self.state != EmergencyStop {
            if self.state != FallArrested {
                self.end_profile();
                self.shaper.freeze();
                let cause = format!(
                    "fall: the control loop caught the patient at {:.1} N and holds them; lower \
                     or, once they stand, resume",
                    s.force_n
                );
                self.fault = Some(cause.clone());
                self.go(FallArrested, cause, true);
            }
            // The loop's other flags of a fall (the sensor at its end, the force limit) are
            // part of it: they do not replace the cause the therapist sees.
            return;
        }
        let loop_faults = s.flags & flags::DETECTED;
        if loop_faults == 0 {
            self.reset_sent_s = None;
        } else if self.reset_sent_s.is_some_and(|t| now_s - t < RESET_GRACE_S) {
            // Sent before the loop applied the reset: not a new fault (yet).
            return;
        }
        if loop_faults != 0 {
            self.trip(format!(
                "control loop reports {}",
                flags::names(loop_faults).join(", ")
            ));
            return;
        }
        let tracking = matches!(self.state, Pretensioning | Ramping | Supporting | Unloading)
            || self.profile.is_some();
        let err = (s.reference_n - s.force_n).abs();
        if tracking && err > self.cfg.max_tracking_error_n {
            let since = *self.error_since_s.get_or_insert(s.t_s);
            if s.t_s - since > self.cfg.max_tracking_error_s {
                self.trip(format!(
                    "tracking error {err:.1} N above max_tracking_error_n = {} N for more than \
                     max_tracking_error_s = {} s",
                    self.cfg.max_tracking_error_n, self.cfg.max_tracking_error_s
                ));
            }
        } else {
            self.error_since_s = None;
        }
        if matches!(self.state, Ramping | Supporting)
            && (s.force_n < self.cfg.force_band_min_n || s.force_n > self.cfg.force_band_max_n)
        {
            self.trip(format!(
                "force {:.1} N outside the allowed band [{}, {}] N (supervisor.force_band_*)",
                s.force_n, self.cfg.force_band_min_n, self.cfg.force_band_max_n
            ));
        }
    }

    /// Feeds loop statistics (arrival time `now_s`).
    pub fn on_stats(&mut self, st: &LoopStats, _now_s: f64) {
        self.controller = Some(st.controller);
        if st.epoch != 0 && st.epoch != self.epoch {
            self.foreign_stats += 1;
            if self.foreign_stats >= FOREIGN_EPOCH_REPORTS {
                let cause = format!(
                    "the control loop follows another supervisor (epoch {}, this one is {}): it \
                     ignores this supervisor's setpoints and resets",
                    st.epoch, self.epoch
                );
                let faulted = matches!(
                    self.state,
                    SessionState::Fault | SessionState::EmergencyStop
                );
                if !faulted {
                    self.trip(cause);
                } else if self.foreign_stats == FOREIGN_EPOCH_REPORTS {
                    // Already faulted (say, it started while the loop carried load): the
                    // cause the therapist sees is this one now.
                    self.fault = Some(cause.clone());
                    self.transitions.push(Transition {
                        from: self.state,
                        to: self.state,
                        why: cause,
                        fault: true,
                    });
                }
            }
        } else {
            self.foreign_stats = 0;
        }
        // Keep the newest point at least a window old as the baseline, and everything after it.
        self.overruns.push_back((st.t_s, st.overruns));
        while self
            .overruns
            .get(1)
            .is_some_and(|(t, _)| *t <= st.t_s - OVERRUN_WINDOW_S)
        {
            self.overruns.pop_front();
        }
        if let Some(&(t0, n0)) = self.overruns.front() {
            let dt = st.t_s - t0;
            if dt >= OVERRUN_MIN_SPAN_S {
                let rate = st.overruns.saturating_sub(n0) as f64 / dt;
                if rate > self.cfg.max_overruns_per_s {
                    self.trip(format!(
                        "loop overruns rising: {rate:.0}/s over the last {dt:.0} s, above \
                         max_overruns_per_s = {}",
                        self.cfg.max_overruns_per_s
                    ));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::profile::Shape;
    use bws_messages::LoopState;
    use SessionState::*;

    fn cfg() -> SupervisorConfig {
        bws_config::default_config().expect("config").supervisor
    }

    fn sample(t: f64, reference: f64, force: f64, fl: u32) -> Sample {
        Sample {
            seq: 0,
            t_s: t,
            reference_n: reference,
            force_n: force,
            command_v: 0.0,
            error_n: reference - force,
            state: LoopState::Tracking,
            flags: fl,
            drive_force_n: None,
            harness_est_m: None,
            true_force_n: None,
            harness_m: None,
        }
    }

    /// A sample of the loop holding a caught patient: the force and harness height it reports.
    fn arrested(t: f64, force: f64, harness_m: f64) -> Sample {
        Sample {
            state: LoopState::Arrested,
            harness_est_m: Some(harness_m),
            ..sample(t, force, force, flags::FALL | flags::SENSOR_SATURATED)
        }
    }

    /// Loop statistics at t = 1 s with nothing to report, naming `epoch`.
    fn stats(epoch: u64) -> LoopStats {
        LoopStats {
            version: 1,
            unit: "u".into(),
            t_s: 1.0,
            rate_hz: 1000.0,
            periods: 0,
            startup_ms: 0.0,
            period_mean_us: 0.0,
            period_error_p50_us: 0.0,
            period_error_p99_us: 0.0,
            period_error_max_us: 0.0,
            lateness_p50_us: 0.0,
            lateness_p99_us: 0.0,
            lateness_max_us: 0.0,
            overruns: 0,
            dropped_samples: 0,
            step_cpu_mean_ns: 0.0,
            step_cpu_max_ns: 0.0,
            setpoints_accepted: 0,
            setpoints_ignored: 0,
            rt: Default::default(),
            flags: 0,
            state: LoopState::Tracking,
            controller: bws_messages::ControllerKind::TwoDof,
            epoch,
            foreign_messages: 0,
            io: None,
            late: Default::default(),
            setpoint_path: Default::default(),
        }
    }

    /// A supervisor with a perfectly tracking loop, run until `until` holds or 60 s pass.
    struct Sim {
        s: Supervisor,
        t: f64,
    }

    impl Sim {
        fn new() -> Sim {
            let mut s = Supervisor::new(cfg(), "u", 75.0);
            s.on_sample(&sample(0.0, 0.0, 0.0, 0), 0.0);
            Sim { s, t: 0.0 }
        }
        fn run(&mut self, secs: f64) {
            let dt = 0.002;
            for _ in 0..(secs / dt) as usize {
                self.t += dt;
                let sp = self.s.tick(self.t, dt);
                self.s.on_sample(&sample(self.t, sp, sp, 0), self.t);
            }
        }
        fn cmd(&mut self, c: Command) -> Result<String, Rejection> {
            self.s.command(&c, self.t).0
        }
        fn until(&mut self, st: SessionState) {
            for _ in 0..30_000 {
                if self.s.state() == st {
                    return;
                }
                self.run(0.002);
            }
            panic!("never reached {st:?}, in {:?}", self.s.state());
        }
    }

    /// Drives a fresh supervisor into `st`.
    fn reach(st: SessionState) -> Sim {
        let mut m = Sim::new();
        match st {
            Idle => {}
            Pretensioning => {
                m.cmd(Command::SetSupportN(200.0)).expect("target");
                m.cmd(Command::Start).expect("start");
            }
            Ramping => {
                m.cmd(Command::SetSupportN(200.0)).expect("target");
                m.cmd(Command::Start).expect("start");
                m.until(Ramping);
            }
            Supporting => {
                m.cmd(Command::SetSupportN(100.0)).expect("target");
                m.cmd(Command::Start).expect("start");
                m.until(Supporting);
            }
            Unloading => {
                m = reach(Supporting);
                m.cmd(Command::Stop).expect("stop");
            }
            Fault => {
                m = reach(Supporting);
                m.s.on_sample(&sample(m.t, 100.0, 100.0, flags::SENSOR_FAULT), m.t);
            }
            EmergencyStop => {
                m = reach(Supporting);
                m.cmd(Command::EStop).expect("estop");
            }
            FallArrested => {
                m = reach(Supporting);
                m.s.on_sample(&arrested(m.t, 229.9, -0.07), m.t);
            }
        }
        assert_eq!(m.s.state(), st);
        m
    }

    const ALL: [SessionState; 8] = [
        Idle,
        Pretensioning,
        Ramping,
        Supporting,
        Unloading,
        Fault,
        EmergencyStop,
        FallArrested,
    ];

    #[test]
    fn transition_table_every_command_in_every_state() {
        // (command, states where accepted, state after when it changes)
        let ctl = ControllerRequest::to(bws_messages::ControllerKind::Pid);
        let table: Vec<(Command, Vec<SessionState>)> = vec![
            (
                Command::SetSupportN(150.0),
                vec![Idle, Pretensioning, Ramping, Supporting],
            ),
            (
                Command::SetSupportPct(20.0),
                vec![Idle, Pretensioning, Ramping, Supporting],
            ),
            (Command::SetRamp(30.0), ALL.to_vec()),
            (Command::SetPatient(80.0), vec![Idle]),
            (Command::Start, vec![Idle]),
            (
                Command::Stop,
                vec![Pretensioning, Ramping, Supporting, Unloading],
            ),
            (Command::EStop, ALL.to_vec()),
            (Command::Reset, vec![Fault, EmergencyStop]),
            (Command::SetController(ctl), vec![Idle]),
            (Command::Status, ALL.to_vec()),
            (
                Command::StartProfile(
                    Profile::new(Shape::Sine { hz: 0.5 }, 5.0, 4.0, 1.0).expect("profile"),
                ),
                vec![Supporting],
            ),
            (Command::StopProfile, vec![]),
            (Command::Lower(0.05), vec![FallArrested]),
            // Refused in FallArrested too while the patient hangs (see the fall test).
            (Command::Resume, vec![]),
        ];
        for (cmd, ok_in) in &table {
            for st in ALL {
                let mut m = reach(st);
                let r = m.cmd(cmd.clone());
                assert_eq!(
                    r.is_ok(),
                    ok_in.contains(&st),
                    "{} in {st:?}: {r:?}",
                    cmd.name()
                );
                if let Err(e) = &r {
                    if matches!((cmd, st), (Command::Resume, FallArrested)) {
                        assert_eq!(e.reason, bws_messages::Reason::PatientNotStanding, "{e:?}");
                    } else if matches!((cmd, st), (Command::Stop, FallArrested)) {
                        assert_eq!(e.reason, bws_messages::Reason::PatientNotLowered, "{e:?}");
                    } else {
                        assert_eq!(
                            e.reason,
                            bws_messages::Reason::InvalidState,
                            "{} in {st:?}",
                            cmd.name()
                        );
                        assert!(e.message.contains(&format!("{st:?}")), "{e:?}");
                    }
                }
                let after = m.s.state();
                let want = match (cmd, st, r.is_ok()) {
                    (_, s, false) => s,
                    (Command::Start, Idle, true) => Pretensioning,
                    (Command::Stop, _, true) => Unloading,
                    (Command::EStop, _, true) => EmergencyStop,
                    (Command::Reset, _, true) => Supporting, // held 100 N > pretension
                    (Command::SetSupportN(_) | Command::SetSupportPct(_), Supporting, true) => {
                        Ramping
                    }
                    (_, s, true) => s,
                };
                assert_eq!(after, want, "{} in {st:?}", cmd.name());
            }
        }
    }

    #[test]
    fn a_fall_is_held_lowered_and_resumed_only_once_the_patient_stands() {
        let mut m = reach(Supporting);
        let before = m.s.setpoint_n();
        m.s.drain_transitions();
        // A fall flagged together with other loop faults: the fall wins.
        m.s.on_sample(&arrested(m.t, 229.9, -0.07), m.t);
        assert_eq!(m.s.state(), FallArrested);
        let tr = m.s.drain_transitions();
        assert_eq!(
            (tr[0].from, tr[0].to, tr[0].fault),
            (Supporting, FallArrested, true)
        );
        assert!(tr[0].why.contains("fall"), "{tr:?}");
        // Frozen: the setpoint does not move while the loop holds.
        m.t += 1.0;
        assert_eq!(m.s.tick(m.t, 0.002), before);
        // Other monitors record, the state stays.
        m.s.tick(m.t + 10.0, 0.002);
        assert_eq!(m.s.state(), FallArrested);
        assert!(m.s.status().fault.expect("cause").contains("telemetry"));
        // Recorded once, not on every tick of the silence.
        m.s.drain_transitions();
        m.s.tick(m.t + 10.01, 0.002);
        m.s.tick(m.t + 10.02, 0.002);
        assert!(m.s.drain_transitions().is_empty());
        m.s.on_sample(&arrested(m.t, 229.9, -0.07), m.t);
        // Lowering: bounded, forwarded.
        let (r, e) = m.s.command(&Command::Lower(0.5), m.t);
        assert_eq!(
            r.expect_err("too fast").reason,
            bws_messages::Reason::LimitExceeded
        );
        assert_eq!(e, Effect::None);
        let (r, e) = m.s.command(&Command::Lower(0.05), m.t);
        assert!(r.is_ok());
        assert_eq!(e, Effect::Lower(0.05));
        // Resume: refused while hanging, or while not back at standing height.
        let e = m.cmd(Command::Resume).expect_err("hanging");
        assert!(e.message.contains("max_support_n"), "{e:?}");
        m.s.on_sample(&arrested(m.t, 150.0, -0.4), m.t);
        let e = m.cmd(Command::Resume).expect_err("low");
        assert!(e.message.contains("40 cm below"), "{e:?}");
        m.s.on_sample(&arrested(m.t, 150.0, -0.03), m.t);
        let (r, e) = m.s.command(&Command::Resume, m.t);
        assert!(r.is_ok(), "{r:?}");
        assert_eq!(e, Effect::Reset);
        assert_eq!(m.s.state(), Ramping);
        // From the measured force, back to the session's target.
        assert_eq!(m.s.setpoint_n(), 150.0);
        assert!(m.s.status().fault.is_none());
        // The loop's samples still flag the fall until the reset lands: not a new fall.
        m.s.on_sample(&arrested(m.t + 0.1, 150.0, -0.03), m.t + 0.1);
        assert_eq!(m.s.state(), Ramping);
        m.run(10.0);
        assert_eq!(m.s.state(), Supporting);
        assert_eq!(m.s.setpoint_n(), before);
    }

    #[test]
    fn after_a_fall_the_session_ends_only_once_the_patient_is_lowered() {
        let mut m = reach(FallArrested);
        let e = m.cmd(Command::Stop).expect_err("hanging");
        assert_eq!(e.reason, bws_messages::Reason::PatientNotLowered);
        // Lowered: the cable carries 12 N, the patient lies on the floor.
        m.s.on_sample(&arrested(m.t, 12.0, -0.9), m.t);
        let (r, e) = m.s.command(&Command::Stop, m.t);
        assert!(r.is_ok(), "{r:?}");
        assert_eq!(e, Effect::Reset);
        assert_eq!(m.s.state(), Idle);
        assert_eq!(m.s.setpoint_n(), 12.0, "from what the cable carries");
        assert!(m.s.status().fault.is_none());
    }

    #[test]
    fn an_emergency_stop_overrides_a_held_fall_and_a_fall_in_fault_is_a_fall() {
        let mut m = reach(FallArrested);
        m.cmd(Command::EStop).expect("estop");
        assert_eq!(m.s.state(), EmergencyStop);
        m.s.on_sample(&arrested(m.t, 229.9, -0.07), m.t);
        assert_eq!(m.s.state(), EmergencyStop, "the e-stop stays");
        let mut m = reach(Fault);
        m.s.on_sample(&arrested(m.t, 229.9, -0.07), m.t + 1.0);
        assert_eq!(m.s.state(), FallArrested);
    }

    #[test]
    fn a_session_runs_through_every_automatic_transition() {
        let mut m = Sim::new();
        m.cmd(Command::SetSupportPct(30.0)).expect("30 %");
        assert!((m.s.target_n() - 0.3 * 75.0 * G).abs() < 1e-9);
        m.cmd(Command::Start).expect("start");
        m.until(Ramping);
        assert!((m.s.setpoint_n() - 20.0).abs() < 1e-9, "pretension first");
        m.until(Supporting);
        assert!((m.s.setpoint_n() - 0.3 * 75.0 * G).abs() < 1e-9);
        m.cmd(Command::Stop).expect("stop");
        m.until(Idle);
        assert_eq!(m.s.setpoint_n(), 20.0, "idle holds the pretension");
        let names: Vec<(SessionState, SessionState)> =
            m.s.drain_transitions()
                .iter()
                .map(|t| (t.from, t.to))
                .collect();
        assert_eq!(
            names,
            vec![
                (Idle, Pretensioning),
                (Pretensioning, Ramping),
                (Ramping, Supporting),
                (Supporting, Unloading),
                (Unloading, Idle)
            ]
        );
    }

    #[test]
    fn limits_are_named_in_rejections() {
        let mut m = Sim::new();
        for (c, needle) in [
            (
                Command::SetSupportN(900.0),
                "support 900.0 N exceeds max_support_n = 225 N",
            ),
            (Command::SetSupportN(5.0), "pretension_n = 20 N"),
            (Command::SetSupportPct(75.0), "max_support_pct_bw = 60 %"),
            (Command::SetSupportPct(-3.0), "must be > 0"),
            (Command::SetRamp(500.0), "max_rate_n_per_s = 200 N/s"),
            (Command::SetRamp(0.0), "must be > 0"),
            (Command::SetPatient(5.0), "10..=300 kg"),
        ] {
            let e = m.cmd(c.clone()).expect_err(c.name());
            assert_eq!(e.reason, bws_messages::Reason::LimitExceeded);
            assert!(e.message.contains(needle), "{c:?}: {}", e.message);
        }
        // Nothing changed.
        assert_eq!(m.s.target_n(), 20.0);
        assert_eq!(m.s.state(), Idle);
        // A force within max_support_n can still be too much for a light patient: 200 N is
        // 68 % of 30 kg.
        m.cmd(Command::SetPatient(30.0)).expect("30 kg");
        let e = m.cmd(Command::SetSupportN(200.0)).expect_err("share");
        assert!(
            e.message.contains("max_support_pct_bw = 60 %"),
            "{}",
            e.message
        );
    }

    #[test]
    fn start_needs_telemetry() {
        let mut s = Supervisor::new(cfg(), "u", 75.0);
        let (r, _) = s.command(&Command::Start, 0.0);
        assert_eq!(
            r.expect_err("no loop").reason,
            bws_messages::Reason::LoopUnavailable
        );
    }

    #[test]
    fn monitors_trip_and_hold_the_setpoint() {
        // Tracking error too large for too long.
        let mut m = reach(Supporting);
        let sp = m.s.setpoint_n();
        for k in 0..400 {
            let t = m.t + k as f64 * 0.002;
            m.s.tick(t, 0.002);
            m.s.on_sample(&sample(t, sp, sp - 40.0, 0), t);
        }
        assert_eq!(m.s.state(), Fault);
        assert!(m
            .s
            .status()
            .fault
            .expect("cause")
            .contains("max_tracking_error_n = 25 N"));
        assert_eq!(m.s.setpoint_n(), sp, "held, not released");
        // A short excursion does not trip.
        let mut m = reach(Supporting);
        for k in 0..100 {
            let t = m.t + k as f64 * 0.002;
            m.s.on_sample(&sample(t, sp, sp - 40.0, 0), t);
        }
        assert_eq!(m.s.state(), Supporting);
        // Force out of band.
        let mut m = reach(Supporting);
        m.s.on_sample(&sample(m.t, 100.0, 750.0, 0), m.t);
        assert_eq!(m.s.state(), Fault);
        // Telemetry silent.
        let mut m = reach(Supporting);
        let t = m.t;
        m.s.tick(t + 0.2, 0.002);
        assert_eq!(m.s.state(), Supporting);
        m.s.tick(t + 0.3, 0.002);
        assert_eq!(m.s.state(), Fault);
        assert!(m
            .s
            .status()
            .fault
            .expect("cause")
            .contains("telemetry silent"));
        // Idle too: losing the loop is a fault even between sessions.
        let mut m = reach(Idle);
        m.s.tick(m.t + 1.0, 0.002);
        assert_eq!(m.s.state(), Fault);
        // Overruns rising.
        let mut m = reach(Supporting);
        let mut st = stats(0);
        m.s.on_stats(&st, 1.0);
        st.t_s = 2.0;
        st.overruns = 10;
        m.s.on_stats(&st, 2.0);
        assert_eq!(m.s.state(), Supporting);
        st.t_s = 3.0;
        st.overruns = 500;
        m.s.on_stats(&st, 3.0);
        assert_eq!(m.s.state(), Fault);
        // Averaged over 5 s: a one-second burst after calm seconds does not trip, a sustained
        // rate above the limit does.
        let mut m = reach(Supporting);
        let mut n = 0;
        for t in 1..=6 {
            st.t_s = t as f64;
            n += if t == 6 { 200 } else { 5 };
            st.overruns = n;
            m.s.on_stats(&st, t as f64);
        }
        assert_eq!(m.s.state(), Supporting, "(200 + 4 * 5) / 5 s = 44/s");
        for t in 7..=12 {
            st.t_s = t as f64;
            n += 60;
            st.overruns = n;
            m.s.on_stats(&st, t as f64);
        }
        assert_eq!(m.s.state(), Fault, "60/s for 5 s");
    }

    #[test]
    fn profiles_run_around_the_target_inside_the_limits() {
        let mut m = reach(Supporting); // 100 N
        m.cmd(Command::SetRamp(200.0)).expect("rate");
        let sine = Profile::new(Shape::Sine { hz: 0.5 }, 20.0, 4.0, 1.0).expect("profile");
        m.cmd(Command::StartProfile(sine)).expect("sine fits");
        assert!(m.s.status().profile.is_some());
        let e = m.cmd(Command::SetSupportN(150.0)).expect_err("busy");
        assert_eq!(e.reason, bws_messages::Reason::InvalidState);
        let e = m
            .cmd(Command::StartProfile(sine))
            .expect_err("one at a time");
        assert_eq!(e.reason, bws_messages::Reason::InvalidState);
        // The setpoint is the target plus the profile, tick by tick.
        let dt = 0.002;
        let mut t_p = 0.0;
        for _ in 0..3000 {
            m.t += dt;
            t_p += dt;
            let sp = m.s.tick(m.t, dt);
            m.s.on_sample(&sample(m.t, sp, sp, 0), m.t);
            if m.s.status().profile.is_none() {
                break;
            }
            assert!((sp - (100.0 + sine.value(t_p))).abs() < 1e-9, "{t_p}");
        }
        assert!(
            (t_p - 4.0).abs() < 1.5 * dt,
            "ended at {t_p}: {:?} {:?}",
            m.s.state(),
            m.s.drain_transitions()
        );
        assert_eq!(m.s.state(), Supporting);
        assert_eq!(m.s.setpoint_n(), 100.0);
        assert!(m
            .s
            .drain_transitions()
            .iter()
            .any(|t| t.why.contains("profile finished")));
        // Limits: acceleration, pretension, support.
        let chirp = Profile::new(
            Shape::Chirp {
                f0_hz: 0.0,
                f1_hz: 2.0,
            },
            10.0,
            10.0,
            1.0,
        )
        .expect("p");
        let e = m.cmd(Command::StartProfile(chirp)).expect_err("too fast");
        assert!(e.message.contains("accel_n_per_s2"), "{e:?}");
        let deep = Profile::new(Shape::Sine { hz: 0.1 }, 90.0, 10.0, 1.0).expect("p");
        let e = m
            .cmd(Command::StartProfile(deep))
            .expect_err("below pretension");
        assert!(e.message.contains("pretension_n"), "{e:?}");
        let slow = Profile::new(Shape::Sine { hz: 0.05 }, 30.0, 100.0, 1.0).expect("p");
        let e = m.cmd(Command::StartProfile(slow)).expect("fits");
        assert!(e.contains("sine"));
        m.cmd(Command::StopProfile).expect("stop");
        // Stopping mid-profile glides back: no step beyond the rate limit.
        let mut last = m.s.setpoint_n();
        for _ in 0..5000 {
            m.t += dt;
            let sp = m.s.tick(m.t, dt);
            m.s.on_sample(&sample(m.t, sp, sp, 0), m.t);
            assert!((sp - last).abs() <= 200.0 * dt * 1.01, "{last} -> {sp}");
            last = sp;
        }
        assert_eq!(m.s.state(), Supporting);
        assert_eq!(m.s.setpoint_n(), 100.0);
        // A fault during a profile freezes the setpoint where it is.
        m.cmd(Command::StartProfile(sine)).expect("again");
        m.run(0.5);
        let held = m.s.setpoint_n();
        m.s.on_sample(&sample(m.t, held, held, flags::SENSOR_FAULT), m.t);
        assert_eq!(m.s.state(), Fault);
        assert!(m.s.status().profile.is_none());
        m.run(0.5);
        assert_eq!(m.s.setpoint_n(), held);
    }

    #[test]
    fn stop_during_a_profile_unloads_to_the_pretension() {
        // Stop while a sine runs: the session unloads from where the setpoint is down to the
        // pretension and only then is Idle (it once ended at once, at the support force).
        let mut m = reach(Supporting); // 100 N
        let sine = Profile::new(Shape::Sine { hz: 0.5 }, 10.0, 8.0, 1.0).expect("profile");
        m.cmd(Command::StartProfile(sine)).expect("sine");
        m.run(2.0);
        m.cmd(Command::Stop).expect("stop");
        assert_eq!(m.s.state(), Unloading);
        m.until(Idle);
        assert_eq!(m.s.setpoint_n(), 20.0, "unloaded to the pretension");
    }

    fn excitation(amplitude: f64, seconds: f64) -> Profile {
        Profile::new(
            Shape::Multisine {
                f0_hz: 0.5,
                f1_hz: 8.0,
            },
            amplitude,
            seconds,
            0.5,
        )
        .expect("multisine")
    }

    #[test]
    fn an_excitation_runs_at_the_pretension_in_idle_or_around_the_support() {
        // Before any session the cable is not pretensioned: refused, naming the limit.
        let mut m = Sim::new();
        let e = m
            .cmd(Command::StartProfile(excitation(4.0, 4.0)))
            .expect_err("slack cable");
        assert!(e.message.contains("min_pretension_n"), "{e:?}");
        // A sine is still for supporting only.
        let sine = Profile::new(Shape::Sine { hz: 0.5 }, 2.0, 4.0, 1.0).expect("sine");
        assert_eq!(
            m.cmd(Command::StartProfile(sine)).expect_err("idle").reason,
            bws_messages::Reason::InvalidState
        );
        // After a session the loop holds the pretension: it runs there, Idle stays Idle.
        let mut m = reach(Supporting);
        m.cmd(Command::Stop).expect("stop");
        m.until(Idle);
        let p = excitation(4.0, 4.0);
        m.cmd(Command::StartProfile(p)).expect("at the pretension");
        let e = m.cmd(Command::Start).expect_err("running");
        assert!(e.message.contains("stop_profile"), "{e:?}");
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        let dt = 0.002;
        for _ in 0..2500 {
            m.t += dt;
            let sp = m.s.tick(m.t, dt);
            m.s.on_sample(&sample(m.t, sp, sp, 0), m.t);
            (lo, hi) = (lo.min(sp), hi.max(sp));
        }
        assert_eq!(m.s.state(), Idle);
        assert!(m.s.status().profile.is_none());
        assert_eq!(m.s.setpoint_n(), 20.0);
        assert!(lo >= 16.0 - 1e-9 && hi <= 24.0 + 1e-9, "{lo}..{hi}");
        assert!(hi - lo > 6.0, "it did excite: {lo}..{hi}");
        // The tracking monitor is on while it runs in Idle.
        m.cmd(Command::StartProfile(p)).expect("again");
        for _ in 0..400 {
            m.t += dt;
            let sp = m.s.tick(m.t, dt);
            m.s.on_sample(&sample(m.t, sp, sp - 30.0, 0), m.t);
        }
        assert_eq!(m.s.state(), Fault, "tracking error while exciting in idle");
        // Limits: amplitude, rate; both named.
        let mut m = reach(Supporting);
        let e = m
            .cmd(Command::StartProfile(excitation(6.0, 4.0)))
            .expect_err("above max_excitation_n");
        assert!(e.message.contains("max_excitation_n = 5"), "{e:?}");
        let fast = Profile::new(
            Shape::Multisine {
                f0_hz: 0.5,
                f1_hz: 20.0,
            },
            5.0,
            4.0,
            0.5,
        )
        .expect("p");
        let e = m.cmd(Command::StartProfile(fast)).expect_err("too fast");
        assert!(e.message.contains("max_rate_n_per_s = 200"), "{e:?}");
    }

    #[test]
    fn a_stopped_excitation_glides_back_from_rest_within_its_amplitude() {
        // Stopped where it moves fastest, an excitation hands the shaper no rate: the setpoint
        // returns to the target without leaving the excitation's band. Handed its rate (up to
        // 200 N/s), the shaper would overshoot by up to v^2 / (2 * accel) = 50 N.
        let p = excitation(4.0, 6.0);
        let t_fast = (0..3000)
            .map(|i| 1.0 + i as f64 * 0.001)
            .max_by(|a, b| p.rate(*a).abs().total_cmp(&p.rate(*b).abs()))
            .expect("t");
        assert!(p.rate(t_fast).abs() > 50.0, "{}", p.rate(t_fast));
        for stop in [Command::StopProfile, Command::Stop] {
            let mut m = reach(Supporting); // 100 N
            m.cmd(Command::StartProfile(p)).expect("excitation");
            let dt = 0.001;
            let mut t = 0.0;
            while t + dt <= t_fast + 1e-9 {
                m.t += dt;
                t += dt;
                let sp = m.s.tick(m.t, dt);
                m.s.on_sample(&sample(m.t, sp, sp, 0), m.t);
            }
            m.cmd(stop.clone()).expect("stop");
            let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
            for _ in 0..2000 {
                m.t += dt;
                let sp = m.s.tick(m.t, dt);
                m.s.on_sample(&sample(m.t, sp, sp, 0), m.t);
                (lo, hi) = (lo.min(sp), hi.max(sp));
            }
            if stop == Command::StopProfile {
                assert!(lo >= 96.0 - 1e-9 && hi <= 104.0 + 1e-9, "{lo}..{hi}");
                assert_eq!(m.s.setpoint_n(), 100.0);
                assert_eq!(m.s.state(), Supporting);
            } else {
                // stop: unloading from there, never above where it was.
                assert!(hi <= 104.0 + 1e-9, "{hi}");
                m.until(Idle);
                assert_eq!(m.s.setpoint_n(), 20.0);
            }
        }
        // An emergency stop or a fault freezes it where it is.
        let mut m = reach(Supporting);
        m.cmd(Command::StartProfile(p)).expect("excitation");
        m.run(2.0);
        m.cmd(Command::EStop).expect("estop");
        let held = m.s.setpoint_n();
        m.run(0.5);
        assert_eq!(m.s.setpoint_n(), held);
        assert!((held - 100.0).abs() <= 4.0 + 1e-9);
    }

    #[test]
    fn a_restarted_supervisor_adopts_the_held_force() {
        // First sample: the loop holds 150 N for a patient (the previous supervisor died).
        let mut s = Supervisor::new(cfg(), "u", 75.0);
        assert!(!s.has_telemetry());
        s.on_sample(&sample(0.0, 150.0, 149.8, flags::SUPERVISOR_LOST), 0.0);
        assert!(s.has_telemetry());
        assert_eq!(s.state(), Fault);
        assert_eq!(s.setpoint_n(), 150.0);
        assert!(s.status().fault.unwrap_or_default().contains("150.0 N"));
        // Ticks do not move the held setpoint; a reset resumes supporting at it.
        for k in 0..100 {
            s.on_sample(&sample(0.002 * k as f64, 150.0, 150.0, 0), 0.002 * k as f64);
            assert_eq!(s.tick(0.002 * k as f64, 0.002), 150.0);
        }
        let (r, e) = s.command(&Command::Reset, 0.2);
        assert!(r.is_ok());
        assert_eq!(e, Effect::Reset);
        assert_eq!(s.state(), Supporting);
        assert_eq!(s.tick(0.202, 0.002), 150.0);
        // A loop at rest is simply taken over: Idle, setpoint where the loop is.
        let mut s = Supervisor::new(cfg(), "u", 75.0);
        s.on_sample(&sample(0.0, 20.0, 20.1, 0), 0.0);
        assert_eq!(s.state(), Idle);
        assert_eq!(s.setpoint_n(), 20.0);
        assert_eq!(s.tick(0.002, 0.002), 20.0);
    }

    #[test]
    fn reset_after_estop_resumes_from_the_measured_force() {
        let mut m = reach(EmergencyStop);
        m.s.on_sample(&sample(m.t, 100.0, 93.0, flags::ESTOP), m.t);
        assert_eq!(
            m.s.state(),
            EmergencyStop,
            "the loop's estop flag is expected here"
        );
        let (r, e) = m.s.command(&Command::Reset, m.t);
        r.expect("reset");
        assert_eq!(e, Effect::Reset);
        assert_eq!(m.s.state(), Supporting);
        assert_eq!(m.s.setpoint_n(), 93.0);
    }

    #[test]
    fn a_stalled_supervisor_resumes_where_it_was_instead_of_jumping() {
        let mut m = reach(Ramping);
        let before = m.s.setpoint_n();
        // 0.5 s without a tick (the process was stopped): one tick advances two periods.
        let after = m.s.tick(m.t + 0.5, 0.5);
        let max_step = cfg().max_rate_n_per_s * m.s.max_tick_dt_s();
        assert!(
            (after - before).abs() <= max_step + 1e-9,
            "{before} -> {after} N in one tick"
        );
    }

    #[test]
    fn a_loop_that_restarts_is_held_at_its_measured_force() {
        let mut m = reach(Supporting); // 100 N
        let mut s = sample(m.t, 96.0, 96.0, flags::AWAITING_SETPOINT);
        s.state = LoopState::AwaitingSetpoint;
        m.s.on_sample(&s, m.t);
        assert_eq!(m.s.state(), Fault);
        assert_eq!(m.s.setpoint_n(), 96.0);
        assert!(m.s.status().fault.unwrap_or_default().contains("restarted"));
        // More samples of the same wait (on their way before the loop took the setpoint)
        // change nothing.
        let mut later = sample(m.t, 95.9, 95.9, flags::AWAITING_SETPOINT);
        later.state = LoopState::AwaitingSetpoint;
        m.s.on_sample(&later, m.t);
        assert_eq!(m.s.setpoint_n(), 96.0);
        // The force drifted while the loop was away: reset resumes from what it measures.
        m.s.on_sample(&sample(m.t, 96.0, 93.0, 0), m.t);
        let (r, e) = m.s.command(&Command::Reset, m.t);
        assert!(r.is_ok());
        assert_eq!(e, Effect::Reset);
        assert_eq!((m.s.state(), m.s.setpoint_n()), (Supporting, 93.0));
        assert_eq!(m.s.tick(m.t + 0.002, 0.002), 93.0);
    }

    #[test]
    fn a_loop_following_another_supervisor_is_a_fault() {
        let mut m = reach(Supporting);
        m.s.set_epoch(5);
        let mut st = stats(6);
        for k in 1..FOREIGN_EPOCH_REPORTS {
            st.t_s = k as f64;
            m.s.on_stats(&st, k as f64);
            assert_eq!(m.s.state(), Supporting);
        }
        st.epoch = 5; // back to this one: the count restarts
        m.s.on_stats(&st, 10.0);
        st.epoch = 6;
        for k in 0..FOREIGN_EPOCH_REPORTS {
            m.s.on_stats(&st, 11.0 + k as f64);
        }
        assert_eq!(m.s.state(), Fault);
        assert!(m.s.status().fault.unwrap_or_default().contains("epoch 6"));
    }

    #[test]
    fn samples_in_flight_during_a_reset_do_not_re_fault_but_a_persisting_fault_does() {
        let mut m = reach(Fault); // a sensor fault at 100 N
        let t = m.t;
        m.cmd(Command::Reset).expect("reset");
        assert_eq!(m.s.state(), Supporting);
        // A batch sent before the loop applied the reset still carries the flag.
        m.s.on_sample(&sample(t, 100.0, 100.0, flags::SENSOR_FAULT), t + 0.01);
        assert_eq!(m.s.state(), Supporting);
        // The loop applied it; a new fault afterwards trips at once.
        m.s.on_sample(&sample(t, 100.0, 100.0, 0), t + 0.02);
        m.s.on_sample(&sample(t, 100.0, 100.0, flags::SENSOR_STUCK), t + 0.03);
        assert_eq!(m.s.state(), Fault);
        // A fault the loop still flags after the grace time was not cleared: Fault again.
        let t = t + 1.0;
        m.s.on_sample(&sample(t, 100.0, 100.0, flags::SENSOR_STUCK), t);
        m.t = t;
        m.cmd(Command::Reset).expect("reset");
        m.s.on_sample(
            &sample(t, 100.0, 100.0, flags::SENSOR_STUCK),
            t + RESET_GRACE_S + 0.01,
        );
        assert_eq!(m.s.state(), Fault);
    }
}
