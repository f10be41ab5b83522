//! `fuzzylight bench-recovery`: how well each decoder recovers *realistic* vehicle matrices.
//!
//! 1. Vehicle matrices X (n = 12 lanes × m = 20 cells) are sampled from a simulation: JiNan1
//!    (or the embedded City1 default when the dataset is absent) under MaxPressure, an
//!    episode of [`crate::experiment::run_episode_tapped`] (the pipeline of `fuzzylight bench`);
//!    every 15 s the detections each intersection's sensor processes go through
//!    [`build_x`](fuzzylight_sensor_node::sparse::build_x). All-zero matrices are skipped
//!    (their share is reported).
//! 2. For each X, each z and each noise model: A from a [`MatrixSpec`] seeded per
//!    (sample, z), y = A·X, keyed channel noise (seq = the sample index), recovery by each
//!    [`Method`], defuzzification, and per (z, noise, method): the share of exact entries,
//!    the share of phase decisions equal to the decision on the true X, the mean phase regret
//!    (in vehicles of the true X) and the per-decision time (20 columns, mean and p99).
//! 3. The per-decision latency of FuzzyLight as a whole: recovery (the default method) +
//!    phase rule + segment state + one actor forward.
//!
//! Then the targets are checked (PASS/FAIL lines; this is a report, not a test) and, when one
//! fails, the knobs that set the decoders' regularisation (BPDN's κ, FISTA's λ per σ) are
//! swept on a subset to show which setting would meet it.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use fuzzylight_channel_sim::{Noise, NoiseConfig};
use fuzzylight_controller_node::BaselineKind;
use fuzzylight_controller_node::duration::{Agent, DdpgConfig, Inference, phase_state};
use fuzzylight_controller_node::phase_rule::{
    SEGMENTS, choose_phase, queue_per_lane, segment_state,
};
use fuzzylight_controller_node::recovery::{
    BpdnConfig, FistaConfig, Fusion, Method, QueuePrior, Recovered, Recovery, RecoveryConfig,
    RecoveryStats,
};
use fuzzylight_proto::{
    Detection, Detections, HandshakeReply, Header, IntersectionId, MatrixSpec, Measurement,
    NoiseModel, Seconds, SensingMatrix, SensorLayout,
};
use fuzzylight_sensor_node::sparse::{SparseConfig, VehicleMatrix, build_x, measurement};
use fuzzylight_sim_world::convert::detections_of;
use fuzzylight_sim_world::data::Dataset;
use fuzzylight_sim_world::{IntersectionObservation, Scenario, SignalEvent, World, WorldOptions};
use serde::Serialize;
use std::collections::VecDeque;

use crate::experiment::{EpisodeConfig, EpisodeTap, NamedStrategy, run_episode_tapped};

/// Lanes of X (the benchmark intersections).
pub const LANES: usize = 12;
/// Seconds between samples of X.
pub const SAMPLE_EVERY: u64 = 15;
/// Steps of X kept before each sample (the measurements a fused decoder may use: one per
/// second since the last 15 s decision).
pub const HISTORY: usize = SAMPLE_EVERY as usize;
/// The paper's per-decision running time of FuzzyLight (Python), ms.
pub const PAPER_DECISION_MS: f64 = 10.34;
/// The methods compared.
pub const METHODS: [Method; 3] = [Method::Bpdn, Method::Fista, Method::LeastSquares];

/// What to run.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchOptions {
    /// The datasets directory (holds `cityflow/jinan_3_4/...`).
    pub datasets: PathBuf,
    /// Matrices to sample.
    pub samples: usize,
    /// Add z ∈ {4, 6, 8, 12, 16} to z = 20.
    pub sweep: bool,
    /// Samples of the knob sweep run when a target fails (0: none).
    pub tune_samples: usize,
    /// Also sweep the fusion window (steps × decay) of FISTA and BPDN with the queue prior.
    pub fuse_sweep: bool,
    /// Where the JSON report goes.
    pub out: PathBuf,
    /// Also print the rows ([`Row`]) as JSON on stdout; the human report then goes to stderr.
    pub json: bool,
}

/// The human report: on stdout, or on stderr when stdout carries the JSON rows.
macro_rules! say {
    ($json:expr) => {
        if $json { eprintln!() } else { println!() }
    };
    ($json:expr, $($arg:tt)*) => {
        if $json { eprintln!($($arg)*) } else { println!($($arg)*) }
    };
}

/// One row of `bench-recovery --json`: an accuracy cell (a decoder at one z and noise) or a
/// latency row (FuzzyLight's whole decision; its `decision_ms_*` are the whole decision's and
/// the accuracy fields are null).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Row {
    /// `accuracy` or `latency`.
    pub kind: &'static str,
    /// Rows of A.
    pub z: u16,
    /// `none`, `gaussian` or `uniform`.
    pub noise: &'static str,
    /// The noise scale (0 for none).
    pub scale: f64,
    /// The decoder: `bpdn`, `fista`, `least_squares`.
    pub solver: &'static str,
    /// The actor's inference path (latency rows).
    pub inference: Option<&'static str>,
    /// True on the rows of the decoder (and, on latency rows, the inference path) controllers
    /// use by default.
    pub default: bool,
    /// Measurements fused into one decision (1: single-shot recovery).
    pub fuse: u32,
    /// Share of X's entries recovered exactly.
    pub entry_exact: Option<f64>,
    /// Mean |q̂(l) − q(l)| per lane and decision, vehicles.
    pub queue_error: Option<f64>,
    /// Share of decisions whose phase equals the noise-free choice.
    pub phase_agree: Option<f64>,
    /// Mean waiting vehicles lost to a wrong phase.
    pub phase_regret: Option<f64>,
    /// Mean time of the recovery (accuracy rows) or the whole decision (latency rows), ms.
    pub decision_ms_mean: f64,
    /// Its 99th percentile, ms.
    pub decision_ms_p99: f64,
}

