//! One intersection's sensor as a state machine: the handshake with its controller, then per
//! observation the messages it sends (the baselines' features and/or the measurement y = A·X).
//! The in-process experiments and the sensor-node binary both drive this type, so they send
//! exactly the same bytes.

use fuzzylight_proto::auth::{self, AuthError, Key, MessageKey};
use fuzzylight_proto::{
    Detection, Envelope, HandshakeReply, HandshakeRequest, Header, IntersectionId, MatrixSpec,
    Message, Seconds, SensingMatrix, SensorLayout,
};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::features::{FeatureConfig, compute_features_with};
use crate::sparse::{SparseConfig, SparseError, build_x, measurement};

/// Which streams a sensor sends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Streams {
    /// Only the baselines' features.
    Features,
    /// Only the compressed measurement y (FuzzyLight).
    Measurement,
    /// Both.
    Both,
}

/// A sensor's configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorConfig {
    /// The sparse matrix geometry (effective range, cell length).
    pub sparse: SparseConfig,
    /// How the baselines' features are computed.
    pub features: FeatureConfig,
    /// Which streams to send.
    pub streams: Streams,
    /// Seed of the handshake nonces (every random choice comes from a configured seed).
    pub nonce_seed: u64,
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self {
            sparse: SparseConfig::default(),
            features: FeatureConfig::default(),
            streams: Streams::Both,
            nonce_seed: 0,
        }
    }
}

/// Why the sensor cannot start or cannot take a handshake.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SensorError {
    /// The layout is unusable.
    #[error(transparent)]
    Layout(#[from] fuzzylight_proto::layout::LayoutError),
    /// The sparse config is unusable.
    #[error(transparent)]
    Sparse(#[from] SparseError),
    /// The reply is for another intersection or another shape.
    #[error(
        "handshake reply for {intersection} (n = {n}, m = {m}) does not fit sensor {own} (n = {own_n}, m = {own_m})"
    )]
    ReplyMismatch {
        /// Intersection in the reply.
        intersection: IntersectionId,
        /// n in the reply.
        n: u16,
        /// m in the reply.
        m: u16,
        /// This sensor's intersection.
        own: IntersectionId,
        /// This sensor's n.
        own_n: u16,
        /// This sensor's m.
        own_m: u16,
    },
    /// The reply carries no seed (a keyed handshake this sensor has no key for).
    #[error("handshake reply for epoch {0} carries no seed and this sensor has no key")]
    NoSeed(u32),
    /// The reply's spec does not make a matrix.
    #[error(transparent)]
    Matrix(#[from] fuzzylight_proto::MatrixError),
    /// A keyed sensor got a plain reply, or a sealed reply that does not verify against its
    /// key and its latest request.
    #[error("handshake reply refused: {0}")]
    Auth(AuthError),
    /// Not a handshake reply.
    #[error("not a handshake reply")]
    NotAReply,
    /// The matrix generated here does not match the controller's fingerprint.
    #[error(
        "handshake epoch {0}: the fingerprint of A generated here differs from the controller's"
    )]
    FingerprintMismatch(u32),
}

/// What the sensor has seen so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SensorStats {
    /// Observations processed.
    pub observations: u64,
    /// Measurements not sent because no handshake had completed.
    pub measurements_without_matrix: u64,
    /// Waiting detections counted into X, summed over observations.
    pub counted: u64,
    /// Detections skipped as unusable (unknown lane, out of range, non-finite).
    pub rejected: u64,
    /// Messages of a keyed sensor not sent because no handshake had completed.
    pub unsealed_dropped: u64,
}

/// One intersection's sensor.
#[derive(Debug, Clone)]
pub struct SensorPipeline {
    id: IntersectionId,
    layout: SensorLayout,
    /// The layout's [`crate::features::movement_shares`], computed once.
    shares: Vec<u32>,
    config: SensorConfig,
    cells: u16,
    matrix: Option<SensingMatrix>,
    handshakes: u64,
    stats: SensorStats,
    /// A keyed sensor's key, its latest request's nonce and the epoch's message key.
    key: Option<Key>,
    last_nonce: [u8; 16],
    message_key: Option<MessageKey>,
}

impl SensorPipeline {
    /// A sensor for intersection `id` with this layout.
    pub fn new(
        id: IntersectionId,
        layout: SensorLayout,
        config: SensorConfig,
    ) -> Result<Self, SensorError> {
        layout.validate()?;
        let cells = config.sparse.cells()?;
        let cells = u16::try_from(cells).map_err(|_| SparseError::NotWholeCells {
            effective_range: config.sparse.effective_range,
            cell: config.sparse.cell,
            ratio: cells as f64,
        })?;
        Ok(Self {
            id,
            shares: crate::features::movement_shares(&layout),
            layout,
            config,
            cells,
            matrix: None,
            handshakes: 0,
            stats: SensorStats::default(),
            key: None,
            last_nonce: [0; 16],
            message_key: None,
        })
    }

    /// Makes this a keyed sensor: its handshake is sealed and derives A's seed from the key
    /// and both nonces, and every message it sends is sealed with the epoch's key.
    pub fn with_key(mut self, key: Key) -> Self {
        self.key = Some(key);
        self
    }

    /// The intersection.
    pub fn id(&self) -> IntersectionId {
        self.id
    }

    /// The layout.
    pub fn layout(&self) -> &SensorLayout {
        &self.layout
    }

    /// The current epoch, once a handshake has completed.
    pub fn epoch(&self) -> Option<u32> {
        self.matrix.as_ref().map(|a| a.spec().epoch)
    }

    /// Counters.
    pub fn stats(&self) -> SensorStats {
        self.stats
    }

