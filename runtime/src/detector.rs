//! The detector path on one host: a detector source (the world's per-intersection feed, a
//! replay, a device adapter) writes one intersection's detections into iceoryx2 shared memory
//! (`/dev/shm`), and the sensor node of that intersection reads them, zero-copy.
//!
//! One publish–subscribe service and one event service per intersection, both named
//! [`Topics::detector_service`](fuzzylight_proto::topics::Topics::detector_service). The payload
//! is a fixed-capacity `#[repr(C)]` frame of up to [`MAX_DETECTIONS`] vehicles; a source with more
//! vehicles sends the first [`MAX_DETECTIONS`] and counts the rest as truncated. The reader treats
//! the frame as untrusted: lengths are clamped and nothing in it can make it panic.
//!
//! iceoryx2 ports here use the thread-safe service flavour so they can live in async tasks.
//! Its own signal handling is disabled: the node's [`crate::Shutdown`] owns SIGTERM/SIGINT.
//!
//! Where the resources live is a [`DetectorConfig`] (the `detector` table of the world's and
//! the sensor's configs): iceoryx2's defaults (`/tmp/iceoryx2/`, `/dev/shm/iox2_*`) unless
//! set. `fuzzylight run` gives each run a root inside its private directory and a prefix of
//! its own ([`run_prefix`]), and removes what a killed run left ([`reclaim_stale_runs`]).

use std::time::Duration;

use fuzzylight_proto::{Detection, Detections, Header, IntersectionId, LaneIndex, Seconds};
use iceoryx2::prelude::*;

/// Most vehicles one frame carries (a 24-lane intersection with 800 m lanes jammed bumper to
/// bumper holds about 2 600).
pub const MAX_DETECTIONS: usize = 4096;

/// The iceoryx2 service flavour used for the detector path.
pub type DetectorService = ipc_threadsafe::Service;

/// One detected vehicle in shared memory.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("FuzzyLightRawDetection")]
pub struct RawDetection {
    /// Distance to the stop line, metres.
    pub to_stop_line: f64,
    /// Speed, m/s.
    pub speed: f64,
    /// Lane index (entering 0..12, exiting 12..24).
    pub lane: u8,
    /// Padding (zero).
    pub pad: [u8; 7],
}

impl RawDetection {
    const EMPTY: Self = Self {
        to_stop_line: 0.0,
        speed: 0.0,
        lane: 0,
        pad: [0; 7],
    };
}

/// One intersection's detections at one instant, in shared memory.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("FuzzyLightDetectionsFrame")]
pub struct DetectionsFrame {
    /// Sequence number (the world step in simulation).
    pub seq: u64,
    /// Simulation (or device) time, s.
    pub sim_time: f64,
    /// Intersection index.
    pub intersection: u32,
    /// Vehicles used in `vehicles`.
    pub len: u32,
    /// Vehicles the source saw but could not fit.
    pub truncated: u32,
    /// Reserved (zero).
    pub reserved: u32,
    /// The vehicles; only the first `len` are meaningful.
    pub vehicles: [RawDetection; MAX_DETECTIONS],
}

impl DetectionsFrame {
    /// An empty frame.
    pub const EMPTY: Self = Self {
        seq: 0,
        sim_time: 0.0,
        intersection: 0,
        len: 0,
        truncated: 0,
        reserved: 0,
        vehicles: [RawDetection::EMPTY; MAX_DETECTIONS],
    };

    /// Fills the frame from protocol detections; returns the number left out.
    pub fn fill(&mut self, d: &Detections) -> usize {
        let n = d.vehicles.len().min(MAX_DETECTIONS);
        self.seq = d.header.seq;
        self.sim_time = d.header.sim_time.0;
        self.intersection = d.header.intersection.0;
        self.len = n as u32;
        let left_out = d.vehicles.len() - n;
        self.truncated = u32::try_from(left_out).unwrap_or(u32::MAX);
        for (slot, v) in self.vehicles.iter_mut().zip(&d.vehicles) {
            *slot = RawDetection {
                to_stop_line: v.to_stop_line,
                speed: v.speed,
                lane: v.lane.0,
                pad: [0; 7],
            };
        }
        left_out
    }

