//! The sensing matrix A: deterministic generation from a handshake spec, and its fingerprint.
//!
//! Both ends of a sensor–controller pair generate the same `A ∈ R^{z×n}` (i.i.d. standard
//! normal entries, unnormalised, as METHOD.md requires) from a [`MatrixSpec`], so A itself
//! never crosses the network. The generation is bit-exact on every platform:
//!
//! 1. The 32-byte ChaCha8 seed is `SHA-256(DOMAIN ‖ z ‖ n ‖ m ‖ epoch ‖ seed)`, every field
//!    little-endian at its declared width ([`MatrixSpec::rng_seed`]).
//! 2. Entries are filled row-major (row 0 columns 0..n, then row 1, ...), two at a time.
//! 3. Each pair comes from the Box–Muller transform of two uniforms `u1, u2 ∈ (0, 1)`, each
//!    built from the top 53 bits of one `next_u64()` as `(k + 0.5) · 2⁻⁵³`, evaluated in `f64`
//!    with `libm` (pure Rust, identical bits everywhere) and rounded to `f32`:
//!    `r = sqrt(−2 ln u1)`, entries `r·cos(2π u2)` then `r·sin(2π u2)`. When `z·n` is odd the
//!    last sine is discarded.
//!
//! The [`SensingMatrix::fingerprint`] is `SHA-256(z ‖ n ‖ entries)` (u16 LE dims, then each
//! entry's `f32` little-endian bytes in row-major order); measurements carry it so a receiver
//! can reject data made with another matrix.

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// Domain-separation prefix of the seed hash; changing it changes every matrix.
pub const DOMAIN: &[u8] = b"fuzzylight-edge/sensing-matrix/v1";

/// Largest number of entries (`z · n`) a spec may ask for, so a hostile handshake cannot make
/// a node allocate without bound (the benchmark uses 20 × 12 = 240).
pub const MAX_ENTRIES: usize = 1 << 16;

/// What both sides of a handshake need to generate the same A.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct MatrixSpec {
    /// Rows of A (measurements per cell column); METHOD.md's default is 20.
    pub z: u16,
    /// Columns of A: entering lanes (12 on the benchmark nets).
    pub n: u16,
    /// Cells per lane (columns of X and of y); part of the seed, not of A's shape.
    pub m: u16,
    /// The handshake epoch this matrix belongs to.
    pub epoch: u32,
    /// The seed of A (sent in an unkeyed lab setup, derived from a key otherwise).
    pub seed: u64,
}

/// Why a [`MatrixSpec`] cannot produce a matrix.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MatrixError {
    /// A dimension is zero.
    #[error("sensing-matrix spec (epoch {epoch}): dimension {what} is zero")]
    ZeroDimension {
        /// Which dimension (`z`, `n` or `m`).
        what: &'static str,
        /// Epoch of the spec.
        epoch: u32,
    },
    /// `z · n` exceeds [`MAX_ENTRIES`].
    #[error("sensing-matrix spec (epoch {epoch}): {z} x {n} exceeds {max} entries")]
    TooLarge {
        /// Rows asked for.
        z: u16,
        /// Columns asked for.
        n: u16,
        /// Epoch of the spec.
        epoch: u32,
        /// The limit.
        max: usize,
    },
}

impl MatrixSpec {
    /// Checks that the spec describes a non-empty matrix of acceptable size.
    pub fn validate(&self) -> Result<(), MatrixError> {
        for (what, v) in [("z", self.z), ("n", self.n), ("m", self.m)] {
            if v == 0 {
                return Err(MatrixError::ZeroDimension {
                    what,
                    epoch: self.epoch,
                });
            }
        }
        if usize::from(self.z) * usize::from(self.n) > MAX_ENTRIES {
            return Err(MatrixError::TooLarge {
                z: self.z,
                n: self.n,
                epoch: self.epoch,
                max: MAX_ENTRIES,
            });
        }
        Ok(())
    }

    /// The ChaCha8 seed: `SHA-256(DOMAIN ‖ z ‖ n ‖ m ‖ epoch ‖ seed)`, fields little-endian.
    pub fn rng_seed(&self) -> [u8; 32] {
        let mut h = Sha256::new();
        h.update(DOMAIN);
        h.update(self.z.to_le_bytes());
        h.update(self.n.to_le_bytes());
        h.update(self.m.to_le_bytes());
        h.update(self.epoch.to_le_bytes());
        h.update(self.seed.to_le_bytes());
        h.finalize().into()
    }
}

