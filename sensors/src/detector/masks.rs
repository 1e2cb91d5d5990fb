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

mod raster;

use raster::{STEP, upsample};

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

/// Mean and spread of a spurious hit's likelihood (mostly below the threshold).
const SPURIOUS_MEAN: f64 = 0.42;
const SPURIOUS_SPREAD: f64 = 0.08;
/// How much lower a borderline target (affinity < 1) scores, per unit of missing affinity.
const TARGET_AFFINITY_PENALTY: f64 = 0.25;
/// The same for false positives.
const FP_STRENGTH_PENALTY: f64 = 0.15;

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
mod tests;