    /// The protocol detections of this frame (epoch 0: the local path has no handshake);
    /// a corrupt length is clamped to the capacity.
    pub fn to_detections(&self) -> Detections {
        let n = (self.len as usize).min(MAX_DETECTIONS);
        Detections {
            header: Header {
                intersection: IntersectionId(self.intersection),
                seq: self.seq,
                sim_time: Seconds(self.sim_time),
                epoch: 0,
            },
            vehicles: self.vehicles[..n]
                .iter()
                .map(|r| Detection {
                    lane: LaneIndex(r.lane),
                    to_stop_line: r.to_stop_line,
                    speed: r.speed,
                })
                .collect(),
        }
    }
}

/// Why the detector channel failed.
#[derive(Debug, thiserror::Error)]
pub enum DetectorError {
    /// The service name is not a valid iceoryx2 name.
    #[error("detector service name {name:?}: {message}")]
    Name {
        /// The name.
        name: String,
        /// iceoryx2's message.
        message: String,
    },
    /// iceoryx2 refused to create a node, service or port.
    #[error("detector service {name}: {what}: {message}")]
    Setup {
        /// The service.
        name: String,
        /// What was being created.
        what: &'static str,
        /// iceoryx2's message.
        message: String,
    },
    /// Sending or receiving failed.
    #[error("detector service {name}: {what}: {message}")]
    Io {
        /// The service.
        name: String,
        /// What failed.
        what: &'static str,
        /// iceoryx2's message.
        message: String,
    },
}

/// Where one deployment's detector resources live. Both ends of a feed must agree.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetectorConfig {
    /// iceoryx2's root directory (its node and service files). Unset: iceoryx2's default,
    /// `/tmp/iceoryx2/`. A directory only the running user can open keeps those files private.
    pub root: Option<std::path::PathBuf>,
    /// The prefix of the shared-memory names in `/dev/shm` (letters, digits, `_`, `-`, `.`;
    /// at most [`MAX_PREFIX`] bytes). Unset: iceoryx2's default, `iox2_`.
    pub prefix: Option<String>,
}

/// The longest [`DetectorConfig::prefix`].
pub const MAX_PREFIX: usize = 48;

impl DetectorConfig {
    /// Checks the values (the node's configuration: exit 2 on error).
    pub fn validate(&self) -> Result<(), String> {
        self.iceoryx2().map(|_| ())
    }

    /// The iceoryx2 configuration with this root and prefix.
    pub fn iceoryx2(&self) -> Result<Config, String> {
        let mut config = Config::default();
        if let Some(root) = &self.root {
            let Some(text) = root.to_str() else {
                return Err(format!("detector.root {}: not UTF-8", root.display()));
            };
            if !root.is_absolute() {
                return Err(format!("detector.root {text:?}: must be an absolute path"));
            }
            let with_slash = if text.ends_with('/') {
                text.to_owned()
            } else {
                format!("{text}/")
            };
            let path = Path::new(with_slash.as_bytes()).map_err(|e| {
                format!("detector.root {text:?}: not a path iceoryx2 takes ({e:?})")
            })?;
            config.global.set_root_path(&path);
        }
        if let Some(prefix) = &self.prefix {
            let valid = !prefix.is_empty()
                && prefix.len() <= MAX_PREFIX
                && prefix
                    .bytes()
                    .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.'));
            if !valid {
                return Err(format!(
                    "detector.prefix {prefix:?}: 1 to {MAX_PREFIX} letters, digits, '_', '-' or '.'"
                ));
            }
            config.global.prefix = FileName::new(prefix.as_bytes())
                .map_err(|e| format!("detector.prefix {prefix:?}: {e:?}"))?;
        }
        let long = config.global.root_path().len() + config.global.prefix.len();
        if long > MAX_ROOT_AND_PREFIX {
            return Err(format!(
                "detector.root and detector.prefix: {long} bytes together; iceoryx2 puts its \
                 event sockets there, whose paths must fit a Unix socket address: at most \
                 {MAX_ROOT_AND_PREFIX}"
            ));
        }
        Ok(config)
    }
}

