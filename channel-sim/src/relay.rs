//! The whole channel of one deployment as a pure state machine: every sensor message gets its
//! keyed value noise ([`Noise`]) and then crosses its stream's faulty [`Link`] (one link per
//! intersection and stream). The channel-sim node and the in-process episodes both drive
//! this type, so a message meets the same noise and the same fate in either.
//!
//! In keyed test topologies the channel is part of the link: it holds the keys of the pairs it
//! relays, opens each sealed message (checking its tag), corrupts the inner values and seals
//! the result again under the same epoch and sequence number; a plain message of a keyed pair,
//! or one whose tag fails, is refused.
//!
//! Time is the message's own simulated time (`header.sim_time`): a message sent at `t` with a
//! delay `d` is delivered with the first message of its stream sent at or after `t + d` (in
//! lockstep, the sensor's next message), or by [`Relay::release`] when a runtime keeps a clock.

use std::collections::BTreeMap;

use fuzzylight_proto::auth::{self, AuthError, Key, MessageKey};
use fuzzylight_proto::{Envelope, Header, IntersectionId, Message, Seconds, StreamKind};

use crate::keyed::DrawKey;
use crate::link::{Fate, Link, LinkConfig, LinkError, LinkStats};
use crate::noise::{Noise, NoiseConfig, NoiseConfigError};

/// Why a relay could not be built or a message could not be sent.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RelayError {
    /// The noise configuration.
    #[error(transparent)]
    Noise(#[from] NoiseConfigError),
    /// The link configuration, or a non-finite time.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// A message kind the channel does not relay.
    #[error("the channel relays measurements and features, not {0:?}")]
    NotRelayed(StreamKind),
    /// A keyed pair's message without a valid tag, or a sealed message of a pair whose key
    /// the channel does not hold.
    #[error("intersection {0}: {1}")]
    Auth(IntersectionId, AuthError),
}

/// What became of one relayed message.
#[derive(Debug, Clone, PartialEq)]
pub struct Relayed {
    /// Its fate on the link.
    pub fate: Fate,
    /// Everything its stream delivers now (it, if it is due at once, after any earlier
    /// messages that became due), in delivery order.
    pub delivered: Vec<Envelope>,
    /// True when the message itself is among `delivered`.
    pub arrived: bool,
    /// The relayed message's header (as sent, before the noise).
    pub header: Header,
    /// The gap notice to send when it did not arrive (sealed for a keyed pair).
    pub gap: Envelope,
}

/// Counters of the whole channel.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RelayStats {
    /// Values perturbed by the noise.
    pub perturbed: u64,
    /// The links' counters, summed.
    pub link: LinkStats,
}

/// The channel: value noise, then one faulty link per (intersection, stream).
#[derive(Debug, Clone)]
pub struct Relay {
    noise: Noise,
    link: LinkConfig,
    links: BTreeMap<(IntersectionId, StreamKind), Link<Envelope>>,
    perturbed: u64,
    keys: BTreeMap<IntersectionId, Key>,
}

fn header_of(message: &Message) -> Option<(IntersectionId, u64, Seconds)> {
    plain_header(message).map(|h| (h.intersection, h.seq, h.sim_time))
}

fn plain_header(message: &Message) -> Option<Header> {
    match message {
        Message::Measurement(m) => Some(m.header),
        Message::Features(f) => Some(f.header),
        _ => None,
    }
}

impl Relay {
    /// A channel with this noise and these link faults (the same faults on every link).
    pub fn new(noise: NoiseConfig, link: LinkConfig) -> Result<Self, RelayError> {
        link.validate()?;
        Ok(Self {
            noise: Noise::new(noise)?,
            link,
            links: BTreeMap::new(),
            perturbed: 0,
            keys: BTreeMap::new(),
        })
    }

    /// Adds (or replaces) the key of one pair.
    pub fn add_key(&mut self, id: IntersectionId, key: Key) {
        self.keys.insert(id, key);
    }

