//! Reading the input files: plain text, or gzip-compressed when the name ends in `.gz`; regular
//! files of bounded size ([`MAX_INPUT_BYTES`], for `.gz` on the decompressed text).

use std::io::Read;
use std::path::Path;

use crate::error::{LoadError, LoadErrorKind};

/// Largest roadnet, flow or config the world reads, in bytes (512 MiB; for a `.gz` file, of
/// the decompressed text). The largest public CityFlow roadnets and flows are tens of MB.
pub const MAX_INPUT_BYTES: u64 = 512 << 20;

/// Reads a roadnet, flow, config or conformance file to a string. A path ending in `.gz` is
/// gunzipped (all members of a multi-member file); any other path is read as it is.
///
/// Errors name the file: it cannot be read, is not a regular file (a FIFO, a device, a
/// directory: refused before anything is read, [`fuzzylight_proto::input::open_regular`]) or is
/// larger than [`MAX_INPUT_BYTES`] ([`LoadErrorKind::Io`]); it is not valid gzip
/// ([`LoadErrorKind::Gzip`]: a bad header, a corrupt or truncated stream); or its text is not
/// UTF-8 ([`LoadErrorKind::NotUtf8`]).
pub fn read_text(path: &Path) -> Result<String, LoadError> {
    read_text_within(path, MAX_INPUT_BYTES)
}

/// [`read_text`] with the bound `limit` (bytes of the file, and of its decompressed text).
pub fn read_text_within(path: &Path, limit: u64) -> Result<String, LoadError> {
    let fail = |kind| LoadError::new(&path.display().to_string(), "", kind);
    let too_large = |what: &str| {
        fail(LoadErrorKind::Io(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("{what} more than the {limit} bytes an input file may have"),
        )))
    };
    let file = fuzzylight_proto::input::open_regular(path, limit)
        .map_err(|e| fail(LoadErrorKind::Io(e)))?;
    let mut bytes = Vec::new();
    file.take(limit + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| fail(LoadErrorKind::Io(e)))?;
    if bytes.len() as u64 > limit {
        return Err(too_large("it grew to"));
    }
    let bytes = if is_gzip_name(path) {
        let mut text = Vec::new();
        flate2::read::MultiGzDecoder::new(bytes.as_slice())
            .take(limit + 1)
            .read_to_end(&mut text)
            .map_err(|e| fail(LoadErrorKind::Gzip(e)))?;
        if text.len() as u64 > limit {
            return Err(too_large("its decompressed text is"));
        }
        text
    } else {
        bytes
    };
    String::from_utf8(bytes).map_err(|e| fail(LoadErrorKind::NotUtf8(e.utf8_error())))
}

/// Whether the file name ends in `.gz` (any case).
fn is_gzip_name(path: &Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("gz"))
}

/// Starts `world`'s replay output into files (CityFlow's `saveReplay`): the roadnet log is
/// written to `roadnet_log` now, the step lines to `replay_log` (buffered) as the world steps;
/// call [`crate::World::finish_replay`] at the end. Errors name the file.
pub fn start_replay_files(
    world: &mut crate::World,
    roadnet_log: &Path,
    replay_log: &Path,
) -> Result<(), String> {
    let create = |path: &Path| {
        std::fs::File::create(path).map_err(|e| format!("creating {}: {e}", path.display()))
    };
    let mut roadnet = create(roadnet_log)?;
    let steps = std::io::BufWriter::new(create(replay_log)?);
    world
        .start_replay(&mut roadnet, Box::new(steps))
        .map_err(|e| format!("writing {}: {e}", roadnet_log.display()))
}

/// Writes a hi-res event log ([`crate::event_log`]) to a file, with its phase and detector
/// maps beside it (`PATH.phases.csv`, `PATH.detectors.csv`), rotating on size: when a line
/// would take the file past `max_bytes`, `PATH.k` becomes `PATH.k+1` (the oldest beyond `keep`
/// is removed), `PATH` becomes `PATH.1`, and a new `PATH` starts with the header.
pub struct EventLogWriter {
    path: std::path::PathBuf,
    out: std::io::BufWriter<std::fs::File>,
    written: u64,
    max_bytes: u64,
    keep: u32,
    line: String,
}

impl EventLogWriter {
    /// Creates `path` (truncating it) and writes the maps of `log` over `world` beside it;
    /// `max_bytes` 0 never rotates. Errors name the file.
    pub fn create(
        path: &Path,
        log: &crate::event_log::EventLog,
        world: &crate::World,
        max_bytes: u64,
        keep: u32,
    ) -> Result<Self, String> {
        let beside = |ext: &str| {
            let mut p = path.as_os_str().to_owned();
            p.push(ext);
            std::path::PathBuf::from(p)
        };
        for (p, text) in [
            (
                beside(".phases.csv"),
                crate::event_log::EventLog::phases_csv(world),
            ),
            (beside(".detectors.csv"), log.detectors_csv(world)),
        ] {
            std::fs::write(&p, text).map_err(|e| format!("writing {}: {e}", p.display()))?;
        }
        let out = Self::open(path)?;
        Ok(Self {
            path: path.to_owned(),
            out,
            written: crate::event_log::EventLog::HEADER.len() as u64,
            max_bytes,
            keep: keep.max(1),
            line: String::new(),
        })
    }

