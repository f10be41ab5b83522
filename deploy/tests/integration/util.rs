//! What the modules share: the binary, scratch directories, running a command.

use std::path::PathBuf;
use std::process::{Command, Output};

/// The built `fuzzylight` binary.
pub fn fuzzylight() -> Command {
    Command::new(env!("CARGO_BIN_EXE_fuzzylight"))
}

/// A fresh, empty scratch directory of this test process.
pub fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("fuzzylight-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Runs `cmd` to the end (one rayon thread, as CI runs) and returns what it printed.
pub fn run(cmd: &mut Command) -> Output {
    cmd.env("RAYON_NUM_THREADS", "1").output().unwrap()
}

/// [`run`], which must succeed (the failure shows the command's stderr).
pub fn run_ok(cmd: &mut Command) -> Output {
    let out = run(cmd);
    assert!(out.status.success(), "{}", text(&out.stderr));
    out
}

/// Bytes as text, lossily.
pub fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// Asserts that the command's stderr says `needle` (the failure shows all of it).
pub fn assert_stderr_has(out: &Output, needle: &str) {
    let stderr = text(&out.stderr);
    assert!(stderr.contains(needle), "{needle:?} not in: {stderr}");
}
