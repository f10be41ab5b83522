//! The replay buffer: the last `capacity` transitions, sampled uniformly without replacement.

use std::collections::VecDeque;

use rand::seq::index;
use rand_chacha::ChaCha8Rng;

use super::PhaseState;

/// One step of experience of one intersection.
#[derive(Debug, Clone, PartialEq)]
pub struct Transition {
    /// The lanes of the phase given the green, at the decision.
    pub s: PhaseState,
    /// The action in the actor's units: the first value [`Agent::act`](super::Agent::act)
    /// returned (the noisy action when exploring).
    pub a: f32,
    /// Unscaled reward `−Σ q(l)` over the entering lanes after the green, from the controller's
    /// own recovered data; training multiplies it by `reward_scale`.
    pub r: f32,
    /// The lanes of the phase chosen at the next decision, then.
    pub s_next: PhaseState,
}

/// A bounded FIFO of transitions.
#[derive(Debug, Clone)]
pub(crate) struct ReplayBuffer {
    capacity: usize,
    items: VecDeque<Transition>,
}

impl ReplayBuffer {
    pub(crate) fn new(capacity: usize) -> Self {
        Self {
            capacity,
            items: VecDeque::with_capacity(capacity.min(1 << 16)),
        }
    }

    pub(crate) fn len(&self) -> usize {
        self.items.len()
    }

    /// Appends, evicting the oldest transition when full.
    pub(crate) fn push(&mut self, t: Transition) {
        if self.capacity == 0 {
            return;
        }
        if self.items.len() == self.capacity {
            self.items.pop_front();
        }
        self.items.push_back(t);
    }

    /// `n` distinct transitions chosen uniformly (`n ≤ len`).
    pub(crate) fn sample(&self, rng: &mut ChaCha8Rng, n: usize) -> Vec<&Transition> {
        index::sample(rng, self.items.len(), n)
            .into_iter()
            .map(|i| &self.items[i])
            .collect()
    }

    #[cfg(test)]
    pub(crate) fn iter(&self) -> impl Iterator<Item = &Transition> {
        self.items.iter()
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;

    use super::*;

    fn t(r: f32) -> Transition {
        Transition {
            s: vec![[0.0; 4]; 2],
            a: 0.5,
            r,
            s_next: vec![[0.0; 4]; 2],
        }
    }

    #[test]
    fn capacity_evicts_oldest() {
        let mut b = ReplayBuffer::new(3);
        for i in 0..5 {
            b.push(t(i as f32));
        }
        assert_eq!(b.len(), 3);
        let rs: Vec<f32> = b.iter().map(|t| t.r).collect();
        assert_eq!(rs, [2.0, 3.0, 4.0]);
    }

    #[test]
    fn sampling_is_seeded_distinct_and_uniform() {
        let mut b = ReplayBuffer::new(100);
        for i in 0..10 {
            b.push(t(i as f32));
        }
        let draw = |seed| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            b.sample(&mut rng, 4)
                .iter()
                .map(|t| t.r)
                .collect::<Vec<_>>()
        };
        assert_eq!(draw(1), draw(1));
        assert_ne!(draw(1), draw(2));
        let one = draw(3);
        let mut sorted = one.clone();
        sorted.sort_by(f32::total_cmp);
        sorted.dedup();
        assert_eq!(sorted.len(), 4, "{one:?}");
        // Every index is drawn about equally often: 4/10 per draw.
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut counts = [0usize; 10];
        for _ in 0..10_000 {
            for t in b.sample(&mut rng, 4) {
                counts[t.r as usize] += 1;
            }
        }
        for c in counts {
            assert!((3700..4300).contains(&c), "{counts:?}");
        }
    }
}