    /// The keys of the pairs this channel relays (keyed test topologies).
    pub fn with_keys(mut self, keys: BTreeMap<IntersectionId, Key>) -> Self {
        self.keys = keys;
        self
    }

    /// Opens a sealed message of a keyed pair (the tag checked), or passes a plain message of
    /// an unkeyed one; returns the plain message and the key to seal it again with.
    fn unseal(&self, message: Envelope) -> Result<(Message, Option<MessageKey>), RelayError> {
        match message {
            Envelope::Sealed(s) => {
                let Some(key) = self.keys.get(&s.intersection) else {
                    return Err(RelayError::Auth(s.intersection, AuthError::Unauthenticated));
                };
                let mk = MessageKey::for_epoch(key, s.intersection, s.epoch);
                let inner =
                    auth::open(&mk, &s, b"").map_err(|e| RelayError::Auth(s.intersection, e))?;
                Ok((inner, Some(mk)))
            }
            Envelope::Plain(plain) => {
                if let Some((id, _, _)) = header_of(&plain)
                    && self.keys.contains_key(&id)
                {
                    return Err(RelayError::Auth(id, AuthError::Unauthenticated));
                }
                Ok((plain, None))
            }
        }
    }

    /// The link faults.
    pub fn link_config(&self) -> &LinkConfig {
        &self.link
    }

    /// True when the links can lose, delay or duplicate anything.
    pub fn has_faults(&self) -> bool {
        let l = &self.link;
        l.loss > 0.0
            || l.delay > 0.0
            || l.jitter > 0.0
            || l.duplicate > 0.0
            || !l.disconnections.is_empty()
    }

    /// Corrupts `message`'s values and sends it across its stream's link at its own time.
    pub fn relay(&mut self, message: Envelope) -> Result<Relayed, RelayError> {
        let (mut message, reseal) = self.unseal(message)?;
        let key = DrawKey::of(&message);
        let Some(header) = plain_header(&message) else {
            return Err(RelayError::NotRelayed(key.stream));
        };
        let (id, seq, now) = (header.intersection, header.seq, header.sim_time);
        self.perturbed += self.noise.corrupt(&mut message) as u64;
        let gap = Message::LinkGap(header);
        let (message, gap) = match &reseal {
            Some(mk) => (
                Envelope::Sealed(auth::seal(mk, &message, b"")),
                Envelope::Sealed(auth::seal(mk, &gap, b"")),
            ),
            None => (Envelope::Plain(message), Envelope::Plain(gap)),
        };
        let link = match self.links.entry((id, key.stream)) {
            std::collections::btree_map::Entry::Occupied(e) => e.into_mut(),
            std::collections::btree_map::Entry::Vacant(v) => {
                v.insert(Link::new(self.link.clone())?)
            }
        };
        let fate = link.push(now, key, message)?;
        let delivered = link.pop_ready(now);
        let arrived = delivered.iter().any(|m| m.claims().1 == seq);
        Ok(Relayed {
            fate,
            delivered,
            arrived,
            header,
            gap,
        })
    }

    /// Everything due at or before `now` on every link (a runtime with a clock calls this
    /// between messages), by link then delivery order.
    pub fn release(&mut self, now: Seconds) -> Vec<Envelope> {
        self.links
            .values_mut()
            .flat_map(|l| l.pop_ready(now))
            .collect()
    }

