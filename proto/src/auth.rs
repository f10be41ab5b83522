//! Authentication of an intersection's links (SYSTEM.md, "Safety, faults, security").
//!
//! Each intersection has a pre-shared [`Key`]. From it both ends derive, never sending them:
//! - the **seed of A** of a keyed handshake, from the key, the intersection, the epoch and both
//!   nonces ([`matrix_seed`], HKDF-SHA256), so the sensing matrix never crosses the network;
//! - a **message key** per epoch ([`MessageKey::for_epoch`]) for the sensor's data and the
//!   controller's commands, and one for the handshake itself ([`MessageKey::handshake`]).
//!
//! A protected message travels as [`Sealed`]: the encoded inner message, its intersection,
//! epoch, stream and sequence number, and an HMAC-SHA256 tag over all of them (and, for the
//! handshake reply, the sensor's nonce as associated data, binding the reply to its request).
//! [`open`] checks the tag in constant time and that the inner message's header agrees with
//! the sealed fields; a [`ReplayWindow`] per stream then refuses a sequence number already
//! seen or too old.
//!
//! Nothing here does IO or draws randomness: nonces come from the configured seeds, keys from
//! configuration.

use hkdf::Hkdf;
use hmac::{Hmac, Mac};
use sha2::Sha256;

use crate::codec::{DecodeError, decode_message, encode_message};
use crate::envelope::{Envelope, Sealed};
use crate::ids::IntersectionId;
use crate::messages::Message;
use crate::stream::StreamKind;

/// Bytes of a key.
pub const KEY_BYTES: usize = 32;

/// A pre-shared key of one intersection (32 bytes, written as 64 hex digits). Its `Debug`
/// output never shows the bytes.
#[derive(Clone, PartialEq, Eq)]
pub struct Key([u8; KEY_BYTES]);

impl std::fmt::Debug for Key {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Key(<redacted>)")
    }
}

/// Why a key could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    /// Not 64 hex digits.
    #[error("a key is 64 hex digits (32 bytes); got {0} characters that are not")]
    BadFormat(usize),
}

impl Key {
    /// A key from its bytes.
    pub fn from_bytes(bytes: [u8; KEY_BYTES]) -> Self {
        Self(bytes)
    }

    /// The key as 64 lower-case hex digits.
    pub fn to_hex(&self) -> String {
        hex::encode(self.0)
    }

    /// Parses 64 hex digits (surrounding whitespace, e.g. a file's newline, is ignored).
    pub fn from_hex(text: &str) -> Result<Self, KeyError> {
        let t = text.trim();
        let mut out = [0u8; KEY_BYTES];
        hex::decode_to_slice(t, &mut out).map_err(|_| KeyError::BadFormat(t.len()))?;
        Ok(Self(out))
    }

    fn hkdf(&self) -> Hkdf<Sha256> {
        Hkdf::<Sha256>::new(Some(b"fuzzylight-edge/key/v1"), &self.0)
    }

    fn expand(&self, info: &[&[u8]], out: &mut [u8]) {
        let info: Vec<u8> = info.concat();
        self.hkdf()
            .expand(&info, out)
            .expect("HKDF-SHA256 expands up to 8160 bytes; callers ask for at most 32");
    }
}

impl std::str::FromStr for Key {
    type Err = KeyError;
    fn from_str(s: &str) -> Result<Self, KeyError> {
        Self::from_hex(s)
    }
}

/// The seed of A for a keyed handshake: HKDF-SHA256 of the key over the intersection, the
/// epoch and both nonces. Both ends compute it; it never travels.
pub fn matrix_seed(
    key: &Key,
    id: IntersectionId,
    epoch: u32,
    sensor_nonce: &[u8; 16],
    controller_nonce: &[u8; 16],
) -> u64 {
    let mut out = [0u8; 8];
    key.expand(
        &[
            b"matrix-seed",
            &id.0.to_le_bytes(),
            &epoch.to_le_bytes(),
            sensor_nonce,
            controller_nonce,
        ],
        &mut out,
    );
    u64::from_le_bytes(out)
}