/// The rows of `bench-recovery --json`: every default-setting cell, then the latency rows.
pub fn rows(report: &Report) -> Vec<Row> {
    let accuracy = report
        .cells
        .iter()
        .filter(|c| c.setting == "default" || c.setting == QUEUE_SETTING || c.fuse > 1)
        .map(|c| Row {
            kind: "accuracy",
            z: c.z,
            noise: c.noise_kind,
            scale: c.scale,
            solver: solver_name(c.method, c.setting == QUEUE_SETTING, c.fuse),
            inference: None,
            default: c.default,
            fuse: c.fuse,
            entry_exact: Some(c.entry_exact),
            queue_error: Some(c.queue_error),
            phase_agree: Some(c.phase_agree),
            phase_regret: Some(c.phase_regret),
            decision_ms_mean: c.decision_ms_mean,
            decision_ms_p99: c.decision_ms_p99,
        });
    let latency = report.latency.iter().map(|l| Row {
        kind: "latency",
        z: 20,
        noise: l.noise_kind,
        scale: l.scale,
        solver: solver_name(l.method, l.queue_prior, l.fuse),
        inference: Some(l.inference.name()),
        default: l.default,
        fuse: l.fuse,
        entry_exact: None,
        queue_error: None,
        phase_agree: None,
        phase_regret: None,
        decision_ms_mean: l.decision_ms_mean,
        decision_ms_p99: l.decision_ms_p99,
    });
    accuracy.chain(latency).collect()
}

/// A decoder's name in the rows: the column method, `+queue` with the queue prior and `+fuse`
/// when it fuses more than one measurement (the fused settings all refine by the queue prior).
fn solver_name(method: Method, queue_prior: bool, fuse: u32) -> &'static str {
    match (method, queue_prior, fuse > 1) {
        (Method::Fista, _, true) => "fista+queue+fuse",
        (Method::Bpdn, _, true) => "bpdn+queue+fuse",
        (Method::Fista, true, _) => "fista+queue",
        (Method::Bpdn, true, _) => "bpdn+queue",
        (m, _, _) => method_name(m),
    }
}

/// One sampled X with what its phase rule needs.
#[derive(Debug, Clone)]
pub struct Sample {
    /// The intersection (index into the world's signals).
    pub intersection: u32,
    /// Simulation step it was taken at.
    pub step: u64,
    /// X.
    pub x: VehicleMatrix,
    /// X at the steps before and at `step`, oldest first (at most [`HISTORY`]; the last is
    /// `x`): what a sensor measuring every second measured since the last decision.
    pub history: Vec<VehicleMatrix>,
    /// The phases' lane pairs of its intersection.
    pub phase_lanes: Vec<Vec<u8>>,
}

/// How the samples were obtained.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SampleSummary {
    /// Scenario name.
    pub scenario: String,
    /// A note (e.g. the fallback to the embedded scenario), empty otherwise.
    pub note: String,
    /// Matrices observed (intersections × sampling instants).
    pub observed: usize,
    /// Of those, all-zero (skipped).
    pub all_zero: usize,
    /// all_zero / observed.
    pub all_zero_share: f64,
    /// Matrices used (evenly thinned to `--samples` when more were observed).
    pub used: usize,
    /// Simulation steps run.
    pub steps: u64,
    /// Mean vehicles per used X.
    pub mean_vehicles: f64,
    /// Largest vehicles in one X.
    pub max_vehicles: u64,
    /// Mean nonzero entries per used X.
    pub mean_nonzero: f64,
    /// Share of used X entries equal to 2 or more.
    pub multi_share: f64,
    /// Wall seconds of the sampling.
    pub wall_seconds: f64,
}

/// One cell of the report: one (z, noise, method).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Cell {
    /// Rows of A.
    pub z: u16,
    /// `none`, `gaussian:S` or `uniform:S`.
    pub noise: String,
    /// Decoder (`bpdn`, `fista`, `least_squares`).
    pub method: Method,
    /// A setting label (`default`, or the knob for a tuning run).
    pub setting: String,
    /// Measurements fused per decision (1: single-shot).
    pub fuse: u32,
    /// True for the decoder controllers use by default (`RecoveryConfig::default()`).
    pub default: bool,
    /// Decisions.
    pub decisions: usize,
    /// Share of entries of X_defuzi equal to X.
    pub entry_exact: f64,
    /// Share of decisions where the phase on X_defuzi equals the phase on X.
    pub phase_agree: f64,
    /// Mean of WV_true(best) − WV_true(chosen), vehicles.
    pub phase_regret: f64,
    /// Mean (Σ X_defuzi − Σ X) per decision: negative = counts shrunk.
    pub count_bias: f64,
    /// Mean over decisions and lanes of |q̂(l) − q(l)|, the error of each lane's recovered
    /// queue length, vehicles (a decoder that shrinks everything toward zero shows here).
    pub queue_error: f64,
    /// The noise: `none`, `gaussian` or `uniform`.
    pub noise_kind: &'static str,
    /// Its scale (0 for none).
    pub scale: f64,
    /// Mean time of one decision (20 columns), ms.
    pub decision_ms_mean: f64,
    /// 99th percentile of the decision time, ms.
    pub decision_ms_p99: f64,
    /// Recovery counters summed over the decisions.
    pub stats: RecoveryStats,
}

