//! The key-expression (topic) layout of a deployment, as plain strings: no zenoh types here.
//!
//! Every key starts with `fuzzylight/<scope>/`, where the scope names one deployment (a city, a
//! test, a launcher run), so deployments sharing a network or a router never see each other.
//!
//! | key | what travels on it |
//! |---|---|
//! | `fuzzylight/<scope>/i/<id>/detections` | world → remote detector sources ([`crate::Detections`]) |
//! | `fuzzylight/<scope>/i/<id>/y-raw` | sensor → channel: y as measured |
//! | `fuzzylight/<scope>/i/<id>/y` | channel → controller: y as received |
//! | `fuzzylight/<scope>/i/<id>/features-raw` | sensor → channel: baseline features |
//! | `fuzzylight/<scope>/i/<id>/features` | channel → controller: features as received |
//! | `fuzzylight/<scope>/i/<id>/command` | controller → signal: phase requests (real-time mode) |
//! | `fuzzylight/<scope>/i/<id>/status` | signal → controller: signal status |
//! | `fuzzylight/<scope>/i/<id>/handshake` | the controller's queryable: handshake request → reply |
//! | `fuzzylight/<scope>/i/<id>/layout` | the world's queryable: the intersection's [`crate::SensorLayout`] |
//! | `fuzzylight/<scope>/i/<id>/ack` | controller → world: lockstep answers (the world takes an answer only for the intersection of its key, which only that controller may write) |
//! | `fuzzylight/<scope>/i/<id>/spat` | signal → anyone: SAE J2735 SPaT as JSON, every step (`docs/SPAT.md`; plain JSON, never sealed: a SPaT is broadcast in the clear) |
//! | `fuzzylight/<scope>/world/tick` | world → everyone: lockstep ticks ([`crate::lockstep`]) |
//! | `fuzzylight/<scope>/alive/<role>/<id>` | liveliness tokens (presence) |
//!
//! The iceoryx2 service of the detector path on one host is [`Topics::detector_service`]
//! (`fuzzylight/<scope>/detector/<id>`), the same naming under another transport.

use crate::ids::IntersectionId;
use crate::stream::StreamKind;

/// First chunk of every key.
pub const ROOT: &str = "fuzzylight";

/// Longest scope accepted, in bytes.
pub const MAX_SCOPE_LEN: usize = 64;

/// One per-intersection stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Stream {
    /// World → remote detector sources.
    Detections,
    /// Sensor → channel: y as measured.
    YRaw,
    /// Channel → controller: y as received.
    Y,
    /// Sensor → channel: features.
    FeaturesRaw,
    /// Channel → controller: features as received.
    Features,
    /// Controller → signal.
    Command,
    /// Signal → controller.
    Status,
    /// The controller's handshake queryable.
    Handshake,
    /// The world's layout queryable.
    Layout,
    /// Controller → world: lockstep answers.
    Ack,
    /// Signal → anyone: SAE J2735 SPaT as JSON (`docs/SPAT.md`).
    Spat,
}

impl Stream {
    /// Every stream, in table order.
    pub const ALL: [Stream; 11] = [
        Self::Detections,
        Self::YRaw,
        Self::Y,
        Self::FeaturesRaw,
        Self::Features,
        Self::Command,
        Self::Status,
        Self::Handshake,
        Self::Layout,
        Self::Ack,
        Self::Spat,
    ];

    /// The last chunk of the key.
    pub fn chunk(self) -> &'static str {
        match self {
            Self::Detections => "detections",
            Self::YRaw => "y-raw",
            Self::Y => "y",
            Self::FeaturesRaw => "features-raw",
            Self::Features => "features",
            Self::Command => "command",
            Self::Status => "status",
            Self::Handshake => "handshake",
            Self::Layout => "layout",
            Self::Ack => "ack",
            Self::Spat => "spat",
        }
    }

    /// Parses a last chunk.
    pub fn from_chunk(chunk: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.chunk() == chunk)
    }

    /// The stream of the messages this key carries, sealed or plain ([`StreamKind`]; the
    /// channel's gap notices travel on `…/y` and `…/features` too). `None` for the
    /// queryables, the lockstep answers and the SPaT (JSON, not the protocol's envelope),
    /// which carry no stream message.
    pub fn carries(self) -> Option<StreamKind> {
        match self {
            Self::Detections => Some(StreamKind::Detections),
            Self::YRaw | Self::Y => Some(StreamKind::Measurement),
            Self::FeaturesRaw | Self::Features => Some(StreamKind::Features),
            Self::Command => Some(StreamKind::PhaseRequest),
            Self::Status => Some(StreamKind::SignalStatus),
            Self::Handshake | Self::Layout | Self::Ack | Self::Spat => None,
        }
    }
}

