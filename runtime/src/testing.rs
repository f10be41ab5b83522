//! What the crate's tests share (unit tests and `tests/integration`); not part of the API,
//! hence hidden from the docs.

use std::path::PathBuf;

/// A new, empty directory `fuzzylight-<name>-<pid>-<ns>` under the system's temp dir, unique
/// to the call (tests of one process may ask for the same name).
pub fn scratch_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "fuzzylight-{name}-{}-{}",
        std::process::id(),
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_nanos()
    ));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}
