//! One intersection's controller as a state machine: it answers its sensor's handshake, takes
//! the sensor's messages (rejecting what does not belong to it), and when a decision is due turns
//! the newest data into a phase request. The in-process experiments and the controller-node
//! binary both drive this type, so they decide identically.

use fuzzylight_proto::auth::{self, AuthError, Gate, Key, MessageKey, ReplayWindow};
use fuzzylight_proto::{
    Envelope, Features, HandshakeReply, HandshakeRequest, Header, IntersectionId, MatrixSpec,
    Measurement, Message, PhaseRequest, Seconds, SensingMatrix, SensorLayout, SignalStatus,
};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::baselines::{Baseline, BaselineConfig, BaselineKind};
use crate::duration::Agent;
use crate::fuzzylight::{DurationContext, FuzzyConfig, FuzzyLight, Variant};

/// A strategy by its command-line name (`max-pressure`, `fuzzylight`, ...): the one home of the
/// names the bench, the launcher, the controller node and its config files use. Parsed once
/// (`FromStr`, serde as the name, clap's `ValueEnum` with the `cli` feature).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NamedStrategy {
    /// A baseline on the fixed grid.
    Baseline(BaselineKind),
    /// FuzzyLight or an ablation.
    FuzzyLight(Variant),
}

/// A name that is no strategy.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown strategy {name:?} (known: {known})")]
pub struct UnknownStrategy {
    /// The name given.
    pub name: String,
    /// The known names, comma-separated.
    pub known: String,
}

impl NamedStrategy {
    /// Every strategy: the baselines, then FuzzyLight and its ablations.
    pub const ALL: [Self; 10] = [
        Self::Baseline(BaselineKind::FixedTime),
        Self::Baseline(BaselineKind::MaxPressure),
        Self::Baseline(BaselineKind::EfficientMp),
        Self::Baseline(BaselineKind::AdvancedMp),
        Self::FuzzyLight(Variant::Full),
        Self::FuzzyLight(Variant::Plus),
        Self::FuzzyLight(Variant::Cycle),
        Self::FuzzyLight(Variant::Phase),
        Self::FuzzyLight(Variant::Raw),
        Self::FuzzyLight(Variant::NoAttention),
    ];

    /// Parses a strategy name.
    pub fn from_name(name: &str) -> Result<Self, UnknownStrategy> {
        Self::ALL
            .into_iter()
            .find(|s| s.name() == name)
            .ok_or_else(|| UnknownStrategy {
                name: name.to_owned(),
                known: Self::ALL.map(Self::name).join(", "),
            })
    }

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Baseline(kind) => kind.name(),
            Self::FuzzyLight(v) => v.name(),
        }
    }

    /// True for a FuzzyLight variant whose greens come from the DDPG actor.
    pub fn needs_agent(self) -> bool {
        matches!(self, Self::FuzzyLight(v) if v.learns())
    }

    /// True when the strategy decides on the measurements y (FuzzyLight), false when on the
    /// per-lane features (the baselines): what its sensor must send.
    pub fn reads_measurements(self) -> bool {
        matches!(self, Self::FuzzyLight(_))
    }
}

impl std::fmt::Display for NamedStrategy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for NamedStrategy {
    type Err = UnknownStrategy;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::from_name(s)
    }
}

impl Serialize for NamedStrategy {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> Deserialize<'de> for NamedStrategy {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let name = String::deserialize(d)?;
        Self::from_name(&name).map_err(serde::de::Error::custom)
    }
}

#[cfg(feature = "cli")]
impl clap::ValueEnum for NamedStrategy {
    fn value_variants<'a>() -> &'a [Self] {
        &Self::ALL
    }
    fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
        Some(clap::builder::PossibleValue::new(self.name()))
    }
}

