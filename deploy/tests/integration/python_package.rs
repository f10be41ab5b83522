//! The Python package (`python/`, module `fuzzylight`): its pytest suite (python/tests: the
//! CityFlow-API scripts reproducing JiNan1's MaxPressure numbers and the conformance trace,
//! snapshot/reset/archive round trips, the viewer replay against CityFlow's, the PettingZoo
//! and Gymnasium checks, the API's semantics), run by the interpreter `FUZZYLIGHT_PYTHON`
//! with the package installed (`pip install ./python`; `.ci/run` installs it from this
//! checkout just before the tests). Without that interpreter or the package the test prints
//! `SKIPPED:`; under `CI=true` it fails instead.

use std::path::PathBuf;
use std::process::Command;

use fuzzylight_sim_world::data::in_ci;

fn python_with_package() -> Option<PathBuf> {
    let need = "a Python with the package installed (pip install ./python, and pytest, \
                gymnasium, pettingzoo: .ci/run installs them)";
    let Some(python) = std::env::var_os("FUZZYLIGHT_PYTHON").map(PathBuf::from) else {
        assert!(!in_ci(), "CI=true: FUZZYLIGHT_PYTHON must name {need}");
        eprintln!("SKIPPED: FUZZYLIGHT_PYTHON is not set ({need})");
        return None;
    };
    let probe = Command::new(&python)
        .args(["-c", "import fuzzylight, pytest, gymnasium, pettingzoo"])
        .output()
        .expect("run FUZZYLIGHT_PYTHON");
    if !probe.status.success() {
        let why = String::from_utf8_lossy(&probe.stderr);
        assert!(
            !in_ci(),
            "CI=true: {} is not {need}: {why}",
            python.display()
        );
        eprintln!("SKIPPED: {} is not {need}: {why}", python.display());
        return None;
    }
    Some(python)
}

#[test]
fn the_python_packages_pytest_suite_passes() {
    let Some(python) = python_with_package() else {
        return;
    };
    let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = Command::new(&python)
        .current_dir(&repo)
        .args([
            "-m",
            "pytest",
            "-q",
            "-p",
            "no:cacheprovider",
            "python/tests",
        ])
        .output()
        .expect("run pytest");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    eprintln!("{text}");
    assert!(out.status.success(), "pytest failed:\n{text}");
    assert!(
        text.contains(" passed") && !text.contains("skipped"),
        "pytest ran no test or skipped some:\n{text}"
    );
}
