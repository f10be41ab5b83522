//! What the modules share: the shipped checkpoint and seeded keys.

use fuzzylight_controller_node::duration::Agent;
use fuzzylight_proto::Key;
use rand_chacha::ChaCha20Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};

/// The shipped checkpoint (`fuzzylight-deploy` compiles it into the binary).
pub const MODEL: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../deploy/models/city1-gaussian1"
);

/// The agent of the shipped checkpoint.
pub fn shipped_agent() -> Agent {
    Agent::load(std::path::Path::new(MODEL)).unwrap().0
}

/// `n` keys drawn from `seed`: those `fuzzylight keygen --seed SEED` writes.
pub fn keys(n: u32, seed: u64) -> Vec<Key> {
    let mut rng = ChaCha20Rng::seed_from_u64(seed);
    let mut key = || {
        let mut bytes = [0u8; 32];
        rng.fill_bytes(&mut bytes);
        Key::from_bytes(bytes)
    };
    (0..n).map(|_| key()).collect()
}
