//! A fixed-size set of small indices, iterated in increasing order: the engine's occupied
//! drivables and non-empty waiting buffers, and the metrics' active signals, so that a step
//! visits what holds vehicles instead of the whole network.

/// A bitset over `0..n`.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub(crate) struct BitSet {
    words: Vec<u64>,
}

impl BitSet {
    /// The empty set over `0..n`.
    pub(crate) fn new(n: usize) -> BitSet {
        BitSet {
            words: vec![0; n.div_ceil(64)],
        }
    }

    /// Makes room for the members `0..n`.
    pub(crate) fn grow(&mut self, n: usize) {
        if self.words.len() < n.div_ceil(64) {
            self.words.resize(n.div_ceil(64), 0);
        }
    }

    /// Adds `i`.
    #[inline]
    pub(crate) fn insert(&mut self, i: u32) {
        self.words[(i / 64) as usize] |= 1 << (i % 64);
    }

    /// Removes `i`.
    #[inline]
    pub(crate) fn remove(&mut self, i: u32) {
        self.words[(i / 64) as usize] &= !(1 << (i % 64));
    }

    /// Whether `i` is in the set.
    #[inline]
    pub(crate) fn contains(&self, i: u32) -> bool {
        self.words
            .get((i / 64) as usize)
            .is_some_and(|w| w & (1 << (i % 64)) != 0)
    }

    /// Number of 64-bit words.
    #[inline]
    pub(crate) fn n_words(&self) -> usize {
        self.words.len()
    }

    /// Word `w`: the members `64w..64w + 64` as bits.
    #[inline]
    pub(crate) fn word(&self, w: usize) -> u64 {
        self.words[w]
    }

    /// Sets word `w` to `bits`.
    #[inline]
    pub(crate) fn set_word(&mut self, w: usize, bits: u64) {
        self.words[w] = bits;
    }

    /// Appends the members below `limit` to `out`, in increasing order.
    pub(crate) fn collect_below(&self, limit: u32, out: &mut Vec<u32>) {
        for (w, &word) in self.words.iter().enumerate() {
            let base = w as u32 * 64;
            if base >= limit {
                break;
            }
            let mut bits = word;
            while bits != 0 {
                let i = base + bits.trailing_zeros();
                if i >= limit {
                    break;
                }
                out.push(i);
                bits &= bits - 1;
            }
        }
    }

    /// Appends all members to `out`, in increasing order.
    pub(crate) fn collect(&self, out: &mut Vec<u32>) {
        self.collect_below(u32::MAX, out);
    }
}

/// The members of `word` number `w` of a bitset, in increasing order.
#[inline]
pub(crate) fn bits_of(w: usize, word: u64) -> impl Iterator<Item = u32> {
    let base = w as u32 * 64;
    let mut bits = word;
    std::iter::from_fn(move || {
        if bits == 0 {
            None
        } else {
            let i = base + bits.trailing_zeros();
            bits &= bits - 1;
            Some(i)
        }
    })
}

#[cfg(test)]
mod tests {
    use super::BitSet;

    #[test]
    fn members_in_increasing_order() {
        let mut s = BitSet::new(200);
        for i in [199, 0, 64, 63, 130, 5] {
            s.insert(i);
        }
        s.remove(130);
        let mut out = Vec::new();
        s.collect(&mut out);
        assert_eq!(out, vec![0, 5, 63, 64, 199]);
        out.clear();
        s.collect_below(64, &mut out);
        assert_eq!(out, vec![0, 5, 63]);
        assert!(s.contains(199) && !s.contains(130));
    }
}
