//! Conformance against dumps of the real CityFlow: geometry, a 400-step trace and a 3600-step series.

use super::common;

use std::collections::BTreeMap;
use std::path::Path;

use fuzzylight_sim_world::data::Dataset;
use fuzzylight_sim_world::{SignalConfig, World, WorldOptions, read_text};

struct RefLink {
    rank: u8,
    length: f64,
    crosses: Vec<(f64, String, f64)>,
}

fn parse_geometry(text: &str) -> (BTreeMap<String, f64>, BTreeMap<String, RefLink>) {
    let mut lanes = BTreeMap::new();
    let mut links: BTreeMap<String, RefLink> = BTreeMap::new();
    let mut current: Option<String> = None;
    for line in text.lines() {
        let w: Vec<&str> = line.split_whitespace().collect();
        match w.first().copied() {
            Some("LANE") => {
                lanes.insert(w[1].to_string(), w[2].parse().unwrap());
            }
            Some("LINK") => {
                links.insert(
                    w[1].to_string(),
                    RefLink {
                        rank: w[3].parse().unwrap(),
                        length: w[5].parse().unwrap(),
                        crosses: Vec::new(),
                    },
                );
                current = Some(w[1].to_string());
            }
            Some("CROSS") => {
                let l = links.get_mut(current.as_ref().unwrap()).unwrap();
                l.crosses.push((
                    w[1].parse().unwrap(),
                    w[3].to_string(),
                    w[4].parse().unwrap(),
                ));
            }
            _ => {}
        }
    }
    (lanes, links)
}

/// Groups crosses by (rounded) distance and compares each group as a set.
fn crosses_match(ours: &[(f64, String, f64)], theirs: &[(f64, String, f64)]) -> Result<(), String> {
    if ours.len() != theirs.len() {
        return Err(format!(
            "{} crosses, reference {}",
            ours.len(),
            theirs.len()
        ));
    }
    let mut i = 0;
    while i < theirs.len() {
        let mut j = i;
        while j < theirs.len() && (theirs[j].0 - theirs[i].0).abs() < 1e-6 {
            j += 1;
        }
        let mut a: Vec<&(f64, String, f64)> = ours[i..j].iter().collect();
        let mut b: Vec<&(f64, String, f64)> = theirs[i..j].iter().collect();
        a.sort_by(|x, y| x.1.cmp(&y.1));
        b.sort_by(|x, y| x.1.cmp(&y.1));
        for (x, y) in a.iter().zip(&b) {
            if x.1 != y.1 || (x.0 - y.0).abs() > 1e-3 || (x.2 - y.2).abs() > 1e-3 {
                return Err(format!("cross {x:?} vs reference {y:?}"));
            }
        }
        i = j;
    }
    Ok(())
}

fn check_geometry(roadnet: &Path, flow: &Path, reference: &Path) {
    let world = World::from_files(roadnet, flow, WorldOptions::default()).unwrap();
    let (ref_lanes, ref_links) = parse_geometry(&read_text(reference).unwrap());
    let g = world.geometry();
    assert_eq!(g.lanes.len(), ref_lanes.len());
    for l in &g.lanes {
        let r = ref_lanes[&l.id];
        assert!(
            (l.length - r).abs() < 1e-3,
            "lane {} length {} vs {}",
            l.id,
            l.length,
            r
        );
    }
    assert_eq!(g.links.len(), ref_links.len());
    let mut exact_order = 0;
    for k in &g.links {
        let r = &ref_links[&k.id];
        assert_eq!(k.rank, r.rank, "link {} type", k.id);
        assert!(
            (k.length - r.length).abs() < 1e-3,
            "link {} length {} vs {}",
            k.id,
            k.length,
            r.length
        );
        if let Err(e) = crosses_match(&k.crosses, &r.crosses) {
            panic!("link {}: {e}", k.id);
        }
        if k.crosses.iter().zip(&r.crosses).all(|(a, b)| a.1 == b.1) {
            exact_order += 1;
        }
    }
    eprintln!(
        "geometry {}: {} lanes, {} links equal; cross order identical on {} links",
        reference.display(),
        g.lanes.len(),
        g.links.len(),
        exact_order
    );
}