/// The prefix `fuzzylight run` gives one run's shared memory: `flrun<pid>x<nonce>_`, so a
/// later run can tell whether the launcher that made a segment is still alive.
pub fn run_prefix(launcher_pid: u32, nonce: u32) -> String {
    format!("flrun{launcher_pid}x{nonce:08x}_")
}

/// The launcher pid of a [`run_prefix`]'d name, if `name` is one.
fn run_prefix_pid(name: &str) -> Option<u32> {
    let rest = name.strip_prefix("flrun")?;
    let (pid, rest) = rest.split_once('x')?;
    let nonce = rest.get(..8)?;
    if !matches!(rest.as_bytes().get(8), Some(&b'_') | None)
        || !nonce.bytes().all(|b| b.is_ascii_hexdigit())
    {
        return None;
    }
    pid.parse().ok()
}

/// Where `fuzzylight run` puts a run's iceoryx2 root: `/tmp/<prefix without its '_'>/`, as
/// short as iceoryx2's own `/tmp/iceoryx2/` because its event sockets live there and a Unix
/// socket's path holds 107 bytes (`<root><prefix><30 digits>.event`).
pub fn run_root(prefix: &str) -> std::path::PathBuf {
    std::path::Path::new(RUN_ROOT_PARENT).join(prefix.trim_end_matches('_'))
}

/// The directory the run roots are made in.
pub const RUN_ROOT_PARENT: &str = "/tmp";

/// The longest root + prefix whose event sockets fit a Unix socket address.
pub const MAX_ROOT_AND_PREFIX: usize = 107 - 37;

/// The shared-memory directory iceoryx2 uses on Linux.
pub const SHM_DIR: &str = "/dev/shm";

/// Removes what runs whose launcher is gone left (killed runs leave theirs: iceoryx2's own
/// reclaim of dead nodes works within one root and prefix, which a new run does not share):
/// this user's segments in `shm_dir` and run roots ([`run_root`]) in `roots_dir`. A name goes
/// only if it has a [`run_prefix`], belongs to the running user and no process has the
/// launcher's pid. Returns the names removed.
pub fn reclaim_stale_runs(shm_dir: &std::path::Path, roots_dir: &std::path::Path) -> Vec<String> {
    let mut removed = reclaim_in(shm_dir, false);
    removed.extend(reclaim_in(roots_dir, true));
    removed
}

fn reclaim_in(dir: &std::path::Path, roots: bool) -> Vec<String> {
    use std::os::unix::fs::MetadataExt;
    // SAFETY: geteuid(2) has no preconditions and cannot fail.
    let uid = unsafe { libc::geteuid() };
    let mut removed = Vec::new();
    let Ok(entries) = std::fs::read_dir(dir) else {
        return removed;
    };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let Some(pid) = run_prefix_pid(&name) else {
            continue;
        };
        // Not followed: a link is not a run's.
        let Ok(meta) = std::fs::symlink_metadata(entry.path()) else {
            continue;
        };
        let kind_ok = if roots { meta.is_dir() } else { meta.is_file() };
        if meta.uid() != uid || !kind_ok || process_alive(pid) {
            continue;
        }
        let gone = if roots {
            std::fs::remove_dir_all(entry.path())
        } else {
            std::fs::remove_file(entry.path())
        };
        if gone.is_ok() {
            removed.push(name);
        }
    }
    removed.sort();
    removed
}

/// Removes the shared memory of one run (`prefix`), e.g. once all its nodes have stopped:
/// iceoryx2 keeps its per-prefix management segment when the last node goes. Returns the
/// names removed.
pub fn remove_run_memory(shm_dir: &std::path::Path, prefix: &str) -> Vec<String> {
    let mut removed = Vec::new();
    let Ok(entries) = std::fs::read_dir(shm_dir) else {
        return removed;
    };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.starts_with(prefix) && std::fs::remove_file(entry.path()).is_ok() {
            removed.push(name);
        }
    }
    removed.sort();
    removed
}