/// The role of a node, as named in liveliness keys.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Role {
    /// The world simulator (or a signal adapter).
    World,
    /// A sensor node.
    Sensor,
    /// The channel simulator.
    Channel,
    /// A controller node.
    Controller,
}

impl Role {
    /// Every role.
    pub const ALL: [Role; 4] = [Self::World, Self::Sensor, Self::Channel, Self::Controller];

    /// The key chunk.
    pub fn chunk(self) -> &'static str {
        match self {
            Self::World => "world",
            Self::Sensor => "sensor",
            Self::Channel => "channel",
            Self::Controller => "controller",
        }
    }

    /// Parses a key chunk.
    pub fn from_chunk(chunk: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|r| r.chunk() == chunk)
    }
}

/// Why a scope is unusable as a key chunk.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TopicError {
    /// The scope is empty or too long.
    #[error("scope must be 1..={MAX_SCOPE_LEN} bytes, got {0}")]
    BadLength(usize),
    /// The scope holds a character that has a meaning in key expressions.
    #[error("scope {scope:?} may only hold ASCII letters, digits, '-', '_' and '.'")]
    BadChar {
        /// The scope given.
        scope: String,
    },
}

/// A liveliness key taken apart.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AliveKey {
    /// The node's role.
    pub role: Role,
    /// The node's id: the intersection for sensors and controllers, a process index otherwise.
    pub id: u32,
}

/// The keys of one deployment scope.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topics {
    scope: String,
}

impl Topics {
    /// The keys of `scope`; letters, digits, `-`, `_` and `.` only, so no key-expression
    /// wildcard or separator can hide in it.
    pub fn new(scope: &str) -> Result<Self, TopicError> {
        if scope.is_empty() || scope.len() > MAX_SCOPE_LEN {
            return Err(TopicError::BadLength(scope.len()));
        }
        let ok = |c: char| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.');
        if !scope.chars().all(ok) || scope.starts_with('.') {
            return Err(TopicError::BadChar {
                scope: scope.to_owned(),
            });
        }
        Ok(Self {
            scope: scope.to_owned(),
        })
    }

    /// The scope.
    pub fn scope(&self) -> &str {
        &self.scope
    }

    /// `fuzzylight/<scope>`.
    pub fn prefix(&self) -> String {
        format!("{ROOT}/{}", self.scope)
    }

    /// `fuzzylight/<scope>/i/<id>/<stream>`.
    pub fn intersection(&self, id: IntersectionId, stream: Stream) -> String {
        format!("{ROOT}/{}/i/{}/{}", self.scope, id.0, stream.chunk())
    }

    /// `fuzzylight/<scope>/i/*/<stream>`: one stream of every intersection.
    pub fn every_intersection(&self, stream: Stream) -> String {
        format!("{ROOT}/{}/i/*/{}", self.scope, stream.chunk())
    }

    /// The intersection and stream of a per-intersection key of this scope.
    pub fn parse_intersection(&self, key: &str) -> Option<(IntersectionId, Stream)> {
        let rest = key.strip_prefix(ROOT)?.strip_prefix('/')?;
        let rest = rest
            .strip_prefix(self.scope.as_str())?
            .strip_prefix("/i/")?;
        let (id, stream) = rest.split_once('/')?;
        Some((IntersectionId(parse_id(id)?), Stream::from_chunk(stream)?))
    }

    /// `fuzzylight/<scope>/world/tick`.
    pub fn world_tick(&self) -> String {
        format!("{ROOT}/{}/world/tick", self.scope)
    }

    /// `fuzzylight/<scope>/alive/<role>/<id>`.
    pub fn alive(&self, role: Role, id: u32) -> String {
        format!("{ROOT}/{}/alive/{}/{id}", self.scope, role.chunk())
    }