    /// Counters.
    pub fn stats(&self) -> RelayStats {
        let mut link = LinkStats::default();
        for l in self.links.values() {
            let s = l.stats();
            link.pushed += s.pushed;
            link.lost += s.lost;
            link.duplicated += s.duplicated;
            link.disconnected += s.disconnected;
            link.delivered += s.delivered;
        }
        RelayStats {
            perturbed: self.perturbed,
            link,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::Window;
    use fuzzylight_proto::{Features, Header, NoiseModel};

    fn features(id: u32, seq: u64) -> Envelope {
        Envelope::Plain(features_message(id, seq))
    }

    fn features_message(id: u32, seq: u64) -> Message {
        let header = Header {
            intersection: IntersectionId(id),
            seq,
            sim_time: Seconds(seq as f64),
            epoch: 0,
        };
        let v = vec![1.0; 12];
        Message::Features(Features {
            header,
            waiting: v.clone(),
            running: v.clone(),
            pressure: v.clone(),
            efficient_pressure: v,
        })
    }

    fn seq_of(m: &Envelope) -> u64 {
        m.claims().1
    }

    #[test]
    fn without_faults_every_message_arrives_at_once_with_the_noise_of_its_key() {
        let noise = NoiseConfig {
            model: NoiseModel::Gaussian { scale: 1.0 },
            ..NoiseConfig::default()
        };
        let mut relay = Relay::new(noise, LinkConfig::default()).unwrap();
        assert!(!relay.has_faults());
        let plain = Noise::new(noise).unwrap();
        for seq in [0, 15, 30] {
            let out = relay.relay(features(3, seq)).unwrap();
            assert!(out.arrived);
            let mut expected = features_message(3, seq);
            plain.corrupt(&mut expected);
            assert_eq!(out.delivered, vec![Envelope::Plain(expected)]);
        }
        assert_eq!(relay.stats().link.delivered, 3);
        assert!(relay.stats().perturbed > 0);
    }

    #[test]
    fn a_delayed_message_comes_with_the_first_message_sent_after_its_due_time() {
        let link = LinkConfig {
            delay: 20.0,
            ..LinkConfig::default()
        };
        let mut relay = Relay::new(NoiseConfig::default(), link).unwrap();
        let a = relay.relay(features(0, 0)).unwrap();
        assert!(!a.arrived && a.delivered.is_empty());
        let b = relay.relay(features(0, 15)).unwrap();
        assert!(!b.arrived && b.delivered.is_empty());
        let c = relay.relay(features(0, 30)).unwrap();
        assert_eq!(c.delivered.iter().map(seq_of).collect::<Vec<_>>(), vec![0]);
        // Other intersections have their own links.
        assert!(relay.relay(features(1, 0)).unwrap().delivered.is_empty());
        assert_eq!(
            relay
                .release(Seconds(100.0))
                .iter()
                .map(seq_of)
                .collect::<Vec<_>>(),
            vec![15, 30, 0]
        );
    }

    #[test]
    fn loss_and_outages_are_seeded_and_counted() {
        let link = LinkConfig {
            loss: 0.3,
            disconnections: vec![Window {
                start: 300.0,
                end: 600.0,
            }],
            seed: 7,
            ..LinkConfig::default()
        };
        let run = || {
            let mut relay = Relay::new(NoiseConfig::default(), link.clone()).unwrap();
            let arrived: Vec<u64> = (0..60)
                .map(|k| k * 15)
                .filter(|&s| relay.relay(features(2, s)).unwrap().arrived)
                .collect();
            (arrived, relay.stats())
        };
        let (arrived, stats) = run();
        assert_eq!(run().0, arrived, "same seed, same fates");
        assert!(arrived.iter().all(|&s| !(300..600).contains(&s)));
        assert_eq!(stats.link.disconnected, 20);
        assert!(stats.link.lost > 5 && stats.link.lost < 25, "{stats:?}");
        assert_eq!(
            stats.link.delivered as usize + stats.link.lost as usize + 20,
            60
        );
    }

    #[test]
    fn other_messages_are_refused() {
        let mut relay = Relay::new(NoiseConfig::default(), LinkConfig::default()).unwrap();
        let gap = Message::LinkGap(Header {
            intersection: IntersectionId(0),
            seq: 0,
            sim_time: Seconds(0.0),
            epoch: 0,
        });
        assert!(matches!(
            relay.relay(Envelope::Plain(gap)),
            Err(RelayError::NotRelayed(StreamKind::LinkGap))
        ));
    }
}
