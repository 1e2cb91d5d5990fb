//! ORB features and their matching.
//!
//! Detection and description are kornia-imgproc 0.2's `OrbDetector` (8-level pyramid, FAST
//! with Harris ranking, ORB-SLAM3's octree spread, intensity-centroid orientation, the
//! learned rBRIEF pattern): measured 9–13 ms per 640×480 frame for ~1000 features on one
//! core of the 2-core dev machine, with a tested implementation behind it, so writing our
//! own would not buy speed. Matching is ours: Hamming distance on 256-bit descriptors held
//! as four `u64`s (hardware popcount), Lowe's ratio test, and an orientation-consistency
//! vote (the angle differences of a true match set cluster; matches outside the dominant
//! histogram bin and its neighbours are dropped).

use kornia_image::{Image, ImageSize};
use kornia_imgproc::features::OrbDetector;

use crate::images::{self, ColorView, GrayImage};

/// A 256-bit binary descriptor.
pub type Descriptor = [u64; 4];

/// Hamming distance between two descriptors.
#[inline]
pub fn hamming(a: &Descriptor, b: &Descriptor) -> u32 {
    (a[0] ^ b[0]).count_ones()
        + (a[1] ^ b[1]).count_ones()
        + (a[2] ^ b[2]).count_ones()
        + (a[3] ^ b[3]).count_ones()
}

/// One detected keypoint.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Keypoint {
    /// Column, full-resolution pixels.
    pub x: f32,
    /// Row, full-resolution pixels.
    pub y: f32,
    /// Orientation, radians.
    pub angle: f32,
    /// Pyramid level it was found at.
    pub octave: u8,
}

/// The features of one image.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Features {
    /// Keypoints.
    pub keypoints: Vec<Keypoint>,
    /// Descriptors, one per keypoint.
    pub descriptors: Vec<Descriptor>,
}

impl Features {
    /// Number of features.
    pub fn len(&self) -> usize {
        self.keypoints.len()
    }

    /// True when no feature was found.
    pub fn is_empty(&self) -> bool {
        self.keypoints.is_empty()
    }
}

/// ORB settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OrbConfig {
    /// Most features kept per image.
    pub max_features: usize,
    /// Pyramid levels.
    pub levels: usize,
    /// Scale between pyramid levels.
    pub scale_factor: f32,
    /// FAST threshold tried first in each cell (0–255).
    pub fast_threshold: f32,
    /// FAST threshold fallback for cells without corners (0–255).
    pub min_fast_threshold: f32,
}

impl Default for OrbConfig {
    fn default() -> Self {
        Self {
            max_features: 1000,
            levels: 8,
            scale_factor: 1.2,
            fast_threshold: 8.0,
            min_fast_threshold: 2.0,
        }
    }
}

/// Why features could not be extracted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FeatureError {
    /// The buffer does not hold `width × height × channels` bytes.
    #[error("image buffer holds {actual} bytes, expected {expected} for {width}x{height}")]
    BufferSize {
        /// Width.
        width: u32,
        /// Height.
        height: u32,
        /// Bytes expected.
        expected: usize,
        /// Bytes given.
        actual: usize,
    },
    /// The image is too small for the descriptor patch.
    #[error("image {width}x{height} is smaller than 64x64")]
    TooSmall {
        /// Width.
        width: u32,
        /// Height.
        height: u32,
    },
    /// kornia refused the image.
    #[error("ORB extraction failed: {0}")]
    Orb(String),
}

/// RGB8 pixels of a `width × height` image → 8-bit luma ([`images::to_gray`]), after checking
/// that the buffer holds exactly that many pixels.
pub fn rgb_to_gray(rgb: &[u8], width: u32, height: u32) -> Result<GrayImage, FeatureError> {
    let expected = width as usize * height as usize * 3;
    let view = ColorView::from_raw(width, height, rgb).filter(|_| rgb.len() == expected);
    let view = view.ok_or(FeatureError::BufferSize { width, height, expected, actual: rgb.len() })?;
    Ok(images::to_gray(&view))
}

