//! Benchmark: how FISTA's λ was chosen. For λ = `lambda_per_std` · σ√z over a range of
//! `lambda_per_std`, and for a range of `lambda_min` without noise, FISTA decodes the same
//! columns as FISTA with the default config (the reference); the report states FISTA's share of
//! exact entries, its agreement with BPDN and its decoding time, each as a ratio to the
//! reference's (absolute values beside them). The times come from repetitions interleaved with
//! the reference's, each long enough to measure.
//!
//! `cargo bench --workspace --bench fista_lambda [-- --trials 60 --reps 5]`

mod common;

use fuzzylight_controller_node::recovery::{FistaConfig, Method, Recovery, RecoveryConfig};
use fuzzylight_controller_node::testing::{
    CaseResult, Decision, ID, NOISES, ZS, config, evaluate, workload,
};
use fuzzylight_proto::NoiseModel;

const SEED: u64 = 99;

/// What the settings at one z and noise are compared on: the decisions, and the reference's
/// scores on them.
struct Cell {
    z: u16,
    noise: (&'static str, NoiseModel),
    trials: usize,
    reps: usize,
    decisions: Vec<Decision>,
    base: CaseResult,
}

impl Cell {
    fn new(z: u16, noise: (&'static str, NoiseModel), trials: usize, reps: usize) -> Self {
        Self {
            z,
            noise,
            trials,
            reps,
            decisions: workload(z, noise.1, trials, SEED),
            base: evaluate(z, noise.1, trials, SEED, &FistaConfig::default()),
        }
    }

    /// The row of FISTA with `cfg` against FISTA with the default config, on the same columns.
    fn row(&self, md: &mut String, setting: String, cfg: &FistaConfig) -> serde_json::Value {
        let (name, noise) = self.noise;
        let default = FistaConfig::default();
        let r = evaluate(self.z, noise, self.trials, SEED, cfg);
        let exact = r.fista.exact() / self.base.fista.exact();
        let agree = r.agree() / self.base.agree();
        // Decoding time: every decision of the workload, the reference and `cfg` in turn.
        let mut decoders: Vec<Vec<(Recovery, &[f32])>> = [&default, cfg]
            .iter()
            .map(|&fista| {
                let cfg = RecoveryConfig {
                    fista: fista.clone(),
                    ..config(Method::Fista, noise)
                };
                self.decisions
                    .iter()
                    .map(|d| (Recovery::new(ID, &d.a, &cfg).unwrap(), &d.y[..]))
                    .collect()
            })
            .collect();
        let mut pass = |k: usize| {
            for (rec, y) in &mut decoders[k] {
                std::hint::black_box(rec.recover_values(y).unwrap());
            }
        };
        let calls: Vec<u32> = (0..2).map(|k| common::calls_for(0.1, || pass(k))).collect();
        let times = common::round_robin(self.reps, &calls, pass);
        let time = times[1].ratio_to(&times[0]);
        let per_decision = times[1].median() / self.trials as f64;
        *md += &format!(
            "| {setting} | {} | {name} | {exact:.3} ({:.4}) | {:.3} | {agree:.3} ({:.4}) | {time:.2} ({}) | {} |\n",
            self.z,
            r.fista.exact(),
            r.fista.phase(),
            r.agree(),
            common::duration(per_decision),
            r.fista.unconverged,
        );
        serde_json::json!({
            "setting": setting,
            "z": self.z,
            "noise": name,
            "exact_to_default": exact,
            "bpdn_agreement_to_default": agree,
            "time_to_default": time,
            "exact": r.fista.exact(),
            "phase": r.fista.phase(),
            "bpdn_agreement": r.agree(),
            "bpdn_phase_agreement": r.agree_phase(),
            "unconverged": r.fista.unconverged,
            "median_seconds_per_decision": per_decision,
            "time_spread": times[1].spread(),
        })
    }
}

fn main() {
    if common::listed("fista_lambda") {
        return;
    }
    let trials: usize = common::arg("--trials").unwrap_or(60);
    let reps: usize = common::arg("--reps").unwrap_or(5);
    let default = FistaConfig::default();
    let mut md = format!(
        "# FISTA's λ relative to the default config on the same columns\n\n\
         {trials} decisions per cell; times from {reps} repetitions interleaved with the \
         reference's (the ratio of the medians). exact = share of X_defuzi entries equal to X, \
         agree = share of entries equal to BPDN's, time = FISTA's decoding time; each as a \
         ratio to FISTA with the default config (lambda_per_std = {}, lambda_min = {}), its own \
         value in brackets; phase = share of right phase decisions; unconv = columns at the \
         iteration limit.\n\n\
         | setting | z | noise | exact | phase | agree | time | unconv |\n\
         | --- | ---: | --- | ---: | ---: | ---: | ---: | ---: |\n",
        default.lambda_per_std, default.lambda_min
    );
    let mut rows = Vec::new();
    for z in ZS {
        for &noise in &NOISES[1..] {
            let cell = Cell::new(z, noise, trials, reps);
            for per in [0.25, 0.5, 0.75, 0.9, 1.0, 1.1, 1.25, 1.5, 2.0] {
                let cfg = FistaConfig {
                    lambda_per_std: per,
                    ..default.clone()
                };
                rows.push(cell.row(&mut md, format!("λ/σ√z = {per}"), &cfg));
            }
        }
    }
    for z in [4u16, 6, 8] {
        let cell = Cell::new(z, NOISES[0], trials, reps);
        for min in [0.001, 0.003, 0.01, 0.03, 0.1] {
            let cfg = FistaConfig {
                lambda_min: min,
                ..default.clone()
            };
            rows.push(cell.row(&mut md, format!("λ_min = {min}"), &cfg));
        }
    }
    common::write_report(
        "fista_lambda",
        &serde_json::json!({
            "bench": "fista_lambda",
            "reference": "FISTA with the default config on the same columns",
            "default": {"lambda_per_std": default.lambda_per_std, "lambda_min": default.lambda_min},
            "decisions_per_cell": trials,
            "repetitions": reps,
            "rows": rows,
            "environment": common::environment(),
        }),
        &md,
    );
}