/// How the controller's side of the handshake makes the sensing matrix.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MatrixConfig {
    /// Rows of A for an intersection of `z_lanes` entering lanes (METHOD.md's 20 for the
    /// benchmark's 12). The number of measurements scales with the lanes: an intersection of
    /// n entering lanes gets z(n) = ⌈z · n / z_lanes⌉ rows ([`MatrixConfig::rows`]).
    pub z: u16,
    /// The lane count `z` is given for (12).
    pub z_lanes: u16,
    /// Seed from which each epoch's seed of A is derived (with the intersection and epoch).
    pub seed: u64,
}

impl Default for MatrixConfig {
    fn default() -> Self {
        Self {
            z: 20,
            z_lanes: 12,
            seed: 0,
        }
    }
}

impl MatrixConfig {
    /// Rows of A for an intersection of `n` entering lanes: ⌈z · n / z_lanes⌉, at least 1
    /// (z itself when `z_lanes` is 0).
    pub fn rows(&self, n: u16) -> u16 {
        if self.z_lanes == 0 {
            return self.z.max(1);
        }
        let (z, n, k) = (u32::from(self.z), u32::from(n), u32::from(self.z_lanes));
        u16::try_from((z * n).div_ceil(k).max(1)).unwrap_or(u16::MAX)
    }
}

/// The decision strategy.
#[derive(Debug, Clone, PartialEq)]
// A configuration value, built once per controller and moved rarely: its size does not matter.
#[allow(clippy::large_enum_variant)]
pub enum StrategyConfig {
    /// A baseline on the fixed decision grid.
    Baseline(BaselineKind, BaselineConfig),
    /// FuzzyLight or one of its ablations.
    FuzzyLight(Variant, FuzzyConfig),
}

/// A controller's configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct ControllerConfig {
    /// The sensing matrix.
    pub matrix: MatrixConfig,
    /// The strategy.
    pub strategy: StrategyConfig,
    /// Steps between decisions of the fixed-grid strategies (the reference protocol's 15).
    pub decision_steps: u64,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            matrix: MatrixConfig::default(),
            strategy: StrategyConfig::Baseline(
                BaselineKind::MaxPressure,
                BaselineConfig::default(),
            ),
            decision_steps: 15,
        }
    }
}

/// Why a message was not accepted. Each is counted; none stops the controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, thiserror::Error)]
pub enum Rejection {
    /// About another intersection.
    #[error("message for {0}, not this controller's intersection")]
    WrongIntersection(IntersectionId),
    /// From an epoch other than the current one (or before any handshake).
    #[error("measurement of epoch {found}, current epoch {current:?}")]
    WrongEpoch {
        /// Epoch in the message.
        found: u32,
        /// Current epoch, if any.
        current: Option<u32>,
    },
    /// Made with another sensing matrix.
    #[error("measurement fingerprint does not match A of the current epoch")]
    FingerprintMismatch,
    /// Wrong dimensions.
    #[error("message has the wrong dimensions")]
    BadShape,
    /// NaN or infinity in the values.
    #[error("message carries non-finite values")]
    NonFinite,
    /// Not newer than the newest accepted message of its stream.
    #[error("sequence number {found} not newer than {newest}")]
    Stale {
        /// Sequence number of the message.
        found: u64,
        /// Newest accepted.
        newest: u64,
    },
    /// A message kind a controller does not take.
    #[error("unexpected message kind")]
    UnexpectedKind,
    /// A plain message where this keyed controller requires a tag (or a sealed one where it
    /// has no key).
    #[error("message without a valid authentication for this controller")]
    Unauthenticated,
    /// The authentication tag does not verify (or the sealed fields disagree with the body).
    #[error("bad authentication tag")]
    BadTag,
    /// A sequence number already accepted in this epoch.
    #[error("sequence number {0} already seen (replay)")]
    Replayed(u64),
}

impl Rejection {
    /// Number of kinds.
    pub const KINDS: usize = 10;

    /// A short name per kind, in the order of [`ControllerStats::rejected`].
    pub const NAMES: [&'static str; Self::KINDS] = [
        "wrong_intersection",
        "wrong_epoch",
        "fingerprint_mismatch",
        "bad_shape",
        "non_finite",
        "stale",
        "unexpected_kind",
        "unauthenticated",
        "bad_tag",
        "replayed",
    ];

