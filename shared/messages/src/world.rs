//! Anyone → the simulated world: patient events and injected faults (`bws/<unit>/sim/...`).

use serde::{Deserialize, Serialize};

/// What the simulated patient does (`bws/<unit>/sim/patient`).
///
/// | `mode` | effect (dynamic patient, `patient.model = "dynamic"`) |
/// |---|---|
/// | `standing` | the legs hold the standing posture |
/// | `walking` | the legs produce the centre-of-mass oscillation (`patient.cadence_steps_per_s`, `patient.amplitude_m`) |
/// | `fall` | the legs give way: their force decays to zero over `duration_s` (0: `patient.fall_time_s`) |
/// | `stumble` | the leg force is lost for `duration_s` (0: `patient.stumble_time_s`), then back |
/// | `sit` | the patient sits down onto a seat `patient.sit_depth_m` lower, over `duration_s` (0: `patient.sit_time_s`) |
/// | `stand` | the legs recover and the patient rises to the standing posture over `duration_s` (0: `patient.sit_time_s`) from wherever they are (seat, floor, harness) |
///
/// A prescribed patient (`patient.model = "prescribed"`) takes only `standing` and `walking`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PatientCommand {
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// See the table.
    pub mode: String,
    /// See the table, s.
    #[serde(default)]
    pub duration_s: f64,
}

/// A fault injected into the simulated SEA (`bws/<unit>/sim/fault`), for tests and drills.
///
/// `kind` and what `magnitude` means:
///
/// | kind | magnitude | effect |
/// |---|---|---|
/// | `stuck` | — | the reading freezes at its current value |
/// | `drift` | N/s | an offset growing at this rate is added to the reading |
/// | `jump` | N | a step offset is added to the reading |
/// | `noise_burst` | N | extra Gaussian noise of this standard deviation |
/// | `dropout` | — | the reading is missing (NaN) |
/// | `slack` | m | this much cable pays out at once (the cable goes slack until wound in) |
/// | `cable_break` | — | the cable carries no force |
/// | `drive_fault` | — | the drive reports a fault and holds the motor |
/// | `clear` | — | ends every active fault |
///
/// A fault starts `delay_s` after it arrives and lasts `duration_s` (0: until `clear`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimFault {
    /// [`PROTOCOL_VERSION`].
    pub version: u32,
    /// See the table.
    pub kind: String,
    /// See the table.
    #[serde(default)]
    pub magnitude: f64,
    /// Start after arrival, s.
    #[serde(default)]
    pub delay_s: f64,
    /// Length, s (0: until cleared).
    #[serde(default)]
    pub duration_s: f64,
}

/// The simulated world's truth of one node reading (`bws/<unit>/sim/truth`, simulation only):
/// what a real unit cannot measure, published by `bws-sea-node` right after the reading of the
/// same `seq`, so that the loop's samples (and through them tests and the viewer) judge a
/// catch in the I/O-node setup as in-process. [`TRUTH_LEN`] bytes, little-endian:
///
/// ```c
/// struct bws_sim_truth {    /* 12 bytes, little-endian, no padding */
///     uint32_t seq;         /*  0: the reading's sequence number */
///     float    force_n;     /*  4: the true cable force, N (no sensor error, no end of range) */
///     float    harness_m;   /*  8: the harness height, m (0 = standing) */
/// };
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthFrame {
    /// The reading's sequence number.
    pub seq: u32,
    /// True cable force, N.
    pub force_n: f32,
    /// Harness height, m.
    pub harness_m: f32,
}

/// Length of a [`TruthFrame`], bytes.
pub const TRUTH_LEN: usize = 12;

impl TruthFrame {
    /// The frame's bytes.
    pub fn encode(&self) -> [u8; TRUTH_LEN] {
        let mut b = [0u8; TRUTH_LEN];
        b[0..4].copy_from_slice(&self.seq.to_le_bytes());
        b[4..8].copy_from_slice(&self.force_n.to_le_bytes());
        b[8..12].copy_from_slice(&self.harness_m.to_le_bytes());
        b
    }

    /// Decodes a frame; `Err` names the length found.
    pub fn decode(b: &[u8]) -> Result<TruthFrame, String> {
        if b.len() != TRUTH_LEN {
            return Err(format!(
                "a truth frame is {TRUTH_LEN} bytes, this one {}",
                b.len()
            ));
        }
        let f = |i: usize| f32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
        Ok(TruthFrame {
            seq: u32::from_le_bytes([b[0], b[1], b[2], b[3]]),
            force_n: f(4),
            harness_m: f(8),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn a_truth_frame_round_trips_with_the_documented_layout() {
        let t = TruthFrame {
            seq: 0x0102_0304,
            force_n: 221.5,
            harness_m: -0.07,
        };
        let b = t.encode();
        assert_eq!(&b[0..4], &[4, 3, 2, 1]);
        assert_eq!(&b[4..8], &221.5f32.to_le_bytes());
        assert_eq!(TruthFrame::decode(&b), Ok(t));
        assert!(TruthFrame::decode(&b[..11])
            .expect_err("short")
            .contains("11"));
    }
}
