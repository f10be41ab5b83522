//! End-to-end tests of FuzzyLight edge across real node processes (`tests/integration/`), and the
//! multi-call node binary they start (`fuzzylight-e2e-node <node> [args]`).
//!
//! Terminology:
//! - **deployment**: world, channel, sensors and controllers as separate processes on
//!   127.0.0.1, in a scope of their own ([`fuzzylight_deploy::launcher::Deployment`]).
//! - **event line**: a JSON line the world prints on stdout (progress, presence, fallbacks,
//!   the report); tests wait on them, each wait with a deadline.

use std::ffi::OsString;
use std::process::ExitCode;

/// Runs the node named by the first argument with the remaining arguments, or, when the
/// executable is called by a node's name (a link or copy named `sim-world`, ...), that node
/// with all the arguments, as the real binary would be called.
pub fn multi_call(args: impl IntoIterator<Item = OsString>) -> ExitCode {
    let mut args = args.into_iter().peekable();
    let called_as = args
        .peek()
        .and_then(|a| std::path::Path::new(a).file_name())
        .and_then(|n| n.to_str())
        .map(str::to_owned);
    if let Some(name) = called_as.as_deref()
        && NODES.contains(&name)
    {
        return run(name, args);
    }
    let _self = args.next();
    let Some(node) = args.next() else {
        eprintln!(
            "usage: fuzzylight-e2e-node <sim-world|sensor-node|channel-sim|controller-node> [args]"
        );
        return ExitCode::from(2);
    };
    let rest = std::iter::once(node.clone()).chain(args);
    match node.to_str() {
        Some(name) if NODES.contains(&name) => run(name, rest),
        _ => {
            eprintln!("unknown node {node:?}");
            ExitCode::from(2)
        }
    }
}

/// The node binaries this executable can be.
pub const NODES: [&str; 4] = ["sim-world", "sensor-node", "channel-sim", "controller-node"];

fn run(name: &str, args: impl Iterator<Item = OsString>) -> ExitCode {
    match name {
        "sim-world" => fuzzylight_sim_world::node::main_entry(args),
        "sensor-node" => fuzzylight_sensor_node::node::main_entry(args),
        "channel-sim" => fuzzylight_channel_sim::node::main_entry(args),
        _ => fuzzylight_controller_node::node::main_entry(args),
    }
}
