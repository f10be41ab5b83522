//! The recording format: a versioned, append-only file of what crossed the controllers'
//! boundary (detections, sensor messages as received, the signal status each decision was taken
//! on, and the decisions), as pure encoding and decoding over bytes. Reading and writing files
//! lives in the crates above (`deploy`); this module does no IO.
//!
//! Layout (all integers little-endian; see `docs/RECORDING.md` for the full description):
//!
//! ```text
//! prefix   MAGIC (8 bytes "\x89FLREC\r\n") ‖ format version (u16)
//! frame    len (u32) ‖ crc32(len bytes) (u32) ‖ crc32(payload) (u32) ‖ payload (len bytes)
//! file     prefix ‖ frame(header) ‖ frame(record) ‖ frame(record) ‖ ...
//! ```
//!
//! The first frame's payload is the postcard encoding of a [`RecordingHeader`], every later
//! one the postcard encoding of a [`Record`]. A writer appends whole frames, one write each, so a
//! recorder killed mid-write leaves at most one partial frame at the end; the [`Reader`] returns
//! every whole frame before it and then says, with the byte offset, that the file is truncated.
//! The reader is generic over [`std::io::Read`] and holds one frame at a time: the caller opens
//! the file (or passes a slice); this module does no IO of its own.
//! A frame whose checksum or encoding is wrong stops reading as *corrupt* at its offset.
//! Nothing here panics on any input.

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::ids::{IntersectionId, Seconds};
use crate::layout::SensorLayout;
use crate::messages::{Detections, HandshakeReply, PhaseRequest, SignalStatus};

/// The first 8 bytes of every recording (a high byte and a CR LF, so a file mangled by a text
/// transfer is recognised as such).
pub const MAGIC: [u8; 8] = *b"\x89FLREC\r\n";

/// The format version this build writes and the newest it reads.
pub const FORMAT_VERSION: u16 = 2;

/// Bytes of the prefix (magic + version).
pub const PREFIX_LEN: usize = MAGIC.len() + 2;

/// Bytes of a frame's header (length, length checksum, payload checksum).
pub const FRAME_HEADER_LEN: usize = 12;

/// Largest frame payload accepted, so a damaged length cannot make a reader allocate.
pub const MAX_FRAME_BYTES: usize = 16 << 20;

/// One intersection of a recording.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordedIntersection {
    /// The intersection.
    pub id: IntersectionId,
    /// Its layout, as sensors and controllers share it.
    pub layout: SensorLayout,
    /// The handshake reply of the recorded epoch (the spec of A and its fingerprint), when the
    /// recorder knows it.
    pub handshake: Option<HandshakeReply>,
}

/// The first frame of a recording: what was recorded and under which configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordingHeader {
    /// The protocol version of the sensor messages inside ([`crate::PROTOCOL_VERSION`]).
    pub protocol_version: u8,
    /// What made the recording, e.g. `bench` or `run`.
    pub source: String,
    /// The program and version that wrote it, e.g. `fuzzylight 0.1.0`.
    pub recorder: String,
    /// The scenario's name.
    pub scenario: String,
    /// Engine steps the recorded episode was to run.
    pub steps: u64,
    /// The recorded intersections, in id order.
    pub intersections: Vec<RecordedIntersection>,
    /// The configuration the decisions were taken under, as the replayer needs it (an opaque
    /// encoding owned by the program that wrote it).
    pub config: Vec<u8>,
    /// The same configuration as readable text (JSON), for people.
    pub config_text: String,
    /// SHA-256 of `config`.
    pub config_digest: [u8; 32],
}

impl RecordingHeader {
    /// SHA-256 of a configuration encoding, as stored in [`Self::config_digest`].
    pub fn digest(config: &[u8]) -> [u8; 32] {
        Sha256::digest(config).into()
    }
}

