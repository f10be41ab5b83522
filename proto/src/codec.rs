//! Wire encoding: one protocol-version byte, then the postcard encoding of an [`Envelope`] (on
//! a stream) or of a [`Message`] (the body of a sealed envelope). Decoding returns a typed
//! [`DecodeError`] and never panics.
//!
//! Version 2 (this one) puts every message in an [`Envelope`]; version 1 had the sealed
//! message as a ninth variant of [`Message`].

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::envelope::{Envelope, Sealed};
use crate::messages::Message;

/// The protocol version this build speaks.
pub const PROTOCOL_VERSION: u8 = 2;

/// Largest message accepted (bytes), so a hostile length cannot make a receiver allocate.
pub const MAX_MESSAGE_BYTES: usize = 1 << 20;

/// Why bytes could not be decoded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    /// The buffer ended before the message did.
    #[error("truncated message: {0} bytes")]
    Truncated(usize),
    /// The version byte is not one this build speaks.
    #[error("wrong protocol version {found} (this build speaks {supported})")]
    WrongVersion {
        /// Version byte found.
        found: u8,
        /// Version supported.
        supported: u8,
    },
    /// The buffer is larger than [`MAX_MESSAGE_BYTES`].
    #[error("oversized message: {len} bytes (limit {max})")]
    Oversized {
        /// Length received.
        len: usize,
        /// Limit.
        max: usize,
    },
    /// The bytes are not a valid message (bad tag, bad value, trailing bytes).
    #[error("bad value: {0}")]
    BadValue(String),
}

/// An envelope by reference: encodes exactly as [`Envelope`] does.
#[derive(Serialize)]
enum EnvelopeRef<'a> {
    Plain(&'a Message),
    #[allow(dead_code)]
    Sealed(&'a Sealed),
}

fn encode_value<T: Serialize + ?Sized>(value: &T) -> Vec<u8> {
    encode_versioned(PROTOCOL_VERSION, value)
}

/// `version`, then the postcard encoding of `value` (the protocol's messages, and the lockstep
/// coordination messages with their own version).
pub(crate) fn encode_versioned<T: Serialize + ?Sized>(version: u8, value: &T) -> Vec<u8> {
    let mut out = vec![version];
    // Serialising these plain data types into a Vec cannot fail.
    let body = postcard::to_allocvec(value).expect("postcard encoding of plain data into a Vec");
    out.extend_from_slice(&body);
    out
}

/// Encodes an envelope with its version byte.
pub fn encode(envelope: &Envelope) -> Vec<u8> {
    encode_value(envelope)
}

/// Encodes a plain message as the envelope [`Envelope::Plain`] would be (without a copy).
pub fn encode_plain(message: &Message) -> Vec<u8> {
    encode_value(&EnvelopeRef::Plain(message))
}

/// Encodes a message alone with its version byte: the body of a sealed envelope.
pub fn encode_message(message: &Message) -> Vec<u8> {
    encode_value(message)
}

/// Decodes an envelope, checking size and version first.
pub fn decode(bytes: &[u8]) -> Result<Envelope, DecodeError> {
    decode_value(bytes)
}

/// Decodes a message alone (the body of a sealed envelope).
pub fn decode_message(bytes: &[u8]) -> Result<Message, DecodeError> {
    decode_value(bytes)
}

fn decode_value<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, DecodeError> {
    decode_versioned(PROTOCOL_VERSION, bytes)
}

/// The inverse of [`encode_versioned`]: checks the size, then the version, then decodes the
/// whole rest (trailing bytes are an error).
pub(crate) fn decode_versioned<T: DeserializeOwned>(
    supported: u8,
    bytes: &[u8],
) -> Result<T, DecodeError> {
    if bytes.len() > MAX_MESSAGE_BYTES {
        return Err(DecodeError::Oversized {
            len: bytes.len(),
            max: MAX_MESSAGE_BYTES,
        });
    }
    let Some((&version, body)) = bytes.split_first() else {
        return Err(DecodeError::Truncated(0));
    };
    if version != supported {
        return Err(DecodeError::WrongVersion {
            found: version,
            supported,
        });
    }
    match postcard::take_from_bytes::<T>(body) {
        Ok((value, [])) => Ok(value),
        Ok((_, rest)) => Err(DecodeError::BadValue(format!(
            "{} trailing bytes",
            rest.len()
        ))),
        Err(postcard::Error::DeserializeUnexpectedEnd) => Err(DecodeError::Truncated(bytes.len())),
        Err(e) => Err(DecodeError::BadValue(e.to_string())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ids::{IntersectionId, Seconds};
    use crate::messages::Header;

    #[test]
    fn a_plain_message_encodes_as_its_envelope() {
        let m = Message::LinkGap(Header {
            intersection: IntersectionId(3),
            seq: 9,
            sim_time: Seconds(9.0),
            epoch: 1,
        });
        let e = Envelope::Plain(m.clone());
        assert_eq!(encode_plain(&m), encode(&e));
        assert_eq!(decode(&encode(&e)), Ok(e));
        assert_eq!(decode_message(&encode_message(&m)), Ok(m));
    }
}
