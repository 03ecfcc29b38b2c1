//! The fall report: the loop engine, the simulated SEA and the dynamic patient run offline
//! (simulated time, as fast as the CPU goes, the same code as in real time) through scripted
//! scenarios. An offline supervisor ramps the support to a share of body weight (raised
//! cosine over 3 s, heartbeat every period), the patient stands for 2 s, then the script's
//! events happen. Figures come from the simulation's ground truth (true cable force, true
//! harness height), not from what the loop measured.
//!
//! Scenarios: a fall (legs give way over `patient.fall_time_s`) with the arrest on and with
//! `fall.enabled = false` (the loop as it was: force control, and whatever the other
//! detectors do); a stumble; sitting down and standing up; long walks at given gaits, where
//! any `FALL` is a false arrest.

use anyhow::Result;
use bws_config::Config;
use bws_messages::{flags, LoopState};
use bws_sim::PatientEvent;

/// Time of the ramp to the support, s.
pub const RAMP_S: f64 = 3.0;
/// Standing before the script starts, s.
pub const SETTLE_S: f64 = 2.0;

/// What one scenario measured.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FallFigures {
    /// Support, N.
    pub support_n: f64,
    /// Body weight, N.
    pub weight_n: f64,
    /// First `FALL` after the script started, s after its start.
    pub detected_s: Option<f64>,
    /// Harness drop below its height at the script's start, at its lowest, m (true height).
    pub max_drop_m: f64,
    /// The largest drop before any lowering, m (true height).
    pub held_drop_m: f64,
    /// The harness' downward speed when the fall was detected, m/s.
    pub speed_at_detection_m_per_s: Option<f64>,
    /// Harness drop when the fall was detected, m.
    pub drop_at_detection_m: Option<f64>,
    /// Peak true cable force after the script started, N.
    pub peak_force_n: f64,
    /// Harness drop at the end, m.
    pub final_drop_m: f64,
    /// True cable force at the end, N.
    pub final_force_n: f64,
    /// Latched flags seen after the script started (besides `FALL`).
    pub other_faults: u32,
    /// Loop state at the end.
    pub final_state: Option<LoopState>,
    /// Lowering: time from the command to the floor (`fall.lowered_force_n`), s.
    pub lowered_after_s: Option<f64>,
    /// Peak true cable force while lowering, N.
    pub lowering_peak_force_n: f64,
}

impl FallFigures {
    /// Peak force over body weight.
    pub fn peak_over_bw(&self) -> f64 {
        self.peak_force_n / self.weight_n
    }
}

/// A scripted scenario: events at times after the settle phase, for `duration_s` (after the
/// settle phase), optionally lowering at `lower_m_per_s` once the fall is held `lower_after_s`.
#[derive(Debug, Clone)]
pub struct Scenario {
    /// Support as a share of body weight.
    pub support_fraction: f64,
    /// (time after start, event).
    pub events: Vec<(f64, PatientEvent)>,
    /// Length after start, s.
    pub duration_s: f64,
    /// Lower the patient this long after a detected fall, s, at this rate, m/s.
    pub lower: Option<(f64, f64)>,
    /// (time after start, fault) injected into the simulated SEA.
    pub faults: Vec<(f64, bws_sim::sea::FaultSpec)>,
    /// The mass the therapist entered, kg (`None`: the simulated patient's own, `[patient]`);
    /// the support is a share of the entered weight, as the supervisor computes it.
    pub entered_mass_kg: Option<f64>,
    /// The fall limit, m (`None`: `fall.default_limit_m`).
    pub fall_limit_m: Option<f64>,
}

impl Scenario {
    /// `events` at `support_fraction` for `duration_s`, the patient entered as the world's,
    /// the default fall limit, no lowering, no fault.
    pub fn new(support_fraction: f64, events: Vec<(f64, PatientEvent)>, duration_s: f64) -> Self {
        Scenario {
            support_fraction,
            events,
            duration_s,
            lower: None,
            faults: vec![],
            entered_mass_kg: None,
            fall_limit_m: None,
        }
    }
}

