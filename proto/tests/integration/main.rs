//! Every integration test of fuzzylight-proto, in one test binary: the wire format
//! (`codec`), on the shared message strategies (`common`).

mod codec;
mod common;