/// The sensing matrix A (z × n, row-major `f32`), with the spec it came from and its
/// fingerprint (computed once at generation).
#[derive(Debug, Clone, PartialEq)]
pub struct SensingMatrix {
    spec: MatrixSpec,
    entries: Vec<f32>,
    fingerprint: [u8; 32],
}

impl SensingMatrix {
    /// Generates A from a spec (see the module docs for the exact procedure).
    pub fn generate(spec: MatrixSpec) -> Result<Self, MatrixError> {
        spec.validate()?;
        let len = usize::from(spec.z) * usize::from(spec.n);
        let mut rng = ChaCha8Rng::from_seed(spec.rng_seed());
        let mut entries = Vec::with_capacity(len);
        while entries.len() < len {
            let (c, s) = standard_normal_pair(&mut rng);
            entries.push(c as f32);
            if entries.len() < len {
                entries.push(s as f32);
            }
        }
        let fingerprint = fingerprint_of(spec.z, spec.n, &entries);
        Ok(Self {
            spec,
            entries,
            fingerprint,
        })
    }

    /// The spec A was generated from.
    pub fn spec(&self) -> &MatrixSpec {
        &self.spec
    }

    /// Rows (z).
    pub fn rows(&self) -> usize {
        usize::from(self.spec.z)
    }

    /// Columns (n, the entering lanes).
    pub fn cols(&self) -> usize {
        usize::from(self.spec.n)
    }

    /// Entry `A[row, col]`; `None` outside the matrix.
    pub fn get(&self, row: usize, col: usize) -> Option<f32> {
        if row < self.rows() && col < self.cols() {
            Some(self.entries[row * self.cols() + col])
        } else {
            None
        }
    }

    /// Row `row` (n entries); `None` outside the matrix.
    pub fn row(&self, row: usize) -> Option<&[f32]> {
        let n = self.cols();
        self.entries.get(row * n..(row + 1) * n)
    }

    /// All z·n entries, row-major.
    pub fn entries(&self) -> &[f32] {
        &self.entries
    }

    /// `SHA-256(z ‖ n ‖ entries)`, dims u16 LE, entries `f32` LE row-major.
    pub fn fingerprint(&self) -> [u8; 32] {
        self.fingerprint
    }
}

fn fingerprint_of(z: u16, n: u16, entries: &[f32]) -> [u8; 32] {
    let mut h = Sha256::new();
    h.update(z.to_le_bytes());
    h.update(n.to_le_bytes());
    for e in entries {
        h.update(e.to_le_bytes());
    }
    h.finalize().into()
}

/// A uniform in the open interval (0, 1) from the top 53 bits of one `next_u64()`.
fn open_unit(rng: &mut ChaCha8Rng) -> f64 {
    let k = rng.next_u64() >> 11;
    (k as f64 + 0.5) * (1.0 / (1u64 << 53) as f64)
}

/// Two independent standard normals by Box–Muller, in `f64` with `libm`.
fn standard_normal_pair(rng: &mut ChaCha8Rng) -> (f64, f64) {
    let u1 = open_unit(rng);
    let u2 = open_unit(rng);
    let r = libm::sqrt(-2.0 * libm::log(u1));
    let theta = 2.0 * core::f64::consts::PI * u2;
    (r * libm::cos(theta), r * libm::sin(theta))
}

