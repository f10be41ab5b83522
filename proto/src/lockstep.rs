//! The coordination messages of a deployment: the world's lockstep ticks, the controllers'
//! answers, and the world's layout service. Encoded like [`crate::Message`] (one version byte,
//! then postcard); decoding never panics.
//!
//! Lockstep, step by step: at step `s` the world knows, per intersection, the step its
//! controller said it is next due at ([`ControllerAck::next_due`]). For the intersections due at
//! `s` it writes their detections to their detector feeds and their [`crate::SignalStatus`] to
//! `…/status`, publishes a [`WorldTick`], and waits until each has answered with a
//! [`ControllerAck`] for `s` (or a deadline passed, which it counts). It then applies the phase
//! requests carried in the answers, in intersection order, and steps. Because the request rides
//! in the answer, the world never applies a command it has not been told is final, and the run
//! does the same calls in the same order as the in-process episode.
//!
//! The world may send the same step again (it retransmits while an answer is missing); every
//! stage is idempotent per step, so a retransmission gives the same bytes downstream.

use serde::{Deserialize, Serialize};

use crate::codec::DecodeError;
use crate::ids::{IntersectionId, Seconds};
use crate::layout::SensorLayout;
use crate::messages::PhaseRequest;
use crate::time_mode::TimeMode;

/// Version byte of the coordination encoding.
pub const COORDINATION_VERSION: u8 = 2;

/// The world at one step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorldTick {
    /// The world's step index (the number of steps already run).
    pub step: u64,
    /// Simulation time at that step.
    pub sim_time: Seconds,
    /// How the world advances.
    pub mode: TimeMode,
    /// The intersections that owe a decision at this step (lockstep), in index order.
    pub due: Vec<IntersectionId>,
}

/// A controller's answer for one step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerAck {
    /// The intersection.
    pub intersection: IntersectionId,
    /// The step answered.
    pub step: u64,
    /// The phase request decided at this step, if any (an unkeyed pair).
    pub request: Option<PhaseRequest>,
    /// The same, sealed with the epoch's key (a keyed pair; then `request` is `None`).
    pub command: Option<crate::envelope::Sealed>,
    /// The next step at which this controller owes a decision (> `step`).
    pub next_due: u64,
    /// True when this decision came from the fixed plan (sensor data missing or stale).
    pub fallback: bool,
    /// How many times this controller has entered its fallback so far.
    pub fallbacks: u64,
    /// Decisions taken by the fixed plan so far.
    pub fallback_decisions: u64,
    /// Sensor messages this controller rejected so far (bad epoch, undecodable, ...).
    pub rejected: u64,
}

/// The world's answer to a layout query.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LayoutReply {
    /// The intersection.
    pub intersection: IntersectionId,
    /// Number of signalised intersections in the world.
    pub intersections: u32,
    /// Its layout.
    pub layout: SensorLayout,
    /// Steps between decisions of the fixed-grid controllers.
    pub decision_steps: u64,
    /// Clearance length of the world's signals, steps.
    pub clearance_steps: u32,
}

/// The episode ended: nodes may report and the world is about to close.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpisodeEnd {
    /// Steps run.
    pub steps: u64,
    /// Final simulation time.
    pub sim_time: Seconds,
}

/// Every coordination message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Coordination {
    /// World → all.
    Tick(WorldTick),
    /// Controller → world.
    Ack(ControllerAck),
    /// World → sensor/controller, as a query reply.
    Layout(LayoutReply),
    /// World → all.
    End(EpisodeEnd),
}

/// Encodes a coordination message with its version byte.
pub fn encode(message: &Coordination) -> Vec<u8> {
    crate::codec::encode_versioned(COORDINATION_VERSION, message)
}

/// Decodes a coordination message, checking size and version first.
pub fn decode(bytes: &[u8]) -> Result<Coordination, DecodeError> {
    crate::codec::decode_versioned(COORDINATION_VERSION, bytes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::MAX_MESSAGE_BYTES;
    use crate::ids::PhaseIndex;
    use crate::messages::Header;

    fn samples() -> Vec<Coordination> {
        let header = Header {
            intersection: IntersectionId(2),
            seq: 30,
            sim_time: Seconds(30.0),
            epoch: 1,
        };
        vec![
            Coordination::Tick(WorldTick {
                step: 30,
                sim_time: Seconds(30.0),
                mode: TimeMode::Lockstep,
                due: vec![IntersectionId(0), IntersectionId(2)],
            }),
            Coordination::Ack(ControllerAck {
                intersection: IntersectionId(2),
                step: 30,
                request: Some(PhaseRequest {
                    header,
                    phase: PhaseIndex(3),
                    green: None,
                }),
                command: None,
                next_due: 45,
                fallback: false,
                fallbacks: 1,
                fallback_decisions: 4,
                rejected: 0,
            }),
            Coordination::End(EpisodeEnd {
                steps: 3600,
                sim_time: Seconds(3600.0),
            }),
        ]
    }

    #[test]
    fn round_trips() {
        for m in samples() {
            assert_eq!(decode(&encode(&m)), Ok(m));
        }
    }

    #[test]
    fn malformed_bytes_are_errors_not_panics() {
        assert_eq!(decode(&[]), Err(DecodeError::Truncated(0)));
        assert!(matches!(
            decode(&[9, 0]),
            Err(DecodeError::WrongVersion { found: 9, .. })
        ));
        for m in samples() {
            let bytes = encode(&m);
            for cut in 1..bytes.len() {
                assert!(
                    decode(&bytes[..cut]).is_err(),
                    "prefix of {cut} bytes decoded"
                );
            }
            let mut long = bytes.clone();
            long.push(0);
            assert!(decode(&long).is_err());
        }
        assert!(matches!(
            decode(&vec![COORDINATION_VERSION; MAX_MESSAGE_BYTES + 1]),
            Err(DecodeError::Oversized { .. })
        ));
    }
}