/// Closes this user's shared memory of `prefix` to other users (mode 0600): iceoryx2 makes its
/// per-prefix management segment readable and writable by everyone (for multi-user setups);
/// a run's own prefix needs no such sharing. Returns the names changed.
pub fn close_run_memory(shm_dir: &std::path::Path, prefix: &str) -> Vec<String> {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    // SAFETY: geteuid(2) has no preconditions and cannot fail.
    let uid = unsafe { libc::geteuid() };
    let mut changed = Vec::new();
    let Ok(entries) = std::fs::read_dir(shm_dir) else {
        return changed;
    };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let Ok(meta) = entry.metadata() else { continue };
        if !name.starts_with(prefix) || meta.uid() != uid || meta.mode() & 0o077 == 0 {
            continue;
        }
        let perms = std::fs::Permissions::from_mode(meta.mode() & 0o700);
        if std::fs::set_permissions(entry.path(), perms).is_ok() {
            changed.push(name);
        }
    }
    changed
}

fn process_alive(pid: u32) -> bool {
    let Ok(pid) = libc::pid_t::try_from(pid) else {
        return false;
    };
    // SAFETY: kill(2) with signal 0 sends nothing; it only checks that the pid exists.
    let r = unsafe { libc::kill(pid, 0) };
    r == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
}

struct Services {
    node: Node<DetectorService>,
    data: iceoryx2::service::port_factory::publish_subscribe::PortFactory<
        DetectorService,
        DetectionsFrame,
        (),
    >,
    event: iceoryx2::service::port_factory::event::PortFactory<DetectorService>,
}

fn open_services(name: &str, where_: &DetectorConfig) -> Result<Services, DetectorError> {
    let setup = |what: &'static str| move |e: &dyn std::fmt::Debug| setup_error(name, what, e);
    let service_name: ServiceName = name.try_into().map_err(|e| DetectorError::Name {
        name: name.to_owned(),
        message: format!("{e:?}"),
    })?;
    let config = where_.iceoryx2().map_err(|message| DetectorError::Setup {
        name: name.to_owned(),
        what: "the detector configuration",
        message,
    })?;
    let node = NodeBuilder::new()
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<DetectorService>()
        .map_err(|e| setup("creating the iceoryx2 node")(&e))?;
    // A prefix of a deployment's own needs none of the sharing iceoryx2 gives the management
    // segment it has just made (world-writable): close it to other users at once.
    if let Some(prefix) = &where_.prefix {
        close_run_memory(std::path::Path::new(SHM_DIR), prefix);
    }
    // Ports left behind by a killed process would otherwise count against the limits.
    let _ = node.try_cleanup_dead_nodes();
    let data = node
        .service_builder(&service_name)
        .publish_subscribe::<DetectionsFrame>()
        .enable_safe_overflow(true)
        .subscriber_max_buffer_size(fuzzylight_proto::lockstep::MAX_FRAMES_PER_ROUND as usize)
        .subscriber_max_borrowed_samples(2)
        .history_size(1)
        .max_publishers(4)
        .max_subscribers(4)
        .max_nodes(16)
        .open_or_create()
        .map_err(|e| setup("opening the publish-subscribe service")(&e))?;
    let event = node
        .service_builder(&service_name)
        .event()
        .max_notifiers(4)
        .max_listeners(4)
        .max_nodes(16)
        .open_or_create()
        .map_err(|e| setup("opening the event service")(&e))?;
    Ok(Services { node, data, event })
}

fn setup_error(name: &str, what: &'static str, e: &dyn std::fmt::Debug) -> DetectorError {
    DetectorError::Setup {
        name: name.to_owned(),
        what,
        message: format!("{e:?}"),
    }
}

/// The writing end: a detector source for one intersection.
pub struct DetectorFeed {
    name: String,
    publisher: iceoryx2::port::publisher::Publisher<DetectorService, DetectionsFrame, ()>,
    notifier: iceoryx2::port::notifier::Notifier<DetectorService>,
    _services: Services,
}

