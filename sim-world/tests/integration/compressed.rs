//! `.json.gz` files load to the very world their plain `.json` gives; damaged ones are refused
//! with an error that names the file.

use super::common;

use std::io::Write;
use std::path::{Path, PathBuf};

use fuzzylight_sim_world::data::Dataset;
use fuzzylight_sim_world::{LoadErrorKind, World, WorldOptions, read_text};

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("simworld-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Steps `world` `n` times under the conformance plan, then its state hash and metrics.
fn run(mut world: World, n: usize) -> (fuzzylight_sim_world::StateHash, String) {
    for _ in 0..n {
        let p = common::plan(world.step_count());
        for i in 0..world.signals().len() {
            world.set_raw_phase(i, p);
        }
        world.step();
    }
    (world.state_hash(), format!("{:?}", world.metrics()))
}

fn gzip(text: &str) -> Vec<u8> {
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
    e.write_all(text.as_bytes()).unwrap();
    e.finish().unwrap()
}

#[test]
fn a_compressed_dataset_gives_the_same_world_as_the_plain_files() {
    for dataset in [Dataset::JiNan1, Dataset::HangZhou1] {
        // The files as they are found (the repository's .json.gz, or an override's files),
        // and both forms of them written here.
        let Some((r, f)) = common::dataset(dataset) else {
            return;
        };
        let (text_r, text_f) = (read_text(&r).unwrap(), read_text(&f).unwrap());
        let dir = temp_dir(&format!("gz-{dataset}"));
        let (plain_r, plain_f) = (dir.join("roadnet.json"), dir.join("flow.json"));
        let (packed_r, packed_f) = (dir.join("roadnet.json.gz"), dir.join("flow.json.gz"));
        std::fs::write(&plain_r, &text_r).unwrap();
        std::fs::write(&plain_f, &text_f).unwrap();
        std::fs::write(&packed_r, gzip(&text_r)).unwrap();
        std::fs::write(&packed_f, gzip(&text_f)).unwrap();
        let load = |r: &Path, f: &Path| World::from_files(r, f, WorldOptions::default()).unwrap();
        let plain = run(load(&plain_r, &plain_f), 600);
        assert_eq!(run(load(&packed_r, &packed_f), 600), plain, "{dataset}");
        assert_eq!(run(load(&r, &f), 600), plain, "{dataset} as found");
        assert_eq!(
            run(load(&packed_r, &plain_f), 600),
            plain,
            "{dataset} mixed"
        );

        // The same through a CityFlow config that names the compressed files.
        let config = dir.join("config.json");
        let text = serde_json::json!({
            "interval": 1.0, "seed": 0, "dir": format!("{}/", dir.display()),
            "roadnetFile": "roadnet.json.gz", "flowFile": "flow.json.gz",
            "rlTrafficLight": true, "laneChange": false, "saveReplay": false,
        });
        std::fs::write(&config, text.to_string()).unwrap();
        let from_config = World::from_cityflow_config(&config).unwrap();
        assert_eq!(
            run(from_config, 100),
            run(load(&plain_r, &plain_f), 100),
            "{dataset} config"
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}

#[test]
fn a_damaged_gzip_file_is_refused_with_its_name() {
    let Some((r, f)) = common::dataset(Dataset::JiNan1) else {
        return;
    };
    let dir = temp_dir("gz-damaged");
    let bytes = gzip(&read_text(&r).unwrap());

    let cut = dir.join("cut_roadnet.json.gz");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let e = World::from_files(&cut, &f, WorldOptions::default())
        .err()
        .unwrap();
    assert!(matches!(e.kind, LoadErrorKind::Gzip(_)), "{e}");
    let msg = e.to_string();
    assert!(
        msg.starts_with(&cut.display().to_string()) && msg.contains("not valid gzip"),
        "{msg}"
    );

    let mut flipped = bytes.clone();
    let n = flipped.len();
    flipped[n / 2] ^= 0x55;
    let bad = dir.join("flipped_roadnet.json.gz");
    std::fs::write(&bad, &flipped).unwrap();
    let e = World::from_files(&bad, &f, WorldOptions::default())
        .err()
        .unwrap();
    assert!(e.to_string().contains("flipped_roadnet.json.gz"), "{e}");
    assert!(matches!(e.kind, LoadErrorKind::Gzip(_)), "{e}");

    // Plain JSON under a .gz name, and gzip under a .json name.
    let plain_as_gz = dir.join("flow.json.gz");
    std::fs::write(&plain_as_gz, read_text(&f).unwrap()).unwrap();
    let e = World::from_files(&r, &plain_as_gz, WorldOptions::default())
        .err()
        .unwrap();
    assert!(
        e.to_string().contains("flow.json.gz: not valid gzip"),
        "{e}"
    );
    let gz_as_json = dir.join("roadnet.json");
    std::fs::write(&gz_as_json, &bytes).unwrap();
    let e = World::from_files(&gz_as_json, &f, WorldOptions::default())
        .err()
        .unwrap();
    assert!(matches!(e.kind, LoadErrorKind::NotUtf8(_)), "{e}");
    assert!(
        e.to_string().contains("roadnet.json: not UTF-8 text"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).ok();
}
