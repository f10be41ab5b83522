//! Every integration test of fuzzylight-channel-sim, in one test binary: the `channel-sim`
//! binary's configuration from the outside (`config`). (Also what makes `cargo test` build the
//! binary that the deployment tests launch.)

mod config;
