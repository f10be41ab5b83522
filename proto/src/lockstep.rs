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
//!
//! In a keyed run the answer travels as a [`SealedAck`]: the whole answer, tagged with the
//! pair's answer key, so no field of it (the step, `next_due`, the counters, the command) can be
//! forged; the world takes nothing else as the answer and waits for a valid one until the
//! deadline. The tick carries one tag per keyed intersection under that intersection's world
//! key ([`WorldTick::verify`]), so no one pair's key can forge a tick for the others. (No node
//! steers by the tick: a controller decides on its sealed signal status.)
//!
//! Measurements between decisions: with `frames_per_round = F > 1` (for controllers that fuse
//! F measurements) the world keeps each intersection's detections at every step at which it is
//! not due, at most F − 1, the oldest leaving first, and a round writes them to the feed, oldest
//! first, before the round's own frame. The sensor measures each; each measurement crosses the
//! channel (and meets its noise and its link) under its own sequence number, in order, so the
//! controller has them all when the round's own arrives. A round still costs one exchange.

use serde::{Deserialize, Serialize};

use crate::auth::AuthError;
use crate::codec::DecodeError;
use crate::ids::{IntersectionId, Seconds};
use crate::layout::SensorLayout;
use crate::messages::PhaseRequest;
use crate::time_mode::TimeMode;

/// Most detection frames one lockstep round carries (the round's own and those kept before
/// it); the detector feed buffers this many frames per subscriber.
pub const MAX_FRAMES_PER_ROUND: u32 = 16;

/// Version byte of the coordination encoding (3: sealed answers and tagged ticks).
pub const COORDINATION_VERSION: u8 = 3;

/// Domain label of a sealed answer's tag.
const ANSWER_LABEL: &[u8] = b"lockstep answer";
/// Domain label of a tick's tags.
const TICK_LABEL: &[u8] = b"lockstep tick";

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
    /// One tag per keyed intersection, under that intersection's world key
    /// ([`crate::auth::MessageKey::world`]), over the fields above: no one key can forge a
    /// tick for another intersection. Empty in an unkeyed run.
    pub tags: Vec<(IntersectionId, [u8; 32])>,
}

impl WorldTick {
    /// The bytes the tags cover: every field but the tags.
    fn tagged_bytes(&self) -> Vec<u8> {
        // Serialising these plain data types into a Vec cannot fail.
        postcard::to_allocvec(&(self.step, self.sim_time, self.mode, &self.due))
            .expect("postcard encoding of a tick")
    }

    /// Adds the tag of `key`'s intersection (its world key).
    pub fn add_tag(&mut self, key: &crate::auth::MessageKey) {
        let tag = key.tag(TICK_LABEL, &self.tagged_bytes());
        self.tags.push((key.intersection(), tag));
    }

    /// Checks the tag of `key`'s intersection (its world key): a tick without one, or with
    /// one that does not verify, is refused.
    pub fn verify(&self, key: &crate::auth::MessageKey) -> Result<(), AuthError> {
        let id = key.intersection();
        let Some((_, tag)) = self.tags.iter().find(|(i, _)| *i == id) else {
            return Err(AuthError::Unauthenticated);
        };
        key.verify(TICK_LABEL, &self.tagged_bytes(), tag)
    }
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

/// A keyed controller's answer: the whole [`ControllerAck`] (its coordination encoding), tagged
/// with the pair's answer key ([`crate::auth::MessageKey::answers`]), so that no field of it —
/// the step it answers, `next_due`, the counters, the command — can be forged or changed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SealedAck {
    /// The intersection (must equal the answer's).
    pub intersection: IntersectionId,
    /// The step answered (must equal the answer's).
    pub step: u64,
    /// [`encode`] of `Coordination::Ack(answer)`.
    pub body: Vec<u8>,
    /// The tag over intersection, step and body.
    pub tag: [u8; 32],
}

impl SealedAck {
    fn tagged(intersection: IntersectionId, step: u64, body: &[u8]) -> Vec<u8> {
        let mut bytes = Vec::with_capacity(12 + body.len());
        bytes.extend_from_slice(&intersection.0.to_le_bytes());
        bytes.extend_from_slice(&step.to_le_bytes());
        bytes.extend_from_slice(body);
        bytes
    }

    /// Seals `ack` with its pair's answer key.
    pub fn seal(key: &crate::auth::MessageKey, ack: &ControllerAck) -> Self {
        let body = encode(&Coordination::Ack(ack.clone()));
        let tag = key.tag(
            ANSWER_LABEL,
            &Self::tagged(ack.intersection, ack.step, &body),
        );
        Self {
            intersection: ack.intersection,
            step: ack.step,
            body,
            tag,
        }
    }