    /// `fuzzylight/<scope>/alive/<role>/*`.
    pub fn alive_role(&self, role: Role) -> String {
        format!("{ROOT}/{}/alive/{}/*", self.scope, role.chunk())
    }

    /// `fuzzylight/<scope>/alive/**`.
    pub fn alive_all(&self) -> String {
        format!("{ROOT}/{}/alive/**", self.scope)
    }

    /// Takes a liveliness key of this scope apart.
    pub fn parse_alive(&self, key: &str) -> Option<AliveKey> {
        let rest = key.strip_prefix(ROOT)?.strip_prefix('/')?;
        let rest = rest
            .strip_prefix(self.scope.as_str())?
            .strip_prefix("/alive/")?;
        let (role, id) = rest.split_once('/')?;
        Some(AliveKey {
            role: Role::from_chunk(role)?,
            id: parse_id(id)?,
        })
    }

    /// The iceoryx2 service name of intersection `id`'s detector feed on one host.
    pub fn detector_service(&self, id: IntersectionId) -> String {
        format!("{ROOT}/{}/detector/{}", self.scope, id.0)
    }
}

fn parse_id(text: &str) -> Option<u32> {
    // Only canonical decimal: no sign, no leading zeros, so one id has one key.
    if text.is_empty() || (text.len() > 1 && text.starts_with('0')) {
        return None;
    }
    if !text.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    text.parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_follow_the_layout() {
        let t = Topics::new("city-1").unwrap();
        assert_eq!(
            t.intersection(IntersectionId(3), Stream::YRaw),
            "fuzzylight/city-1/i/3/y-raw"
        );
        assert_eq!(
            t.every_intersection(Stream::Features),
            "fuzzylight/city-1/i/*/features"
        );
        assert_eq!(t.world_tick(), "fuzzylight/city-1/world/tick");
        assert_eq!(
            t.intersection(IntersectionId(2), Stream::Ack),
            "fuzzylight/city-1/i/2/ack"
        );
        assert_eq!(
            t.intersection(IntersectionId(4), Stream::Spat),
            "fuzzylight/city-1/i/4/spat"
        );
        assert_eq!(Stream::Spat.carries(), None);
        assert_eq!(t.alive(Role::Sensor, 2), "fuzzylight/city-1/alive/sensor/2");
        assert_eq!(
            t.detector_service(IntersectionId(0)),
            "fuzzylight/city-1/detector/0"
        );
    }

    #[test]
    fn keys_parse_back() {
        let t = Topics::new("s").unwrap();
        for stream in Stream::ALL {
            let key = t.intersection(IntersectionId(17), stream);
            assert_eq!(
                t.parse_intersection(&key),
                Some((IntersectionId(17), stream))
            );
        }
        for role in Role::ALL {
            let key = t.alive(role, 5);
            assert_eq!(t.parse_alive(&key), Some(AliveKey { role, id: 5 }));
        }
    }

    #[test]
    fn foreign_and_malformed_keys_do_not_parse() {
        let t = Topics::new("s").unwrap();
        assert_eq!(t.parse_intersection("fuzzylight/other/i/1/y"), None);
        assert_eq!(t.parse_intersection("fuzzylight/s/i/01/y"), None);
        assert_eq!(t.parse_intersection("fuzzylight/s/i/-1/y"), None);
        assert_eq!(t.parse_intersection("fuzzylight/s/i/1/nope"), None);
        assert_eq!(t.parse_intersection("fuzzylight/s/i/99999999999/y"), None);
        assert_eq!(t.parse_alive("fuzzylight/s/alive/ghost/1"), None);
        assert_eq!(t.parse_alive("fuzzylight/s/alive/sensor"), None);
    }

    #[test]
    fn scopes_with_key_syntax_are_rejected() {
        for bad in [
            "",
            "a/b",
            "*",
            "a**",
            "$x",
            "a?b",
            ".hidden",
            &"x".repeat(65),
        ] {
            assert!(Topics::new(bad).is_err(), "{bad:?} accepted");
        }
        assert!(Topics::new("test_1.run-2").is_ok());
    }
}