    fn index(&self) -> usize {
        match self {
            Rejection::WrongIntersection(_) => 0,
            Rejection::WrongEpoch { .. } => 1,
            Rejection::FingerprintMismatch => 2,
            Rejection::BadShape => 3,
            Rejection::NonFinite => 4,
            Rejection::Stale { .. } => 5,
            Rejection::UnexpectedKind => 6,
            Rejection::Unauthenticated => 7,
            Rejection::BadTag => 8,
            Rejection::Replayed(_) => 9,
        }
    }
}

/// Counters of a controller.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ControllerStats {
    /// Messages accepted.
    pub accepted: u64,
    /// Messages rejected, by reason (in the order of [`Rejection::NAMES`]).
    pub rejected: [u64; Rejection::KINDS],
    /// Decisions taken.
    pub decisions: u64,
    /// Handshakes answered.
    pub handshakes: u64,
}

impl ControllerStats {
    fn count(&mut self, r: &Rejection) {
        self.rejected[r.index()] += 1;
    }

    /// Rejections of one kind.
    pub fn rejected_of(&self, name: &str) -> u64 {
        Rejection::NAMES
            .iter()
            .position(|n| *n == name)
            .map_or(0, |i| self.rejected[i])
    }

    /// All rejections.
    pub fn rejected_total(&self) -> u64 {
        self.rejected.iter().sum()
    }
}

enum Strategy {
    Baseline(Baseline),
    /// The strategy, and the agent of a controller that owns one (on a roadside unit).
    FuzzyLight(Box<FuzzyLight>, Option<Box<Agent>>),
}

/// One intersection's controller.
pub struct ControllerPipeline {
    id: IntersectionId,
    layout: SensorLayout,
    config: ControllerConfig,
    strategy: Strategy,
    matrix: Option<SensingMatrix>,
    epoch: u32,
    features: Option<Features>,
    measurement: Option<Measurement>,
    stats: ControllerStats,
    /// The pre-shared key of a keyed pair, the current epoch's message key, and the replay
    /// windows of the measurement and feature streams in this epoch.
    key: Option<Key>,
    message_key: Option<MessageKey>,
    windows: [ReplayWindow; 2],
    /// The latest handshake's sensor nonce and reply.
    last_handshake: Option<([u8; 16], HandshakeReply)>,
    /// A keyed controller's gate for the signal status the world publishes.
    status_gate: Option<Gate>,
}

impl ControllerPipeline {
    /// A controller for intersection `id`; the layout must validate.
    pub fn new(
        id: IntersectionId,
        layout: SensorLayout,
        config: ControllerConfig,
    ) -> Result<Self, fuzzylight_proto::layout::LayoutError> {
        layout.validate()?;
        let strategy = match &config.strategy {
            StrategyConfig::Baseline(kind, cfg) => {
                Strategy::Baseline(Baseline::new(*kind, cfg.clone(), &layout))
            }
            StrategyConfig::FuzzyLight(variant, cfg) => Strategy::FuzzyLight(
                Box::new(FuzzyLight::new(*variant, cfg.clone(), &layout)),
                None,
            ),
        };
        Ok(Self {
            id,
            layout,
            config,
            strategy,
            matrix: None,
            epoch: 0,
            features: None,
            measurement: None,
            stats: ControllerStats::default(),
            key: None,
            message_key: None,
            windows: [ReplayWindow::default(); 2],
            last_handshake: None,
            status_gate: None,
        })
    }

    /// Makes this a keyed controller: the handshake derives the seed of A from `key` and the
    /// nonces (it never travels), handshake messages and sensor data must carry a valid tag,
    /// and replays are refused.
    pub fn with_key(mut self, key: Key) -> Self {
        self.status_gate = Some(Gate::world(&key, self.id));
        self.key = Some(key);
        self
    }

