//! `sensor-node --print-config` and a refused setting, through the binary.

use std::process::Command;

fn sensor_node() -> Command {
    Command::new(env!("CARGO_BIN_EXE_sensor-node"))
}

/// The effective configuration names zenoh's message bound (security issue #20, item 3), and
/// a bound out of its range is a configuration error: exit 2, naming the key.
#[test]
fn the_zenoh_message_bound_is_shown_and_checked() {
    let out = sensor_node().arg("--print-config").output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("max_message_size = 2097152"), "{stdout}");
    let out = sensor_node()
        .args(["--set", "zenoh.max_message_size=1024"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("zenoh.max_message_size"), "{stderr}");
}
