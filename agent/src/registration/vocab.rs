//! A vocabulary tree over binary descriptors (Nistér & Stewénius; DBoW2's binary variant):
//! hierarchical k-means with k-means++ seeding and bit-majority centroids, branching `k`
//! and depth `L` configurable; TF-IDF word weights; sparse, L1-normalised bag-of-words
//! vectors and DBoW2's L1 score. Trained on a baseline's keyframes and saved beside it
//! ([`Vocabulary::save`] / [`Vocabulary::load`], a checksummed binary file).

use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::features::{Descriptor, hamming};
use ipc_types::rng;

/// File magic of a saved vocabulary.
const MAGIC: &[u8; 8] = b"VGLVOCAB";
/// File format version.
const VERSION: u32 = 1;
/// Largest vocabulary file accepted by [`Vocabulary::load`] (10⁶ nodes fit in ~50 MB).
pub const MAX_FILE_BYTES: u64 = 256 << 20;

/// Training settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VocabularyConfig {
    /// Branching factor k.
    pub branching: u32,
    /// Depth L (leaves are at level L; the root is level 0).
    pub levels: u32,
    /// k-means iterations per node.
    pub kmeans_iterations: u32,
    /// Most descriptors used for training (a uniform stride sample beyond it).
    pub max_training_descriptors: usize,
    /// Seed of k-means++.
    pub seed: u64,
}

impl Default for VocabularyConfig {
    fn default() -> Self {
        Self { branching: 10, levels: 4, kmeans_iterations: 6, max_training_descriptors: 200_000, seed: 7 }
    }
}

/// Errors training, saving or loading a vocabulary.
#[derive(Debug, thiserror::Error)]
pub enum VocabularyError {
    /// Training settings out of range.
    #[error("invalid vocabulary settings: {0}")]
    InvalidConfig(String),
    /// Nothing to train on.
    #[error("no descriptors to train the vocabulary on")]
    NoData,
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The file is not a vocabulary of this version, is truncated or corrupted.
    #[error("{path}: not a valid vocabulary file: {reason}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Node {
    descriptor: Descriptor,
    /// Index of the first child; children are contiguous. 0 = leaf.
    first_child: u32,
    children: u8,
    level: u8,
    /// Word id of a leaf, `u32::MAX` otherwise.
    word: u32,
}

/// A sparse bag-of-words vector: `(word, weight)` sorted by word, L1-normalised.
pub type BowVector = Vec<(u32, f32)>;

/// A trained vocabulary tree with its word weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Vocabulary {
    branching: u32,
    levels: u32,
    nodes: Vec<Node>,
    /// Node of each word.
    word_nodes: Vec<u32>,
    /// IDF weight of each word.
    idf: Vec<f32>,
}

fn bit_majority(descs: &[Descriptor], members: &[u32]) -> Descriptor {
    let mut counts = [0u32; 256];
    for &m in members {
        let d = &descs[m as usize];
        for (w, word) in d.iter().enumerate() {
            let mut bits = *word;
            while bits != 0 {
                let b = bits.trailing_zeros() as usize;
                counts[w * 64 + b] += 1;
                bits &= bits - 1;
            }
        }
    }
    let half = members.len() as u32;
    let mut out = [0u64; 4];
    for (i, c) in counts.iter().enumerate() {
        if 2 * c > half {
            out[i / 64] |= 1 << (i % 64);
        }
    }
    out
}