    /// The signal's status as the world sent it: plain to an unkeyed controller, sealed with
    /// the world's key to a keyed one (a retransmitted step passes again, an older one is a
    /// replay). Rejections are counted.
    pub fn open_status(&mut self, message: &Envelope) -> Result<SignalStatus, Rejection> {
        let result = self.check_status(message);
        if let Err(r) = &result {
            self.stats.count(r);
        }
        result
    }

    fn check_status(&mut self, message: &Envelope) -> Result<SignalStatus, Rejection> {
        let opened;
        let message = match (&mut self.status_gate, message) {
            (None, Envelope::Sealed(_)) => {
                return Err(Rejection::Unauthenticated);
            }
            (None, Envelope::Plain(message)) => message,
            (Some(gate), message) => {
                opened = gate.admit(message).map_err(|e| match e {
                    AuthError::Unauthenticated => Rejection::Unauthenticated,
                    AuthError::Replayed(seq) => Rejection::Replayed(seq),
                    AuthError::TooOld { seq, newest } => Rejection::Stale { found: seq, newest },
                    AuthError::WrongKey { found_id, .. } if found_id != self.id => {
                        Rejection::WrongIntersection(found_id)
                    }
                    AuthError::WrongKey { .. }
                    | AuthError::BadTag
                    | AuthError::Body(_)
                    | AuthError::Mismatch => Rejection::BadTag,
                })?;
                opened.message()
            }
        };
        match message {
            Message::SignalStatus(s) if s.header.intersection == self.id => Ok(*s),
            Message::SignalStatus(s) => Err(Rejection::WrongIntersection(s.header.intersection)),
            _ => Err(Rejection::UnexpectedKind),
        }
    }

    /// The current epoch (0 before any handshake).
    pub fn epoch(&self) -> u32 {
        self.epoch
    }

    /// A phase request as it travels to the signal: plain for an unkeyed controller, sealed
    /// with the pair's command key for a keyed one.
    pub fn command_message(&self, request: PhaseRequest) -> Envelope {
        let plain = Message::PhaseRequest(request);
        match &self.key {
            None => Envelope::Plain(plain),
            Some(key) => {
                Envelope::Sealed(auth::seal(&MessageKey::commands(key, self.id), &plain, b""))
            }
        }
    }

    /// A lockstep answer as it travels to the world: plain for an unkeyed controller, sealed
    /// whole with the pair's answer key for a keyed one (so no field of it can be forged).
    pub fn answer_message(
        &self,
        ack: &fuzzylight_proto::lockstep::ControllerAck,
    ) -> fuzzylight_proto::lockstep::Coordination {
        use fuzzylight_proto::lockstep::{Coordination, SealedAck};
        match &self.key {
            None => Coordination::Ack(ack.clone()),
            Some(key) => {
                Coordination::SealedAck(SealedAck::seal(&MessageKey::answers(key, self.id), ack))
            }
        }
    }

    /// True for a keyed controller.
    pub fn is_keyed(&self) -> bool {
        self.key.is_some()
    }

    /// The intersection.
    pub fn id(&self) -> IntersectionId {
        self.id
    }

    /// The layout.
    pub fn layout(&self) -> &SensorLayout {
        &self.layout
    }

    /// Counters.
    pub fn stats(&self) -> &ControllerStats {
        &self.stats
    }

    /// The current sensing matrix, once a handshake has happened.
    pub fn matrix(&self) -> Option<&SensingMatrix> {
        self.matrix.as_ref()
    }

    /// Answers a sensor's handshake: opens a new epoch whose seed of A is derived from the
    /// configured seed, the intersection and the epoch (unkeyed lab setup: the seed travels in
    /// the reply). Data of older epochs is rejected from now on.
    pub fn handshake(
        &mut self,
        request: &HandshakeRequest,
    ) -> Result<HandshakeReply, HandshakeError> {
        if self.key.is_some() {
            return Err(HandshakeError::Unauthenticated);
        }
        self.open_epoch(request)
    }

