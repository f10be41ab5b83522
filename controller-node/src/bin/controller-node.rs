//! `controller-node`: one or several intersections' controllers (see
//! `fuzzylight_controller_node::node`).

fn main() -> std::process::ExitCode {
    fuzzylight_controller_node::node::main_entry(std::env::args_os())
}