    /// The next handshake request; its nonce comes from the configured seed, the intersection
    /// and the number of handshakes so far.
    pub fn handshake_request(&mut self) -> HandshakeRequest {
        let mut seed = [0u8; 32];
        seed[..8].copy_from_slice(&self.config.nonce_seed.to_le_bytes());
        seed[8..12].copy_from_slice(&self.id.0.to_le_bytes());
        seed[12..20].copy_from_slice(&self.handshakes.to_le_bytes());
        seed[20..].copy_from_slice(b"sensornonce\0");
        let mut rng = ChaCha8Rng::from_seed(seed);
        let mut sensor_nonce = [0u8; 16];
        rng.fill_bytes(&mut sensor_nonce);
        self.handshakes += 1;
        self.last_nonce = sensor_nonce;
        HandshakeRequest {
            intersection: self.id,
            n: self.layout.entering.len() as u16,
            m: self.cells,
            sensor_nonce,
        }
    }

    /// The next handshake request as it travels: plain, or sealed by a keyed sensor.
    pub fn handshake_message(&mut self) -> Envelope {
        let request = Message::HandshakeRequest(self.handshake_request());
        match &self.key {
            None => Envelope::Plain(request),
            Some(key) => {
                let hk = MessageKey::handshake(key, self.id);
                Envelope::Sealed(auth::seal(&hk, &request, b""))
            }
        }
    }

    /// Takes the controller's reply as it arrives: plain for an unkeyed sensor; sealed to the
    /// latest request's nonce for a keyed one, whose seed of A is derived here.
    pub fn accept_handshake_message(&mut self, message: &Envelope) -> Result<(), SensorError> {
        let Some(key) = self.key.clone() else {
            return match message {
                Envelope::Plain(Message::HandshakeReply(r)) => self.accept_handshake(r),
                _ => Err(SensorError::NotAReply),
            };
        };
        let Envelope::Sealed(sealed) = message else {
            return Err(SensorError::Auth(AuthError::Unauthenticated));
        };
        let hk = MessageKey::handshake(&key, self.id);
        let reply = match auth::open(&hk, sealed, &self.last_nonce) {
            Ok(Message::HandshakeReply(r)) => r,
            Ok(_) => return Err(SensorError::NotAReply),
            Err(e) => return Err(SensorError::Auth(e)),
        };
        let seed = auth::matrix_seed(
            &key,
            self.id,
            reply.epoch,
            &self.last_nonce,
            &reply.controller_nonce,
        );
        self.accept_reply_with_seed(&reply, seed)?;
        self.message_key = Some(MessageKey::for_epoch(&key, self.id, reply.epoch));
        Ok(())
    }

    /// Takes the controller's reply: generates A and checks its fingerprint. On error the
    /// previous matrix (if any) stays in use.
    pub fn accept_handshake(&mut self, reply: &HandshakeReply) -> Result<(), SensorError> {
        let seed = reply.seed.ok_or(SensorError::NoSeed(reply.epoch))?;
        self.accept_reply_with_seed(reply, seed)
    }

    fn accept_reply_with_seed(
        &mut self,
        reply: &HandshakeReply,
        seed: u64,
    ) -> Result<(), SensorError> {
        let own_n = self.layout.entering.len() as u16;
        if reply.intersection != self.id || reply.n != own_n || reply.m != self.cells {
            return Err(SensorError::ReplyMismatch {
                intersection: reply.intersection,
                n: reply.n,
                m: reply.m,
                own: self.id,
                own_n,
                own_m: self.cells,
            });
        }
        let spec = MatrixSpec {
            z: reply.z,
            n: reply.n,
            m: reply.m,
            epoch: reply.epoch,
            seed,
        };
        let a = SensingMatrix::generate(spec)?;
        if a.fingerprint() != reply.fingerprint {
            return Err(SensorError::FingerprintMismatch(reply.epoch));
        }
        self.matrix = Some(a);
        Ok(())
    }

    /// The messages for one observation. `step` (the world step, or a sample counter on a
    /// roadside unit) is the sequence number, so the channel's keyed noise is the same however
    /// often a node samples.
    pub fn process(
        &mut self,
        step: u64,
        sim_time: Seconds,
        detections: &[Detection],
    ) -> Vec<Envelope> {
        self.stats.observations += 1;
        let header = Header {
            intersection: self.id,
            seq: step,
            sim_time,
            epoch: self.epoch().unwrap_or(0),
        };
        let mut out = Vec::with_capacity(2);
        if matches!(self.config.streams, Streams::Features | Streams::Both) {
            out.push(Message::Features(compute_features_with(
                header,
                detections,
                &self.layout,
                &self.shares,
                &self.config.features,
            )));
        }
        if matches!(self.config.streams, Streams::Measurement | Streams::Both) {
            match &self.matrix {
                None => self.stats.measurements_without_matrix += 1,
                Some(a) => {
                    // The config and lane count were validated in `new`, so X always builds;
                    // `measurement` only fails on a shape mismatch that the handshake excludes.
                    if let Ok((x, stats)) = build_x(
                        detections,
                        self.layout.entering.len(),
                        self.layout.exiting.len(),
                        &self.config.sparse,
                    ) {
                        self.stats.counted += u64::from(stats.counted);
                        self.stats.rejected +=
                            u64::from(stats.unknown_lane + stats.out_of_range + stats.non_finite);
                        if let Ok(m) = measurement(header, a, &x) {
                            out.push(Message::Measurement(m));
                        }
                    }
                }
            }
        }
        if self.key.is_some() {
            let Some(mk) = &self.message_key else {
                self.stats.unsealed_dropped += out.len() as u64;
                return Vec::new();
            };
            return out
                .iter()
                .map(|m| Envelope::Sealed(auth::seal(mk, m, b"")))
                .collect();
        }
        out.into_iter().map(Envelope::Plain).collect()
    }
}
