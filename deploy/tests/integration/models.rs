//! The shipped City2 checkpoint (`deploy/models/city2-gaussian1`, `fuzzylight train --scenario
//! city2 --rounds 20 --noise gaussian:1.0 --seed 0`): on City2 FuzzyLight is ahead of
//! MaxPressure and of every other baseline, clean and under Gaussian s = 1 (issue 14).

use crate::util::{fuzzylight, run_ok};

const MODEL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/models/city2-gaussian1");

fn log_att(controller: &str, noise: &str, model: Option<&str>) -> f64 {
    let mut cmd = fuzzylight();
    cmd.args(["bench", "--scenario", "city2", "--json"]).args([
        "--controller",
        controller,
        "--noise",
        noise,
    ]);
    if let Some(m) = model {
        cmd.args(["--model", m]);
    }
    let out = run_ok(&mut cmd);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["clearance_violations"], 0, "{controller} {noise}: {v}");
    v["log_att"].as_f64().unwrap()
}

#[test]
fn the_city2_checkpoint_is_ahead_of_every_baseline_on_city2_clean_and_noisy() {
    for noise in ["none", "gaussian:1.0"] {
        let fuzzy = log_att("fuzzylight", noise, Some(MODEL));
        for baseline in ["fixed-time", "max-pressure", "efficient-mp", "advanced-mp"] {
            let b = log_att(baseline, noise, None);
            assert!(
                fuzzy < b,
                "{noise}: FuzzyLight {fuzzy:.2} is not ahead of {baseline} {b:.2}"
            );
        }
    }
}

/// Every shipped checkpoint with a provenance (`deploy/models/<dataset>-<method>-gaussian1/`,
/// exported by `fuzzylight paper`): `bench --controller METHOD` on its dataset, without
/// `--model`, picks it (the JSON's `model` names it) and reproduces both evaluation log-ATTs
/// its `meta.json` records exactly, noise-free and under the training noise with its seed,
/// with the decoder it records (column method, queue prior, fusion) — on the inference path it
/// records and on the other one — and, where it records them, the single-shot decoder's two
/// (`--fuse 1 --queue-prior off`).
#[test]
fn each_dataset_checkpoint_is_picked_by_bench_and_reproduces_its_recorded_numbers() {
    use fuzzylight_sim_world::data::{self, Dataset};
    let models = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    let mut checked = 0;
    for entry in std::fs::read_dir(&models).unwrap() {
        let dir = entry.unwrap().path();
        let meta: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.join("meta.json")).unwrap()).unwrap();
        let Some(p) = meta.get("provenance") else {
            continue;
        };
        let name = dir.file_name().unwrap().to_string_lossy().into_owned();
        let method = p["method"].as_str().unwrap();
        assert_eq!(
            name,
            format!("{}-{method}-gaussian1", p["dataset"].as_str().unwrap()),
            "{name}: the folder is named after the dataset and method it records"
        );
        let dataset = Dataset::ALL
            .into_iter()
            .find(|d| d.name().to_lowercase() == p["dataset"].as_str().unwrap())
            .unwrap_or_else(|| panic!("{name}: unknown dataset {}", p["dataset"]));
        let (Some(roadnet), Some(flow)) = (
            data::require(dataset.roadnet(), "dataset roadnet"),
            data::require(dataset.flow(), "dataset flow"),
        ) else {
            continue;
        };
        let f = &p["fuse"];
        let recorded_decoder: Vec<String> = [
            "--queue-prior",
            if p["queue_prior"] == true {
                "on"
            } else {
                "off"
            },
            "--fuse",
            &f["steps"].to_string(),
            "--fuse-decay",
            &f["decay"].to_string(),
            "--fuse-change-test",
            &f["change_test"].to_string(),
            "--fuse-min-snr",
            &f["change_test_min_snr"].to_string(),
        ]
        .map(str::to_owned)
        .to_vec();
        let single_shot: Vec<String> = ["--queue-prior", "off", "--fuse", "1"]
            .map(str::to_owned)
            .to_vec();
        let recorded_inference = p["inference"].as_str().unwrap();
        let other_inference = if recorded_inference == "plain" {
            "candle"
        } else {
            "plain"
        };
        let mut runs = Vec::new();
        for (noise, key, single) in [
            ("none".to_owned(), "eval_log_att_noise_free", "noise_free"),
            (
                p["noise"].as_str().unwrap().to_owned(),
                "eval_log_att_noisy",
                "noisy",
            ),
        ] {
            // The recorded inference path, and the other one: the same greens, so the same
            // log-ATT to the last digit.
            for inference in [recorded_inference, other_inference] {
                runs.push((
                    noise.clone(),
                    &recorded_decoder,
                    inference,
                    p[key].as_f64(),
                    key,
                ));
            }
            let single_shot_att = p["single_shot"].get(single).and_then(|v| v.as_f64());
            if single_shot_att.is_some() {
                runs.push((
                    noise.clone(),
                    &single_shot,
                    recorded_inference,
                    single_shot_att,
                    single,
                ));
            }
        }
        for (noise, decoder, inference, want, key) in runs {
            let out = run_ok(
                fuzzylight()
                    .args(["bench", "--json", "--controller", method])
                    .arg("--roadnet")
                    .arg(&roadnet)
                    .arg("--flow")
                    .arg(&flow)
                    .args(["--noise", &noise])
                    .args(["--noise-seed", &p["noise_seed"].to_string()])
                    .args(["--seed", &p["seed"].to_string()])
                    .args(["--recovery", p["decoder"].as_str().unwrap()])
                    .args(decoder)
                    .args(["--inference", inference]),
            );
            let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
            assert_eq!(v["model"]["source"], "shipped", "{name} {noise}: {v}");
            assert_eq!(v["model"]["name"], name.as_str(), "{name} {noise}");
            assert_eq!(v["model"]["inference"], inference, "{name} {noise}");
            assert_eq!(
                v["log_att"].as_f64(),
                want,
                "{name} under {noise}, {decoder:?}, {inference} inference: bench does not \
                 reproduce the recorded {key}"
            );
            assert_eq!(v["clearance_violations"], 0, "{name} {noise}");
        }
        checked += 1;
    }
    assert!(checked > 0, "no dataset checkpoint with a provenance ships");
}

