//! `fuzzylight scenario grid|city1|city2`: a grid (the benchmark's, or with chosen lanes, road
//! lengths, three-way junctions and phase plan) and its demand, or an embedded scenario, written
//! as CityFlow JSON.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use fuzzylight_sim_world::scenario::{
    DemandProfile, Embedded, NetSpec, PhasePlan, ThreeWay, generate_network_flows,
    generate_network_roadnet,
};

/// `fuzzylight scenario ...`.
#[derive(Debug, Subcommand)]
pub enum ScenarioCommand {
    /// A rows × cols grid with the benchmark roadnets' conventions and Poisson demand; with
    /// chosen lanes, road lengths, three-way junctions and phase plan a heterogeneous one.
    Grid(GridArgs),
    /// The embedded City1 (`--scenario city1`): 2 × 2 benchmark intersections.
    City1(EmbeddedArgs),
    /// The embedded City2 (`--scenario city2`): 18 intersections on a 1 × 14 and a 1 × 4
    /// arterial, four- and three-way junctions, 2 or 3 lanes east–west, 3 north–south,
    /// 400 m and 800 m roads, the paired 5-phase plan, City1's demand, seed 2.
    City2(EmbeddedArgs),
}

/// `fuzzylight scenario city1|city2`.
#[derive(Debug, Args)]
pub struct EmbeddedArgs {
    /// Another demand on the same network (as for `grid`); default: the embedded one.
    #[arg(long)]
    pub demand: Option<String>,
    /// Another seed of the arrivals and turns; default: the embedded one.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Output directory (created); writes roadnet.json and flow.json.
    #[arg(long)]
    pub out: PathBuf,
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
    /// Length of the east–west roads (m): one value, or cols + 1 comma-separated, west to
    /// east (the first and last reach the boundary).
    #[arg(long, value_delimiter = ',', default_value = "400")]
    pub ew_length: Vec<f64>,
    /// Length of the north–south roads (m): one value, or rows + 1, south to north.
    #[arg(long, value_delimiter = ',', default_value = "800")]
    pub ns_length: Vec<f64>,
    /// Lanes of the east–west roads: one value, or one per row (south to north), 1–6.
    #[arg(long, value_delimiter = ',', default_value = "3")]
    pub ew_lanes: Vec<usize>,
    /// Lanes of the north–south roads: one value, or one per column (west to east), 1–6.
    #[arg(long, value_delimiter = ',', default_value = "3")]
    pub ns_lanes: Vec<usize>,
    /// Three-way junctions, `X:Y:ARM` (column, row, the missing arm: east, north, west or
    /// south), comma-separated, e.g. `2:1:north,4:1:south`.
    #[arg(long, value_delimiter = ',')]
    pub three_way: Vec<ThreeWay>,
    /// Phase plan: `benchmark` (9 phases: a clearance and 8 greens), `paired` (5: a clearance
    /// and the 4 paired greens) or `alternating` (8: each paired green and its clearance).
    #[arg(long, default_value = "benchmark")]
    pub plan: PhasePlan,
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
    let spec = NetSpec {
        rows: args.rows,
        cols: args.cols,
        ew_lengths: args.ew_length.clone(),
        ns_lengths: args.ns_length.clone(),
        ew_lanes: args.ew_lanes.clone(),
        ns_lanes: args.ns_lanes.clone(),
        three_way: args.three_way.clone(),
        plan: args.plan,
        node_offset: (0, 0),
        origin: (0.0, 0.0),
    };
    let demand = match &args.demand {
        Some(text) => DemandProfile::parse(&read_arg_or_file(text)?).context("parsing --demand")?,
        None => DemandProfile::default(),
    };
    let parts = [spec];
    let roadnet = generate_network_roadnet(&parts)?;
    let flow = generate_network_flows(&parts, &demand, args.seed)?;
    write_pair(&args.out, &roadnet, &flow)
}

/// Runs `fuzzylight scenario city1|city2`.
pub fn embedded(which: Embedded, args: &EmbeddedArgs) -> Result<ExitCode> {
    let (roadnet, mut flow) = which.files();
    if args.demand.is_some() || args.seed.is_some() {
        let demand = match &args.demand {
            Some(text) => {
                DemandProfile::parse(&read_arg_or_file(text)?).context("parsing --demand")?
            }
            None => which.demand(),
        };
        let seed = args.seed.unwrap_or(which.seed());
        flow = generate_network_flows(&which.parts(), &demand, seed)?;
    }
    write_pair(&args.out, &roadnet, &flow)
}

fn write_pair(out: &Path, roadnet: &str, flow: &str) -> Result<ExitCode> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    write(&out.join("roadnet.json"), roadnet)?;
    write(&out.join("flow.json"), flow)?;
    println!(
        "wrote {} and {}",
        out.join("roadnet.json").display(),
        out.join("flow.json").display()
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
