//! Keyed random streams: one fresh ChaCha8 generator per (seed, intersection, stream kind,
//! sequence number, purpose), so a message gets the same draws in any process and any order.
//!
//! The 32-byte ChaCha8 seed is `SHA-256(DOMAIN ‖ purpose ‖ seed ‖ intersection ‖ stream ‖
//! seq)` (purpose as one length byte then its bytes, the rest little-endian at their declared
//! widths, the stream as its code in proto's one table, [`StreamKind::code`]: the channel
//! draws for measurements, 2, and features, 3, only). Uniforms and normals are built from raw
//! `next_u64()` words with `libm`, never from a library distribution whose algorithm might
//! change, so the bits are fixed by this file alone.

use fuzzylight_proto::{IntersectionId, Message, StreamKind};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// Domain-separation prefix of every keyed stream of the channel.
pub const DOMAIN: &[u8] = b"fuzzylight-edge/channel/v1";

/// What identifies one message for its random draws (the run seed is held by the user).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct DrawKey {
    /// The intersection the message is about.
    pub intersection: IntersectionId,
    /// Its stream.
    pub stream: StreamKind,
    /// Its sequence number within the stream.
    pub seq: u64,
}

impl DrawKey {
    /// The key of a message: from its header for stream messages. Handshake messages have no
    /// sequence number and use `seq = epoch` for replies, `0` for requests. The relay keys a
    /// sealed message by the message it opens.
    pub fn of(message: &Message) -> Self {
        let stream = StreamKind::of(message);
        let (intersection, seq) = message.claims();
        Self {
            intersection,
            stream,
            seq,
        }
    }
}

/// What a keyed stream is used for; different purposes give independent streams.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Purpose {
    /// Value noise on a message's payload.
    Noise,
    /// The link's loss, duplication and delay draws.
    Link,
}

impl Purpose {
    fn tag(self) -> &'static [u8] {
        match self {
            Self::Noise => b"noise",
            Self::Link => b"link",
        }
    }
}

/// A fresh generator for one message and purpose.
pub fn keyed_rng(seed: u64, key: DrawKey, purpose: Purpose) -> ChaCha8Rng {
    let mut h = Sha256::new();
    h.update(DOMAIN);
    let tag = purpose.tag();
    h.update([tag.len() as u8]);
    h.update(tag);
    h.update(seed.to_le_bytes());
    h.update(key.intersection.0.to_le_bytes());
    h.update([key.stream.code()]);
    h.update(key.seq.to_le_bytes());
    ChaCha8Rng::from_seed(h.finalize().into())
}

/// A uniform in `[0, 1)`: the top 53 bits of one `next_u64()` times 2⁻⁵³.
pub fn unit(rng: &mut ChaCha8Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// A uniform in the open interval `(0, 1)`: `(k + 0.5) · 2⁻⁵³`.
fn open_unit(rng: &mut ChaCha8Rng) -> f64 {
    ((rng.next_u64() >> 11) as f64 + 0.5) * (1.0 / (1u64 << 53) as f64)
}

/// Standard normals by Box–Muller in `f64` with `libm`, both outputs used: the cosine first,
/// then the sine, then a new pair.
#[derive(Debug)]
pub struct Normals {
    rng: ChaCha8Rng,
    spare: Option<f64>,
}

impl Normals {
    /// Normals drawn from `rng`.
    pub fn new(rng: ChaCha8Rng) -> Self {
        Self { rng, spare: None }
    }

    /// The next standard normal.
    pub fn next_normal(&mut self) -> f64 {
        if let Some(s) = self.spare.take() {
            return s;
        }
        let u1 = open_unit(&mut self.rng);
        let u2 = open_unit(&mut self.rng);
        let r = libm::sqrt(-2.0 * libm::log(u1));
        let theta = 2.0 * core::f64::consts::PI * u2;
        self.spare = Some(r * libm::sin(theta));
        r * libm::cos(theta)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(seq: u64) -> DrawKey {
        DrawKey {
            intersection: IntersectionId(3),
            stream: StreamKind::Measurement,
            seq,
        }
    }

    #[test]
    fn streams_are_keyed_and_independent() {
        let a = keyed_rng(1, key(5), Purpose::Noise).next_u64();
        assert_eq!(a, keyed_rng(1, key(5), Purpose::Noise).next_u64());
        assert_ne!(a, keyed_rng(2, key(5), Purpose::Noise).next_u64());
        assert_ne!(a, keyed_rng(1, key(6), Purpose::Noise).next_u64());
        assert_ne!(a, keyed_rng(1, key(5), Purpose::Link).next_u64());
        let other = DrawKey {
            stream: StreamKind::Features,
            ..key(5)
        };
        assert_ne!(a, keyed_rng(1, other, Purpose::Noise).next_u64());
        let other = DrawKey {
            intersection: IntersectionId(4),
            ..key(5)
        };
        assert_ne!(a, keyed_rng(1, other, Purpose::Noise).next_u64());
    }

    #[test]
    fn the_stream_bytes_of_the_draws_never_change() {
        // The only streams the channel draws for; their codes are in every seed.
        assert_eq!(StreamKind::Measurement.code(), 2);
        assert_eq!(StreamKind::Features.code(), 3);
    }

    #[test]
    fn golden_first_normal() {
        let mut n = Normals::new(keyed_rng(42, key(0), Purpose::Noise));
        let v = [n.next_normal(), n.next_normal(), n.next_normal()];
        let bits: Vec<u64> = v.iter().map(|x| x.to_bits()).collect();
        // 0.12332745342448145, -0.9319318361532831, -0.49056593644908913
        assert_eq!(
            bits,
            vec![
                0x3FBF_9263_5328_386E,
                0xBFED_D262_B6CC_2588,
                0xBFDF_656E_AB65_2621
            ],
            "{v:?}"
        );
    }

    #[test]
    fn unit_is_in_range() {
        let mut rng = keyed_rng(0, key(0), Purpose::Link);
        for _ in 0..10_000 {
            let u = unit(&mut rng);
            assert!((0.0..1.0).contains(&u));
            let o = open_unit(&mut rng);
            assert!(o > 0.0 && o < 1.0);
        }
    }
}
