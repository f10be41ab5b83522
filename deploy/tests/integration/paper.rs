//! `fuzzylight paper` end to end on a small protocol (City1, 600 steps, 2 rounds, sweeps on):
//! every file, cells that are the numbers of the commands behind them, and `--resume`.

use super::util::{fuzzylight, run_ok, temp_dir, text};

fn paper(out: &std::path::Path, extra: &[&str]) -> String {
    let mut cmd = fuzzylight();
    cmd.args([
        "paper",
        "--rounds",
        "2",
        "--datasets",
        "city1",
        "--methods",
        "max-pressure,fuzzylight,fuzzylight-phase",
        "--sweeps",
        "all",
        "--steps",
        "600",
        "--jobs",
        "2",
        "--out",
    ])
    .arg(out)
    .args(extra);
    let o = run_ok(&mut cmd);
    text(&o.stdout) + &text(&o.stderr)
}

#[test]
fn paper_writes_tables_results_and_charts_and_resume_reruns_nothing() {
    let out = temp_dir("paper");
    let first = paper(&out, &[]);
    assert!(first.contains("0 reused"), "{first}");
    for f in [
        "tables.md",
        "results.json",
        "table1_noise_free.png",
        "table2_gaussian1.png",
        "sweep_city1.png",
        "runs/city1/fuzzylight/training_curve.png",
        "runs/city1/fuzzylight/round-2/meta.json",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let results: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    let cells = results.as_array().unwrap();
    // 3 methods × 2 tables, then 11 sweep scales.
    assert_eq!(cells.len(), 3 * 2 + 11, "{results:#}");
    let cell = |table: &str, method: &str| {
        cells
            .iter()
            .find(|c| c["table"] == table && c["method"] == method)
            .unwrap_or_else(|| panic!("no {table} {method}"))
    };
    for key in [
        "dataset",
        "method",
        "noise",
        "scale",
        "rounds",
        "log_att_mean",
        "log_att_std",
        "engine_att_mean",
        "throughput_mean",
        "paper",
    ] {
        assert!(cell("table1", "fuzzylight").get(key).is_some(), "{key}");
    }
    let mp = cell("table2", "max-pressure");
    assert_eq!(mp["log_att_std"], 0.0, "a deterministic baseline");
    assert_eq!(
        (mp["noise"].as_str(), mp["scale"].as_f64()),
        (Some("gaussian"), Some(1.0))
    );
    // A cell is the number of its command: MaxPressure noisy is `bench` under gaussian:1.0.
    let bench = run_ok(fuzzylight().args([
        "bench",
        "--scenario",
        "city1",
        "--controller",
        "max-pressure",
        "--noise",
        "gaussian:1.0",
        "--steps",
        "600",
        "--json",
    ]));
    let b: serde_json::Value = serde_json::from_slice(&bench.stdout).unwrap();
    assert_eq!(mp["log_att_mean"], b["log_att"]);
    // FuzzyLight's noisy cell is the mean over its 2 rounds' noisy evaluations, and the sweep
    // at Gaussian s = 1 evaluates the kept checkpoints again: the same numbers.
    let fl = cell("table2", "fuzzylight");
    assert_eq!(fl["rounds"], 2);
    let sweep = cells
        .iter()
        .find(|c| c["table"] == "sweep" && c["noise"] == "gaussian" && c["scale"] == 1.0)
        .unwrap();
    assert_eq!(fl["log_att_mean"], sweep["log_att_mean"]);
    let tables = std::fs::read_to_string(out.join("tables.md")).unwrap();
    for needle in [
        "## Table 1: noise-free",
        "## Table 2",
        "| fuzzylight |",
        "## Sweep",
    ] {
        assert!(tables.contains(needle), "{needle} not in {tables}");
    }
    let again = paper(&out, &["--resume"]);
    assert!(again.contains("(0 jobs run,"), "{again}");
    let results_again = std::fs::read_to_string(out.join("results.json")).unwrap();
    assert_eq!(
        serde_json::from_str::<serde_json::Value>(&results_again).unwrap(),
        results
    );
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn paper_names_an_unknown_dataset_and_exits_2() {
    let out = temp_dir("paper-bad");
    let o = fuzzylight()
        .args(["paper", "--datasets", "jinan1,atlantis", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let e = text(&o.stderr);
    assert!(e.contains("atlantis") && e.contains("hangzhou2"), "{e}");
}
