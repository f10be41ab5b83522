//! Pre-shared keys of the intersections, as nodes load them: from the environment variable
//! `FUZZYLIGHT_KEY_<id>` (64 hex digits; e.g. set by systemd's `LoadCredential=` or an
//! `EnvironmentFile=`), else from `<key_dir>/<id>.key`, a file only its owner may read.
//! `fuzzylight keygen` writes such files.

use std::path::{Path, PathBuf};

use fuzzylight_proto::{IntersectionId, Key};

/// Why a key could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum KeyLoadError {
    /// The file is missing or unreadable.
    #[error("key of intersection {id}: reading {path}: {source}")]
    Read {
        /// Intersection.
        id: u32,
        /// File.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// Group or others may read or write the file.
    #[error(
        "key of intersection {id}: {path} is accessible to group or others (mode {mode:o}); \
         chmod 600 it"
    )]
    Permissions {
        /// Intersection.
        id: u32,
        /// File.
        path: PathBuf,
        /// Its mode bits.
        mode: u32,
    },
    /// Another user owns the file.
    #[error("key of intersection {id}: {path} is {reason}; chown it to the node's user")]
    Owner {
        /// Intersection.
        id: u32,
        /// File.
        path: PathBuf,
        /// Whose it is.
        reason: String,
    },
    /// Not 64 hex digits.
    #[error("key of intersection {id} from {origin}: {source}")]
    Format {
        /// Intersection.
        id: u32,
        /// The variable or file.
        origin: String,
        /// Cause.
        source: fuzzylight_proto::auth::KeyError,
    },
}

/// The name of an intersection's key variable.
pub fn key_var(id: IntersectionId) -> String {
    format!("FUZZYLIGHT_KEY_{}", id.0)
}

/// The path of an intersection's key file in `dir`.
pub fn key_path(dir: &Path, id: IntersectionId) -> PathBuf {
    dir.join(format!("{}.key", id.0))
}

/// The key of `id`: the variable if set, else the file in `key_dir` if one is configured;
/// `None` when neither is (an unkeyed lab setup).
pub fn load_key(key_dir: Option<&Path>, id: IntersectionId) -> Result<Option<Key>, KeyLoadError> {
    let var = key_var(id);
    if let Ok(text) = std::env::var(&var) {
        return Key::from_hex(&text)
            .map(Some)
            .map_err(|source| KeyLoadError::Format {
                id: id.0,
                origin: var,
                source,
            });
    }
    let Some(dir) = key_dir else {
        return Ok(None);
    };
    let path = key_path(dir, id);
    let read = |source| KeyLoadError::Read {
        id: id.0,
        path: path.clone(),
        source,
    };
    // Checked on the opened file: its type, size, owner and mode, not the path's.
    let text = match crate::files::read_private(&path, crate::files::MAX_KEY_BYTES) {
        Ok(text) => text,
        Err(crate::files::PrivateFileError::Read(source)) => return Err(read(source)),
        Err(crate::files::PrivateFileError::Mode(mode)) => {
            return Err(KeyLoadError::Permissions {
                id: id.0,
                path,
                mode,
            });
        }
        Err(e @ crate::files::PrivateFileError::Owner { .. }) => {
            return Err(KeyLoadError::Owner {
                id: id.0,
                path,
                reason: e.to_string(),
            });
        }
    };
    Key::from_hex(&text)
        .map(Some)
        .map_err(|source| KeyLoadError::Format {
            id: id.0,
            origin: path.display().to_string(),
            source,
        })
}

/// Writes `key` to `<dir>/<id>.key` readable by its owner only (mode 600, set before the key
/// is written).
pub fn write_key(dir: &Path, id: IntersectionId, key: &Key) -> std::io::Result<PathBuf> {
    use std::io::Write;
    std::fs::create_dir_all(dir)?;
    let path = key_path(dir, id);
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create(true).truncate(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        options.mode(0o600);
    }
    let mut f = options.open(&path)?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        f.set_permissions(std::fs::Permissions::from_mode(0o600))?;
    }
    writeln!(f, "{}", key.to_hex())?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_round_trip_through_files_and_loose_permissions_are_refused() {
        let dir = std::env::temp_dir().join(format!("fuzzylight-keys-{}", std::process::id()));
        let id = IntersectionId(987_654);
        let key = Key::from_bytes([9; 32]);
        let path = write_key(&dir, id, &key).unwrap();
        assert_eq!(load_key(Some(&dir), id).unwrap(), Some(key));
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
            let err = load_key(Some(&dir), id).unwrap_err().to_string();
            assert!(err.contains("chmod 600") && err.contains("987654"), "{err}");
        }
        std::fs::write(&path, "not hex\n").unwrap();
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        }
        let err = load_key(Some(&dir), id).unwrap_err().to_string();
        assert!(err.contains("64 hex digits"), "{err}");
        let missing = load_key(Some(&dir), IntersectionId(987_655)).unwrap_err();
        assert!(matches!(missing, KeyLoadError::Read { .. }));
        assert_eq!(load_key(None, IntersectionId(987_656)).unwrap(), None);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
