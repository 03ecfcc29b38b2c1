//! The I/O node protocol: the hardware boundary between the control loop and a small networked
//! node next to the actuator (a microcontroller running zenoh-pico, a DAQ host, or the
//! simulated SEA `bws-sea-node`).
//!
//! Two fixed-size little-endian binary frames, no JSON, so that a microcontroller encodes and
//! decodes them in microseconds:
//!
//! - [`Reading`] on [`reading_key`] (`bws/<unit>/io/reading`), node → loop, once every node
//!   period: sequence, node time, raw and scaled force, encoder count, velocity and the drive's
//!   force estimate when the drive reports them, fault bits, and what the node drives now.
//! - [`DriveCommand`] on [`command_key`] (`bws/<unit>/io/command`), loop → node, once every loop
//!   period: the loop's session, sequence, the reading it answers, the command in V, flags.
//!
//! The node's own safety is [`CommandGate`]: a command is driven for at most
//! `io.command_hold_ms` without a fresher one (then 0 V, the winch holds, [`faults::HOLDING`]:
//! a late packet is not a fault, but a dead loop's last command is never driven on), a command
//! watchdog (no valid command within `io.watchdog_ms` → 0 V and [`faults::WATCHDOG`] until a
//! fresh command answers a reading sent after the trip), and the output clamped to the servo's
//! range on the node side too. The loop's side is [`LinkMonitor`]: a reading older than
//! `io.max_reading_age_ms` or a sequence gap of more than `io.max_missed` readings is a sensor
//! fault, and the loop holds. [`PathClock`] splits a late reading's delay into the node's part
//! and the path's. All are pure (time is passed in) and tested here; docs/deployment.md gives
//! the C structs.

mod gate;
mod path;

pub use gate::*;
pub use path::{Arrival, PathClock, FLOOR_WINDOW_NS};

/// The frames' version byte; a frame with another version is rejected.
pub const VERSION: u8 = 1;
/// Bytes of an encoded [`Reading`].
pub const READING_LEN: usize = 52;
/// Bytes of an encoded [`DriveCommand`].
pub const COMMAND_LEN: usize = 20;

/// Readings, node → loop.
pub fn reading_key(unit: &str) -> String {
    format!("bws/{unit}/io/reading")
}

/// Commands, loop → node.
pub fn command_key(unit: &str) -> String {
    format!("bws/{unit}/io/command")
}

/// Bits of [`Reading::channels`]: which optional fields hold a value.
pub mod channels {
    /// `encoder_count` is the motor encoder.
    pub const ENCODER: u8 = 1 << 0;
    /// `drive_force_n` is the drive's cable-force estimate (motor current).
    pub const DRIVE_FORCE: u8 = 1 << 1;
    /// `velocity_rad_s` is the motor velocity the drive reports.
    pub const VELOCITY: u8 = 1 << 2;
}

/// Bits of [`Reading::faults`].
pub mod faults {
    /// No valid command within the watchdog: the node drives 0 V (the winch holds) until a
    /// fresh command arrives.
    pub const WATCHDOG: u16 = 1 << 0;
    /// The drive reports a fault and holds the motor.
    pub const DRIVE: u16 = 1 << 1;
    /// The force sensor is out of range or its wire is broken.
    pub const SENSOR: u16 = 1 << 2;
    /// The last command was beyond the servo's range and was clamped by the node.
    pub const CLAMPED: u16 = 1 << 3;
    /// No fresh command within `io.command_hold_ms`: the node drives 0 V (the winch holds)
    /// until the next valid command. Not a fault (a late packet); the watchdog follows if
    /// commands stay away.
    pub const HOLDING: u16 = 1 << 4;
    /// Names of the set bits.
    pub fn names(bits: u16) -> Vec<&'static str> {
        [
            (WATCHDOG, "watchdog"),
            (DRIVE, "drive"),
            (SENSOR, "sensor"),
            (CLAMPED, "clamped"),
            (HOLDING, "holding"),
        ]
        .iter()
        .filter(|(b, _)| bits & b != 0)
        .map(|(_, n)| *n)
        .collect()
    }
}

/// Bits of [`DriveCommand::flags`].
pub mod command_flags {
    /// The loop holds (its command is 0 V on purpose: a fault, awaiting a setpoint).
    pub const HOLD: u8 = 1 << 0;
    /// The loop is stopping: this is its last command.
    pub const FINAL: u8 = 1 << 1;
}

