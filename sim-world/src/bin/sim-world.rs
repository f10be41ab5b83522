//! `sim-world`: serves the simulated city to a FuzzyLight deployment (see
//! `fuzzylight_sim_world::node`).

fn main() -> std::process::ExitCode {
    fuzzylight_sim_world::node::main_entry(std::env::args_os())
}
