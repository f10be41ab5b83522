//! `fuzzylight scenario grid`: a benchmark-style grid and its demand, written as CityFlow JSON.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use fuzzylight_sim_world::scenario::{DemandProfile, GridSpec, generate_flows, generate_roadnet};

/// `fuzzylight scenario ...`.
#[derive(Debug, Subcommand)]
pub enum ScenarioCommand {
    /// A rows × cols grid with the benchmark roadnets' conventions and Poisson demand.
    Grid(GridArgs),
}

/// `fuzzylight scenario grid`.
#[derive(Debug, Args)]
pub struct GridArgs {
    /// Rows of intersections.
    #[arg(long)]
    pub rows: usize,
    /// Columns of intersections.
    #[arg(long)]
    pub cols: usize,
    /// Spacing of the columns: length of the east–west roads (m).
    #[arg(long, default_value_t = 400.0)]
    pub ew_length: f64,
    /// Spacing of the rows: length of the north–south roads (m).
    #[arg(long, default_value_t = 800.0)]
    pub ns_length: f64,
    /// Demand profile: `start-end:veh_per_hour,...[;left=L,through=T,right=R]`, or JSON, or
    /// `@FILE` to read either from a file. Default: City1's peak/normal/off-peak hour.
    #[arg(long)]
    pub demand: Option<String>,
    /// Seed of the arrivals and turns.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output directory (created); writes roadnet.json and flow.json.
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `fuzzylight scenario grid`.
pub fn grid(args: &GridArgs) -> Result<ExitCode> {
    let spec = GridSpec {
        rows: args.rows,
        cols: args.cols,
        ew_length: args.ew_length,
        ns_length: args.ns_length,
    };
    let demand = match &args.demand {
        Some(text) => DemandProfile::parse(&read_arg_or_file(text)?).context("parsing --demand")?,
        None => DemandProfile::default(),
    };
    let roadnet = generate_roadnet(&spec)?;
    let flow = generate_flows(&spec, &demand, args.seed)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    write(&args.out.join("roadnet.json"), &roadnet)?;
    write(&args.out.join("flow.json"), &flow)?;
    println!(
        "wrote {} and {}",
        args.out.join("roadnet.json").display(),
        args.out.join("flow.json").display()
    );
    Ok(ExitCode::SUCCESS)
}

/// The value itself, or with a leading `@` the text of the file it names.
fn read_arg_or_file(value: &str) -> Result<String> {
    match value.strip_prefix('@') {
        Some(path) => std::fs::read_to_string(path).with_context(|| format!("reading {path}")),
        None => Ok(value.to_owned()),
    }
}

fn write(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}
