//! `sensor-node`: one or several intersections' sensors (see `fuzzylight_sensor_node::node`).

fn main() -> std::process::ExitCode {
    fuzzylight_sensor_node::node::main_entry(std::env::args_os())
}