    /// Answers a handshake message as it arrives: a plain request for an unkeyed controller; a
    /// sealed one for a keyed controller, answered by a reply sealed to the request's nonce and
    /// carrying no seed.
    pub fn handshake_message(&mut self, message: &Envelope) -> Result<Envelope, HandshakeError> {
        let Some(key) = self.key.clone() else {
            return match message {
                Envelope::Plain(Message::HandshakeRequest(r)) => self
                    .open_epoch(r)
                    .map(|reply| Envelope::Plain(Message::HandshakeReply(reply))),
                _ => Err(HandshakeError::NotARequest),
            };
        };
        let Envelope::Sealed(sealed) = message else {
            return Err(HandshakeError::Unauthenticated);
        };
        let hk = MessageKey::handshake(&key, self.id);
        let request = match auth::open(&hk, sealed, b"") {
            Ok(Message::HandshakeRequest(r)) => r,
            Ok(_) => return Err(HandshakeError::NotARequest),
            Err(e) => return Err(HandshakeError::Auth(e)),
        };
        let reply = self.open_epoch(&request)?;
        Ok(Envelope::Sealed(auth::seal(
            &hk,
            &Message::HandshakeReply(reply),
            &request.sensor_nonce,
        )))
    }

    fn open_epoch(&mut self, request: &HandshakeRequest) -> Result<HandshakeReply, HandshakeError> {
        // The same request again (a retry whose first answer was late, or a sensor restarted
        // with the same nonce) gets the same answer: the epoch is not rotated under it.
        if let Some((nonce, reply)) = &self.last_handshake
            && *nonce == request.sensor_nonce
            && request.intersection == self.id
        {
            return Ok(*reply);
        }
        if request.intersection != self.id {
            return Err(HandshakeError::WrongIntersection(request.intersection));
        }
        if usize::from(request.n) != self.layout.entering.len() {
            return Err(HandshakeError::Shape {
                n: request.n,
                m: request.m,
                lanes: self.layout.entering.len(),
            });
        }
        let epoch = self.epoch + 1;
        let config_seed = derive_seed(self.config.matrix.seed, self.id, epoch);
        let mut controller_nonce = [0u8; 16];
        let seed = match &self.key {
            None => {
                // Unkeyed lab setup: the seed travels in the reply.
                controller_nonce.copy_from_slice(&Sha256::digest(config_seed.to_le_bytes())[..16]);
                config_seed
            }
            Some(key) => {
                let mut h = Sha256::new();
                h.update(b"fuzzylight-edge/controller-nonce/v1");
                h.update(config_seed.to_le_bytes());
                controller_nonce.copy_from_slice(&h.finalize()[..16]);
                auth::matrix_seed(
                    key,
                    self.id,
                    epoch,
                    &request.sensor_nonce,
                    &controller_nonce,
                )
            }
        };
        let spec = MatrixSpec {
            z: self.config.matrix.rows(request.n),
            n: request.n,
            m: request.m,
            epoch,
            seed,
        };
        let a = SensingMatrix::generate(spec).map_err(HandshakeError::Matrix)?;
        let reply = HandshakeReply {
            intersection: self.id,
            z: spec.z,
            n: spec.n,
            m: spec.m,
            epoch,
            seed: self.key.is_none().then_some(seed),
            controller_nonce,
            fingerprint: a.fingerprint(),
        };
        if let Strategy::FuzzyLight(f, _) = &mut self.strategy {
            f.set_matrix(self.id, &a)
                .map_err(HandshakeError::Recovery)?;
        }
        self.epoch = epoch;
        self.matrix = Some(a);
        self.measurement = None;
        self.message_key = self
            .key
            .as_ref()
            .map(|k| MessageKey::for_epoch(k, self.id, epoch));
        self.windows = [ReplayWindow::default(); 2];
        self.last_handshake = Some((request.sensor_nonce, reply));
        self.stats.handshakes += 1;
        Ok(reply)
    }

