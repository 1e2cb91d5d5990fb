//! OVOD-like likelihood masks from a ground-truth id image: what an open-vocabulary detector
//! would answer for each text query, with its typical failures.
//!
//! The agent's fusion, clustering and change filter exist because single-frame detections are
//! unreliable (paper §3.1): objects are missed in some frames, masks cover part of an object
//! or bleed past it, pictures on posters and static look-alikes fire, and random blobs appear.
//! A perfect simulated detector would make every later stage look better than it is, so this
//! module reproduces those failures, deterministically: the masks are a pure function of the
//! configuration's seed, the frame id, the query text, the id image and the object table.
//!
//! Per frame: one pass over the id image samples it at mask resolution and collects each
//! object's pixel count and bounding box. Per query: a smooth low background field, then for
//! each object the query relates to (see [`crate::detector::queries`]) a detection decision,
//! a likelihood, a region (whole, sub-rectangle, eroded; the picture part of a poster), an
//! edge error (the region grown or shrunk by a few pixels) and a bleed, written only inside
//! the object's box plus those margins; sometimes the detection spills onto an adjacent
//! object (merged objects); then noise blobs. Pixels combine by maximum, as overlapping
//! detections do in a likelihood map. With `segment_downscale > 1` all this happens at a
//! lower resolution and the masks are upsampled bilinearly, as from a segmenter's
//! low-resolution logits.
//!
//! Randomness: every choice is a hash of (seed, frame id, query text, object, purpose), so a
//! decision about one object never depends on which other objects are in view. Choices that
//! must persist across frames (how detectable an object is, where the picture sits on a
//! poster) leave out the frame id and key the object by its name, which is stable across the
//! runs of a site: the same poster fools the detector in the baseline and in the patrol run.

use std::f64::consts::PI;

use crate::classes::{ObjectClass, ObjectTable};
use crate::detector::config::{ConfigError, DetectorConfig, MERGE_MAX_AREA_RATIO};
use crate::detector::queries::{Match, QueryProfile, normalize};
use crate::rng::{SplitMix64, hash, mix64, unit_f64};

/// A borrowed ground-truth id image: one object id per pixel, row-major, 0 = nothing.
#[derive(Debug, Clone, Copy)]
pub struct IdImage<'a> {
    /// Object ids, `width_px * height_px` of them.
    pub ids: &'a [u16],
    /// Width, pixels.
    pub width_px: u32,
    /// Height, pixels.
    pub height_px: u32,
}

/// Size of one mask.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MaskSize {
    /// Width, pixels.
    pub width_px: u32,
    /// Height, pixels.
    pub height_px: u32,
}

impl MaskSize {
    /// Pixels (= bytes) of one mask.
    pub fn pixels(&self) -> usize {
        self.width_px as usize * self.height_px as usize
    }
}

/// The mask size for a frame: each side divided by `downscale`, rounded down, at least 1.
pub fn mask_size(frame_width_px: u32, frame_height_px: u32, downscale: u32) -> MaskSize {
    let f = downscale.max(1);
    MaskSize { width_px: (frame_width_px / f).max(1), height_px: (frame_height_px / f).max(1) }
}

/// Why masks could not be produced.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MaskError {
    /// The id image is empty or its length is not `width * height`.
    #[error("id image holds {got} ids, {width_px}x{height_px} needs {want}")]
    IdImageSize {
        /// Ids given.
        got: usize,
        /// Ids needed.
        want: usize,
        /// Declared width.
        width_px: u32,
        /// Declared height.
        height_px: u32,
    },
    /// The output buffer does not hold exactly one mask per query.
    #[error("output holds {got} bytes, {masks} masks of {width_px}x{height_px} need {want}")]
    OutputSize {
        /// Bytes given.
        got: usize,
        /// Bytes needed.
        want: usize,
        /// Number of masks (queries).
        masks: usize,
        /// Mask width.
        width_px: u32,
        /// Mask height.
        height_px: u32,
    },
}

// Purposes of random draws (hash tags). Values are part of the determinism contract.
const T_DETECT: u64 = 1;
const T_SCORE: u64 = 2;
const T_PARTIAL: u64 = 3;
const T_PARTIAL_SHAPE: u64 = 4;
const T_BLEED: u64 = 5;
const T_DETECTABILITY: u64 = 6;
const T_OFFSET: u64 = 7;
const T_PICTURE: u64 = 8;
const T_BACKGROUND: u64 = 9;
const T_BLOBS: u64 = 10;
const T_SPURIOUS: u64 = 11;
const T_PIXEL: u64 = 12;
const T_EDGE: u64 = 13;
const T_EDGE_SIGN: u64 = 14;
const T_MERGE: u64 = 15;
const T_MERGE_PICK: u64 = 16;

/// Chamfer distance units per pixel step (3-4 chamfer: 3 orthogonal, 4 diagonal).
const STEP: u16 = 3;
const DIAG: u16 = 4;
const FAR: u16 = u16::MAX / 2;

/// Fraction of the score at a detection's outer boundary pixels (masks are soft at edges).
const EDGE_FACTOR: f64 = 0.9;
/// Mean and spread of a spurious hit's likelihood (mostly below the threshold).
const SPURIOUS_MEAN: f64 = 0.42;
const SPURIOUS_SPREAD: f64 = 0.08;
/// How much lower a borderline target (affinity < 1) scores, per unit of missing affinity.
const TARGET_AFFINITY_PENALTY: f64 = 0.25;
/// The same for false positives.
const FP_STRENGTH_PENALTY: f64 = 0.15;
/// Most noise blobs per mask, whatever the Poisson draw says.
const MAX_BLOBS: u32 = 64;

/// Pixel count and inclusive bounding box of one object at mask resolution.
#[derive(Debug, Clone, Copy, Default)]
struct ObjStat {
    count: u32,
    x0: u32,
    y0: u32,
    x1: u32,
    y1: u32,
}

/// What the detector does with one object in one frame for one query.
#[derive(Debug, Clone, Copy)]
struct Plan {
    score: f64,
    /// Kept part of the object's box, as fractions `[x0, y0, x1, y1]` of it.
    rect: Option<[f64; 4]>,
    /// Pixels eroded from the region's boundary.
    erode: u16,
    /// Pixels the detection bleeds past its (grown) region.
    bleed: u16,
    /// Edge error growing the region, chamfer units (3 per pixel).
    grow: u16,
    /// Edge error shrinking the region, chamfer units.
    shrink: u16,
}

#[derive(Debug, Clone, Copy)]
enum Kind {
    Hit(Match),
    Spurious,
}

