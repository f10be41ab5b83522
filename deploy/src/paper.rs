//! `fuzzylight paper`: the paper's two main tables (noise-free, its Table 1; under Gaussian
//! s = 1, its robustness table) and FuzzyLight's noise sweeps, as separate `fuzzylight train` and
//! `fuzzylight bench` processes (one per cell, `--jobs` at a time, `RAYON_NUM_THREADS=1`), so
//! every number in the tables is the output of a command a reader can run again.
//!
//! Protocol (issue "The paper's tables"): each learning method trains once per dataset under
//! Gaussian s = 1 for `rounds` rounds; every round ends with an evaluation episode noise-free and
//! one under Gaussian s = 1; a cell of a learning method is the mean ± std (population) over the
//! last 10 rounds; a method that does not learn (the baselines, `fuzzylight-phase`) is one
//! deterministic episode (std 0). The sweeps evaluate FuzzyLight's last 10 rounds' checkpoints
//! at each scale.
//!
//! Layout of `out`: `runs/<dataset>/<method>/` (the training runs, with `round-<k>/`
//! checkpoints), `cells/<dataset>/<method>/<noise>[@round-<k>].json` (one bench episode each),
//! then `results.json`, `tables.md` and the PNG charts. A finished job leaves its file, and
//! `--resume` runs only the jobs whose file is missing.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Condvar, Mutex};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use fuzzylight_channel_sim::NoiseModel;
use fuzzylight_controller_node::duration::{Provenance, set_provenance};
use fuzzylight_controller_node::fuzzylight::Variant;
use fuzzylight_harness::experiment::NamedStrategy;
use fuzzylight_harness::plot::{self, Bars, Series, XAxis};
use fuzzylight_harness::train::Progress;
use fuzzylight_sim_world::data::Dataset;
use fuzzylight_sim_world::scenario::Embedded;
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};

/// Rounds a learning method's cell averages over (the paper's last 10).
pub const LAST_ROUNDS: u32 = 10;

/// The Gaussian scales of the paper's sweep.
pub const GAUSSIAN_SWEEP: [f64; 6] = [0.5, 1.0, 1.5, 2.0, 3.0, 5.0];
/// The uniform scales of the paper's sweep.
pub const UNIFORM_SWEEP: [f64; 5] = [0.5, 1.0, 3.0, 5.0, 7.0];

/// The noise every learning method trains under, and the tables' noisy column.
pub const TRAIN_NOISE: &str = "gaussian:1";

/// A dataset of the tables: a benchmark dataset or an embedded city.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PaperDataset {
    /// JiNan1–3, HangZhou1–2.
    Benchmark(Dataset),
    /// City1 or City2.
    City(Embedded),
}

impl PaperDataset {
    /// Every dataset, in table order.
    pub const ALL: [PaperDataset; 7] = [
        PaperDataset::Benchmark(Dataset::JiNan1),
        PaperDataset::Benchmark(Dataset::JiNan2),
        PaperDataset::Benchmark(Dataset::JiNan3),
        PaperDataset::Benchmark(Dataset::HangZhou1),
        PaperDataset::Benchmark(Dataset::HangZhou2),
        PaperDataset::City(Embedded::City1),
        PaperDataset::City(Embedded::City2),
    ];

    /// The command-line name: `jinan1`, …, `hangzhou2`, `city1`, `city2`.
    pub fn key(self) -> String {
        match self {
            Self::Benchmark(d) => d.name().to_lowercase(),
            Self::City(e) => e.name().to_owned(),
        }
    }

    /// The table label: `JiNan1`, …, `City1`.
    pub fn label(self) -> String {
        match self {
            Self::Benchmark(d) => d.name().to_owned(),
            Self::City(e) => e.label().to_owned(),
        }
    }

    /// The scenario flags of `fuzzylight bench` / `train`.
    fn scenario_args(self) -> Result<Vec<String>> {
        Ok(match self {
            Self::Benchmark(d) => {
                let (roadnet, flow) = (d.roadnet(), d.flow());
                for f in [&roadnet, &flow] {
                    if !f.is_file() {
                        bail!(
                            "{}: {} is missing (set {} to a folder with cityflow/)",
                            d.name(),
                            f.display(),
                            fuzzylight_sim_world::data::DATASETS_VAR
                        );
                    }
                }
                vec![
                    "--roadnet".into(),
                    roadnet.display().to_string(),
                    "--flow".into(),
                    flow.display().to_string(),
                ]
            }
            Self::City(e) => vec!["--scenario".into(), e.name().into()],
        })
    }

    /// The paper's FuzzyLight cell (noise-free, Gaussian s = 1), where it has one.
    pub fn paper_fuzzylight(self) -> Option<(f64, f64)> {
        match self {
            Self::Benchmark(Dataset::JiNan1) => Some((254.48, 264.39)),
            Self::Benchmark(Dataset::JiNan2) => Some((235.46, 251.38)),
            Self::Benchmark(Dataset::JiNan3) => Some((234.62, 254.86)),
            Self::Benchmark(Dataset::HangZhou1) => Some((277.49, 284.78)),
            Self::Benchmark(Dataset::HangZhou2) => Some((297.51, 303.56)),
            Self::City(_) => None,
        }
    }

    /// The paper's MaxPressure cell under Gaussian s = 1, where it has one.
    pub fn paper_max_pressure_noisy(self) -> Option<f64> {
        match self {
            Self::Benchmark(Dataset::JiNan1) => Some(312.00),
            Self::Benchmark(Dataset::JiNan2) => Some(298.23),
            Self::Benchmark(Dataset::JiNan3) => Some(290.24),
            Self::Benchmark(Dataset::HangZhou1) => Some(355.55),
            Self::Benchmark(Dataset::HangZhou2) => Some(368.87),
            Self::City(_) => None,
        }
    }
}