    fn open(path: &Path) -> Result<std::io::BufWriter<std::fs::File>, String> {
        use std::io::Write;
        let f = std::fs::File::create(path)
            .map_err(|e| format!("creating the event log {}: {e}", path.display()))?;
        let mut out = std::io::BufWriter::new(f);
        out.write_all(crate::event_log::EventLog::HEADER.as_bytes())
            .map_err(|e| format!("writing the event log {}: {e}", path.display()))?;
        Ok(out)
    }

    /// Appends `records`, rotating when the file would pass its size.
    pub fn write(
        &mut self,
        log: &crate::event_log::EventLog,
        records: &[crate::event_log::EventRecord],
    ) -> Result<(), String> {
        use std::io::Write;
        let header = crate::event_log::EventLog::HEADER.len() as u64;
        for r in records {
            self.line.clear();
            log.write_line(r, &mut self.line);
            let n = self.line.len() as u64;
            if self.max_bytes > 0 && self.written > header && self.written + n > self.max_bytes {
                self.rotate()?;
                self.written = header;
            }
            self.out
                .write_all(self.line.as_bytes())
                .map_err(|e| format!("writing the event log {}: {e}", self.path.display()))?;
            self.written += n;
        }
        Ok(())
    }

    fn rotate(&mut self) -> Result<(), String> {
        use std::io::Write;
        self.out
            .flush()
            .map_err(|e| format!("writing the event log {}: {e}", self.path.display()))?;
        let numbered = |k: u32| {
            let mut p = self.path.as_os_str().to_owned();
            p.push(format!(".{k}"));
            std::path::PathBuf::from(p)
        };
        let _ = std::fs::remove_file(numbered(self.keep));
        for k in (1..self.keep).rev() {
            let from = numbered(k);
            if from.exists() {
                std::fs::rename(&from, numbered(k + 1))
                    .map_err(|e| format!("rotating {}: {e}", from.display()))?;
            }
        }
        std::fs::rename(&self.path, numbered(1))
            .map_err(|e| format!("rotating {}: {e}", self.path.display()))?;
        self.out = Self::open(&self.path)?;
        Ok(())
    }