/// k-means with k-means++ seeding and bit-majority centroids over `descs[members]`; returns
/// the centroids and each member's cluster.
fn kmeans(
    descs: &[Descriptor],
    members: &[u32],
    k: usize,
    iters: u32,
    rng: &mut u64,
) -> (Vec<Descriptor>, Vec<u8>) {
    let n = members.len();
    let mut centroids: Vec<Descriptor> = Vec::with_capacity(k);
    centroids.push(descs[members[(rng::step(rng) % n as u64) as usize] as usize]);
    let mut d2: Vec<f64> =
        members.iter().map(|&m| f64::from(hamming(&descs[m as usize], &centroids[0])).powi(2)).collect();
    while centroids.len() < k {
        let total: f64 = d2.iter().sum();
        if total <= 0.0 {
            break;
        }
        let mut pick = (rng::step(rng) as f64 / u64::MAX as f64) * total;
        let mut chosen = n - 1;
        for (i, v) in d2.iter().enumerate() {
            if pick < *v {
                chosen = i;
                break;
            }
            pick -= v;
        }
        let c = descs[members[chosen] as usize];
        centroids.push(c);
        for (i, &m) in members.iter().enumerate() {
            let d = f64::from(hamming(&descs[m as usize], &c)).powi(2);
            if d < d2[i] {
                d2[i] = d;
            }
        }
    }
    let mut assign = vec![0u8; n];
    for it in 0..=iters {
        let mut changed = false;
        for (i, &m) in members.iter().enumerate() {
            let d = &descs[m as usize];
            let mut best = (u32::MAX, 0u8);
            for (c, cd) in centroids.iter().enumerate() {
                let h = hamming(d, cd);
                if h < best.0 {
                    best = (h, c as u8);
                }
            }
            if assign[i] != best.1 || it == 0 {
                changed |= assign[i] != best.1;
                assign[i] = best.1;
            }
        }
        if it == iters || (!changed && it > 0) {
            break;
        }
        for (c, cd) in centroids.iter_mut().enumerate() {
            let mem: Vec<u32> =
                members.iter().zip(&assign).filter(|(_, a)| usize::from(**a) == c).map(|(m, _)| *m).collect();
            if !mem.is_empty() {
                *cd = bit_majority(descs, &mem);
            }
        }
    }
    (centroids, assign)
}

impl Vocabulary {
    /// Trains the tree on `docs` (one descriptor set per keyframe) and weights its words by
    /// IDF over those documents.
    pub fn train(docs: &[&[Descriptor]], cfg: &VocabularyConfig) -> Result<Self, VocabularyError> {
        if !(2..=32).contains(&cfg.branching) || !(1..=8).contains(&cfg.levels) {
            return Err(VocabularyError::InvalidConfig(format!(
                "branching {} (2..=32), levels {} (1..=8)",
                cfg.branching, cfg.levels
            )));
        }
        let total: usize = docs.iter().map(|d| d.len()).sum();
        if total == 0 {
            return Err(VocabularyError::NoData);
        }
        let stride = total.div_ceil(cfg.max_training_descriptors.max(1)).max(1);
        let all: Vec<Descriptor> = docs.iter().flat_map(|d| d.iter().copied()).step_by(stride).collect();
        let k = cfg.branching as usize;
        let mut nodes =
            vec![Node { descriptor: [0; 4], first_child: 0, children: 0, level: 0, word: u32::MAX }];
        let mut rng = cfg.seed;
        // Breadth-first: (node, members).
        let mut queue: std::collections::VecDeque<(usize, Vec<u32>)> = std::collections::VecDeque::new();
        queue.push_back((0, (0..all.len() as u32).collect()));
        while let Some((node, members)) = queue.pop_front() {
            let level = u32::from(nodes[node].level);
            if level >= cfg.levels || members.len() <= 1 {
                continue;
            }
            let (centroids, assign) = if members.len() <= k {
                let c: Vec<Descriptor> = members.iter().map(|&m| all[m as usize]).collect();
                (c, (0..members.len() as u8).collect())
            } else {
                kmeans(&all, &members, k, cfg.kmeans_iterations, &mut rng)
            };
            let first = nodes.len();
            nodes[node].first_child = first as u32;
            nodes[node].children = centroids.len() as u8;
            for c in &centroids {
                nodes.push(Node {
                    descriptor: *c,
                    first_child: 0,
                    children: 0,
                    level: level as u8 + 1,
                    word: u32::MAX,
                });
            }
            let mut groups: Vec<Vec<u32>> = vec![Vec::new(); centroids.len()];
            for (m, a) in members.iter().zip(&assign) {
                groups[usize::from(*a)].push(*m);
            }
            for (c, g) in groups.into_iter().enumerate() {
                queue.push_back((first + c, g));
            }
        }
        let mut word_nodes = Vec::new();
        for (i, n) in nodes.iter_mut().enumerate() {
            if n.children == 0 && i != 0 {
                n.word = word_nodes.len() as u32;
                word_nodes.push(i as u32);
            }
        }
        let mut voc = Self {
            branching: cfg.branching,
            levels: cfg.levels,
            nodes,
            idf: vec![0.0; word_nodes.len()],
            word_nodes,
        };
        // IDF over the documents.
        let mut df = vec![0u32; voc.word_nodes.len()];
        let mut seen = Vec::new();
        for d in docs {
            seen.clear();
            seen.extend(d.iter().map(|x| voc.word(x).0));
            seen.sort_unstable();
            seen.dedup();
            for &w in &seen {
                df[w as usize] += 1;
            }
        }
        let n = docs.len() as f32;
        voc.idf = df.iter().map(|&c| if c == 0 { 0.0 } else { (n / c as f32).ln() }).collect();
        Ok(voc)
    }

