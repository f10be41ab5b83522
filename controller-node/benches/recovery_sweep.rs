//! Benchmark: the recovery sweep over z and noise, with many decisions per cell. Each decision's
//! y is decoded by BPDN, FISTA and least squares (the reference) on the same columns; the report
//! states each compressed-sensing decoder relative to least squares: its share of exact entries
//! of X_defuzi, its share of right phase decisions, and its decoding time, all as ratios to
//! least squares' (absolute shares beside them), and FISTA's agreement with BPDN.
//!
//! The sweep runs `--reps` times on the same columns (the same scores each time, checked);
//! times are the medians over the repetitions.
//!
//! `cargo bench --workspace --bench recovery_sweep [-- --trials 300 --reps 3]`

mod common;

use fuzzylight_controller_node::recovery::FistaConfig;
use fuzzylight_controller_node::testing::{M, N, NOISES, Score, ZS};

fn main() {
    if common::listed("recovery_sweep") {
        return;
    }
    let trials: usize = common::arg("--trials").unwrap_or(300);
    let reps: usize = common::arg("--reps").unwrap_or(3);
    let mut md = format!(
        "# Recovery sweep: BPDN and FISTA relative to least squares on the same columns\n\n\
         {trials} decisions per cell (n = {N} lanes, m = {M} cells, queues q_l ~ U{{0..=8}} from \
         the stop line), {reps} repetitions. exact = share of X_defuzi entries equal to X, \
         phase = share of decisions equal to the rule on the true X, time = decoding time (the \
         median over the repetitions); each as a ratio to least squares' (LS), its own value in \
         brackets. agree = FISTA vs BPDN (entries / \
         phases); fb = BPDN columns that fell back to FISTA; unconv = FISTA columns at the \
         iteration limit.\n\n\
         | z | noise | BPDN exact | BPDN phase | BPDN time | FISTA exact | FISTA phase | FISTA time | LS exact | LS phase | agree | agree phase | fb | unconv |\n\
         | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n"
    );
    let mut rows = Vec::new();
    for z in ZS {
        for (name, noise) in NOISES {
            let (r, [bpdn_t, fista_t, ls_t]) =
                common::evaluate_timed(reps, z, noise, trials, 17, &FistaConfig::default());
            let ls = r.ls;
            let ratios = |s: &Score, t: &common::Samples| {
                (
                    s.exact() / ls.exact(),
                    s.phase() / ls.phase(),
                    t.ratio_to(&ls_t),
                )
            };
            let (be, bp, bt) = ratios(&r.bpdn, &bpdn_t);
            let (fe, fp, ft) = ratios(&r.fista, &fista_t);
            md += &format!(
                "| {z} | {name} | {be:.3} ({:.4}) | {bp:.3} ({:.3}) | {bt:.1} | {fe:.3} ({:.4}) | {fp:.3} ({:.3}) | {ft:.2} | {:.4} | {:.3} | {:.4} | {:.3} | {} | {} |\n",
                r.bpdn.exact(),
                r.bpdn.phase(),
                r.fista.exact(),
                r.fista.phase(),
                ls.exact(),
                ls.phase(),
                r.agree(),
                r.agree_phase(),
                r.bpdn.fallbacks,
                r.fista.unconverged,
            );
            rows.push(serde_json::json!({
                "z": z,
                "noise": name,
                "bpdn": {
                    "exact_to_least_squares": be,
                    "phase_to_least_squares": bp,
                    "time_to_least_squares": bt,
                    "exact": r.bpdn.exact(),
                    "phase": r.bpdn.phase(),
                    "fallbacks": r.bpdn.fallbacks,
                    "seconds_per_decision": bpdn_t.seconds_per_call,
                },
                "fista": {
                    "exact_to_least_squares": fe,
                    "phase_to_least_squares": fp,
                    "time_to_least_squares": ft,
                    "exact": r.fista.exact(),
                    "phase": r.fista.phase(),
                    "unconverged": r.fista.unconverged,
                    "seconds_per_decision": fista_t.seconds_per_call,
                },
                "least_squares": {
                    "exact": ls.exact(),
                    "phase": ls.phase(),
                    "seconds_per_decision": ls_t.seconds_per_call,
                },
                "fista_bpdn_agreement": {"entries": r.agree(), "phases": r.agree_phase()},
            }));
        }
    }
    common::write_report(
        "recovery_sweep",
        &serde_json::json!({
            "bench": "recovery_sweep",
            "reference": "least squares on the same columns",
            "decisions_per_cell": trials,
            "repetitions": reps,
            "rows": rows,
            "environment": common::environment(),
        }),
        &md,
    );
}
