//! The simulated world's inputs at run time: injected faults ([`FaultKind`], [`FaultSpec`]) and
//! patient events, in bounded lock-free queues ([`SimInputs`]) that the async side fills and
//! the simulation pops on its own thread, never blocking.

use crate::patient::PatientEvent;
use bws_config::PatientMode;
use crossbeam_queue::ArrayQueue;

/// A fault the simulated SEA can be given (see `bws_messages::SimFault` for the wire form).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultKind {
    /// The reading freezes at its value when the fault starts.
    Stuck,
    /// An offset growing at `magnitude` N/s is added to the reading.
    Drift,
    /// A step offset of `magnitude` N is added to the reading.
    Jump,
    /// Extra Gaussian noise of standard deviation `magnitude` N.
    NoiseBurst,
    /// The reading is missing (NaN).
    Dropout,
    /// `magnitude` m of cable slips out over [`crate::sea::SLIP_TIME_S`].
    Slack,
    /// The cable carries no force.
    CableBreak,
    /// The drive reports a fault and holds the motor.
    DriveFault,
    /// Ends every active fault.
    Clear,
    /// The I/O node sends no readings for `duration_s` (`bws-sea-node` only).
    IoStall,
    /// The I/O node skips `magnitude` reading sequence numbers once (`bws-sea-node` only).
    IoGap,
}

impl FaultKind {
    /// A fault of the I/O node's link, not of the SEA: only `bws-sea-node` simulates it.
    pub fn is_link(self) -> bool {
        matches!(self, FaultKind::IoStall | FaultKind::IoGap)
    }

    /// Parses the wire name.
    pub fn parse(s: &str) -> Result<Self, String> {
        Ok(match s {
            "stuck" => FaultKind::Stuck,
            "drift" => FaultKind::Drift,
            "jump" => FaultKind::Jump,
            "noise_burst" => FaultKind::NoiseBurst,
            "dropout" => FaultKind::Dropout,
            "slack" => FaultKind::Slack,
            "cable_break" => FaultKind::CableBreak,
            "drive_fault" => FaultKind::DriveFault,
            "clear" => FaultKind::Clear,
            "io_stall" => FaultKind::IoStall,
            "io_gap" => FaultKind::IoGap,
            _ => {
                return Err(format!(
                    "kind {s:?} is not one of stuck, drift, jump, noise_burst, dropout, slack, \
                     cable_break, drive_fault, clear, io_stall, io_gap"
                ))
            }
        })
    }
}

/// One injected fault, as the real-time thread receives it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaultSpec {
    /// What.
    pub kind: FaultKind,
    /// How much (unit by kind).
    pub magnitude: f64,
    /// Start after arrival, s.
    pub delay_s: f64,
    /// Length, s (0: until cleared).
    pub duration_s: f64,
}

impl FaultSpec {
    /// Validates a wire message; the error names the field.
    pub fn from_message(m: &bws_messages::SimFault) -> Result<Self, String> {
        let kind = FaultKind::parse(&m.kind)?;
        for (name, v) in [
            ("delay_s", m.delay_s),
            ("duration_s", m.duration_s),
            ("magnitude", m.magnitude),
        ] {
            if !v.is_finite() {
                return Err(format!("{name} = {v} must be finite"));
            }
        }
        if m.delay_s < 0.0 || m.duration_s < 0.0 {
            return Err("delay_s and duration_s must be >= 0".into());
        }
        let positive = matches!(
            kind,
            FaultKind::NoiseBurst | FaultKind::Slack | FaultKind::IoGap
        );
        if kind == FaultKind::IoStall && !(m.duration_s > 0.0) {
            return Err("duration_s must be > 0 for io_stall".into());
        }
        if positive && !(m.magnitude > 0.0) {
            return Err(format!(
                "magnitude = {} must be > 0 for {}",
                m.magnitude, m.kind
            ));
        }
        Ok(FaultSpec {
            kind,
            magnitude: m.magnitude,
            delay_s: m.delay_s,
            duration_s: m.duration_s,
        })
    }
}

/// What the async side hands the simulation: patient events and injected faults.
#[derive(Debug)]
pub struct SimInputs {
    pub(crate) events: ArrayQueue<PatientEvent>,
    pub(crate) faults: ArrayQueue<FaultSpec>,
    link_faults: Option<ArrayQueue<FaultSpec>>,
}

impl Default for SimInputs {
    fn default() -> Self {
        SimInputs {
            events: ArrayQueue::new(16),
            faults: ArrayQueue::new(16),
            link_faults: None,
        }
    }
}

impl SimInputs {
    /// Sets the patient's posture (standing or walking).
    pub fn set(&self, m: PatientMode) {
        let _ = self.event(if m == PatientMode::Walking {
            PatientEvent::Walking
        } else {
            PatientEvent::Standing
        });
    }
    /// Queues a patient event; `Err` when 16 are already waiting.
    pub fn event(&self, e: PatientEvent) -> Result<(), PatientEvent> {
        self.events.push(e)
    }
    /// Inputs of a simulation behind an I/O node link, which also takes the link's faults
    /// ([`FaultKind::is_link`], popped with [`SimInputs::take_link_fault`]).
    pub fn with_link() -> Self {
        SimInputs {
            link_faults: Some(ArrayQueue::new(16)),
            ..Default::default()
        }
    }

    /// Queues a fault; `Err` names why it was not (16 already waiting; a link fault for a
    /// simulation without a link).
    pub fn inject(&self, f: FaultSpec) -> Result<(), String> {
        let q = match (&self.link_faults, f.kind.is_link()) {
            (Some(q), true) => q,
            (None, true) => {
                return Err(format!(
                    "{:?} is a fault of the I/O node link: it needs hardware.kind = \"io_node\" \
                     with bws-sea-node",
                    f.kind
                ))
            }
            (_, false) => &self.faults,
        };
        q.push(f)
            .map_err(|_| "dropped: 16 faults already queued".to_string())
    }

    /// The next link fault that arrived, for the I/O node.
    pub fn take_link_fault(&self) -> Option<FaultSpec> {
        self.link_faults.as_ref().and_then(|q| q.pop())
    }
}
