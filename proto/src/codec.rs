//! Wire encoding: one protocol-version byte, then the postcard encoding of a [`Message`].
//! Decoding returns a typed [`DecodeError`] and never panics.

use crate::messages::Message;

/// The protocol version this build speaks.
pub const PROTOCOL_VERSION: u8 = 1;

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

/// Encodes a message with its version byte.
pub fn encode(message: &Message) -> Vec<u8> {
    let mut out = vec![PROTOCOL_VERSION];
    // Serialising these plain data types into a Vec cannot fail.
    let body = postcard::to_allocvec(message).expect("postcard encoding of a Message into a Vec");
    out.extend_from_slice(&body);
    out
}

/// Decodes a message, checking size and version first.
pub fn decode(bytes: &[u8]) -> Result<Message, DecodeError> {
    if bytes.len() > MAX_MESSAGE_BYTES {
        return Err(DecodeError::Oversized {
            len: bytes.len(),
            max: MAX_MESSAGE_BYTES,
        });
    }
    let Some((&version, body)) = bytes.split_first() else {
        return Err(DecodeError::Truncated(0));
    };
    if version != PROTOCOL_VERSION {
        return Err(DecodeError::WrongVersion {
            found: version,
            supported: PROTOCOL_VERSION,
        });
    }
    match postcard::take_from_bytes::<Message>(body) {
        Ok((message, [])) => Ok(message),
        Ok((_, rest)) => Err(DecodeError::BadValue(format!(
            "{} trailing bytes",
            rest.len()
        ))),
        Err(postcard::Error::DeserializeUnexpectedEnd) => Err(DecodeError::Truncated(bytes.len())),
        Err(e) => Err(DecodeError::BadValue(e.to_string())),
    }
}
