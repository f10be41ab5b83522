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
