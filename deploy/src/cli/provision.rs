//! `fuzzylight keygen` and `fuzzylight certs`: the secrets of a deployment ([`crate::keys`],
//! [`crate::certs`]).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::Args;

use crate::certs::CertsArgs;

/// `fuzzylight keygen`.
#[derive(Debug, Args)]
pub struct KeygenArgs {
    /// Number of intersections (keys 0..N), at most 65536.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=i64::from(crate::keys::MAX_PROVISIONED)))]
    pub intersections: u32,
    /// Directory for the key files (created; files are mode 600).
    #[arg(long)]
    pub out: PathBuf,
    /// Derive the keys from this seed (reproducible test topologies only).
    #[arg(long)]
    pub seed: Option<u64>,
}

/// Runs `fuzzylight keygen`.
pub fn keygen(args: &KeygenArgs) -> Result<ExitCode> {
    let keys = crate::keys::generate(args.intersections, args.seed)?;
    let paths = crate::keys::write(&args.out, &keys)?;
    println!(
        "wrote {} keys (mode 600) into {}",
        paths.len(),
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// Runs `fuzzylight certs`: prints every file it wrote.
pub fn certs(args: &CertsArgs) -> Result<ExitCode> {
    for path in crate::certs::run(args)? {
        println!("{}", path.display());
    }
    Ok(ExitCode::SUCCESS)
}