/// A method with no shipped checkpoint for the dataset gets an untrained agent, and the JSON
/// says so (never another method's checkpoint).
#[test]
fn bench_says_when_no_checkpoint_of_the_method_ships_for_the_dataset() {
    use fuzzylight_sim_world::data::{self, Dataset};
    let (Some(roadnet), Some(flow)) = (
        data::require(Dataset::JiNan1.roadnet(), "dataset roadnet"),
        data::require(Dataset::JiNan1.flow(), "dataset flow"),
    ) else {
        return;
    };
    let out = run_ok(
        fuzzylight()
            .args(["bench", "--json", "--controller", "fuzzylight-no-attention"])
            .args(["--steps", "60"])
            .arg("--roadnet")
            .arg(&roadnet)
            .arg("--flow")
            .arg(&flow),
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["model"]["source"], "untrained", "{v}");
    assert!(
        v["model"]["note"]
            .as_str()
            .unwrap()
            .contains("no shipped checkpoint of fuzzylight-no-attention"),
        "{v}"
    );
    // A baseline has no model at all.
    let out = run_ok(
        fuzzylight()
            .args([
                "bench",
                "--json",
                "--controller",
                "max-pressure",
                "--steps",
                "60",
            ])
            .arg("--roadnet")
            .arg(&roadnet)
            .arg("--flow")
            .arg(&flow),
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["model"].is_null(), "{v}");
}

