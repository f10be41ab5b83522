//! What the integration tests of fuzzylight-proto share: proptest strategies for every message
//! kind, plain and sealed, with finite and edge-case values (±0, the largest and the smallest
//! positive floats).

use fuzzylight_proto::Envelope;
use fuzzylight_proto::messages::{HandshakeReply, HandshakeRequest};
use fuzzylight_proto::{
    Detection, Detections, Features, Header, IntersectionId, LaneIndex, Measurement, Message,
    PhaseIndex, PhaseRequest, Seconds, SignalStatus,
};
use proptest::prelude::*;

fn finite() -> impl Strategy<Value = f64> {
    prop_oneof![
        -1e9f64..1e9,
        Just(0.0),
        Just(-0.0),
        Just(f64::MAX),
        Just(f64::MIN_POSITIVE)
    ]
}

fn finite32() -> impl Strategy<Value = f32> {
    prop_oneof![-1e9f32..1e9, Just(0.0f32), Just(-0.0f32), Just(f32::MAX)]
}

fn header() -> impl Strategy<Value = Header> {
    (any::<u32>(), any::<u64>(), finite(), any::<u32>()).prop_map(|(i, seq, t, epoch)| Header {
        intersection: IntersectionId(i),
        seq,
        sim_time: Seconds(t),
        epoch,
    })
}

fn detection() -> impl Strategy<Value = Detection> {
    (any::<u8>(), finite(), finite()).prop_map(|(lane, d, v)| Detection {
        lane: LaneIndex(lane),
        to_stop_line: d,
        speed: v,
    })
}

fn vec32(max: usize) -> impl Strategy<Value = Vec<f32>> {
    prop::collection::vec(finite32(), 0..max)
}

fn vec64(max: usize) -> impl Strategy<Value = Vec<f64>> {
    prop::collection::vec(finite(), 0..max)
}

fn plain_message() -> impl Strategy<Value = Message> {
    prop_oneof![
        (header(), prop::collection::vec(detection(), 0..40))
            .prop_map(|(header, vehicles)| Message::Detections(Detections { header, vehicles })),
        (
            header(),
            any::<[u8; 32]>(),
            any::<u16>(),
            any::<u16>(),
            vec32(500)
        )
            .prop_map(|(header, fingerprint, z, m, values)| Message::Measurement(
                Measurement {
                    header,
                    fingerprint,
                    z,
                    m,
                    values
                }
            )),
        (header(), vec64(16), vec64(16), vec64(16), vec64(16)).prop_map(
            |(header, waiting, running, pressure, efficient_pressure)| Message::Features(
                Features {
                    header,
                    waiting,
                    running,
                    pressure,
                    efficient_pressure
                }
            )
        ),
        (header(), any::<u8>(), prop::option::of(finite())).prop_map(|(header, p, green)| {
            Message::PhaseRequest(PhaseRequest {
                header,
                phase: PhaseIndex(p),
                green: green.map(Seconds),
            })
        }),
        (
            header(),
            any::<u8>(),
            any::<bool>(),
            any::<u8>(),
            any::<u32>()
        )
            .prop_map(|(header, cur, in_clearance, req, elapsed_steps)| {
                Message::SignalStatus(SignalStatus {
                    header,
                    current_green: PhaseIndex(cur),
                    in_clearance,
                    requested: PhaseIndex(req),
                    elapsed_steps,
                })
            }),
        (any::<u32>(), any::<u16>(), any::<u16>(), any::<[u8; 16]>()).prop_map(
            |(i, n, m, sensor_nonce)| Message::HandshakeRequest(HandshakeRequest {
                intersection: IntersectionId(i),
                n,
                m,
                sensor_nonce,
            })
        ),
        (
            any::<u32>(),
            (any::<u16>(), any::<u16>(), any::<u16>()),
            any::<u32>(),
            prop::option::of(any::<u64>()),
            any::<[u8; 16]>(),
            any::<[u8; 32]>()
        )
            .prop_map(
                |(i, (z, n, m), epoch, seed, controller_nonce, fingerprint)| {
                    Message::HandshakeReply(HandshakeReply {
                        intersection: IntersectionId(i),
                        z,
                        n,
                        m,
                        epoch,
                        seed,
                        controller_nonce,
                        fingerprint,
                    })
                }
            ),
        header().prop_map(Message::LinkGap),
    ]
}

/// Any envelope: a plain message, or a sealed one with arbitrary fields.
pub fn message() -> impl Strategy<Value = Envelope> {
    prop_oneof![
        plain_message().prop_map(Envelope::Plain),
        (
            any::<u32>(),
            any::<u32>(),
            prop::sample::select(fuzzylight_proto::StreamKind::ALL.to_vec()),
            any::<u64>(),
            prop::collection::vec(any::<u8>(), 0..64),
            any::<[u8; 32]>()
        )
            .prop_map(|(i, epoch, stream, seq, body, tag)| Envelope::Sealed(
                fuzzylight_proto::Sealed {
                    intersection: IntersectionId(i),
                    epoch,
                    stream,
                    seq,
                    body,
                    tag,
                }
            )),
    ]
}
