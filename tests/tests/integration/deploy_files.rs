//! The files under `deploy/` that operators install: every example config parses with the
//! node's config type and validates, every env file names real keys, and systemd accepts the
//! units with the binaries installed where the units expect them (`systemd-analyze verify`
//! on a temporary root filled by `deploy/systemd/install.sh`).

use std::path::{Path, PathBuf};
use std::process::Command;

use fuzzylight_runtime::config::{Override, env_overrides, load_config};
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::common::{NODE, scratch_dir};

fn deploy_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy")
}

fn files_under(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            files_under(&path, out);
        } else {
            out.push(path);
        }
    }
}

/// The node roles: file-name prefix, environment prefix, and a loader that parses a file
/// with overrides and validates the result.
type Check = fn(Option<&Path>, &[Override]) -> Result<(), String>;

fn check<T>(
    file: Option<&Path>,
    overrides: &[Override],
    validate: fn(&T) -> anyhow::Result<()>,
) -> Result<(), String>
where
    T: Default + Serialize + DeserializeOwned,
{
    let config: T = load_config(file, overrides).map_err(|e| e.to_string())?;
    validate(&config).map_err(|e| format!("{e:#}"))
}

fn roles() -> [(&'static str, &'static str, Check); 4] {
    use fuzzylight_channel_sim::node as channel;
    use fuzzylight_controller_node::node as controller;
    use fuzzylight_sensor_node::node as sensor;
    use fuzzylight_sim_world::node as world;
    [
        ("sim-world", world::ENV_PREFIX, |f, o| {
            check(f, o, world::WorldNodeConfig::validate)
        }),
        ("sensor-node", sensor::ENV_PREFIX, |f, o| {
            check(f, o, sensor::SensorNodeConfig::validate)
        }),
        ("channel-sim", channel::ENV_PREFIX, |f, o| {
            check(f, o, channel::ChannelNodeConfig::validate)
        }),
        ("controller-node", controller::ENV_PREFIX, |f, o| {
            check(f, o, controller::ControllerNodeConfig::validate)
        }),
    ]
}

/// Variables an env file may set besides the nodes' `<PREFIX>__KEY` settings.
const OTHER_VARIABLES: [&str; 3] = ["RUST_LOG", "FUZZYLIGHT_LOG_JSON", "FUZZYLIGHT_HEALTH_FILE"];

fn parse_env_file(path: &Path) -> Vec<(String, String)> {
    let text = std::fs::read_to_string(path).unwrap();
    text.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(|l| {
            let (k, v) = l
                .split_once('=')
                .unwrap_or_else(|| panic!("{}: {l:?} is not KEY=value", path.display()));
            (k.trim().to_owned(), v.trim().to_owned())
        })
        .collect()
}

#[test]
fn every_example_config_in_deploy_parses_and_validates() {
    let mut files = Vec::new();
    files_under(&deploy_dir(), &mut files);
    files.sort();
    let mut checked = Vec::new();
    for path in &files {
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        let shown = path
            .strip_prefix(deploy_dir())
            .unwrap()
            .display()
            .to_string();
        if name.ends_with(".toml") && name != "Cargo.toml" {
            // Which node reads it: the file name starts with the node's name.
            let (_, _, check) = roles()
                .into_iter()
                .find(|(role, _, _)| name.starts_with(role))
                .unwrap_or_else(|| {
                    panic!(
                        "{shown}: no node reads it (name it after the node: sim-world*.toml, ...)"
                    )
                });
            check(Some(path), &[]).unwrap_or_else(|e| panic!("{shown}: {e}"));
            checked.push(shown);
        } else if name.ends_with(".env") {
            let vars = parse_env_file(path);
            for (key, _) in &vars {
                let known = OTHER_VARIABLES.contains(&key.as_str())
                    || key.starts_with("FUZZYLIGHT_KEY_")
                    || roles()
                        .iter()
                        .any(|(_, prefix, _)| key.starts_with(&format!("{prefix}__")));
                assert!(known, "{shown}: {key} is read by no node");
            }
            // Applied to each node's defaults, its settings must be accepted.
            for (role, prefix, check) in roles() {
                let overrides = env_overrides(prefix, vars.clone());
                check(None, &overrides).unwrap_or_else(|e| panic!("{shown} for {role}: {e}"));
            }
            checked.push(shown);
        }
    }
    println!("checked {} files: {checked:#?}", checked.len());
    for expected in [
        "examples/rsu/sensor-node.toml",
        "examples/rsu/controller-node.toml",
        "examples/rsu/fuzzylight.env",
        "examples/city/sim-world.toml",
        "examples/city/sensor-node.toml",
        "examples/city/controller-node.toml",
        "examples/city/channel-sim.toml",
        "compose/config/sim-world.toml",
        "compose/config/sensor-node.toml",
        "compose/config/channel-sim.toml",
        "compose/config/controller-node.toml",
    ] {
        assert!(
            checked.iter().any(|c| c == expected),
            "{expected} was not checked: {checked:?}"
        );
    }
}

