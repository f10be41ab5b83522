//! `fuzzylight-e2e-node <node> [args]`: every node in one executable, for the end-to-end tests.

fn main() -> std::process::ExitCode {
    fuzzylight_tests::multi_call(std::env::args_os())
}
