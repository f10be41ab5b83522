//! `fuzzylight keygen`: the pre-shared keys of a deployment's intersections, one file per
//! intersection (`<dir>/<id>.key`, 64 hex digits, mode 600), as the nodes load them
//! ([`fuzzylight_runtime::keys`]). Keys come from the operating system's randomness, or from a
//! seed for reproducible test topologies (never for a real deployment).

use std::io::Read;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use fuzzylight_proto::{IntersectionId, Key};
use rand_chacha::ChaCha20Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};

/// The most intersections `keygen` and `certs` provision (a city's signals number in the
/// thousands; SAE J2735's IntersectionID, the SPaT's, is 16 bits).
pub const MAX_PROVISIONED: u32 = 65_536;

/// `n` keys: from `/dev/urandom`, or from `seed` (test topologies).
pub fn generate(n: u32, seed: Option<u64>) -> Result<Vec<Key>> {
    anyhow::ensure!(
        n <= MAX_PROVISIONED,
        "--intersections {n}: at most {MAX_PROVISIONED} intersections are provisioned"
    );
    let mut seeded = seed.map(ChaCha20Rng::seed_from_u64);
    let mut urandom = match seeded {
        Some(_) => None,
        None => Some(std::fs::File::open("/dev/urandom").context("opening /dev/urandom")?),
    };
    (0..n)
        .map(|_| {
            let mut bytes = [0u8; 32];
            match (&mut seeded, &mut urandom) {
                (Some(rng), _) => rng.fill_bytes(&mut bytes),
                (None, Some(f)) => f.read_exact(&mut bytes).context("reading /dev/urandom")?,
                (None, None) => unreachable!("one source is always set"),
            }
            Ok(Key::from_bytes(bytes))
        })
        .collect()
}

/// Writes one key file per intersection into `dir`; returns the paths.
pub fn write(dir: &Path, keys: &[Key]) -> Result<Vec<PathBuf>> {
    keys.iter()
        .enumerate()
        .map(|(i, k)| {
            fuzzylight_runtime::keys::write_key(dir, IntersectionId(i as u32), k).with_context(
                || format!("writing the key of intersection {i} into {}", dir.display()),
            )
        })
        .collect()
}

/// Loads the keys of intersections `0..n` as the nodes do (variables first, then files).
pub fn load(dir: &Path, n: u32) -> Result<Vec<Key>> {
    (0..n)
        .map(|i| {
            fuzzylight_runtime::keys::load_key(Some(dir), IntersectionId(i))?
                .with_context(|| format!("no key for intersection {i}"))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeded_keys_are_reproducible_and_distinct_and_os_keys_differ() {
        let a = generate(3, Some(1)).unwrap();
        assert_eq!(a, generate(3, Some(1)).unwrap());
        assert_ne!(a[0], a[1]);
        assert_ne!(a, generate(3, Some(2)).unwrap());
        assert_ne!(generate(1, None).unwrap(), generate(1, None).unwrap());
        let dir = std::env::temp_dir().join(format!("fuzzylight-keygen-{}", std::process::id()));
        write(&dir, &a).unwrap();
        assert_eq!(load(&dir, 3).unwrap(), a);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
