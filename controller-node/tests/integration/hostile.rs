//! Hostile input to a controller (issue 8): malformed messages — truncated or oversized bytes,
//! wrong dimensions, NaN and infinity in y, an unknown intersection, another epoch, a wrong
//! protocol version, arbitrary bytes — never panic, are rejected, and never change the
//! decision that the valid data alone gives.

use fuzzylight_controller_node::fuzzylight::{FuzzyConfig, Variant};
use fuzzylight_controller_node::testing::layout;
use fuzzylight_controller_node::{ControllerConfig, ControllerPipeline, StrategyConfig};
use fuzzylight_proto::{
    Envelope, HandshakeRequest, Header, IntersectionId, Measurement, Message, PhaseIndex, Seconds,
    SignalStatus,
};
use proptest::prelude::*;

const CELLS: u16 = 12;

pub(crate) fn controller() -> ControllerPipeline {
    let config = ControllerConfig {
        strategy: StrategyConfig::FuzzyLight(Variant::Phase, FuzzyConfig::default()),
        ..ControllerConfig::default()
    };
    let mut c = ControllerPipeline::new(IntersectionId(0), layout(), config).unwrap();
    c.handshake(&HandshakeRequest {
        intersection: IntersectionId(0),
        n: 12,
        m: CELLS,
        sensor_nonce: [1; 16],
    })
    .unwrap();
    c
}

/// y = A·X for a queue of `queue[l]` vehicles at the front of lane `l`.
pub(crate) fn measurement(c: &ControllerPipeline, seq: u64, queue: &[u8; 12]) -> Measurement {
    let a = c.matrix().unwrap();
    let (z, n, m) = (a.rows(), a.cols(), usize::from(CELLS));
    let mut x = vec![0f32; n * m];
    for (l, &q) in queue.iter().enumerate() {
        for j in 0..usize::from(q).min(m) {
            x[l * m + j] = 1.0;
        }
    }
    let mut values = vec![0f32; z * m];
    for r in 0..z {
        for j in 0..m {
            values[r * m + j] = (0..n).map(|l| a.get(r, l).unwrap() * x[l * m + j]).sum();
        }
    }
    Measurement {
        header: Header {
            intersection: IntersectionId(0),
            seq,
            sim_time: Seconds(seq as f64),
            epoch: c.epoch(),
        },
        fingerprint: a.fingerprint(),
        z: z as u16,
        m: CELLS,
        values,
    }
}

pub(crate) fn status() -> SignalStatus {
    SignalStatus {
        header: Header {
            intersection: IntersectionId(0),
            seq: 15,
            sim_time: Seconds(15.0),
            epoch: 0,
        },
        current_green: PhaseIndex(1),
        in_clearance: false,
        requested: PhaseIndex(1),
        elapsed_steps: 15,
    }
}

/// Ways to spoil a valid measurement.
#[derive(Debug, Clone)]
enum Spoil {
    Truncate(usize),
    Oversize,
    WrongVersion(u8),
    FlipByte(usize, u8),
    Rows(u16),
    Columns(u16),
    NonFinite(usize, u8),
    Intersection(u32),
    Epoch(u32),
    Older,
    Garbage(Vec<u8>),
}

fn spoil() -> impl Strategy<Value = Spoil> {
    prop_oneof![
        (0usize..2000).prop_map(Spoil::Truncate),
        Just(Spoil::Oversize),
        (2u8..=255).prop_map(Spoil::WrongVersion),
        (0usize..2000, 1u8..=255).prop_map(|(i, x)| Spoil::FlipByte(i, x)),
        (0u16..64)
            .prop_filter("not 20", |&z| z != 20)
            .prop_map(Spoil::Rows),
        (0u16..64)
            .prop_filter("not 12", |&m| m != CELLS)
            .prop_map(Spoil::Columns),
        (0usize..240, 0u8..3).prop_map(|(i, k)| Spoil::NonFinite(i, k)),
        (1u32..1000).prop_map(Spoil::Intersection),
        (2u32..1000).prop_map(Spoil::Epoch),
        Just(Spoil::Older),
        prop::collection::vec(any::<u8>(), 0..300).prop_map(Spoil::Garbage),
    ]
}