    /// Number of words (leaves).
    pub fn words(&self) -> usize {
        self.word_nodes.len()
    }

    /// Branching factor.
    pub fn branching(&self) -> u32 {
        self.branching
    }

    /// Depth.
    pub fn levels(&self) -> u32 {
        self.levels
    }

    /// IDF weight of `word` (0 for an unknown id).
    pub fn idf(&self, word: u32) -> f32 {
        self.idf.get(word as usize).copied().unwrap_or(0.0)
    }

    /// The word of a descriptor and its ancestor node at `direct_level` (for the direct
    /// index; the word's own node when the path is shorter).
    pub fn word_and_node(&self, d: &Descriptor, direct_level: u32) -> (u32, u32) {
        let mut node = 0usize;
        let mut at_level = 0u32;
        loop {
            let n = &self.nodes[node];
            if u32::from(n.level) <= direct_level {
                at_level = node as u32;
            }
            if n.children == 0 {
                return (n.word, at_level);
            }
            let first = n.first_child as usize;
            let mut best = (u32::MAX, first);
            for c in first..first + usize::from(n.children) {
                let h = hamming(d, &self.nodes[c].descriptor);
                if h < best.0 {
                    best = (h, c);
                }
            }
            node = best.1;
        }
    }

    /// Number of nodes at levels `0..=level`: they are the first ids (breadth-first order),
    /// so every node [`Vocabulary::word_and_node`] returns for `level` is below it.
    pub fn nodes_up_to_level(&self, level: u32) -> usize {
        self.nodes.partition_point(|n| u32::from(n.level) <= level)
    }

    /// The word of a descriptor (and its leaf node).
    pub fn word(&self, d: &Descriptor) -> (u32, u32) {
        self.word_and_node(d, u32::MAX)
    }

    /// The L1-normalised TF-IDF vector of `words` (one entry per feature).
    pub fn bow(&self, words: &[u32]) -> BowVector {
        let mut acc: HashMap<u32, f32> = HashMap::with_capacity(words.len());
        for &w in words {
            *acc.entry(w).or_insert(0.0) += self.idf(w);
        }
        let mut v: BowVector = acc.into_iter().filter(|(_, x)| *x > 0.0).collect();
        let sum: f32 = v.iter().map(|(_, x)| x).sum();
        if sum > 0.0 {
            for (_, x) in v.iter_mut() {
                *x /= sum;
            }
        }
        v.sort_unstable_by_key(|(w, _)| *w);
        v
    }

    /// Writes the vocabulary to `path` (magic, version, length, postcard payload, CRC-32),
    /// through a temporary file renamed into place.
    pub fn save(&self, path: &Path) -> Result<(), VocabularyError> {
        let buf = self.encode(path)?;
        Self::write(path, &buf)
    }

    /// The file's bytes as [`Vocabulary::save`] writes them (`path` names it in errors).
    pub fn encode(&self, path: &Path) -> Result<Vec<u8>, VocabularyError> {
        let payload = postcard::to_stdvec(self)
            .map_err(|e| VocabularyError::Format { path: path.to_owned(), reason: e.to_string() })?;
        let mut buf = Vec::with_capacity(payload.len() + 24);
        buf.extend_from_slice(MAGIC);
        buf.extend_from_slice(&VERSION.to_le_bytes());
        buf.extend_from_slice(&(payload.len() as u64).to_le_bytes());
        buf.extend_from_slice(&payload);
        buf.extend_from_slice(&crc32fast::hash(&payload).to_le_bytes());
        Ok(buf)
    }