/// FuzzyLight's whole decision.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Latency {
    /// Recovery method.
    pub method: Method,
    /// `default`, or the fused decoder's label (queue prior and fusion).
    pub setting: String,
    /// Measurements fused per decision (their pushes are timed with the decision).
    pub fuse: u32,
    /// How the actor inferred (candle or the plain-Rust forward pass).
    pub inference: Inference,
    /// Whether the recovery refined X under the queue prior.
    pub queue_prior: bool,
    /// True for the controllers' default decoder on their default inference path.
    pub default: bool,
    /// Noise the recovery assumed and the link added.
    pub noise: String,
    /// `none`, `gaussian` or `uniform`.
    pub noise_kind: &'static str,
    /// Its scale.
    pub scale: f64,
    /// Decisions timed.
    pub decisions: usize,
    /// Recovery only: mean, ms.
    pub recovery_ms_mean: f64,
    /// Recovery only: p99, ms.
    pub recovery_ms_p99: f64,
    /// Phase rule + segment state + actor forward: mean, ms.
    pub rest_ms_mean: f64,
    /// Whole decision: mean, ms.
    pub decision_ms_mean: f64,
    /// Whole decision: p99, ms.
    pub decision_ms_p99: f64,
    /// The paper's figure (Python), ms.
    pub paper_ms: f64,
}

/// A target and whether it holds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Check {
    /// What is checked.
    pub target: String,
    /// Whether it holds.
    pub pass: bool,
    /// The numbers behind it.
    pub detail: String,
}

/// The JSON report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    /// How X was sampled.
    pub samples: SampleSummary,
    /// All cells with the default settings.
    pub cells: Vec<Cell>,
    /// FuzzyLight latency.
    pub latency: Vec<Latency>,
    /// The targets.
    pub checks: Vec<Check>,
    /// Knob sweep cells (only when a target failed).
    pub tuning: Vec<Cell>,
    /// Fusion sweep cells (`--fuse-sweep`).
    pub fusion: Vec<Cell>,
    /// Wall seconds of the whole benchmark.
    pub wall_seconds: f64,
}

/// The noise models of the benchmark: Gaussian s ∈ {0, .5, 1, 1.5, 2, 3, 5}, uniform s ∈
/// {.5, 1, 3, 5, 7}.
pub fn noise_models() -> Vec<NoiseModel> {
    let g = [0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 5.0]
        .into_iter()
        .map(|scale| NoiseModel::Gaussian { scale });
    let u = [0.5, 1.0, 3.0, 5.0, 7.0]
        .into_iter()
        .map(|scale| NoiseModel::Uniform { scale });
    g.chain(u).collect()
}

/// `none`, `gaussian` or `uniform` (a zero scale is none).
fn noise_kind(n: &NoiseModel) -> &'static str {
    match n {
        NoiseModel::None => "none",
        NoiseModel::Gaussian { scale } | NoiseModel::Uniform { scale } if *scale == 0.0 => "none",
        NoiseModel::Gaussian { .. } => "gaussian",
        NoiseModel::Uniform { .. } => "uniform",
    }
}

fn noise_scale(n: &NoiseModel) -> f64 {
    match n {
        NoiseModel::None => 0.0,
        NoiseModel::Gaussian { scale } | NoiseModel::Uniform { scale } => *scale,
    }
}

fn noise_label(n: &NoiseModel) -> String {
    match n {
        NoiseModel::Gaussian { scale } if *scale == 0.0 => "none".into(),
        other => other.to_string(),
    }
}

fn method_name(m: Method) -> &'static str {
    match m {
        Method::Bpdn => "bpdn",
        Method::Fista => "fista",
        Method::LeastSquares => "lsq",
    }
}

/// The tap of the sampling episode: every [`SAMPLE_EVERY`] s, the X of the detections each
/// intersection's sensor processes (all-zero ones only counted).
#[derive(Default)]
struct Sampler {
    sparse: SparseConfig,
    phase_lanes: Vec<Vec<Vec<u8>>>,
    samples: Vec<Sample>,
    observed: usize,
    all_zero: usize,
    /// Per intersection, X after each of the last [`HISTORY`] steps, oldest first.
    rings: Vec<VecDeque<VehicleMatrix>>,
    obs: IntersectionObservation,
    scratch: Vec<Detection>,
}

impl EpisodeTap for Sampler {
    fn start(&mut self, layouts: &[SensorLayout], _handshakes: &[HandshakeReply]) -> Result<()> {
        if let Some(l) = layouts.iter().find(|l| l.entering.len() != LANES) {
            anyhow::bail!(
                "the recovery benchmark runs on {LANES}-lane intersections; {} has {}",
                l.name,
                l.entering.len()
            );
        }
        self.phase_lanes = layouts
            .iter()
            .map(|l| l.phases.iter().map(|p| p.lanes.clone()).collect())
            .collect();
        self.rings = vec![VecDeque::with_capacity(HISTORY); layouts.len()];
        Ok(())
    }

    fn after_step(&mut self, world: &World, _events: &[SignalEvent]) -> Result<()> {
        for (i, ring) in self.rings.iter_mut().enumerate() {
            world.observe(i, &mut self.obs);
            detections_of(&self.obs, &mut self.scratch);
            let (x, _) = build_x(&self.scratch, LANES, LANES, &self.sparse)?;
            if ring.len() == HISTORY {
                ring.pop_front();
            }
            ring.push_back(x);
        }
        Ok(())
    }

    fn detections(&mut self, step: u64, _now: Seconds, detections: &Detections) -> Result<()> {
        if !step.is_multiple_of(SAMPLE_EVERY) {
            return Ok(());
        }
        let (x, _) = build_x(&detections.vehicles, LANES, LANES, &self.sparse)?;
        self.observed += 1;
        if x.total() == 0 {
            self.all_zero += 1;
            return Ok(());
        }
        let id = detections.header.intersection;
        // The ring's newest X is of the world state these detections were taken from.
        let mut history: Vec<VehicleMatrix> = self
            .rings
            .get(id.index())
            .map(|r| r.iter().cloned().collect())
            .unwrap_or_default();
        match history.last() {
            Some(last) if *last == x => {}
            _ => history.push(x.clone()),
        }
        if history.len() > HISTORY {
            history.remove(0);
        }
        self.samples.push(Sample {
            intersection: id.0,
            step,
            x,
            history,
            phase_lanes: self.phase_lanes[id.index()].clone(),
        });
        Ok(())
    }
}

