//! A fast hasher for the integer keys of the fusion hot path (voxel and grid cell coordinates,
//! point and cluster ids). Each keyframe looks up tens of thousands of voxel keys; std's
//! SipHash costs more than the rest of a lookup. Keys come from sensor geometry, not from an
//! adversary, so HashDoS resistance buys nothing here.
//!
//! [`FastHasher`] folds every 64-bit word in with a 64×64→128-bit multiply whose halves are
//! xored (the "folded multiply" of foldhash/ahash), so both the low bits hashbrown indexes with
//! and the high bits it tags with depend on every input bit.
//!
//! [`CellHasher`], for `[i64; 3]` grid cells, is also *spatially coherent*: the 64 cells of a
//! 4×4×4 block get consecutive buckets (the low 6 bits are the cell's place in its block, the
//! rest a mixed hash of the block), so a run of lookups over neighbouring cells — the pixels
//! of a mask row, a neighbourhood query — touches one small region of a table far larger
//! than the CPU caches instead of a random cache line per lookup. hashbrown's 7-bit tag (the
//! top bits) also holds the place in the block, so neighbours in one probe group rarely share
//! a tag.
//!
//! Iteration order of the maps is as unspecified as with std's randomly seeded hasher;
//! nothing relies on it.

use std::collections::{HashMap, HashSet};
use std::hash::{BuildHasherDefault, Hasher};

/// A `HashMap` with [`FastHasher`].
pub type FastMap<K, V> = HashMap<K, V, BuildHasherDefault<FastHasher>>;
/// A `HashSet` with [`FastHasher`].
pub type FastSet<K> = HashSet<K, BuildHasherDefault<FastHasher>>;
/// A map keyed by grid cell, with [`CellHasher`].
pub type CellMap<V> = HashMap<[i64; 3], V, BuildHasherDefault<CellHasher>>;

const SEED: u64 = 0x243F_6A88_85A3_08D3;
const MUL: u64 = 0x9E37_79B9_7F4A_7C15;

/// See the module documentation.
#[derive(Debug, Clone, Copy)]
pub struct FastHasher {
    state: u64,
}

impl Default for FastHasher {
    fn default() -> Self {
        Self { state: SEED }
    }
}

impl FastHasher {
    #[inline]
    fn add(&mut self, word: u64) {
        let m = u128::from(self.state ^ word) * u128::from(MUL);
        self.state = (m as u64) ^ ((m >> 64) as u64);
    }
}

impl Hasher for FastHasher {
    #[inline]
    fn write(&mut self, bytes: &[u8]) {
        let mut chunks = bytes.chunks_exact(8);
        for c in &mut chunks {
            let mut w = [0u8; 8];
            w.copy_from_slice(c);
            self.add(u64::from_le_bytes(w));
        }
        let rest = chunks.remainder();
        if !rest.is_empty() {
            let mut w = [0u8; 8];
            w[..rest.len()].copy_from_slice(rest);
            // The length keeps "ab" + "" apart from "a" + "b".
            self.add(u64::from_le_bytes(w) ^ ((rest.len() as u64) << 59));
        }
    }

    #[inline]
    fn write_u8(&mut self, i: u8) {
        self.add(u64::from(i));
    }

    #[inline]
    fn write_u32(&mut self, i: u32) {
        self.add(u64::from(i));
    }

    #[inline]
    fn write_u64(&mut self, i: u64) {
        self.add(i);
    }

    #[inline]
    fn write_usize(&mut self, i: usize) {
        self.add(i as u64);
    }

    #[inline]
    fn write_i64(&mut self, i: i64) {
        self.add(i as u64);
    }

    #[inline]
    fn finish(&self) -> u64 {
        // One more round so the last word is mixed as well as the others.
        let m = u128::from(self.state) * u128::from(MUL ^ SEED);
        (m as u64) ^ ((m >> 64) as u64)
    }
}

#[inline]
fn folded_mul(a: u64, b: u64) -> u64 {
    let m = u128::from(a) * u128::from(b);
    (m as u64) ^ ((m >> 64) as u64)
}

/// The hash of cell `c` (see the module documentation).
#[inline]
pub fn cell_hash(c: [i64; 3]) -> u64 {
    let local = ((c[0] & 3) | ((c[1] & 3) << 2) | ((c[2] & 3) << 4)) as u64;
    // Arithmetic shifts: the block of a negative coordinate is its floor division by 4.
    let block = folded_mul(folded_mul((c[0] >> 2) as u64 ^ SEED, MUL) ^ (c[1] >> 2) as u64, MUL ^ SEED);
    let block = folded_mul(block ^ (c[2] >> 2) as u64, MUL);
    // Bits 0–5: place in the block; 6–56: the block; 57: the block; 58–63: place in the block.
    local | ((block << 6) & 0x01FF_FFFF_FFFF_FFC0) | ((block >> 63) << 57) | (local << 58)
}

