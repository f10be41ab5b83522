//! Where the data files are: the public benchmark datasets and the CityFlow conformance files.
//!
//! They live in the repository's `data/` folder (`data/README.md` says what each file is and
//! where it came from), gzip-compressed. Two variables point elsewhere:
//! `FUZZYLIGHT_DATASETS` (a folder with `cityflow/` and `foreign/`) and
//! `FUZZYLIGHT_CONFORMANCE` (a folder with `cityflow/`); a relative value is taken from the
//! workspace root. Such a folder may hold the plain files: each file is looked up compressed
//! (`NAME.gz`) first, then plain.
//!
//! Path logic only: nothing here reads a file ([`crate::read_text`] does, `.json` and
//! `.json.gz` alike). [`require`] is the tests' and benches' gate: under `CI=true` a missing
//! file fails the test instead of skipping it.

use std::io::Write;
use std::path::{Path, PathBuf};

/// The variable that overrides [`datasets_dir`].
pub const DATASETS_VAR: &str = "FUZZYLIGHT_DATASETS";
/// The variable that overrides [`conformance_dir`].
pub const CONFORMANCE_VAR: &str = "FUZZYLIGHT_CONFORMANCE";

/// The workspace root as it was when this crate was compiled (the parent of `sim-world/`).
pub fn workspace_root() -> PathBuf {
    let crate_dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    crate_dir.parent().unwrap_or(crate_dir).to_path_buf()
}

/// The repository's own `data/` folder.
pub fn repository_data() -> PathBuf {
    workspace_root().join("data")
}

/// The benchmark datasets: `FUZZYLIGHT_DATASETS` if set, else the repository's `data/`.
pub fn datasets_dir() -> PathBuf {
    from_var(DATASETS_VAR).unwrap_or_else(repository_data)
}

/// The conformance files: `FUZZYLIGHT_CONFORMANCE` if set, else `data/conformance`.
pub fn conformance_dir() -> PathBuf {
    from_var(CONFORMANCE_VAR).unwrap_or_else(|| repository_data().join("conformance"))
}

fn from_var(name: &str) -> Option<PathBuf> {
    let value = std::env::var_os(name).filter(|v| !v.is_empty())?;
    Some(workspace_root().join(PathBuf::from(value)))
}

/// `dir/rel` compressed or plain: `dir/rel.gz` if it exists, else `dir/rel` if it exists, else
/// `dir/rel.gz` (the name the repository gives it, for the message that it is missing).
/// `rel` names the plain file, e.g. `cityflow/jinan_3_4/roadnet_3_4.json`.
pub fn locate(dir: &Path, rel: &str) -> PathBuf {
    let packed = dir.join(format!("{rel}.gz"));
    let plain = dir.join(rel);
    if !packed.exists() && plain.exists() {
        plain
    } else {
        packed
    }
}

/// A file under [`datasets_dir`], located by [`locate`].
pub fn dataset_file(rel: &str) -> PathBuf {
    locate(&datasets_dir(), rel)
}

/// A file under [`conformance_dir`], located by [`locate`].
pub fn conformance_file(rel: &str) -> PathBuf {
    locate(&conformance_dir(), rel)
}

/// The public benchmark datasets (`data/cityflow/`), with the names the paper gives them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Dataset {
    /// JiNan 3×4, `anon_3_4_jinan_real.json` (6295 vehicles).
    JiNan1,
    /// JiNan 3×4, `anon_3_4_jinan_real_2000.json` (4365 vehicles).
    JiNan2,
    /// JiNan 3×4, `anon_3_4_jinan_real_2500.json` (5494 vehicles).
    JiNan3,
    /// HangZhou 4×4, `anon_4_4_hangzhou_real.json` (2983 vehicles).
    HangZhou1,
    /// HangZhou 4×4, `anon_4_4_hangzhou_real_5816.json` (6984 vehicles).
    HangZhou2,
}

impl Dataset {
    /// Every dataset, JiNan first.
    pub const ALL: [Dataset; 5] = [
        Dataset::JiNan1,
        Dataset::JiNan2,
        Dataset::JiNan3,
        Dataset::HangZhou1,
        Dataset::HangZhou2,
    ];