/// A key that tags messages of one intersection and epoch (or of its handshake).
#[derive(Clone, PartialEq, Eq)]
pub struct MessageKey {
    id: IntersectionId,
    epoch: u32,
    bytes: [u8; 32],
}

impl std::fmt::Debug for MessageKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "MessageKey({}, epoch {}, <redacted>)",
            self.id, self.epoch
        )
    }
}

/// The epoch value of handshake keys (epochs of data start at 1).
pub const HANDSHAKE_EPOCH: u32 = 0;

/// The epoch value of command keys.
pub const COMMAND_EPOCH: u32 = u32::MAX;

/// The epoch value of the world's keys (detections and signal status).
pub const WORLD_EPOCH: u32 = u32::MAX - 1;

/// The epoch value of the keys of the controllers' lockstep answers.
pub const ANSWER_EPOCH: u32 = u32::MAX - 2;

impl MessageKey {
    /// The key derived from `key` for `label`, intersection `id` and (where the label is per
    /// epoch) `epoch`.
    fn derive(key: &Key, label: &[u8], id: IntersectionId, epoch: u32, per_epoch: bool) -> Self {
        let mut bytes = [0u8; 32];
        let id_bytes = id.0.to_le_bytes();
        let epoch_bytes = epoch.to_le_bytes();
        if per_epoch {
            key.expand(&[label, &id_bytes, &epoch_bytes], &mut bytes);
        } else {
            key.expand(&[label, &id_bytes], &mut bytes);
        }
        Self { id, epoch, bytes }
    }

    /// The key of the data and commands of `epoch` (≥ 1) at intersection `id`.
    pub fn for_epoch(key: &Key, id: IntersectionId, epoch: u32) -> Self {
        Self::derive(key, b"messages", id, epoch, true)
    }

    /// The key of the controller's commands to the signal of intersection `id` (one for all
    /// epochs: a controller commands the signal before any handshake, in its fallback).
    pub fn commands(key: &Key, id: IntersectionId) -> Self {
        Self::derive(key, b"commands", id, COMMAND_EPOCH, false)
    }

    /// The key of what the world publishes about intersection `id` (its detections, to a
    /// sensor on another host, and its signal's status, to the controller); one for all
    /// epochs, like the commands.
    pub fn world(key: &Key, id: IntersectionId) -> Self {
        Self::derive(key, b"world", id, WORLD_EPOCH, false)
    }

    /// The key of the lockstep answers of intersection `id`'s controller to the world (one for
    /// all epochs: a controller answers before any handshake, in its fallback).
    pub fn answers(key: &Key, id: IntersectionId) -> Self {
        Self::derive(key, b"answers", id, ANSWER_EPOCH, false)
    }

    /// A tag under this key over `body` in the domain `label` (a coordination message: a
    /// lockstep answer, a tick), bound to the key's intersection and epoch.
    pub fn tag(&self, label: &[u8], body: &[u8]) -> [u8; 32] {
        self.coordination_mac(label, body)
            .finalize()
            .into_bytes()
            .into()
    }

    /// Checks a [`Self::tag`] in constant time.
    pub fn verify(&self, label: &[u8], body: &[u8], tag: &[u8; 32]) -> Result<(), AuthError> {
        self.coordination_mac(label, body)
            .verify_slice(tag)
            .map_err(|_| AuthError::BadTag)
    }

    fn coordination_mac(&self, label: &[u8], body: &[u8]) -> Hmac<Sha256> {
        let mut mac = <Hmac<Sha256> as Mac>::new_from_slice(&self.bytes)
            .expect("HMAC takes keys of any length");
        mac.update(b"fuzzylight-edge/coordination/v1");
        mac.update(&(label.len() as u64).to_le_bytes());
        mac.update(label);
        mac.update(&self.id.0.to_le_bytes());
        mac.update(&self.epoch.to_le_bytes());
        mac.update(&(body.len() as u64).to_le_bytes());
        mac.update(body);
        mac
    }

    /// The key of the handshake messages of intersection `id`.
    pub fn handshake(key: &Key, id: IntersectionId) -> Self {
        Self::derive(key, b"handshake", id, HANDSHAKE_EPOCH, false)
    }

