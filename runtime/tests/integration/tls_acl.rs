//! zenoh TLS with mutual authentication and the router's generated access control, on
//! loopback: a peer without a certificate (or with one from another CA) cannot connect, and a
//! peer with a valid certificate cannot publish, announce itself or serve a queryable on keys
//! that are not its own, while what it may do still works on the same link right after.

use std::path::Path;
use std::time::Duration;

use fuzzylight_proto::IntersectionId;
use fuzzylight_proto::topics::{Role, Stream, Topics};
use fuzzylight_runtime::session::SessionError;
use fuzzylight_runtime::testing::scratch_dir;
use fuzzylight_runtime::tls::{AccessControl, CertAuthority, TlsConfig, common_name};
use fuzzylight_runtime::{ZenohConfig, ZenohMode, open_session};
use zenoh::sample::{Sample, SampleKind};

const SCOPE: &str = "tls-acl-test";
/// Bound of every wait for something that must happen.
const DEADLINE: Duration = Duration::from_secs(15);
/// How long to keep listening, after the positive control arrived, for a denied message.
const GRACE: Duration = Duration::from_millis(500);

/// A UDP port free now (the router listens on quic/, UDP).
fn free_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn client(port: u16, tls: TlsConfig) -> ZenohConfig {
    ZenohConfig {
        connect_timeout_ms: 2_000,
        ..ZenohConfig::loopback_tls(ZenohMode::Client, port, tls)
    }
}

/// Opening must fail to connect (the router refuses the TLS handshake) within the deadline;
/// a config error would not count.
async fn assert_refused(what: &str, config: &ZenohConfig) {
    match tokio::time::timeout(DEADLINE, open_session(config)).await {
        Err(_) => panic!("{what}: open neither failed nor succeeded within {DEADLINE:?}"),
        Ok(Ok(_session)) => panic!("{what}: the router accepted the session"),
        Ok(Err(e @ SessionError::Open { .. })) => eprintln!("{what}: refused as expected: {e}"),
        Ok(Err(e)) => panic!("{what}: failed before connecting: {e}"),
    }
}

/// Receives until a sample that `hit` accepts arrives (failing, naming `what`, at the
/// deadline), then for [`GRACE`] more; returns the key of every sample received.
async fn collect_until(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<Sample>>,
    what: &str,
    hit: impl Fn(&Sample) -> bool,
) -> Vec<String> {
    let mut seen = Vec::new();
    let found = tokio::time::timeout(DEADLINE, async {
        loop {
            let s = sub.recv_async().await.expect("subscriber closed");
            seen.push(s.key_expr().as_str().to_owned());
            if hit(&s) {
                break;
            }
        }
    })
    .await;
    assert!(
        found.is_ok(),
        "{what} not received within {DEADLINE:?}; saw {seen:?}"
    );
    while let Ok(Ok(s)) = tokio::time::timeout(GRACE, sub.recv_async()).await {
        seen.push(s.key_expr().as_str().to_owned());
    }
    seen
}

/// [`collect_until`] a put on `key` carrying `payload`, the positive control.
async fn collect_until_put(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<Sample>>,
    key: &str,
    payload: &str,
) -> Vec<String> {
    let what = format!("positive control {key} = {payload}");
    collect_until(sub, &what, |s| {
        s.key_expr().as_str() == key && s.payload().try_to_string().unwrap() == payload
    })
    .await
}