impl std::str::FromStr for PaperDataset {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let s = s.trim().to_lowercase();
        Self::ALL.into_iter().find(|d| d.key() == s).ok_or_else(|| {
            format!(
                "unknown dataset `{s}` (known: {})",
                Self::ALL.map(|d| d.key()).join(", ")
            )
        })
    }
}

/// Where the sweeps run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Sweeps {
    /// On JiNan1 only (when it is among the datasets).
    Jinan1,
    /// On every dataset.
    All,
    /// No sweeps.
    None,
}

/// A `fuzzylight paper` run.
#[derive(Debug, Clone)]
pub struct PaperOptions {
    /// The `fuzzylight` executable each cell runs.
    pub exe: PathBuf,
    /// Training rounds of each learning method.
    pub rounds: u32,
    /// The datasets (columns).
    pub datasets: Vec<PaperDataset>,
    /// The methods (rows).
    pub methods: Vec<NamedStrategy>,
    /// Where the sweeps run.
    pub sweeps: Sweeps,
    /// Processes at a time.
    pub jobs: usize,
    /// Keep finished jobs' files and run only the missing ones.
    pub resume: bool,
    /// Output directory.
    pub out: PathBuf,
    /// How progress is shown.
    pub progress: Progress,
    /// Seed of the agents, the exploration and the noise.
    pub seed: u64,
    /// Steps per episode.
    pub steps: u64,
}

/// A noise setting of a cell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CellNoise(pub NoiseModel);

impl CellNoise {
    /// `none`, `gaussian`, `uniform`.
    pub fn kind(self) -> &'static str {
        match self.0 {
            NoiseModel::None => "none",
            NoiseModel::Gaussian { .. } => "gaussian",
            NoiseModel::Uniform { .. } => "uniform",
        }
    }

    /// The scale (0 without noise).
    pub fn scale(self) -> f64 {
        match self.0 {
            NoiseModel::None => 0.0,
            NoiseModel::Gaussian { scale } | NoiseModel::Uniform { scale } => scale,
        }
    }

    fn file_part(self) -> String {
        self.0.to_string().replace(':', "-")
    }
}

/// One job: a training run or one bench episode.
#[derive(Debug, Clone)]
enum Job {
    Train {
        dataset: PaperDataset,
        method: NamedStrategy,
    },
    Episode {
        dataset: PaperDataset,
        method: NamedStrategy,
        noise: CellNoise,
        /// A round's checkpoint of the training run of (dataset, method).
        round: Option<u32>,
        /// The job index of that training run.
        after: Option<usize>,
    },
}

impl Job {
    fn after(&self) -> Option<usize> {
        match self {
            Job::Train { .. } => None,
            Job::Episode { after, .. } => *after,
        }
    }

    fn describe(&self) -> String {
        match self {
            Job::Train { dataset, method } => format!("train {} {}", dataset.key(), method.name()),
            Job::Episode {
                dataset,
                method,
                noise,
                round,
                ..
            } => {
                let round = round.map(|r| format!(" round {r}")).unwrap_or_default();
                format!(
                    "bench {} {} {}{round}",
                    dataset.key(),
                    method.name(),
                    noise.0
                )
            }
        }
    }
}

fn train_dir(out: &Path, dataset: PaperDataset, method: NamedStrategy) -> PathBuf {
    out.join("runs").join(dataset.key()).join(method.name())
}

fn cell_file(
    out: &Path,
    dataset: PaperDataset,
    method: NamedStrategy,
    noise: CellNoise,
    round: Option<u32>,
) -> PathBuf {
    let round = round.map(|r| format!("@round-{r}")).unwrap_or_default();
    out.join("cells")
        .join(dataset.key())
        .join(method.name())
        .join(format!("{}{round}.json", noise.file_part()))
}

/// What a finished training run leaves: its rounds (the done marker of the job).
#[derive(Debug, Clone, Serialize, Deserialize)]
struct TrainDone {
    rounds: u32,
    records: Vec<RoundRow>,
    wall_seconds: f64,
}

/// One line of `rounds.csv`, the columns the tables use.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct RoundRow {
    round: u64,
    eval_att: f64,
    eval_engine_att: f64,
    eval_throughput: f64,
    noisy_eval_att: f64,
    noisy_eval_engine_att: f64,
    noisy_eval_throughput: f64,
}