    /// Takes one message from the sensor (through the channel). Rejections are counted.
    pub fn on_message(&mut self, message: &Envelope) -> Result<(), Rejection> {
        let result = self.check_and_store(message);
        match &result {
            Ok(()) => self.stats.accepted += 1,
            Err(r) => self.stats.count(r),
        }
        result
    }

    fn check_and_store(&mut self, message: &Envelope) -> Result<(), Rejection> {
        let sealed = match (&self.key, message) {
            (None, Envelope::Plain(plain)) => return self.check_plain(plain),
            (None, Envelope::Sealed(_)) => return Err(Rejection::UnexpectedKind),
            (Some(_), Envelope::Plain(_)) => return Err(Rejection::Unauthenticated),
            (Some(_), Envelope::Sealed(sealed)) => sealed,
        };
        let Some(mk) = &self.message_key else {
            return Err(Rejection::WrongEpoch {
                found: sealed.epoch,
                current: None,
            });
        };
        if sealed.intersection != self.id {
            return Err(Rejection::WrongIntersection(sealed.intersection));
        }
        if sealed.epoch != self.epoch {
            return Err(Rejection::WrongEpoch {
                found: sealed.epoch,
                current: Some(self.epoch),
            });
        }
        let inner = auth::open(mk, sealed, b"").map_err(|_| Rejection::BadTag)?;
        let w = match inner {
            Message::Measurement(_) => 0,
            Message::Features(_) => 1,
            _ => return Err(Rejection::UnexpectedKind),
        };
        self.windows[w].check(sealed.seq).map_err(|e| match e {
            AuthError::TooOld { seq, newest } => Rejection::Stale { found: seq, newest },
            _ => Rejection::Replayed(sealed.seq),
        })?;
        self.check_plain(&inner)?;
        self.windows[w].accept(sealed.seq);
        Ok(())
    }

    fn check_plain(&mut self, message: &Message) -> Result<(), Rejection> {
        match message {
            Message::Features(f) => {
                self.check_header(&f.header, self.features.as_ref().map(|f| f.header.seq))?;
                let lanes = self.layout.entering.len();
                let vectors = [&f.waiting, &f.running, &f.pressure, &f.efficient_pressure];
                if vectors.iter().any(|v| v.len() != lanes) {
                    return Err(Rejection::BadShape);
                }
                if vectors.iter().any(|v| v.iter().any(|x| !x.is_finite())) {
                    return Err(Rejection::NonFinite);
                }
                self.features = Some(f.clone());
                Ok(())
            }
            Message::Measurement(m) => {
                self.check_header(&m.header, self.measurement.as_ref().map(|m| m.header.seq))?;
                let Some(a) = &self.matrix else {
                    return Err(Rejection::WrongEpoch {
                        found: m.header.epoch,
                        current: None,
                    });
                };
                if m.header.epoch != self.epoch {
                    return Err(Rejection::WrongEpoch {
                        found: m.header.epoch,
                        current: Some(self.epoch),
                    });
                }
                if m.fingerprint != a.fingerprint() {
                    return Err(Rejection::FingerprintMismatch);
                }
                let spec = a.spec();
                if m.z != spec.z
                    || m.m != spec.m
                    || m.values.len() != usize::from(spec.z) * usize::from(spec.m)
                {
                    return Err(Rejection::BadShape);
                }
                if m.values.iter().any(|v| !v.is_finite()) {
                    return Err(Rejection::NonFinite);
                }
                self.measurement = Some(m.clone());
                if let Strategy::FuzzyLight(f, _) = &mut self.strategy {
                    // Fused at the next decision; a decoder error is counted there.
                    let _ = f.push_measurement(m);
                }
                Ok(())
            }
            _ => Err(Rejection::UnexpectedKind),
        }
    }

    fn check_header(&self, header: &Header, newest: Option<u64>) -> Result<(), Rejection> {
        if header.intersection != self.id {
            return Err(Rejection::WrongIntersection(header.intersection));
        }
        match newest {
            Some(newest) if header.seq <= newest => Err(Rejection::Stale {
                found: header.seq,
                newest,
            }),
            _ => Ok(()),
        }
    }