/// Lower-case hex of a fingerprint (for logs and golden tests).
pub fn hex(bytes: &[u8]) -> String {
    use std::fmt::Write;
    bytes
        .iter()
        .fold(String::with_capacity(bytes.len() * 2), |mut s, b| {
            let _ = write!(s, "{b:02x}");
            s
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    const SPEC: MatrixSpec = MatrixSpec {
        z: 20,
        n: 12,
        m: 20,
        epoch: 1,
        seed: 42,
    };

    #[test]
    fn golden_fingerprint_and_first_entries() {
        let a = SensingMatrix::generate(SPEC).unwrap();
        assert_eq!(a.rows(), 20);
        assert_eq!(a.cols(), 12);
        assert_eq!(
            hex(&a.fingerprint()),
            "c60df32644e5f9fb0303bd2bc1cb9d3b81fb03412f68677c048b8b49a7132095"
        );
        // -0.95616835, -0.8876615, 0.9630322, -0.31321022
        let first: Vec<u32> = a.entries()[..4].iter().map(|e| e.to_bits()).collect();
        assert_eq!(
            first,
            vec![0xBF74_C773, 0xBF63_3DC9, 0x3F76_8947, 0xBEA0_5D17],
            "first entries {:?}",
            &a.entries()[..4]
        );
        assert!((a.entries()[0] + 0.956_168_35).abs() < 1e-7);
    }

    #[test]
    fn same_spec_same_matrix_and_each_field_matters() {
        let a = SensingMatrix::generate(SPEC).unwrap();
        assert_eq!(a, SensingMatrix::generate(SPEC).unwrap());
        let variants = [
            MatrixSpec { z: 21, ..SPEC },
            MatrixSpec { n: 11, ..SPEC },
            MatrixSpec { m: 19, ..SPEC },
            MatrixSpec { epoch: 2, ..SPEC },
            MatrixSpec { seed: 43, ..SPEC },
        ];
        for v in variants {
            let b = SensingMatrix::generate(v).unwrap();
            assert_ne!(a.fingerprint(), b.fingerprint(), "{v:?}");
            assert_ne!(a.entries()[0], b.entries()[0], "{v:?}");
        }
    }

    #[test]
    fn fingerprint_covers_dims_and_entries() {
        let a = SensingMatrix::generate(SPEC).unwrap();
        assert_eq!(a.fingerprint(), fingerprint_of(20, 12, a.entries()));
        assert_ne!(a.fingerprint(), fingerprint_of(12, 20, a.entries()));
        let mut e = a.entries().to_vec();
        e[239] = f32::from_bits(e[239].to_bits() ^ 1);
        assert_ne!(a.fingerprint(), fingerprint_of(20, 12, &e));
    }

    #[test]
    fn entries_look_standard_normal() {
        let a = SensingMatrix::generate(MatrixSpec {
            z: 256,
            n: 256,
            ..SPEC
        })
        .unwrap();
        let e = a.entries();
        let n = e.len() as f64;
        let mean = e.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
        let var = e
            .iter()
            .map(|&v| (f64::from(v) - mean).powi(2))
            .sum::<f64>()
            / n;
        assert!(mean.abs() < 0.02, "mean {mean}");
        assert!((var - 1.0).abs() < 0.03, "var {var}");
        let beyond2 = e.iter().filter(|v| v.abs() > 2.0).count() as f64 / n;
        assert!((beyond2 - 0.0455).abs() < 0.005, "P(|x|>2) = {beyond2}");
    }

    #[test]
    fn odd_entry_count_and_accessors() {
        let a = SensingMatrix::generate(MatrixSpec { z: 3, n: 3, ..SPEC }).unwrap();
        assert_eq!(a.entries().len(), 9);
        assert_eq!(a.get(2, 2), Some(a.entries()[8]));
        assert_eq!(a.get(3, 0), None);
        assert_eq!(a.get(0, 3), None);
        assert_eq!(a.row(1), Some(&a.entries()[3..6]));
        assert_eq!(a.row(3), None);
        // The first 8 entries of a 3x3 matrix are the same draws as any larger matrix with the
        // same seed hash would use only if the spec matched; here check pairs are consumed in
        // order: entry 1 is the sine partner of entry 0.
        let mut rng = ChaCha8Rng::from_seed(a.spec().rng_seed());
        let (c, s) = standard_normal_pair(&mut rng);
        assert_eq!(a.entries()[0], c as f32);
        assert_eq!(a.entries()[1], s as f32);
    }

    #[test]
    fn bad_specs_are_typed_errors() {
        assert_eq!(
            SensingMatrix::generate(MatrixSpec { z: 0, ..SPEC }),
            Err(MatrixError::ZeroDimension {
                what: "z",
                epoch: 1
            })
        );
        assert_eq!(
            MatrixSpec { m: 0, ..SPEC }.validate(),
            Err(MatrixError::ZeroDimension {
                what: "m",
                epoch: 1
            })
        );
        assert!(matches!(
            SensingMatrix::generate(MatrixSpec {
                z: 1000,
                n: 1000,
                ..SPEC
            }),
            Err(MatrixError::TooLarge {
                z: 1000,
                n: 1000,
                ..
            })
        ));
    }
}
