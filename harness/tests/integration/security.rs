//! Authenticated links in one process (issue 8, must-show 1): with pre-shared keys, forged,
//! replayed, stale-epoch and unauthenticated messages injected between the channel and the
//! controllers are each rejected and counted by reason, and the run's result is the result
//! without the attack.

use fuzzylight_harness::experiment::{
    EpisodeConfig, EpisodeResult, EpisodeTap, Learning, NamedStrategy, run_episode,
    run_episode_tapped,
};
use fuzzylight_proto::{Envelope, Message, auth};
use fuzzylight_sim_world::{Scenario, WorldOptions};

use crate::util::{keys, shipped_agent};

fn keyed_config(steps: u64) -> EpisodeConfig {
    EpisodeConfig {
        steps,
        noise: fuzzylight_channel_sim::NoiseConfig {
            model: "gaussian:1.0".parse().unwrap(),
            ..Default::default()
        },
        keys: keys(4, 11),
        ..EpisodeConfig::default()
    }
}

/// Injects, after every genuine sealed message: a copy with a flipped tag bit, the same
/// message again, the previous message of the stream, a copy claiming the previous epoch, and
/// the inner message without its seal.
#[derive(Default)]
struct Attacker {
    previous: std::collections::BTreeMap<(usize, fuzzylight_proto::StreamKind), Envelope>,
    injected: std::collections::BTreeMap<&'static str, u64>,
}

impl EpisodeTap for Attacker {
    fn inject(&mut self, _step: u64, i: usize, delivered: &Envelope) -> Vec<Envelope> {
        let Envelope::Sealed(s) = delivered else {
            return Vec::new();
        };
        let mut out = Vec::new();
        let mut forged = s.clone();
        forged.tag[5] ^= 0x20;
        out.push(("bad_tag", Envelope::Sealed(forged)));
        out.push(("replayed", delivered.clone()));
        if let Some(prev) = self.previous.insert((i, s.stream), delivered.clone()) {
            out.push(("replayed", prev));
        }
        let mut stale = s.clone();
        stale.epoch -= 1;
        out.push(("wrong_epoch", Envelope::Sealed(stale)));
        let inner = fuzzylight_proto::decode_message(&s.body).unwrap();
        out.push(("unauthenticated", Envelope::Plain(inner)));
        for (reason, _) in &out {
            *self.injected.entry(reason).or_insert(0) += 1;
        }
        out.into_iter().map(|(_, m)| m).collect()
    }
}

fn run(controller: &str, config: &EpisodeConfig, attack: Option<&mut Attacker>) -> EpisodeResult {
    let scenario = Scenario::CITY1;
    let mut world = scenario.load(WorldOptions::default()).unwrap();
    let spec = NamedStrategy::from_name(controller).unwrap();
    let mut agent = shipped_agent();
    let learning = matches!(spec, NamedStrategy::FuzzyLight(_)).then_some(Learning {
        agent: &mut agent,
        explore_seed: None,
        learn: false,
    });
    let hook = attack.map(|a| a as &mut dyn EpisodeTap);
    run_episode_tapped(
        &mut world,
        &scenario.name(),
        0,
        &spec,
        config,
        learning,
        hook,
    )
    .unwrap()
}

fn assert_same_run(a: &EpisodeResult, b: &EpisodeResult) {
    assert_eq!(
        a.metrics.log_att.to_bits(),
        b.metrics.log_att.to_bits(),
        "{a:?}\n{b:?}"
    );
    assert_eq!(a.metrics.state_hash, b.metrics.state_hash);
    assert_eq!(a.decisions, b.decisions);
    assert_eq!(a.metrics.throughput, b.metrics.throughput);
}

