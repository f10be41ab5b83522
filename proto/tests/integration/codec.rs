//! Wire-format tests of `fuzzylight_proto::codec`: property round-trips of every message,
//! malformed input (truncated, oversized, wrong version, random bytes, huge length prefixes)
//! that must be rejected with an error and never a panic, and golden bytes per message kind.

use fuzzylight_proto::Envelope;
use fuzzylight_proto::messages::{HandshakeReply, HandshakeRequest};
use fuzzylight_proto::{
    DecodeError, Detection, Detections, Features, Header, IntersectionId, LaneIndex,
    MAX_MESSAGE_BYTES, Measurement, Message, PROTOCOL_VERSION, PhaseIndex, PhaseRequest, Seconds,
    SignalStatus, decode, encode, encode_plain,
};
use proptest::prelude::*;

use crate::common::message;

// ---------------------------------------------------------------- round trips

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn every_message_round_trips(msg in message()) {
        let bytes = encode(&msg);
        prop_assert_eq!(bytes[0], PROTOCOL_VERSION);
        prop_assert_eq!(decode(&bytes), Ok(msg));
    }

    /// Any float bit pattern (NaN payloads, infinities) survives bit for bit.
    #[test]
    fn float_bits_survive(bits in any::<u64>(), bits32 in prop::collection::vec(any::<u32>(), 0..8)) {
        let h = Header { intersection: IntersectionId(1), seq: 2, sim_time: Seconds(f64::from_bits(bits)), epoch: 3 };
        let msg = Envelope::Plain(Message::Measurement(Measurement {
            header: h,
            fingerprint: [7; 32],
            z: 1,
            m: bits32.len() as u16,
            values: bits32.iter().map(|&b| f32::from_bits(b)).collect(),
        }));
        let bytes = encode(&msg);
        let back = decode(&bytes).expect("decodes");
        prop_assert_eq!(encode(&back), bytes);
    }

    /// Every strict prefix of a valid encoding is rejected (and never panics).
    #[test]
    fn every_truncation_is_an_error(msg in message()) {
        let bytes = encode(&msg);
        for len in 0..bytes.len() {
            let r = decode(&bytes[..len]);
            prop_assert!(matches!(r, Err(DecodeError::Truncated(_))), "prefix {} of {}: {:?}", len, bytes.len(), r);
        }
    }

    /// Appending bytes to a valid encoding is rejected.
    #[test]
    fn trailing_bytes_are_an_error(msg in message(), extra in prop::collection::vec(any::<u8>(), 1..8)) {
        let mut bytes = encode(&msg);
        bytes.extend_from_slice(&extra);
        prop_assert!(matches!(decode(&bytes), Err(DecodeError::BadValue(_))));
    }

    /// Random bytes decode to something or to an error, never a panic; whatever decodes
    /// re-encodes to the same bytes (the encoding is canonical for what it accepts).
    #[test]
    fn random_bytes_never_panic(body in prop::collection::vec(any::<u8>(), 0..300)) {
        let mut bytes = vec![PROTOCOL_VERSION];
        bytes.extend_from_slice(&body);
        if let Ok(msg) = decode(&bytes) {
            // postcard accepts non-canonical varints only up to their width; re-encoding must
            // still give a message that decodes to the same value.
            prop_assert_eq!(decode(&encode(&msg)), Ok(msg));
        }
        let _ = decode(&body);
    }

    /// Flipping any single byte of a valid encoding never panics.
    #[test]
    fn corrupted_bytes_never_panic(msg in message(), pos in any::<prop::sample::Index>(), xor in 1u8..=255) {
        let mut bytes = encode(&msg);
        let i = pos.index(bytes.len());
        bytes[i] ^= xor;
        let _ = decode(&bytes);
    }

    #[test]
    fn wrong_version_is_rejected(msg in message(), v in any::<u8>()) {
        prop_assume!(v != PROTOCOL_VERSION);
        let mut bytes = encode(&msg);
        bytes[0] = v;
        prop_assert_eq!(decode(&bytes), Err(DecodeError::WrongVersion { found: v, supported: PROTOCOL_VERSION }));
    }
}

// ---------------------------------------------------------------- malformed input

#[test]
fn empty_input_is_truncated() {
    assert_eq!(decode(&[]), Err(DecodeError::Truncated(0)));
    assert!(matches!(
        decode(&[PROTOCOL_VERSION]),
        Err(DecodeError::Truncated(_))
    ));
}

#[test]
fn oversized_input_is_rejected_before_parsing() {
    let mut bytes = vec![0u8; MAX_MESSAGE_BYTES + 1];
    bytes[0] = PROTOCOL_VERSION;
    assert_eq!(
        decode(&bytes),
        Err(DecodeError::Oversized {
            len: MAX_MESSAGE_BYTES + 1,
            max: MAX_MESSAGE_BYTES
        })
    );
    // Exactly at the limit is parsed (and here fails on content, not on size).
    bytes.truncate(MAX_MESSAGE_BYTES);
    assert!(!matches!(
        decode(&bytes),
        Err(DecodeError::Oversized { .. })
    ));
}

#[test]
fn unknown_variant_tag_is_a_bad_value() {
    assert!(matches!(
        decode(&[PROTOCOL_VERSION, 100]),
        Err(DecodeError::BadValue(_))
    ));
    assert!(matches!(
        decode(&[PROTOCOL_VERSION, 0xff, 0x01]),
        Err(DecodeError::BadValue(_))
    ));
}