/// Runs a scenario on `cfg` (its `[fall]` decides whether the arrest is on).
pub fn run(cfg: &Config, sc: &Scenario) -> Result<FallFigures> {
    let dt = cfg.loop_.dt_s();
    let (mut e, inputs) = crate::assemble::simulated(cfg, cfg.controller.kind)?;
    let weight = cfg.patient.weight_n();
    let patient = bws_messages::PatientSettings {
        mass_kg: sc.entered_mass_kg.unwrap_or(cfg.patient.mass_kg),
        fall_limit_m: sc.fall_limit_m.unwrap_or(cfg.fall.default_limit_m),
    };
    let target = sc.support_fraction * patient.mass_kg * bws_config::G;
    let t0 = RAMP_S + SETTLE_S;
    let n = ((t0 + sc.duration_s) / dt).round() as usize;
    let mut fig = FallFigures {
        support_n: target,
        weight_n: weight,
        ..FallFigures::default()
    };
    let mut events = sc.events.clone();
    events.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut next = 0;
    let mut z0 = 0.0;
    let mut prev_drop = 0.0;
    let mut lower_sent: Option<f64> = None;
    for i in 0..n {
        let t = i as f64 * dt;
        crate::assemble::offline_supervisor(&mut e, i, dt, target, RAMP_S, patient);
        while next < events.len() && t >= t0 + events[next].0 - dt / 2.0 {
            let _ = inputs.event(events[next].1);
            next += 1;
        }
        for (at, f) in &sc.faults {
            if (t - t0 - at).abs() < dt / 2.0 {
                let _ = inputs.inject(*f);
            }
        }
        if let (Some((after, rate)), Some(d), None) = (sc.lower, fig.detected_s, lower_sent) {
            if t >= t0 + d + after && e.lower(crate::assemble::OFFLINE_EPOCH, rate).is_ok() {
                lower_sent = Some(t);
            }
        }
        let s = e.tick(t, false);
        let sim = e.hardware();
        if (t - t0).abs() < dt / 2.0 {
            z0 = sim.harness_m;
        }
        if t < t0 {
            continue;
        }
        let drop = z0 - sim.harness_m;
        if s.flags & flags::FALL != 0 && fig.detected_s.is_none() {
            fig.detected_s = Some(t - t0);
            fig.drop_at_detection_m = Some(drop);
            fig.speed_at_detection_m_per_s = Some((drop - prev_drop) / dt);
        }
        prev_drop = drop;
        fig.other_faults |= s.flags & flags::LATCHED & !flags::FALL;
        fig.max_drop_m = fig.max_drop_m.max(drop);
        if let Some(ts) = lower_sent {
            if fig.lowered_after_s.is_none() {
                fig.lowering_peak_force_n = fig.lowering_peak_force_n.max(sim.true_force_n);
                if s.state == LoopState::Arrested {
                    fig.lowered_after_s = Some(t - ts);
                }
            }
        } else {
            fig.peak_force_n = fig.peak_force_n.max(sim.true_force_n);
            fig.held_drop_m = fig.held_drop_m.max(drop);
        }
        fig.final_drop_m = drop;
        fig.final_force_n = sim.true_force_n;
        fig.final_state = Some(s.state);
    }
    Ok(fig)
}

/// The configuration with fall detection on or off.
pub fn with_arrest(cfg: &Config, on: bool) -> Config {
    let mut c = cfg.clone();
    c.fall.enabled = on;
    c
}

/// The fall scenario of the report: the legs give way at `t = 0.5 s`, 3 s to settle.
pub fn fall(support_fraction: f64, fall_time_s: f64) -> Scenario {
    Scenario::new(
        support_fraction,
        vec![(0.5, PatientEvent::Fall(fall_time_s))],
        3.5,
    )
}

/// A walk of `seconds` at the configured gait (the caller sets cadence and amplitude).
pub fn walk(support_fraction: f64, seconds: f64) -> Scenario {
    Scenario::new(
        support_fraction,
        vec![(0.0, PatientEvent::Walking)],
        seconds,
    )
}

/// The configuration walking at `cadence` steps/s with `amplitude` m.
pub fn gait(cfg: &Config, cadence: f64, amplitude: f64) -> Config {
    let mut c = cfg.clone();
    c.patient.cadence_steps_per_s = cadence;
    c.patient.amplitude_m = amplitude;
    c
}

/// Every figure of `bws-control-loop fall-report`.
#[derive(Debug, Clone)]
pub struct Report {
    /// (support fraction, without arrest, with arrest).
    pub falls: Vec<(f64, FallFigures, FallFigures)>,
    /// (catch_payout_share, figures) of a fall at 30 %.
    pub tradeoff: Vec<(f64, FallFigures)>,
    /// A stumble at 30 %.
    pub stumble: FallFigures,
    /// Sitting down and standing up at the pretension (an announced sit: the fall limit is not
    /// armed there).
    pub sit: FallFigures,
    /// Falls at low support, with the bound of each ([`support_table`]).
    pub support_rows: Vec<SupportRow>,
    /// (support, mass kg, from walking, figures) of unannounced sits, held and lowered.
    pub sits: Vec<(f64, f64, bool, FallFigures)>,
    /// (world kg, entered kg, figures) of falls at 220 N with a right and a wrong entry.
    pub entries: Vec<(f64, f64, FallFigures)>,
    /// (cadence, amplitude, figures) of the long walks at 30 %.
    pub walks: Vec<(f64, f64, FallFigures)>,
    /// A fall at 30 % lowered at 5 cm/s after 1 s.
    pub lowered: FallFigures,
}