/// [`check_geometry`] of `dataset` against CityFlow's dump `rel` (SKIPPED where missing).
fn geometry_matches(dataset: Dataset, rel: &str) {
    let Some((r, f)) = common::dataset(dataset) else {
        return;
    };
    let Some(g) = common::conformance(rel, "geometry dump") else {
        return;
    };
    check_geometry(&r, &f, &g);
}

#[test]
fn geometry_matches_cityflow_jinan() {
    geometry_matches(Dataset::JiNan1, "cityflow/geom_jinan_full.txt");
}

#[test]
fn geometry_matches_cityflow_hangzhou() {
    geometry_matches(Dataset::HangZhou1, "cityflow/geom_hangzhou_full.txt");
}

fn apply_plan(world: &mut World) {
    let p = common::plan(world.step_count());
    for i in 0..world.signals().len() {
        world.set_raw_phase(i, p);
    }
}

#[test]
fn trace_matches_cityflow_first_ten_vehicles() {
    let Some(trace) = common::conformance("cityflow/trace_jinan1_fixed30y5_first10.csv", "trace")
    else {
        return;
    };
    let Some(mut world) = common::jinan1(SignalConfig::default()) else {
        return;
    };
    let text = read_text(&trace).unwrap();
    // time -> vehicle -> (drivable, distance, speed)
    let mut expected: BTreeMap<u64, BTreeMap<String, (String, f64, f64)>> = BTreeMap::new();
    for line in text.lines().skip(1) {
        let w: Vec<&str> = line.split(',').collect();
        let t: f64 = w[0].parse().unwrap();
        expected.entry(t.round() as u64).or_default().insert(
            w[1].to_string(),
            (
                w[2].to_string(),
                w[3].parse().unwrap(),
                w[4].parse().unwrap(),
            ),
        );
    }
    let ids: Vec<String> = (0..10).map(|i| format!("flow_{i}_0")).collect();
    let mut compared = 0;
    for _ in 0..400 {
        apply_plan(&mut world);
        world.step();
        let t = world.step_count();
        let exp = expected.get(&t).cloned().unwrap_or_default();
        for id in &ids {
            let ours = world.vehicle_state(id);
            match (ours, exp.get(id)) {
                (None, None) => {}
                (Some(o), Some(e)) => {
                    assert!(
                        o.drivable == e.0
                            && (o.distance - e.1).abs() < 1e-3
                            && (o.speed - e.2).abs() < 1e-3,
                        "t={t} {id}: ours {o:?}, CityFlow {e:?}"
                    );
                    compared += 1;
                }
                (o, e) => panic!("t={t} {id}: ours {o:?}, CityFlow {e:?}"),
            }
        }
    }
    assert_eq!(compared, text.lines().count() - 1);
}

#[test]
fn series_matches_cityflow_fixed_plan() {
    let Some(series) = common::conformance("cityflow/series_jinan1_fixed30y5.csv", "series") else {
        return;
    };
    let Some(mut world) = common::jinan1(SignalConfig::default()) else {
        return;
    };
    let text = read_text(&series).unwrap();
    let mut rows = BTreeMap::new();
    for line in text.lines().skip(1) {
        let w: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
        rows.insert(
            w[0].round() as u64,
            (w[1] as usize, w[2] as usize, w[3], w[4] as usize),
        );
    }
    let mut mismatches = Vec::new();
    for _ in 0..3600 {
        apply_plan(&mut world);
        world.step();
        let t = world.step_count();
        if let Some(&(running, all, att, waiting)) = rows.get(&t) {
            let m = world.metrics();
            let ours = (
                world.running_vehicles(),
                world.live_vehicles(),
                m.engine_att,
                world.lane_waiting_total(),
            );
            eprintln!(
                "t={t}: ours {ours:?}, CityFlow {:?}",
                (running, all, att, waiting)
            );
            if ours.0 != running
                || ours.1 != all
                || ours.3 != waiting
                || ((ours.2 - att) / att).abs() > 1e-6
            {
                mismatches.push(t);
            }
        }
    }
    let m = world.metrics();
    eprintln!("final: {m:?}");
    assert!(
        mismatches.is_empty(),
        "series differs at t = {mismatches:?}"
    );
    assert!(
        (m.engine_att - 507.0926).abs() < 1e-3,
        "engine ATT {}",
        m.engine_att
    );
    assert!(
        (m.log_att - 440.23).abs() / 440.23 < 0.005,
        "log-ATT {}",
        m.log_att
    );
    assert_eq!(m.clearance_violations, 0);
}