    /// Checks the tag with `key` (the answer key of the intersection the answer came for) and
    /// returns the answer, whose intersection and step must agree with the sealed ones.
    pub fn open(&self, key: &crate::auth::MessageKey) -> Result<ControllerAck, AuthError> {
        if self.intersection != key.intersection() {
            return Err(AuthError::WrongKey {
                found_id: self.intersection,
                found_epoch: key.epoch(),
                key_id: key.intersection(),
                key_epoch: key.epoch(),
            });
        }
        key.verify(
            ANSWER_LABEL,
            &Self::tagged(self.intersection, self.step, &self.body),
            &self.tag,
        )?;
        match decode(&self.body) {
            Ok(Coordination::Ack(a))
                if a.intersection == self.intersection && a.step == self.step =>
            {
                Ok(a)
            }
            Ok(_) => Err(AuthError::Mismatch),
            Err(e) => Err(AuthError::Body(e)),
        }
    }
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
    /// Controller → world: a keyed pair's answer.
    SealedAck(SealedAck),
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
                tags: vec![(IntersectionId(2), [5; 32])],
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
            Coordination::SealedAck(SealedAck::seal(
                &crate::auth::MessageKey::answers(
                    &crate::Key::from_bytes([3; 32]),
                    IntersectionId(2),
                ),
                &ack(2, 30),
            )),
        ]
    }

    fn ack(i: u32, step: u64) -> ControllerAck {
        ControllerAck {
            intersection: IntersectionId(i),
            step,
            request: None,
            command: None,
            next_due: step + 15,
            fallback: false,
            fallbacks: 0,
            fallback_decisions: 0,
            rejected: 0,
        }
    }

    #[test]
    fn a_sealed_answer_opens_with_its_pairs_key_only_and_no_field_can_change() {
        use crate::auth::MessageKey;
        let key = crate::Key::from_bytes([7; 32]);
        let k0 = MessageKey::answers(&key, IntersectionId(0));
        let sealed = SealedAck::seal(&k0, &ack(0, 30));
        assert_eq!(sealed.open(&k0), Ok(ack(0, 30)));
        let m = Coordination::SealedAck(sealed.clone());
        assert_eq!(decode(&encode(&m)), Ok(m));
        // Another intersection's answer key, or another pre-shared key: refused.
        let k1 = MessageKey::answers(&key, IntersectionId(1));
        assert!(matches!(sealed.open(&k1), Err(AuthError::WrongKey { .. })));
        let other = MessageKey::answers(&crate::Key::from_bytes([8; 32]), IntersectionId(0));
        assert_eq!(sealed.open(&other), Err(AuthError::BadTag));
        // The world key of the same intersection is not its answer key.
        assert!(
            sealed
                .open(&MessageKey::world(&key, IntersectionId(0)))
                .is_err()
        );
        // Any byte of the body, the step or the tag changed: refused.
        for i in 0..sealed.body.len() {
            let mut t = sealed.clone();
            t.body[i] ^= 1;
            assert_eq!(t.open(&k0), Err(AuthError::BadTag), "body byte {i}");
        }
        let mut t = sealed.clone();
        t.step = 1 << 62;
        assert_eq!(t.open(&k0), Err(AuthError::BadTag));
        let mut t = sealed.clone();
        t.tag[0] ^= 1;
        assert_eq!(t.open(&k0), Err(AuthError::BadTag));
        // A body whose fields disagree with the sealed ones, tagged correctly: refused.
        let mut forged = SealedAck::seal(&k0, &ack(0, 31));
        forged.step = 30;
        forged.tag = k0.tag(
            ANSWER_LABEL,
            &SealedAck::tagged(IntersectionId(0), 30, &forged.body),
        );
        assert_eq!(forged.open(&k0), Err(AuthError::Mismatch));
    }

    #[test]
    fn a_tick_carries_one_tag_per_keyed_intersection_that_no_other_key_can_make() {
        use crate::auth::MessageKey;
        let keys: Vec<_> = (0..3u8)
            .map(|i| {
                MessageKey::world(
                    &crate::Key::from_bytes([i + 1; 32]),
                    IntersectionId(i.into()),
                )
            })
            .collect();
        let mut tick = WorldTick {
            step: 30,
            sim_time: Seconds(30.0),
            mode: TimeMode::Lockstep,
            due: vec![IntersectionId(0), IntersectionId(2)],
            tags: Vec::new(),
        };
        for k in &keys {
            tick.add_tag(k);
        }
        for k in &keys {
            assert_eq!(tick.verify(k), Ok(()));
        }
        // Intersection 1's key forges a tick for all: it verifies for 1 only.
        let mut forged = WorldTick {
            step: 1 << 40,
            tags: Vec::new(),
            ..tick.clone()
        };
        for k in &keys {
            let own = MessageKey::world(&crate::Key::from_bytes([2; 32]), k.intersection());
            let tag = own.tag(TICK_LABEL, &forged.tagged_bytes());
            forged.tags.push((k.intersection(), tag));
        }
        assert_eq!(forged.verify(&keys[1]), Ok(()));
        assert_eq!(forged.verify(&keys[0]), Err(AuthError::BadTag));
        assert_eq!(forged.verify(&keys[2]), Err(AuthError::BadTag));
        // A changed field breaks every tag; a tick without a tag is unauthenticated.
        let mut changed = tick.clone();
        changed.due.push(IntersectionId(1));
        assert!(
            keys.iter()
                .all(|k| changed.verify(k) == Err(AuthError::BadTag))
        );
        let bare = WorldTick {
            tags: Vec::new(),
            ..tick
        };
        assert_eq!(bare.verify(&keys[0]), Err(AuthError::Unauthenticated));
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