/// Detects and describes ORB features in an 8-bit gray image. The image's buffer becomes
/// kornia's without a copy.
pub fn extract(gray: GrayImage, cfg: &OrbConfig) -> Result<Features, FeatureError> {
    let (width, height) = gray.dimensions();
    if width < 64 || height < 64 {
        return Err(FeatureError::TooSmall { width, height });
    }
    let img =
        Image::<u8, 1>::new(ImageSize { width: width as usize, height: height as usize }, gray.into_raw())
            .map_err(|e| FeatureError::Orb(e.to_string()))?;
    let det = OrbDetector {
        n_keypoints: cfg.max_features,
        n_scales: cfg.levels.clamp(1, 12),
        downscale: cfg.scale_factor.clamp(1.05, 2.0),
        ini_fast_threshold: cfg.fast_threshold / 255.0,
        min_fast_threshold: cfg.min_fast_threshold / 255.0,
        ..OrbDetector::default()
    };
    let f = det.detect_and_extract_u8(&img).map_err(|e| FeatureError::Orb(e.to_string()))?;
    let mut out = Features::default();
    let m = f.keypoints_xy.len().min(f.descriptors.len()).min(f.orientations.len()).min(f.octaves.len());
    out.keypoints.reserve(m);
    out.descriptors.reserve(m);
    for i in 0..m {
        let [x, y] = f.keypoints_xy[i];
        out.keypoints.push(Keypoint { x, y, angle: f.orientations[i], octave: f.octaves[i] });
        let d = &f.descriptors[i];
        let word = |k: usize| {
            let mut b = [0u8; 8];
            b.copy_from_slice(&d[k * 8..k * 8 + 8]);
            u64::from_le_bytes(b)
        };
        out.descriptors.push([word(0), word(1), word(2), word(3)]);
    }
    Ok(out)
}

/// Matching settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MatchConfig {
    /// Largest Hamming distance of a match (of 256 bits).
    pub max_hamming: u32,
    /// Lowe's ratio: best distance must be below `ratio` × second best.
    pub ratio: f32,
    /// Bins of the orientation-consistency histogram (0 disables the check).
    pub orientation_bins: usize,
}

impl Default for MatchConfig {
    fn default() -> Self {
        Self { max_hamming: 64, ratio: 0.8, orientation_bins: 30 }
    }
}

/// A match: query feature index, train feature index, distance.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Match {
    /// Query feature.
    pub query: u32,
    /// Train feature.
    pub train: u32,
    /// Hamming distance.
    pub distance: u32,
}

/// Best train candidate of one query descriptor among `candidates`, with the ratio test.
#[inline]
pub fn best_of(
    q: &Descriptor,
    train: &[Descriptor],
    candidates: impl Iterator<Item = u32>,
    cfg: &MatchConfig,
) -> Option<(u32, u32)> {
    let mut best = (u32::MAX, u32::MAX);
    let mut second = u32::MAX;
    for t in candidates {
        let Some(d) = train.get(t as usize) else { continue };
        let d = hamming(q, d);
        if d < best.0 {
            second = best.0;
            best = (d, t);
        } else if d < second {
            second = d;
        }
    }
    let ratio_ok = second == u32::MAX || (best.0 as f32) < cfg.ratio * second as f32;
    (best.0 <= cfg.max_hamming && ratio_ok).then_some((best.1, best.0))
}

/// Keeps the matches whose orientation change falls in the dominant histogram bin or its
/// two neighbours (one in-plane rotation explains a true match set).
pub fn orientation_filter(matches: &mut Vec<Match>, query: &[Keypoint], train: &[Keypoint], bins: usize) {
    if bins < 3 || matches.is_empty() {
        return;
    }
    let tau = std::f32::consts::TAU;
    let bin_of = |m: &Match| -> usize {
        let d = train[m.train as usize].angle - query[m.query as usize].angle;
        let d = d.rem_euclid(tau);
        ((d / tau * bins as f32) as usize).min(bins - 1)
    };
    let mut hist = vec![0usize; bins];
    for m in matches.iter() {
        hist[bin_of(m)] += 1;
    }
    let mut top = 0;
    for (i, h) in hist.iter().enumerate() {
        if *h > hist[top] {
            top = i;
        }
    }
    matches.retain(|m| {
        let b = bin_of(m);
        b == top || b == (top + 1) % bins || b == (top + bins - 1) % bins
    });
}

