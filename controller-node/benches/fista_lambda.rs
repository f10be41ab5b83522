//! Benchmark: how FISTA's λ was chosen. For λ = `lambda_per_std` · σ√z over a range of
//! `lambda_per_std`, and for a range of `lambda_min` without noise, FISTA decodes the same
//! columns as FISTA with the default config (the reference); the report states FISTA's share of
//! exact entries, its agreement with BPDN and its decoding time, each as a ratio to the
//! reference's (absolute values beside them).
//!
//! `cargo bench --workspace --bench fista_lambda [-- --trials 60]`

mod common;

use fuzzylight_controller_node::recovery::FistaConfig;
use fuzzylight_controller_node::testing::{CaseResult, NOISES, ZS, evaluate};
use fuzzylight_proto::NoiseModel;

const SEED: u64 = 99;

/// The row of `r` against the reference `base` (default FISTA on the same columns).
fn row(
    md: &mut String,
    setting: String,
    z: u16,
    noise: &str,
    r: &CaseResult,
    base: &CaseResult,
) -> serde_json::Value {
    let exact = r.fista.exact() / base.fista.exact();
    let agree = r.agree() / base.agree();
    let time = r.fista.seconds / base.fista.seconds;
    *md += &format!(
        "| {setting} | {z} | {noise} | {exact:.3} ({:.4}) | {:.3} | {agree:.3} ({:.4}) | {time:.2} | {} |\n",
        r.fista.exact(),
        r.fista.phase(),
        r.agree(),
        r.fista.unconverged,
    );
    serde_json::json!({
        "setting": setting,
        "z": z,
        "noise": noise,
        "exact_to_default": exact,
        "bpdn_agreement_to_default": agree,
        "time_to_default": time,
        "exact": r.fista.exact(),
        "phase": r.fista.phase(),
        "bpdn_agreement": r.agree(),
        "bpdn_phase_agreement": r.agree_phase(),
        "unconverged": r.fista.unconverged,
    })
}

fn main() {
    if common::listed("fista_lambda") {
        return;
    }
    let trials: usize = common::arg("--trials").unwrap_or(60);
    let default = FistaConfig::default();
    let mut md = format!(
        "# FISTA's λ relative to the default config on the same columns\n\n\
         {trials} decisions per cell. exact = share of X_defuzi entries equal to X, agree = \
         share of entries equal to BPDN's, time = FISTA's decoding time; each as a ratio to \
         FISTA with the default config (lambda_per_std = {}, lambda_min = {}), its own value in \
         brackets; phase = share of right phase decisions; unconv = columns at the iteration \
         limit.\n\n\
         | setting | z | noise | exact | phase | agree | time | unconv |\n\
         | --- | ---: | --- | ---: | ---: | ---: | ---: | ---: |\n",
        default.lambda_per_std, default.lambda_min
    );
    let mut rows = Vec::new();
    for z in ZS {
        for (name, noise) in &NOISES[1..] {
            let base = evaluate(z, *noise, trials, SEED, &default);
            for per in [0.25, 0.5, 0.75, 0.9, 1.0, 1.1, 1.25, 1.5, 2.0] {
                let cfg = FistaConfig {
                    lambda_per_std: per,
                    ..default.clone()
                };
                let r = evaluate(z, *noise, trials, SEED, &cfg);
                rows.push(row(&mut md, format!("λ/σ√z = {per}"), z, name, &r, &base));
            }
        }
    }
    for z in [4u16, 6, 8] {
        let base = evaluate(z, NoiseModel::None, trials, SEED, &default);
        for min in [0.001, 0.003, 0.01, 0.03, 0.1] {
            let cfg = FistaConfig {
                lambda_min: min,
                ..default.clone()
            };
            let r = evaluate(z, NoiseModel::None, trials, SEED, &cfg);
            rows.push(row(&mut md, format!("λ_min = {min}"), z, "none", &r, &base));
        }
    }
    common::write_report(
        "fista_lambda",
        &serde_json::json!({
            "bench": "fista_lambda",
            "reference": "FISTA with the default config on the same columns",
            "default": {"lambda_per_std": default.lambda_per_std, "lambda_min": default.lambda_min},
            "decisions_per_cell": trials,
            "rows": rows,
            "environment": common::environment(),
        }),
        &md,
    );
}
