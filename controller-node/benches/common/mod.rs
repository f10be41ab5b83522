//! What the controller's benchmarks share: their arguments, timing over repetitions, and the
//! report.
//!
//! A benchmark states each measurement as a ratio to a reference run in the same process, made
//! on the same inputs and interleaved with it, so that a loaded or a faster machine moves both
//! alike; it prints absolute times only beside the ratios, and never checks a time against a
//! limit. The report is `<name>.json` and `<name>.md` in `$FUZZYLIGHT_BENCH_REPORTS`, by
//! default `bench-reports/` in the target directory the benchmark was built in.

#![allow(dead_code)] // each benchmark uses a part

use std::path::PathBuf;
use std::str::FromStr;
use std::time::Instant;

use fuzzylight_controller_node::recovery::FistaConfig;
use fuzzylight_controller_node::testing::{CaseResult, evaluate};
use fuzzylight_proto::NoiseModel;

/// The value after `--name` on the command line (`cargo bench --bench B -- --name value`).
pub fn arg<T: FromStr>(name: &str) -> Option<T>
where
    T::Err: std::fmt::Debug,
{
    let args: Vec<String> = std::env::args().collect();
    let value = args.iter().position(|a| a == name).map(|i| {
        args.get(i + 1)
            .unwrap_or_else(|| panic!("{name} needs a value"))
    })?;
    Some(
        value
            .parse()
            .unwrap_or_else(|e| panic!("{name} {value}: {e:?}")),
    )
}

/// True (after printing the listing) when a test runner asks for the benchmark's tests
/// (`--list`, as `cargo test --benches -- --list` and nextest do): there are none to run.
pub fn listed(name: &str) -> bool {
    let list = std::env::args().any(|a| a == "--list");
    if list {
        println!("{name}: bench");
    }
    list
}

/// Times `calls[k]` calls of `run(k)` for every case `k`, `reps` times round robin (case 0,
/// case 1, ..., case 0, ...), so that load from other processes falls on every case alike.
/// Returns, per case, the seconds per call of each repetition.
pub fn round_robin(reps: usize, calls: &[u32], mut run: impl FnMut(usize)) -> Vec<Samples> {
    let mut samples = vec![Samples::default(); calls.len()];
    for _ in 0..reps {
        for (k, &n) in calls.iter().enumerate() {
            let started = Instant::now();
            for _ in 0..n {
                run(k);
            }
            samples[k]
                .seconds_per_call
                .push(started.elapsed().as_secs_f64() / f64::from(n));
        }
    }
    samples
}

/// How many calls of `run` take about `target_seconds` (at least one), from one call timed
/// after a warm-up call; so that each repetition is long enough to be measured on a busy
/// machine.
pub fn calls_for(target_seconds: f64, mut run: impl FnMut()) -> u32 {
    run();
    let started = Instant::now();
    run();
    let once = started.elapsed().as_secs_f64().max(1e-9);
    (target_seconds / once).clamp(1.0, 1e7) as u32
}

/// The repetitions of one case: seconds per call, one value a repetition.
#[derive(Debug, Clone, Default)]
pub struct Samples {
    /// One mean time per call for each repetition.
    pub seconds_per_call: Vec<f64>,
}

impl Samples {
    /// The median over the repetitions.
    pub fn median(&self) -> f64 {
        let mut v = self.seconds_per_call.clone();
        v.sort_by(f64::total_cmp);
        let n = v.len();
        if n % 2 == 1 {
            v[n / 2]
        } else {
            (v[n / 2 - 1] + v[n / 2]) / 2.0
        }
    }

    /// The ratio of this case's median to the reference's.
    pub fn ratio_to(&self, reference: &Samples) -> f64 {
        self.median() / reference.median()
    }

    /// (largest − smallest) / median: how much the repetitions disagree.
    pub fn spread(&self) -> f64 {
        let max = self
            .seconds_per_call
            .iter()
            .copied()
            .fold(f64::MIN, f64::max);
        let min = self
            .seconds_per_call
            .iter()
            .copied()
            .fold(f64::MAX, f64::min);
        (max - min) / self.median()
    }
}

/// `seconds` in µs, ms or s, whichever reads best.
pub fn duration(seconds: f64) -> String {
    if seconds < 1e-3 {
        format!("{:.1} µs", seconds * 1e6)
    } else if seconds < 1.0 {
        format!("{:.2} ms", seconds * 1e3)
    } else {
        format!("{seconds:.2} s")
    }
}

/// [`evaluate`] `reps` times on the same columns: the scores (the same each time, checked) and,
/// for BPDN, FISTA and least squares, the decoding time per decision of each repetition.
pub fn evaluate_timed(
    reps: usize,
    z: u16,
    noise: NoiseModel,
    trials: usize,
    seed: u64,
    fista: &FistaConfig,
) -> (CaseResult, [Samples; 3]) {
    let mut times: [Samples; 3] = Default::default();
    let mut first: Option<CaseResult> = None;
    for _ in 0..reps.max(1) {
        let r = evaluate(z, noise, trials, seed, fista);
        for (t, s) in times.iter_mut().zip([r.bpdn, r.fista, r.ls]) {
            t.seconds_per_call.push(s.seconds / trials as f64);
        }
        match &first {
            None => first = Some(r),
            Some(f) => assert_eq!(
                (
                    f.bpdn.exact_entries,
                    f.fista.exact_entries,
                    f.ls.exact_entries,
                    f.agree_entries
                ),
                (
                    r.bpdn.exact_entries,
                    r.fista.exact_entries,
                    r.ls.exact_entries,
                    r.agree_entries
                ),
                "z = {z}: a repetition on the same columns scored differently"
            ),
        }
    }
    (first.unwrap(), times)
}

/// Where the reports go: `$FUZZYLIGHT_BENCH_REPORTS`, else `bench-reports/` in the target
/// directory of this executable (`<target>/release/deps/<bench>-<hash>`).
pub fn reports_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("FUZZYLIGHT_BENCH_REPORTS") {
        return PathBuf::from(dir);
    }
    let exe = std::env::current_exe().expect("the benchmark's path");
    match exe.ancestors().nth(3) {
        Some(target) => target.join("bench-reports"),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/bench-reports"),
    }
}

/// Writes `<name>.json` and `<name>.md` into [`reports_dir`], prints the markdown and the
/// paths, and returns the JSON's path.
pub fn write_report(name: &str, json: &serde_json::Value, markdown: &str) -> PathBuf {
    let dir = reports_dir();
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    let json_path = dir.join(format!("{name}.json"));
    let md_path = dir.join(format!("{name}.md"));
    let text = serde_json::to_string_pretty(json).unwrap();
    std::fs::write(&json_path, text + "\n")
        .unwrap_or_else(|e| panic!("{}: {e}", json_path.display()));
    std::fs::write(&md_path, markdown).unwrap_or_else(|e| panic!("{}: {e}", md_path.display()));
    println!("{markdown}");
    println!("report: {} and {}", json_path.display(), md_path.display());
    json_path
}

/// The machine and build the numbers come from, for the report.
pub fn environment() -> serde_json::Value {
    serde_json::json!({
        "profile": if cfg!(debug_assertions) { "debug" } else { "release" },
        "available_parallelism": std::thread::available_parallelism().map_or(0, |n| n.get()),
        "RAYON_NUM_THREADS": std::env::var("RAYON_NUM_THREADS").ok(),
    })
}
