//! A node's input files — configs, environment files, pre-shared keys, TLS certificates and
//! keys, access-control policies — read as regular files of bounded size.
//!
//! The file is opened by [`fuzzylight_proto::input::open_regular`] (without blocking, so a FIFO
//! with no writer cannot hang a node; the *opened* file checked to be a regular file within the
//! bound for its kind) and read up to that bound only, whatever its size claims. A private
//! file (a pre-shared key, a TLS private key) must also be its reader's own (or root's) and
//! closed to group and others — the opened file's owner and mode, not a symlink's, so a link
//! to someone else's file is refused. Errors are `std::io::Error`s whose text says what is
//! wrong; the callers name the file and the config key.

use std::fs::File;
use std::io::{Error, ErrorKind, Read};

use std::path::Path;

/// Largest config file, environment file or access-control policy read (1 MiB).
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;
/// Largest pre-shared key file read (4 KiB: 64 hex digits and a newline).
pub const MAX_KEY_BYTES: u64 = 4 << 10;
/// Largest PEM file read, a certificate (chain) or a private key (1 MiB).
pub const MAX_PEM_BYTES: u64 = 1 << 20;

pub use fuzzylight_proto::input::open_regular;

/// Reads `file` (from [`open_regular`]) as UTF-8 text, at most `limit` bytes: a file that grew
/// past the bound since it was opened is refused, not read on.
fn read_bounded(file: File, limit: u64) -> std::io::Result<String> {
    let mut text = String::new();
    file.take(limit + 1).read_to_string(&mut text)?;
    if text.len() as u64 > limit {
        return Err(Error::new(
            ErrorKind::InvalidInput,
            format!("more than the {limit} bytes such a file may have"),
        ));
    }
    Ok(text)
}

/// Reads a regular file of at most `limit` bytes as text.
pub fn read_text(path: &Path, limit: u64) -> std::io::Result<String> {
    read_bounded(open_regular(path, limit)?, limit)
}

/// Why a private file was refused.
#[derive(Debug, thiserror::Error)]
pub enum PrivateFileError {
    /// Missing, unreadable, not a regular file or too large.
    #[error("{0}")]
    Read(#[from] std::io::Error),
    /// Group or others may read or write it.
    #[error("mode {0:03o}: group or others may access it")]
    Mode(u32),
    /// Another user owns it.
    #[error("owned by uid {owner}, not by this user (uid {me}) or root")]
    Owner {
        /// The file's owner.
        owner: u32,
        /// This process's effective uid.
        me: u32,
    },
}

/// Whether a private file owned by `owner` may be used by a process of effective uid `me`:
/// its own, root's, or — for root, who administers the service users' secrets (the compose
/// and systemd deployments provision them for the nodes' user) — anyone's. The nodes
/// themselves never run as root (their units and images run them as their own user).
fn owner_may_be(owner: u32, me: u32) -> bool {
    owner == me || owner == 0 || me == 0
}

/// Reads a private file (a pre-shared key, a TLS private key): a regular file of at most
/// `limit` bytes, owned by this process's user or root ([`owner_may_be`]), with no permission
/// for group or others — all checked on the opened file.
pub fn read_private(path: &Path, limit: u64) -> Result<String, PrivateFileError> {
    use std::os::unix::fs::MetadataExt;
    let file = open_regular(path, limit)?;
    let meta = file.metadata()?;
    let mode = meta.mode() & 0o777;
    if mode & 0o077 != 0 {
        return Err(PrivateFileError::Mode(mode));
    }
    // SAFETY: geteuid has no preconditions and cannot fail.
    let me = unsafe { libc::geteuid() };
    if !owner_may_be(meta.uid(), me) {
        return Err(PrivateFileError::Owner {
            owner: meta.uid(),
            me,
        });
    }
    Ok(read_bounded(file, limit)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    fn dir(name: &str) -> std::path::PathBuf {
        let d =
            std::env::temp_dir().join(format!("fuzzylight-files-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn mkfifo(path: &Path) {
        let c = std::ffi::CString::new(path.as_os_str().as_encoded_bytes()).unwrap();
        // SAFETY: a valid NUL-terminated path.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    }

    #[test]
    fn fifos_devices_directories_and_large_files_are_refused_without_reading() {
        let d = dir("kinds");
        let fifo = d.join("fifo");
        mkfifo(&fifo);
        // A FIFO with no writer: opening it must not block, and it is refused.
        let e = read_text(&fifo, MAX_CONFIG_BYTES).unwrap_err();
        assert!(e.to_string().contains("a FIFO"), "{e}");
        let e = read_text(Path::new("/dev/zero"), MAX_CONFIG_BYTES).unwrap_err();
        assert!(e.to_string().contains("a character device"), "{e}");
        let e = read_text(&d, MAX_CONFIG_BYTES).unwrap_err();
        assert!(e.to_string().contains("a directory"), "{e}");
        // A sparse file far beyond the bound: refused by its size, nothing read.
        let big = d.join("big.toml");
        std::fs::File::create(&big)
            .unwrap()
            .set_len(1 << 40)
            .unwrap();
        let e = read_text(&big, MAX_CONFIG_BYTES).unwrap_err();
        assert!(e.to_string().contains("1099511627776 bytes"), "{e}");
        let ok = d.join("ok.toml");
        std::fs::write(&ok, "a = 1\n").unwrap();
        assert_eq!(read_text(&ok, MAX_CONFIG_BYTES).unwrap(), "a = 1\n");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_private_file_is_checked_on_what_was_opened() {
        let d = dir("private");
        let key = d.join("k");
        std::fs::write(&key, "secret").unwrap();
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
        assert_eq!(read_private(&key, MAX_KEY_BYTES).unwrap(), "secret");
        // A symlink to it: what counts is the file opened (mode 600, ours).
        let link = d.join("link");
        std::os::unix::fs::symlink(&key, &link).unwrap();
        assert_eq!(read_private(&link, MAX_KEY_BYTES).unwrap(), "secret");
        // A symlink (mode 777 itself) to a file of mode 644: refused by the target's mode.
        let open = d.join("open");
        std::fs::write(&open, "secret").unwrap();
        std::fs::set_permissions(&open, std::fs::Permissions::from_mode(0o644)).unwrap();
        let link2 = d.join("link2");
        std::os::unix::fs::symlink(&open, &link2).unwrap();
        let e = read_private(&link2, MAX_KEY_BYTES).unwrap_err();
        assert!(matches!(e, PrivateFileError::Mode(0o644)), "{e}");
        // Someone else's file: a node (not root) refuses it; root, administering the nodes'
        // secrets, may read them.
        assert!(!owner_may_be(54_321, 1000));
        assert!(owner_may_be(1000, 1000));
        assert!(owner_may_be(0, 1000));
        assert!(owner_may_be(54_321, 0));
        // SAFETY: geteuid has no preconditions and cannot fail.
        if unsafe { libc::geteuid() } == 0 {
            let theirs = d.join("theirs");
            std::fs::write(&theirs, "secret").unwrap();
            std::fs::set_permissions(&theirs, std::fs::Permissions::from_mode(0o600)).unwrap();
            std::os::unix::fs::chown(&theirs, Some(54_321), None).unwrap();
            assert_eq!(read_private(&theirs, MAX_KEY_BYTES).unwrap(), "secret");
        }
        // A FIFO as a key: refused at once.
        let fifo = d.join("fifo.key");
        mkfifo(&fifo);
        let e = read_private(&fifo, MAX_KEY_BYTES).unwrap_err();
        assert!(e.to_string().contains("a FIFO"), "{e}");
        let _ = std::fs::remove_dir_all(&d);
    }
}
