//! Stream identity: which stream of an intersection a message travels on, and the one byte
//! that names it. This is the only table of stream codes: the sealed envelope carries the code
//! and its tag covers it ([`crate::auth`]), receivers keep one replay window per stream, and
//! the channel simulator's keyed draws hash it (fuzzylight-channel-sim's `keyed`). The
//! key-expression layout names the keys a stream travels on ([`crate::topics::Stream`], whose
//! [`crate::topics::Stream::carries`] maps a key to the stream it carries).
//!
//! | stream | code |
//! |---|---|
//! | [`StreamKind::Detections`] | 1 |
//! | [`StreamKind::Measurement`] | 2 |
//! | [`StreamKind::Features`] | 3 |
//! | [`StreamKind::PhaseRequest`] | 4 |
//! | [`StreamKind::SignalStatus`] | 5 |
//! | [`StreamKind::HandshakeRequest`] | 6 |
//! | [`StreamKind::HandshakeReply`] | 7 |
//! | [`StreamKind::LinkGap`] | 8 |
//!
//! The codes never change: they are on the wire, under every tag, and in the seed of every
//! noise and link draw (the channel draws for measurements, 2, and features, 3). Code 9 named
//! the sealed envelope itself in protocol version 1; a sealed message is now an
//! [`crate::envelope::Envelope`] and names its inner stream, so 9 stays unused.

use serde::{Deserialize, Serialize};

use crate::messages::Message;

/// The stream of an intersection a message belongs to (its sequence numbers are per stream).
/// Serialised as its [`code`](Self::code), one byte.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(into = "u8", try_from = "u8")]
#[repr(u8)]
pub enum StreamKind {
    /// Detector → sensor detections.
    Detections = 1,
    /// Sensor → controller measurements y.
    Measurement = 2,
    /// Sensor → baseline controller features.
    Features = 3,
    /// Controller → signal phase requests.
    PhaseRequest = 4,
    /// Signal → controller status.
    SignalStatus = 5,
    /// Sensor → controller handshake requests.
    HandshakeRequest = 6,
    /// Controller → sensor handshake replies.
    HandshakeReply = 7,
    /// The channel's gap notices (lockstep test topologies).
    LinkGap = 8,
}

/// A byte that is not a stream code.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("{0} is not a stream code")]
pub struct UnknownStream(pub u8);

impl StreamKind {
    /// Every stream, in code order.
    pub const ALL: [StreamKind; 8] = [
        Self::Detections,
        Self::Measurement,
        Self::Features,
        Self::PhaseRequest,
        Self::SignalStatus,
        Self::HandshakeRequest,
        Self::HandshakeReply,
        Self::LinkGap,
    ];

    /// The stable byte of the stream (never renumber).
    pub const fn code(self) -> u8 {
        self as u8
    }

    /// The stream of a code.
    pub fn from_code(code: u8) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.code() == code)
    }

    /// The stream a message travels on (sealed or not: [`crate::Envelope::stream`]).
    pub fn of(message: &Message) -> Self {
        match message {
            Message::Detections(_) => Self::Detections,
            Message::Measurement(_) => Self::Measurement,
            Message::Features(_) => Self::Features,
            Message::PhaseRequest(_) => Self::PhaseRequest,
            Message::SignalStatus(_) => Self::SignalStatus,
            Message::HandshakeRequest(_) => Self::HandshakeRequest,
            Message::HandshakeReply(_) => Self::HandshakeReply,
            Message::LinkGap(_) => Self::LinkGap,
        }
    }
}

impl From<StreamKind> for u8 {
    fn from(s: StreamKind) -> u8 {
        s.code()
    }
}

impl TryFrom<u8> for StreamKind {
    type Error = UnknownStream;

    fn try_from(code: u8) -> Result<Self, UnknownStream> {
        Self::from_code(code).ok_or(UnknownStream(code))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_codes_are_the_table() {
        let codes: Vec<u8> = StreamKind::ALL.iter().map(|s| s.code()).collect();
        assert_eq!(codes, (1..=8).collect::<Vec<u8>>());
        // The two codes the channel's keyed draws hash.
        assert_eq!(StreamKind::Measurement.code(), 2);
        assert_eq!(StreamKind::Features.code(), 3);
        for s in StreamKind::ALL {
            assert_eq!(StreamKind::from_code(s.code()), Some(s));
            assert_eq!(StreamKind::try_from(s.code()), Ok(s));
        }
        assert_eq!(StreamKind::from_code(0), None);
        assert_eq!(
            StreamKind::from_code(9),
            None,
            "9 was the envelope in protocol 1"
        );
        assert_eq!(StreamKind::try_from(10), Err(UnknownStream(10)));
    }

    #[test]
    fn serialised_as_its_code_byte() {
        for s in StreamKind::ALL {
            assert_eq!(postcard::to_allocvec(&s).unwrap(), vec![s.code()]);
            assert_eq!(postcard::from_bytes::<StreamKind>(&[s.code()]).unwrap(), s);
        }
        assert!(postcard::from_bytes::<StreamKind>(&[0]).is_err());
        assert!(postcard::from_bytes::<StreamKind>(&[42]).is_err());
    }
}