/// Samples X from JiNan1 (or the embedded default) under MaxPressure, whose controllers decide
/// on every intersection's detections every 15 s.
pub fn collect_samples(datasets: &Path, wanted: usize) -> Result<(Vec<Sample>, SampleSummary)> {
    let started = Instant::now();
    let (roadnet, flow) = (
        Dataset::JiNan1.roadnet_in(datasets),
        Dataset::JiNan1.flow_in(datasets),
    );
    let (scenario, name, note) = if roadnet.is_file() && flow.is_file() {
        let files = Scenario::Files { roadnet, flow };
        (files, "jinan1".to_owned(), String::new())
    } else {
        let note = format!(
            "NOTE: {} not found (set FUZZYLIGHT_DATASETS or --datasets); using the embedded City1 default",
            roadnet.display()
        );
        eprintln!("{note}");
        (Scenario::CITY1, Scenario::CITY1.name(), note)
    };
    let mut world = scenario.load(WorldOptions::default())?;
    let controller = NamedStrategy::Baseline(BaselineKind::MaxPressure);
    let config = EpisodeConfig::default();
    let mut sampler = Sampler::default();
    run_episode_tapped(
        &mut world,
        &name,
        0,
        &controller,
        &config,
        None,
        Some(&mut sampler),
    )?;
    let Sampler {
        samples: all,
        observed,
        all_zero,
        ..
    } = sampler;
    // Evenly thin to the wanted count, keeping the spread over the episode.
    let used: Vec<Sample> = if all.len() > wanted {
        (0..wanted)
            .map(|k| all[k * all.len() / wanted].clone())
            .collect()
    } else {
        all
    };
    let cells = (LANES * used.first().map_or(0, |s| s.x.cells())).max(1) as f64;
    let nz: usize = used
        .iter()
        .map(|s| s.x.counts().iter().filter(|&&c| c > 0).count())
        .sum();
    let multi: usize = used
        .iter()
        .map(|s| s.x.counts().iter().filter(|&&c| c > 1).count())
        .sum();
    let k = used.len().max(1) as f64;
    let summary = SampleSummary {
        scenario: name,
        note,
        observed,
        all_zero,
        all_zero_share: all_zero as f64 / observed.max(1) as f64,
        used: used.len(),
        steps: config.steps,
        mean_vehicles: used.iter().map(|s| s.x.total() as f64).sum::<f64>() / k,
        max_vehicles: used.iter().map(|s| s.x.total()).max().unwrap_or(0),
        mean_nonzero: nz as f64 / k,
        multi_share: multi as f64 / (k * cells),
        wall_seconds: started.elapsed().as_secs_f64(),
    };
    Ok((used, summary))
}