    /// Writes encoded bytes atomically (temporary file, sync, rename).
    pub fn write(path: &Path, buf: &[u8]) -> Result<(), VocabularyError> {
        let io = |source| VocabularyError::Io { path: path.to_owned(), source };
        let tmp = path.with_extension("tmp");
        let mut f = std::fs::File::create(&tmp).map_err(io)?;
        f.write_all(buf).map_err(io)?;
        f.sync_all().map_err(io)?;
        std::fs::rename(&tmp, path).map_err(io)
    }

    /// Reads a vocabulary written by [`Vocabulary::save`], checking magic, version, length
    /// (at most [`MAX_FILE_BYTES`]), checksum and tree structure.
    pub fn load(path: &Path) -> Result<Self, VocabularyError> {
        let bad = |reason: String| VocabularyError::Format { path: path.to_owned(), reason };
        let meta = std::fs::metadata(path)
            .map_err(|source| VocabularyError::Io { path: path.to_owned(), source })?;
        if meta.len() > MAX_FILE_BYTES {
            return Err(bad(format!("{} bytes exceed the {MAX_FILE_BYTES}-byte bound", meta.len())));
        }
        let buf =
            std::fs::read(path).map_err(|source| VocabularyError::Io { path: path.to_owned(), source })?;
        if buf.len() < 24 || &buf[..8] != MAGIC {
            return Err(bad("bad magic".into()));
        }
        let version = u32::from_le_bytes([buf[8], buf[9], buf[10], buf[11]]);
        if version != VERSION {
            return Err(bad(format!("version {version}, expected {VERSION}")));
        }
        let mut len = [0u8; 8];
        len.copy_from_slice(&buf[12..20]);
        let len = u64::from_le_bytes(len) as usize;
        if buf.len() != 24 + len {
            return Err(bad(format!("payload length {len} does not match the file size {}", buf.len())));
        }
        let payload = &buf[20..20 + len];
        let crc = u32::from_le_bytes([buf[20 + len], buf[21 + len], buf[22 + len], buf[23 + len]]);
        if crc != crc32fast::hash(payload) {
            return Err(bad("checksum mismatch".into()));
        }
        let voc: Vocabulary = postcard::from_bytes(payload).map_err(|e| bad(e.to_string()))?;
        voc.validate().map_err(bad)?;
        Ok(voc)
    }

    /// Structural checks of a decoded tree (so lookups cannot index out of bounds or loop).
    fn validate(&self) -> Result<(), String> {
        if self.nodes.is_empty() || self.idf.len() != self.word_nodes.len() {
            return Err("empty tree or idf/word count mismatch".into());
        }
        for (i, n) in self.nodes.iter().enumerate() {
            if n.children > 0 {
                let end = n.first_child as usize + usize::from(n.children);
                if (n.first_child as usize) <= i || end > self.nodes.len() {
                    return Err(format!("node {i}: children out of order or range"));
                }
            } else if i != 0 && self.word_nodes.get(n.word as usize) != Some(&(i as u32)) {
                return Err(format!("leaf {i}: word id {} does not point back", n.word));
            }
        }
        if self.nodes.windows(2).any(|w| w[1].level < w[0].level) {
            return Err("nodes not in breadth-first order".into());
        }
        if self.nodes[0].children == 0 {
            return Err("the root has no children".into());
        }
        Ok(())
    }
}

/// DBoW2's L1 similarity of two L1-normalised vectors, in `[0, 1]`.
pub fn l1_score(a: &BowVector, b: &BowVector) -> f32 {
    let (mut i, mut j) = (0, 0);
    let mut s = 0.0;
    while i < a.len() && j < b.len() {
        match a[i].0.cmp(&b[j].0) {
            std::cmp::Ordering::Less => i += 1,
            std::cmp::Ordering::Greater => j += 1,
            std::cmp::Ordering::Equal => {
                s += a[i].1 + b[j].1 - (a[i].1 - b[j].1).abs();
                i += 1;
                j += 1;
            }
        }
    }
    s * 0.5
}

