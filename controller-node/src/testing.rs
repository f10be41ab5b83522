//! What the crate's tests and benchmarks share (unit tests, `tests/integration`, `benches/`);
//! not part of the controller's API, hence hidden from the docs.
//!
//! - [`layout`]: an intersection of twelve equal benchmark lanes.
//! - Recovery workloads: [`matrix`], [`random_x`], [`measure`] (y = A·X in f64 in lane order,
//!   as the sensor does) and [`add_noise`] (the channel's formulas), and [`evaluate`], which
//!   scores BPDN, FISTA and least squares against the truth on the same columns.
//! - DDPG inputs: [`random_state`] and [`toy_transitions`].

use fuzzylight_proto::{
    IntersectionId, LaneGeometry, MatrixSpec, NoiseModel, SensingMatrix, SensorLayout,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::duration::{
    NUM_LANES, NUM_PHASES, NUM_SEGMENTS, SegmentState, Transition, benchmark_phase_state,
};
use crate::phase_rule::choose_benchmark_phase;
use crate::recovery::{FistaConfig, Method, Recovery, RecoveryConfig, VehicleMatrix};

/// Twelve entering and twelve exiting lanes `l0`..`l11` of 385 m on roads of 400 m, every
/// lane's downstream lanes 0..3, the benchmark's phase pairs.
pub fn layout() -> SensorLayout {
    let lane = |i: usize| LaneGeometry {
        lane_id: format!("l{i}"),
        length: 385.0,
        road_length: 400.0,
    };
    SensorLayout {
        name: "i".into(),
        entering: (0..12).map(lane).collect(),
        exiting: (0..12).map(lane).collect(),
        downstream: vec![vec![0, 1, 2]; 12],
        phases: SensorLayout::benchmark_phases(&SensorLayout::BENCHMARK_PHASE_LANES),
    }
}

// ------------------------------------------------------------------ recovery workloads

/// Lanes of the recovery workloads.
pub const N: usize = 12;
/// Cells per lane of the recovery workloads.
pub const M: usize = 20;
/// The intersection the recovery workloads are for.
pub const ID: IntersectionId = IntersectionId(4);

/// The sensing matrix of `z` rows for `N` lanes and `M` cells in `epoch`, from a fixed seed.
pub fn matrix(z: u16, epoch: u32) -> SensingMatrix {
    generate(z, epoch, 0xF0221)
}

fn generate(z: u16, epoch: u32, seed: u64) -> SensingMatrix {
    let (n, m) = (N as u16, M as u16);
    let spec = MatrixSpec {
        z,
        n,
        m,
        epoch,
        seed,
    };
    SensingMatrix::generate(spec).unwrap()
}

/// A sensing matrix of `z` rows for `N` lanes and `M` cells in epoch 1, from `seed` (the
/// decoders' unit tests).
pub fn seeded_matrix(z: u16, seed: u64) -> SensingMatrix {
    generate(z, 1, seed)
}

/// A·x in f64 for one column x.
pub fn ax(a: &SensingMatrix, x: &[f64]) -> Vec<f64> {
    let af = crate::recovery::a_f64(a);
    (0..a.rows())
        .map(|r| (0..a.cols()).map(|c| af[r * a.cols() + c] * x[c]).sum())
        .collect()
}

/// Random realistic X: lane l has q_l ~ U{0..=8} waiting vehicles in cells 0..q_l.
pub fn random_x(rng: &mut ChaCha8Rng) -> Vec<u32> {
    let mut x = vec![0u32; N * M];
    for l in 0..N {
        let q: usize = rng.random_range(0..=8);
        for j in 0..q {
            x[l * M + j] = 1;
        }
    }
    x
}

/// y = A·X (z × m row-major), accumulated in f64 in lane order, as the sensor does.
pub fn measure(a: &SensingMatrix, x: &[u32]) -> Vec<f32> {
    let z = a.rows();
    let mut y = Vec::with_capacity(z * M);
    for r in 0..z {
        for j in 0..M {
            let acc: f64 = (0..N)
                .map(|l| f64::from(a.get(r, l).unwrap()) * f64::from(x[l * M + j]))
                .sum();
            y.push(acc as f32);
        }
    }
    y
}

/// Adds i.i.d. noise of the model to y (Box–Muller for the Gaussian).
pub fn add_noise(y: &mut [f32], noise: NoiseModel, rng: &mut ChaCha8Rng) {
    for v in y.iter_mut() {
        let eta = match noise {
            NoiseModel::None => 0.0,
            NoiseModel::Gaussian { scale } => {
                let u1: f64 = 1.0 - rng.random::<f64>();
                let u2: f64 = rng.random::<f64>();
                scale * (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
            }
            NoiseModel::Uniform { scale } => scale * (2.0 * rng.random::<f64>() - 1.0),
        };
        *v = (f64::from(*v) + eta) as f32;
    }
}

/// X as the vehicle matrix the recovery should give.
pub fn truth(x: &[u32]) -> VehicleMatrix {
    VehicleMatrix::from_counts(N, M, x.to_vec()).unwrap()
}

/// The default recovery config with `method` and `noise`.
pub fn config(method: Method, noise: NoiseModel) -> RecoveryConfig {
    RecoveryConfig {
        method,
        noise,
        ..RecoveryConfig::single_shot()
    }
}

/// The noise models of the sweeps, by name.
pub const NOISES: [(&str, NoiseModel); 3] = [
    ("none", NoiseModel::None),
    ("gaussian:1", NoiseModel::Gaussian { scale: 1.0 }),
    ("uniform:1", NoiseModel::Uniform { scale: 1.0 }),
];

/// The measurement sizes z of the sweeps.
pub const ZS: [u16; 6] = [4, 6, 8, 12, 16, 20];

/// How one decoder did over a set of decisions.
#[derive(Debug, Default, Clone, Copy)]
pub struct Score {
    /// Entries of X_defuzi equal to X.
    pub exact_entries: usize,
    /// Entries compared.
    pub entries: usize,
    /// Decisions whose phase equals the rule's on the true X.
    pub phase_ok: usize,
    /// Decisions taken.
    pub decisions: usize,
    /// BPDN columns that fell back to FISTA.
    pub fallbacks: u64,
    /// FISTA columns at the iteration limit.
    pub unconverged: u64,
    /// Wall time spent decoding (s), the per-epoch setup not included.
    pub seconds: f64,
}

impl Score {
    /// The fraction of entries recovered exactly.
    pub fn exact(&self) -> f64 {
        self.exact_entries as f64 / self.entries as f64
    }

    /// The fraction of decisions with the true phase.
    pub fn phase(&self) -> f64 {
        self.phase_ok as f64 / self.decisions as f64
    }
}

/// The three decoders on the same columns.
#[derive(Debug, Default, Clone, Copy)]
pub struct CaseResult {
    /// BPDN (clarabel).
    pub bpdn: Score,
    /// FISTA.
    pub fista: Score,
    /// Least squares.
    pub ls: Score,
    /// FISTA vs BPDN: equal entries of X_defuzi.
    pub agree_entries: usize,
    /// FISTA vs BPDN: equal phase decisions.
    pub agree_phase: usize,
}

impl CaseResult {
    /// The fraction of entries on which FISTA and BPDN agree.
    pub fn agree(&self) -> f64 {
        self.agree_entries as f64 / self.bpdn.entries as f64
    }

    /// The fraction of decisions on which FISTA and BPDN agree.
    pub fn agree_phase(&self) -> f64 {
        self.agree_phase as f64 / self.bpdn.decisions as f64
    }
}

/// One decision of a workload: the matrix of its epoch, the true X and the noisy y = A·X.
#[derive(Debug, Clone)]
pub struct Decision {
    /// The sensing matrix.
    pub a: SensingMatrix,
    /// The true vehicle matrix.
    pub x: Vec<u32>,
    /// The measurement as the controller receives it.
    pub y: Vec<f32>,
}

/// `trials` decisions at `z` under `noise`, a new epoch (so a new A) every 5; seeded by `seed`
/// and `z`, so the same arguments give the same decisions.
pub fn workload(z: u16, noise: NoiseModel, trials: usize, seed: u64) -> Vec<Decision> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ (u64::from(z) << 32));
    (0..trials)
        .map(|t| {
            let a = matrix(z, (t / 5) as u32);
            let x = random_x(&mut rng);
            let mut y = measure(&a, &x);
            add_noise(&mut y, noise, &mut rng);
            Decision { a, x, y }
        })
        .collect()
}

