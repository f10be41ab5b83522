//! The signal state machine, phase requests and the clearance monitor.

use fuzzylight_sim_world::{SignalConfig, SignalError};

use super::common;

#[test]
fn a_change_gives_five_steps_of_clearance_then_the_new_green() {
    let Some(mut w) = common::jinan1(SignalConfig::default()) else {
        return;
    };
    for _ in 0..15 {
        w.step();
        assert_eq!(w.engine_phase(0), 1);
    }
    let s = w.signal_state(0);
    assert_eq!(
        (
            s.current_green,
            s.in_clearance,
            s.requested,
            s.elapsed_steps
        ),
        (1, false, 1, 15)
    );
    w.request_phase(0, 2).unwrap();
    for k in 0..5 {
        w.step();
        assert_eq!(w.engine_phase(0), 0, "clearance step {k}");
        assert!(w.signal_state(0).in_clearance);
    }
    w.step();
    assert_eq!(w.engine_phase(0), 2);
    let s = w.signal_state(0);
    assert_eq!(
        (s.current_green, s.in_clearance, s.elapsed_steps),
        (2, false, 1)
    );
    // the other signals kept their green
    assert_eq!(w.engine_phase(1), 1);
    assert_eq!(w.metrics().clearance_violations, 0);
}

#[test]
fn bad_requests_are_refused() {
    let Some(mut w) = common::jinan1(SignalConfig::default()) else {
        return;
    };
    assert!(matches!(
        w.request_phase(0, 0),
        Err(SignalError::ClearancePhase { .. })
    ));
    assert!(matches!(
        w.request_phase(0, 9),
        Err(SignalError::PhaseOutOfRange { num_phases: 9, .. })
    ));
    assert!(matches!(
        w.request_phase(12, 1),
        Err(SignalError::NoSuchSignal { count: 12, .. })
    ));
}

#[test]
fn min_green_holds_a_request_and_max_green_moves_on() {
    let cfg = SignalConfig {
        min_green_steps: Some(20),
        max_green_steps: Some(40),
        ..Default::default()
    };
    let Some(mut w) = common::jinan1(cfg) else {
        return;
    };
    w.request_phase(0, 3).unwrap();
    for _ in 0..20 {
        w.step();
        assert_eq!(w.engine_phase(0), 1);
    }
    w.step();
    assert_eq!(w.engine_phase(0), 0);
    for _ in 0..5 {
        w.step();
    }
    assert_eq!(w.engine_phase(0), 3);
    // signal 1 got no request: after 40 steps of phase 1 it moves on to phase 2 by itself
    assert_eq!(w.engine_phase(1), 1);
    for _ in 0..14 {
        w.step();
    }
    assert_eq!(w.engine_phase(1), 1);
    w.step();
    assert_eq!(w.engine_phase(1), 0);
    assert_eq!(w.signal_state(1).requested, 2);
}

#[test]
fn the_state_machine_never_violates_clearance() {
    let Some(mut w) = common::jinan1(SignalConfig::default()) else {
        return;
    };
    let mut x = 12345u32;
    for _ in 0..400 {
        for i in 0..w.signals().len() {
            x = x.wrapping_mul(1103515245).wrapping_add(12345);
            if (x >> 16).is_multiple_of(3) {
                w.request_phase(i, 1 + ((x >> 8) % 8) as usize).unwrap();
            }
        }
        w.step();
    }
    assert_eq!(w.metrics().clearance_violations, 0);
}

#[test]
fn a_raw_switch_without_clearance_is_a_violation() {
    let Some(mut w) = common::jinan1(SignalConfig::default()) else {
        return;
    };
    for _ in 0..10 {
        w.step();
    }
    w.set_raw_phase(0, 3);
    w.step();
    assert_eq!(w.metrics().clearance_violations, 1);
    // Phase 0 for 5 steps, then phase 1 is fine; only 3 steps of clearance is not.
    for (clearance_steps, next, violations) in [(5, 1, 1), (3, 2, 2)] {
        w.set_raw_phase(0, 0);
        for _ in 0..clearance_steps {
            w.step();
        }
        w.set_raw_phase(0, next);
        w.step();
        assert_eq!(
            w.metrics().clearance_violations,
            violations,
            "phase {next} after {clearance_steps} steps of clearance"
        );
    }
}

#[test]
fn observation_matches_lane_queries() {
    let Some(mut w) = common::jinan1(SignalConfig::default()) else {
        return;
    };
    for _ in 0..200 {
        w.step();
    }
    let mut obs = Default::default();
    w.observe(0, &mut obs);
    assert_eq!(obs.time, 200.0);
    assert_eq!(obs.entering.len(), 12);
    assert_eq!(obs.exiting.len(), 12);
    for (k, lane) in w.signals()[0].entering.iter().enumerate() {
        let q = w.lane_vehicles(&lane.lane_id).unwrap();
        assert_eq!(q.len(), obs.entering[k].vehicles.len());
        let waiting = q.iter().filter(|v| v.1.speed < 0.1).count() as u32;
        assert_eq!(waiting, obs.entering[k].waiting);
        for (a, b) in q.iter().zip(&obs.entering[k].vehicles) {
            assert_eq!(a.1, *b);
            assert!((b.distance + b.to_stop_line - lane.length).abs() < 1e-9);
        }
    }
    assert!(obs.entering.iter().map(|l| l.vehicles.len()).sum::<usize>() > 0);
}