    /// Flushes the file.
    pub fn finish(mut self) -> Result<(), String> {
        use std::io::Write;
        self.out
            .flush()
            .map_err(|e| format!("writing the event log {}: {e}", self.path.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    fn gzip(bytes: &[u8]) -> Vec<u8> {
        let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
        e.write_all(bytes).unwrap();
        e.finish().unwrap()
    }

    fn temp(name: &str, bytes: &[u8]) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("fuzzylight-files-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(name);
        std::fs::write(&path, bytes).unwrap();
        path
    }

    #[test]
    fn plain_and_gzip_files_read_to_the_same_text() {
        let text = "{\"a\": [1, 2, 3], \"ü\": \"x\"}\n";
        let plain = temp("same.json", text.as_bytes());
        let packed = temp("same.json.gz", &gzip(text.as_bytes()));
        let upper = temp("same.json.GZ", &gzip(text.as_bytes()));
        assert_eq!(read_text(&plain).unwrap(), text);
        assert_eq!(read_text(&packed).unwrap(), text);
        assert_eq!(read_text(&upper).unwrap(), text);
        // Two members, as `cat a.gz b.gz` makes them.
        let mut two = gzip(b"ab");
        two.extend(gzip(b"cd"));
        assert_eq!(read_text(&temp("two.txt.gz", &two)).unwrap(), "abcd");
    }

    /// Security issue (#20), item 5: a FIFO, a device or a directory as a roadnet is refused
    /// before anything is read (a FIFO with no writer does not hang the load, `/dev/zero` is
    /// not read until allocation fails), and so is a file over the bound, or a `.gz` whose
    /// text decompresses past it.
    #[test]
    fn only_regular_files_within_the_bound_are_read() {
        let dir = temp("kinds-probe", b"").parent().unwrap().join("kinds");
        std::fs::create_dir_all(&dir).unwrap();
        let fifo = dir.join("roadnet.json");
        let _ = std::fs::remove_file(&fifo);
        let c = std::ffi::CString::new(fifo.as_os_str().as_encoded_bytes()).unwrap();
        // SAFETY: a valid NUL-terminated path.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        for (path, kind) in [
            (fifo.as_path(), "a FIFO"),
            (Path::new("/dev/zero"), "a character device"),
            (dir.as_path(), "a directory"),
        ] {
            let e = read_text(path).unwrap_err().to_string();
            assert!(e.contains("not a regular file") && e.contains(kind), "{e}");
            assert!(e.contains(&path.display().to_string()), "{e}");
        }
        let sparse = dir.join("huge.json");
        std::fs::File::create(&sparse)
            .unwrap()
            .set_len(MAX_INPUT_BYTES + 1)
            .unwrap();
        let e = read_text(&sparse).unwrap_err().to_string();
        assert!(e.contains("more than the"), "{e}");
        // 1 MiB of zeros gzips to about 1 KiB: under a 64 KiB bound as a file, over it as text.
        let bomb = temp("bomb.json.gz", &gzip(&vec![b' '; 1 << 20]));
        let e = read_text_within(&bomb, 64 << 10).unwrap_err().to_string();
        assert!(
            e.contains("decompressed text is more than the 65536 bytes"),
            "{e}"
        );
        assert_eq!(read_text_within(&bomb, 2 << 20).unwrap().len(), 1 << 20);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn bad_files_give_errors_that_name_the_file_and_the_fault() {
        let not_gzip = temp("plain-inside.json.gz", b"{\"a\": 1}");
        let e = read_text(&not_gzip).unwrap_err();
        assert!(matches!(e.kind, LoadErrorKind::Gzip(_)), "{e}");
        let msg = e.to_string();
        assert!(
            msg.contains("plain-inside.json.gz") && msg.contains("not valid gzip"),
            "{msg}"
        );

        let full = gzip(&[b'x'; 4000]);
        let cut = temp("cut.json.gz", &full[..full.len() / 2]);
        let e = read_text(&cut).unwrap_err();
        assert!(matches!(e.kind, LoadErrorKind::Gzip(_)), "{e}");

        let mut flipped = full.clone();
        let n = flipped.len();
        flipped[n - 6] ^= 0xff; // the CRC-32 of the trailer
        let e = read_text(&temp("crc.json.gz", &flipped)).unwrap_err();
        assert!(matches!(e.kind, LoadErrorKind::Gzip(_)), "{e}");

        let e = read_text(&temp("latin1.json.gz", &gzip(b"\xff\xfe"))).unwrap_err();
        assert!(matches!(e.kind, LoadErrorKind::NotUtf8(_)), "{e}");
        assert!(e.to_string().contains("latin1.json.gz"), "{e}");

        let missing = std::env::temp_dir().join("fuzzylight-no-such-file.json.gz");
        let e = read_text(&missing).unwrap_err();
        assert!(matches!(e.kind, LoadErrorKind::Io(_)), "{e}");
        assert!(
            e.to_string().contains("fuzzylight-no-such-file.json.gz"),
            "{e}"
        );
    }

    #[test]
    fn the_event_log_rotates_on_size_keeps_its_files_and_loses_no_line() {
        let mut world = crate::Scenario::CITY1
            .load(crate::Scenario::CITY1.controlled_options(0))
            .unwrap();
        let mut log = crate::event_log::EventLog::new(&world, Default::default());
        let dir = std::env::temp_dir().join(format!("fuzzylight-rotate-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (path, whole) = (dir.join("events.csv"), dir.join("whole.csv"));
        let (max_bytes, keep) = (4000, 3);
        let mut rotating = EventLogWriter::create(&path, &log, &world, max_bytes, keep).unwrap();
        let mut unrotated = EventLogWriter::create(&whole, &log, &world, 0, keep).unwrap();
        for step in 0..900u64 {
            if step % 20 == 0 {
                for i in 0..world.signals().len() {
                    let greens = world.signals()[i].plan.greens().to_vec();
                    let _ = world.request_phase(i, greens[(step / 20) as usize % greens.len()]);
                }
            }
            world.step();
            log.after_step(&world);
            let ready = log.take_ready(&world);
            rotating.write(&log, &ready).unwrap();
            unrotated.write(&log, &ready).unwrap();
        }
        rotating.finish().unwrap();
        unrotated.finish().unwrap();
        let header = crate::event_log::EventLog::HEADER;
        let numbered = |k: u32| dir.join(format!("events.csv.{k}"));
        let mut kept = String::new();
        for p in (1..=keep).rev().map(numbered).chain([path.clone()]) {
            let text =
                std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            assert!(
                text.starts_with(header),
                "{} starts with the header",
                p.display()
            );
            assert!(
                text.len() as u64 <= max_bytes,
                "{}: {} bytes",
                p.display(),
                text.len()
            );
            kept.push_str(&text[header.len()..]);
        }
        assert!(
            !numbered(keep + 1).exists(),
            "only {keep} rotated files are kept"
        );
        let all = std::fs::read_to_string(&whole).unwrap();
        assert!(
            all.len() as u64 > 5 * max_bytes,
            "the run wrote enough to rotate often"
        );
        assert!(
            all.ends_with(&kept),
            "the kept files are the log's last lines, in order, none lost or repeated"
        );
        assert!(kept.lines().count() > 50);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