/// Produces the masks; holds scratch buffers so that steady-state generation allocates
/// nothing. The output depends only on the arguments and the configuration.
#[derive(Debug, Clone)]
pub struct MaskGenerator {
    cfg: DetectorConfig,
    mask_ids: Vec<u16>,
    mask: MaskSize,
    stats: Vec<ObjStat>,
    visible: Vec<u16>,
    patch_in: Vec<u16>,
    patch_out: Vec<u16>,
    grid: Vec<f64>,
    grid_row: Vec<f64>,
    columns: Vec<(usize, f64)>,
    /// Pairs of ids whose pixels touch (both orders), sorted; only when merging is on.
    adjacency: Vec<(u16, u16)>,
    /// Masks at the segmenter's working resolution, before upsampling.
    low: Vec<u8>,
}

/// Stable 64-bit FNV-1a of a string (object names, query texts).
fn fnv1a(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3))
}

/// A standard normal deviate from a hash (Box–Muller on two derived uniforms).
fn normal(h: u64) -> f64 {
    let u1 = unit_f64(h).max(1e-12);
    let u2 = unit_f64(mix64(h ^ 0x5851_f42d_4c95_7f2d));
    (-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos()
}

fn to_u8(v: f64) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8
}

/// Poisson deviate with mean `lambda` (Knuth's method; `lambda` is small here).
fn poisson(rng: &mut SplitMix64, lambda: f64) -> u32 {
    if lambda <= 0.0 {
        return 0;
    }
    let limit = (-lambda).exp();
    let mut k = 0;
    let mut p = rng.next_f64();
    while p > limit && k < MAX_BLOBS {
        k += 1;
        p *= rng.next_f64();
    }
    k
}

/// Two-pass 3-4 chamfer distance transform in place: seeds hold 0, the rest [`FAR`].
fn chamfer(d: &mut [u16], w: usize, h: usize) {
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let mut v = d[i];
            if v == 0 {
                continue;
            }
            if x > 0 {
                v = v.min(d[i - 1].saturating_add(STEP));
            }
            if y > 0 {
                v = v.min(d[i - w].saturating_add(STEP));
                if x > 0 {
                    v = v.min(d[i - w - 1].saturating_add(DIAG));
                }
                if x + 1 < w {
                    v = v.min(d[i - w + 1].saturating_add(DIAG));
                }
            }
            d[i] = v;
        }
    }
    for y in (0..h).rev() {
        for x in (0..w).rev() {
            let i = y * w + x;
            let mut v = d[i];
            if v == 0 {
                continue;
            }
            if x + 1 < w {
                v = v.min(d[i + 1].saturating_add(STEP));
            }
            if y + 1 < h {
                v = v.min(d[i + w].saturating_add(STEP));
                if x + 1 < w {
                    v = v.min(d[i + w + 1].saturating_add(DIAG));
                }
                if x > 0 {
                    v = v.min(d[i + w - 1].saturating_add(DIAG));
                }
            }
            d[i] = v;
        }
    }
}