    /// The intersection.
    pub fn intersection(&self) -> IntersectionId {
        self.id
    }

    /// The epoch.
    pub fn epoch(&self) -> u32 {
        self.epoch
    }

    fn mac(&self, sealed: &SealedFields<'_>, aad: &[u8]) -> Hmac<Sha256> {
        let mut mac = <Hmac<Sha256> as Mac>::new_from_slice(&self.bytes)
            .expect("HMAC takes keys of any length");
        mac.update(b"fuzzylight-edge/sealed/v1");
        mac.update(&sealed.intersection.0.to_le_bytes());
        mac.update(&sealed.epoch.to_le_bytes());
        mac.update(&[sealed.stream.code()]);
        mac.update(&sealed.seq.to_le_bytes());
        mac.update(&(aad.len() as u64).to_le_bytes());
        mac.update(aad);
        mac.update(&(sealed.body.len() as u64).to_le_bytes());
        mac.update(sealed.body);
        mac
    }
}

struct SealedFields<'a> {
    intersection: IntersectionId,
    epoch: u32,
    stream: StreamKind,
    seq: u64,
    body: &'a [u8],
}

/// Why a sealed message was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AuthError {
    /// A plain message where a sealed one is required.
    #[error("unauthenticated message where a tag is required")]
    Unauthenticated,
    /// The sealed message is for another intersection or epoch than the key.
    #[error("sealed for {found_id} epoch {found_epoch}, key of {key_id} epoch {key_epoch}")]
    WrongKey {
        /// Intersection in the message.
        found_id: IntersectionId,
        /// Epoch in the message.
        found_epoch: u32,
        /// Intersection of the key.
        key_id: IntersectionId,
        /// Epoch of the key.
        key_epoch: u32,
    },
    /// The tag does not verify.
    #[error("bad authentication tag")]
    BadTag,
    /// The tag verifies but the body does not decode.
    #[error("sealed body does not decode: {0}")]
    Body(DecodeError),
    /// The inner message disagrees with the sealed fields (or is itself sealed).
    #[error("the sealed fields disagree with the inner message")]
    Mismatch,
    /// A sequence number already accepted.
    #[error("sequence number {0} already seen (replay)")]
    Replayed(u64),
    /// A sequence number older than the replay window.
    #[error("sequence number {seq} older than the window (newest {newest})")]
    TooOld {
        /// Sequence number of the message.
        seq: u64,
        /// Newest accepted.
        newest: u64,
    },
}

/// Seals `message` with `key` and the associated data `aad` (empty but for the handshake
/// reply). The sealed fields name the key's intersection and epoch; a message about another
/// intersection is sealed all the same, and [`open`] refuses it ([`AuthError::Mismatch`]).
pub fn seal(key: &MessageKey, message: &Message, aad: &[u8]) -> Sealed {
    let (_, seq) = message.claims();
    let body = encode_message(message);
    let fields = SealedFields {
        intersection: key.id,
        epoch: key.epoch,
        stream: StreamKind::of(message),
        seq,
        body: &body,
    };
    let tag: [u8; 32] = key.mac(&fields, aad).finalize().into_bytes().into();
    Sealed {
        intersection: key.id,
        epoch: key.epoch,
        stream: fields.stream,
        seq,
        body,
        tag,
    }
}

/// Checks a sealed message's tag (constant time) and returns the inner message, whose
/// intersection, stream and sequence number must agree with the sealed fields.
pub fn open(key: &MessageKey, sealed: &Sealed, aad: &[u8]) -> Result<Message, AuthError> {
    if sealed.intersection != key.id || sealed.epoch != key.epoch {
        return Err(AuthError::WrongKey {
            found_id: sealed.intersection,
            found_epoch: sealed.epoch,
            key_id: key.id,
            key_epoch: key.epoch,
        });
    }
    let fields = SealedFields {
        intersection: sealed.intersection,
        epoch: sealed.epoch,
        stream: sealed.stream,
        seq: sealed.seq,
        body: &sealed.body,
    };
    key.mac(&fields, aad)
        .verify_slice(&sealed.tag)
        .map_err(|_| AuthError::BadTag)?;
    let inner = decode_message(&sealed.body).map_err(AuthError::Body)?;
    let (id, seq) = inner.claims();
    if id == sealed.intersection && seq == sealed.seq && StreamKind::of(&inner) == sealed.stream {
        Ok(inner)
    } else {
        Err(AuthError::Mismatch)
    }
}