/// The `Environment=<PREFIX>__...` settings of a node's unit, as the unit gives them to the
/// node (`%d` the credentials directory, `%i` an intersection).
fn unit_settings(role: &str, prefix: &str) -> Vec<(String, String)> {
    let dir = deploy_dir().join("systemd");
    let unit = [format!("{role}.service"), format!("{role}@.service")]
        .into_iter()
        .map(|n| dir.join(n))
        .find(|p| p.exists())
        .unwrap_or_else(|| panic!("no unit for {role} in {}", dir.display()));
    std::fs::read_to_string(&unit)
        .unwrap()
        .lines()
        .filter_map(|l| l.strip_prefix("Environment="))
        .filter_map(|kv| kv.split_once('='))
        .filter(|(k, _)| k.starts_with(&format!("{prefix}__")))
        .map(|(k, v)| {
            let v = v
                .replace("%d", &format!("/run/credentials/{role}.service"))
                .replace("%i", "0");
            (k.to_owned(), v)
        })
        .collect()
}

#[test]
fn the_configs_systemd_installs_validate_with_their_units_settings() {
    // The units give TLS files and the key directory (credentials): the TOML files an operator
    // installs beside them must fit (quic/ endpoints), or the node refuses to start.
    let mut checked = 0;
    for dir in ["examples/rsu", "examples/city", "systemd/test-config"] {
        let mut files = Vec::new();
        files_under(&deploy_dir().join(dir), &mut files);
        for path in files
            .iter()
            .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        {
            let name = path.file_name().unwrap().to_string_lossy().into_owned();
            let (role, prefix, check) = roles()
                .into_iter()
                .find(|(role, _, _)| name.starts_with(role))
                .unwrap();
            let settings = unit_settings(role, prefix);
            assert!(
                settings
                    .iter()
                    .any(|(k, _)| k.ends_with("__ZENOH__TLS__CERT")),
                "{role}'s unit gives no certificate: {settings:?}"
            );
            let overrides = env_overrides(prefix, settings);
            check(Some(path), &overrides)
                .unwrap_or_else(|e| panic!("{dir}/{name} under its unit: {e}"));
            checked += 1;
        }
    }
    assert!(checked >= 8, "only {checked} files");
    // And the check can fail: a plain tcp/ endpoint under a unit that gives TLS files.
    let (role, prefix, check) = roles()[1];
    let dir = scratch_dir("deploy-tls");
    let plain = dir.join("sensor-node.toml");
    std::fs::write(&plain, "[zenoh]\nconnect = [\"tcp/10.0.0.1:7447\"]\n").unwrap();
    let e = check(
        Some(&plain),
        &env_overrides(prefix, unit_settings(role, prefix)),
    )
    .unwrap_err();
    assert!(e.contains("quic/"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_broken_example_config_is_caught() {
    // The check above must be able to fail: a typo'd key and a bad value are both refused.
    let dir = scratch_dir("deploy-broken");
    let (_, _, check) = roles()[3];
    let typo = dir.join("controller-node.toml");
    std::fs::write(&typo, "stratgy = \"max-pressure\"\n").unwrap();
    assert!(check(Some(&typo), &[]).unwrap_err().contains("stratgy"));
    std::fs::write(&typo, "strategy = \"no-such\"\n").unwrap();
    assert!(
        check(Some(&typo), &[])
            .unwrap_err()
            .contains("unknown strategy")
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// `systemd-analyze verify` on a temporary root; None when systemd-analyze is missing.
fn verify(root: &Path, units: &[&str]) -> Option<(bool, String)> {
    let out = Command::new("systemd-analyze")
        .arg("verify")
        .arg(format!("--root={}", root.display()))
        .args(units)
        .output()
        .ok()?;
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    Some((out.status.success(), text))
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        let kind = entry.file_type().unwrap();
        if kind.is_symlink() {
            let link = std::fs::read_link(entry.path()).unwrap();
            let _ = std::os::unix::fs::symlink(link, &target);
        } else if kind.is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), &target).unwrap();
        }
    }
}

#[test]
fn systemd_accepts_the_units_with_the_binaries_installed() {
    if Command::new("systemd-analyze")
        .arg("--version")
        .output()
        .is_err()
    {
        assert!(
            !fuzzylight_sim_world::data::in_ci(),
            "CI=true and systemd-analyze is not installed: the units cannot be verified \
             (apt-get install systemd; .ci/run installs it)"
        );
        println!("==================================================================");
        println!("SKIPPED: systemd-analyze is not installed: the units were NOT verified");
        println!("(apt-get install systemd; .ci/run installs it)");
        println!("==================================================================");
        return;
    }
    let tmp = scratch_dir("systemd-root");
    // The node binaries: this package's multi-call node, under each node's name (it runs the
    // node it is called as).
    let bin = tmp.join("bin");
    std::fs::create_dir_all(&bin).unwrap();
    for node in fuzzylight_tests::NODES {
        std::os::unix::fs::symlink(NODE, bin.join(node)).unwrap();
    }
    let root = tmp.join("root");
    let install = deploy_dir().join("systemd/install.sh");
    let out = Command::new("bash")
        .arg(&install)
        .arg("--root")
        .arg(&root)
        .arg("--bin-dir")
        .arg(&bin)
        .arg("--config-dir")
        .arg(deploy_dir().join("examples/rsu"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "install.sh: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    // The installed binaries are the nodes, and read the installed configuration.
    let sensor = root.join("usr/local/bin/sensor-node");
    let printed = Command::new(&sensor)
        .arg("--config")
        .arg(root.join("etc/fuzzylight/sensor-node.toml"))
        .arg("--print-config")
        .output()
        .unwrap();
    assert!(printed.status.success(), "{printed:?}");
    assert!(String::from_utf8_lossy(&printed.stdout).contains("scope = \"city1\""));
    // The units' dependencies (sysinit.target, network-online.target, ...) come from this
    // host's systemd.
    let host_units = ["/usr/lib/systemd/system", "/lib/systemd/system"]
        .into_iter()
        .map(Path::new)
        .find(|p| p.join("sysinit.target").exists())
        .expect("systemd-analyze is installed but no sysinit.target was found");
    copy_dir(host_units, &root.join("usr/lib/systemd/system"));

    let units = [
        "sim-world.service",
        "channel-sim.service",
        "sensor-node@0.service",
        "controller-node@0.service",
        "sensor-node@12.service",
        "controller-node@12.service",
        "fuzzylight.target",
    ];
    let (ok, text) = verify(&root, &units).unwrap();
    println!(
        "systemd-analyze verify --root={} {units:?}:\n{text}",
        root.display()
    );
    assert!(ok, "systemd-analyze verify failed:\n{text}");
    assert!(
        text.trim().is_empty(),
        "systemd-analyze verify warned about the units:\n{text}"
    );
    let security = Command::new("systemd-analyze")
        .args(["security", "--offline=yes", "--no-pager"])
        .arg(format!("--root={}", root.display()))
        .arg("controller-node@0.service")
        .output()
        .unwrap();
    let report = String::from_utf8_lossy(&security.stdout);
    let overall = report
        .lines()
        .find(|l| l.contains("Overall exposure level"))
        .unwrap_or_else(|| panic!("no exposure level in: {report}"));
    println!("{overall}");
    let level: f64 = overall
        .split(':')
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("unreadable: {overall}"));
    assert!(
        level <= 2.5,
        "the sandboxing is weaker than intended: {overall}"
    );

    // The check can fail: without the binary a unit is refused, and a typo is reported.
    std::fs::remove_file(&sensor).unwrap();
    let (ok, text) = verify(&root, &["sensor-node@0.service"]).unwrap();
    assert!(!ok && text.contains("/usr/local/bin/sensor-node"), "{text}");
    let unit = root.join("etc/systemd/system/channel-sim.service");
    let original = std::fs::read_to_string(&unit).unwrap();
    std::fs::write(
        &unit,
        original.replace("WatchdogSec=10s", "WatchdogSec=ten"),
    )
    .unwrap();
    let (_, text) = verify(&root, &["channel-sim.service"]).unwrap();
    assert!(
        text.contains("WatchdogSec") || text.contains("ten"),
        "{text}"
    );
    let _ = std::fs::remove_dir_all(&tmp);
}

#[test]
fn every_unit_does_not_restart_on_the_exit_code_of_bad_input() {
    // A node refusing its configuration or a file exits 2 (`EXIT_BAD_CONFIG`); a unit that
    // restarted on it would loop on the same failure.
    let dir = deploy_dir().join("systemd");
    let mut units = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "service") {
            continue;
        }
        units += 1;
        let text = std::fs::read_to_string(&path).unwrap();
        let values = |key: &str| -> Vec<String> {
            text.lines()
                .filter_map(|l| l.strip_prefix(key))
                .map(|v| v.trim().to_owned())
                .collect()
        };
        assert_eq!(
            values("RestartPreventExitStatus="),
            vec![fuzzylight_runtime::cli::EXIT_BAD_CONFIG.to_string()],
            "{}",
            path.display()
        );
        assert_eq!(values("Restart="), vec!["on-failure"], "{}", path.display());
    }
    assert_eq!(units, 4, "the four node units in {}", dir.display());
}

