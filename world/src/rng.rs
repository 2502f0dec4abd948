//! Counter-based random numbers: every draw is a pure function of
//! `(seed, stream tag, key, index)`.
//!
//! Why not a stateful RNG: the true travel time of a traversal must not depend
//! on which other draws happened before it in this process, so that separate
//! processes, separate machines and separate experiment arms get the same
//! numbers (common random numbers). Ids are hashed with FNV-1a (stable across
//! builds and platforms), never with std's randomly keyed `RandomState`.

/// FNV-1a, 64 bit: a stable hash of an id.
pub const fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut i = 0;
    while i < bytes.len() {
        h ^= bytes[i] as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
        i += 1;
    }
    h
}

/// The splitmix64 finaliser: a bijective avalanche mix of 64 bits.
#[inline]
pub const fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Stream tags: one per kind of draw, so that streams never overlap.
pub mod tag {
    use super::fnv1a;
    pub const KAPPA: u64 = fnv1a(b"kappa");
    pub const SOC0: u64 = fnv1a(b"soc0");
    pub const NOISE: u64 = fnv1a(b"noise");
    pub const ROUGH: u64 = fnv1a(b"rough");
    pub const ROUGH_LEVEL: u64 = fnv1a(b"rough-level");
    pub const COND0: u64 = fnv1a(b"condition-start");
    pub const DWELL: u64 = fnv1a(b"condition-dwell");
    pub const JUMP: u64 = fnv1a(b"condition-jump");
    pub const DRIFT: u64 = fnv1a(b"drift");
    pub const START: u64 = fnv1a(b"task-start");
    pub const HOME: u64 = fnv1a(b"task-home");
    pub const PICK: u64 = fnv1a(b"task-pick");
    pub const BLOCK_GAP: u64 = fnv1a(b"block-gap");
    pub const BLOCK_AISLE: u64 = fnv1a(b"block-aisle");
    pub const BLOCK_SPAN: u64 = fnv1a(b"block-span");
}

/// 64 random bits for `(seed, tag, key, index)`.
#[inline]
pub fn bits(seed: u64, tag: u64, key: u64, index: u64) -> u64 {
    mix(mix(mix(mix(seed) ^ tag) ^ key) ^ index)
}

/// Uniform in `[0, 1)`, 53 bits.
#[inline]
pub fn uniform(seed: u64, tag: u64, key: u64, index: u64) -> f64 {
    (bits(seed, tag, key, index) >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Uniform in `(0, 1]`: safe to take the logarithm of.
#[inline]
pub fn uniform_open0(seed: u64, tag: u64, key: u64, index: u64) -> f64 {
    ((bits(seed, tag, key, index) >> 11) + 1) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Standard normal by Box-Muller from two counter draws (`2 * index`, `2 * index + 1`).
#[inline]
pub fn normal(seed: u64, tag: u64, key: u64, index: u64) -> f64 {
    let i = index.wrapping_mul(2);
    let u1 = uniform_open0(seed, tag, key, i);
    let u2 = uniform(seed, tag, key, i.wrapping_add(1));
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Exponential with the given mean.
#[inline]
pub fn exponential(mean: f64, seed: u64, tag: u64, key: u64, index: u64) -> f64 {
    -mean * uniform_open0(seed, tag, key, index).ln()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fnv1a_matches_reference_vectors() {
        // Published FNV-1a 64 test vectors.
        assert_eq!(fnv1a(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a(b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a(b"foobar"), 0x8594_4171_f739_67e8);
    }

    #[test]
    fn draws_differ_by_every_coordinate() {
        let base = bits(1, 2, 3, 4);
        assert_ne!(base, bits(0, 2, 3, 4));
        assert_ne!(base, bits(1, 0, 3, 4));
        assert_ne!(base, bits(1, 2, 0, 4));
        assert_ne!(base, bits(1, 2, 3, 0));
        assert_eq!(base, bits(1, 2, 3, 4));
    }

    #[test]
    fn uniform_and_normal_moments() {
        let n = 20_000u64;
        let (mut su, mut sn, mut sn2) = (0.0, 0.0, 0.0);
        for i in 0..n {
            let u = uniform(9, tag::NOISE, 5, i);
            assert!((0.0..1.0).contains(&u));
            su += u;
            let z = normal(9, tag::NOISE, 5, i);
            assert!(z.is_finite());
            sn += z;
            sn2 += z * z;
        }
        let nf = n as f64;
        assert!((su / nf - 0.5).abs() < 0.01);
        assert!((sn / nf).abs() < 0.03);
        assert!((sn2 / nf - 1.0).abs() < 0.05);
    }
}