/// Runs the report's scenarios; walks last `walk_s`.
pub fn report(cfg: &Config, walk_s: f64) -> Result<Report> {
    let ft = cfg.patient.fall_time_s;
    let mut falls = Vec::new();
    for sf in [0.3, 0.15] {
        let off = run(&with_arrest(cfg, false), &fall(sf, ft))?;
        let on = run(cfg, &fall(sf, ft))?;
        falls.push((sf, off, on));
    }
    let mut tradeoff = Vec::new();
    for share in [0.0, 0.3, 0.5, 0.7, 1.0] {
        let mut c = cfg.clone();
        c.fall.catch_payout_share = share;
        tradeoff.push((share, run(&c, &fall(0.3, ft))?));
    }
    let stumble = run(
        cfg,
        &Scenario::new(
            0.3,
            vec![(0.5, PatientEvent::Stumble(cfg.patient.stumble_time_s))],
            3.0,
        ),
    )?;
    let sit = run(
        cfg,
        &Scenario::new(
            cfg.supervisor.pretension_n / cfg.patient.weight_n(),
            vec![
                (0.0, PatientEvent::Sit(cfg.patient.sit_time_s)),
                (6.0, PatientEvent::Stand(cfg.patient.sit_time_s)),
            ],
            10.0,
        ),
    )?;
    let support_rows = support_table(cfg)?;
    let mut sits = Vec::new();
    for (sf, m) in [(0.1, 75.0), (0.2, 75.0), (0.3, 75.0), (0.45, 50.0)] {
        let mut c = cfg.clone();
        c.patient.mass_kg = m;
        for walking in [false, true] {
            sits.push((sf, m, walking, self::sit(&c, sf, walking)?));
        }
    }
    let mut entries = Vec::new();
    for e in [95.0, 76.0, 114.0, 75.0] {
        entries.push((95.0, e, entered(cfg, 95.0, e)?));
    }
    let mut walks = Vec::new();
    for (cadence, amp) in [(1.8, 0.025), (2.5, 0.04)] {
        walks.push((
            cadence,
            amp,
            run(&gait(cfg, cadence, amp), &walk(0.3, walk_s))?,
        ));
    }
    let mut sc = fall(0.3, ft);
    sc.lower = Some((1.0, 0.05));
    sc.duration_s = 40.0;
    let lowered = run(cfg, &sc)?;
    Ok(Report {
        falls,
        tradeoff,
        stumble,
        sit,
        walks,
        lowered,
        support_rows,
        sits,
        entries,
    })
}

/// The supports and masses of the low-support table (issue 24).
pub const TABLE_SUPPORTS: [f64; 5] = [0.10, 0.15, 0.20, 0.30, 0.45];
/// See [`TABLE_SUPPORTS`], kg.
pub const TABLE_MASSES_KG: [f64; 3] = [50.0, 75.0, 110.0];
/// The take-up rate the table compares with today's catch, 1/s (`fall.catch_take_up_per_s`).
pub const TABLE_TAKE_UP_PER_S: f64 = 10.0;

/// One row of the low-support table: a fall at `support_fraction` of a `mass_kg` patient.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SupportRow {
    /// Support, share of body weight.
    pub support_fraction: f64,
    /// The patient's mass, kg (entered as it is).
    pub mass_kg: f64,
    /// With the configured arrest; `None` where the support is above `supervisor.max_support_n`.
    pub configured: Option<FallFigures>,
    /// With the take-up of the spring's travel while catching ([`TABLE_TAKE_UP_PER_S`]).
    pub take_up: Option<FallFigures>,
    /// The least drop the unit's physics allow, m ([`drop_bound`]).
    pub bound_m: Option<f64>,
}