/// The sensing matrix of sample `k` at `z` rows.
fn matrix_for(k: usize, z: u16) -> Result<SensingMatrix> {
    let spec = MatrixSpec {
        z,
        n: LANES as u16,
        m: 20,
        epoch: 1,
        seed: ((k as u64) << 8) | u64::from(z),
    };
    Ok(SensingMatrix::generate(spec)?)
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let idx = ((p * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[idx]
}

/// One decoder setting to evaluate.
#[derive(Debug, Clone)]
struct Setting {
    label: String,
    method: Method,
    bpdn: BpdnConfig,
    fista: FistaConfig,
    queue_prior: Option<QueuePrior>,
    fuse: Fusion,
}

impl Setting {
    fn default_for(method: Method) -> Self {
        Self {
            label: "default".into(),
            method,
            bpdn: BpdnConfig::default(),
            fista: FistaConfig::default(),
            queue_prior: None,
            fuse: Fusion::SINGLE,
        }
    }

    /// `self` fusing `steps` measurements with weight `decay` per second of age, under the
    /// change test `kappa` (0: none).
    fn fused(self, steps: u32, decay: f64, kappa: f64, min_snr: f64) -> Self {
        let mut test = if kappa > 0.0 {
            format!("k{kappa}")
        } else {
            String::new()
        };
        if kappa > 0.0 && min_snr > 0.0 {
            test.push_str(&format!("s{min_snr}"));
        }
        Self {
            label: format!("{}+fuse{steps}d{decay}{test}", self.label),
            fuse: Fusion {
                change_test: kappa,
                change_test_min_snr: min_snr,
                ..Fusion::window(steps, decay)
            },
            ..self
        }
    }

    /// `method` with the queue-structure refinement (`--recovery … ` + `queue_prior`).
    fn queue(method: Method) -> Self {
        Self {
            label: QUEUE_SETTING.into(),
            queue_prior: Some(QueuePrior::default()),
            ..Self::default_for(method)
        }
    }
}

impl Setting {
    /// True when this is the decoder controllers run by default (`RecoveryConfig::default()`).
    fn is_controllers_default(&self) -> bool {
        let d = RecoveryConfig::default();
        self.method == d.method
            && self.queue_prior == d.queue_prior
            && self.fuse == d.fuse
            && self.bpdn == d.bpdn
            && self.fista == d.fista
    }
}

/// The label of the settings with the queue-structure refinement.
const QUEUE_SETTING: &str = "queue";

#[derive(Default)]
struct Acc {
    exact: u64,
    entries: u64,
    agree: u64,
    regret: f64,
    bias: f64,
    queue_error: f64,
    lanes: u64,
    times: Vec<f64>,
    stats: RecoveryStats,
}

impl Acc {
    fn finish(mut self, z: u16, noise: &NoiseModel, s: &Setting) -> Cell {
        self.times.sort_by(f64::total_cmp);
        let d = self.times.len().max(1) as f64;
        Cell {
            z,
            noise: noise_label(noise),
            method: s.method,
            setting: s.label.clone(),
            fuse: s.fuse.steps,
            default: s.is_controllers_default(),
            decisions: self.times.len(),
            entry_exact: self.exact as f64 / self.entries.max(1) as f64,
            phase_agree: self.agree as f64 / d,
            phase_regret: self.regret / d,
            count_bias: self.bias / d,
            queue_error: self.queue_error / self.lanes.max(1) as f64,
            noise_kind: noise_kind(noise),
            scale: noise_scale(noise),
            decision_ms_mean: self.times.iter().sum::<f64>() / d,
            decision_ms_p99: percentile(&self.times, 0.99),
            stats: self.stats,
        }
    }
}

fn add_stats(total: &mut RecoveryStats, s: &RecoveryStats) {
    total.measurements += s.measurements;
    total.columns += s.columns;
    total.bpdn_retries += s.bpdn_retries;
    total.bpdn_fallbacks += s.bpdn_fallbacks;
    total.fista_unconverged += s.fista_unconverged;
}

/// The decoder controllers run by default (`RecoveryConfig::default()`: FISTA with the queue
/// prior, fusing 8 measurements with weight 0.8 per second of age under the change test κ = 3
/// while √z/σ ≥ 2), scored and timed beside the single-shot decoders.
fn controllers_default() -> Setting {
    let d = RecoveryConfig::default();
    let base = match &d.queue_prior {
        Some(_) => Setting::queue(d.method),
        None => Setting::default_for(d.method),
    };
    let f = d.fuse;
    let s = if f.steps > 1 {
        base.fused(f.steps, f.decay, f.change_test, f.change_test_min_snr)
    } else {
        base
    };
    Setting {
        queue_prior: d.queue_prior,
        fuse: f,
        bpdn: d.bpdn,
        fista: d.fista,
        ..s
    }
}

/// Sequence numbers of the older measurements of a sample (their noise): far above the
/// samples' own (`k`).
const HISTORY_SEQ: u64 = 1 << 40;
/// The fusion window's sequence number of a sample's newest measurement.
const WINDOW_SEQ: u64 = 1 << 20;

/// The noisy measurements of up to `count` steps before `sample`'s own, newest first, each
/// under its own sequence number (its own noise), as a sensor measuring every step sent them.
fn older_measurements(
    sample: &Sample,
    k: usize,
    header: Header,
    a: &SensingMatrix,
    noise: &Noise,
    count: usize,
) -> Result<Vec<Vec<f32>>> {
    let hist = &sample.history[..sample.history.len().saturating_sub(1)];
    hist.iter()
        .rev()
        .take(count)
        .enumerate()
        .map(|(age, x)| {
            let h = Header {
                seq: HISTORY_SEQ + (k as u64) * 64 + age as u64 + 1,
                ..header
            };
            let mut m = measurement(h, a, x)?;
            noise.corrupt_measurement(&mut m);
            Ok(m.values)
        })
        .collect()
}

/// Recovers from `newest` after pushing up to `steps − 1` of `older` (newest first) under
/// consecutive window numbers; one step is the single-shot decoder.
fn recover_window(
    rec: &mut Recovery,
    steps: usize,
    older: &[Vec<f32>],
    newest: &Measurement,
) -> Result<Recovered> {
    if steps == 1 {
        return Ok(rec.recover(newest)?);
    }
    let n_old = (steps - 1).min(older.len());
    for age in (1..=n_old).rev() {
        rec.push_values(WINDOW_SEQ - age as u64, &older[age - 1])?;
    }
    rec.push_values(WINDOW_SEQ, &newest.values)?;
    Ok(rec.recover_fused()?)
}

/// Evaluates `settings` on every sample at `z` under every noise model (a fused setting
/// recovers from the sample's last `fuse.steps` measurements, each with its own noise).
fn evaluate(
    samples: &[Sample],
    z: u16,
    noises: &[NoiseModel],
    settings: &[Setting],
) -> Result<Vec<Cell>> {
    let max_fuse = settings
        .iter()
        .map(|s| s.fuse.steps as usize)
        .max()
        .unwrap_or(1);
    let mut accs: Vec<Vec<Acc>> = noises
        .iter()
        .map(|_| settings.iter().map(|_| Acc::default()).collect())
        .collect();
    for (k, sample) in samples.iter().enumerate() {
        let id = IntersectionId(sample.intersection);
        let a = matrix_for(k, z)?;
        let header = Header {
            intersection: id,
            seq: k as u64,
            sim_time: Seconds(sample.step as f64),
            epoch: a.spec().epoch,
        };
        let clean = measurement(header, &a, &sample.x)?;
        let truth = sample.x.clone();
        let true_decision = choose_phase(&truth, &sample.phase_lanes)?;
        let best_wv = true_decision.wv[usize::from(true_decision.phase.0 - 1)];
        let true_total = sample.x.total() as f64;
        let true_queues = queue_per_lane(&truth);
        for (ni, model) in noises.iter().enumerate() {
            let noise = Noise::new(NoiseConfig {
                model: *model,
                ..NoiseConfig::default()
            })?;
            let mut msg = clean.clone();
            noise.corrupt_measurement(&mut msg);
            // The measurements of the steps before: each under its own sequence number (its
            // own noise); pushed with consecutive window numbers, the newest (`msg`) last.
            let older = older_measurements(sample, k, header, &a, &noise, max_fuse - 1)?;
            for (si, s) in settings.iter().enumerate() {
                let cfg = RecoveryConfig {
                    method: s.method,
                    noise: *model,
                    bpdn: s.bpdn.clone(),
                    fista: s.fista.clone(),
                    queue_prior: s.queue_prior.clone(),
                    fuse: s.fuse,
                    ..RecoveryConfig::default()
                };
                let mut rec = Recovery::new(id, &a, &cfg)?;
                let t0 = Instant::now();
                let out = recover_window(&mut rec, s.fuse.steps as usize, &older, &msg)?;
                let ms = t0.elapsed().as_secs_f64() * 1e3;
                let acc = &mut accs[ni][si];
                acc.times.push(ms);
                let got = out.x_defuzi.counts();
                acc.exact += got
                    .iter()
                    .zip(truth.counts())
                    .filter(|(a, b)| a == b)
                    .count() as u64;
                acc.entries += got.len() as u64;
                let d = choose_phase(&out.x_defuzi, &sample.phase_lanes)?;
                if d.phase == true_decision.phase {
                    acc.agree += 1;
                }
                acc.regret += f64::from(best_wv - true_decision.wv[usize::from(d.phase.0 - 1)]);
                acc.bias += got.iter().map(|&c| f64::from(c)).sum::<f64>() - true_total;
                let queues = queue_per_lane(&out.x_defuzi);
                acc.queue_error += queues
                    .iter()
                    .zip(&true_queues)
                    .map(|(&a, &b)| f64::from(a.abs_diff(b)))
                    .sum::<f64>();
                acc.lanes += queues.len() as u64;
                add_stats(&mut acc.stats, &out.stats);
            }
        }
    }
    let mut cells = Vec::new();
    for (ni, row) in accs.into_iter().enumerate() {
        for (si, acc) in row.into_iter().enumerate() {
            cells.push(acc.finish(z, &noises[ni], &settings[si]));
        }
    }
    Ok(cells)
}

/// Times FuzzyLight's whole decision: recovery + phase rule + segment state + actor forward.
fn latency(
    samples: &[Sample],
    method: Method,
    model: NoiseModel,
    inference: Inference,
    fused: Option<&Setting>,
) -> Result<Latency> {
    let mut agent = Agent::new(DdpgConfig::default(), 0)?;
    agent.set_inference(inference);
    let noise = Noise::new(NoiseConfig {
        model,
        ..NoiseConfig::default()
    })?;
    let cfg = RecoveryConfig {
        method,
        noise: model,
        queue_prior: fused.and_then(|s| s.queue_prior.clone()),
        fuse: fused.map_or(Fusion::SINGLE, |s| s.fuse),
        ..RecoveryConfig::default()
    };
    let (mut rec_t, mut all_t, mut rest_sum) = (Vec::new(), Vec::new(), 0.0);
    let mut sink = 0.0f32;
    for (k, sample) in samples.iter().enumerate() {
        let id = IntersectionId(sample.intersection);
        let a = matrix_for(k, 20)?;
        let header = Header {
            intersection: id,
            seq: k as u64,
            sim_time: Seconds(sample.step as f64),
            epoch: a.spec().epoch,
        };
        let mut msg = measurement(header, &a, &sample.x)?;
        noise.corrupt_measurement(&mut msg);
        // The measurements of the steps before (what the sensor sent since the last decision).
        let steps = cfg.fuse.steps as usize;
        let older = older_measurements(sample, k, header, &a, &noise, steps - 1)?;
        let mut rec = Recovery::new(id, &a, &cfg)?;
        // Every measurement fused is pushed (checked, projected) inside the timed decision.
        let t0 = Instant::now();
        let out = recover_window(&mut rec, steps, &older, &msg)?;
        let t1 = Instant::now();
        let d = choose_phase(&out.x_defuzi, &sample.phase_lanes)?;
        let seg = segment_state(&out.x_defuzi, SEGMENTS)?;
        let lanes = &sample.phase_lanes[usize::from(d.phase.0 - 1)];
        let state = phase_state(&seg, lanes)
            .with_context(|| format!("the phase state of lanes {lanes:?}"))?;
        let (_, green) = agent.act(&state, None);
        let t2 = Instant::now();
        sink += green;
        rec_t.push((t1 - t0).as_secs_f64() * 1e3);
        all_t.push((t2 - t0).as_secs_f64() * 1e3);
        rest_sum += (t2 - t1).as_secs_f64() * 1e3;
    }
    std::hint::black_box(sink);
    let n = rec_t.len().max(1) as f64;
    let mean = |v: &[f64]| v.iter().sum::<f64>() / n;
    let (rm, am) = (mean(&rec_t), mean(&all_t));
    rec_t.sort_by(f64::total_cmp);
    all_t.sort_by(f64::total_cmp);
    let default = inference == Inference::default()
        && fused.map_or_else(
            || Setting::default_for(method).is_controllers_default(),
            Setting::is_controllers_default,
        );
    Ok(Latency {
        method,
        setting: fused.map_or_else(|| "default".to_owned(), |s| s.label.clone()),
        fuse: cfg.fuse.steps,
        inference,
        queue_prior: cfg.queue_prior.is_some(),
        default,
        noise: noise_label(&model),
        noise_kind: noise_kind(&model),
        scale: noise_scale(&model),
        decisions: rec_t.len(),
        recovery_ms_mean: rm,
        recovery_ms_p99: percentile(&rec_t, 0.99),
        rest_ms_mean: rest_sum / n,
        decision_ms_mean: am,
        decision_ms_p99: percentile(&all_t, 0.99),
        paper_ms: PAPER_DECISION_MS,
    })
}

fn find<'a>(cells: &'a [Cell], z: u16, noise: &str, method: Method) -> Option<&'a Cell> {
    cells
        .iter()
        .find(|c| c.z == z && c.noise == noise && c.method == method)
}

