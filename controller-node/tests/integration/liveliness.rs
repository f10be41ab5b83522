//! Security issue (#20), item 1: liveliness alone steers nothing. A sensor's liveliness token
//! (which anyone on the router may declare, keyed run or not) can at most move its controller to
//! the fixed plan — the safe side — and never choose a phase: a decision is adaptive only on
//! data the controller accepted (sealed, in a keyed pair) for the step (lockstep) or no older
//! than `fallback.stale_after_s` (real time). A forged token for a silent sensor makes a
//! lockstep controller wait out `data_wait_ms` and then take the fixed plan, step after step;
//! in real time it keeps nothing "alive" past the staleness bound.

use fuzzylight_controller_node::control::{Input, Poll, SensorView};
use fuzzylight_controller_node::testing::layout;
use fuzzylight_controller_node::{BaselineConfig, Control, FallbackConfig, FallbackPlan};
use fuzzylight_proto::{Envelope, Message, Seconds, SignalStatus};

use crate::hostile::{controller, measurement, status};

fn control() -> Control {
    Control::new(
        controller(),
        FallbackPlan::new(BaselineConfig::default(), &layout()),
        15,
        FallbackConfig::default(),
    )
}

fn status_at(step: u64) -> SignalStatus {
    let mut s = status();
    s.header.seq = step;
    s.header.sim_time = Seconds(step as f64);
    s
}

#[test]
fn a_liveliness_token_without_data_never_makes_a_decision_adaptive() {
    let mut c = control();
    let mut plan = FallbackPlan::new(BaselineConfig::default(), &layout());
    let forged = SensorView {
        present: true,
        wait_over: false,
    };
    for step in (15..=300).step_by(15) {
        let s = status_at(step);
        c.handle(Input::Status(s));
        // Present but silent: the controller waits (it chooses nothing) ...
        assert_eq!(c.poll(forged, None), Poll::Wait, "step {step}");
        // ... and once the wait is over it takes the fixed plan, whatever the token says.
        let over = SensorView {
            present: true,
            wait_over: true,
        };
        let Poll::Answer(d) = c.poll(over, None) else {
            panic!("step {step}: no answer after the wait");
        };
        assert!(!d.adaptive, "step {step}: adaptive without data");
        assert_eq!(d.request, Some(plan.request(step, &s)), "step {step}");
    }
    assert_eq!(c.counters().fallback_decisions, 20);
}

#[test]
fn only_accepted_data_makes_a_decision_adaptive_and_a_lost_token_only_stops_the_wait() {
    let mut c = control();
    let queue = [9, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0];
    // With the step's data, the decision is adaptive even with no token at all.
    c.handle(Input::Status(status_at(15)));
    let y = Envelope::Plain(Message::Measurement(measurement(c.pipeline(), 15, &queue)));
    c.handle(Input::Sensor(&y));
    let absent = SensorView {
        present: false,
        wait_over: false,
    };
    let Poll::Answer(d) = c.poll(absent, None) else {
        panic!("no answer with the step's data");
    };
    assert!(d.adaptive);
    // Without data, a token that went (a sensor that left) ends the wait at once: fixed plan.
    c.handle(Input::Status(status_at(30)));
    let Poll::Answer(d) = c.poll(absent, None) else {
        panic!("a sensor that left is not waited for");
    };
    assert!(!d.adaptive);
}

#[test]
fn in_real_time_a_token_keeps_nothing_alive_past_the_staleness_bound() {
    let f = FallbackConfig::default();
    let last = 100.0;
    // A token with no data ever, or with data older than the bound: fixed plan.
    assert!(!f.realtime_fresh(true, None, last));
    assert!(!f.realtime_fresh(true, Some(last), last + f.stale_after_s + 0.01));
    assert!(!f.realtime_fresh(true, Some(last), last + 3600.0));
    // Fresh data with the token: adaptive; fresh data without it: the fixed plan (safe side).
    assert!(f.realtime_fresh(true, Some(last), last + f.stale_after_s));
    assert!(!f.realtime_fresh(false, Some(last), last + 0.1));
}