/// The least drop any arrest could achieve on this unit, m, from a fall detected at
/// `drop_at_detection_m` while descending at `v_m_per_s`: the winch winds the spring's travel
/// left in at its top speed from the detection on (`r / K_g · G(0) · limits.max_command_v`,
/// no motor lag: optimistic), while the body accelerates at the least it can with the legs
/// gone (`g - spring force at its end / m`); once the travel is closed the cable decelerates
/// the body at the most `fall.peak_force_pct_bw` allows (`(peak - 100 %) · g`). The contact
/// with the end stop is taken as soft (no impact): no real arrest does better.
pub fn drop_bound(
    cfg: &Config,
    support_fraction: f64,
    mass_kg: f64,
    drop_at_detection_m: f64,
    v_m_per_s: f64,
) -> f64 {
    let g = bws_config::G;
    let w = mass_kg * g;
    let ks = cfg.plant.spring_n_per_m;
    let spring_max = ks * cfg.limits.sensor_range_m;
    let travel = (cfg.limits.sensor_range_m - support_fraction * w / ks).max(0.0);
    let a = (g - spring_max / mass_kg).max(0.0);
    let v_winch = crate::engine::cable_speed_per_volt(&cfg.plant).unwrap_or(f64::INFINITY)
        * cfg.limits.max_command_v;
    // travel = (v_winch + v) t + a t² / 2
    let (b, c) = (v_winch + v_m_per_s, -travel);
    let t = if a > 0.0 {
        (-b + (b * b - 2.0 * a * c).sqrt()) / a
    } else {
        travel / b
    };
    let before = v_m_per_s * t + 0.5 * a * t * t;
    let v_contact = v_m_per_s + a * t;
    let decel = (cfg.fall.peak_force_pct_bw / 100.0 - 1.0) * g;
    drop_at_detection_m + before + v_contact * v_contact / (2.0 * decel)
}

/// The low-support table: falls at [`TABLE_SUPPORTS`] of [`TABLE_MASSES_KG`] patients with the
/// configured arrest and with the take-up, and the physical bound of each.
pub fn support_table(cfg: &Config) -> Result<Vec<SupportRow>> {
    let mut rows = Vec::new();
    for sf in TABLE_SUPPORTS {
        for m in TABLE_MASSES_KG {
            let mut c = cfg.clone();
            c.patient.mass_kg = m;
            let mut row = SupportRow {
                support_fraction: sf,
                mass_kg: m,
                configured: None,
                take_up: None,
                bound_m: None,
            };
            if sf * c.patient.weight_n() <= c.supervisor.max_support_n {
                let f = run(&c, &fall(sf, c.patient.fall_time_s))?;
                let mut t = c.clone();
                t.fall.catch_take_up_per_s = TABLE_TAKE_UP_PER_S;
                row.take_up = Some(run(&t, &fall(sf, c.patient.fall_time_s))?);
                row.bound_m = match (f.drop_at_detection_m, f.speed_at_detection_m_per_s) {
                    (Some(d), Some(v)) => Some(drop_bound(cfg, sf, m, d, v)),
                    _ => None,
                };
                row.configured = Some(f);
            }
            rows.push(row);
        }
    }
    Ok(rows)
}

/// An unannounced sit, from standing or from walking: held near the fall limit, then lowered
/// onto the seat at 5 cm/s.
pub fn sit(cfg: &Config, support_fraction: f64, walking: bool) -> Result<FallFigures> {
    let mut events = vec![];
    let t_sit = if walking {
        events.push((0.0, PatientEvent::Walking));
        3.0
    } else {
        0.0
    };
    events.push((t_sit, PatientEvent::Sit(cfg.patient.sit_time_s)));
    let mut sc = Scenario::new(support_fraction, events, t_sit + 40.0);
    sc.lower = Some((2.0, 0.05));
    run(cfg, &sc)
}

/// A fall at 220 N of a `world_kg` patient entered as `entered_kg`.
pub fn entered(cfg: &Config, world_kg: f64, entered_kg: f64) -> Result<FallFigures> {
    let mut c = cfg.clone();
    c.patient.mass_kg = world_kg;
    let mut sc = fall(220.0 / (entered_kg * bws_config::G), c.patient.fall_time_s);
    sc.entered_mass_kg = Some(entered_kg);
    run(&c, &sc)
}

/// Why a held cable cannot catch a fall at 30 % gently on this unit: the spring's travel left,
/// the end stop's static sag, and the peak of a step load on it (undamped), N and m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Physics {
    /// Spring stretch at the support, m, of its travel.
    pub stretch_m: f64,
    /// Travel, m.
    pub travel_m: f64,
    /// What the spring carries at the end of its travel, N.
    pub spring_max_n: f64,
    /// The end stop's sag under the whole weight, m.
    pub end_stop_sag_m: f64,
    /// Peak force when the weight's remainder lands on the end stop as a step, N.
    pub step_peak_n: f64,
}

