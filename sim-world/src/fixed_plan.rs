//! The signal's own fixed plan, run while its controller is gone or silent: every green phase
//! of the roadnet in turn (the benchmark's 1, 2, …, 8), each for a fixed number of steps (the
//! signal's state machine still runs every clearance).

use crate::SignalState;

/// A fixed-time plan.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FixedPlan {
    green_steps: u32,
    greens: Vec<usize>,
}

impl FixedPlan {
    /// Greens of `green_steps` over `greens` ([`crate::SignalPlan::all_greens`]), in turn.
    pub fn new(green_steps: u32, greens: &[usize]) -> Self {
        Self {
            green_steps: green_steps.max(1),
            greens: greens.to_vec(),
        }
    }

    /// Green steps of each phase.
    pub fn green_steps(&self) -> u32 {
        self.green_steps
    }

    /// The green the plan requests after `current`.
    pub fn next_after(&self, current: usize) -> usize {
        crate::signal::next_in(&self.greens, current)
    }

    /// The phase to request now, if the plan changes it.
    pub fn decide(&self, state: &SignalState) -> Option<usize> {
        if state.in_clearance || state.elapsed_steps < self.green_steps {
            return None;
        }
        let next = crate::signal::next_in(&self.greens, state.current_green);
        (next != state.current_green).then_some(next)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(current_green: usize, in_clearance: bool, elapsed_steps: u32) -> SignalState {
        SignalState {
            current_green,
            in_clearance,
            requested: current_green,
            elapsed_steps,
        }
    }

    #[test]
    fn cycles_through_the_greens_after_the_fixed_time() {
        let plan = FixedPlan::new(15, &[1, 2, 3, 4]);
        assert_eq!(plan.decide(&state(1, false, 14)), None);
        assert_eq!(plan.decide(&state(1, false, 15)), Some(2));
        assert_eq!(plan.decide(&state(4, false, 20)), Some(1));
        assert_eq!(
            plan.decide(&state(2, true, 30)),
            None,
            "never during a clearance"
        );
    }
}
