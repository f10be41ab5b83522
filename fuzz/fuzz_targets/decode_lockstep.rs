//! Any bytes into the lockstep coordination decoder: never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = fuzzylight_proto::lockstep::decode(data);
});
