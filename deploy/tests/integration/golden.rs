//! Golden values recorded at a1d7df2, before the redesign of issue 13 ("one home per concept"),
//! by `deploy/tests/golden/record.sh`: the four baselines on the five benchmark datasets, the
//! shipped checkpoint on City1 clean and under Gaussian s = 1, and the main job's in-process
//! table. Every later tree must reproduce them to the bit: log ATT, engine ATT, decisions,
//! throughput, vehicles, clearance violations and the state hash. The distributed run of the
//! main job is checked against the same file by `tests/tests/e2e.rs`.
//!
//! Issue 16 made the fused decoder (queue prior, 8 measurements) FuzzyLight's default: the
//! `city1/fuzzylight/*` cells and the main job were re-recorded under it, and the
//! `*/single-shot` cells run the decoder of before (`--fuse 1 --queue-prior off`) against the
//! values recorded at a1d7df2.
//!
//! Each cell runs the built `fuzzylight` binary, so the whole CLI path is covered.

use std::path::{Path, PathBuf};

use fuzzylight_sim_world::data;
use serde_json::Value;

use crate::util::{fuzzylight, run};

const GOLDEN: &str = include_str!("../golden/golden.json");

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A golden argument with `{datasets}/REL` resolved through the one home of the data paths
/// (`.json` or `.json.gz`, whichever the datasets directory holds).
fn resolve(arg: &str) -> String {
    match arg.strip_prefix("{datasets}/") {
        Some(rel) => data::dataset_file(rel).display().to_string(),
        None => arg.to_owned(),
    }
}

#[test]
fn every_golden_cell_is_reproduced_exactly() {
    let cells: Vec<Value> = serde_json::from_str(GOLDEN).expect("golden.json");
    let mut failures = Vec::new();
    let mut checked = 0;
    // The FuzzyLight cells run twice: on the default plain-Rust actor and on candle (the
    // single-shot cells were recorded on candle; both paths give the same greens).
    let runs = cells
        .iter()
        .filter(|c| c["command"] == "bench")
        .flat_map(|c| {
            let fuzzy = c["args"]
                .as_array()
                .unwrap()
                .iter()
                .any(|a| a == "fuzzylight");
            let plain = fuzzy.then_some((c, Some("candle")));
            std::iter::once((c, None)).chain(plain)
        });
    for (cell, inference) in runs {
        let name = match inference {
            Some(i) => format!("{} (--inference {i})", cell["name"].as_str().unwrap()),
            None => cell["name"].as_str().unwrap().to_owned(),
        };
        let mut args: Vec<String> = cell["args"]
            .as_array()
            .unwrap()
            .iter()
            .map(|a| resolve(a.as_str().unwrap()))
            .collect();
        if let Some(i) = inference {
            args.extend(["--inference".to_owned(), i.to_owned()]);
        }
        for path in args
            .iter()
            .filter(|a| a.ends_with(".gz") || a.ends_with(".json"))
        {
            // The golden cells never skip: the data is in the repository.
            assert!(Path::new(path).is_file(), "{name}: {path} is missing");
        }
        let out = run(fuzzylight()
            .current_dir(workspace())
            .arg("bench")
            .args(&args)
            .arg("--json"));
        assert!(
            out.status.success(),
            "{name}: fuzzylight bench {args:?} failed:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let got: Value = serde_json::from_slice(&out.stdout).expect("bench --json output");
        for key in [
            "log_att",
            "engine_att",
            "decisions",
            "throughput",
            "vehicles",
            "clearance_violations",
            "state_hash",
        ] {
            if got[key] != cell[key] {
                failures.push(format!("{name}: {key} {} (golden {})", got[key], cell[key]));
            }
        }
        checked += 1;
    }
    assert_eq!(
        checked,
        26 + 4,
        "golden bench cells (and the four FuzzyLight ones on candle)"
    );
    assert!(
        failures.is_empty(),
        "golden values changed:\n{}",
        failures.join("\n")
    );
}
