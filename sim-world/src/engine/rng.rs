//! The engine's random stream: CityFlow's `std::mt19937` ([`rand_mt::Mt`]), in a wrapper that
//! can be saved and restored exactly (an archive, [`crate::snapshot_file`]).
//!
//! `rand_mt` does not expose its state, but it rebuilds a generator from 624 consecutive
//! outputs ([`Mt::from`]), which then continues after them. So the saved form is the next 624
//! outputs (computed on a copy); the restored stream first hands those out, then continues
//! with the rebuilt generator: the same numbers in the same order as the saved stream.

use rand_mt::Mt;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// How many outputs rebuild the generator.
const N: usize = 624;

/// CityFlow's Mersenne Twister, saveable.
#[derive(Clone)]
pub struct Rng {
    mt: Mt,
    /// Outputs to hand out before `mt`'s, last first.
    pending: Vec<u32>,
}

impl Rng {
    /// `std::mt19937(seed)`.
    pub fn new(seed: u32) -> Self {
        Rng {
            mt: Mt::new(seed),
            pending: Vec::new(),
        }
    }

    /// The next output.
    #[inline]
    pub fn next_u32(&mut self) -> u32 {
        match self.pending.pop() {
            Some(x) => x,
            None => self.mt.next_u32(),
        }
    }

    /// The next `N` outputs (the stream itself is unchanged).
    fn peek(&self) -> Vec<u32> {
        let mut c = self.clone();
        (0..N).map(|_| c.next_u32()).collect()
    }
}

impl Serialize for Rng {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.peek().serialize(s)
    }
}

impl<'de> Deserialize<'de> for Rng {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let next: Vec<u32> = Vec::deserialize(d)?;
        let key: [u32; N] = next.as_slice().try_into().map_err(|_| {
            serde::de::Error::custom(format!(
                "the random stream needs {N} outputs, got {}",
                next.len()
            ))
        })?;
        let mut pending = next;
        pending.reverse();
        Ok(Rng {
            mt: Mt::from(key),
            pending,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_restored_stream_continues_the_saved_one() {
        let mut a = Rng::new(7);
        for _ in 0..1000 {
            a.next_u32();
        }
        let bytes = serde_json::to_vec(&a).unwrap();
        let mut b: Rng = serde_json::from_slice(&bytes).unwrap();
        for _ in 0..3 * N {
            assert_eq!(a.next_u32(), b.next_u32());
        }
        // saved again mid-way through its pending outputs
        let mut c = Rng::new(1);
        let bytes = serde_json::to_vec(&c).unwrap();
        let mut d: Rng = serde_json::from_slice(&bytes).unwrap();
        for _ in 0..10 {
            d.next_u32();
            c.next_u32();
        }
        let mut e: Rng = serde_json::from_slice(&serde_json::to_vec(&d).unwrap()).unwrap();
        for _ in 0..2 * N {
            assert_eq!(c.next_u32(), e.next_u32());
        }
        assert_eq!(Rng::new(5).next_u32(), Mt::new(5).next_u32());
    }
}