    /// The paper's name, e.g. `JiNan1`.
    pub fn name(self) -> &'static str {
        match self {
            Dataset::JiNan1 => "JiNan1",
            Dataset::JiNan2 => "JiNan2",
            Dataset::JiNan3 => "JiNan3",
            Dataset::HangZhou1 => "HangZhou1",
            Dataset::HangZhou2 => "HangZhou2",
        }
    }

    /// The folder under `cityflow/`.
    pub fn city_dir(self) -> &'static str {
        match self {
            Dataset::JiNan1 | Dataset::JiNan2 | Dataset::JiNan3 => "jinan_3_4",
            Dataset::HangZhou1 | Dataset::HangZhou2 => "hangzhou_4_4",
        }
    }

    /// The roadnet's plain file name, e.g. `roadnet_3_4.json`.
    pub fn roadnet_name(self) -> &'static str {
        match self {
            Dataset::JiNan1 | Dataset::JiNan2 | Dataset::JiNan3 => "roadnet_3_4.json",
            Dataset::HangZhou1 | Dataset::HangZhou2 => "roadnet_4_4.json",
        }
    }

    /// The flow's plain file name, e.g. `anon_3_4_jinan_real.json`.
    pub fn flow_name(self) -> &'static str {
        match self {
            Dataset::JiNan1 => "anon_3_4_jinan_real.json",
            Dataset::JiNan2 => "anon_3_4_jinan_real_2000.json",
            Dataset::JiNan3 => "anon_3_4_jinan_real_2500.json",
            Dataset::HangZhou1 => "anon_4_4_hangzhou_real.json",
            Dataset::HangZhou2 => "anon_4_4_hangzhou_real_5816.json",
        }
    }

    /// How many vehicles the flow file holds.
    pub fn vehicles(self) -> usize {
        match self {
            Dataset::JiNan1 => 6295,
            Dataset::JiNan2 => 4365,
            Dataset::JiNan3 => 5494,
            Dataset::HangZhou1 => 2983,
            Dataset::HangZhou2 => 6984,
        }
    }

    /// The roadnet file under [`datasets_dir`].
    pub fn roadnet(self) -> PathBuf {
        self.roadnet_in(&datasets_dir())
    }

    /// The flow file under [`datasets_dir`].
    pub fn flow(self) -> PathBuf {
        self.flow_in(&datasets_dir())
    }

    /// The roadnet file under a datasets folder `dir` (one with `cityflow/`), by [`locate`].
    pub fn roadnet_in(self, dir: &Path) -> PathBuf {
        locate(
            dir,
            &format!("cityflow/{}/{}", self.city_dir(), self.roadnet_name()),
        )
    }

    /// The flow file under a datasets folder `dir` (one with `cityflow/`), by [`locate`].
    pub fn flow_in(self, dir: &Path) -> PathBuf {
        locate(
            dir,
            &format!("cityflow/{}/{}", self.city_dir(), self.flow_name()),
        )
    }

    /// For tests and benches: the roadnet and flow files through [`require`] (so under
    /// `CI=true` a missing file panics).
    pub fn require(self) -> Option<(PathBuf, PathBuf)> {
        let roadnet = require(self.roadnet(), &format!("{} roadnet", self.name()))?;
        let flow = require(self.flow(), &format!("{} flow", self.name()))?;
        Some((roadnet, flow))
    }

    /// The dataset whose flow file is named `name` (plain or with `.gz`), if any.
    pub fn from_flow_name(name: &str) -> Option<Dataset> {
        let plain = name.strip_suffix(".gz").unwrap_or(name);
        Self::ALL.into_iter().find(|d| d.flow_name() == plain)
    }
}

impl std::fmt::Display for Dataset {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The foreign roadnets (`data/foreign/`): public CityFlow files of other intersection kinds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Foreign {
    /// CityFlow's own example: 1 intersection, 8 roads, 8 phases, 7 lanes.
    CityFlowExample,
    /// LibSignal's Atlanta 1×5 arterial: 6 intersections, T-junctions among them.
    Atlanta1x5,
    /// LibSignal's Cologne network (from SUMO RESCO): 29 intersections.
    Cologne3,
}

impl Foreign {
    /// Every foreign roadnet.
    pub const ALL: [Foreign; 3] = [
        Foreign::CityFlowExample,
        Foreign::Atlanta1x5,
        Foreign::Cologne3,
    ];

    /// The folder under `foreign/`, e.g. `atlanta-1x5`.
    pub fn name(self) -> &'static str {
        match self {
            Foreign::CityFlowExample => "cityflow-example",
            Foreign::Atlanta1x5 => "atlanta-1x5",
            Foreign::Cologne3 => "cologne3",
        }
    }