/// The spoiled message's bytes (a flipped byte may leave a valid message: that is fine, it is
/// then simply another valid measurement, which the property below allows for).
fn spoiled(valid: &Measurement, s: &Spoil) -> Vec<u8> {
    let mut m = valid.clone();
    match s {
        Spoil::Truncate(n) => {
            let bytes = fuzzylight_proto::encode_plain(&Message::Measurement(m));
            return bytes[..(*n).min(bytes.len().saturating_sub(1))].to_vec();
        }
        Spoil::Oversize => {
            m.values = vec![1.0; fuzzylight_proto::MAX_MESSAGE_BYTES / 4 + 10];
        }
        Spoil::WrongVersion(v) => {
            let mut bytes = fuzzylight_proto::encode_plain(&Message::Measurement(m));
            bytes[0] = *v;
            return bytes;
        }
        Spoil::FlipByte(i, x) => {
            let mut bytes = fuzzylight_proto::encode_plain(&Message::Measurement(m));
            let k = i % bytes.len();
            bytes[k] ^= x;
            return bytes;
        }
        Spoil::Rows(z) => m.z = *z,
        Spoil::Columns(c) => {
            m.m = *c;
            m.values.truncate(usize::from(m.z) * usize::from(*c));
        }
        Spoil::NonFinite(i, k) => {
            let n = m.values.len();
            m.values[i % n] = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY][usize::from(*k)];
        }
        Spoil::Intersection(id) => m.header.intersection = IntersectionId(*id),
        Spoil::Epoch(e) => m.header.epoch = *e,
        Spoil::Older => m.header.seq -= 15,
        Spoil::Garbage(bytes) => return bytes.clone(),
    }
    fuzzylight_proto::encode_plain(&Message::Measurement(m))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn malformed_input_never_panics_and_never_changes_the_decision(
        queue in prop::array::uniform12(0u8..12),
        spoils in prop::collection::vec(spoil(), 1..8),
    ) {
        let mut reference = controller();
        let valid = measurement(&reference, 15, &queue);
        reference.on_message(&Envelope::Plain(Message::Measurement(valid.clone()))).unwrap();
        let expected = reference.decide(15, Seconds(15.0), &status());

        let mut c = controller();
        // Some garbage before the valid message, some after it.
        let (before, after) = spoils.split_at(spoils.len() / 2);
        for s in before {
            if let Ok(m) = fuzzylight_proto::decode(&spoiled(&valid, s)) {
                let _ = c.on_message(&m);
            }
        }
        let first_valid = c.on_message(&Envelope::Plain(Message::Measurement(valid.clone())));
        let mut accepted_other = false;
        for s in after {
            if let Ok(m) = fuzzylight_proto::decode(&spoiled(&valid, s)) {
                accepted_other |= c.on_message(&m).is_ok() && m != Envelope::Plain(Message::Measurement(valid.clone()));
            }
        }
        let got = c.decide(15, Seconds(15.0), &status());
        // A spoiled message that still decodes to an acceptable measurement of a later step
        // (a flipped byte in the sequence number) is valid data, not an attack on this one.
        if first_valid.is_ok() && !accepted_other {
            prop_assert_eq!(got, expected);
        }
        prop_assert!(c.stats().accepted <= 1 + spoils.len() as u64);
    }
}

#[test]
fn each_kind_of_malformed_measurement_is_rejected() {
    let c0 = controller();
    let valid = measurement(&c0, 15, &[3; 12]);
    for s in [
        Spoil::Rows(19),
        Spoil::Columns(11),
        Spoil::NonFinite(7, 0),
        Spoil::NonFinite(8, 1),
        Spoil::Intersection(9),
        Spoil::Epoch(5),
    ] {
        let mut c = controller();
        let m = fuzzylight_proto::decode(&spoiled(&valid, &s)).unwrap();
        assert!(c.on_message(&m).is_err(), "{s:?} accepted");
        assert_eq!(c.stats().rejected_total(), 1, "{s:?}");
    }
    for s in [Spoil::Truncate(10), Spoil::Oversize, Spoil::WrongVersion(9)] {
        assert!(
            fuzzylight_proto::decode(&spoiled(&valid, &s)).is_err(),
            "{s:?} decoded"
        );
    }
}