impl MaskGenerator {
    /// A generator with a validated configuration.
    pub fn new(cfg: DetectorConfig) -> Result<Self, ConfigError> {
        cfg.validate()?;
        Ok(Self {
            cfg,
            mask_ids: Vec::new(),
            mask: MaskSize { width_px: 0, height_px: 0 },
            stats: Vec::new(),
            visible: Vec::new(),
            patch_in: Vec::new(),
            patch_out: Vec::new(),
            grid: Vec::new(),
            grid_row: Vec::new(),
            columns: Vec::new(),
            adjacency: Vec::new(),
            low: Vec::new(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &DetectorConfig {
        &self.cfg
    }

    /// The mask size this generator produces for a frame of the given size.
    pub fn mask_size(&self, frame_width_px: u32, frame_height_px: u32) -> MaskSize {
        mask_size(frame_width_px, frame_height_px, self.cfg.downscale)
    }

    /// The id image of the last call, sampled at mask resolution (what each mask pixel
    /// shows): for statistics of flagged pixels per object.
    pub fn mask_ids(&self) -> &[u16] {
        &self.mask_ids
    }

    /// Masks for `queries` (in order, back to back) of the frame `frame_id` into `out`, which
    /// must hold exactly `queries.len()` masks of [`Self::mask_size`].
    pub fn generate_into(
        &mut self,
        image: IdImage<'_>,
        table: &ObjectTable,
        queries: &[QueryProfile],
        frame_id: u64,
        out: &mut [u8],
    ) -> Result<MaskSize, MaskError> {
        let want = image.width_px as usize * image.height_px as usize;
        if want == 0 || image.ids.len() != want {
            return Err(MaskError::IdImageSize {
                got: image.ids.len(),
                want,
                width_px: image.width_px,
                height_px: image.height_px,
            });
        }
        let size = self.mask_size(image.width_px, image.height_px);
        let need = size.pixels() * queries.len();
        if out.len() != need {
            return Err(MaskError::OutputSize {
                got: out.len(),
                want: need,
                masks: queries.len(),
                width_px: size.width_px,
                height_px: size.height_px,
            });
        }
        if self.cfg.segment_downscale <= 1 {
            self.index(image, size, table, self.factor());
            for (q, mask) in queries.iter().zip(out.chunks_exact_mut(size.pixels())) {
                self.one_mask(q, table, frame_id, mask);
            }
            return Ok(size);
        }
        let work = mask_size(image.width_px, image.height_px, self.factor());
        self.index(image, work, table, self.factor());
        let mut low = std::mem::take(&mut self.low);
        low.clear();
        low.resize(work.pixels() * queries.len(), 0);
        for (q, mask) in queries.iter().zip(low.chunks_exact_mut(work.pixels())) {
            self.one_mask(q, table, frame_id, mask);
        }
        for (src, dst) in low.chunks_exact(work.pixels()).zip(out.chunks_exact_mut(size.pixels())) {
            upsample(src, work, dst, size);
        }
        self.low = low;
        // What each output pixel shows, for the statistics of flagged pixels.
        self.sample_ids(image, size, self.cfg.downscale.max(1));
        Ok(size)
    }

    /// Frame pixels per working mask pixel: the mask's downscale times the segmenter's.
    fn factor(&self) -> u32 {
        self.cfg.downscale.max(1) * self.cfg.segment_downscale.max(1)
    }

    /// Samples the id image at `size` (block centres of `factor` pixels) into `mask_ids`.
    fn sample_ids(&mut self, image: IdImage<'_>, size: MaskSize, factor: u32) {
        let f = factor.max(1) as usize;
        let (w, h) = (image.width_px as usize, image.height_px as usize);
        let (mw, mh) = (size.width_px as usize, size.height_px as usize);
        self.mask_ids.clear();
        self.mask_ids.resize(mw * mh, 0);
        for my in 0..mh {
            let sy = (my * f + f / 2).min(h - 1);
            let src = &image.ids[sy * w..(sy + 1) * w];
            for (mx, slot) in self.mask_ids[my * mw..(my + 1) * mw].iter_mut().enumerate() {
                *slot = src[(mx * f + f / 2).min(w - 1)];
            }
        }
    }

    /// Like [`Self::generate_into`], allocating the output.
    pub fn generate(
        &mut self,
        image: IdImage<'_>,
        table: &ObjectTable,
        queries: &[QueryProfile],
        frame_id: u64,
    ) -> Result<(MaskSize, Vec<u8>), MaskError> {
        let size = self.mask_size(image.width_px, image.height_px);
        let mut out = vec![0u8; size.pixels() * queries.len()];
        let size = self.generate_into(image, table, queries, frame_id, &mut out)?;
        Ok((size, out))
    }

    /// Samples the id image at mask resolution (block centres) and collects per-object
    /// counts and boxes, in one pass.
    fn index(&mut self, image: IdImage<'_>, size: MaskSize, table: &ObjectTable, factor: u32) {
        let f = factor.max(1) as usize;
        let (w, h) = (image.width_px as usize, image.height_px as usize);
        let (mw, mh) = (size.width_px as usize, size.height_px as usize);
        self.mask = size;
        self.mask_ids.clear();
        self.mask_ids.resize(mw * mh, 0);
        self.stats.clear();
        self.stats.resize(table.objects.len() + 1, ObjStat::default());
        self.visible.clear();
        for my in 0..mh {
            let sy = (my * f + f / 2).min(h - 1);
            let src = &image.ids[sy * w..(sy + 1) * w];
            let dst = &mut self.mask_ids[my * mw..(my + 1) * mw];
            for (mx, slot) in dst.iter_mut().enumerate() {
                let id = src[(mx * f + f / 2).min(w - 1)];
                *slot = id;
                if id == 0 {
                    continue;
                }
                let Some(s) = self.stats.get_mut(usize::from(id)) else { continue };
                let (x, y) = (mx as u32, my as u32);
                if s.count == 0 {
                    *s = ObjStat { count: 1, x0: x, y0: y, x1: x, y1: y };
                    self.visible.push(id);
                } else {
                    s.count += 1;
                    s.x0 = s.x0.min(x);
                    s.x1 = s.x1.max(x);
                    // Rows are visited in order: y0 is set on first sight, y1 only grows.
                    s.y1 = y;
                }
            }
        }
        // Ids whose table entry does not carry that id are unknown: treat them as background.
        self.visible.retain(|id| table.get(*id).is_some());
        self.adjacency.clear();
        if self.cfg.merge_prob > 0.0 {
            let ids = &self.mask_ids;
            for y in 0..mh {
                for x in 0..mw {
                    let a = ids[y * mw + x];
                    let right = if x + 1 < mw { ids[y * mw + x + 1] } else { 0 };
                    let below = if y + 1 < mh { ids[(y + 1) * mw + x] } else { 0 };
                    for b in [right, below] {
                        if a != 0 && b != 0 && a != b {
                            self.adjacency.push((a, b));
                            self.adjacency.push((b, a));
                        }
                    }
                }
            }
            self.adjacency.sort_unstable();
            self.adjacency.dedup();
        }
    }

    /// The adjacent object a detection of `id` spills onto, if it merges this frame: a thing
    /// or piece of furniture touching it, not much bigger, picked by hash.
    fn merge_partner(&self, id: u16, table: &ObjectTable, pick: u64) -> Option<u16> {
        let own = self.stats.get(usize::from(id))?.count;
        let lo = self.adjacency.partition_point(|p| p.0 < id);
        let hi = self.adjacency.partition_point(|p| p.0 <= id);
        let candidates: Vec<u16> = self.adjacency[lo..hi]
            .iter()
            .map(|p| p.1)
            .filter(|nb| {
                let class = table.get(*nb).map(|o| o.class);
                let count = self.stats.get(usize::from(*nb)).map_or(0, |s| s.count);
                class.is_some_and(|c| !c.is_structure() && c != ObjectClass::Poster)
                    && count > 0
                    && count <= MERGE_MAX_AREA_RATIO * own
            })
            .collect();
        (!candidates.is_empty()).then(|| candidates[(pick % candidates.len() as u64) as usize])
    }

    fn one_mask(&mut self, q: &QueryProfile, table: &ObjectTable, frame_id: u64, mask: &mut [u8]) {
        let qhash = fnv1a(&normalize(&q.text));
        let fbase = hash(&[self.cfg.seed, frame_id, qhash]);
        self.background(fbase, mask);
        for vi in 0..self.visible.len() {
            let id = self.visible[vi];
            let Some(info) = table.get(id) else { continue };
            let stat = self.stats[usize::from(id)];
            let okey = if info.name.is_empty() { u64::from(id) | 1 << 40 } else { fnv1a(&info.name) };
            let kind = match q.classify(info.class, info.depicts) {
                Some(m) => Kind::Hit(m),
                None if !info.class.is_structure()
                    && unit_f64(hash(&[fbase, okey, T_SPURIOUS])) < self.cfg.spurious_rate =>
                {
                    Kind::Spurious
                }
                None => continue,
            };
            if let Some(plan) = self.plan(kind, info.class, q, stat, okey, qhash, fbase) {
                self.paint(mask, id, stat, &plan, hash(&[fbase, okey, T_PIXEL]));
                let merges = self.cfg.merge_prob > 0.0
                    && matches!(kind, Kind::Hit(_))
                    && unit_f64(hash(&[fbase, okey, T_MERGE])) < self.cfg.merge_prob;
                let partner = if merges {
                    self.merge_partner(id, table, hash(&[fbase, okey, T_MERGE_PICK]))
                } else {
                    None
                };
                if let Some(nb) = partner {
                    let spill = Plan { rect: None, erode: 0, bleed: 0, grow: 0, shrink: 0, ..plan };
                    let nstat = self.stats[usize::from(nb)];
                    self.paint(mask, nb, nstat, &spill, hash(&[fbase, okey, T_PIXEL, u64::from(nb)]));
                }
            }
        }
        self.blobs(fbase, mask);
    }

    /// Decides whether and how the object is detected.
    #[allow(clippy::too_many_arguments)]
    fn plan(
        &self,
        kind: Kind,
        class: ObjectClass,
        q: &QueryProfile,
        stat: ObjStat,
        okey: u64,
        qhash: u64,
        fbase: u64,
    ) -> Option<Plan> {
        let c = &self.cfg;
        let f = f64::from(self.factor());
        let per_frame = |tag: u64| hash(&[fbase, okey, tag]);
        let pbase = hash(&[c.seed, okey, qhash]);
        let persistent = |tag: u64| hash(&[pbase, tag]);

        let (p, mean, spread) = match kind {
            Kind::Hit(Match::Target(a)) => (
                c.recall.of(class) * q.target_recall_scale * a.sqrt(),
                c.tp_likelihood_mean + q.target_likelihood_shift - (1.0 - a) * TARGET_AFFINITY_PENALTY,
                c.tp_likelihood_spread,
            ),
            Kind::Hit(Match::LookAlike(s)) => (
                c.lookalike_rate * s,
                c.fp_likelihood_mean - (1.0 - s) * FP_STRENGTH_PENALTY,
                c.fp_likelihood_spread,
            ),
            Kind::Hit(Match::Poster(s)) => (
                c.poster_rate * s,
                c.fp_likelihood_mean - (1.0 - s) * FP_STRENGTH_PENALTY,
                c.fp_likelihood_spread,
            ),
            Kind::Spurious => (1.0, SPURIOUS_MEAN, SPURIOUS_SPREAD),
        };
        if !matches!(kind, Kind::Spurious) {
            let min_px = f64::from(c.min_object_px) / (f * f);
            let size_factor =
                if min_px > 0.0 { (f64::from(stat.count) / min_px).min(1.0).sqrt() } else { 1.0 };
            let detectability =
                1.0 + c.per_object_variation * (2.0 * unit_f64(persistent(T_DETECTABILITY)) - 1.0);
            let p = (p * size_factor * detectability).clamp(0.0, 1.0);
            if unit_f64(per_frame(T_DETECT)) >= p {
                return None;
            }
        }
        let mean = mean + c.object_likelihood_spread * normal(persistent(T_OFFSET));
        let score = (mean + spread * normal(per_frame(T_SCORE))).clamp(0.02, 0.99);

        let mut rng = SplitMix64::new(per_frame(T_PARTIAL_SHAPE));
        let rect_of = |lo: f64, hi: f64, rng: &mut SplitMix64| {
            let w = lo + (hi - lo) * rng.next_f64();
            let h = lo + (hi - lo) * rng.next_f64();
            let x0 = (1.0 - w) * rng.next_f64();
            let y0 = (1.0 - h) * rng.next_f64();
            [x0, y0, x0 + w, y0 + h]
        };
        let (rect, erode) = match kind {
            // The picture occupies a fixed part of the poster: the same spot fires in every
            // frame, which is what makes a poster a persistent false cluster.
            Kind::Hit(Match::Poster(_)) => {
                (Some(rect_of(0.35, 0.7, &mut SplitMix64::new(persistent(T_PICTURE)))), 0)
            }
            Kind::Spurious => (Some(rect_of(0.3, 0.7, &mut rng)), 0),
            _ if unit_f64(per_frame(T_PARTIAL)) < c.partial_prob => {
                if rng.next_f64() < 0.5 {
                    (Some(rect_of(c.partial_min_fraction, 1.0, &mut rng)), 0)
                } else {
                    (None, 1 + u16::from(rng.next_f64() < 0.5))
                }
            }
            _ => (None, 0),
        };
        // The segmenter's edge error: a whole number of frame pixels, grown or shrunk.
        let (grow, shrink) = if c.mask_edge_px == 0 || matches!(kind, Kind::Spurious) {
            (0, 0)
        } else {
            let px =
                ((unit_f64(per_frame(T_EDGE)) * f64::from(c.mask_edge_px + 1)) as u32).min(c.mask_edge_px);
            let units = (f64::from(STEP) * f64::from(px) / f).round() as u16;
            if unit_f64(per_frame(T_EDGE_SIGN)) < c.mask_edge_shrink_prob { (0, units) } else { (units, 0) }
        };
        // An eroded mask does not also bleed: its missing rim would sit between mask and halo.
        let max_bleed = (f64::from(c.bleed_px) / f).round() as u16;
        let bleed = if erode > 0 || shrink > 0 {
            0
        } else {
            ((unit_f64(per_frame(T_BLEED)) * f64::from(max_bleed + 1)) as u16).min(max_bleed)
        };
        Some(Plan { score, rect, erode, bleed, grow, shrink })
    }

    /// Writes one detection into `mask` (by maximum), touching only the object's box plus
    /// the bleed margin.
    fn paint(&mut self, mask: &mut [u8], id: u16, s: ObjStat, plan: &Plan, pixel_seed: u64) {
        let mw = self.mask.width_px as usize;
        let mh = self.mask.height_px as usize;
        let (bx0, by0) = (s.x0 as usize, s.y0 as usize);
        let (bw, bh) = ((s.x1 - s.x0 + 1) as f64, (s.y1 - s.y0 + 1) as f64);
        let (rx0, ry0, rx1, ry1) = match plan.rect {
            Some([a, b, c, d]) => {
                let x0 = bx0 + (a * bw).floor() as usize;
                let y0 = by0 + (b * bh).floor() as usize;
                let x1 = (bx0 + ((c * bw).ceil() as usize).max(1) - 1).max(x0).min(s.x1 as usize);
                let y1 = (by0 + ((d * bh).ceil() as usize).max(1) - 1).max(y0).min(s.y1 as usize);
                (x0.min(s.x1 as usize), y0.min(s.y1 as usize), x1, y1)
            }
            None => (bx0, by0, s.x1 as usize, s.y1 as usize),
        };
        // One pixel beyond growth and bleed so that the region's boundary is always inside the
        // patch.
        let margin = usize::from(plan.bleed) + usize::from(plan.grow.div_ceil(STEP)) + 1;
        let (px0, py0) = (rx0.saturating_sub(margin), ry0.saturating_sub(margin));
        let (px1, py1) = ((rx1 + margin).min(mw - 1), (ry1 + margin).min(mh - 1));
        let (pw, ph) = (px1 - px0 + 1, py1 - py0 + 1);
        self.patch_in.clear();
        self.patch_in.resize(pw * ph, 0);
        self.patch_out.clear();
        self.patch_out.resize(pw * ph, FAR);
        let mut any = false;
        // The region lies inside the kept rectangle: only its pixels can belong to it.
        for y in ry0..=ry1 {
            let row = &self.mask_ids[y * mw + rx0..=y * mw + rx1];
            let first = (y - py0) * pw + (rx0 - px0);
            for (k, _) in row.iter().enumerate().filter(|(_, v)| **v == id) {
                self.patch_in[first + k] = FAR;
                self.patch_out[first + k] = 0;
                any = true;
            }
        }
        if !any {
            return;
        }
        chamfer(&mut self.patch_in, pw, ph);
        if plan.bleed > 0 || plan.grow > 0 {
            chamfer(&mut self.patch_out, pw, ph);
        }
        let jitter = self.cfg.pixel_jitter;
        let eroded = STEP * plan.erode + plan.shrink;
        let rim = eroded + STEP;
        let grow = plan.grow;
        let reach = grow + STEP * plan.bleed;
        for y in 0..ph {
            let base = (y + py0) * mw + px0;
            for x in 0..pw {
                let i = y * pw + x;
                let (din, dout) = (self.patch_in[i], self.patch_out[i]);
                let j = || (2.0 * unit_f64(mix64(pixel_seed ^ (base + x) as u64)) - 1.0) * jitter;
                let v = if din > 0 {
                    if din <= eroded {
                        continue;
                    }
                    let edge = if grow == 0 && din <= rim { EDGE_FACTOR } else { 1.0 };
                    plan.score * edge + j()
                } else if grow > 0 && dout <= grow {
                    // Grown past the object: the new boundary ring is the soft one.
                    let edge = if dout + STEP > grow { EDGE_FACTOR } else { 1.0 };
                    plan.score * edge + j()
                } else if plan.bleed > 0 && dout <= reach {
                    let dist = f64::from(dout - grow) / f64::from(STEP);
                    plan.score * EDGE_FACTOR * (1.0 - dist / (f64::from(plan.bleed) + 1.0))
                } else {
                    continue;
                };
                let slot = &mut mask[base + x];
                *slot = (*slot).max(to_u8(v));
            }
        }
    }

    /// A smooth, low background field: random control points (mostly near 0, at most
    /// `background_max`) interpolated bilinearly. Overwrites the whole mask.
    fn background(&mut self, fbase: u64, mask: &mut [u8]) {
        let mw = self.mask.width_px as usize;
        let mh = self.mask.height_px as usize;
        let cell = ((self.cfg.background_cell_px / self.factor()).max(1)) as usize;
        let (gw, gh) = (mw / cell + 2, mh / cell + 2);
        let max = self.cfg.background_max;
        self.grid.clear();
        self.grid.extend((0..gw * gh).map(|k| {
            let u = unit_f64(hash(&[fbase, T_BACKGROUND, k as u64]));
            max * u * u * u
        }));
        self.columns.clear();
        self.columns.extend((0..mw).map(|x| {
            let fx = (x as f64 + 0.5) / cell as f64;
            (fx as usize, fx.fract())
        }));
        self.grid_row.resize(gw, 0.0);
        for y in 0..mh {
            let fy = (y as f64 + 0.5) / cell as f64;
            let (iy, ty) = (fy as usize, fy.fract());
            for k in 0..gw {
                let (a, b) = (self.grid[iy * gw + k], self.grid[(iy + 1) * gw + k]);
                self.grid_row[k] = a + (b - a) * ty;
            }
            let row = &mut mask[y * mw..(y + 1) * mw];
            for (slot, &(ix, tx)) in row.iter_mut().zip(&self.columns) {
                let (a, b) = (self.grid_row[ix], self.grid_row[ix + 1]);
                *slot = to_u8(a + (b - a) * tx);
            }
        }
    }

    /// Random elliptical blobs of moderate likelihood, peaking in their centre.
    fn blobs(&self, fbase: u64, mask: &mut [u8]) {
        let c = &self.cfg;
        let f = f64::from(self.factor());
        let mw = self.mask.width_px as usize;
        let mh = self.mask.height_px as usize;
        let mut rng = SplitMix64::new(hash(&[fbase, T_BLOBS]));
        for _ in 0..poisson(&mut rng, c.noise_blobs) {
            let cx = rng.next_f64() * mw as f64;
            let cy = rng.next_f64() * mh as f64;
            let span = c.blob_max_radius_px - c.blob_min_radius_px;
            let a = ((c.blob_min_radius_px + span * rng.next_f64()) / f).max(0.75);
            let b = ((c.blob_min_radius_px + span * rng.next_f64()) / f).max(0.75);
            let (sin, cos) = (PI * rng.next_f64()).sin_cos();
            let peak = (c.blob_peak_mean + c.blob_peak_spread * normal(rng.next_u64())).clamp(0.05, 0.95);
            let r = a.max(b);
            let x0 = (cx - r).floor().max(0.0) as usize;
            let y0 = (cy - r).floor().max(0.0) as usize;
            let x1 = ((cx + r).ceil() as usize).min(mw - 1);
            let y1 = ((cy + r).ceil() as usize).min(mh - 1);
            for y in y0..=y1 {
                let dy = y as f64 + 0.5 - cy;
                for x in x0..=x1 {
                    let dx = x as f64 + 0.5 - cx;
                    let u = (dx * cos + dy * sin) / a;
                    let v = (dy * cos - dx * sin) / b;
                    let r2 = u * u + v * v;
                    if r2 < 1.0 {
                        let slot = &mut mask[y * mw + x];
                        *slot = (*slot).max(to_u8(peak * (1.0 - r2).sqrt()));
                    }
                }
            }
        }
    }
}

/// Bilinear upsampling of one mask from `s` to `d` (pixel centres aligned, edges clamped).
fn upsample(src: &[u8], s: MaskSize, dst: &mut [u8], d: MaskSize) {
    let (sw, sh) = (s.width_px as usize, s.height_px as usize);
    let (dw, dh) = (d.width_px as usize, d.height_px as usize);
    if sw == 0 || sh == 0 {
        return;
    }
    let axis = |i: usize, from: usize, to: usize| {
        let f = ((i as f64 + 0.5) * from as f64 / to as f64 - 0.5).clamp(0.0, (from - 1) as f64);
        let i0 = f as usize;
        (i0, (i0 + 1).min(from - 1), f - i0 as f64)
    };
    for y in 0..dh {
        let (y0, y1, ty) = axis(y, sh, dh);
        for x in 0..dw {
            let (x0, x1, tx) = axis(x, sw, dw);
            let at = |yy: usize, xx: usize| f64::from(src[yy * sw + xx]);
            let top = at(y0, x0) + (at(y0, x1) - at(y0, x0)) * tx;
            let bottom = at(y1, x0) + (at(y1, x1) - at(y1, x0)) * tx;
            dst[y * dw + x] = (top + (bottom - top) * ty).round().clamp(0.0, 255.0) as u8;
        }
    }
}

/// Masks of one frame with a fresh generator: the pure-function form of
/// [`MaskGenerator::generate`].
pub fn render_masks(
    cfg: &DetectorConfig,
    image: IdImage<'_>,
    table: &ObjectTable,
    queries: &[QueryProfile],
    frame_id: u64,
) -> Result<(MaskSize, Vec<u8>), RenderError> {
    let mut g = MaskGenerator::new(cfg.clone())?;
    Ok(g.generate(image, table, queries, frame_id)?)
}

/// Errors of [`render_masks`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RenderError {
    /// Bad configuration.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// Bad inputs.
    #[error(transparent)]
    Mask(#[from] MaskError),
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::classes::{ChangeKind, ObjectInfo};
    use ObjectClass::*;

    const W: u32 = 160;
    const H: u32 = 120;

    fn obj(id: u16, name: &str, class: ObjectClass, depicts: Option<ObjectClass>) -> ObjectInfo {
        ObjectInfo {
            id,
            name: name.into(),
            class,
            depicts,
            centre_world_m: [0.0; 3],
            extent_m: [0.1; 3],
            yaw_rad: 0.0,
            change: ChangeKind::Unchanged,
        }
    }

    /// A wall (1) with a desk (2), a laptop (3) on it, a keyboard poster (4), a mug (5) and a
    /// monitor (6); pixel boxes are `[x0, y0, x1, y1)` at full resolution.
    fn scene() -> (Vec<u16>, ObjectTable) {
        let boxes = [
            (2, [0, 80, 160, 120]),
            (3, [60, 60, 100, 82]),
            (4, [10, 10, 50, 50]),
            (5, [120, 70, 130, 82]),
            (6, [100, 20, 140, 50]),
        ];
        let mut ids = vec![1u16; (W * H) as usize];
        for (id, [x0, y0, x1, y1]) in boxes {
            for y in y0..y1 {
                for x in x0..x1 {
                    ids[(y * W + x) as usize] = id;
                }
            }
        }
        let table = ObjectTable {
            objects: vec![
                obj(1, "wall-1", Wall, None),
                obj(2, "desk-1", Desk, None),
                obj(3, "laptop-1", Laptop, None),
                obj(4, "poster-1", Poster, Some(Keyboard)),
                obj(5, "mug-1", Mug, None),
                obj(6, "monitor-1", Monitor, None),
            ],
        };
        (ids, table)
    }

    fn quiet() -> DetectorConfig {
        DetectorConfig { noise_blobs: 0.0, spurious_rate: 0.0, ..DetectorConfig::default() }
    }

    fn profiles(texts: &[&str]) -> Vec<QueryProfile> {
        texts.iter().map(|t| QueryProfile::for_text(t)).collect()
    }

    /// Mask values (0..=1) of the pixels showing `id`, from one mask.
    fn values_of(g: &MaskGenerator, mask: &[u8], id: u16) -> Vec<f64> {
        g.mask_ids().iter().zip(mask).filter(|(i, _)| **i == id).map(|(_, v)| f64::from(*v) / 255.0).collect()
    }

    fn median(mut v: Vec<f64>) -> f64 {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    }

    #[test]
    fn deterministic_per_seed_and_frame() {
        let (ids, table) = scene();
        let img = IdImage { ids: &ids, width_px: W, height_px: H };
        let qs = profiles(&["electronics", "small items", "general clutter", "unicorn"]);
        let cfg = DetectorConfig::default();
        let (s1, a) = render_masks(&cfg, img, &table, &qs, 17).unwrap();
        let mut g = MaskGenerator::new(cfg.clone()).unwrap();
        let (_, other_frame) = g.generate(img, &table, &qs, 18).unwrap();
        let (s2, b) = g.generate(img, &table, &qs, 17).unwrap();
        assert_eq!((s1, &a), (s2, &b));
        assert_ne!(a, other_frame);
        let other_seed = DetectorConfig { seed: 2, ..cfg };
        assert_ne!(render_masks(&other_seed, img, &table, &qs, 17).unwrap().1, a);
        // A query's mask does not depend on its position in the set or on the other queries.
        let (_, alone) = render_masks(&DetectorConfig::default(), img, &table, &qs[1..2], 17).unwrap();
        let px = s1.pixels();
        assert_eq!(&a[px..2 * px], &alone[..]);
    }

    #[test]
    fn mask_sizes_follow_downscale() {
        let (ids, table) = scene();
        let img = IdImage { ids: &ids, width_px: W, height_px: H };
        let qs = profiles(&["trash", "dishes"]);
        for (f, w, h) in [(1, 160, 120), (2, 80, 60), (3, 53, 40), (16, 10, 7)] {
            let cfg = DetectorConfig { downscale: f, ..DetectorConfig::default() };
            let (size, out) = render_masks(&cfg, img, &table, &qs, 1).unwrap();
            assert_eq!((size.width_px, size.height_px), (w, h), "downscale {f}");
            assert_eq!(out.len(), w as usize * h as usize * 2);
        }
        let cfg = DetectorConfig { downscale: 2, segment_downscale: 3, ..DetectorConfig::default() };
        let (size, out) = render_masks(&cfg, img, &table, &qs, 1).unwrap();
        assert_eq!((size.width_px, size.height_px, out.len()), (80, 60, 80 * 60 * 2));
        assert_eq!(mask_size(640, 480, 2), MaskSize { width_px: 320, height_px: 240 });
        assert_eq!(mask_size(3, 3, 8), MaskSize { width_px: 1, height_px: 1 });
        let mut g = MaskGenerator::new(DetectorConfig::default()).unwrap();
        assert!(matches!(
            g.generate_into(img, &table, &qs, 1, &mut [0u8; 10]),
            Err(MaskError::OutputSize { want: 9600, .. })
        ));
        let short = IdImage { ids: &ids[..10], width_px: W, height_px: H };
        assert!(matches!(g.generate(short, &table, &qs, 1), Err(MaskError::IdImageSize { .. })));
        let empty = IdImage { ids: &[], width_px: 0, height_px: 0 };
        assert!(matches!(g.generate(empty, &table, &qs, 1), Err(MaskError::IdImageSize { .. })));
        assert!(MaskGenerator::new(DetectorConfig { downscale: 0, ..DetectorConfig::default() }).is_err());
    }

    #[test]
    fn recall_below_one_and_realistic_true_likelihoods() {
        let (ids, table) = scene();
        let img = IdImage { ids: &ids, width_px: W, height_px: H };
        let qs = profiles(&["electronics"]);
        let mut g = MaskGenerator::new(quiet()).unwrap();
        let frames = 400;
        let (mut found, mut partial, mut bled, mut medians) = (0, 0, 0, Vec::new());
        for frame in 0..frames {
            let (_, m) = g.generate(img, &table, &qs, frame).unwrap();
            let v = values_of(&g, &m, 3);
            let lit = v.iter().filter(|x| **x > 0.5).count();
            if v.iter().any(|x| *x > 0.3) {
                found += 1;
                medians.push(median(v.iter().copied().filter(|x| *x > 0.3).collect()));
                if (lit as f64) < 0.7 * v.len() as f64 {
                    partial += 1;
                }
                // Bleeding: the desk/wall right next to the laptop lights up.
                if values_of(&g, &m, 2).iter().chain(values_of(&g, &m, 1).iter()).any(|x| *x > 0.3) {
                    bled += 1;
                }
            }
            // The mug is not electronics.
            assert!(values_of(&g, &m, 5).iter().all(|x| *x < 0.25), "frame {frame}");
        }
        let recall = found as f64 / frames as f64;
        assert!((0.6..0.97).contains(&recall), "recall {recall}");
        assert!(partial > found / 10 && partial < found / 2, "partial {partial} of {found}");
        assert!(bled > found / 3, "bled {bled} of {found}");
        let typical = medians.iter().filter(|m| (0.6..=0.97).contains(*m)).count();
        assert!(typical as f64 > 0.85 * medians.len() as f64, "{typical} of {}", medians.len());
        let spread = medians.iter().copied().fold(f64::MIN, f64::max)
            - medians.iter().copied().fold(f64::MAX, f64::min);
        assert!(spread > 0.15, "likelihoods vary between frames ({spread})");
    }

    #[test]
    fn keyboard_poster_and_monitor_fool_electronics() {
        let (ids, table) = scene();
        let img = IdImage { ids: &ids, width_px: W, height_px: H };
        let qs = profiles(&["electronics", "dishes"]);
        let mut g = MaskGenerator::new(quiet()).unwrap();
        let frames = 300;
        let (mut poster_hits, mut monitor_hits, mut monitor_above) = (0, 0, 0);
        let mut poster_cover = Vec::new();
        for frame in 0..frames {
            let (size, m) = g.generate(img, &table, &qs, frame).unwrap();
            let (e, d) = m.split_at(size.pixels());
            let poster = values_of(&g, e, 4);
            let lit = poster.iter().filter(|x| **x > 0.5).count();
            if lit > 0 {
                poster_hits += 1;
                poster_cover.push(lit as f64 / poster.len() as f64);
            }
            let monitor = values_of(&g, e, 6);
            if monitor.iter().any(|x| *x > 0.3) {
                monitor_hits += 1;
                if median(monitor.iter().copied().filter(|x| *x > 0.3).collect()) > 0.5 {
                    monitor_above += 1;
                }
            }
            // A keyboard picture is not a dish.
            assert!(values_of(&g, d, 4).iter().all(|x| *x < 0.25));
        }
        assert!(poster_hits > frames / 5 && poster_hits < frames * 9 / 10, "poster {poster_hits}");
        // Only the picture part of the poster fires.
        assert!(median(poster_cover) < 0.75);
        assert!(monitor_hits > frames / 4 && monitor_hits < frames * 3 / 4, "monitor {monitor_hits}");
        assert!(monitor_above as f64 > 0.6 * monitor_hits as f64, "{monitor_above} of {monitor_hits}");
    }

    #[test]
    fn unknown_query_is_background_and_noise_only() {
        let (ids, table) = scene();
        let img = IdImage { ids: &ids, width_px: W, height_px: H };
        let qs = profiles(&["unicorn"]);
        let (_, m) = render_masks(&quiet(), img, &table, &qs, 5).unwrap();
        assert!(m.iter().all(|v| *v <= to_u8(0.2)), "max {:?}", m.iter().max());
        let mut g = MaskGenerator::new(DetectorConfig::default()).unwrap();
        let (mut above, mut total, mut frames_with_blobs) = (0usize, 0usize, 0);
        for frame in 0..100 {
            let (_, m) = g.generate(img, &table, &qs, frame).unwrap();
            let n = m.iter().filter(|v| **v > 127).count();
            above += n;
            total += m.len();
            frames_with_blobs += usize::from(n > 0);
        }
        let frac = above as f64 / total as f64;
        assert!(frac < 0.02, "{frac}");
        assert!(frames_with_blobs > 20, "some blobs cross the threshold ({frames_with_blobs})");
    }

    #[test]
    fn background_mostly_low_for_paper_queries() {
        let (ids, table) = scene();
        let img = IdImage { ids: &ids, width_px: W, height_px: H };
        let qs = profiles(&["small items", "electronics", "trash", "clothing", "dishes", "general clutter"]);
        let mut g = MaskGenerator::new(DetectorConfig::default()).unwrap();
        let (mut high, mut total) = (0, 0);
        for frame in 0..50 {
            let (size, m) = g.generate(img, &table, &qs, frame).unwrap();
            for mask in m.chunks_exact(size.pixels()) {
                let wall = values_of(&g, mask, 1);
                high += wall.iter().filter(|v| **v > 0.5).count();
                total += wall.len();
                assert!(median(wall) < 0.15);
            }
        }
        // Blobs and bleeding reach the wall now and then, but rarely.
        let frac = high as f64 / total as f64;
        assert!(frac > 0.0 && frac < 0.03, "{frac}");
    }

    /// A detector that finds every laptop whole, with nothing else in its masks.
    fn exact() -> DetectorConfig {
        DetectorConfig {
            downscale: 1,
            noise_blobs: 0.0,
            spurious_rate: 0.0,
            partial_prob: 0.0,
            bleed_px: 0,
            pixel_jitter: 0.0,
            background_max: 0.0,
            per_object_variation: 0.0,
            recall: crate::detector::RecallConfig {
                small_thing: 1.0,
                large_thing: 1.0,
                ..Default::default()
            },
            ..DetectorConfig::default()
        }
    }

    /// Lit pixels (> 0.3) around the laptop of [`scene`] (box 60..100 × 60..82, 880 pixels,
    /// perimeter 124), at full resolution.
    fn laptop_area(m: &[u8]) -> f64 {
        (54..88)
            .flat_map(|y| (54..106).map(move |x| m[y * W as usize + x]))
            .filter(|v| *v > to_u8(0.3))
            .count() as f64
    }

    #[test]
    fn edge_error_changes_mask_area_by_about_perimeter_times_pixels() {
        let (ids, table) = scene();
        let img = IdImage { ids: &ids, width_px: W, height_px: H };
        let qs = profiles(&["laptop"]);
        let (area, perimeter) = (880.0, 124.0);
        // Off (the default): every detection covers exactly the laptop.
        let mut g = MaskGenerator::new(exact()).unwrap();
        for frame in 0..40 {
            let (_, m) = g.generate(img, &table, &qs, frame).unwrap();
            let a = laptop_area(&m);
            assert!(a == 0.0 || a == area, "frame {frame}: {a}");
        }
        for (shrink_prob, sign, lo, hi) in [(0.0, 1.0, 1.8, 2.4), (1.0, -1.0, 1.6, 2.1)] {
            let cfg = DetectorConfig { mask_edge_px: 4, mask_edge_shrink_prob: shrink_prob, ..exact() };
            let mut g = MaskGenerator::new(cfg).unwrap();
            let mut px = Vec::new();
            for frame in 0..300 {
                let (_, m) = g.generate(img, &table, &qs, frame).unwrap();
                let a = laptop_area(&m);
                if a > 0.0 {
                    px.push(sign * (a - area) / perimeter);
                }
            }
            assert!(px.len() > 200, "{} detections", px.len());
            // Whole pixels 0..=4, uniformly: about 2 on average, both ends reached (corners add
            // a little to growth and take a little from shrinkage).
            let mean = px.iter().sum::<f64>() / px.len() as f64;
            assert!((lo..hi).contains(&mean), "shrink {shrink_prob}: {mean} px");
            let (min, max) = px.iter().fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(*v), b.max(*v)));
            assert!(min.abs() < 1e-9 && max > 3.4 && max < 4.4, "{min}..{max}");
        }
        // At downscale 2 the same error is half as many (mask) pixels.
        let cfg = DetectorConfig { mask_edge_px: 4, mask_edge_shrink_prob: 0.0, downscale: 2, ..exact() };
        let (size, m) = render_masks(&cfg, img, &table, &qs, 3).unwrap();
        let (mw, m) = (size.width_px as usize, &m);
        let lit =
            (27..44).flat_map(|y| (27..53).map(move |x| m[y * mw + x])).filter(|v| *v > to_u8(0.3)).count();
        assert!((220..=220 + 62 * 2 + 8).contains(&lit), "{lit}");
    }

    /// A mug (2) touching a book (3), a phone (4) apart, all on a big table (5), on a wall (1).
    fn pair_scene() -> (Vec<u16>, ObjectTable) {
        let mut ids = vec![1u16; (W * H) as usize];
        for (id, [x0, y0, x1, y1]) in
            [(5, [0, 60, 160, 120]), (2, [40, 40, 60, 60]), (3, [60, 40, 90, 60]), (4, [120, 40, 132, 48])]
        {
            for y in y0..y1 {
                for x in x0..x1 {
                    ids[(y * W + x) as usize] = id;
                }
            }
        }
        let table = ObjectTable {
            objects: vec![
                obj(1, "wall-1", Wall, None),
                obj(2, "mug-1", Mug, None),
                obj(3, "book-1", Book, None),
                obj(4, "phone-1", Phone, None),
                obj(5, "table-1", Table, None),
            ],
        };
        (ids, table)
    }

    #[test]
    fn merged_detections_spill_onto_one_adjacent_object() {
        let (ids, table) = pair_scene();
        let img = IdImage { ids: &ids, width_px: W, height_px: H };
        let qs = profiles(&["mug"]);
        for (merge_prob, lo, hi) in [(0.0, 0.0, 0.0), (0.3, 0.15, 0.45), (1.0, 1.0, 1.0)] {
            let mut g = MaskGenerator::new(DetectorConfig { merge_prob, ..exact() }).unwrap();
            let (mut found, mut merged) = (0, 0);
            for frame in 0..200 {
                let (_, m) = g.generate(img, &table, &qs, frame).unwrap();
                let lit = |id: u16| values_of(&g, &m, id).iter().filter(|v| **v > 0.3).count();
                if lit(2) == 0 {
                    continue;
                }
                found += 1;
                let book = lit(3);
                assert!(book == 0 || book == 600, "the whole book or none: {book}");
                merged += usize::from(book > 0);
                // Not the phone (not adjacent), nor the table (much bigger), nor the wall.
                assert_eq!((lit(4), lit(5), lit(1)), (0, 0, 0), "frame {frame}");
            }
            let frac = merged as f64 / found as f64;
            assert!(found > 150 && (lo..=hi).contains(&frac), "merge {merge_prob}: {merged} of {found}");
        }
    }

    #[test]
    fn masks_made_at_reduced_resolution_have_soft_blocky_edges() {
        let (ids, table) = scene();
        let img = IdImage { ids: &ids, width_px: W, height_px: H };
        let qs = profiles(&["laptop"]);
        let transition = |segment_downscale: u32| {
            let cfg = DetectorConfig { segment_downscale, ..exact() };
            let mut g = MaskGenerator::new(cfg).unwrap();
            let (size, m) = g.generate(img, &table, &qs, 2).unwrap();
            assert_eq!((size.width_px, size.height_px), (W, H));
            assert_eq!(g.mask_ids(), &ids[..], "statistics see the output pixels");
            let row = &m[71 * W as usize..72 * W as usize];
            let peak = f64::from(*row.iter().max().unwrap());
            let soft = row.iter().filter(|v| (0.1 * peak..0.85 * peak).contains(&f64::from(**v))).count();
            (soft, laptop_area(&m) / 880.0)
        };
        let (sharp, full) = transition(1);
        assert_eq!((sharp, full), (0, 1.0));
        let (soft, cover) = transition(4);
        assert!(soft >= 4, "{soft} soft pixels across the two edges");
        assert!((0.85..1.15).contains(&cover), "{cover}");
    }

    #[test]
    fn chamfer_distances() {
        // A single seed in the middle of a 5x5 patch.
        let mut d = vec![FAR; 25];
        d[12] = 0;
        chamfer(&mut d, 5, 5);
        assert_eq!(d[12], 0);
        assert_eq!((d[13], d[18], d[14], d[24]), (3, 4, 6, 8));
    }

    /// Prints the time of 6 queries on a 640×480 frame (run with `--ignored --nocapture`).
    #[test]
    #[ignore]
    fn timing_640x480_six_queries() {
        let (w, h) = (640u32, 480u32);
        let mut ids = vec![1u16; (w * h) as usize];
        let mut objects = vec![obj(1, "wall", Wall, None)];
        let classes = [Laptop, Mug, Phone, Poster, Monitor, Bin, Jacket, Paper, Shelf, Book];
        for k in 0..40u16 {
            let id = k + 2;
            let class = classes[usize::from(k) % classes.len()];
            let depicts = (class == Poster).then_some(Keyboard);
            objects.push(obj(id, &format!("o{id}"), class, depicts));
            let (x0, y0) = (u32::from(k % 8) * 80 + 5, u32::from(k / 8) * 96 + 5);
            for y in y0..y0 + 40 {
                for x in x0..x0 + 50 {
                    ids[(y * w + x) as usize] = id;
                }
            }
        }
        let table = ObjectTable { objects };
        let img = IdImage { ids: &ids, width_px: w, height_px: h };
        let qs = profiles(&["small items", "electronics", "trash", "clothing", "dishes", "general clutter"]);
        for downscale in [1, 2] {
            let mut g =
                MaskGenerator::new(DetectorConfig { downscale, ..DetectorConfig::default() }).unwrap();
            let size = g.mask_size(w, h);
            let mut out = vec![0u8; size.pixels() * qs.len()];
            let n = 50;
            let t = std::time::Instant::now();
            for frame in 0..n {
                g.generate_into(img, &table, &qs, frame, &mut out).unwrap();
            }
            println!("downscale {downscale}: {:.2} ms per frame", t.elapsed().as_secs_f64() * 1e3 / n as f64);
        }
    }
}