/// Brute-force matching of every query feature against every train feature, ratio test and
/// orientation check (the reference path; the index uses [`best_of`] with direct-index
/// candidates).
pub fn match_all(query: &Features, train: &Features, cfg: &MatchConfig) -> Vec<Match> {
    let all = train.descriptors.len() as u32;
    let mut out: Vec<Match> = query
        .descriptors
        .iter()
        .enumerate()
        .filter_map(|(i, q)| {
            best_of(q, &train.descriptors, 0..all, cfg).map(|(t, d)| Match {
                query: i as u32,
                train: t,
                distance: d,
            })
        })
        .collect();
    orientation_filter(&mut out, &query.keypoints, &train.keypoints, cfg.orientation_bins);
    out
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A textured test image: smooth blobs plus a checker of random-gray squares.
    pub fn texture(width: u32, height: u32, seed: u64) -> Vec<u8> {
        let mut s = seed;
        let mut cells = vec![0u8; 64 * 64];
        for c in cells.iter_mut() {
            *c = (ipc_types::rng::step(&mut s) % 256) as u8;
        }
        let mut img = vec![0u8; (width * height) as usize];
        for y in 0..height {
            for x in 0..width {
                let c = cells[((y / 12) % 64 * 64 + (x / 12) % 64) as usize];
                let blob = 40.0 * ((x as f32 * 0.05).sin() * (y as f32 * 0.07).cos());
                img[(y * width + x) as usize] = (f32::from(c) * 0.7 + 40.0 + blob).clamp(0.0, 255.0) as u8;
            }
        }
        img
    }

    #[test]
    fn hamming_counts_bits() {
        assert_eq!(hamming(&[0; 4], &[u64::MAX; 4]), 256);
        assert_eq!(hamming(&[1, 2, 4, 8], &[0; 4]), 4);
    }

    #[test]
    fn bad_buffers_are_typed_errors() {
        assert!(matches!(rgb_to_gray(&[0; 10], 64, 64), Err(FeatureError::BufferSize { .. })));
        assert!(matches!(
            extract(GrayImage::new(10, 10), &OrbConfig::default()),
            Err(FeatureError::TooSmall { .. })
        ));
        assert!(rgb_to_gray(&[0; 5], 1, 1).is_err());
        assert!(rgb_to_gray(&[0; 6], 1, 1).is_err());
        assert_eq!(rgb_to_gray(&[255, 255, 255], 1, 1).unwrap().into_raw(), vec![255]);
    }

    #[test]
    fn shifted_image_matches_with_the_shift() {
        let (w, h) = (320u32, 240u32);
        let big = texture(w + 20, h + 20, 3);
        let crop = |dx: u32, dy: u32| -> GrayImage {
            let mut out = Vec::with_capacity((w * h) as usize);
            for y in 0..h {
                let row = ((y + dy) * (w + 20) + dx) as usize;
                out.extend_from_slice(&big[row..row + w as usize]);
            }
            GrayImage::from_raw(w, h, out).unwrap()
        };
        let cfg = OrbConfig { max_features: 500, ..OrbConfig::default() };
        let a = extract(crop(0, 0), &cfg).unwrap();
        let b = extract(crop(7, 4), &cfg).unwrap();
        assert!(a.len() > 100 && b.len() > 100, "{} {}", a.len(), b.len());
        let m = match_all(&a, &b, &MatchConfig::default());
        assert!(m.len() > 50, "{} matches", m.len());
        let good = m
            .iter()
            .filter(|m| {
                let p = a.keypoints[m.query as usize];
                let q = b.keypoints[m.train as usize];
                ((p.x - 7.0 - q.x).abs() < 2.0) && ((p.y - 4.0 - q.y).abs() < 2.0)
            })
            .count();
        assert!(good as f64 > 0.9 * m.len() as f64, "{good} of {}", m.len());
    }

    #[test]
    fn orientation_filter_drops_inconsistent() {
        let kp = |a: f32| Keypoint { x: 0.0, y: 0.0, angle: a, octave: 0 };
        let q: Vec<Keypoint> = (0..10).map(|_| kp(0.0)).collect();
        let mut t: Vec<Keypoint> = (0..10).map(|_| kp(0.5)).collect();
        t[9] = kp(3.0);
        let mut m: Vec<Match> = (0..10).map(|i| Match { query: i, train: i, distance: 0 }).collect();
        orientation_filter(&mut m, &q, &t, 30);
        assert_eq!(m.len(), 9);
        assert!(m.iter().all(|m| m.train != 9));
    }
}
