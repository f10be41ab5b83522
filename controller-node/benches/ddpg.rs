//! Benchmark: the DDPG agent's inference and training, relative to one `act` (the actor on one
//! state, the reference): `act_batch` of 16 states per call and per state, a training batch's
//! forward pass (`act_batch` of the default batch of 20), a training pass (200 update steps),
//! and one update step relative to the forward pass of its batch. Interleaved repetitions; the report states the
//! ratios of the medians (absolute times beside them).
//!
//! `cargo bench --workspace --bench ddpg [-- --reps 5]`

mod common;

use fuzzylight_controller_node::duration::{
    Agent, DdpgConfig, benchmark_phase_state, benchmark_states,
};
use fuzzylight_controller_node::testing::{random_state, toy_transitions};

fn main() {
    if common::listed("ddpg") {
        return;
    }
    let reps: usize = common::arg("--reps").unwrap_or(5);
    let config = DdpgConfig::default();
    let updates = config.updates_per_pass;
    let batch = config.batch_size;
    let mut agent = Agent::new(config, 1).unwrap();
    for t in toy_transitions(2000, 1, |_, a| -(a - 0.8).powi(2)) {
        agent.store(t);
    }
    let one = random_state(3);
    // A training batch's states (the default batch of 20); the first 16 for `act_batch(16)`.
    let states: Vec<_> = (0..batch.max(16) as u64).map(random_state).collect();
    let phases: Vec<usize> = (0..states.len()).map(|i| i % 4).collect();
    let states = benchmark_states(&states, &phases);
    let ones: Vec<_> = (0..4).map(|p| benchmark_phase_state(&one, p)).collect();
    // Warm up every path once (allocations, caches), then time them round robin.
    agent.act(&ones[1], None);
    agent.act_batch(&states, None);
    agent.train_pass();
    let calls = [2000, 200, 200, 1];
    let mut i = 0;
    let samples = common::round_robin(reps, &calls, |k| match k {
        0 => {
            i += 1;
            std::hint::black_box(agent.act(&ones[i % 4], None));
        }
        1 => {
            std::hint::black_box(agent.act_batch(&states[..16], None));
        }
        2 => {
            std::hint::black_box(agent.act_batch(&states[..batch], None));
        }
        _ => {
            std::hint::black_box(agent.train_pass());
        }
    });
    let [act, batch16, batch_forward, pass] = &samples[..] else {
        unreachable!()
    };
    let update_vs_forward = pass.ratio_to(batch_forward) / updates as f64;
    // (case, time, ratio to `act`, the samples it comes from, note)
    let rows = [
        (
            "act",
            act.median(),
            1.0,
            act,
            "the reference: the actor on one state",
        ),
        (
            "act_batch(16)",
            batch16.median(),
            batch16.ratio_to(act),
            batch16,
            "16 states in one call",
        ),
        (
            "act_batch(16) per state",
            batch16.median() / 16.0,
            batch16.ratio_to(act) / 16.0,
            batch16,
            "below 1: batching pays",
        ),
        (
            "act_batch(batch)",
            batch_forward.median(),
            batch_forward.ratio_to(act),
            batch_forward,
            "the forward pass of a training batch",
        ),
        (
            "train_pass",
            pass.median(),
            pass.ratio_to(act),
            pass,
            "one pass of update steps on training batches",
        ),
    ];
    let mut md = format!(
        "# DDPG agent: inference and training, relative to one `act`\n\n\
         {reps} interleaved repetitions; the ratio of the medians; times are medians.\n\n\
         | case | ratio to `act` | time | spread | note |\n| --- | ---: | ---: | ---: | --- |\n"
    );
    let mut json_rows = Vec::new();
    for (name, seconds, ratio, s, note) in rows {
        md += &format!(
            "| {name} | {ratio:.3} | {} | {:.0} % | {note} |\n",
            common::duration(seconds),
            s.spread() * 100.0
        );
        json_rows.push(serde_json::json!({
            "case": name,
            "ratio_to_act": ratio,
            "median_seconds": seconds,
            "seconds_per_call": s.seconds_per_call,
        }));
    }
    md += &format!(
        "\nbatch = {batch} states, a training pass = {updates} update steps. One update step \
         (critic and actor, forward and backward, soft target update) costs \
         **{update_vs_forward:.2}×** the forward pass of its batch \
         (`train_pass` / {updates} / `act_batch(batch)`).\n"
    );
    common::write_report(
        "ddpg",
        &serde_json::json!({
            "bench": "ddpg",
            "reference": "act: the actor on one state",
            "repetitions": reps,
            "rows": json_rows,
            "update_step_to_batch_forward": update_vs_forward,
            "environment": common::environment(),
        }),
        &md,
    );
}