/// The [`workload`] of these arguments, each decision decoded by BPDN, FISTA (with `fista`) and
/// least squares from the same y, and scored against the truth (the same arguments give the
/// same scores; only the times vary).
pub fn evaluate(
    z: u16,
    noise: NoiseModel,
    trials: usize,
    seed: u64,
    fista: &FistaConfig,
) -> CaseResult {
    let mut res = CaseResult::default();
    for Decision { a, x, y } in workload(z, noise, trials, seed) {
        let truth = truth(&x);
        let want = choose_benchmark_phase(&truth).unwrap().phase;
        let mut decoded = Vec::new();
        for (method, score) in [
            (Method::Bpdn, &mut res.bpdn),
            (Method::Fista, &mut res.fista),
            (Method::LeastSquares, &mut res.ls),
        ] {
            let cfg = RecoveryConfig {
                fista: fista.clone(),
                ..config(method, noise)
            };
            let mut rec = Recovery::new(ID, &a, &cfg).unwrap();
            let started = std::time::Instant::now();
            let out = rec.recover_values(&y).unwrap();
            score.seconds += started.elapsed().as_secs_f64();
            score.exact_entries += out
                .x_defuzi
                .counts()
                .iter()
                .zip(truth.counts())
                .filter(|(a, b)| a == b)
                .count();
            score.entries += N * M;
            let got = choose_benchmark_phase(&out.x_defuzi).unwrap().phase;
            score.phase_ok += usize::from(got == want);
            score.decisions += 1;
            score.fallbacks += out.stats.bpdn_fallbacks;
            score.unconverged += out.stats.fista_unconverged;
            decoded.push((out.x_defuzi, got));
        }
        res.agree_entries += decoded[0]
            .0
            .counts()
            .iter()
            .zip(decoded[1].0.counts())
            .filter(|(a, b)| a == b)
            .count();
        res.agree_phase += usize::from(decoded[0].1 == decoded[1].1);
    }
    res
}

// ------------------------------------------------------------------ DDPG inputs

/// A state of small integer counts, like `X_defuzi` sums.
pub fn random_state(seed: u64) -> SegmentState {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut s = [[0.0; NUM_SEGMENTS]; NUM_LANES];
    for row in &mut s {
        for c in row {
            *c = rng.random_range(0..5u8) as f32;
        }
    }
    s
}

/// `n` transitions with random states, phases and actions `a ~ U(0, 1)`, reward `r(s, a)`.
pub fn toy_transitions(
    n: usize,
    seed: u64,
    reward: impl Fn(&(SegmentState, usize), f32) -> f32,
) -> Vec<Transition> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let s = random_state(rng.random());
            let phase = rng.random_range(0..NUM_PHASES);
            let a: f32 = rng.random();
            let r = reward(&(s, phase), a);
            let s_next = random_state(rng.random());
            let phase_next = rng.random_range(0..NUM_PHASES);
            Transition {
                s: benchmark_phase_state(&s, phase),
                a,
                r,
                s_next: benchmark_phase_state(&s_next, phase_next),
            }
        })
        .collect()
}
