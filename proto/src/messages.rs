//! The messages of the protocol: detections, measurements, baseline features, handshake,
//! phase requests and signal status. They travel in an [`crate::envelope::Envelope`], plain or
//! sealed; the encoding lives in [`crate::codec`].

use serde::{Deserialize, Serialize};

use crate::ids::{IntersectionId, LaneIndex, PhaseIndex, Seconds};

/// Common header of every per-intersection stream message (the default: intersection 0's
/// first message at time 0 of epoch 0).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// The intersection the message is about.
    pub intersection: IntersectionId,
    /// Sequence number within the stream (per intersection and stream kind), from 0.
    pub seq: u64,
    /// Simulation time of the observation.
    pub sim_time: Seconds,
    /// Handshake epoch the message belongs to.
    pub epoch: u32,
}

/// One detected vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    /// Lane it is on, as the intersection's layout numbers them: entering `0..n`, then exiting
    /// `n..n + k` (the benchmark: 0..12 and 12..24).
    pub lane: LaneIndex,
    /// Distance of its front to the lane's stop line (the real lane end), metres.
    pub to_stop_line: f64,
    /// Speed, m/s.
    pub speed: f64,
}

/// All vehicles a detector sees on one intersection's lanes at one instant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Detections {
    /// Header (epoch 0 on the local detector path, which has no handshake).
    pub header: Header,
    /// The vehicles, per lane front first, lanes in index order.
    pub vehicles: Vec<Detection>,
}

/// A compressed-sensing measurement y = A·X (z × m, row-major), as sent or as received.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Measurement {
    /// Header.
    pub header: Header,
    /// Fingerprint of the sensing matrix A the sensor used.
    pub fingerprint: [u8; 32],
    /// Rows of y (= rows of A).
    pub z: u16,
    /// Columns of y (= cells per lane).
    pub m: u16,
    /// The z·m values, row-major.
    pub values: Vec<f32>,
}

/// The per-lane features the non-learning baselines read, computed by the sensor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Features {
    /// Header.
    pub header: Header,
    /// Waiting vehicles (speed < 0.1 m/s) per entering lane.
    pub waiting: Vec<f64>,
    /// Effective running vehicles per entering lane (Advanced-MP's D).
    pub running: Vec<f64>,
    /// MaxPressure's per-lane pressure: waiting minus the downstream sum.
    pub pressure: Vec<f64>,
    /// Efficient-MP's per-lane pressure: waiting minus the downstream mean.
    pub efficient_pressure: Vec<f64>,
}

/// A controller's request to the signal of its intersection.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PhaseRequest {
    /// Header.
    pub header: Header,
    /// The green phase requested (never 0: the signal runs the clearance itself).
    pub phase: PhaseIndex,
    /// For event-driven controllers, the green time wanted after any clearance; `None` for
    /// the fixed-grid baselines.
    pub green: Option<Seconds>,
}

/// What the signal reports of its own state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SignalStatus {
    /// Header.
    pub header: Header,
    /// The last (or current) green phase.
    pub current_green: PhaseIndex,
    /// True while the clearance (phase 0) runs.
    pub in_clearance: bool,
    /// The phase the signal is heading to.
    pub requested: PhaseIndex,
    /// Steps spent in the current state (green or clearance).
    pub elapsed_steps: u32,
}

/// A sensor's request for the sensing-matrix spec of its intersection.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HandshakeRequest {
    /// The intersection.
    pub intersection: IntersectionId,
    /// Lanes (n) and cells per lane (m) the sensor is configured for.
    pub n: u16,
    /// Cells per lane.
    pub m: u16,
    /// The sensor's nonce (from its configured seed).
    pub sensor_nonce: [u8; 16],
}

/// The controller's answer: the spec from which both sides generate A.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HandshakeReply {
    /// The intersection.
    pub intersection: IntersectionId,
    /// Rows of A.
    pub z: u16,
    /// Columns of A (lanes).
    pub n: u16,
    /// Cells per lane.
    pub m: u16,
    /// The epoch this spec opens.
    pub epoch: u32,
    /// The seed of A in an unkeyed lab setup; `None` where the pair has a provisioned key and
    /// derives the seed from it and the nonces.
    pub seed: Option<u64>,
    /// The controller's nonce.
    pub controller_nonce: [u8; 16],
    /// Fingerprint of the resulting A, so the sensor can check its own generation.
    pub fingerprint: [u8; 32],
}

/// Every message of the protocol, as one enum so a stream can carry any of them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Message {
    /// Detector → sensor.
    Detections(Detections),
    /// Sensor → channel → controller.
    Measurement(Measurement),
    /// Sensor → channel → baseline controller.
    Features(Features),
    /// Controller → signal.
    PhaseRequest(PhaseRequest),
    /// Signal → controller.
    SignalStatus(SignalStatus),
    /// Sensor → controller.
    HandshakeRequest(HandshakeRequest),
    /// Controller → sensor.
    HandshakeReply(HandshakeReply),
    /// Channel simulator → controller, lockstep test topologies only: the sensor message of
    /// this header's step was lost or is still in flight on the simulated link, so the
    /// controller stops waiting for it and decides on what it has (as it would after its wait
    /// on a real link, without the wall-clock wait). A real link never sends one.
    LinkGap(Header),
}

impl Message {
    /// The intersection it is about and its sequence number in its stream (a handshake
    /// request: 0; a handshake reply: its epoch).
    pub fn claims(&self) -> (IntersectionId, u64) {
        match self {
            Message::Detections(m) => (m.header.intersection, m.header.seq),
            Message::Measurement(m) => (m.header.intersection, m.header.seq),
            Message::Features(m) => (m.header.intersection, m.header.seq),
            Message::PhaseRequest(m) => (m.header.intersection, m.header.seq),
            Message::SignalStatus(m) => (m.header.intersection, m.header.seq),
            Message::HandshakeRequest(m) => (m.intersection, 0),
            Message::HandshakeReply(m) => (m.intersection, u64::from(m.epoch)),
            Message::LinkGap(h) => (h.intersection, h.seq),
        }
    }
}
