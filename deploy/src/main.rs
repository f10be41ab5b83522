//! The `fuzzylight` command: parses arguments, sets up tracing, runs the chosen subcommand and
//! maps errors to an exit code.

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = fuzzylight_deploy::cli::Cli::parse();
    fuzzylight_deploy::cli::init_tracing(cli.log_json);
    match fuzzylight_deploy::cli::run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            // `run` stopped by SIGTERM/SIGINT/SIGHUP: 128 + the signal, as a shell reports it.
            match e.downcast_ref::<fuzzylight_deploy::launcher::StoppedBySignal>() {
                Some(stopped) => ExitCode::from(stopped.exit_code()),
                None => ExitCode::from(2),
            }
        }
    }
}