#[cfg(test)]
mod tests {
    use super::*;

    fn random_desc(s: &mut u64) -> Descriptor {
        [rng::step(s), rng::step(s), rng::step(s), rng::step(s)]
    }

    fn flip(d: &Descriptor, bits: u32, s: &mut u64) -> Descriptor {
        let mut o = *d;
        for _ in 0..bits {
            let b = (rng::step(s) % 256) as usize;
            o[b / 64] ^= 1 << (b % 64);
        }
        o
    }

    /// Documents built from 200 prototype descriptors with noise; doc `i` uses prototypes
    /// `20i .. 20i + 40`.
    fn docs() -> (Vec<Descriptor>, Vec<Vec<Descriptor>>) {
        let mut s = 11;
        let protos: Vec<Descriptor> = (0..220).map(|_| random_desc(&mut s)).collect();
        let docs =
            (0..10).map(|i| (0..400).map(|j| flip(&protos[20 * i + j % 40], 8, &mut s)).collect()).collect();
        (protos, docs)
    }

    #[test]
    fn bit_majority_is_the_majority() {
        let d = vec![[0b111u64, 0, 0, 0], [0b011, 0, 0, 0], [0b001, 0, 0, 0]];
        assert_eq!(bit_majority(&d, &[0, 1, 2]), [0b011, 0, 0, 0]);
    }

    #[test]
    fn trains_retrieves_and_round_trips() {
        let (_, docs) = docs();
        let refs: Vec<&[Descriptor]> = docs.iter().map(|d| d.as_slice()).collect();
        let cfg = VocabularyConfig { branching: 8, levels: 3, ..VocabularyConfig::default() };
        let voc = Vocabulary::train(&refs, &cfg).unwrap();
        assert!(voc.words() > 64 && voc.words() <= 512, "{}", voc.words());
        let bows: Vec<BowVector> =
            docs.iter().map(|d| voc.bow(&d.iter().map(|x| voc.word(x).0).collect::<Vec<_>>())).collect();
        for b in &bows {
            let s: f32 = b.iter().map(|x| x.1).sum();
            assert!((s - 1.0).abs() < 1e-4);
            assert!(b.windows(2).all(|w| w[0].0 < w[1].0));
        }
        // A fresh noisy sample of doc 4's prototypes scores doc 4 highest.
        let mut s = 99;
        let query: Vec<Descriptor> = docs[4].iter().map(|d| flip(d, 6, &mut s)).collect();
        let qb = voc.bow(&query.iter().map(|x| voc.word(x).0).collect::<Vec<_>>());
        let scores: Vec<f32> = bows.iter().map(|b| l1_score(&qb, b)).collect();
        let best = (0..10).max_by(|&a, &b| scores[a].total_cmp(&scores[b])).unwrap();
        assert_eq!(best, 4, "{scores:?}");
        assert!((l1_score(&bows[2], &bows[2]) - 1.0).abs() < 1e-4);

        let dir = std::env::temp_dir().join(format!("vigil-voc-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("baseline.voc");
        voc.save(&path).unwrap();
        assert_eq!(Vocabulary::load(&path).unwrap(), voc);
        // Corruption is a typed error, never a panic.
        let mut bytes = std::fs::read(&path).unwrap();
        let mid = bytes.len() / 2;
        bytes[mid] ^= 0xff;
        std::fs::write(&path, &bytes).unwrap();
        assert!(matches!(Vocabulary::load(&path), Err(VocabularyError::Format { .. })));
        std::fs::write(&path, &bytes[..30]).unwrap();
        assert!(matches!(Vocabulary::load(&path), Err(VocabularyError::Format { .. })));
        assert!(matches!(Vocabulary::load(&dir.join("missing")), Err(VocabularyError::Io { .. })));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn bad_settings_and_empty_input() {
        let d = [[1u64; 4]];
        let bad = VocabularyConfig { branching: 1, ..VocabularyConfig::default() };
        assert!(matches!(Vocabulary::train(&[&d], &bad), Err(VocabularyError::InvalidConfig(_))));
        assert!(matches!(Vocabulary::train(&[], &VocabularyConfig::default()), Err(VocabularyError::NoData)));
    }
}
