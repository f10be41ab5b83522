//! What keeps one `fuzzylight run` to the user who started it: a private directory (mode
//! 0700, owned by the user) holding the world router's Unix socket, a private iceoryx2 root
//! (`/tmp/flrun<pid>x<nonce>/`, 0700) and a shared-memory prefix of the run's own, whose segments are closed to other users (0600) and
//! removed when the run ends — or, when it was killed, at the start of the next run
//! ([`fuzzylight_runtime::detector::reclaim_stale_runs`]).
//!
//! Another local user cannot connect to a Unix socket in a directory they cannot search, nor
//! open a file under it or a segment of mode 0600: the default run is reachable only by its
//! own user (and root). `run --tcp` gives that up for zenoh (tcp/127.0.0.1, any local user),
//! and `run --tls` listens on QUIC, where the access control decides.

use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, Ordering};

use anyhow::{Context, Result, bail};
use fuzzylight_runtime::detector::{self, DetectorConfig};

/// One run's private resources.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunIsolation {
    /// The private directory (0700).
    pub dir: PathBuf,
    /// The world router's Unix socket, in `dir`.
    pub socket: PathBuf,
    /// Where the run's iceoryx2 feeds live: root in `dir`, a prefix of the run's own.
    pub detector: DetectorConfig,
}

impl RunIsolation {
    /// Makes `<run_dir>/private` (or takes it, if the running user owns it, and sets it to
    /// 0700), after removing the shared memory of this user's killed runs.
    pub fn create(run_dir: &Path) -> Result<Self> {
        let removed = detector::reclaim_stale_runs(
            Path::new(detector::SHM_DIR),
            Path::new(detector::RUN_ROOT_PARENT),
        );
        if !removed.is_empty() {
            tracing::info!(
                count = removed.len(),
                "removed the shared memory that killed runs left in {}",
                detector::SHM_DIR
            );
        }
        let dir = absolute(&run_dir.join("private"))?;
        private_dir(&dir)?;
        // Unpredictable, so that no other user can make the run's names first; distinct for
        // the runs of one process.
        static RUNS: AtomicU32 = AtomicU32::new(0);
        let nonce = u32::from_str_radix(&new_token()?[..8], 16).unwrap_or(0)
            ^ RUNS.fetch_add(1, Ordering::Relaxed);
        let prefix = detector::run_prefix(std::process::id(), nonce);
        // iceoryx2's root is short (its event sockets live there), in /tmp as its own default.
        let root = detector::run_root(&prefix);
        private_dir(&root)?;
        let isolation = Self {
            socket: dir.join("zenoh.sock"),
            detector: DetectorConfig {
                root: Some(root),
                prefix: Some(prefix),
            },
            dir,
        };
        isolation.endpoint()?;
        Ok(isolation)
    }

    /// The router's zenoh endpoint (`unixsock-stream/<socket>`).
    pub fn endpoint(&self) -> Result<String> {
        fuzzylight_runtime::session::unix_socket_endpoint(&self.socket).map_err(|e| {
            anyhow::anyhow!(
                "the run's zenoh socket: {e}; choose a shorter --log-dir, or --tcp (which any \
                 local user can reach)"
            )
        })
    }

    fn prefix(&self) -> &str {
        self.detector.prefix.as_deref().unwrap_or("")
    }

    /// Removes the run's shared memory and iceoryx2 root: call once none of its nodes runs.
    pub fn release_memory(&self) {
        detector::remove_run_memory(Path::new(detector::SHM_DIR), self.prefix());
        if let Some(root) = &self.detector.root {
            let _ = std::fs::remove_dir_all(root);
        }
    }
}

/// A fresh access token for a run's HTTP endpoints: 128 bits from the operating system's
/// randomness (a secret, not a simulation choice: no seed gives it), as 32 hex digits.
pub fn new_token() -> Result<String> {
    use std::io::Read;
    let mut bytes = [0u8; 16];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut bytes))
        .context("reading /dev/urandom for the run's access token")?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

/// Writes `text` into a new file of mode 0600 at `path` (replacing one); returns the path.
pub fn write_private(path: &Path, text: &str) -> Result<PathBuf> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let _ = std::fs::remove_file(path);
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .with_context(|| format!("creating {}", path.display()))?;
    writeln!(f, "{text}").with_context(|| format!("writing {}", path.display()))?;
    Ok(path.to_owned())
}

fn absolute(path: &Path) -> Result<PathBuf> {
    if path.is_absolute() {
        return Ok(path.to_owned());
    }
    Ok(std::env::current_dir()
        .context("finding the working directory")?
        .join(path))
}

/// Makes `dir` with mode 0700, or checks that the running user owns an existing one and sets
/// its mode to 0700.
pub fn private_dir(dir: &Path) -> Result<()> {
    match std::fs::DirBuilder::new().mode(0o700).create(dir) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(e).with_context(|| format!("creating {}", dir.display())),
    }
    // The link's target would not be the directory checked: refuse links.
    let meta =
        std::fs::symlink_metadata(dir).with_context(|| format!("checking {}", dir.display()))?;
    if !meta.is_dir() {
        bail!("{}: not a directory", dir.display());
    }
    // SAFETY: geteuid(2) cannot fail.
    let uid = unsafe { libc::geteuid() };
    if meta.uid() != uid {
        bail!(
            "{}: owned by uid {}, not by this user ({uid}): a run's private directory must be \
             its user's",
            dir.display(),
            meta.uid()
        );
    }
    if meta.mode() & 0o777 != 0o700 {
        std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o700))
            .with_context(|| format!("setting {} to mode 0700", dir.display()))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_private_directory_is_the_users_alone() {
        let base = std::env::temp_dir().join(format!("fl-isolation-{}", std::process::id()));
        std::fs::create_dir_all(&base).unwrap();
        std::fs::set_permissions(&base, std::fs::Permissions::from_mode(0o755)).unwrap();
        let iso = RunIsolation::create(&base).unwrap();
        let root = iso.detector.root.clone().unwrap();
        for d in [&iso.dir, &root] {
            let mode = std::fs::metadata(d).unwrap().mode() & 0o777;
            assert_eq!(mode, 0o700, "{}", d.display());
        }
        assert!(iso.endpoint().unwrap().starts_with("unixsock-stream//"));
        // A second run in the same directory gets a prefix of its own.
        let other = RunIsolation::create(&base).unwrap();
        assert_ne!(iso.detector.prefix, other.detector.prefix);
        assert_ne!(iso.detector.root, other.detector.root);
        other.release_memory();
        iso.release_memory();
        assert!(!root.exists(), "the root goes with the run");
        // A directory too deep for a socket address is refused with the way out.
        let deep = base.join("d".repeat(120));
        std::fs::create_dir_all(&deep).unwrap();
        let err = RunIsolation::create(&deep).unwrap_err();
        assert!(format!("{err:#}").contains("--tcp"), "{err:#}");
        std::fs::remove_dir_all(&base).unwrap();
    }
}