/// The hasher of [`CellMap`]: collects the three coordinates (whether `Hash` hands them over
/// as one byte slice or as three integers) and returns [`cell_hash`]; anything else is hashed
/// like [`FastHasher`] does.
#[derive(Debug, Clone, Copy, Default)]
pub struct CellHasher {
    coords: [i64; 3],
    n: usize,
    other: FastHasher,
    mixed: bool,
}

impl CellHasher {
    #[inline]
    fn coord(&mut self, v: i64) {
        if let Some(c) = self.coords.get_mut(self.n) {
            *c = v;
        }
        self.n += 1;
        self.other.add(v as u64);
    }
}

impl Hasher for CellHasher {
    #[inline]
    fn write(&mut self, bytes: &[u8]) {
        if bytes.len().is_multiple_of(8) {
            for c in bytes.chunks_exact(8) {
                let mut w = [0u8; 8];
                w.copy_from_slice(c);
                self.coord(i64::from_ne_bytes(w));
            }
        } else {
            self.mixed = true;
            self.other.write(bytes);
        }
    }

    #[inline]
    fn write_i64(&mut self, i: i64) {
        self.coord(i);
    }

    #[inline]
    fn write_u64(&mut self, i: u64) {
        self.coord(i as i64);
    }

    /// The slice length prefix `Hash for [T; N]` writes first: not a coordinate.
    #[inline]
    fn write_usize(&mut self, i: usize) {
        self.other.add(i as u64);
    }

    #[inline]
    fn finish(&self) -> u64 {
        if self.n == 3 && !self.mixed { cell_hash(self.coords) } else { self.other.finish() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::hash::BuildHasher;

    #[test]
    fn neighbouring_cells_spread_over_buckets() {
        let b = BuildHasherDefault::<FastHasher>::default();
        // 32³ adjacent keys: the low 10 bits (a 1024-bucket table) must be used about evenly.
        let mut buckets = vec![0u32; 1024];
        let mut all = FastSet::default();
        for x in 0..32i64 {
            for y in -16..16i64 {
                for z in 100..132i64 {
                    let h = b.hash_one([x, y, z]);
                    buckets[(h & 1023) as usize] += 1;
                    all.insert(h);
                }
            }
        }
        assert_eq!(all.len(), 32 * 32 * 32, "no collisions among adjacent cells");
        let max = buckets.iter().copied().max().unwrap_or(0);
        assert!(max < 32 * 3, "mean 32 per bucket, max {max}");
        // The top 7 bits (hashbrown's tags) vary too.
        let tags: FastSet<u64> = (0..1000u64).map(|i| b.hash_one(i) >> 57).collect();
        assert!(tags.len() > 100, "{}", tags.len());
    }

    #[test]
    fn cell_maps_hash_cells_spatially() {
        let b = BuildHasherDefault::<CellHasher>::default();
        // Whatever route `Hash for [i64; 3]` takes, the hasher sees the three coordinates.
        for c in [[0i64, 0, 0], [5, -7, 1 << 40], [-1, -1, -1], [i64::MIN, i64::MAX, 3]] {
            assert_eq!(b.hash_one(c), cell_hash(c), "{c:?}");
        }
        // The cells of one block: consecutive low bits, distinct tags.
        let base = cell_hash([40, -8, 4]) & !63;
        let mut tags = FastSet::default();
        for x in 40..44 {
            for y in -8..-4 {
                for z in 4..8 {
                    let h = cell_hash([x, y, z]);
                    assert_eq!(h & !63 & 0x01FF_FFFF_FFFF_FFFF, base & 0x01FF_FFFF_FFFF_FFFF);
                    tags.insert(h >> 57);
                }
            }
        }
        assert_eq!(tags.len(), 64);
        // Blocks spread over the table: 32³ blocks, a 4096-region table used about evenly.
        let mut regions = vec![0u32; 4096];
        for x in 0..32i64 {
            for y in 0..32i64 {
                for z in 0..32i64 {
                    regions[((cell_hash([x * 4, y * 4, z * 4]) >> 6) & 4095) as usize] += 1;
                }
            }
        }
        let max = regions.iter().copied().max().unwrap_or(0);
        assert!(max < 8 * 3, "mean 8 blocks per region, max {max}");
        // Other keys still hash.
        let mut m: CellMap<u32> = CellMap::default();
        for i in 0..1000i64 {
            m.insert([i, -i, i * 7], i as u32);
        }
        assert_eq!(m.get(&[5, -5, 35]), Some(&5));
        assert_eq!(m.len(), 1000);
    }

    #[test]
    fn maps_work() {
        let mut m: FastMap<[i64; 3], u32> = FastMap::default();
        for i in 0..1000 {
            m.insert([i, -i, i * 7], i as u32);
        }
        assert_eq!(m.len(), 1000);
        assert_eq!(m.get(&[5, -5, 35]), Some(&5));
        assert_eq!(m.get(&[5, 5, 35]), None);
    }
}