/// Why a frame was not decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameError {
    /// Wrong length: (got, expected).
    Length(usize, usize),
    /// Another protocol version.
    Version(u8),
    /// A float field that must be finite is not (its name).
    NonFinite(&'static str),
}

impl std::fmt::Display for FrameError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FrameError::Length(got, want) => write!(f, "frame of {got} bytes, expected {want}"),
            FrameError::Version(v) => {
                write!(f, "frame version {v} is not the supported {VERSION}")
            }
            FrameError::NonFinite(name) => write!(f, "{name} is not finite"),
        }
    }
}

impl std::error::Error for FrameError {}

/// One node reading (node → loop), [`READING_LEN`] bytes:
///
/// ```c
/// struct bws_io_reading {          /* 52 bytes, little-endian, no padding */
///     uint8_t  version;            /*  0: 1 */
///     uint8_t  channels;           /*  1: bit0 encoder, bit1 drive force, bit2 velocity */
///     uint16_t faults;             /*  2: bit0 watchdog, bit1 drive, bit2 sensor, bit3 clamped,
///                                         bit4 holding */
///     uint32_t seq;                /*  4: +1 every node period (wraps) */
///     uint64_t node_time_us;       /*  8: the node's monotonic clock when it sampled this reading */
///     int32_t  raw;                /* 16: force sensor, ADC counts */
///     float    force_n;            /* 20: scaled cable force, N (NaN: no valid reading) */
///     int32_t  encoder_count;      /* 24: motor encoder (wraps) */
///     float    velocity_rad_s;     /* 28: motor velocity */
///     float    drive_force_n;      /* 32: the drive's cable-force estimate */
///     float    output_v;           /* 36: what the node drives now, after watchdog and clamp */
///     uint32_t command_session;    /* 40: session of the last command applied (0: none) */
///     uint32_t command_seq;        /* 44: its seq */
///     uint32_t latency_us;         /* 48: node time from sending the reading that command
///                                         answered to receiving the command (0xFFFFFFFF: none) */
/// };
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Reading {
    /// [`channels`] bits.
    pub channels: u8,
    /// [`faults`] bits.
    pub faults: u16,
    /// Sequence, +1 every node period.
    pub seq: u32,
    /// The node's clock when it sampled this reading, µs. The loop differentiates over it (the
    /// fall, rate and stuck-sensor detectors): a stamp taken at another instant (when sent, or
    /// a clock that runs apart from the sampling) reads as motion that did not happen
    /// (SAFETY.md row 60).
    pub node_time_us: u64,
    /// Force sensor, ADC counts.
    pub raw: i32,
    /// Scaled cable force, N.
    pub force_n: f32,
    /// Motor encoder, counts.
    pub encoder_count: i32,
    /// Motor velocity, rad/s.
    pub velocity_rad_s: f32,
    /// The drive's cable-force estimate, N.
    pub drive_force_n: f32,
    /// What the node drives now, V.
    pub output_v: f32,
    /// Session of the last command applied (0: none yet).
    pub command_session: u32,
    /// Its sequence.
    pub command_seq: u32,
    /// Reading-to-command latency the node measured, µs ([`NO_LATENCY`]: none).
    pub latency_us: u32,
}

/// [`Reading::latency_us`] when the node has no measurement.
pub const NO_LATENCY: u32 = u32::MAX;

fn u16_at(b: &[u8], i: usize) -> u16 {
    u16::from_le_bytes([b[i], b[i + 1]])
}
fn u32_at(b: &[u8], i: usize) -> u32 {
    u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]])
}
fn f32_at(b: &[u8], i: usize) -> f32 {
    f32::from_bits(u32_at(b, i))
}
fn u64_at(b: &[u8], i: usize) -> u64 {
    u64::from(u32_at(b, i)) | (u64::from(u32_at(b, i + 4)) << 32)
}

fn check(b: &[u8], len: usize) -> Result<(), FrameError> {
    if b.len() != len {
        return Err(FrameError::Length(b.len(), len));
    }
    if b[0] != VERSION {
        return Err(FrameError::Version(b[0]));
    }
    Ok(())
}