    /// The newest accepted features.
    pub fn features(&self) -> Option<&Features> {
        self.features.as_ref()
    }

    /// The newest accepted measurement.
    pub fn measurement(&self) -> Option<&Measurement> {
        self.measurement.as_ref()
    }

    /// Takes the channel's notice that a step's sensor message was not delivered (lockstep
    /// test topologies); returns the step. A keyed controller takes only sealed notices of its
    /// current epoch. Rejections are counted.
    pub fn link_gap(&mut self, message: &Envelope) -> Result<u64, Rejection> {
        let result = self.check_gap(message);
        if let Err(r) = &result {
            self.stats.count(r);
        }
        result
    }

    fn check_gap(&self, message: &Envelope) -> Result<u64, Rejection> {
        let header = match (&self.message_key, message) {
            (None, Envelope::Plain(Message::LinkGap(h))) => *h,
            (Some(mk), Envelope::Sealed(sealed)) => {
                if sealed.epoch != self.epoch {
                    return Err(Rejection::WrongEpoch {
                        found: sealed.epoch,
                        current: Some(self.epoch),
                    });
                }
                match auth::open(mk, sealed, b"") {
                    Ok(Message::LinkGap(h)) => h,
                    Ok(_) => return Err(Rejection::UnexpectedKind),
                    Err(_) => return Err(Rejection::BadTag),
                }
            }
            (None, Envelope::Sealed(_)) | (Some(_), Envelope::Plain(Message::LinkGap(_))) => {
                return Err(Rejection::Unauthenticated);
            }
            _ => return Err(Rejection::UnexpectedKind),
        };
        if header.intersection != self.id {
            return Err(Rejection::WrongIntersection(header.intersection));
        }
        Ok(header.seq)
    }

    /// The sequence number of the newest accepted sensor message of any stream.
    pub fn newest_seq(&self) -> Option<u64> {
        let f = self.features.as_ref().map(|f| f.header.seq);
        let m = self.measurement.as_ref().map(|m| m.header.seq);
        f.max(m)
    }

    /// True when a decision is due at this step.
    pub fn due(&self, step: u64, _signal: &SignalStatus) -> bool {
        match &self.strategy {
            Strategy::Baseline(_) => step.is_multiple_of(self.config.decision_steps.max(1)),
            Strategy::FuzzyLight(f, _) => f.due(step),
        }
    }

    /// The first step after `step` at which a decision is due, as it stands now (after a
    /// decision at `step`, the step its green ends for FuzzyLight; the next grid step for the
    /// fixed-grid strategies).
    pub fn next_due(&self, step: u64) -> u64 {
        let grid = |g: u64| (step / g.max(1) + 1) * g.max(1);
        match &self.strategy {
            Strategy::Baseline(_) => grid(self.config.decision_steps),
            Strategy::FuzzyLight(f, _) => match f.next_decision() {
                Some(next) => next.max(step + 1),
                None => grid(f.decision_steps()),
            },
        }
    }

    /// True when the strategy decides on measurements y (FuzzyLight), false when it decides on
    /// the per-lane features (the baselines).
    pub fn reads_measurements(&self) -> bool {
        matches!(self.strategy, Strategy::FuzzyLight(..))
    }

    /// Gives a FuzzyLight controller its own agent (a roadside unit's on-board copy); ignored by
    /// the baselines.
    pub fn set_agent(&mut self, agent: Agent) {
        if let Strategy::FuzzyLight(_, own) = &mut self.strategy {
            *own = Some(Box::new(agent));
        }
    }

    /// The FuzzyLight strategy, if this controller runs one.
    pub fn fuzzylight(&self) -> Option<&FuzzyLight> {
        match &self.strategy {
            Strategy::FuzzyLight(f, _) => Some(f),
            Strategy::Baseline(_) => None,
        }
    }

    /// Ends an episode: a FuzzyLight controller drops its pending transition and decides
    /// afresh at the next step 0.
    pub fn end_episode(&mut self) {
        if let Strategy::FuzzyLight(f, _) = &mut self.strategy {
            f.end_episode();
        }
    }

