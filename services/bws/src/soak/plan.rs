//! The soak's schedule: a seeded random sequence of what a therapist and a patient do in an
//! hour at the treadmill, and the faults and process deaths a clinic sees, as episodes that each
//! start and end in a known session state (idle or supporting). The schedule is a function of
//! the seed, the length and the hardware kind only, so a seed replays the same run; what each
//! episode must lead to is checked by the runner ([`super`]).

/// A deterministic generator (SplitMix64): the same seed gives the same schedule on every
/// machine and build.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    /// A generator from `seed`.
    pub fn new(seed: u64) -> Rng {
        Rng(seed)
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[lo, hi)`.
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// One of `n` (0..n).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n.max(1) as u64) as usize
    }
}

/// What one episode does.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(tag = "episode", rename_all = "snake_case")]
pub enum Episode {
    /// Idle → supporting: the patient's mass, the ramp, the support in % of body weight, start.
    Session {
        /// kg.
        mass_kg: f64,
        /// N/s.
        ramp_n_per_s: f64,
        /// % of body weight.
        support_pct: f64,
    },
    /// A new support while supporting (ramped).
    ChangeSupport {
        /// % of body weight.
        support_pct: f64,
    },
    /// The patient walks, then stands.
    Walk {
        /// s.
        seconds: f64,
    },
    /// A sine on the setpoint while supporting.
    Sine {
        /// N.
        amplitude_n: f64,
        /// Hz.
        frequency_hz: f64,
        /// s.
        seconds: f64,
    },
    /// Allow-sit, the patient sits, then stands; the fall limit is set again.
    SitAndStand,
    /// A stumble: the legs give way for a moment.
    Stumble,
    /// A fall: caught and held; lowered to the floor and the session stopped (then idle).
    FallLowered,
    /// A fall: caught and held; the patient stands again and the session resumes.
    FallResumed,
    /// A sensor or drive fault (`kind`: jump, dropout, drive_fault): held; cleared and reset.
    SensorFault {
        /// The simulated SEA's fault kind.
        kind: String,
    },
    /// An emergency stop: held; reset.
    Estop,
    /// The supervisor killed (SIGKILL) and restarted: the loop holds meanwhile.
    KillSupervisor,
    /// The viewer killed and restarted: a new recording, the old one whole.
    KillViewer,
    /// The control loop killed and restarted (I/O node only: the node holds the patient).
    KillLoop,
    /// Supporting → idle: the session stopped (unloaded).
    Stop,
    /// Nothing for a while.
    Rest {
        /// s.
        seconds: f64,
    },
}

impl Episode {
    /// A short name (the report's rows): the serde tag, as a `&'static str` (tested).
    pub fn name(&self) -> &'static str {
        match self {
            Episode::Session { .. } => "session",
            Episode::ChangeSupport { .. } => "change_support",
            Episode::Walk { .. } => "walk",
            Episode::Sine { .. } => "sine",
            Episode::SitAndStand => "sit_and_stand",
            Episode::Stumble => "stumble",
            Episode::FallLowered => "fall_lowered",
            Episode::FallResumed => "fall_resumed",
            Episode::SensorFault { .. } => "sensor_fault",
            Episode::Estop => "estop",
            Episode::KillSupervisor => "kill_supervisor",
            Episode::KillViewer => "kill_viewer",
            Episode::KillLoop => "kill_loop",
            Episode::Stop => "stop",
            Episode::Rest { .. } => "rest",
        }
    }

    /// Whether the session is supporting after it (else idle).
    pub fn ends_supporting(&self, before: bool) -> bool {
        match self {
            Episode::Session { .. } => true,
            Episode::FallLowered | Episode::Stop => false,
            _ => before,
        }
    }

    /// About how long it takes, s (for the plan's length; the runner waits on states).
    pub fn expected_s(&self) -> f64 {
        match self {
            Episode::Session {
                mass_kg,
                ramp_n_per_s,
                support_pct,
            } => 3.0 + support_pct / 100.0 * mass_kg * 9.81 / ramp_n_per_s,
            Episode::ChangeSupport { .. } => 6.0,
            Episode::Walk { seconds } | Episode::Rest { seconds } => *seconds,
            Episode::Sine { seconds, .. } => seconds + 2.0,
            Episode::SitAndStand => 12.0,
            Episode::Stumble => 5.0,
            Episode::FallLowered => 20.0,
            Episode::FallResumed => 25.0,
            Episode::SensorFault { .. } | Episode::Estop => 8.0,
            Episode::KillSupervisor | Episode::KillViewer | Episode::KillLoop => 10.0,
            Episode::Stop => 8.0,
        }
    }
}