    /// The roadnet file under [`datasets_dir`].
    pub fn roadnet(self) -> PathBuf {
        dataset_file(&format!("foreign/{}/roadnet.json", self.name()))
    }

    /// The flow file under [`datasets_dir`].
    pub fn flow(self) -> PathBuf {
        dataset_file(&format!("foreign/{}/flow.json", self.name()))
    }
}

/// Whether this runs in CI: the variable `CI` is `true` (or `1`), as CI services set it.
pub fn in_ci() -> bool {
    std::env::var("CI").is_ok_and(|v| v.eq_ignore_ascii_case("true") || v == "1")
}

/// For tests and benches: `path` if it exists. Otherwise, under `CI=true`, **panics** with a
/// message naming `what` and the path (a test that would skip fails in CI); elsewhere prints a
/// loud `SKIPPED:` line to stderr (not captured by the test harness) and returns `None`.
pub fn require(path: PathBuf, what: &str) -> Option<PathBuf> {
    // Straight to the process's stderr, past the test harness's capture, so that the line
    // shows in `cargo test` output even though the test passes.
    require_in(path, what, in_ci(), &mut std::io::stderr())
}

fn require_in(path: PathBuf, what: &str, ci: bool, out: &mut dyn Write) -> Option<PathBuf> {
    if path.exists() {
        return Some(path);
    }
    let msg = format!(
        "{what} not found at {} (the repository's data/, or {DATASETS_VAR} / {CONFORMANCE_VAR} where set)",
        path.display()
    );
    if ci {
        panic!("CI=true and {msg}: a test that needs it must not skip in CI");
    }
    let _ = writeln!(out, "SKIPPED: {msg}");
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_repository_holds_every_dataset_compressed() {
        let data = repository_data();
        for d in Dataset::ALL {
            for path in [d.roadnet_in(&data), d.flow_in(&data)] {
                assert!(path.is_file(), "{d}: {} missing", path.display());
                assert!(
                    path.extension().is_some_and(|e| e == "gz"),
                    "{}",
                    path.display()
                );
            }
            assert_eq!(Dataset::from_flow_name(d.flow_name()), Some(d));
            assert_eq!(
                Dataset::from_flow_name(&format!("{}.gz", d.flow_name())),
                Some(d)
            );
        }
        for f in Foreign::ALL {
            for name in ["roadnet.json", "flow.json"] {
                let path = locate(&data, &format!("foreign/{}/{name}", f.name()));
                assert!(path.is_file(), "{}", path.display());
            }
        }
        assert_eq!(Dataset::from_flow_name("flow.json"), None);
    }

    #[test]
    fn require_gives_a_present_file_and_skips_a_missing_one_outside_ci() {
        let mut out = Vec::new();
        let here = repository_data().join("README.md");
        assert_eq!(
            require_in(here.clone(), "data README", false, &mut out),
            Some(here.clone())
        );
        assert_eq!(
            require_in(here.clone(), "data README", true, &mut out),
            Some(here)
        );
        assert!(out.is_empty());
        let missing = repository_data().join("no-such-file.json.gz");
        assert_eq!(require_in(missing, "a missing file", false, &mut out), None);
        let out = String::from_utf8(out).unwrap();
        assert!(
            out.starts_with("SKIPPED: a missing file not found at"),
            "{out}"
        );
        assert!(out.contains("no-such-file.json.gz"), "{out}");
    }

    #[test]
    #[should_panic(expected = "CI=true and a missing file not found at")]
    fn require_fails_a_missing_file_in_ci() {
        let missing = repository_data().join("no-such-file.json.gz");
        require_in(missing, "a missing file", true, &mut Vec::new());
    }

    #[test]
    fn locate_prefers_the_compressed_file_then_the_plain_one() {
        let dir = std::env::temp_dir().join(format!("fuzzylight-locate-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        assert_eq!(locate(&dir, "a.json"), dir.join("a.json.gz"));
        std::fs::write(dir.join("a.json"), "{}").unwrap();
        assert_eq!(locate(&dir, "a.json"), dir.join("a.json"));
        std::fs::write(dir.join("a.json.gz"), "").unwrap();
        assert_eq!(locate(&dir, "a.json"), dir.join("a.json.gz"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
