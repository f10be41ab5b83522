//! The detection frames a lockstep world keeps between a controller's decision rounds, so a
//! controller that fuses measurements ([`fuzzylight_proto::lockstep`]: a round carries the
//! frames of the steps before it, then its own) gets them in one exchange. IO-free.
//!
//! The rule, the same in the world node and in the in-process episode: at every step at which
//! intersection `i` is not due, its frame is kept (at most `fuse − 1`, the oldest leaving
//! first); a round of `i` takes them all, oldest first, before its own step's frame.

use std::collections::VecDeque;

use fuzzylight_proto::Detections;

/// Most frames kept per intersection: a round carries at most
/// [`MAX_FRAMES_PER_ROUND`](fuzzylight_proto::lockstep::MAX_FRAMES_PER_ROUND), its own included.
pub const MAX_KEPT_FRAMES: usize = fuzzylight_proto::lockstep::MAX_FRAMES_PER_ROUND as usize - 1;

/// The frames kept for one intersection since its last round.
#[derive(Debug, Clone, Default)]
pub struct FrameRing {
    frames: VecDeque<Detections>,
    cap: usize,
}

impl FrameRing {
    /// A ring for rounds of `fuse` frames (1: keeps nothing; at most [`MAX_KEPT_FRAMES`] + 1).
    pub fn new(fuse: u32) -> Self {
        let cap = (fuse.saturating_sub(1) as usize).min(MAX_KEPT_FRAMES);
        Self {
            frames: VecDeque::with_capacity(cap),
            cap,
        }
    }

    /// True when frames between rounds are kept.
    pub fn keeps(&self) -> bool {
        self.cap > 0
    }

    /// Keeps a frame of a step at which the intersection is not due.
    pub fn keep(&mut self, frame: Detections) {
        if self.cap == 0 {
            return;
        }
        if self.frames.len() == self.cap {
            self.frames.pop_front();
        }
        self.frames.push_back(frame);
    }

    /// Frames kept, oldest first.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// True when nothing is kept.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Takes the kept frames, oldest first (a round).
    pub fn take(&mut self) -> Vec<Detections> {
        self.frames.drain(..).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use fuzzylight_proto::{Header, IntersectionId, Seconds};

    fn frame(seq: u64) -> Detections {
        Detections {
            header: Header {
                intersection: IntersectionId(0),
                seq,
                sim_time: Seconds(seq as f64),
                epoch: 0,
            },
            vehicles: Vec::new(),
        }
    }

    #[test]
    fn a_ring_keeps_the_last_fuse_minus_one_frames_oldest_first() {
        let mut single = FrameRing::new(1);
        assert!(!single.keeps());
        single.keep(frame(1));
        assert!(single.is_empty());
        let mut ring = FrameRing::new(4);
        assert!(ring.keeps());
        for s in 1..=5 {
            ring.keep(frame(s));
        }
        assert_eq!(ring.len(), 3);
        let seqs: Vec<u64> = ring.take().iter().map(|f| f.header.seq).collect();
        assert_eq!(seqs, vec![3, 4, 5]);
        assert!(ring.is_empty());
        assert_eq!(FrameRing::new(u32::MAX).cap, MAX_KEPT_FRAMES);
    }
}
