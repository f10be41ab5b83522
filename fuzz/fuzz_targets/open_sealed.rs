//! Any bytes as a sealed message for a fixed key: decoding and opening never panic, and
//! nothing opens without the key's tag.
#![no_main]
use fuzzylight_proto::auth::{Key, MessageKey, open};
use fuzzylight_proto::{Envelope, IntersectionId};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let key = MessageKey::for_epoch(&Key::from_bytes([3; 32]), IntersectionId(0), 1);
    if let Ok(Envelope::Sealed(s)) = fuzzylight_proto::decode(data) {
        // A random tag verifies with probability 2^-256.
        assert!(open(&key, &s, b"").is_err());
    }
});