impl DetectorFeed {
    /// Opens (or creates) the feed `name`, its resources where `config` says.
    pub fn open(name: &str, config: &DetectorConfig) -> Result<Self, DetectorError> {
        let services = open_services(name, config)?;
        let err = |what, e: &dyn std::fmt::Debug| setup_error(name, what, e);
        let publisher = services
            .data
            .publisher_builder()
            .max_loaned_samples(2)
            .create()
            .map_err(|e| err("creating the publisher", &e))?;
        let notifier = services
            .event
            .notifier_builder()
            .create()
            .map_err(|e| err("creating the notifier", &e))?;
        Ok(Self {
            name: name.to_owned(),
            publisher,
            notifier,
            _services: services,
        })
    }

    /// Writes one frame and wakes the readers; returns the vehicles left out for capacity.
    pub fn publish(&self, detections: &Detections) -> Result<usize, DetectorError> {
        let io = |what: &'static str, e: &dyn std::fmt::Debug| DetectorError::Io {
            name: self.name.clone(),
            what,
            message: format!("{e:?}"),
        };
        let mut frame = Box::new(DetectionsFrame::EMPTY);
        let left_out = frame.fill(detections);
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| io("loaning a sample", &e))?;
        let sample = sample.write_payload(*frame);
        sample.send().map_err(|e| io("sending", &e))?;
        self.notifier.notify().map_err(|e| io("notifying", &e))?;
        Ok(left_out)
    }
}

/// The reading end: the sensor node's side of one intersection's feed.
pub struct DetectorReader {
    name: String,
    subscriber: iceoryx2::port::subscriber::Subscriber<DetectorService, DetectionsFrame, ()>,
    listener: iceoryx2::port::listener::Listener<DetectorService>,
    services: Services,
}

impl DetectorReader {
    /// Opens (or creates) the feed `name`, its resources where `config` says.
    pub fn open(name: &str, config: &DetectorConfig) -> Result<Self, DetectorError> {
        let services = open_services(name, config)?;
        let err = |what, e: &dyn std::fmt::Debug| setup_error(name, what, e);
        let subscriber = services
            .data
            .subscriber_builder()
            .create()
            .map_err(|e| err("creating the subscriber", &e))?;
        let listener = services
            .event
            .listener_builder()
            .create()
            .map_err(|e| err("creating the listener", &e))?;
        Ok(Self {
            name: name.to_owned(),
            subscriber,
            listener,
            services,
        })
    }