/// Sequence numbers of one stream and epoch accepted so far: the newest and a bitmap of the
/// 64 before it. A number already accepted is a replay; one older than the window is refused.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ReplayWindow {
    newest: Option<u64>,
    bits: u64,
}

impl ReplayWindow {
    /// Width of the window.
    pub const WIDTH: u64 = 64;

    /// Refuses `seq` if seen or too old; does not record it (call [`Self::accept`] once the
    /// message is accepted).
    pub fn check(&self, seq: u64) -> Result<(), AuthError> {
        let Some(newest) = self.newest else {
            return Ok(());
        };
        if seq > newest {
            return Ok(());
        }
        let back = newest - seq;
        if back >= Self::WIDTH {
            return Err(AuthError::TooOld { seq, newest });
        }
        if back == 0 || self.bits & (1 << (back - 1)) != 0 {
            return Err(AuthError::Replayed(seq));
        }
        Ok(())
    }

    /// Records `seq` as accepted (after [`Self::check`] passed).
    pub fn accept(&mut self, seq: u64) {
        match self.newest {
            None => {
                self.newest = Some(seq);
                self.bits = 0;
            }
            Some(newest) if seq > newest => {
                let shift = seq - newest;
                self.bits = if shift > Self::WIDTH {
                    0
                } else {
                    // The old newest moves into the bitmap at position shift - 1.
                    (self.bits.checked_shl(shift as u32).unwrap_or(0)) | (1 << (shift - 1))
                };
                self.newest = Some(seq);
            }
            Some(newest) => {
                let back = newest - seq;
                if (1..=Self::WIDTH).contains(&back) {
                    self.bits |= 1 << (back - 1);
                }
            }
        }
    }

    /// The newest accepted sequence number.
    pub fn newest(&self) -> Option<u64> {
        self.newest
    }
}

/// What a [`Gate`] let through.
#[derive(Debug, Clone, PartialEq)]
pub enum Admitted {
    /// A message not seen before.
    Fresh(Message),
    /// The newest message of its stream, arriving again (a retransmission): authentic, but
    /// it must change nothing (a receiver may answer it again, identically).
    Repeat(Message),
}

impl Admitted {
    /// The message.
    pub fn message(&self) -> &Message {
        match self {
            Admitted::Fresh(m) | Admitted::Repeat(m) => m,
        }
    }
}

/// The receiving side of a keyed intersection's fixed-key streams: the signal's commands
/// ([`Gate::commands`]), or the world's detections and signal status ([`Gate::world`]).
/// It opens sealed messages of the streams it is made for, with one replay window per stream
/// (sequence numbers are steps: they only grow).
#[derive(Debug, Clone)]
pub struct Gate {
    key: MessageKey,
    /// The streams taken, with their windows.
    windows: Vec<(StreamKind, ReplayWindow)>,
}

impl Gate {
    fn new(key: MessageKey, streams: &[StreamKind]) -> Self {
        Self {
            key,
            windows: streams
                .iter()
                .map(|s| (*s, ReplayWindow::default()))
                .collect(),
        }
    }

    /// The signal's gate for intersection `id`'s phase requests.
    pub fn commands(key: &Key, id: IntersectionId) -> Self {
        Self::new(MessageKey::commands(key, id), &[StreamKind::PhaseRequest])
    }

    /// A sensor's or controller's gate for what the world publishes about intersection `id`:
    /// detections (to a sensor on another host) and the signal's status (to its controller).
    pub fn world(key: &Key, id: IntersectionId) -> Self {
        Self::new(
            MessageKey::world(key, id),
            &[StreamKind::Detections, StreamKind::SignalStatus],
        )
    }

