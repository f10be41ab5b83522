//! Any bytes as a recording: the reader opens or refuses it, and yields records up to the
//! first damage, never a panic and never a record after an error.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(reader) = fuzzylight_proto::recording::Reader::open(data) {
        let mut failed = false;
        for item in reader {
            assert!(!failed, "a record after damage");
            failed = item.is_err();
        }
    }
});