fn read_rounds(csv: &Path) -> Result<Vec<RoundRow>> {
    let text =
        std::fs::read_to_string(csv).with_context(|| format!("reading {}", csv.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .with_context(|| format!("{}: no column `{name}`", csv.display()))
    };
    let cols = [
        col("round")?,
        col("eval_att")?,
        col("eval_engine_att")?,
        col("eval_throughput")?,
        col("noisy_eval_att")?,
        col("noisy_eval_engine_att")?,
        col("noisy_eval_throughput")?,
    ];
    let mut rows = Vec::new();
    for (n, line) in lines.enumerate() {
        let fields: Vec<&str> = line.split(',').collect();
        let get = |i: usize| -> Result<f64> {
            let f = fields
                .get(cols[i])
                .with_context(|| format!("{} line {}: too few fields", csv.display(), n + 2))?;
            f.trim()
                .parse::<f64>()
                .with_context(|| format!("{} line {}: `{f}` is no number", csv.display(), n + 2))
        };
        rows.push(RoundRow {
            round: get(0)? as u64,
            eval_att: get(1)?,
            eval_engine_att: get(2)?,
            eval_throughput: get(3)?,
            noisy_eval_att: get(4)?,
            noisy_eval_engine_att: get(5)?,
            noisy_eval_throughput: get(6)?,
        });
    }
    Ok(rows)
}

/// The numbers of one bench episode (`bench --json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
struct EpisodeNumbers {
    log_att: f64,
    engine_att: f64,
    throughput: f64,
}

/// One cell of `results.json`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct CellResult {
    /// `table1` (noise-free), `table2` (Gaussian s = 1) or `sweep`.
    pub table: String,
    /// `jinan1`, …
    pub dataset: String,
    /// The method's command-line name.
    pub method: String,
    /// `none`, `gaussian` or `uniform`.
    pub noise: String,
    /// The noise scale (0 without noise).
    pub scale: f64,
    /// Rounds the method trained (0 for a method that does not learn).
    pub rounds: u32,
    /// Episodes the cell averages (10 rounds' evaluations, or 1).
    pub episodes: u32,
    /// Mean log-ATT (s).
    pub log_att_mean: f64,
    /// Its standard deviation (population; 0 for one deterministic episode).
    pub log_att_std: f64,
    /// Mean engine ATT (s).
    pub engine_att_mean: f64,
    /// Mean vehicles that finished.
    pub throughput_mean: f64,
    /// The paper's value, where it has one.
    pub paper: Option<f64>,
}