/// [`Physics`] of the configured unit at `support_fraction`.
pub fn physics(cfg: &Config, support_fraction: f64) -> Physics {
    let ks = cfg.plant.spring_n_per_m;
    let travel = cfg.limits.sensor_range_m;
    let w = cfg.patient.weight_n();
    let spring_max = ks * travel;
    let rest = (w - spring_max).max(0.0);
    Physics {
        stretch_m: support_fraction * w / ks,
        travel_m: travel,
        spring_max_n: spring_max,
        end_stop_sag_m: rest / cfg.sea.end_stop_n_per_m,
        step_peak_n: spring_max + 2.0 * rest,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> Config {
        bws_config::default_config().expect("config")
    }

    #[test]
    fn a_fall_at_30_percent_is_caught_within_10_cm_where_force_control_reaches_the_floor() {
        let c = cfg();
        let off = run(&with_arrest(&c, false), &fall(0.3, c.patient.fall_time_s)).expect("run");
        assert!(off.detected_s.is_none());
        // The force controller pays the cable out at the support force: onto the floor.
        assert!(off.max_drop_m > 0.8 && off.peak_over_bw() < 0.35, "{off:?}");
        let on = run(&c, &fall(0.3, c.patient.fall_time_s)).expect("run");
        let d = on.detected_s.expect("detected");
        // Within 250 ms of the legs starting to give way, at about 2 cm.
        assert!(d > 0.5 && d < 0.75, "{on:?}");
        assert!(on.drop_at_detection_m.expect("drop") < 0.03, "{on:?}");
        assert!(on.max_drop_m <= 0.10, "{on:?}");
        // Above the 1.3 × body weight goal (see `physics`), below a held cable's 2 ×.
        let held = physics(&c, 0.3).step_peak_n;
        assert!(
            on.peak_force_n < 1.1 * held && on.peak_over_bw() < 1.8,
            "{on:?}"
        );
        assert_eq!(on.final_state, Some(LoopState::Arrested), "{on:?}");
        // Held: the patient hangs in the harness with the whole weight on the cable.
        assert!(
            (on.final_force_n - on.weight_n).abs() < 0.05 * on.weight_n,
            "{on:?}"
        );
    }

    #[test]
    fn paying_out_more_while_catching_trades_drop_for_peak_force() {
        let c = cfg();
        let mut prev: Option<FallFigures> = None;
        for share in [0.0, 0.5, 1.0] {
            let mut k = c.clone();
            k.fall.catch_payout_share = share;
            let f = run(&k, &fall(0.3, c.patient.fall_time_s)).expect("run");
            if let Some(p) = prev {
                assert!(f.max_drop_m > p.max_drop_m && f.peak_force_n < p.peak_force_n);
            }
            prev = Some(f);
        }
    }

    #[test]
    fn a_sensor_glitch_is_a_sensor_fault_not_a_fall() {
        // +15 N in one sample reads as 3 cm of sudden drop, and its end as 3 cm of rise: the
        // glitch detector holds the cable, and the fall detector reads nothing from a reading
        // the loop distrusts.
        let c = cfg();
        let jump = bws_sim::sea::FaultSpec {
            kind: bws_sim::sea::FaultKind::Jump,
            magnitude: 15.0,
            delay_s: 0.0,
            duration_s: 0.0,
        };
        let sc = Scenario {
            faults: vec![
                (0.5, jump),
                (
                    1.0,
                    bws_sim::sea::FaultSpec {
                        kind: bws_sim::sea::FaultKind::Clear,
                        ..jump
                    },
                ),
            ],
            ..Scenario::new(100.0 / c.patient.weight_n(), vec![], 2.0)
        };
        let f = run(&c, &sc).expect("run");
        assert_ne!(
            f.other_faults & flags::SENSOR_RATE,
            0,
            "{:?}",
            flags::names(f.other_faults)
        );
        assert!(f.detected_s.is_none(), "{f:?}");
    }

    #[test]
    fn a_stumble_that_recovers_is_held_never_lifted() {
        let c = cfg();
        let sc = Scenario::new(
            0.3,
            vec![(0.5, PatientEvent::Stumble(c.patient.stumble_time_s))],
            3.0,
        );
        let f = run(&c, &sc).expect("run");
        assert!(f.max_drop_m < 0.10, "{f:?}");
        // The legs are back: the harness is not above where the patient stood.
        assert!(f.final_drop_m > -0.01, "{f:?}");
    }

    #[test]
    fn without_the_arrest_a_fall_at_15_percent_reaches_the_floor() {
        // The force controller pays the cable out to keep 15 % while the patient falls.
        let c = cfg();
        let off = run(&with_arrest(&c, false), &fall(0.15, c.patient.fall_time_s)).expect("run");
        assert!(off.detected_s.is_none());
        assert!(off.max_drop_m > 0.5, "{off:?}");
        let on = run(&c, &fall(0.15, c.patient.fall_time_s)).expect("run");
        assert!(
            on.detected_s.is_some() && on.max_drop_m < 0.5 * off.max_drop_m,
            "{on:?}"
        );
    }

    /// A fall at 30 % caught and held, lowered at 5 cm/s from 1 s after the catch; the
    /// sensor's reading missing (NaN) for 0.5 s from 3 s into the lowering; the loop reset
    /// (keeping the fall) 2 s after the dropout began, and the lowering commanded again 0.5 s
    /// later. Returns the samples and the true harness heights from the dropout on, the
    /// index of the reset and the body weight.
    fn lowering_through_a_dropout(c: &Config) -> (Vec<bws_messages::Sample>, Vec<f64>, usize) {
        use bws_sim::sea::{FaultKind, FaultSpec};
        let dt = c.loop_.dt_s();
        let (mut e, inputs) = crate::assemble::simulated(c, c.controller.kind).expect("sim");
        let patient = bws_messages::PatientSettings {
            mass_kg: c.patient.mass_kg,
            fall_limit_m: c.fall.default_limit_m,
        };
        let target = 0.3 * c.patient.weight_n();
        let epoch = crate::assemble::OFFLINE_EPOCH;
        let t0 = RAMP_S + SETTLE_S;
        let (mut lowering, mut dropout, mut reset) = (None, None, None);
        let (mut samples, mut heights) = (vec![], vec![]);
        let mut reset_at = 0;
        for i in 0..((t0 + 40.0) / dt) as usize {
            let t = i as f64 * dt;
            crate::assemble::offline_supervisor(&mut e, i, dt, target, RAMP_S, patient);
            if (t - t0 - 0.5).abs() < dt / 2.0 {
                inputs
                    .event(PatientEvent::Fall(c.patient.fall_time_s))
                    .expect("fall");
            }
            let held = e.state() == LoopState::Arrested;
            if held && lowering.is_none() && t > t0 + 2.0 {
                e.lower(epoch, 0.05).expect("lower");
                lowering = Some(t);
            }
            if lowering.is_some_and(|l| t >= l + 3.0) && dropout.is_none() {
                let spec = FaultSpec {
                    kind: FaultKind::Dropout,
                    magnitude: 0.0,
                    delay_s: 0.0,
                    duration_s: 0.5,
                };
                inputs.inject(spec).expect("dropout");
                dropout = Some(t);
            }
            if dropout.is_some_and(|d| t >= d + 2.0) && reset.is_none() {
                e.reset_keeping_fall(epoch).expect("reset keeping the fall");
                assert_eq!(e.latched_faults(), flags::FALL);
                reset = Some(t);
                reset_at = samples.len();
            }
            if reset.is_some_and(|r| (t - r - 0.5).abs() < dt / 2.0) {
                e.lower(epoch, 0.05).expect("lowering again");
            }
            let s = e.tick(t, false);
            if dropout.is_some() {
                samples.push(s);
                heights.push(e.hardware().harness_m);
            }
        }
        (samples, heights, reset_at)
    }

    #[test]
    fn a_sensor_dropout_while_lowering_holds_the_cable_until_a_reset_that_keeps_the_fall() {
        // SAFETY rows 56 and 57. Without row 57's fix the arrest went on commanding the
        // motor on the frozen reading (a lowering whose floor is never read); without row
        // 56's there is no reset that keeps the fall, and none after which the lowering goes
        // on.
        let c = cfg();
        let (s, z, reset) = lowering_through_a_dropout(&c);
        let faulted = &s[..reset];
        assert!(faulted
            .iter()
            .skip(1)
            .all(|x| x.flags & flags::SENSOR_FAULT != 0 && x.command_v == 0.0));
        let moved = z[..reset]
            .iter()
            .fold(0.0_f64, |m, h| m.max((h - z[0]).abs()));
        assert!(
            moved < 0.01,
            "the harness moved {moved} m while held on a NaN reading"
        );
        // The reset: nothing moves until the lowering is commanded again 0.5 s later.
        let quiet = &z[reset..reset + 500];
        let jump = quiet
            .iter()
            .fold(0.0_f64, |m, h| m.max((h - z[reset]).abs()));
        assert!(jump < 0.005, "the harness moved {jump} m at the reset");
        assert!(s[reset..].iter().all(|x| x.flags & flags::FALL != 0));
        // Only the fall and its own companions (the sensor at its end under the hanging
        // body) are latched from the reset on.
        let own = flags::FALL_HELD;
        let other = s[reset..]
            .iter()
            .find(|x| x.flags & flags::LATCHED & !own != 0);
        assert!(other.is_none(), "{other:?}");
        // Then lowered on to the floor.
        let last = s.last().expect("samples");
        assert_eq!(last.state, LoopState::Arrested, "on the floor: {last:?}");
        assert!(last.force_n < c.fall.lowered_force_n + 5.0, "{last:?}");
        let floor = z.last().expect("heights") - z[0];
        assert!(floor < -0.3, "lowered on by {floor} m");
    }

    #[test]
    fn a_caught_patient_is_lowered_to_the_floor_at_the_rate() {
        let c = cfg();
        let mut sc = fall(0.3, c.patient.fall_time_s);
        sc.lower = Some((1.0, 0.05));
        sc.duration_s = 40.0;
        let f = run(&c, &sc).expect("run");
        let t = f.lowered_after_s.expect("lowered");
        // From the held height to the floor (0.9 m below standing) at 5 cm/s, then the
        // spring and end stop unloading (W on them) down to fall.lowered_force_n.
        let held_drop = 0.074;
        let unload = (0.5 - c.fall.lowered_force_n / 460.0) + (f.weight_n - 230.0) / 15_000.0;
        let want = (c.patient.floor_drop_m - held_drop + unload) / 0.05;
        assert!((t - want).abs() < 0.3 * want, "{t} s vs {want} s: {f:?}");
        assert!(f.lowering_peak_force_n < 1.1 * f.weight_n, "{f:?}");
        assert!(f.final_force_n < c.fall.lowered_force_n + 5.0, "{f:?}");
        assert!(
            (f.final_drop_m - c.patient.floor_drop_m).abs() < 0.05,
            "{f:?}"
        );
    }

    #[test]
    fn an_unannounced_sit_is_held_near_the_fall_limit_and_lowered_onto_the_seat() {
        // Sitting down straight from standing or from walking, at every support from 10 to
        // 45 %: the harness passes the fall limit (or, from walking, the motion test fires
        // first) and the loop holds the patient there, taking up the spring's stretch, never
        // above the peak force; lowering then lets them down onto the seat (SAFETY row 43).
        let c = cfg();
        let limit = c.fall.default_limit_m;
        for (sf, m) in FALSE_ARREST_ROWS {
            for walking in [false, true] {
                let mut g = c.clone();
                g.patient.mass_kg = m;
                let t_sit = if walking { 3.0 } else { 0.0 };
                let f = sit(&g, sf, walking).expect("run");
                let what = format!("{sf} walking {walking}: {f:?}");
                let at = f.drop_at_detection_m.expect("held");
                assert!(at < limit + 0.015, "{what}");
                assert!(f.detected_s.expect("held") > t_sit, "{what}");
                // Where the physics allow (30 % and up) it is held within 3 cm of the limit;
                // at 10-20 % the spring's travel is taken up while the patient sinks.
                let bound = if sf >= 0.3 { limit + 0.03 } else { 0.25 };
                assert!(f.held_drop_m < bound, "{what}");
                // The fall limit's hold stays below the arrest's force limit; a sit from walking
                // is caught by the motion test first, and its catch peaks at up to 1.45 × BW.
                let peak = if walking {
                    1.6
                } else {
                    1.05 * c.fall.peak_force_pct_bw / 100.0
                };
                assert!(f.peak_over_bw() < peak, "{what}");
                // Lowered onto the seat (sit_depth_m below standing), the seat carries them.
                assert!(f.lowered_after_s.is_some(), "{what}");
                assert!(
                    (f.final_drop_m - c.patient.sit_depth_m).abs() < 0.03,
                    "{what}"
                );
                assert!(f.final_force_n < c.fall.lowered_force_n + 5.0, "{what}");
            }
        }
    }

    #[test]
    fn an_announced_sit_at_the_pretension_is_no_fall() {
        // The therapist lets a patient sit by unloading to the pretension first: the fall
        // limit is not armed there, and a sit is too slow for the motion test.
        let c = cfg();
        let sf = c.supervisor.pretension_n / c.patient.weight_n();
        let sc = Scenario::new(
            sf,
            vec![
                (0.0, PatientEvent::Sit(c.patient.sit_time_s)),
                (6.0, PatientEvent::Stand(c.patient.sit_time_s)),
            ],
            10.0,
        );
        let f = run(&c, &sc).expect("run");
        assert!(f.detected_s.is_none(), "{f:?}");
        assert!((f.max_drop_m - c.patient.sit_depth_m).abs() < 0.02, "{f:?}");
        assert!(f.final_drop_m.abs() < 0.01, "{f:?}");
    }

    /// The supports of the false-arrest checks, with a patient the unit can carry there (the
    /// unit carries at most 225 N: 45 % of 50 kg, 30 % of 75 kg).
    const FALSE_ARREST_ROWS: [(f64, f64); 4] =
        [(0.1, 75.0), (0.2, 75.0), (0.3, 75.0), (0.45, 50.0)];

    #[test]
    fn ten_minutes_of_walking_at_either_gait_is_not_a_fall_at_any_support() {
        // The two gaits, 10 simulated minutes each, at 10 to 45 % support and with the
        // fall limit at its smallest (fall.min_limit_m): 4.8 M periods in all (the crate is
        // optimized in test builds: a few seconds).
        let c = cfg();
        for (sf, m) in FALSE_ARREST_ROWS {
            for (cadence, amplitude) in [(1.8, 0.025), (2.5, 0.04)] {
                if m < 60.0 && amplitude > 0.03 {
                    // 4 cm at 2.5 steps/s takes m·A·ω² = 494 N of leg force swing on a 50 kg
                    // body; at 45 % its legs carry 270 N: the simulated body leaves the ground
                    // every step and comes down in free fall, which the motion test reads as a
                    // fall (issue 24's closing note). Not a gait, a hop.
                    continue;
                }
                let mut g = gait(&c, cadence, amplitude);
                g.patient.mass_kg = m;
                let mut sc = walk(sf, 600.0);
                sc.fall_limit_m = Some(c.fall.min_limit_m);
                let f = run(&g, &sc).expect("run");
                let what = format!("{sf} of {m} kg, {cadence} steps/s, {amplitude} m: {f:?}");
                assert!((f.max_drop_m - amplitude).abs() < 0.01, "it walked: {what}");
                assert!(f.detected_s.is_none(), "{what}");
                assert_eq!(
                    f.other_faults,
                    0,
                    "{:?} {what}",
                    flags::names(f.other_faults)
                );
            }
        }
    }

    #[test]
    fn a_stumble_at_any_support_is_held_and_never_lifts() {
        let c = cfg();
        for (sf, m) in FALSE_ARREST_ROWS {
            let mut g = c.clone();
            g.patient.mass_kg = m;
            let mut sc = Scenario::new(
                sf,
                vec![(0.5, PatientEvent::Stumble(c.patient.stumble_time_s))],
                3.0,
            );
            sc.fall_limit_m = Some(c.fall.min_limit_m);
            let f = run(&g, &sc).expect("run");
            assert!(
                f.final_drop_m > -0.01,
                "never above where they stood: {f:?}"
            );
            // It falls freely while the legs are gone (0.15 s: 10 cm at 10 %), no further.
            let free = 0.5 * bws_config::G * (1.0 - sf) * c.patient.stumble_time_s.powi(2);
            assert!(f.max_drop_m < free + 0.05, "{sf} of {m} kg: {f:?}");
        }
    }

    #[test]
    fn the_bound_is_below_every_drop_and_above_the_drop_at_detection() {
        // No arrest beats physics: each row's drop (configured and with the take-up) is above
        // its bound, the bound above what had fallen when the fall was detected; at low
        // support the bound is above the default fall limit (the physics do not allow 7 cm).
        let c = cfg();
        for sf in [0.15, 0.3] {
            let mut g = c.clone();
            g.patient.mass_kg = 75.0;
            let f = run(&g, &fall(sf, c.patient.fall_time_s)).expect("run");
            let (d, v) = (
                f.drop_at_detection_m.expect("d"),
                f.speed_at_detection_m_per_s.expect("v"),
            );
            let b = drop_bound(&c, sf, 75.0, d, v);
            assert!(b > d && b < f.max_drop_m, "{sf}: bound {b} m, {f:?}");
            if sf < 0.2 {
                assert!(b > c.fall.default_limit_m, "{sf}: bound {b} m");
            }
        }
        // The analytic bound by hand at 15 % of 75 kg, detected at 1.9 cm and 0.3 m/s: travel
        // 0.5 - 110.3/460 = 0.260 m; a = 9.807 - 230/75 = 6.74 m/s²; winch 4.75 m/s: t = 49.6
        // ms, 2.3 cm more, 0.634 m/s at contact, stopped at 0.3 g in 6.8 cm: 11.0 cm.
        let b = drop_bound(&c, 0.15, 75.0, 0.019, 0.3);
        assert!((b - 0.110).abs() < 0.002, "{b}");
    }

    #[test]
    fn a_wrong_weight_entry_costs_drop_or_peak_and_the_right_one_meets_the_figures() {
        // The world's patient is 95 kg. Entered right, the arrest meets its figures; entered
        // 20 % low (or as the configuration's 75 kg, the loop before issue 24) it drops about
        // twice as far; 20 % high it catches harder (SAFETY row 41).
        let c = cfg();
        let right = entered(&c, 95.0, 95.0).expect("run");
        let low = entered(&c, 95.0, 76.0).expect("run");
        let high = entered(&c, 95.0, 114.0).expect("run");
        assert!(right.max_drop_m < 0.12, "{right:?}");
        assert!(
            low.max_drop_m > 1.5 * right.max_drop_m,
            "{low:?} vs {right:?}"
        );
        assert!(
            high.peak_over_bw() > right.peak_over_bw(),
            "{high:?} vs {right:?}"
        );
    }
}