impl Reading {
    /// The frame's bytes.
    pub fn encode(&self) -> [u8; READING_LEN] {
        let mut b = [0u8; READING_LEN];
        b[0] = VERSION;
        b[1] = self.channels;
        b[2..4].copy_from_slice(&self.faults.to_le_bytes());
        b[4..8].copy_from_slice(&self.seq.to_le_bytes());
        b[8..16].copy_from_slice(&self.node_time_us.to_le_bytes());
        b[16..20].copy_from_slice(&self.raw.to_le_bytes());
        b[20..24].copy_from_slice(&self.force_n.to_le_bytes());
        b[24..28].copy_from_slice(&self.encoder_count.to_le_bytes());
        b[28..32].copy_from_slice(&self.velocity_rad_s.to_le_bytes());
        b[32..36].copy_from_slice(&self.drive_force_n.to_le_bytes());
        b[36..40].copy_from_slice(&self.output_v.to_le_bytes());
        b[40..44].copy_from_slice(&self.command_session.to_le_bytes());
        b[44..48].copy_from_slice(&self.command_seq.to_le_bytes());
        b[48..52].copy_from_slice(&self.latency_us.to_le_bytes());
        b
    }

    /// Decodes a frame. A non-finite `force_n` is kept (it is the node saying "no reading";
    /// the loop treats it as a sensor fault), the other floats must be finite where their
    /// channel bit is set.
    pub fn decode(b: &[u8]) -> Result<Reading, FrameError> {
        check(b, READING_LEN)?;
        let r = Reading {
            channels: b[1],
            faults: u16_at(b, 2),
            seq: u32_at(b, 4),
            node_time_us: u64_at(b, 8),
            raw: u32_at(b, 16) as i32,
            force_n: f32_at(b, 20),
            encoder_count: u32_at(b, 24) as i32,
            velocity_rad_s: f32_at(b, 28),
            drive_force_n: f32_at(b, 32),
            output_v: f32_at(b, 36),
            command_session: u32_at(b, 40),
            command_seq: u32_at(b, 44),
            latency_us: u32_at(b, 48),
        };
        if r.channels & channels::VELOCITY != 0 && !r.velocity_rad_s.is_finite() {
            return Err(FrameError::NonFinite("velocity_rad_s"));
        }
        if r.channels & channels::DRIVE_FORCE != 0 && !r.drive_force_n.is_finite() {
            return Err(FrameError::NonFinite("drive_force_n"));
        }
        if !r.output_v.is_finite() {
            return Err(FrameError::NonFinite("output_v"));
        }
        Ok(r)
    }
}

/// One loop command (loop → node), [`COMMAND_LEN`] bytes:
///
/// ```c
/// struct bws_io_command {          /* 20 bytes, little-endian, no padding */
///     uint8_t  version;            /*  0: 1 */
///     uint8_t  flags;              /*  1: bit0 hold, bit1 final */
///     uint16_t reserved;           /*  2: 0 */
///     uint32_t session;            /*  4: the loop instance, random, never 0 */
///     uint32_t seq;                /*  8: +1 every command from 1 (wraps) */
///     uint32_t answers;            /* 12: the reading seq the command was computed from */
///     float    command_v;          /* 16: motor command, V (finite) */
/// };
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DriveCommand {
    /// [`command_flags`] bits.
    pub flags: u8,
    /// The loop instance (random at start, never 0).
    pub session: u32,
    /// Sequence, +1 every command.
    pub seq: u32,
    /// The reading sequence this command answers.
    pub answers: u32,
    /// Motor command, V.
    pub command_v: f32,
}

impl DriveCommand {
    /// The frame's bytes.
    pub fn encode(&self) -> [u8; COMMAND_LEN] {
        let mut b = [0u8; COMMAND_LEN];
        b[0] = VERSION;
        b[1] = self.flags;
        b[4..8].copy_from_slice(&self.session.to_le_bytes());
        b[8..12].copy_from_slice(&self.seq.to_le_bytes());
        b[12..16].copy_from_slice(&self.answers.to_le_bytes());
        b[16..20].copy_from_slice(&self.command_v.to_le_bytes());
        b
    }