/// Issue 15's bar, on the shipped checkpoints (`bench --controller M` without `--model`, as a
/// user runs them): on every benchmark dataset the better of `fuzzylight` and
/// `fuzzylight-plus` is ahead of every baseline noise-free and under Gaussian s = 1, beats the
/// paper's noisy FuzzyLight cell on all five and its noise-free cell on at least four.
#[test]
fn on_every_benchmark_dataset_a_shipped_fuzzylight_is_ahead_of_every_baseline_and_of_the_paper() {
    use fuzzylight_deploy::paper::PaperDataset;
    use fuzzylight_sim_world::data::{self, Dataset};
    let mut clean_beats_paper = Vec::new();
    for dataset in Dataset::ALL {
        let (Some(roadnet), Some(flow)) = (
            data::require(dataset.roadnet(), "dataset roadnet"),
            data::require(dataset.flow(), "dataset flow"),
        ) else {
            continue;
        };
        let att = |controller: &str, noise: &str| {
            let out = run_ok(
                fuzzylight()
                    .args(["bench", "--json", "--controller", controller])
                    .arg("--roadnet")
                    .arg(&roadnet)
                    .arg("--flow")
                    .arg(&flow)
                    .args(["--noise", noise, "--noise-seed", "0", "--seed", "0"]),
            );
            let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
            if controller.starts_with("fuzzylight") {
                assert_eq!(v["model"]["source"], "shipped", "{controller}: {v}");
            }
            assert_eq!(v["clearance_violations"], 0, "{controller} {noise}: {v}");
            v["log_att"].as_f64().unwrap()
        };
        let (paper_clean, paper_noisy) = PaperDataset::Benchmark(dataset)
            .paper_fuzzylight()
            .expect("the paper has a FuzzyLight cell for every benchmark dataset");
        for (noise, paper) in [("none", paper_clean), ("gaussian:1", paper_noisy)] {
            let best = att("fuzzylight", noise).min(att("fuzzylight-plus", noise));
            for baseline in ["fixed-time", "max-pressure", "efficient-mp", "advanced-mp"] {
                let b = att(baseline, noise);
                assert!(
                    best < b,
                    "{} {noise}: the best shipped FuzzyLight {best:.2} is not ahead of {baseline} {b:.2}",
                    dataset.name()
                );
            }
            if noise == "none" {
                clean_beats_paper.push((dataset.name(), best, paper, best < paper));
            } else {
                assert!(
                    best < paper,
                    "{} under {noise}: the best shipped FuzzyLight {best:.2} does not beat the paper's {paper:.2}",
                    dataset.name()
                );
            }
        }
    }
    if clean_beats_paper.len() < Dataset::ALL.len() {
        return; // a dataset is missing (outside CI; `data::require` fails under CI=true)
    }
    let beaten = clean_beats_paper.iter().filter(|c| c.3).count();
    assert!(
        beaten >= 4,
        "noise-free, the paper's FuzzyLight cell is beaten on {beaten} datasets only: {clean_beats_paper:?}"
    );
}

/// `bench --queue-prior on|off` on the single-shot decoder (`--fuse 1`): the queue-structure
/// refinement of the recovered X makes JiNan1's shipped FuzzyLight-Plus lose less to noise
/// (measured 257.32 → 251.50 under Gaussian s = 1) and changes nothing without noise.
#[test]
fn the_queue_prior_makes_the_shipped_checkpoint_lose_less_to_noise() {
    use fuzzylight_sim_world::data::{self, Dataset};
    let (Some(roadnet), Some(flow)) = (
        data::require(Dataset::JiNan1.roadnet(), "dataset roadnet"),
        data::require(Dataset::JiNan1.flow(), "dataset flow"),
    ) else {
        return;
    };
    let att = |noise: &str, prior: bool| {
        let mut cmd = fuzzylight();
        cmd.args(["bench", "--json", "--controller", "fuzzylight-plus"])
            .arg("--roadnet")
            .arg(&roadnet)
            .arg("--flow")
            .arg(&flow)
            .args(["--noise", noise, "--fuse", "1"])
            .args(["--queue-prior", if prior { "on" } else { "off" }]);
        let v: serde_json::Value = serde_json::from_slice(&run_ok(&mut cmd).stdout).unwrap();
        v["log_att"].as_f64().unwrap()
    };
    assert_eq!(att("none", true), att("none", false));
    let (with, without) = (att("gaussian:1", true), att("gaussian:1", false));
    assert!(
        with < without - 2.0,
        "with the prior {with:.2}, without {without:.2}"
    );
}
