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

struct Services {
    node: Node<DetectorService>,
    data: iceoryx2::service::port_factory::publish_subscribe::PortFactory<
        DetectorService,
        DetectionsFrame,
        (),
    >,
    event: iceoryx2::service::port_factory::event::PortFactory<DetectorService>,
}

fn open_services(name: &str) -> Result<Services, DetectorError> {
    let setup = |what: &'static str| move |e: &dyn std::fmt::Debug| setup_error(name, what, e);
    let service_name: ServiceName = name.try_into().map_err(|e| DetectorError::Name {
        name: name.to_owned(),
        message: format!("{e:?}"),
    })?;
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<DetectorService>()
        .map_err(|e| setup("creating the iceoryx2 node")(&e))?;
    // Ports left behind by a killed process would otherwise count against the limits.
    let _ = node.try_cleanup_dead_nodes();
    let data = node
        .service_builder(&service_name)
        .publish_subscribe::<DetectionsFrame>()
        .enable_safe_overflow(true)
        .subscriber_max_buffer_size(8)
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
    /// Opens (or creates) the feed `name`.
    pub fn open(name: &str) -> Result<Self, DetectorError> {
        let services = open_services(name)?;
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
    /// Opens (or creates) the feed `name`.
    pub fn open(name: &str) -> Result<Self, DetectorError> {
        let services = open_services(name)?;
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
    fn feed_to_reader_through_shared_memory() {
        let name = format!("fuzzylight/unit-{}/detector/3", std::process::id());
        let reader = DetectorReader::open(&name).unwrap();
        let feed = DetectorFeed::open(&name).unwrap();
        let d = sample(7);
        feed.publish(&d).unwrap();
        let got = reader.wait(Duration::from_secs(5)).unwrap();
        assert_eq!(got, vec![d]);
    }
}