    /// Decides if a decision is due, from the newest accepted data; `None` when not due.
    /// Without any data yet, the baselines decide on empty features (all zero).
    pub fn decide(
        &mut self,
        step: u64,
        sim_time: Seconds,
        signal: &SignalStatus,
    ) -> Option<PhaseRequest> {
        self.decide_with(step, sim_time, signal, None)
    }

    /// [`Self::decide`] with a lent agent (experiments share one agent among all
    /// intersections); without one, a FuzzyLight controller uses its own agent, and without that
    /// it runs the phase rule with the fixed decision grid's green.
    pub fn decide_with(
        &mut self,
        step: u64,
        sim_time: Seconds,
        signal: &SignalStatus,
        ctx: Option<DurationContext<'_>>,
    ) -> Option<PhaseRequest> {
        if !self.due(step, signal) {
            return None;
        }
        let header = Header {
            intersection: self.id,
            seq: step,
            sim_time,
            epoch: self.epoch,
        };
        let phase = match &mut self.strategy {
            Strategy::Baseline(b) => {
                let empty;
                let features = match &self.features {
                    Some(f) => f,
                    None => {
                        empty = empty_features(header, self.layout.entering.len());
                        &empty
                    }
                };
                (b.decide(features, signal), None)
            }
            Strategy::FuzzyLight(f, own) => {
                let ctx = ctx.or_else(|| {
                    own.as_deref_mut().map(|agent| DurationContext {
                        agent,
                        explore: None,
                        learn: false,
                    })
                });
                let d = f.decide(step, self.measurement.as_ref(), signal, ctx);
                (d.phase, d.green.map(|g| Seconds(f64::from(g))))
            }
        };
        let (phase, green) = phase;
        self.stats.decisions += 1;
        Some(PhaseRequest {
            header,
            phase,
            green,
        })
    }
}

/// Why a handshake request was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HandshakeError {
    /// For another intersection.
    #[error("handshake request for {0}, not this controller's intersection")]
    WrongIntersection(IntersectionId),
    /// A shape this controller does not serve.
    #[error(
        "handshake request for n = {n}, m = {m}: this controller's intersection has {lanes} \
         entering lanes"
    )]
    Shape {
        /// Lanes asked for.
        n: u16,
        /// Cells asked for.
        m: u16,
        /// The entering lanes of this controller's layout.
        lanes: usize,
    },
    /// The spec makes no matrix.
    #[error(transparent)]
    Matrix(fuzzylight_proto::MatrixError),
    /// The decoder cannot be built for this matrix.
    #[error(transparent)]
    Recovery(crate::recovery::RecoveryError),
    /// A plain handshake to a keyed controller (or the struct API on one).
    #[error("this controller is keyed: the handshake must be sealed with the pair's key")]
    Unauthenticated,
    /// The sealed handshake does not verify.
    #[error("handshake refused: {0}")]
    Auth(AuthError),
    /// Not a handshake request.
    #[error("not a handshake request")]
    NotARequest,
}

/// The seed of A for one epoch: the first 8 bytes of SHA-256 over a domain string, the
/// configured seed, the intersection and the epoch.
pub fn derive_seed(seed: u64, id: IntersectionId, epoch: u32) -> u64 {
    let mut h = Sha256::new();
    h.update(b"fuzzylight-edge/epoch-seed/v1");
    h.update(seed.to_le_bytes());
    h.update(id.0.to_le_bytes());
    h.update(epoch.to_le_bytes());
    let d = h.finalize();
    u64::from_le_bytes([d[0], d[1], d[2], d[3], d[4], d[5], d[6], d[7]])
}

fn empty_features(header: Header, lanes: usize) -> Features {
    let zeros = vec![0.0; lanes];
    Features {
        header,
        waiting: zeros.clone(),
        running: zeros.clone(),
        pressure: zeros.clone(),
        efficient_pressure: zeros,
    }
}