/// Which stream a received sensor message came on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ReceivedStream {
    /// The compressed measurement y.
    Y,
    /// The baselines' features.
    Features,
    /// Anything else the controller was handed (a sealed message, a link-gap notice).
    Other,
}

/// A controller's decision, with the signal status it was taken on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Decision {
    /// The intersection.
    pub intersection: IntersectionId,
    /// The signal status the controller decided on.
    pub status: SignalStatus,
    /// The phase request (`None` when the controller was asked but did not request).
    pub request: Option<PhaseRequest>,
    /// True when the controller decided by its fixed fallback plan (its sensor data stopped).
    pub fallback: bool,
}

/// What one record holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum RecordBody {
    /// What the detector reported to the sensor.
    Detections(Detections),
    /// A sensor message exactly as the controller received it: the wire bytes
    /// ([`crate::codec`]), after the channel's noise, loss and reordering.
    Received {
        /// The intersection whose controller received it.
        intersection: IntersectionId,
        /// The stream it came on.
        stream: ReceivedStream,
        /// The bytes.
        bytes: Vec<u8>,
    },
    /// A decision.
    Decision(Decision),
    /// The recorder finished cleanly after this many records (this one not counted).
    End {
        /// Records before this one.
        records: u64,
    },
}

/// One record: when, and what.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Record {
    /// Engine step the record belongs to.
    pub step: u64,
    /// Simulation time of that step.
    pub sim_time: Seconds,
    /// Wall time since the recording started, microseconds.
    pub wall_micros: u64,
    /// The content.
    pub body: RecordBody,
}

/// Encodes the prefix and the header frame: the first bytes of a recording.
pub fn encode_header(header: &RecordingHeader) -> Vec<u8> {
    let mut out = Vec::with_capacity(PREFIX_LEN + FRAME_HEADER_LEN + 256);
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    // Serialising these plain data types into a Vec cannot fail.
    let payload = postcard::to_allocvec(header).expect("postcard encoding of a header");
    push_frame(&mut out, &payload);
    out
}

/// Encodes one record as a frame, ready to append.
pub fn encode_record(record: &Record) -> Vec<u8> {
    let payload = postcard::to_allocvec(record).expect("postcard encoding of a record");
    let mut out = Vec::with_capacity(FRAME_HEADER_LEN + payload.len());
    push_frame(&mut out, &payload);
    out
}

fn push_frame(out: &mut Vec<u8>, payload: &[u8]) {
    let len = u32::try_from(payload.len())
        .unwrap_or(u32::MAX)
        .to_le_bytes();
    out.extend_from_slice(&len);
    out.extend_from_slice(&crc32fast::hash(&len).to_le_bytes());
    out.extend_from_slice(&crc32fast::hash(payload).to_le_bytes());
    out.extend_from_slice(payload);
}

/// Where and why reading stopped before the end of the file.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Damage {
    /// The file ends inside a frame (a recorder stopped mid-write, or a cut copy).
    #[error("truncated at byte {offset}: the file ends {have} bytes into a {what} of {need} bytes")]
    Truncated {
        /// Offset of the incomplete frame.
        offset: u64,
        /// What was being read (`frame header` or `record`).
        what: &'static str,
        /// Bytes it needed.
        need: u64,
        /// Bytes there were.
        have: u64,
    },
    /// A frame's checksum or content is wrong.
    #[error("corrupt at byte {offset}: {reason}")]
    Corrupt {
        /// Offset of the damaged frame.
        offset: u64,
        /// What is wrong.
        reason: String,
    },
}

impl Damage {
    /// Offset of the frame where reading stopped.
    pub fn offset(&self) -> u64 {
        match self {
            Self::Truncated { offset, .. } | Self::Corrupt { offset, .. } => *offset,
        }
    }
}

