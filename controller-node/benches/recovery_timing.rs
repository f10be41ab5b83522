//! Benchmark: the time of one recovery (a decision's 20 columns, after the per-epoch setup) by
//! BPDN (clarabel) and FISTA relative to least squares on the same columns (the reference), at
//! z = 8 and z = 20 under each noise model; and each method's per-epoch setup relative to least
//! squares' setup. Interleaved repetitions; the report states the ratios of the medians
//! (absolute times beside them).
//!
//! `cargo bench --workspace --bench recovery_timing [-- --reps 5 --decisions 50]`

mod common;

use fuzzylight_controller_node::recovery::{Method, Recovery};
use fuzzylight_controller_node::testing::{
    ID, M, NOISES, add_noise, config, matrix, measure, random_x,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const METHODS: [Method; 3] = [Method::LeastSquares, Method::Fista, Method::Bpdn];

fn main() {
    if common::listed("recovery_timing") {
        return;
    }
    let reps: usize = common::arg("--reps").unwrap_or(5);
    let decisions: usize = common::arg("--decisions").unwrap_or(50);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut md = format!(
        "# Recovery time relative to least squares on the same columns\n\n\
         {decisions} decisions (m = {M} columns each) per case, {reps} interleaved repetitions \
         of ~0.2 s per method; the ratio of the medians; times are medians per decision.\n\n\
         | z | noise | FISTA / LS | BPDN / LS | LS | FISTA | BPDN | setup FISTA / LS | setup BPDN / LS |\n\
         | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n"
    );
    let mut rows = Vec::new();
    for z in [8u16, 20] {
        for (name, noise) in NOISES {
            let a = matrix(z, 1);
            let inputs: Vec<Vec<f32>> = (0..decisions)
                .map(|_| {
                    let mut y = measure(&a, &random_x(&mut rng));
                    add_noise(&mut y, noise, &mut rng);
                    y
                })
                .collect();
            let mut recoveries: Vec<Recovery> = METHODS
                .iter()
                .map(|&m| Recovery::new(ID, &a, &config(m, noise)).unwrap())
                .collect();
            // A call: one pass over the inputs; as many calls per repetition as take ~0.2 s.
            let mut pass = |k: usize| {
                for y in &inputs {
                    std::hint::black_box(recoveries[k].recover_values(y).unwrap());
                }
            };
            let calls: Vec<u32> = (0..METHODS.len())
                .map(|k| common::calls_for(0.2, || pass(k)))
                .collect();
            let decode = common::round_robin(reps, &calls, pass);
            let setup_of = |k: usize| {
                std::hint::black_box(Recovery::new(ID, &a, &config(METHODS[k], noise)).unwrap());
            };
            let calls: Vec<u32> = (0..METHODS.len())
                .map(|k| common::calls_for(0.05, || setup_of(k)))
                .collect();
            let setup = common::round_robin(reps, &calls, setup_of);
            let per_decision = |k: usize| decode[k].median() / decisions as f64;
            let (fista, bpdn) = (
                decode[1].ratio_to(&decode[0]),
                decode[2].ratio_to(&decode[0]),
            );
            let (setup_fista, setup_bpdn) =
                (setup[1].ratio_to(&setup[0]), setup[2].ratio_to(&setup[0]));
            md += &format!(
                "| {z} | {name} | {fista:.2} | {bpdn:.1} | {} | {} | {} | {setup_fista:.2} | {setup_bpdn:.2} |\n",
                common::duration(per_decision(0)),
                common::duration(per_decision(1)),
                common::duration(per_decision(2)),
            );
            rows.push(serde_json::json!({
                "z": z,
                "noise": name,
                "fista_to_least_squares": fista,
                "bpdn_to_least_squares": bpdn,
                "setup_fista_to_least_squares": setup_fista,
                "setup_bpdn_to_least_squares": setup_bpdn,
                "median_seconds_per_decision": {
                    "least_squares": per_decision(0),
                    "fista": per_decision(1),
                    "bpdn": per_decision(2),
                },
                "spread": {
                    "least_squares": decode[0].spread(),
                    "fista": decode[1].spread(),
                    "bpdn": decode[2].spread(),
                },
            }));
        }
    }
    common::write_report(
        "recovery_timing",
        &serde_json::json!({
            "bench": "recovery_timing",
            "reference": "least squares on the same columns",
            "decisions": decisions,
            "columns_per_decision": M,
            "repetitions": reps,
            "rows": rows,
            "environment": common::environment(),
        }),
        &md,
    );
}
