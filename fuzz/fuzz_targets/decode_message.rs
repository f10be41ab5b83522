//! Any bytes into the protocol decoder: an error or a message whose encoding decodes and
//! encodes again to the same bytes (bytes, not values: a NaN is not equal to itself), never a
//! panic.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(m) = fuzzylight_proto::decode(data) {
        let bytes = fuzzylight_proto::encode(&m);
        let again = fuzzylight_proto::decode(&bytes).expect("an encoded message decodes");
        assert_eq!(fuzzylight_proto::encode(&again), bytes);
    }
});
