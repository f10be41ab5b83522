//! The `fuzzylight` binary from the outside (one test binary; each module a command or a
//! concern): the golden benchmark cells, the CLI's output and errors, `certs`, and
//! `bench --record` with `replay`. What runs in one process without the binary is tested in
//! fuzzylight-harness.

mod certs;
mod cityflow_config;
mod cli;
mod golden;
mod recording;
mod util;
