//! Opening an input file as a regular file of bounded size: the one check that every reader
//! of untrusted files shares (the world's roadnet, flow and config readers in `sim-world`, the
//! nodes' configs, keys and certificates in `runtime`, recordings in `harness`). It is the only
//! module of proto that touches the file system: it opens, it does not read.
//!
//! The file is opened without blocking, so a FIFO with no writer cannot hang the caller, and
//! the *opened* file is checked (`fstat`, not the path, so a symlink swapped after a check
//! changes nothing): a FIFO, a device, a socket or a directory is refused, and so is a file
//! larger than the caller's bound, before anything is read.

use std::fs::File;
use std::io::{Error, ErrorKind};
use std::path::Path;

/// What kind of file `meta` describes, in words, for an error.
pub fn kind_of(meta: &std::fs::Metadata) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    let t = meta.file_type();
    if t.is_dir() {
        "a directory"
    } else if t.is_fifo() {
        "a FIFO"
    } else if t.is_char_device() {
        "a character device"
    } else if t.is_block_device() {
        "a block device"
    } else if t.is_socket() {
        "a socket"
    } else {
        "another kind of file"
    }
}

/// Opens `path` for reading without blocking and checks that the opened file is a regular
/// file of at most `limit` bytes.
pub fn open_regular(path: &Path, limit: u64) -> std::io::Result<File> {
    use std::os::unix::fs::OpenOptionsExt;
    let file = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK)
        .open(path)?;
    let meta = file.metadata()?;
    if !meta.is_file() {
        return Err(Error::new(
            ErrorKind::InvalidInput,
            format!("not a regular file ({})", kind_of(&meta)),
        ));
    }
    if meta.len() > limit {
        return Err(Error::new(
            ErrorKind::InvalidInput,
            format!(
                "{} bytes, more than the {} bytes such a file may have",
                meta.len(),
                limit
            ),
        ));
    }
    Ok(file)
}