/// The `FUZZYLIGHT_*` names in `text` (a name ending in `_` is a prefix, e.g.
/// `FUZZYLIGHT_KEY_` of `FUZZYLIGHT_KEY_<id>`; one followed by `.` is a file name).
fn fuzzylight_names(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = text;
    while let Some(at) = rest.find("FUZZYLIGHT_") {
        let tail = &rest[at..];
        let len = tail
            .bytes()
            .take_while(|b| b.is_ascii_uppercase() || b.is_ascii_digit() || *b == b'_')
            .count();
        // `docs/FUZZYLIGHT_PLUS.md` is a file, not a variable.
        if !tail[len..].starts_with('.') {
            out.push(tail[..len].to_owned());
        }
        rest = &tail[len..];
    }
    out
}

/// Every `FUZZYLIGHT_*` variable the repository reads or sets — in the crates' code (outside
/// their unit tests), the operators' files under `deploy/` and `.ci/run` — is one the nodes
/// know, so none of them warns about a variable its own scripts set (and a new variable cannot
/// be added without telling [`fuzzylight_runtime::config::OTHER_ENV_VARS`]).
#[test]
fn every_fuzzylight_variable_the_repository_uses_is_known_to_the_nodes() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut files = Vec::new();
    for dir in [
        "proto",
        "sim-world",
        "sensor-node",
        "channel-sim",
        "controller-node",
        "runtime",
        "harness",
        "deploy",
        "tests",
        ".ci",
    ] {
        files_under(&root.join(dir), &mut files);
    }
    let mut names: Vec<(String, PathBuf)> = Vec::new();
    for path in files {
        let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
        let scanned = matches!(
            ext,
            "rs" | "sh" | "yaml" | "yml" | "env" | "service" | "toml"
        ) || path.file_name().is_some_and(|n| n == "run");
        // Test sources name mistyped variables on purpose; deploy/'s files and the crates'
        // code do not.
        let in_tests = path.components().any(|c| c.as_os_str() == "tests");
        if !scanned || (ext == "rs" && in_tests) {
            continue;
        }
        let Ok(text) = std::fs::read_to_string(&path) else {
            continue;
        };
        let code = match text.find("#[cfg(test)]") {
            Some(at) if ext == "rs" => &text[..at],
            _ => &text[..],
        };
        for name in fuzzylight_names(code) {
            names.push((name, path.clone()));
        }
    }
    assert!(
        names.iter().any(|(n, _)| n == "FUZZYLIGHT_PYTHON")
            && names
                .iter()
                .any(|(n, _)| n.starts_with("FUZZYLIGHT_CONTROLLER__")),
        "the scan found the variables .ci/run and the env files set: {names:?}"
    );
    let unknown: Vec<_> = names
        .iter()
        .filter(|(n, _)| n != "FUZZYLIGHT_")
        .filter(|(n, _)| {
            // A prefix stands for its variables: `FUZZYLIGHT_KEY_` for `FUZZYLIGHT_KEY_0`, a
            // A node's prefix (`FUZZYLIGHT_WORLD`, in a comment) for its `__KEY` variables.
            let full = if n.ends_with('_') {
                format!("{n}0")
            } else {
                n.clone()
            };
            let unknown = |v: String| !fuzzylight_runtime::config::unknown_env_vars([v]).is_empty();
            unknown(full) && unknown(format!("{n}__KEY"))
        })
        .collect();
    assert!(
        unknown.is_empty(),
        "variables the nodes would warn about: {unknown:?}"
    );
}