/// Checks the targets at z = 20.
pub fn checks(cells: &[Cell]) -> Vec<Check> {
    let mut out = Vec::new();
    let z20: Vec<&Cell> = cells.iter().filter(|c| c.z == 20).collect();
    let noisy: Vec<String> = noise_models()
        .iter()
        .filter(|n| n.scale() >= 0.5)
        .map(noise_label)
        .collect();
    // 1. clarabel beats least squares on entry_exact at every scale ≥ 0.5.
    let mut fails = Vec::new();
    let mut worst = f64::INFINITY;
    for n in &noisy {
        if let (Some(b), Some(l)) = (
            find(cells, 20, n, Method::Bpdn),
            find(cells, 20, n, Method::LeastSquares),
        ) {
            worst = worst.min(b.entry_exact - l.entry_exact);
            if b.entry_exact <= l.entry_exact {
                fails.push(format!("{n}: {:.4} vs {:.4}", b.entry_exact, l.entry_exact));
            }
        }
    }
    out.push(Check {
        target: "z=20: bpdn entry_exact > lsq at every noise scale >= 0.5 (gaussian, uniform)"
            .into(),
        pass: fails.is_empty(),
        detail: if fails.is_empty() {
            format!("smallest margin {worst:+.4}")
        } else {
            format!("fails at {}", fails.join("; "))
        },
    });
    // 2. FISTA within 0.005 of clarabel on entry_exact.
    let mut fails = Vec::new();
    let mut worst = 0.0f64;
    for b in z20.iter().filter(|c| c.method == Method::Bpdn) {
        if let Some(f) = find(cells, 20, &b.noise, Method::Fista) {
            let d = f.entry_exact - b.entry_exact;
            if d.abs() > worst.abs() {
                worst = d;
            }
            if d.abs() > 0.005 {
                fails.push(format!(
                    "{}: fista {:.4} bpdn {:.4} ({d:+.4})",
                    b.noise, f.entry_exact, b.entry_exact
                ));
            }
        }
    }
    out.push(Check {
        target: "z=20: |fista - bpdn| entry_exact <= 0.005 at every noise".into(),
        pass: fails.is_empty(),
        detail: if fails.is_empty() {
            format!("largest difference {worst:+.4}")
        } else {
            format!("fails at {}", fails.join("; "))
        },
    });
    // 3. Gaussian 1: clarabel's phase_agree higher and regret lower than least squares'.
    if let (Some(b), Some(l)) = (
        find(cells, 20, "gaussian:1", Method::Bpdn),
        find(cells, 20, "gaussian:1", Method::LeastSquares),
    ) {
        out.push(Check {
            target: "z=20, gaussian:1: bpdn phase_agree > lsq".into(),
            pass: b.phase_agree > l.phase_agree,
            detail: format!("bpdn {:.4} lsq {:.4}", b.phase_agree, l.phase_agree),
        });
        out.push(Check {
            target: "z=20, gaussian:1: bpdn phase_regret < lsq".into(),
            pass: b.phase_regret < l.phase_regret,
            detail: format!("bpdn {:.4} lsq {:.4} veh", b.phase_regret, l.phase_regret),
        });
    }
    // 4. FISTA's p99 decision time ≤ 0.2 ms (every noise at z = 20).
    let fista: Vec<&&Cell> = z20.iter().filter(|c| c.method == Method::Fista).collect();
    if let Some(w) = fista
        .iter()
        .max_by(|a, b| a.decision_ms_p99.total_cmp(&b.decision_ms_p99))
    {
        out.push(Check {
            target: "z=20: fista decision_ms_p99 <= 0.2 ms (worst noise)".into(),
            pass: w.decision_ms_p99 <= 0.2,
            detail: format!("worst {:.4} ms at {}", w.decision_ms_p99, w.noise),
        });
    }
    out
}