fn mean_std(values: &[f64]) -> (f64, f64) {
    if values.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

/// The plan: every job the options ask for, training runs first (the longest).
fn plan(opts: &PaperOptions) -> Vec<Job> {
    let mut jobs = Vec::new();
    let mut trains = BTreeMap::new();
    for &dataset in &opts.datasets {
        for &method in &opts.methods {
            if method.needs_agent() {
                trains.insert((dataset.key(), method.name()), jobs.len());
                jobs.push(Job::Train { dataset, method });
            }
        }
    }
    let table_noises = [
        CellNoise(NoiseModel::None),
        CellNoise(NoiseModel::Gaussian { scale: 1.0 }),
    ];
    for &dataset in &opts.datasets {
        for &method in &opts.methods {
            if method.needs_agent() {
                continue;
            }
            for noise in table_noises {
                jobs.push(Job::Episode {
                    dataset,
                    method,
                    noise,
                    round: None,
                    after: None,
                });
            }
        }
    }
    let fuzzylight =
        NamedStrategy::FuzzyLight(fuzzylight_controller_node::fuzzylight::Variant::Full);
    for &dataset in &opts.datasets {
        let swept = match opts.sweeps {
            Sweeps::All => true,
            Sweeps::Jinan1 => dataset == PaperDataset::Benchmark(Dataset::JiNan1),
            Sweeps::None => false,
        };
        let Some(&train) = trains.get(&(dataset.key(), fuzzylight.name())) else {
            continue;
        };
        if !swept {
            continue;
        }
        for noise in sweep_noises() {
            for round in kept_rounds(opts.rounds) {
                jobs.push(Job::Episode {
                    dataset,
                    method: fuzzylight,
                    noise,
                    round: Some(round),
                    after: Some(train),
                });
            }
        }
    }
    jobs
}

fn sweep_noises() -> impl Iterator<Item = CellNoise> {
    GAUSSIAN_SWEEP
        .iter()
        .map(|&scale| CellNoise(NoiseModel::Gaussian { scale }))
        .chain(
            UNIFORM_SWEEP
                .iter()
                .map(|&scale| CellNoise(NoiseModel::Uniform { scale })),
        )
}

/// The rounds whose checkpoints are kept: the last 10 (or all, with fewer rounds).
fn kept_rounds(rounds: u32) -> std::ops::RangeInclusive<u32> {
    (rounds.saturating_sub(LAST_ROUNDS) + 1)..=rounds
}

/// The file a finished job leaves.
fn done_file(opts: &PaperOptions, job: &Job) -> PathBuf {
    match job {
        Job::Train { dataset, method } => train_dir(&opts.out, *dataset, *method).join("done.json"),
        Job::Episode {
            dataset,
            method,
            noise,
            round,
            ..
        } => cell_file(&opts.out, *dataset, *method, *noise, *round),
    }
}

/// Runs one job to its end.
fn run_job(opts: &PaperOptions, job: &Job) -> Result<()> {
    let started = Instant::now();
    let done = done_file(opts, job);
    let mut command = Command::new(&opts.exe);
    command.env("RAYON_NUM_THREADS", "1");
    match job {
        Job::Train { dataset, method } => {
            let dir = train_dir(&opts.out, *dataset, *method);
            if dir.exists() {
                std::fs::remove_dir_all(&dir)
                    .with_context(|| format!("clearing {}", dir.display()))?;
            }
            command
                .arg("train")
                .args(dataset.scenario_args()?)
                .args(["--controller", method.name()])
                .args(["--rounds", &opts.rounds.to_string()])
                .args(["--noise", TRAIN_NOISE, "--eval-noise", TRAIN_NOISE])
                .args(["--seed", &opts.seed.to_string()])
                .args(["--steps", &opts.steps.to_string()])
                .args(["--keep-last", &LAST_ROUNDS.to_string()])
                .arg("--out")
                .arg(&dir);
            finish(opts, job, &mut command)?;
            let records = read_rounds(&dir.join("rounds.csv"))?;
            let marker = TrainDone {
                rounds: opts.rounds,
                records,
                wall_seconds: started.elapsed().as_secs_f64(),
            };
            write_json(&done, &marker)?;
        }
        Job::Episode {
            dataset,
            method,
            noise,
            round,
            ..
        } => {
            command
                .arg("bench")
                .args(dataset.scenario_args()?)
                .args(["--controller", method.name()])
                .args(["--noise", &noise.0.to_string()])
                .args(["--noise-seed", &opts.seed.to_string()])
                .args(["--seed", "0"])
                .args(["--steps", &opts.steps.to_string()])
                .arg("--json");
            if let Some(r) = round {
                let model = train_dir(&opts.out, *dataset, *method).join(format!("round-{r}"));
                command.arg("--model").arg(model);
            }
            let output = finish(opts, job, &mut command)?;
            let stdout = String::from_utf8_lossy(&output.stdout);
            let numbers: EpisodeNumbers = serde_json::from_str(stdout.trim())
                .with_context(|| format!("{}: reading its JSON", job.describe()))?;
            write_json(&done, &numbers)?;
        }
    }
    Ok(())
}

/// Runs `command` (the job's process) to its end; an error names the job, its exit status
/// and the end of its stderr.
fn finish(opts: &PaperOptions, job: &Job, command: &mut Command) -> Result<std::process::Output> {
    let output = command
        .output()
        .with_context(|| format!("starting {}", opts.exe.display()))?;
    if !output.status.success() {
        bail!(
            "{}: {}\n{}",
            job.describe(),
            output.status,
            tail(&String::from_utf8_lossy(&output.stderr))
        );
    }
    Ok(output)
}

fn tail(text: &str) -> String {
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(20)..].join("\n")
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    // Written whole, then renamed: a file that exists is a finished job.
    let partial = path.with_extension("json.partial");
    std::fs::write(&partial, serde_json::to_string_pretty(value)?)
        .with_context(|| format!("writing {}", partial.display()))?;
    std::fs::rename(&partial, path).with_context(|| format!("writing {}", path.display()))
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

/// The state the workers share.
struct Board {
    /// Per job: not started, running, done, failed.
    state: Vec<JobState>,
    errors: Vec<String>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum JobState {
    Waiting,
    Running,
    Done,
    Failed,
}

/// What a finished run reports.
#[derive(Debug, Clone)]
pub struct PaperSummary {
    /// Jobs run now.
    pub ran: usize,
    /// Jobs found finished (`--resume`).
    pub reused: usize,
    /// Wall time (s).
    pub wall_seconds: f64,
    /// The cells.
    pub cells: Vec<CellResult>,
}

/// Runs the tables: the jobs (in parallel), then `results.json`, `tables.md` and the charts.
pub fn paper(opts: &PaperOptions) -> Result<PaperSummary> {
    let started = Instant::now();
    if opts.rounds == 0 {
        bail!("--rounds 0: a learning method needs at least one round");
    }
    for &d in &opts.datasets {
        d.scenario_args()?;
    }
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("creating {}", opts.out.display()))?;
    let jobs = plan(opts);
    let mut board = Board {
        state: vec![JobState::Waiting; jobs.len()],
        errors: Vec::new(),
    };
    let mut reused = 0;
    for (i, job) in jobs.iter().enumerate() {
        let done = done_file(opts, job);
        if opts.resume && done.is_file() && train_matches(opts, job, &done) {
            board.state[i] = JobState::Done;
            reused += 1;
        } else if done.exists() {
            std::fs::remove_file(&done).with_context(|| format!("removing {}", done.display()))?;
        }
    }
    let todo = jobs.len() - reused;
    let bar = if opts.progress == Progress::Bar {
        ProgressBar::new(todo as u64)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template(
            "paper [{bar:30}] {pos}/{len} cells {msg} ({elapsed}, eta {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    if opts.progress == Progress::Lines && reused > 0 {
        eprintln!(
            "paper: {reused} of {} jobs already finished (--resume)",
            jobs.len()
        );
    }
    let shared = (Mutex::new(board), Condvar::new());
    let finished = std::sync::atomic::AtomicUsize::new(0);
    std::thread::scope(|scope| {
        for _ in 0..opts.jobs.max(1) {
            scope.spawn(|| worker(opts, &jobs, &shared, &bar, &finished, todo, started));
        }
    });
    bar.finish_and_clear();
    let board = shared
        .0
        .into_inner()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    if !board.errors.is_empty() {
        bail!(
            "{} of {} jobs failed (rerun with --resume to run only those):\n{}",
            board.errors.len(),
            jobs.len(),
            board.errors.join("\n")
        );
    }
    let cells = collect(opts, &jobs)?;
    write_json(&opts.out.join("results.json"), &cells)?;
    let wall_seconds = started.elapsed().as_secs_f64();
    let tables = tables_md(opts, &cells, wall_seconds, todo, reused);
    std::fs::write(opts.out.join("tables.md"), tables)
        .with_context(|| format!("writing {}", opts.out.join("tables.md").display()))?;
    charts(opts, &cells)?;
    export_models(opts)?;
    Ok(PaperSummary {
        ran: todo,
        reused,
        wall_seconds,
        cells,
    })
}

/// The methods whose last-round agent `paper` exports as a shipped checkpoint.
pub const EXPORTED_METHODS: [Variant; 2] = [Variant::Full, Variant::Plus];

/// Writes `DIR/models/<dataset>-<method>-gaussian1/` for every benchmark dataset and every
/// method of [`EXPORTED_METHODS`] that ran: the last round's agent of the training run (its
/// networks and `meta.json`, with `rounds.csv` and `training_curve.png`), its `meta.json`
/// carrying the [`Provenance`]: the dataset's decompressed SHA-256s, the seeds, and the last
/// round's two evaluation log-ATTs, which `bench --model` reproduces exactly. Copy a folder
/// into `deploy/models/` (and list it in `deploy/src/models.rs`) to ship it.
fn export_models(opts: &PaperOptions) -> Result<()> {
    for &dataset in &opts.datasets {
        let PaperDataset::Benchmark(d) = dataset else {
            continue;
        };
        for &method in &opts.methods {
            let NamedStrategy::FuzzyLight(variant) = method else {
                continue;
            };
            if !EXPORTED_METHODS.contains(&variant) {
                continue;
            }
            let run = train_dir(&opts.out, dataset, method);
            let records = read_rounds(&run.join("rounds.csv"))?;
            let Some(last) = records.last() else {
                bail!("{}: rounds.csv holds no round", run.display());
            };
            let out = opts.out.join("models").join(format!(
                "{}-{}-gaussian1",
                dataset.key(),
                method.name()
            ));
            std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
            for file in [
                "meta.json",
                "actor.safetensors",
                "critic.safetensors",
                "target_actor.safetensors",
                "target_critic.safetensors",
                "rounds.csv",
                "training_curve.png",
            ] {
                std::fs::copy(run.join(file), out.join(file)).with_context(|| {
                    format!("copying {} to {}", run.join(file).display(), out.display())
                })?;
            }
            let scenario =
                fuzzylight_sim_world::Scenario::from_args(Some(&d.roadnet()), Some(&d.flow()))?;
            let (roadnet_sha256, flow_sha256) = crate::models::scenario_digests(&scenario)?
                .context("a benchmark dataset is given by files")?;
            let recovery = fuzzylight_controller_node::recovery::RecoveryConfig::default();
            let provenance = Provenance {
                method: method.name().to_owned(),
                dataset: dataset.key(),
                roadnet_sha256,
                flow_sha256,
                noise: TRAIN_NOISE.to_owned(),
                noise_seed: opts.seed,
                seed: opts.seed,
                rounds: u64::from(opts.rounds),
                // The training's evaluations ran the controllers' default decoder on candle.
                decoder: decoder_name(recovery.method).to_owned(),
                queue_prior: recovery.queue_prior.is_some(),
                fuse: recovery.fuse,
                inference: "candle".to_owned(),
                eval_log_att_noise_free: last.eval_att,
                eval_log_att_noisy: last.noisy_eval_att,
                single_shot: None,
            };
            set_provenance(&out, provenance)
                .with_context(|| format!("writing the provenance into {}", out.display()))?;
        }
    }
    Ok(())
}

/// The name `--recovery` gives a column decoder.
fn decoder_name(method: fuzzylight_controller_node::recovery::Method) -> &'static str {
    use fuzzylight_controller_node::recovery::Method;
    match method {
        Method::Bpdn => "bpdn",
        Method::Fista => "fista",
        Method::LeastSquares => "least-squares",
    }
}

/// A finished training run counts only for the same number of rounds.
fn train_matches(opts: &PaperOptions, job: &Job, done: &Path) -> bool {
    match job {
        Job::Train { .. } => read_json::<TrainDone>(done).is_ok_and(|d| d.rounds == opts.rounds),
        Job::Episode { .. } => read_json::<EpisodeNumbers>(done).is_ok(),
    }
}

fn worker(
    opts: &PaperOptions,
    jobs: &[Job],
    (board, wake): &(Mutex<Board>, Condvar),
    bar: &ProgressBar,
    finished: &std::sync::atomic::AtomicUsize,
    todo: usize,
    started: Instant,
) {
    let lock = || {
        board
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    };
    loop {
        let next = {
            let mut b = lock();
            loop {
                let ready = (0..jobs.len()).find(|&i| {
                    b.state[i] == JobState::Waiting
                        && jobs[i].after().is_none_or(|a| b.state[a] == JobState::Done)
                });
                if let Some(i) = ready {
                    b.state[i] = JobState::Running;
                    break Some(i);
                }
                // A job whose training failed fails with it.
                for (i, job) in jobs.iter().enumerate() {
                    if b.state[i] == JobState::Waiting
                        && job.after().is_some_and(|a| b.state[a] == JobState::Failed)
                    {
                        b.state[i] = JobState::Failed;
                        let e = format!("{}: its training run failed", job.describe());
                        b.errors.push(e);
                    }
                }
                if !b.state.contains(&JobState::Waiting) {
                    break None;
                }
                b = wake
                    .wait(b)
                    .unwrap_or_else(std::sync::PoisonError::into_inner);
            }
        };
        let Some(i) = next else {
            wake.notify_all();
            return;
        };
        let result = run_job(opts, &jobs[i]);
        let n = finished.fetch_add(1, std::sync::atomic::Ordering::SeqCst) + 1;
        {
            let mut b = lock();
            match &result {
                Ok(()) => b.state[i] = JobState::Done,
                Err(e) => {
                    b.state[i] = JobState::Failed;
                    b.errors.push(format!("{e:#}"));
                }
            }
        }
        wake.notify_all();
        bar.inc(1);
        bar.set_message(jobs[i].describe());
        if opts.progress == Progress::Lines {
            let status = if result.is_ok() { "done" } else { "FAILED" };
            let elapsed = started.elapsed().as_secs_f64();
            eprintln!(
                "paper: {n}/{todo} {} {status} ({elapsed:.0} s elapsed)",
                jobs[i].describe()
            );
        }
    }
}

/// The cells from the jobs' files.
fn collect(opts: &PaperOptions, jobs: &[Job]) -> Result<Vec<CellResult>> {
    let mut cells = Vec::new();
    let mut sweeps: BTreeMap<(String, String, String, u64), Vec<EpisodeNumbers>> = BTreeMap::new();
    for job in jobs {
        let file = done_file(opts, job);
        match job {
            Job::Train { dataset, method } => {
                let done: TrainDone = read_json(&file)?;
                let tail: Vec<&RoundRow> = done
                    .records
                    .iter()
                    .rev()
                    .take(LAST_ROUNDS as usize)
                    .collect();
                for (table, noise, att, engine, throughput) in [
                    (
                        "table1",
                        CellNoise(NoiseModel::None),
                        tail.iter().map(|r| r.eval_att).collect::<Vec<_>>(),
                        tail.iter().map(|r| r.eval_engine_att).collect::<Vec<_>>(),
                        tail.iter().map(|r| r.eval_throughput).collect::<Vec<_>>(),
                    ),
                    (
                        "table2",
                        CellNoise(NoiseModel::Gaussian { scale: 1.0 }),
                        tail.iter().map(|r| r.noisy_eval_att).collect(),
                        tail.iter().map(|r| r.noisy_eval_engine_att).collect(),
                        tail.iter().map(|r| r.noisy_eval_throughput).collect(),
                    ),
                ] {
                    let (m, s) = mean_std(&att);
                    cells.push(CellResult {
                        table: table.into(),
                        dataset: dataset.key(),
                        method: method.name().into(),
                        noise: noise.kind().into(),
                        scale: noise.scale(),
                        rounds: done.rounds,
                        episodes: tail.len() as u32,
                        log_att_mean: m,
                        log_att_std: s,
                        engine_att_mean: mean_std(&engine).0,
                        throughput_mean: mean_std(&throughput).0,
                        paper: paper_value(*dataset, *method, noise),
                    });
                }
            }
            Job::Episode {
                dataset,
                method,
                noise,
                round: None,
                ..
            } => {
                let e: EpisodeNumbers = read_json(&file)?;
                let table = if noise.0 == NoiseModel::None {
                    "table1"
                } else {
                    "table2"
                };
                cells.push(CellResult {
                    table: table.into(),
                    dataset: dataset.key(),
                    method: method.name().into(),
                    noise: noise.kind().into(),
                    scale: noise.scale(),
                    rounds: 0,
                    episodes: 1,
                    log_att_mean: e.log_att,
                    log_att_std: 0.0,
                    engine_att_mean: e.engine_att,
                    throughput_mean: e.throughput,
                    paper: paper_value(*dataset, *method, *noise),
                });
            }
            Job::Episode {
                dataset,
                method,
                noise,
                round: Some(_),
                ..
            } => {
                let e: EpisodeNumbers = read_json(&file)?;
                sweeps
                    .entry((
                        dataset.key(),
                        method.name().into(),
                        noise.kind().into(),
                        noise.scale().to_bits(),
                    ))
                    .or_default()
                    .push(e);
            }
        }
    }
    for ((dataset, method, noise, scale), episodes) in sweeps {
        let att: Vec<f64> = episodes.iter().map(|e| e.log_att).collect();
        let (m, s) = mean_std(&att);
        cells.push(CellResult {
            table: "sweep".into(),
            dataset,
            method,
            noise,
            scale: f64::from_bits(scale),
            rounds: opts.rounds,
            episodes: episodes.len() as u32,
            log_att_mean: m,
            log_att_std: s,
            engine_att_mean: mean_std(&episodes.iter().map(|e| e.engine_att).collect::<Vec<_>>()).0,
            throughput_mean: mean_std(&episodes.iter().map(|e| e.throughput).collect::<Vec<_>>()).0,
            paper: None,
        });
    }
    Ok(cells)
}

fn paper_value(dataset: PaperDataset, method: NamedStrategy, noise: CellNoise) -> Option<f64> {
    use fuzzylight_controller_node::BaselineKind;
    use fuzzylight_controller_node::fuzzylight::Variant;
    match (method, noise.0) {
        (NamedStrategy::FuzzyLight(Variant::Full), NoiseModel::None) => {
            dataset.paper_fuzzylight().map(|p| p.0)
        }
        (NamedStrategy::FuzzyLight(Variant::Full), NoiseModel::Gaussian { scale: 1.0 }) => {
            dataset.paper_fuzzylight().map(|p| p.1)
        }
        (
            NamedStrategy::Baseline(BaselineKind::MaxPressure),
            NoiseModel::Gaussian { scale: 1.0 },
        ) => dataset.paper_max_pressure_noisy(),
        _ => None,
    }
}

fn find<'a>(
    cells: &'a [CellResult],
    table: &str,
    dataset: &str,
    method: &str,
) -> Option<&'a CellResult> {
    cells
        .iter()
        .find(|c| c.table == table && c.dataset == dataset && c.method == method)
}