    /// Opens `message`: a plain message is [`AuthError::Unauthenticated`], a stream this
    /// gate is not for is [`AuthError::Mismatch`], the newest of its stream again is
    /// [`Admitted::Repeat`], an older one seen or out of the window is refused.
    pub fn admit(&mut self, envelope: &Envelope) -> Result<Admitted, AuthError> {
        let Envelope::Sealed(sealed) = envelope else {
            return Err(AuthError::Unauthenticated);
        };
        self.admit_sealed(sealed)
    }

    /// [`Gate::admit`] for a sealed message.
    pub fn admit_sealed(&mut self, sealed: &Sealed) -> Result<Admitted, AuthError> {
        let Some(window) = self
            .windows
            .iter_mut()
            .find_map(|(s, w)| (*s == sealed.stream).then_some(w))
        else {
            return Err(AuthError::Mismatch);
        };
        let inner = open(&self.key, sealed, b"")?;
        if window.newest() == Some(sealed.seq) {
            return Ok(Admitted::Repeat(inner));
        }
        window.check(sealed.seq)?;
        window.accept(sealed.seq);
        Ok(Admitted::Fresh(inner))
    }

    /// Opens a phase request, each at most once (a repeat is [`AuthError::Replayed`]).
    pub fn open_command(
        &mut self,
        sealed: &Sealed,
    ) -> Result<crate::messages::PhaseRequest, AuthError> {
        match self.admit_sealed(sealed)? {
            Admitted::Fresh(Message::PhaseRequest(r)) => Ok(r),
            Admitted::Repeat(_) => Err(AuthError::Replayed(sealed.seq)),
            Admitted::Fresh(_) => Err(AuthError::Mismatch),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ids::Seconds;
    use crate::messages::{Header, Measurement};
    use proptest::prelude::*;

    fn key(b: u8) -> Key {
        Key::from_bytes([b; 32])
    }

    fn measurement(id: u32, seq: u64, epoch: u32) -> Message {
        Message::Measurement(Measurement {
            header: Header {
                intersection: IntersectionId(id),
                seq,
                sim_time: Seconds(seq as f64),
                epoch,
            },
            fingerprint: [7; 32],
            z: 2,
            m: 2,
            values: vec![1.0, 2.0, 3.0, 4.0],
        })
    }

    fn sealed(m: &Message, k: &MessageKey) -> Sealed {
        seal(k, m, b"")
    }

    fn envelope(s: Sealed) -> Envelope {
        Envelope::Sealed(s)
    }

    #[test]
    fn keys_parse_from_hex_and_never_print() {
        let k = key(0xab);
        assert_eq!(Key::from_hex(&format!("{}\n", k.to_hex())), Ok(k.clone()));
        assert_eq!(format!("{k:?}"), "Key(<redacted>)");
        assert!(matches!(Key::from_hex("abc"), Err(KeyError::BadFormat(3))));
        assert!(Key::from_hex(&"zz".repeat(32)).is_err());
    }

    #[test]
    fn the_matrix_seed_depends_on_key_epoch_and_both_nonces() {
        let id = IntersectionId(3);
        let base = matrix_seed(&key(1), id, 1, &[1; 16], &[2; 16]);
        assert_eq!(base, matrix_seed(&key(1), id, 1, &[1; 16], &[2; 16]));
        for other in [
            matrix_seed(&key(2), id, 1, &[1; 16], &[2; 16]),
            matrix_seed(&key(1), IntersectionId(4), 1, &[1; 16], &[2; 16]),
            matrix_seed(&key(1), id, 2, &[1; 16], &[2; 16]),
            matrix_seed(&key(1), id, 1, &[9; 16], &[2; 16]),
            matrix_seed(&key(1), id, 1, &[1; 16], &[9; 16]),
        ] {
            assert_ne!(base, other);
        }
    }

    #[test]
    fn a_sealed_message_opens_with_its_key_only() {
        let id = IntersectionId(1);
        let k = MessageKey::for_epoch(&key(5), id, 2);
        let m = measurement(1, 30, 2);
        let s = sealed(&m, &k);
        assert_eq!(open(&k, &s, b""), Ok(m.clone()));
        // Another key, another epoch, another intersection.
        let other = MessageKey::for_epoch(&key(6), id, 2);
        assert_eq!(open(&other, &s, b""), Err(AuthError::BadTag));
        let later = MessageKey::for_epoch(&key(5), id, 3);
        assert!(matches!(
            open(&later, &s, b""),
            Err(AuthError::WrongKey { .. })
        ));
        // Associated data is bound.
        assert_eq!(open(&k, &s, b"x"), Err(AuthError::BadTag));
        // A message of another intersection sealed with this key does not open.
        let other = seal(&k, &measurement(2, 0, 2), b"");
        assert_eq!(
            other.intersection, id,
            "sealed under the key's intersection"
        );
        assert_eq!(open(&k, &other, b""), Err(AuthError::Mismatch));
    }

    #[test]
    fn tampering_with_any_field_breaks_the_tag() {
        let k = MessageKey::for_epoch(&key(5), IntersectionId(1), 2);
        let s = sealed(&measurement(1, 30, 2), &k);
        let mut t = s.clone();
        t.seq = 31;
        assert_eq!(open(&k, &t, b""), Err(AuthError::BadTag));
        let mut t = s.clone();
        t.stream = StreamKind::Features;
        assert_eq!(open(&k, &t, b""), Err(AuthError::BadTag));
        let mut t = s.clone();
        let last = t.body.len() - 1;
        t.body[last] ^= 1;
        assert_eq!(open(&k, &t, b""), Err(AuthError::BadTag));
        let mut t = s;
        t.tag[0] ^= 1;
        assert_eq!(open(&k, &t, b""), Err(AuthError::BadTag));
    }

    #[test]
    fn a_body_that_disagrees_with_its_seal_is_refused() {
        // A key holder that seals seq 30 over a body claiming seq 31 is caught too.
        let k = MessageKey::for_epoch(&key(5), IntersectionId(1), 2);
        let body = encode_message(&measurement(1, 31, 2));
        let fields = SealedFields {
            intersection: IntersectionId(1),
            epoch: 2,
            stream: StreamKind::Measurement,
            seq: 30,
            body: &body,
        };
        let tag = k.mac(&fields, b"").finalize().into_bytes().into();
        let s = Sealed {
            intersection: IntersectionId(1),
            epoch: 2,
            stream: StreamKind::Measurement,
            seq: 30,
            body,
            tag,
        };
        assert_eq!(open(&k, &s, b""), Err(AuthError::Mismatch));
    }

    #[test]
    fn the_replay_window_refuses_repeats_and_old_numbers() {
        let mut w = ReplayWindow::default();
        for seq in [10, 12, 11, 40] {
            w.check(seq).unwrap();
            w.accept(seq);
        }
        assert_eq!(w.check(40), Err(AuthError::Replayed(40)));
        assert_eq!(w.check(11), Err(AuthError::Replayed(11)));
        assert_eq!(w.check(10), Err(AuthError::Replayed(10)));
        assert!(w.check(13).is_ok(), "not seen, inside the window");
        w.accept(200);
        assert_eq!(
            w.check(100),
            Err(AuthError::TooOld {
                seq: 100,
                newest: 200
            })
        );
        assert_eq!(w.newest(), Some(200));
    }

    #[test]
    fn the_command_gate_takes_each_genuine_command_once() {
        use crate::ids::PhaseIndex;
        use crate::messages::PhaseRequest;
        let id = IntersectionId(2);
        let k = key(8);
        let command = |seq: u64, with: &Key| {
            let m = Message::PhaseRequest(PhaseRequest {
                header: Header {
                    intersection: id,
                    seq,
                    sim_time: Seconds(seq as f64),
                    epoch: 1,
                },
                phase: PhaseIndex(2),
                green: None,
            });
            let sealed = seal(&MessageKey::commands(with, id), &m, b"");
            (m, sealed)
        };
        let mut gate = Gate::commands(&k, id);
        let (plain, sealed) = command(15, &k);
        assert_eq!(
            gate.admit(&Envelope::Plain(plain)),
            Err(AuthError::Unauthenticated)
        );
        assert!(gate.open_command(&sealed).is_ok());
        assert_eq!(gate.open_command(&sealed), Err(AuthError::Replayed(15)));
        assert_eq!(
            gate.open_command(&command(30, &key(9)).1),
            Err(AuthError::BadTag)
        );
        // Data keys do not make commands.
        let data = seal(&MessageKey::for_epoch(&k, id, 1), &command(45, &k).0, b"");
        assert!(gate.open_command(&data).is_err());
        assert!(gate.open_command(&command(45, &k).1).is_ok());
        // Out of order but inside the window and not seen: taken.
        assert!(gate.open_command(&command(44, &k).1).is_ok());
        gate.open_command(&command(500, &k).1).unwrap();
        assert!(matches!(
            gate.open_command(&command(60, &k).1),
            Err(AuthError::TooOld { .. })
        ));
    }

    #[test]
    fn the_world_gate_takes_detections_and_status_and_names_repeats() {
        use crate::messages::{Detection, Detections};
        let id = IntersectionId(1);
        let k = key(3);
        let header = |seq: u64| Header {
            intersection: id,
            seq,
            sim_time: Seconds(seq as f64),
            epoch: 0,
        };
        let detections = |seq: u64| {
            Message::Detections(Detections {
                header: header(seq),
                vehicles: vec![Detection {
                    lane: crate::ids::LaneIndex(2),
                    to_stop_line: 10.5,
                    speed: 3.0,
                }],
            })
        };
        let world = MessageKey::world(&k, id);
        let mut gate = Gate::world(&k, id);
        let d5 = envelope(seal(&world, &detections(5), b""));
        assert_eq!(
            gate.admit(&Envelope::Plain(detections(5))),
            Err(AuthError::Unauthenticated)
        );
        assert_eq!(gate.admit(&d5), Ok(Admitted::Fresh(detections(5))));
        // A retransmission of the newest step is authentic but changes nothing.
        assert_eq!(gate.admit(&d5), Ok(Admitted::Repeat(detections(5))));
        let d6 = envelope(seal(&world, &detections(6), b""));
        assert!(matches!(gate.admit(&d6), Ok(Admitted::Fresh(_))));
        // An older step again is a replay.
        assert_eq!(gate.admit(&d5), Err(AuthError::Replayed(5)));
        // Commands' and data keys do not make world messages; another key's tag is bad.
        let by_commands = envelope(seal(&MessageKey::commands(&k, id), &detections(7), b""));
        assert!(gate.admit(&by_commands).is_err());
        let by_other = envelope(seal(&MessageKey::world(&key(4), id), &detections(7), b""));
        assert_eq!(gate.admit(&by_other), Err(AuthError::BadTag));
        // The world's gate takes no phase requests, the commands' gate no detections.
        let mut commands = Gate::commands(&k, id);
        assert_eq!(commands.admit(&d6), Err(AuthError::Mismatch));
    }

    proptest! {
        #[test]
        fn the_window_accepts_each_number_once(seqs in prop::collection::vec(0u64..300, 1..200)) {
            let mut w = ReplayWindow::default();
            let mut accepted = std::collections::BTreeSet::new();
            let mut newest = 0u64;
            for s in seqs {
                let fresh = !accepted.contains(&s) && (accepted.is_empty() || s + ReplayWindow::WIDTH > newest);
                prop_assert_eq!(w.check(s).is_ok(), fresh, "seq {}", s);
                if fresh {
                    w.accept(s);
                    accepted.insert(s);
                    newest = newest.max(s);
                }
            }
        }

        #[test]
        fn opening_arbitrary_sealed_bytes_never_panics(
            body in prop::collection::vec(any::<u8>(), 0..200),
            tag in any::<[u8; 32]>(),
            seq in any::<u64>(),
            stream in prop::sample::select(StreamKind::ALL.to_vec()),
        ) {
            let k = MessageKey::for_epoch(&key(1), IntersectionId(0), 1);
            let s = Sealed { intersection: IntersectionId(0), epoch: 1, stream, seq, body, tag };
            prop_assert!(open(&k, &s, b"").is_err());
        }
    }
}