fn print_cells(json: bool, title: &str, cells: &[Cell]) {
    say!(json, "\n{title}");
    say!(
        json,
        "{:>3} {:<12} {:<6} {:<22} {:>6} {:>8} {:>8} {:>8} {:>8} {:>8} {:>9} {:>9} {:>7} {:>6}",
        "z",
        "noise",
        "method",
        "setting",
        "n",
        "exact",
        "agree",
        "regret",
        "bias",
        "qerr",
        "ms mean",
        "ms p99",
        "retry",
        "fallb"
    );
    for c in cells {
        say!(
            json,
            "{:>3} {:<12} {:<6} {:<22} {:>6} {:>8.4} {:>8.4} {:>8.3} {:>8.2} {:>8.4} {:>9.4} {:>9.4} {:>7} {:>6}",
            c.z,
            c.noise,
            method_name(c.method),
            c.setting,
            c.decisions,
            c.entry_exact,
            c.phase_agree,
            c.phase_regret,
            c.count_bias,
            c.queue_error,
            c.decision_ms_mean,
            c.decision_ms_p99,
            c.stats.bpdn_retries,
            c.stats.bpdn_fallbacks
        );
    }
}

/// The knob sweep: BPDN κ and FISTA λ per σ at z = 20, every noise, on `samples`.
fn tune(samples: &[Sample]) -> Result<Vec<Cell>> {
    let mut settings = Vec::new();
    for kappa in [0.5, 0.7, 0.9] {
        settings.push(Setting {
            label: format!("kappa={kappa}"),
            bpdn: BpdnConfig {
                kappa,
                ..BpdnConfig::default()
            },
            ..Setting::default_for(Method::Bpdn)
        });
    }
    for lambda in [0.3, 0.5, 0.7] {
        settings.push(Setting {
            label: format!("lambda={lambda}"),
            fista: FistaConfig {
                lambda_per_std: lambda,
                ..FistaConfig::default()
            },
            ..Setting::default_for(Method::Fista)
        });
    }
    evaluate(samples, 20, &noise_models(), &settings)
}