#[test]
fn attacks_on_a_keyed_link_are_rejected_by_reason_and_change_nothing() {
    for controller in ["fuzzylight", "max-pressure"] {
        let config = keyed_config(600);
        let clean = run(controller, &config, None);
        assert_eq!(clean.rejected_messages, 0, "{clean:?}");
        let mut attacker = Attacker::default();
        let attacked = run(controller, &config, Some(&mut attacker));
        assert_same_run(&clean, &attacked);
        let injected: u64 = attacker.injected.values().sum();
        assert!(injected > 100, "{controller}: {:?}", attacker.injected);
        assert_eq!(attacked.rejected_messages, injected, "{controller}");
        for (reason, n) in &attacker.injected {
            assert_eq!(
                attacked.rejections.get(*reason),
                Some(n),
                "{controller}: {reason}: {:?}",
                attacked.rejections
            );
        }
    }
}

#[test]
fn keys_change_only_the_matrix_never_the_values() {
    // The baselines read features, whose values a seal does not touch: keyed and unkeyed runs
    // are the same run. FuzzyLight's A comes from the key now, so its run differs, but is
    // reproducible.
    let keyed = keyed_config(600);
    let plain = EpisodeConfig {
        keys: Vec::new(),
        ..keyed.clone()
    };
    let scenario = Scenario::CITY1;
    let spec = NamedStrategy::from_name("max-pressure").unwrap();
    let mut w1 = scenario.load(WorldOptions::default()).unwrap();
    let mut w2 = scenario.load(WorldOptions::default()).unwrap();
    let a = run_episode(&mut w1, "city1", 0, &spec, &keyed).unwrap();
    let b = run_episode(&mut w2, "city1", 0, &spec, &plain).unwrap();
    assert_same_run(&a, &b);
    let f1 = run("fuzzylight", &keyed, None);
    let f2 = run("fuzzylight", &keyed, None);
    assert_same_run(&f1, &f2);
    let f3 = run("fuzzylight", &plain, None);
    assert_ne!(
        f1.metrics.state_hash, f3.metrics.state_hash,
        "A must come from the key"
    );
}

#[test]
fn a_keyed_controller_refuses_a_plain_handshake_and_the_seed_never_travels() {
    use fuzzylight_controller_node::{ControllerConfig, ControllerPipeline};
    use fuzzylight_sensor_node::{SensorConfig, SensorPipeline};
    let world = Scenario::CITY1.load(WorldOptions::default()).unwrap();
    let layout =
        fuzzylight_harness::experiment::sensor_layout(&world.signals()[0], world.signal_config())
            .unwrap();
    let id = fuzzylight_proto::IntersectionId(0);
    let key = keys(1, 3).remove(0);
    let mut ctrl = ControllerPipeline::new(id, layout.clone(), ControllerConfig::default())
        .unwrap()
        .with_key(key.clone());
    let mut sensor = SensorPipeline::new(id, layout.clone(), SensorConfig::default())
        .unwrap()
        .with_key(key.clone());
    // A plain request is refused.
    let mut plain = SensorPipeline::new(id, layout.clone(), SensorConfig::default()).unwrap();
    assert!(ctrl.handshake_message(&plain.handshake_message()).is_err());
    // A request sealed with another key is refused.
    let other = keys(1, 4).remove(0);
    let mut stranger = SensorPipeline::new(id, layout, SensorConfig::default())
        .unwrap()
        .with_key(other);
    assert!(
        ctrl.handshake_message(&stranger.handshake_message())
            .is_err()
    );
    // The genuine exchange: the reply carries no seed, and both ends build the same A.
    let reply = ctrl.handshake_message(&sensor.handshake_message()).unwrap();
    let Envelope::Sealed(s) = &reply else {
        panic!("reply not sealed: {reply:?}")
    };
    match fuzzylight_proto::decode_message(&s.body) {
        Ok(Message::HandshakeReply(r)) => assert_eq!(r.seed, None, "the seed must not travel"),
        other => panic!("not a reply: {other:?}"),
    }
    let hk = auth::MessageKey::handshake(&key, id);
    assert!(
        auth::open(&hk, s, b"").is_err(),
        "the reply is bound to the request's nonce"
    );
    sensor.accept_handshake_message(&reply).unwrap();
    assert_eq!(sensor.epoch(), Some(1));
    assert!(ctrl.matrix().is_some());
    // A replayed old reply no longer fits the sensor's next request.
    let _next = sensor.handshake_message();
    assert!(sensor.accept_handshake_message(&reply).is_err());
}
