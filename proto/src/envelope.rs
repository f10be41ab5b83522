//! What travels on a stream: an [`Envelope`] holds either a plain [`Message`] or a [`Sealed`]
//! one, so that a message can never be sealed twice and sealing cannot fail
//! ([`crate::auth::seal`] takes a plain message and gives a sealed one).

use serde::{Deserialize, Serialize};

use crate::ids::IntersectionId;
use crate::messages::Message;
use crate::stream::StreamKind;

/// An authenticated message: the encoded inner message, the fields that select its key and
/// its replay window, and the tag over them ([`crate::auth`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sealed {
    /// The intersection (selects the key).
    pub intersection: IntersectionId,
    /// The epoch (selects the message key; [`crate::auth::HANDSHAKE_EPOCH`] for handshakes).
    pub epoch: u32,
    /// The inner message's stream.
    pub stream: StreamKind,
    /// The inner message's sequence number.
    pub seq: u64,
    /// The inner message, encoded ([`crate::codec::encode_message`]).
    pub body: Vec<u8>,
    /// HMAC-SHA256 over all of the above (and the associated data).
    pub tag: [u8; 32],
}

/// A message as it travels: plain, or sealed with its pair's key.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Envelope {
    /// An unauthenticated message (a lab setup without keys).
    Plain(Message),
    /// An authenticated one.
    Sealed(Sealed),
}

impl Envelope {
    /// The stream of what it carries: a plain message's own, a sealed message's as its
    /// envelope names it (checked only when it is opened).
    pub fn stream(&self) -> StreamKind {
        match self {
            Self::Plain(m) => StreamKind::of(m),
            Self::Sealed(s) => s.stream,
        }
    }

    /// The intersection and sequence number it claims (a sealed message's as sealed).
    pub fn claims(&self) -> (IntersectionId, u64) {
        match self {
            Self::Plain(m) => m.claims(),
            Self::Sealed(s) => (s.intersection, s.seq),
        }
    }

    /// The plain message, if it is one.
    pub fn plain(&self) -> Option<&Message> {
        match self {
            Self::Plain(m) => Some(m),
            Self::Sealed(_) => None,
        }
    }

    /// The sealed message, if it is one.
    pub fn sealed(&self) -> Option<&Sealed> {
        match self {
            Self::Plain(_) => None,
            Self::Sealed(s) => Some(s),
        }
    }
}

impl From<Message> for Envelope {
    fn from(m: Message) -> Self {
        Self::Plain(m)
    }
}

impl From<Sealed> for Envelope {
    fn from(s: Sealed) -> Self {
        Self::Sealed(s)
    }
}