/// Runs the benchmark, prints the tables and checks, writes the report.
pub fn run(opts: &BenchOptions) -> Result<Report> {
    let started = Instant::now();
    let (samples, summary) = collect_samples(&opts.datasets, opts.samples)?;
    anyhow::ensure!(!samples.is_empty(), "no nonzero vehicle matrix was sampled");
    say!(
        opts.json,
        "sampled X from {} under max-pressure: {} observed every {SAMPLE_EVERY} s over {} steps, {} all-zero ({:.1} %, skipped), {} used; mean {:.2} vehicles (max {}), {:.2} nonzero entries, {:.4} of entries >= 2 ({:.1} s)",
        summary.scenario,
        summary.observed,
        summary.steps,
        summary.all_zero,
        100.0 * summary.all_zero_share,
        summary.used,
        summary.mean_vehicles,
        summary.max_vehicles,
        summary.mean_nonzero,
        summary.multi_share,
        summary.wall_seconds
    );
    let zs: Vec<u16> = if opts.sweep {
        vec![4, 6, 8, 12, 16, 20]
    } else {
        vec![20]
    };
    let settings: Vec<Setting> = METHODS
        .iter()
        .map(|&m| Setting::default_for(m))
        .chain([Method::Fista, Method::Bpdn].map(Setting::queue))
        .chain([controllers_default()])
        .collect();
    let mut cells = Vec::new();
    for &z in &zs {
        let t = Instant::now();
        let c = evaluate(&samples, z, &noise_models(), &settings)?;
        eprintln!("z = {z}: {:.1} s", t.elapsed().as_secs_f64());
        cells.extend(c);
    }
    print_cells(
        opts.json,
        &format!(
            "recovery on realistic X ({} decisions per cell; exact = entry_exact, agree = phase_agree, regret = phase_regret in vehicles, bias = mean(sum X_defuzi - sum X), qerr = mean |q(l) - q_true(l)| per lane)",
            samples.len()
        ),
        &cells,
    );
    let mut lat = Vec::new();
    for method in METHODS {
        for inference in [Inference::Candle, Inference::Plain] {
            lat.push(latency(
                &samples,
                method,
                NoiseModel::Gaussian { scale: 1.0 },
                inference,
                None,
            )?);
        }
    }
    let candidate = controllers_default();
    lat.push(latency(
        &samples,
        candidate.method,
        NoiseModel::Gaussian { scale: 1.0 },
        Inference::Plain,
        Some(&candidate),
    )?);
    say!(
        opts.json,
        "\nFuzzyLight per-decision latency (z = 20, gaussian:1; recovery + phase rule + segment state + actor forward), single thread:"
    );
    say!(
        opts.json,
        "{:<30} {:<7} {:>6} {:>12} {:>12} {:>12} {:>13} {:>13} {:>10}",
        "method",
        "actor",
        "n",
        "recov mean",
        "recov p99",
        "rest mean",
        "decision mean",
        "decision p99",
        "paper"
    );
    for l in &lat {
        say!(
            opts.json,
            "{:<30} {:<7} {:>6} {:>9.4} ms {:>9.4} ms {:>9.4} ms {:>10.4} ms {:>10.4} ms {:>7.2} ms",
            if l.setting == "default" {
                method_name(l.method).to_owned()
            } else {
                format!("{} {}", method_name(l.method), l.setting)
            },
            l.inference.name(),
            l.decisions,
            l.recovery_ms_mean,
            l.recovery_ms_p99,
            l.rest_ms_mean,
            l.decision_ms_mean,
            l.decision_ms_p99,
            l.paper_ms
        );
    }
    let checks = checks(&cells);
    say!(opts.json);
    for c in &checks {
        say!(
            opts.json,
            "{} {}: {}",
            if c.pass { "PASS" } else { "FAIL" },
            c.target,
            c.detail
        );
    }
    let mut tuning = Vec::new();
    if checks.iter().any(|c| !c.pass) && opts.tune_samples > 0 {
        let n = opts.tune_samples.min(samples.len());
        let subset: Vec<Sample> = (0..n)
            .map(|k| samples[k * samples.len() / n].clone())
            .collect();
        let t = Instant::now();
        tuning = tune(&subset)?;
        eprintln!("tuning: {:.1} s", t.elapsed().as_secs_f64());
        print_cells(
            opts.json,
            &format!("knob sweep at z = 20 on {n} of the samples (a target failed)"),
            &tuning,
        );
    }
    let mut fusion = Vec::new();
    if opts.fuse_sweep {
        let mut settings = Vec::new();
        for (steps, decay, kappa, min_snr) in [
            (3, 0.7, 0.0, 0.0),
            (8, 0.8, 0.0, 0.0),
            (12, 0.7, 0.0, 0.0),
            (15, 0.75, 0.0, 0.0),
            (8, 0.8, 3.0, 0.0),
            (12, 0.7, 3.0, 0.0),
            (12, 0.75, 4.0, 0.0),
            (8, 0.8, 3.0, 2.0),
            (10, 0.75, 3.0, 2.0),
            (12, 0.7, 3.0, 2.0),
        ] {
            settings.push(Setting::queue(Method::Fista).fused(steps, decay, kappa, min_snr));
        }
        let t = Instant::now();
        fusion = evaluate(&samples, 20, &noise_models(), &settings)?;
        eprintln!("fusion sweep: {:.1} s", t.elapsed().as_secs_f64());
        print_cells(
            opts.json,
            "fusion sweep at z = 20 (fista + queue prior; fuseS dD kK = S measurements, weight D per second of age, change test K)",
            &fusion,
        );
    }
    let report = Report {
        samples: summary,
        cells,
        latency: lat,
        checks,
        tuning,
        fusion,
        wall_seconds: started.elapsed().as_secs_f64(),
    };
    if let Some(dir) = opts.out.parent()
        && !dir.as_os_str().is_empty()
    {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    std::fs::write(&opts.out, serde_json::to_string_pretty(&report)?)
        .with_context(|| format!("writing {}", opts.out.display()))?;
    say!(
        opts.json,
        "\nwrote {} ({:.1} s)",
        opts.out.display(),
        report.wall_seconds
    );
    if opts.json {
        println!("{}", serde_json::to_string_pretty(&rows(&report))?);
    }
    Ok(report)
}
