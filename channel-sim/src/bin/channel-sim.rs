//! `channel-sim`: the noisy link of a test deployment (see `fuzzylight_channel_sim::node`).

fn main() -> std::process::ExitCode {
    fuzzylight_channel_sim::node::main_entry(std::env::args_os())
}
