//! The world node's SPaT on zenoh (`fuzzylight/<scope>/i/<id>/spat`): what a subscriber of a
//! real lockstep deployment receives is, message for message and byte for byte, what the
//! in-process episode of the same run derives (`bench --spat`), in order, and every message is
//! valid against `docs/spat.schema.json`. (That the messages announce the real changes is
//! sim-world's `spat` test; this one shows the node publishes them.)

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use fuzzylight_deploy::launcher::Deployment;
use fuzzylight_harness::experiment::{NamedStrategy, run_episode_tapped};
use fuzzylight_harness::spat::SpatTap;
use fuzzylight_proto::topics::{Stream, Topics};
use fuzzylight_sim_world::spat::SpatConfig;
use fuzzylight_sim_world::{Scenario, WorldOptions};

use crate::common::{episode, options, scratch_dir};

/// The in-process episode's messages, per intersection index, in step order.
fn in_process(steps: u64, controller: &str) -> BTreeMap<u32, Vec<String>> {
    let scenario = Scenario::CITY1;
    let mut world = scenario.load(WorldOptions::default()).unwrap();
    let file = scratch_dir("spat-in-process").join("spat.jsonl");
    let mut tap = SpatTap::create(&file, &world, SpatConfig::default()).unwrap();
    let spec = NamedStrategy::from_name(controller).unwrap();
    let config = episode(steps, "none");
    run_episode_tapped(
        &mut world,
        &scenario.name(),
        0,
        &spec,
        &config,
        None,
        Some(&mut tap),
    )
    .unwrap();
    tap.finish().unwrap();
    let mut out: BTreeMap<u32, Vec<String>> = BTreeMap::new();
    for line in std::fs::read_to_string(&file).unwrap().lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        let id = v["intersections"][0]["id"]["id"].as_u64().unwrap() as u32;
        out.entry(id).or_default().push(line.to_owned());
    }
    out
}

#[test]
fn the_world_node_publishes_each_signals_spat_as_the_in_process_run_derives_it() {
    let steps = 900;
    let controller = "max-pressure";
    let want = in_process(steps, controller);
    assert_eq!(want.len(), 4, "four signals");

    let mut o = options(steps, controller);
    o.min_step_ms = 5.0;
    o.in_process = Vec::new();
    let d = Deployment::start(o).expect("deployment");
    let topics = Topics::new(d.scope()).unwrap();
    let client = d.client_config();
    let got: Arc<Mutex<BTreeMap<u32, Vec<String>>>> = Arc::default();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .unwrap();
    let session = rt.block_on(async {
        let config = client;
        fuzzylight_runtime::open_session(&config).await.unwrap()
    });
    let sink = got.clone();
    let parse = topics.clone();
    let _subscriber = rt
        .block_on(async {
            session
                .declare_subscriber(topics.every_intersection(Stream::Spat))
                .callback(move |sample| {
                    let Some((id, Stream::Spat)) =
                        parse.parse_intersection(sample.key_expr().as_str())
                    else {
                        return;
                    };
                    let text = String::from_utf8_lossy(&sample.payload().to_bytes()).into_owned();
                    sink.lock().unwrap().entry(id.0).or_default().push(text);
                })
                .await
        })
        .unwrap();
    let report = d.finish(Duration::from_secs(120)).expect("report");
    assert!(report.world.completed);
    rt.block_on(async {
        let _ = session.close().await;
    });

    let schema: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../docs/spat.schema.json"
        ))
        .unwrap(),
    )
    .unwrap();
    let validator = jsonschema::draft202012::new(&schema).unwrap();
    let got = got.lock().unwrap();
    assert_eq!(
        got.len(),
        4,
        "every signal's SPaT arrived: {:?}",
        got.keys()
    );
    for (id, messages) in got.iter() {
        let expected = &want[id];
        // The subscriber came up after the world started: what it received is the tail of
        // the episode's messages, in order, with none lost on loopback.
        let first = expected
            .iter()
            .position(|m| m == &messages[0])
            .unwrap_or_else(|| panic!("signal {id}: {} is not derived in process", messages[0]));
        assert_eq!(
            messages.as_slice(),
            &expected[first..],
            "signal {id}: the published SPaT from its step {first} on"
        );
        assert!(
            messages.len() >= expected.len() / 2,
            "signal {id}: {} of {} messages",
            messages.len(),
            expected.len()
        );
        for m in messages {
            let v: serde_json::Value = serde_json::from_str(m).unwrap();
            let errors: Vec<String> = validator.iter_errors(&v).map(|e| e.to_string()).collect();
            assert!(errors.is_empty(), "signal {id}: {m}: {errors:?}");
        }
    }
}
