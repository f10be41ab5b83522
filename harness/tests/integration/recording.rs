//! Replaying damaged recordings in one process: records that pass their checksums but carry
//! arbitrary values make the replay differ or refuse, never panic. (`bench --record` and
//! `fuzzylight replay` from the outside are tested in fuzzylight-deploy.)

use std::path::PathBuf;

use fuzzylight_channel_sim::NoiseConfig;
use fuzzylight_harness::experiment::{EpisodeConfig, EpisodeTap, Learning, NamedStrategy};
use fuzzylight_harness::recording::{
    AgentSource, BenchRecorder, Pace, RecordedSetup, ReplayFrom, ReplayOptions, agent_for, replay,
};
use fuzzylight_proto::recording::{Reader, encode_record};
use fuzzylight_sim_world::{Scenario, WorldOptions};

use crate::util::MODEL;

/// 150 steps of FuzzyLight (the shipped model) on City1 under Gaussian noise s = 1, recorded
/// as `bench --record` does; shared by the property test: its directory and the file's bytes.
fn small_recording() -> &'static (PathBuf, Vec<u8>) {
    static FILE: std::sync::OnceLock<(PathBuf, Vec<u8>)> = std::sync::OnceLock::new();
    FILE.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("fuzzylight-prop-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("fl.rec");
        let scenario = Scenario::CITY1;
        let controller = NamedStrategy::from_name("fuzzylight").unwrap();
        let config = EpisodeConfig {
            steps: 150,
            noise: NoiseConfig {
                model: "gaussian:1".parse().unwrap(),
                ..NoiseConfig::default()
            },
            ..EpisodeConfig::default()
        };
        let (mut agent, source) = agent_for(&controller, Some(MODEL.as_ref()), 0)
            .unwrap()
            .unwrap();
        assert!(matches!(source, AgentSource::Checkpoint { .. }));
        let setup = RecordedSetup::of_episode(&controller, 0, &config, source);
        let mut recorder = BenchRecorder::new(&file, setup, &scenario.name(), config.steps);
        let mut world = scenario.load(WorldOptions::default()).unwrap();
        let learning = Learning {
            agent: &mut agent,
            explore_seed: None,
            learn: false,
        };
        fuzzylight_harness::experiment::run_episode_tapped(
            &mut world,
            &scenario.name(),
            0,
            &controller,
            &config,
            Some(learning),
            Some(&mut recorder as &mut dyn EpisodeTap),
        )
        .unwrap();
        recorder.finish().unwrap();
        let bytes = std::fs::read(&file).unwrap();
        (dir, bytes)
    })
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]

    /// Records that pass their checksums but carry arbitrary values (a buggy or hostile writer)
    /// make the replay differ or refuse, never panic.
    #[test]
    fn checksum_valid_records_with_arbitrary_values_never_panic_the_replay(
        pick in 0usize..1000,
        flips in proptest::collection::vec((0usize..4096, 1u8..=255), 1..6),
    ) {
        let (dir, bytes) = small_recording();
        let items: Vec<_> = Reader::open(bytes).unwrap().map(Result::unwrap).collect();
        let k = pick % (items.len() - 1);
        let (start, end) = (items[k].0 as usize, items[k + 1].0 as usize);
        let mut payload = bytes[start + 12..end].to_vec();
        for (at, x) in &flips {
            let i = at % payload.len();
            payload[i] ^= x;
        }
        // Only a payload that still decodes can be framed as a valid record.
        let Ok(record) = postcard::from_bytes::<fuzzylight_proto::recording::Record>(&payload)
        else {
            return Ok(());
        };
        let mut damaged = bytes[..start].to_vec();
        damaged.extend(encode_record(&record));
        damaged.extend(&bytes[end..]);
        let file = dir.join(format!("p{pick}-{}.rec", flips.len()));
        std::fs::write(&file, &damaged).unwrap();
        for from in [ReplayFrom::Received, ReplayFrom::Detections] {
            let options = ReplayOptions {
                path: file.clone(),
                pace: Pace::AsFastAsPossible,
                compare: true,
                intersection: None,
                model: None,
                from,
                print: true,
            };
            let _ = replay(&options, &mut Vec::new());
        }
    }
}