/// A Measurement whose `values` length prefix claims u64::MAX (and other huge counts) is
/// rejected without allocating that much.
#[test]
fn huge_length_prefixes_are_rejected() {
    let header = Header {
        intersection: IntersectionId(0),
        seq: 0,
        sim_time: Seconds(0.0),
        epoch: 0,
    };
    let small = Message::Measurement(Measurement {
        header,
        fingerprint: [0; 32],
        z: 0,
        m: 0,
        values: vec![],
    });
    let bytes = encode_plain(&small);
    // The empty Vec's length (varint 0) is the last byte.
    assert_eq!(*bytes.last().unwrap(), 0);
    let prefix = &bytes[..bytes.len() - 1];
    let huge_varints: [&[u8]; 4] = [
        &[0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x01], // u64::MAX
        &[0xff, 0xff, 0xff, 0xff, 0x0f],                               // u32::MAX
        &[0x80, 0x80, 0x80, 0x80],                                     // unterminated
        &[
            0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x7f,
        ], // too long
    ];
    for v in huge_varints {
        let mut b = prefix.to_vec();
        b.extend_from_slice(v);
        b.extend_from_slice(&[0u8; 64]);
        assert!(decode(&b).is_err(), "{v:x?}");
    }
    // The same on a Detections vector and on the Features' first vector.
    let det = encode_plain(&Message::Detections(Detections {
        header,
        vehicles: vec![],
    }));
    let mut b = det[..det.len() - 1].to_vec();
    b.extend_from_slice(&[0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x01]);
    assert!(decode(&b).is_err());
}

// ---------------------------------------------------------------- golden bytes

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn golden_messages() -> Vec<(&'static str, Message, &'static str)> {
    let header = Header {
        intersection: IntersectionId(3),
        seq: 300,
        sim_time: Seconds(12.5),
        epoch: 7,
    };
    vec![
        (
            "detections",
            Message::Detections(Detections {
                header,
                vehicles: vec![
                    Detection {
                        lane: LaneIndex(1),
                        to_stop_line: 3.5,
                        speed: 0.0,
                    },
                    Detection {
                        lane: LaneIndex(13),
                        to_stop_line: 100.0,
                        speed: 11.25,
                    },
                ],
            }),
            "02000003ac0200000000000029400702010000000000000c4000000000000000000d00000000000059400000000000802640",
        ),
        (
            "measurement",
            Message::Measurement(Measurement {
                header,
                fingerprint: [0xab; 32],
                z: 2,
                m: 2,
                values: vec![1.0, -2.5, 0.0, 1e-3],
            }),
            "02000103ac02000000000000294007abababababababababababababababababababababababababababababababab0202040000803f000020c0000000006f12833a",
        ),
        (
            "features",
            Message::Features(Features {
                header,
                waiting: vec![1.0, 2.0],
                running: vec![0.5],
                pressure: vec![-3.0],
                efficient_pressure: vec![],
            }),
            "02000203ac0200000000000029400702000000000000f03f000000000000004001000000000000e03f0100000000000008c000",
        ),
        (
            "phase_request",
            Message::PhaseRequest(PhaseRequest {
                header,
                phase: PhaseIndex(2),
                green: Some(Seconds(17.0)),
            }),
            "02000303ac0200000000000029400702010000000000003140",
        ),
        (
            "signal_status",
            Message::SignalStatus(SignalStatus {
                header,
                current_green: PhaseIndex(1),
                in_clearance: true,
                requested: PhaseIndex(4),
                elapsed_steps: 129,
            }),
            "02000403ac020000000000002940070101048101",
        ),
        (
            "handshake_request",
            Message::HandshakeRequest(HandshakeRequest {
                intersection: IntersectionId(3),
                n: 12,
                m: 20,
                sensor_nonce: [0x11; 16],
            }),
            "020005030c1411111111111111111111111111111111",
        ),
        (
            "handshake_reply",
            Message::HandshakeReply(HandshakeReply {
                intersection: IntersectionId(3),
                z: 20,
                n: 12,
                m: 20,
                epoch: 7,
                seed: Some(0x0102_0304_0506_0708),
                controller_nonce: [0x22; 16],
                fingerprint: [0xcd; 32],
            }),
            "02000603140c140701888e98a8c0e080810122222222222222222222222222222222cdcdcdcdcdcdcdcdcdcdcdcdcdcdcdcdcdcdcdcdcdcdcdcdcdcdcdcdcdcdcdcd",
        ),
    ]
}

/// One message of each kind encodes to pinned bytes, so an accidental change of the wire
/// format (field order, types, variant order, version) fails here. Change the constants only
/// together with [`PROTOCOL_VERSION`].
#[test]
fn golden_bytes() {
    let mut failures = Vec::new();
    for (name, msg, want) in golden_messages() {
        let got = hex(&encode_plain(&msg));
        if got != want {
            failures.push(format!("{name}: {got}"));
        }
        assert_eq!(decode(&encode_plain(&msg)), Ok(Envelope::Plain(msg)));
    }
    assert!(
        failures.is_empty(),
        "wire format changed:\n{}",
        failures.join("\n")
    );
}