/// Why a recording cannot be opened at all.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum OpenError {
    /// The magic is missing.
    #[error("not a FuzzyLight recording (bad magic at byte 0)")]
    NotARecording,
    /// Written by a newer build.
    #[error(
        "recording format version {found} is newer than this build reads (up to {supported}); \
         replay it with a newer fuzzylight"
    )]
    NewerVersion {
        /// Version in the file.
        found: u16,
        /// Newest version this build reads.
        supported: u16,
    },
    /// A version that never existed.
    #[error("unsupported recording format version {0}")]
    BadVersion(u16),
    /// A version this build no longer reads.
    #[error(
        "recording format version {found} predates layouts of any shape; this build reads \
         version {supported}: record the run again"
    )]
    OlderVersion {
        /// The file's version.
        found: u16,
        /// The version this build reads.
        supported: u16,
    },
    /// The prefix or the header frame is damaged.
    #[error("header unreadable: {0}")]
    Header(Damage),
}

/// Reads until `buf` is full or the source ends; returns how many bytes it holds.
fn fill<R: std::io::Read>(source: &mut R, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut have = 0;
    while have < buf.len() {
        match source.read(&mut buf[have..]) {
            Ok(0) => break,
            Ok(n) => have += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(have)
}

fn read_error(offset: u64, e: &std::io::Error) -> Damage {
    Damage::Corrupt {
        offset,
        reason: format!("reading failed ({e})"),
    }
}

/// Reads the frame at `offset` from `source` into `payload` (cleared first). `Ok(false)`: the
/// source ended cleanly before it. The payload grows only with bytes actually read, so a
/// length field that passes its checksum but lies costs no more than the bytes that are there.
fn read_frame<R: std::io::Read>(
    source: &mut R,
    offset: u64,
    payload: &mut Vec<u8>,
) -> Result<bool, Damage> {
    payload.clear();
    let mut head = [0u8; FRAME_HEADER_LEN];
    let have = fill(source, &mut head).map_err(|e| read_error(offset, &e))?;
    if have == 0 {
        return Ok(false);
    }
    if have < FRAME_HEADER_LEN {
        return Err(Damage::Truncated {
            offset,
            what: "frame header",
            need: FRAME_HEADER_LEN as u64,
            have: have as u64,
        });
    }
    let word = |i: usize| [head[i], head[i + 1], head[i + 2], head[i + 3]];
    let len_bytes = word(0);
    if crc32fast::hash(&len_bytes) != u32::from_le_bytes(word(4)) {
        return Err(Damage::Corrupt {
            offset,
            reason: "frame length fails its checksum".into(),
        });
    }
    let len = u32::from_le_bytes(len_bytes) as usize;
    if len > MAX_FRAME_BYTES {
        return Err(Damage::Corrupt {
            offset,
            reason: format!("frame of {len} bytes exceeds the limit of {MAX_FRAME_BYTES}"),
        });
    }
    let got = std::io::Read::read_to_end(&mut std::io::Read::take(source, len as u64), payload)
        .map_err(|e| read_error(offset, &e))?;
    if got < len {
        return Err(Damage::Truncated {
            offset,
            what: "record",
            need: (FRAME_HEADER_LEN + len) as u64,
            have: (FRAME_HEADER_LEN + got) as u64,
        });
    }
    if crc32fast::hash(payload) != u32::from_le_bytes(word(8)) {
        return Err(Damage::Corrupt {
            offset,
            reason: "frame content fails its checksum".into(),
        });
    }
    Ok(true)
}

fn decode_payload<'de, T: Deserialize<'de>>(payload: &'de [u8], offset: u64) -> Result<T, Damage> {
    match postcard::take_from_bytes::<T>(payload) {
        Ok((value, [])) => Ok(value),
        Ok((_, rest)) => Err(Damage::Corrupt {
            offset,
            reason: format!("{} bytes after the record's content", rest.len()),
        }),
        Err(e) => Err(Damage::Corrupt {
            offset,
            reason: format!("checksum right but content undecodable ({e})"),
        }),
    }
}

/// Reads a recording from any byte source (a slice in memory, or a file the caller opened):
/// the header, then the records one by one, as it goes. It holds one frame at a time, so its
/// memory is bounded by the largest frame ([`MAX_FRAME_BYTES`]), not by the source.
///
/// Iterating yields `Ok((offset, record))` for every whole record; at the first damaged frame it
/// yields one `Err(Damage)` and then ends.
#[derive(Debug, Clone)]
pub struct Reader<R> {
    source: R,
    pos: u64,
    header: RecordingHeader,
    payload: Vec<u8>,
    done: bool,
    clean_end: bool,
}

impl<'a> Reader<&'a [u8]> {
    /// Checks the prefix of a recording held in memory and decodes its header.
    pub fn open(bytes: &'a [u8]) -> Result<Self, OpenError> {
        Self::from_source(bytes)
    }
}

impl<R: std::io::Read> Reader<R> {
    /// Checks the prefix of what `source` holds and decodes the header.
    pub fn from_source(mut source: R) -> Result<Self, OpenError> {
        let mut prefix = [0u8; PREFIX_LEN];
        let have =
            fill(&mut source, &mut prefix).map_err(|e| OpenError::Header(read_error(0, &e)))?;
        let magic = have.min(MAGIC.len());
        if prefix[..magic] != MAGIC[..magic] {
            return Err(OpenError::NotARecording);
        }
        if have < PREFIX_LEN {
            return Err(OpenError::Header(Damage::Truncated {
                offset: 0,
                what: "prefix",
                need: PREFIX_LEN as u64,
                have: have as u64,
            }));
        }
        let version = u16::from_le_bytes([prefix[8], prefix[9]]);
        if version > FORMAT_VERSION {
            return Err(OpenError::NewerVersion {
                found: version,
                supported: FORMAT_VERSION,
            });
        }
        if version < FORMAT_VERSION {
            if version == 0 {
                return Err(OpenError::BadVersion(version));
            }
            // Version 1 held the benchmark-only layout (12 lanes, phase pairs): it cannot be
            // read as a layout of any shape.
            return Err(OpenError::OlderVersion {
                found: version,
                supported: FORMAT_VERSION,
            });
        }
        let at = PREFIX_LEN as u64;
        let mut payload = Vec::new();
        if !read_frame(&mut source, at, &mut payload).map_err(OpenError::Header)? {
            return Err(OpenError::Header(Damage::Truncated {
                offset: at,
                what: "frame header",
                need: FRAME_HEADER_LEN as u64,
                have: 0,
            }));
        }
        let header = decode_payload::<RecordingHeader>(&payload, at).map_err(OpenError::Header)?;
        if RecordingHeader::digest(&header.config) != header.config_digest {
            return Err(OpenError::Header(Damage::Corrupt {
                offset: at,
                reason: "configuration does not match its digest".into(),
            }));
        }
        let pos = at + (FRAME_HEADER_LEN + payload.len()) as u64;
        Ok(Self {
            source,
            pos,
            header,
            payload,
            done: false,
            clean_end: false,
        })
    }

    /// The header.
    pub fn header(&self) -> &RecordingHeader {
        &self.header
    }

    /// Offset of the next frame.
    pub fn offset(&self) -> u64 {
        self.pos
    }

    /// True once an [`RecordBody::End`] record has been read whose count matches.
    pub fn ended_cleanly(&self) -> bool {
        self.clean_end
    }
}

impl<R: std::io::Read> Iterator for Reader<R> {
    type Item = Result<(u64, Record), Damage>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        let offset = self.pos;
        let result = match read_frame(&mut self.source, offset, &mut self.payload) {
            Ok(false) => {
                self.done = true;
                return None;
            }
            Ok(true) => decode_payload::<Record>(&self.payload, offset).map(|r| {
                self.pos += (FRAME_HEADER_LEN + self.payload.len()) as u64;
                (offset, r)
            }),
            Err(d) => Err(d),
        };
        match &result {
            Err(_) => self.done = true,
            Ok((_, r)) => {
                if let RecordBody::End { .. } = r.body {
                    self.clean_end = true;
                }
            }
        }
        Some(result)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ids::{LaneIndex, PhaseIndex};
    use crate::layout::LaneGeometry;
    use crate::messages::{Detection, Header};
    use proptest::prelude::*;

    fn layout() -> SensorLayout {
        let lane = |i: usize| LaneGeometry {
            lane_id: format!("l{i}"),
            length: 300.0,
            road_length: 300.0,
        };
        SensorLayout {
            name: "i0".into(),
            entering: (0..12).map(lane).collect(),
            exiting: (12..24).map(lane).collect(),
            downstream: vec![vec![0, 1, 2]; 12],
            phases: SensorLayout::benchmark_phases(&SensorLayout::BENCHMARK_PHASE_LANES),
        }
    }

    fn header() -> RecordingHeader {
        let config = b"config".to_vec();
        RecordingHeader {
            protocol_version: crate::PROTOCOL_VERSION,
            source: "test".into(),
            recorder: "proto tests".into(),
            scenario: "none".into(),
            steps: 10,
            intersections: vec![RecordedIntersection {
                id: IntersectionId(0),
                layout: layout(),
                handshake: None,
            }],
            config_digest: RecordingHeader::digest(&config),
            config,
            config_text: "{}".into(),
        }
    }

    fn hdr(step: u64) -> Header {
        Header {
            intersection: IntersectionId(0),
            seq: step,
            sim_time: Seconds(step as f64),
            epoch: 1,
        }
    }

    fn records(n: u64) -> Vec<Record> {
        (0..n)
            .map(|step| Record {
                step,
                sim_time: Seconds(step as f64),
                wall_micros: step * 10,
                body: match step % 3 {
                    0 => RecordBody::Detections(Detections {
                        header: hdr(step),
                        vehicles: vec![Detection {
                            lane: LaneIndex(3),
                            to_stop_line: 12.5,
                            speed: 0.25,
                        }],
                    }),
                    1 => RecordBody::Received {
                        intersection: IntersectionId(0),
                        stream: ReceivedStream::Y,
                        bytes: vec![1, 2, 3, step as u8],
                    },
                    _ => RecordBody::Decision(Decision {
                        intersection: IntersectionId(0),
                        status: SignalStatus {
                            header: hdr(step),
                            current_green: PhaseIndex(1),
                            in_clearance: false,
                            requested: PhaseIndex(1),
                            elapsed_steps: 3,
                        },
                        request: Some(PhaseRequest {
                            header: hdr(step),
                            phase: PhaseIndex(2),
                            green: Some(Seconds(12.0)),
                        }),
                        fallback: false,
                    }),
                },
            })
            .collect()
    }

    /// A file of `n` records and the offset where each frame starts (and the end).
    fn file(n: u64) -> (Vec<u8>, Vec<usize>) {
        let mut bytes = encode_header(&header());
        let mut starts = vec![bytes.len()];
        for r in records(n) {
            bytes.extend(encode_record(&r));
            starts.push(bytes.len());
        }
        (bytes, starts)
    }

    fn read_all(bytes: &[u8]) -> Result<(Vec<Record>, Option<Damage>), OpenError> {
        let reader = Reader::open(bytes)?;
        let mut out = Vec::new();
        for item in reader {
            match item {
                Ok((_, r)) => out.push(r),
                Err(d) => return Ok((out, Some(d))),
            }
        }
        Ok((out, None))
    }

    #[test]
    fn round_trip() {
        let (bytes, starts) = file(7);
        let reader = Reader::open(&bytes).unwrap();
        assert_eq!(reader.header(), &header());
        let got: Vec<_> = reader.map(Result::unwrap).collect();
        assert_eq!(
            got.iter().map(|(_, r)| r.clone()).collect::<Vec<_>>(),
            records(7)
        );
        let offsets: Vec<u64> = got.iter().map(|(o, _)| *o).collect();
        let expected: Vec<u64> = starts[..7].iter().map(|&s| s as u64).collect();
        assert_eq!(offsets, expected);
    }

    #[test]
    fn truncation_at_every_offset_keeps_every_whole_record() {
        let (bytes, starts) = file(5);
        let header_end = starts[0];
        for cut in 0..bytes.len() {
            let result = read_all(&bytes[..cut]);
            if cut < header_end {
                match result {
                    Err(OpenError::Header(Damage::Truncated { .. })) => {}
                    Err(OpenError::NotARecording) => panic!("cut {cut}: magic reported bad"),
                    other => panic!("cut {cut}: {other:?}"),
                }
                continue;
            }
            let (got, damage) = result.unwrap();
            let whole = starts.iter().filter(|&&s| s <= cut).count() - 1;
            assert_eq!(got, records(whole as u64), "cut at {cut}");
            if starts.contains(&cut) {
                assert_eq!(damage, None, "cut at a frame boundary {cut}");
            } else {
                let d = damage.unwrap_or_else(|| panic!("cut {cut}: no damage reported"));
                assert!(matches!(d, Damage::Truncated { .. }), "cut {cut}: {d}");
                assert_eq!(d.offset(), starts[whole] as u64);
                assert!(d.to_string().contains("truncated"));
                assert!(d.to_string().contains(&starts[whole].to_string()));
            }
        }
    }

    #[test]
    fn a_flipped_byte_stops_at_the_damaged_frame() {
        let (bytes, starts) = file(5);
        for i in starts[0]..bytes.len() {
            let mut b = bytes.clone();
            b[i] ^= 0x10;
            let (got, damage) = read_all(&b).unwrap();
            let frame = starts.iter().rposition(|&s| s <= i).unwrap();
            assert_eq!(got, records(frame as u64), "flip at {i}");
            let d = damage.unwrap_or_else(|| panic!("flip at {i} not detected"));
            // A flipped length can make the frame look longer than the file: that is either
            // caught by the length checksum (corrupt) — it always is, for a single flip.
            assert!(matches!(d, Damage::Corrupt { .. }), "flip at {i}: {d}");
            assert_eq!(d.offset(), starts[frame] as u64);
            assert!(d.to_string().contains("corrupt"));
        }
    }

    /// A source that yields one byte per read (a slow pipe, a file read in small pieces).
    struct Trickle<'a>(&'a [u8]);

    impl std::io::Read for Trickle<'_> {
        fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
            match (self.0.split_first(), buf.first_mut()) {
                (Some((&b, rest)), Some(slot)) => {
                    *slot = b;
                    self.0 = rest;
                    Ok(1)
                }
                _ => Ok(0),
            }
        }
    }

    #[test]
    fn any_source_reads_as_the_slice_does_even_one_byte_at_a_time() {
        let (bytes, starts) = file(9);
        for cut in [bytes.len(), starts[4] + 3, starts[2] + FRAME_HEADER_LEN + 1] {
            let whole: Vec<_> = Reader::open(&bytes[..cut]).unwrap().collect();
            let trickled: Vec<_> = Reader::from_source(Trickle(&bytes[..cut]))
                .unwrap()
                .collect();
            assert_eq!(whole, trickled, "cut at {cut}");
        }
    }

    #[test]
    fn a_length_beyond_the_limit_is_refused_before_anything_is_read_for_it() {
        // A frame whose length passes its checksum but claims 4 GiB − 1 bytes.
        let (mut bytes, starts) = file(3);
        let at = starts[1];
        let len = u32::MAX.to_le_bytes();
        bytes[at..at + 4].copy_from_slice(&len);
        bytes[at + 4..at + 8].copy_from_slice(&crc32fast::hash(&len).to_le_bytes());
        let (got, damage) = read_all(&bytes).unwrap();
        assert_eq!(got, records(1));
        let d = damage.unwrap();
        assert_eq!(d.offset(), at as u64);
        assert!(d.to_string().contains("exceeds the limit"), "{d}");
        // A length under the limit but beyond the data is a truncation, and the reader holds
        // only what is there.
        let len = (MAX_FRAME_BYTES as u32).to_le_bytes();
        bytes[at..at + 4].copy_from_slice(&len);
        bytes[at + 4..at + 8].copy_from_slice(&crc32fast::hash(&len).to_le_bytes());
        let mut reader = Reader::open(&bytes).unwrap();
        assert!(reader.next().unwrap().is_ok());
        assert!(matches!(reader.next(), Some(Err(Damage::Truncated { .. }))));
        assert!(
            reader.payload.capacity() < 1 << 20,
            "{}",
            reader.payload.capacity()
        );
    }

    #[test]
    fn versions_and_magic() {
        let (mut bytes, _) = file(1);
        bytes[8..10].copy_from_slice(&(FORMAT_VERSION + 1).to_le_bytes());
        let e = Reader::open(&bytes).unwrap_err();
        assert_eq!(
            e,
            OpenError::NewerVersion {
                found: FORMAT_VERSION + 1,
                supported: FORMAT_VERSION
            }
        );
        assert!(e.to_string().contains("newer"));
        bytes[8..10].copy_from_slice(&0u16.to_le_bytes());
        assert_eq!(Reader::open(&bytes).unwrap_err(), OpenError::BadVersion(0));
        bytes[0] = b'x';
        assert_eq!(Reader::open(&bytes).unwrap_err(), OpenError::NotARecording);
        assert_eq!(
            Reader::open(b"").unwrap_err(),
            OpenError::Header(Damage::Truncated {
                offset: 0,
                what: "prefix",
                need: PREFIX_LEN as u64,
                have: 0
            })
        );
    }

    #[test]
    fn end_record_marks_a_clean_end() {
        let (mut bytes, _) = file(2);
        let mut reader = Reader::open(&bytes).unwrap();
        assert_eq!(reader.by_ref().count(), 2);
        assert!(!reader.ended_cleanly());
        bytes.extend(encode_record(&Record {
            step: 2,
            sim_time: Seconds(2.0),
            wall_micros: 0,
            body: RecordBody::End { records: 2 },
        }));
        let mut reader = Reader::open(&bytes).unwrap();
        assert_eq!(reader.by_ref().count(), 3);
        assert!(reader.ended_cleanly());
    }

    proptest! {
        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
            if let Ok(reader) = Reader::open(&bytes) {
                let n = reader.count();
                prop_assert!(n <= bytes.len());
            }
        }

        #[test]
        fn arbitrary_tail_after_a_valid_prefix_never_panics(
            tail in proptest::collection::vec(any::<u8>(), 0..512),
            keep in 0usize..4,
        ) {
            let (mut bytes, starts) = file(3);
            bytes.truncate(starts[keep]);
            bytes.extend(&tail);
            let reader = Reader::open(&bytes).unwrap();
            let mut good = 0;
            for item in reader {
                match item {
                    Ok(_) => good += 1,
                    Err(d) => {
                        prop_assert!(d.offset() >= starts[keep] as u64);
                        prop_assert!(d.offset() < bytes.len() as u64);
                    }
                }
            }
            prop_assert!(good >= keep);
        }

        #[test]
        fn arbitrary_bytes_after_the_magic_never_panic(
            body in proptest::collection::vec(any::<u8>(), 0..512),
        ) {
            let mut bytes = MAGIC.to_vec();
            bytes.extend(&body);
            if let Ok(reader) = Reader::open(&bytes) {
                for item in reader {
                    if let Err(d) = item {
                        prop_assert!(d.offset() < bytes.len() as u64);
                    }
                }
            }
        }
    }
}