fn find_sweep<'a>(
    cells: &'a [CellResult],
    dataset: &str,
    noise: &str,
    scale: f64,
) -> Option<&'a CellResult> {
    cells.iter().find(|c| {
        c.table == "sweep" && c.dataset == dataset && c.noise == noise && c.scale == scale
    })
}

/// `tables.md`.
fn tables_md(
    opts: &PaperOptions,
    cells: &[CellResult],
    wall_seconds: f64,
    ran: usize,
    reused: usize,
) -> String {
    use std::fmt::Write as _;
    let mut md = String::new();
    let _ = writeln!(md, "# FuzzyLight: the paper's tables, reproduced\n");
    let _ = writeln!(
        md,
        "`fuzzylight paper --rounds {} --datasets {} --methods {} --sweeps {} --steps {} --seed {} \
         --out {}`: {ran} jobs run, {reused} reused, {wall_seconds:.0} s wall time with {} jobs \
         at a time.\n",
        opts.rounds,
        opts.datasets
            .iter()
            .map(|d| d.key())
            .collect::<Vec<_>>()
            .join(","),
        opts.methods
            .iter()
            .map(|m| m.name())
            .collect::<Vec<_>>()
            .join(","),
        match opts.sweeps {
            Sweeps::Jinan1 => "jinan1",
            Sweeps::All => "all",
            Sweeps::None => "none",
        },
        opts.steps,
        opts.seed,
        opts.out.display(),
        opts.jobs
    );
    let _ = writeln!(
        md,
        "Log-ATT in seconds (CITYFLOW_MODEL.md §1.13), lower is better. A learning method's cell is \
         the mean ± std of its evaluation episodes over the last {} of {} rounds (trained under \
         Gaussian s = 1, seed {}); the other methods are one deterministic episode. The baselines \
         read their features under σ_b = 7 per unit of scale (METHOD.md). In brackets: the \
         paper's value. **Bold**: the best of the row's column.\n",
        LAST_ROUNDS.min(opts.rounds),
        opts.rounds,
        opts.seed
    );
    for (title, table) in [
        ("Table 1: noise-free", "table1"),
        (
            "Table 2: under Gaussian noise, s = 1 (the paper's \"max scale\")",
            "table2",
        ),
    ] {
        let _ = writeln!(md, "## {title}\n");
        let mut header = "| method |".to_owned();
        let mut rule = "|---|".to_owned();
        for d in &opts.datasets {
            let _ = write!(header, " {} |", d.label());
            rule.push_str("---|");
        }
        let _ = writeln!(md, "{header}\n{rule}");
        let best: Vec<f64> = opts
            .datasets
            .iter()
            .map(|d| {
                opts.methods
                    .iter()
                    .filter_map(|m| find(cells, table, &d.key(), m.name()))
                    .map(|c| c.log_att_mean)
                    .fold(f64::INFINITY, f64::min)
            })
            .collect();
        for m in &opts.methods {
            let mut row = format!("| {} |", m.name());
            for (d, best) in opts.datasets.iter().zip(&best) {
                match find(cells, table, &d.key(), m.name()) {
                    Some(c) => {
                        let value = if c.episodes > 1 {
                            format!("{:.2} ± {:.2}", c.log_att_mean, c.log_att_std)
                        } else {
                            format!("{:.2}", c.log_att_mean)
                        };
                        let value = if c.log_att_mean == *best {
                            format!("**{value}**")
                        } else {
                            value
                        };
                        let paper = c.paper.map(|p| format!(" [{p:.2}]")).unwrap_or_default();
                        let _ = write!(row, " {value}{paper} |");
                    }
                    None => row.push_str(" – |"),
                }
            }
            let _ = writeln!(md, "{row}");
        }
        margin_rows(&mut md, opts, cells, table);
        let _ = writeln!(md);
    }
    let swept: Vec<&PaperDataset> = opts
        .datasets
        .iter()
        .filter(|d| {
            cells
                .iter()
                .any(|c| c.table == "sweep" && c.dataset == d.key())
        })
        .collect();
    for (kind, scales) in [
        ("gaussian", &GAUSSIAN_SWEEP[..]),
        ("uniform", &UNIFORM_SWEEP[..]),
    ] {
        if swept.is_empty() {
            break;
        }
        let _ = writeln!(
            md,
            "## Sweep: FuzzyLight under {kind} noise (its last {} rounds' checkpoints)\n",
            LAST_ROUNDS.min(opts.rounds)
        );
        let mut header = "| scale |".to_owned();
        let mut rule = "|---|".to_owned();
        for d in &swept {
            let _ = write!(header, " {} |", d.label());
            rule.push_str("---|");
        }
        let _ = writeln!(md, "{header}\n{rule}");
        for &s in scales {
            let mut row = format!("| {s} |");
            for d in &swept {
                match find_sweep(cells, &d.key(), kind, s) {
                    Some(c) => {
                        let _ = write!(row, " {:.2} ± {:.2} |", c.log_att_mean, c.log_att_std);
                    }
                    None => row.push_str(" – |"),
                }
            }
            let _ = writeln!(md, "{row}");
        }
        let _ = writeln!(md);
    }
    md
}