/// The schedule for `minutes` of soak from `seed`; `io_node`: the loop's kill is in it.
pub fn plan(seed: u64, minutes: f64, io_node: bool) -> Vec<Episode> {
    let mut rng = Rng::new(seed);
    let mut out = Vec::new();
    let mut supporting = false;
    let mut t = 0.0;
    let budget = minutes * 60.0;
    while t < budget {
        let e = if !supporting {
            match rng.below(6) {
                0 => Episode::KillViewer,
                1 => Episode::Rest {
                    seconds: rng.range(1.0, 5.0).round(),
                },
                _ => Episode::Session {
                    mass_kg: rng.range(50.0, 110.0).round(),
                    ramp_n_per_s: [25.0, 50.0, 100.0][rng.below(3)],
                    support_pct: rng.range(10.0, 30.0).round(),
                },
            }
        } else {
            let mut choices: Vec<usize> = (0..14).collect();
            if !io_node {
                choices.retain(|&c| c != 12);
            }
            match choices[rng.below(choices.len())] {
                0 | 1 => Episode::Walk {
                    seconds: rng.range(10.0, 40.0).round(),
                },
                2 => Episode::ChangeSupport {
                    support_pct: rng.range(10.0, 30.0).round(),
                },
                3 => Episode::Sine {
                    amplitude_n: rng.range(2.0, 4.0).round(),
                    frequency_hz: [0.25, 0.5, 1.0][rng.below(3)],
                    seconds: rng.range(6.0, 15.0).round(),
                },
                4 => Episode::SitAndStand,
                5 => Episode::Stumble,
                6 => Episode::FallLowered,
                7 => Episode::FallResumed,
                8 => Episode::SensorFault {
                    kind: ["jump", "dropout", "drive_fault"][rng.below(3)].to_string(),
                },
                9 => Episode::Estop,
                10 => Episode::KillSupervisor,
                11 => Episode::KillViewer,
                12 => Episode::KillLoop,
                _ => Episode::Stop,
            }
        };
        t += e.expected_s();
        supporting = e.ends_supporting(supporting);
        out.push(e);
    }
    if supporting {
        out.push(Episode::Stop);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_generator_is_splitmix64() {
        // The reference sequence of SplitMix64 from seed 0 (Vigna's splitmix64.c).
        let mut r = Rng::new(0);
        assert_eq!(r.next_u64(), 0xE220_A839_7B1D_CDAF);
        assert_eq!(r.next_u64(), 0x6E78_9E6A_A1B9_65F4);
        assert_eq!(r.next_u64(), 0x06C4_5D18_8009_454F);
        let mut r = Rng::new(7);
        for _ in 0..1000 {
            let x = r.range(2.0, 3.0);
            assert!((2.0..3.0).contains(&x));
            assert!(r.below(5) < 5);
        }
    }

    #[test]
    fn a_seed_replays_its_schedule_and_another_does_not() {
        let a = plan(42, 60.0, true);
        assert_eq!(a, plan(42, 60.0, true));
        assert_ne!(a, plan(43, 60.0, true));
    }

    #[test]
    fn an_hour_holds_every_episode_and_each_fits_its_state() {
        for io_node in [false, true] {
            let p = plan(1, 60.0, io_node);
            let mut names: std::collections::BTreeSet<&str> = p.iter().map(Episode::name).collect();
            if !io_node {
                assert!(
                    !names.contains("kill_loop"),
                    "no loop kill on the simulated SEA"
                );
                names.insert("kill_loop");
            }
            assert_eq!(names.len(), 15, "{names:?}");
            let mut supporting = false;
            let mut secs = 0.0;
            for e in &p {
                match e {
                    Episode::KillViewer => {}
                    Episode::Session { .. } | Episode::Rest { .. } => {
                        assert!(!supporting, "{e:?} planned while supporting")
                    }
                    _ => assert!(supporting, "{e:?} planned while idle"),
                }
                if let Episode::Session { support_pct, .. } = e {
                    assert!((10.0..=30.0).contains(support_pct));
                }
                supporting = e.ends_supporting(supporting);
                secs += e.expected_s();
            }
            assert!(!supporting, "the schedule ends unloaded");
            assert!((3600.0..4000.0).contains(&secs), "{secs} s planned");
            // The report's names are the plan's (the serde tag of each episode).
            for e in &p {
                let tag = serde_json::to_value(e).expect("json")["episode"].clone();
                assert_eq!(tag, e.name(), "{e:?}");
            }
        }
    }
}