fn write_certs(dir: &Path) {
    let ca = CertAuthority::new("fuzzylight test CA").unwrap();
    ca.write(dir).unwrap();
    let hosts = ["127.0.0.1".to_owned(), "localhost".to_owned()];
    for name in [
        common_name(Role::World, 0),
        common_name(Role::Sensor, 1),
        common_name(Role::Channel, 0),
        common_name(Role::Controller, 1),
    ] {
        ca.write_node(dir, &name, &hosts).unwrap();
    }
    // An impostor: a well-formed certificate claiming to be sensor-1, from another CA.
    let rogue_dir = dir.join("rogue");
    std::fs::create_dir_all(&rogue_dir).unwrap();
    let rogue = CertAuthority::new("rogue CA").unwrap();
    rogue.write(&rogue_dir).unwrap();
    rogue.write_node(&rogue_dir, "sensor-1", &hosts).unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tls_mtls_and_acl_keep_out_the_uncertified_and_confine_the_certified() {
    let dir = scratch_dir("tls-acl");
    write_certs(&dir);
    let topics = Topics::new(SCOPE).unwrap();
    let port = free_port();

    // The router: the world in a one-box deployment, with the generated policy for one
    // intersection (1) and one channel simulator (0).
    let mut router = ZenohConfig::loopback_tls(
        ZenohMode::Router,
        port,
        TlsConfig::from_dir(&dir, &common_name(Role::World, 0)),
    );
    router.access_control = Some(AccessControl {
        scope: Some(SCOPE.into()),
        intersections: vec![1],
        channels: vec![0],
        ..AccessControl::default()
    });
    let router = tokio::time::timeout(DEADLINE, open_session(&router))
        .await
        .expect("router open timed out")
        .expect("router open");
    // What the world acts on: every key of the scope, as the router's own session sees it.
    let world_sub = router
        .declare_subscriber(format!("{}/**", topics.prefix()))
        .await
        .unwrap();

    // (a) No certificate: trusts the router's CA but has no identity of its own.
    let anonymous = TlsConfig {
        cert: None,
        key: None,
        mtls: false,
        ..TlsConfig::from_dir(&dir, "none")
    };
    assert_refused("no certificate", &client(port, anonymous)).await;
    // A certificate with the right CN from another CA (trusting the real CA, so only the
    // router's check of the client certificate can refuse it).
    let rogue = TlsConfig {
        ca: dir.join("ca.pem"),
        ..TlsConfig::from_dir(&dir.join("rogue"), "sensor-1")
    };
    assert_refused("certificate of another CA", &client(port, rogue)).await;
    // Plain TCP to the TLS port.
    let plain = ZenohConfig {
        connect_timeout_ms: 2_000,
        ..ZenohConfig::loopback(ZenohMode::Client, port)
    };
    assert_refused("plain tcp", &plain).await;

    // (b) Valid certificates: the channel simulator listens, sensor 1 publishes.
    let open = |name: String| {
        // A longer connect timeout than the refused ones get: a loaded machine must not
        // turn a slow handshake into a failure.
        let config = ZenohConfig {
            connect_timeout_ms: 10_000,
            ..client(port, TlsConfig::from_dir(&dir, &name))
        };
        async move {
            tokio::time::timeout(DEADLINE, open_session(&config))
                .await
                .unwrap_or_else(|_| panic!("{name}: open timed out"))
                .unwrap_or_else(|e| panic!("{name}: {e}"))
        }
    };
    let channel = open(common_name(Role::Channel, 0)).await;
    let sensor = open(common_name(Role::Sensor, 1)).await;
    let channel_sub = channel
        .declare_subscriber(format!("{}/**", topics.prefix()))
        .await
        .unwrap();
    let alive = channel
        .liveliness()
        .declare_subscriber(topics.alive_all())
        .history(true)
        .await
        .unwrap();

    let own = topics.intersection(IntersectionId(1), Stream::YRaw);
    // The link works: repeat an allowed put until the channel's subscription has reached the
    // router and a copy arrives (each attempt bounded, the whole bounded by DEADLINE).
    let warm = tokio::time::timeout(DEADLINE, async {
        for n in 0u32.. {
            sensor.put(&own, format!("warm-{n}")).await.unwrap();
            if let Ok(Ok(s)) =
                tokio::time::timeout(Duration::from_millis(200), channel_sub.recv_async()).await
                && s.key_expr().as_str() == own
            {
                return;
            }
        }
    })
    .await;
    assert!(
        warm.is_ok(),
        "sensor-1's own y-raw never reached the channel"
    );

    // Forbidden to sensor 1: controller 1's command, sensor 2's measurement, the relayed y
    // that only the channel publishes, the world's tick.
    let denied = [
        topics.intersection(IntersectionId(1), Stream::Command),
        topics.intersection(IntersectionId(2), Stream::YRaw),
        topics.intersection(IntersectionId(1), Stream::Y),
        topics.world_tick(),
    ];
    for key in &denied {
        sensor.put(key, "forged").await.unwrap();
    }
    // Then an allowed put on the same link: it must arrive, and the forged ones must not.
    sensor.put(&own, "after").await.unwrap();
    for (who, sub) in [("world", &world_sub), ("channel-0", &channel_sub)] {
        let seen = collect_until_put(sub, &own, "after").await;
        for key in &denied {
            assert!(
                !seen.contains(key),
                "{who} received forbidden {key}: {seen:?}"
            );
        }
    }

    // Liveliness: sensor 1 may announce itself but not controller 1.
    let _fake = sensor
        .liveliness()
        .declare_token(topics.alive(Role::Controller, 1))
        .await
        .unwrap();
    let _real = sensor
        .liveliness()
        .declare_token(topics.alive(Role::Sensor, 1))
        .await
        .unwrap();
    let own_token = topics.alive(Role::Sensor, 1);
    let tokens = collect_until(&alive, "sensor-1's own token", |s| {
        s.kind() == SampleKind::Put && s.key_expr().as_str() == own_token
    })
    .await;
    assert!(
        !tokens.contains(&topics.alive(Role::Controller, 1)),
        "sensor-1 impersonated controller-1: {tokens:?}"
    );

    // Queries: controller 1 serves its handshake; sensor 1 may ask it but not serve it.
    let controller = open(common_name(Role::Controller, 1)).await;
    let handshake = topics.intersection(IntersectionId(1), Stream::Handshake);
    let serve = |queryable: zenoh::query::Queryable<
        zenoh::handlers::FifoChannelHandler<zenoh::query::Query>,
    >,
                 answer: &'static str| {
        tokio::spawn(async move {
            while let Ok(q) = queryable.recv_async().await {
                let _ = q.reply(q.key_expr().clone(), answer).await;
            }
        })
    };
    let impostor = serve(
        sensor.declare_queryable(&handshake).await.unwrap(),
        "impostor",
    );
    let genuine = serve(
        controller.declare_queryable(&handshake).await.unwrap(),
        "genuine",
    );
    // The sensor asks from a second session (same certificate): a session's own queryables
    // answer its queries locally, without the router, so the impostor must be another session.
    let asker = open(common_name(Role::Sensor, 1)).await;
    let mut answers = Vec::new();
    let served = tokio::time::timeout(DEADLINE, async {
        loop {
            let replies = asker
                .get(&handshake)
                .target(zenoh::query::QueryTarget::All)
                .timeout(Duration::from_millis(500))
                .await
                .unwrap();
            while let Ok(reply) = replies.recv_async().await {
                if let Ok(sample) = reply.result() {
                    answers.push(sample.payload().try_to_string().unwrap().into_owned());
                }
            }
            if answers.iter().any(|a| a == "genuine") {
                break;
            }
        }
    })
    .await;
    assert!(
        served.is_ok(),
        "controller-1's handshake never answered: {answers:?}"
    );
    assert!(
        !answers.iter().any(|a| a == "impostor"),
        "sensor-1 served controller-1's handshake: {answers:?}"
    );
    // Controller 1 answers the world for intersection 1 only: its answer on intersection 2's
    // key is dropped, its own arrives.
    let other_ack = topics.intersection(IntersectionId(2), Stream::Ack);
    let own_ack = topics.intersection(IntersectionId(1), Stream::Ack);
    controller.put(&other_ack, "forged").await.unwrap();
    controller.put(&own_ack, "after").await.unwrap();
    let seen = collect_until_put(&world_sub, &own_ack, "after").await;
    assert!(
        !seen.contains(&other_ack),
        "the world received controller-1's answer for intersection 2: {seen:?}"
    );
    // And controller 1's own command does reach the world.
    let command = topics.intersection(IntersectionId(1), Stream::Command);
    controller.put(&command, "after").await.unwrap();
    collect_until_put(&world_sub, &command, "after").await;
    impostor.abort();
    genuine.abort();

    drop((sensor, asker, channel, controller, router));
    std::fs::remove_dir_all(&dir).unwrap();
}
