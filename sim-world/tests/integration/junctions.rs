//! Any intersection as controllers see it (`fuzzylight_sim_world::junction`): lanes,
//! movements, and the pinned green/clearance rule on the benchmark and the foreign roadnets.

use fuzzylight_sim_world::data::{self, Dataset, Foreign};
use fuzzylight_sim_world::layout::junctions_of;
use fuzzylight_sim_world::roadnet::Movement;
use fuzzylight_sim_world::{JunctionReport, PhaseKind, read_text};

fn reports(path: std::path::PathBuf) -> Option<Vec<JunctionReport>> {
    let path = data::require(path, "roadnet")?;
    let text = read_text(&path).unwrap();
    Some(junctions_of(&text, &path.display().to_string()).unwrap())
}

#[test]
fn the_benchmark_intersection_has_one_clearance_phase_and_always_green_right_turns() {
    let Some((roadnet, _)) = Dataset::JiNan1.require() else {
        return;
    };
    let Some(all) = reports(roadnet) else {
        return;
    };
    assert_eq!(all.len(), 12);
    for r in &all {
        let j = &r.junction;
        assert_eq!(r.controller_phases, Ok(vec![1, 2, 3, 4]), "{}", j.id);
        assert_eq!(
            (j.entering.len(), j.exiting.len(), j.movements.len()),
            (12, 12, 12)
        );
        assert_eq!(j.green_phases(), (1..=8).collect::<Vec<_>>(), "{}", j.id);
        assert_eq!(j.phases[0].kind, PhaseKind::Clearance);
        for m in &j.movements {
            assert_eq!(
                m.always_green,
                m.kind == Movement::Right,
                "{} {}",
                j.id,
                m.index
            );
            assert_eq!(m.lanes.len(), 1);
        }
        assert_eq!(j.uncontrolled, None);
        // Every entering lane but the right-turn lanes starts a controlled movement.
        assert_eq!(j.idle_lanes(), vec![2, 5, 8, 11], "{}", j.id);
    }
}

#[test]
fn foreign_intersections_get_their_green_phases_and_the_reason_when_uncontrolled() {
    let Some(example) = reports(Foreign::CityFlowExample.roadnet()) else {
        return;
    };
    let j = &example[0].junction;
    assert_eq!((j.entering.len(), j.exiting.len()), (28, 28));
    assert_eq!(j.green_phases(), vec![0, 2, 4, 6]);
    assert_eq!(example[0].controller_phases, Ok(vec![0, 2, 4, 6]));

    let Some(cologne) = reports(Foreign::Cologne3.roadnet()) else {
        return;
    };
    assert_eq!(cologne.len(), 29);
    let controlled: Vec<_> = cologne
        .iter()
        .filter(|r| r.junction.uncontrolled.is_none())
        .map(|r| (r.junction.id.as_str(), r.junction.green_phases()))
        .collect();
    assert_eq!(
        controlled,
        vec![
            ("360082", vec![0, 4]),
            ("360086", vec![0, 4]),
            ("cluster_2415878664_254486231_359566_359576", vec![0, 4]),
        ]
    );
    let single = cologne
        .iter()
        .find(|r| r.junction.id == "276659756")
        .unwrap();
    assert_eq!(
        single.junction.uncontrolled.as_deref(),
        Some("a single phase (30 s): nothing to choose")
    );
    let none = cologne
        .iter()
        .find(|r| r.junction.id == "2492536453")
        .unwrap();
    assert_eq!(
        none.junction.uncontrolled.as_deref(),
        Some("it has no movements (roadLinks)")
    );
    // Cologne's 3 s and 6 s phases after a 33 s green are clearances.
    let j = &cologne
        .iter()
        .find(|r| r.junction.id == "360086")
        .unwrap()
        .junction;
    let kinds: Vec<_> = j.phases.iter().map(|p| (p.time, p.kind)).collect();
    assert_eq!(kinds[1], (3.0, PhaseKind::Clearance));
    assert_eq!(kinds[2], (6.0, PhaseKind::Clearance));

    let Some(atlanta) = reports(Foreign::Atlanta1x5.roadnet()) else {
        return;
    };
    let greens: Vec<_> = atlanta
        .iter()
        .map(|r| r.junction.green_phases().len())
        .collect();
    assert_eq!(greens, vec![2, 1, 2, 4, 4, 0]);
}
