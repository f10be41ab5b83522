//! Every integration test of fuzzylight-sensor-node, in one test binary: the `sensor-node`
//! binary's configuration from the outside (`config`). (Also what makes `cargo test` build the
//! binary that the deployment tests launch.)

mod config;