    /// Waits up to `timeout` for a wake-up, then returns every frame received (possibly none).
    /// Blocking: call it from a dedicated thread.
    pub fn wait(&self, timeout: Duration) -> Result<Vec<Detections>, DetectorError> {
        let io = |what: &'static str, e: &dyn std::fmt::Debug| DetectorError::Io {
            name: self.name.clone(),
            what,
            message: format!("{e:?}"),
        };
        let mut out = Vec::new();
        // Drain first: a frame may have arrived before we started waiting (history, races).
        self.drain(&mut out).map_err(|e| io("receiving", &e))?;
        if out.is_empty() {
            self.listener
                .timed_wait(|_| {}, timeout)
                .map_err(|e| io("waiting for an event", &e))?;
            self.drain(&mut out).map_err(|e| io("receiving", &e))?;
        } else {
            // Consume pending wake-ups so the next wait does not return at once for nothing.
            let _ = self.listener.try_wait(|_| {});
        }
        Ok(out)
    }

    fn drain(&self, out: &mut Vec<Detections>) -> Result<(), iceoryx2::port::ReceiveError> {
        while let Some(sample) = self.subscriber.receive()? {
            out.push(sample.payload().to_detections());
        }
        Ok(())
    }

    /// Removes the resources of dead iceoryx2 nodes (e.g. a killed detector source).
    pub fn cleanup_dead_nodes(&self) {
        let _ = self.services.node.try_cleanup_dead_nodes();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(n: usize) -> Detections {
        Detections {
            header: Header {
                intersection: IntersectionId(3),
                seq: 45,
                sim_time: Seconds(45.0),
                epoch: 0,
            },
            vehicles: (0..n)
                .map(|k| Detection {
                    lane: LaneIndex((k % 24) as u8),
                    to_stop_line: k as f64 * 0.5,
                    speed: 1.25,
                })
                .collect(),
        }
    }

    #[test]
    fn frames_round_trip_and_truncate_at_capacity() {
        let mut f = Box::new(DetectionsFrame::EMPTY);
        let d = sample(10);
        assert_eq!(f.fill(&d), 0);
        assert_eq!(f.to_detections(), d);
        let big = sample(MAX_DETECTIONS + 5);
        assert_eq!(f.fill(&big), 5);
        assert_eq!(f.truncated, 5);
        assert_eq!(f.to_detections().vehicles.len(), MAX_DETECTIONS);
    }

    #[test]
    fn a_corrupt_length_is_clamped() {
        let mut f = Box::new(DetectionsFrame::EMPTY);
        f.len = u32::MAX;
        assert_eq!(f.to_detections().vehicles.len(), MAX_DETECTIONS);
    }

    #[test]
    fn feed_to_reader_in_a_root_and_prefix_of_their_own() {
        use std::os::unix::fs::MetadataExt;
        let root = std::env::temp_dir().join(format!("flrun{}x0000feed", std::process::id()));
        std::fs::create_dir_all(&root).unwrap();
        let prefix = run_prefix(std::process::id(), 0xfeed);
        let config = DetectorConfig {
            root: Some(root.clone()),
            prefix: Some(prefix.clone()),
        };
        let name = format!(
            "fuzzylight/run-{}-123456789/detector/11",
            std::process::id()
        );
        let feed = DetectorFeed::open(&name, &config).unwrap();
        let reader = DetectorReader::open(&name, &config).unwrap();
        let d = sample(9);
        feed.publish(&d).unwrap();
        assert_eq!(reader.wait(Duration::from_secs(5)).unwrap(), vec![d]);
        let shm = std::path::Path::new(SHM_DIR);
        let ours: Vec<_> = std::fs::read_dir(shm)
            .unwrap()
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
            .collect();
        assert!(!ours.is_empty(), "no segment under /dev/shm/{prefix}*");
        for e in &ours {
            let mode = e.metadata().unwrap().mode() & 0o777;
            assert_eq!(mode & 0o077, 0, "{:?} has mode {mode:o}", e.file_name());
        }
        drop((feed, reader));
        remove_run_memory(shm, &prefix);
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn only_a_dead_launchers_run_prefix_is_reclaimed() {
        assert_eq!(run_prefix_pid(&run_prefix(4242, 7)), Some(4242));
        assert_eq!(run_prefix_pid("iox2_abc"), None);
        assert_eq!(run_prefix_pid("flrun12x123_"), None);
        let dir = std::env::temp_dir().join(format!("fuzzylight-shm-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // pid 2^22 + 1 is above Linux's pid_max limit: no such process.
        let dead = format!("{}data", run_prefix(4_194_305, 1));
        let alive = format!("{}data", run_prefix(std::process::id(), 1));
        for n in [&dead, &alive, &"iox2_other".to_owned()] {
            std::fs::write(dir.join(n), b"x").unwrap();
        }
        let roots = dir.join("roots");
        let dead_root = run_root(&run_prefix(4_194_305, 2));
        let dead_root = roots.join(dead_root.file_name().unwrap());
        std::fs::create_dir_all(dead_root.join("nodes")).unwrap();
        let removed = reclaim_stale_runs(&dir, &roots);
        assert_eq!(
            removed,
            vec![dead.clone(), "flrun4194305x00000002".to_owned()]
        );
        assert!(!dead_root.exists());
        assert!(dir.join(&alive).exists() && dir.join("iox2_other").exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn feed_to_reader_through_shared_memory() {
        let name = format!("fuzzylight/unit-{}/detector/3", std::process::id());
        let reader = DetectorReader::open(&name, &DetectorConfig::default()).unwrap();
        let feed = DetectorFeed::open(&name, &DetectorConfig::default()).unwrap();
        let d = sample(7);
        feed.publish(&d).unwrap();
        let got = reader.wait(Duration::from_secs(5)).unwrap();
        assert_eq!(got, vec![d]);
    }
}