    /// Decodes a frame; a non-finite command is an error (the node must not drive it).
    pub fn decode(b: &[u8]) -> Result<DriveCommand, FrameError> {
        check(b, COMMAND_LEN)?;
        let c = DriveCommand {
            flags: b[1],
            session: u32_at(b, 4),
            seq: u32_at(b, 8),
            answers: u32_at(b, 12),
            command_v: f32_at(b, 16),
        };
        if !c.command_v.is_finite() {
            return Err(FrameError::NonFinite("command_v"));
        }
        Ok(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reading(seq: u32) -> Reading {
        Reading {
            channels: channels::ENCODER | channels::DRIVE_FORCE,
            faults: 0,
            seq,
            node_time_us: 1_000 * u64::from(seq),
            raw: 12_345,
            force_n: 200.25,
            encoder_count: -7,
            velocity_rad_s: 0.0,
            drive_force_n: 199.5,
            output_v: -0.125,
            command_session: 9,
            command_seq: seq.wrapping_sub(1),
            latency_us: 640,
        }
    }

    #[test]
    fn frames_round_trip_and_have_the_documented_layout() {
        let r = reading(0x0102_0304);
        let b = r.encode();
        assert_eq!(b.len(), READING_LEN);
        assert_eq!(b[0], VERSION);
        assert_eq!(&b[4..8], &[4, 3, 2, 1], "seq little-endian at offset 4");
        assert_eq!(&b[20..24], &200.25f32.to_le_bytes(), "force at offset 20");
        assert_eq!(&b[48..52], &640u32.to_le_bytes(), "latency at offset 48");
        assert_eq!(Reading::decode(&b), Ok(r));
        let c = DriveCommand {
            flags: command_flags::HOLD,
            session: 0xdead_beef,
            seq: 5,
            answers: 4,
            command_v: 1.5,
        };
        let b = c.encode();
        assert_eq!(b.len(), COMMAND_LEN);
        assert_eq!(&b[4..8], &0xdead_beefu32.to_le_bytes());
        assert_eq!(&b[16..20], &1.5f32.to_le_bytes());
        assert_eq!(DriveCommand::decode(&b), Ok(c));
    }

    #[test]
    fn bad_frames_are_named() {
        let mut b = reading(1).encode();
        assert_eq!(Reading::decode(&b[..51]), Err(FrameError::Length(51, 52)));
        b[0] = 2;
        assert_eq!(Reading::decode(&b), Err(FrameError::Version(2)));
        let mut c = DriveCommand {
            session: 1,
            seq: 1,
            command_v: f32::NAN,
            ..Default::default()
        }
        .encode();
        assert_eq!(
            DriveCommand::decode(&c),
            Err(FrameError::NonFinite("command_v"))
        );
        c[0] = 0;
        assert_eq!(DriveCommand::decode(&c), Err(FrameError::Version(0)));
        // A NaN force is the node's "no reading", kept for the loop to judge.
        let nan = Reading {
            force_n: f32::NAN,
            ..reading(3)
        };
        assert!(Reading::decode(&nan.encode())
            .expect("decodes")
            .force_n
            .is_nan());
        assert!(FrameError::Length(3, 20).to_string().contains("3 bytes"));
    }

    #[test]
    fn wrapping_sequence_order() {
        assert!(seq_after(1, 0));
        assert!(seq_after(0, u32::MAX));
        assert!(!seq_after(5, 5));
        assert!(!seq_after(u32::MAX, 0));
    }

    fn cmd(session: u32, seq: u32, answers: u32, v: f32) -> DriveCommand {
        DriveCommand {
            flags: 0,
            session,
            seq,
            answers,
            command_v: v,
        }
    }

    #[test]
    fn the_gate_clamps_and_refuses_replays_and_stale_commands() {
        let mut g = CommandGate::new(50_000, 50_000, 10.0, 8);
        assert_eq!(g.tick(0, 0), 0.0, "0 V before any command");
        assert_eq!(g.faults(), 0, "no watchdog before any command");
        assert_eq!(g.offer(&cmd(7, 1, 0, 25.0), 100, 0), Ok(()));
        assert_eq!(g.tick(1_000, 1), 10.0);
        assert_eq!(g.faults(), faults::CLAMPED);
        assert_eq!(g.offer(&cmd(7, 1, 1, 1.0), 1_100, 1), Err(Refusal::Old));
        assert_eq!(g.offer(&cmd(7, 2, 1, -1.0), 1_100, 20), Err(Refusal::Stale));
        assert_eq!(
            g.offer(&cmd(0, 3, 20, 1.0), 1_100, 20),
            Err(Refusal::NoSession)
        );
        assert_eq!(g.offer(&cmd(7, 3, 21, 1.0), 1_100, 20), Err(Refusal::Stale));
        assert_eq!(g.offer(&cmd(7, 4, 15, -2.0), 1_200, 20), Ok(()));
        assert_eq!(g.tick(2_000, 21), -2.0);
        assert_eq!(g.faults(), 0);
        assert_eq!(g.refused, 4);
        // A new loop (another session) may start its sequence anew.
        assert_eq!(g.offer(&cmd(8, 1, 21, 0.5), 2_100, 21), Ok(()));
        assert_eq!(g.last_applied(), Some((8, 1)));
    }

    #[test]
    fn the_watchdog_holds_until_a_command_answers_a_reading_after_the_trip() {
        let mut g = CommandGate::new(50_000, 5_000, 10.0, 100);
        g.offer(&cmd(7, 1, 0, 3.0), 0, 0).expect("first");
        // Within the hold time the last command is driven, then 0 V without a fault.
        assert_eq!(g.tick(5_000, 5), 3.0);
        assert_eq!(g.tick(5_001, 6), 0.0);
        assert_eq!(g.faults(), faults::HOLDING);
        // A late command (any fresh one of the session) resumes at once.
        assert_eq!(g.offer(&cmd(7, 2, 6, 2.0), 6_000, 6), Ok(()));
        assert_eq!((g.tick(7_000, 7), g.faults()), (2.0, 0));
        assert_eq!(g.tick(12_001, 12), 0.0);
        assert_eq!(g.tick(50_000, 50), 0.0);
        assert_eq!(g.faults(), faults::HOLDING, "not yet the watchdog");
        assert_eq!(g.tick(56_001, 51), 0.0, "tripped: 0 V");
        assert_eq!(g.faults(), faults::WATCHDOG);
        assert_eq!(g.trips, 1);
        // The stalled loop resumes with commands computed before the trip: refused.
        assert_eq!(
            g.offer(&cmd(7, 3, 40, 3.0), 60_000, 60),
            Err(Refusal::NotFresh)
        );
        assert_eq!(g.tick(61_000, 61), 0.0);
        assert_eq!(g.faults(), faults::WATCHDOG);
        // One that saw a reading from after the trip is fresh.
        assert_eq!(g.offer(&cmd(7, 4, 51, 0.0), 62_000, 62), Ok(()));
        assert_eq!(g.faults(), 0);
        assert_eq!(g.tick(63_000, 63), 0.0);
        assert_eq!(g.trips, 1, "one trip, counted once");
    }

    #[test]
    fn the_monitor_faults_stale_readings_gaps_and_its_own_watchdog() {
        let ms = 1_000_000;
        let mut m = LinkMonitor::new(5 * ms, 3, 9);
        assert_eq!(m.check(0).err(), Some(LinkFault::NoReading));
        m.offer(reading(10), 0);
        let (r, age) = m.check(ms).expect("fresh");
        assert_eq!((r.seq, age), (10, ms));
        assert_eq!(m.check(5 * ms + 1).err(), Some(LinkFault::Stale));
        // Three missed readings are tolerated, four are a gap (reported once).
        m.offer(reading(14), 6 * ms);
        assert!(m.check(6 * ms).is_ok());
        m.offer(reading(19), 7 * ms);
        assert_eq!(m.check(7 * ms).err(), Some(LinkFault::Gap));
        assert!(m.check(7 * ms).is_ok());
        assert_eq!(m.missed, 3 + 4);
        // Duplicates and reordered readings are ignored.
        m.offer(reading(18), 8 * ms);
        m.offer(reading(19), 8 * ms);
        assert_eq!((m.out_of_order, m.received), (2, 3));
        // The node's watchdog is a fault only when it tripped on this loop's commands.
        let mut w = reading(20);
        w.faults = faults::WATCHDOG;
        w.command_session = 4; // a previous loop's
        m.offer(w, 9 * ms);
        assert!(m.check(9 * ms).is_ok());
        w.seq = 21;
        w.command_session = 9;
        m.offer(w, 10 * ms);
        assert_eq!(m.check(10 * ms).err(), Some(LinkFault::Watchdog));
    }
}
