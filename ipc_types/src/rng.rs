//! A tiny deterministic PRNG and integer hash (SplitMix64), the one copy every crate uses.
//!
//! The synthetic world must produce byte-identical frames from a seed on every machine and in
//! every build, and the agent's seeded choices (RANSAC samples, view shuffles, vocabulary
//! seeding) must repeat, so neither can depend on a general-purpose RNG crate whose streams may
//! change between versions. SplitMix64 is small, fast, well mixed, and fully specified here.

/// SplitMix64's output function: a bijective 64-bit mix (Steele, Lea, Flood 2014).
pub const fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Hashes a few integers into one well-mixed `u64` (order matters).
pub fn hash(parts: &[u64]) -> u64 {
    parts.iter().fold(0x6a09_e667_f3bc_c909, |acc, &p| mix64(acc ^ mix64(p.wrapping_add(GAMMA))))
}

/// Maps a hash to a float in `[0, 1)` using its top 53 bits.
pub fn unit_f64(h: u64) -> f64 {
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// SplitMix64's increment, the golden ratio's 64-bit fraction.
pub const GAMMA: u64 = 0x9e37_79b9_7f4a_7c15;

/// One SplitMix64 step on a bare state: advances it and returns the next 64 bits (the same
/// stream as [`SplitMix64::next_u64`]).
pub fn step(state: &mut u64) -> u64 {
    *state = state.wrapping_add(GAMMA);
    mix64(*state)
}

/// The first output of a SplitMix64 seeded with `x`: a well-mixed 64-bit hash of one word.
pub const fn splitmix64(x: u64) -> u64 {
    mix64(x.wrapping_add(GAMMA))
}

/// The SplitMix64 generator: a counter stepped by the golden gamma, passed through [`mix64`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    /// A generator seeded with `seed` (every seed, 0 included, is fine).
    pub const fn new(seed: u64) -> Self {
        Self { state: seed }
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        step(&mut self.state)
    }

    /// A float in `[0, 1)`.
    pub fn next_f64(&mut self) -> f64 {
        unit_f64(self.next_u64())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_reference_stream() {
        // First outputs of the reference SplitMix64 for seed 1234567.
        let mut r = SplitMix64::new(1_234_567);
        assert_eq!(r.next_u64(), 6_457_827_717_110_365_317);
        assert_eq!(r.next_u64(), 3_203_168_211_198_807_973);
    }

    #[test]
    fn unit_range_and_hash_order() {
        let mut r = SplitMix64::new(0);
        for _ in 0..1000 {
            let v = r.next_f64();
            assert!((0.0..1.0).contains(&v));
        }
        assert_ne!(hash(&[1, 2]), hash(&[2, 1]));
        assert_eq!(hash(&[1, 2]), hash(&[1, 2]));
    }
}
