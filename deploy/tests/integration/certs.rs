//! `fuzzylight certs` from the outside: the files it writes, their modes, reuse of the CA, and
//! that node configs and the router's access control accept what it wrote.

use std::path::Path;

use fuzzylight_runtime::tls::{AccessControl, TlsConfig};
use fuzzylight_runtime::{ZenohConfig, ZenohMode};

use crate::util::{fuzzylight, run, run_ok, temp_dir, text};

/// The names of the files `fuzzylight certs ARGS` wrote.
fn certs(args: &[&str]) -> Vec<String> {
    let out = run_ok(fuzzylight().arg("certs").args(args));
    text(&out.stdout)
        .lines()
        .map(|l| {
            Path::new(l)
                .file_name()
                .unwrap()
                .to_string_lossy()
                .into_owned()
        })
        .collect()
}

#[test]
fn certs_writes_a_ca_and_one_pair_per_node_and_reuses_the_ca() {
    let dir = temp_dir("certs-bundle");
    let out = dir.to_str().unwrap();
    let files = certs(&[
        "--out",
        out,
        "--intersections",
        "2",
        "--channels",
        "1",
        "--scope",
        "city-1",
    ]);
    let expected: Vec<String> = [
        "ca.pem",
        "ca.key",
        "world.pem",
        "world.key",
        "sensor-0.pem",
        "sensor-0.key",
        "controller-0.pem",
        "controller-0.key",
        "sensor-1.pem",
        "sensor-1.key",
        "controller-1.pem",
        "controller-1.key",
        "channel-0.pem",
        "channel-0.key",
        "access_control.json5",
    ]
    .map(String::from)
    .to_vec();
    assert_eq!(files, expected);
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        // Keys are the owner's alone (certificates follow the umask).
        for f in files.iter().filter(|f| f.ends_with(".key")) {
            let mode = std::fs::metadata(dir.join(f)).unwrap().permissions().mode() & 0o777;
            assert_eq!(mode, 0o600, "{f}");
        }
    }

    // A node's config and the router's access control take these files.
    let tls = TlsConfig::from_dir(&dir, "sensor-1");
    let node = ZenohConfig::loopback_tls(ZenohMode::Client, 7447, tls);
    node.to_zenoh().unwrap();
    let mut router =
        ZenohConfig::loopback_tls(ZenohMode::Router, 7447, TlsConfig::from_dir(&dir, "world"));
    router.access_control = Some(AccessControl {
        file: Some(dir.join("access_control.json5")),
        ..AccessControl::default()
    });
    router.to_zenoh().unwrap();
    let acl: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("access_control.json5")).unwrap())
            .unwrap();
    assert_eq!(acl["default_permission"], "deny");

    // Adding a node later keeps the CA.
    let ca = std::fs::read(dir.join("ca.pem")).unwrap();
    let files = certs(&["--out", out, "--no-world", "--node", "sensor-9"]);
    assert_eq!(files, ["sensor-9.pem", "sensor-9.key"]);
    assert_eq!(std::fs::read(dir.join("ca.pem")).unwrap(), ca);
    let tls = TlsConfig::from_dir(&dir, "sensor-9");
    ZenohConfig::loopback_tls(ZenohMode::Client, 7447, tls)
        .to_zenoh()
        .unwrap();

    // Half a CA is refused rather than silently replaced.
    std::fs::remove_file(dir.join("ca.key")).unwrap();
    let out = run(fuzzylight().args(["certs", "--out", out, "--node", "x"]));
    assert!(!out.status.success());
    let err = text(&out.stderr);
    assert!(err.contains("ca.key"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}