/// Below a table: for the faithful method and FuzzyLight-Plus (those that ran), the margin
/// of its mean to the best baseline of each column (negative: ahead) and that baseline.
fn margin_rows(md: &mut String, opts: &PaperOptions, cells: &[CellResult], table: &str) {
    use std::fmt::Write as _;
    for variant in EXPORTED_METHODS {
        let method = NamedStrategy::FuzzyLight(variant);
        if !opts.methods.contains(&method) {
            continue;
        }
        let mut row = format!("| *{} − best baseline* |", method.name());
        let mut any = false;
        for d in &opts.datasets {
            let best = opts
                .methods
                .iter()
                .filter(|m| matches!(m, NamedStrategy::Baseline(_)))
                .filter_map(|m| find(cells, table, &d.key(), m.name()).map(|c| (m, c.log_att_mean)))
                .min_by(|a, b| a.1.total_cmp(&b.1));
            match (find(cells, table, &d.key(), method.name()), best) {
                (Some(c), Some((baseline, b))) => {
                    any = true;
                    let _ = write!(row, " {:+.2} ({}) |", c.log_att_mean - b, baseline.name());
                }
                _ => row.push_str(" – |"),
            }
        }
        if any {
            let _ = writeln!(md, "{row}");
        }
    }
}

/// The PNG charts: a bar chart per table, a line chart per swept dataset.
fn charts(opts: &PaperOptions, cells: &[CellResult]) -> Result<()> {
    let groups: Vec<String> = opts.datasets.iter().map(|d| d.label()).collect();
    for (file, title, table) in [
        ("table1_noise_free.png", "Noise-free (Table 1)", "table1"),
        (
            "table2_gaussian1.png",
            "Under Gaussian noise, s = 1",
            "table2",
        ),
    ] {
        let bars: Vec<Bars<'_>> = opts
            .methods
            .iter()
            .map(|m| Bars {
                label: m.name(),
                values: opts
                    .datasets
                    .iter()
                    .map(|d| {
                        find(cells, table, &d.key(), m.name()).map_or(f64::NAN, |c| c.log_att_mean)
                    })
                    .collect(),
            })
            .collect();
        let path = opts.out.join(file);
        plot::bar_chart(&path, title, "log ATT (s)", &groups, &bars)
            .with_context(|| format!("drawing {}", path.display()))?;
    }
    for d in &opts.datasets {
        let series: Vec<(&str, Vec<(f64, f64)>)> = ["gaussian", "uniform"]
            .into_iter()
            .map(|kind| {
                let mut points: Vec<(f64, f64)> = cells
                    .iter()
                    .filter(|c| c.table == "sweep" && c.dataset == d.key() && c.noise == kind)
                    .map(|c| (c.scale, c.log_att_mean))
                    .collect();
                points.sort_by(|a, b| a.0.total_cmp(&b.0));
                (kind, points)
            })
            .collect();
        if series.iter().all(|(_, p)| p.len() < 2) {
            continue;
        }
        let path = opts.out.join(format!("sweep_{}.png", d.key()));
        let lines: Vec<Series<'_>> = series
            .into_iter()
            .map(|(kind, points)| Series {
                label: kind,
                points,
            })
            .collect();
        plot::line_chart(
            &path,
            &format!("FuzzyLight under noise, {}", d.label()),
            ("noise scale s", "log ATT (s)"),
            XAxis::Real,
            &lines,
        )
        .with_context(|| format!("drawing {}", path.display()))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn options(datasets: &str, methods: &str, sweeps: Sweeps) -> PaperOptions {
        PaperOptions {
            exe: PathBuf::from("fuzzylight"),
            rounds: 20,
            datasets: datasets.split(',').map(|d| d.parse().unwrap()).collect(),
            methods: methods.split(',').map(|m| m.parse().unwrap()).collect(),
            sweeps,
            jobs: 2,
            resume: false,
            out: PathBuf::from("/tmp/paper"),
            progress: Progress::Quiet,
            seed: 0,
            steps: 3600,
        }
    }

    #[test]
    fn the_plan_trains_each_learning_method_once_and_sweeps_after_it() {
        let o = options(
            "jinan1,hangzhou1",
            "max-pressure,fuzzylight,fuzzylight-phase",
            Sweeps::Jinan1,
        );
        let jobs = plan(&o);
        let trains = jobs
            .iter()
            .filter(|j| matches!(j, Job::Train { .. }))
            .count();
        assert_eq!(trains, 2, "fuzzylight on two datasets");
        let single = jobs
            .iter()
            .filter(|j| matches!(j, Job::Episode { round: None, .. }))
            .count();
        assert_eq!(
            single,
            2 * 2 * 2,
            "two non-learning methods, two datasets, two noises"
        );
        let sweep: Vec<&Job> = jobs
            .iter()
            .filter(|j| matches!(j, Job::Episode { round: Some(_), .. }))
            .collect();
        assert_eq!(
            sweep.len(),
            11 * 10,
            "11 scales × the last 10 rounds, JiNan1 only"
        );
        for j in sweep {
            let after = j.after().unwrap();
            assert!(matches!(
                jobs[after],
                Job::Train {
                    dataset: PaperDataset::Benchmark(Dataset::JiNan1),
                    ..
                }
            ));
        }
        assert_eq!(kept_rounds(20), 11..=20);
        assert_eq!(kept_rounds(3), 1..=3);
    }

    #[test]
    fn dataset_names_parse_and_unknown_ones_are_named() {
        assert_eq!(
            "JiNan2".parse::<PaperDataset>(),
            Ok(PaperDataset::Benchmark(Dataset::JiNan2))
        );
        assert_eq!(
            "city2".parse::<PaperDataset>(),
            Ok(PaperDataset::City(Embedded::City2))
        );
        let e = "jinan4".parse::<PaperDataset>().unwrap_err();
        assert!(e.contains("jinan4") && e.contains("hangzhou2"), "{e}");
    }

    #[test]
    fn rounds_csv_columns_are_read_by_name() {
        let dir = std::env::temp_dir().join(format!("fl-paper-csv-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let csv = dir.join("rounds.csv");
        std::fs::write(
            &csv,
            "round,train_att,eval_att,eval_engine_att,eval_throughput,noisy_eval_att,\
             noisy_eval_engine_att,noisy_eval_throughput,mean_duration\n\
             1,300,250.5,260,1000,255.25,265,990,12\n",
        )
        .unwrap();
        let rows = read_rounds(&csv).unwrap();
        assert_eq!(rows.len(), 1);
        assert_eq!((rows[0].eval_att, rows[0].noisy_eval_att), (250.5, 255.25));
        std::fs::write(&csv, "round,eval_att\n1,2\n").unwrap();
        let e = read_rounds(&csv).unwrap_err().to_string();
        assert!(e.contains("eval_engine_att"), "{e}");
        std::fs::write(
            &csv,
            "round,eval_att,eval_engine_att,eval_throughput,noisy_eval_att,\
             noisy_eval_engine_att,noisy_eval_throughput\n1,x,1,1,1,1,1\n",
        )
        .unwrap();
        let e = format!("{:#}", read_rounds(&csv).unwrap_err());
        assert!(e.contains("line 2") && e.contains("`x`"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn mean_and_std_are_the_population_ones() {
        assert_eq!(mean_std(&[1.0, 3.0]), (2.0, 1.0));
        assert_eq!(mean_std(&[5.0]), (5.0, 0.0));
        assert!(mean_std(&[]).0.is_nan());
    }
}
