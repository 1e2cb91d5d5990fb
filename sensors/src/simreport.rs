//! Pictures and statistics of the simulation as a whole — the synthetic world *and* the
//! simulated detector on it — for people: snapshot PNGs (colour, depth, ids and one mask per
//! query) and, per environment and run, what the detector flags on static scenery versus on
//! the changes (the raw material of the paper's Table 1).

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::classes::{ChangeKind, ObjectClass, ObjectTable};
use crate::detector::DetectorConfig;
use crate::detector::masks::{IdImage, MaskGenerator};
use crate::detector::queries::{PaperQuery, QueryProfile};
use crate::source::SourceError;
use crate::world::snapshot::{write_png, write_snapshot};
use crate::world::stats::{RunStats, run_stats_with};
use crate::world::{World, WorldConfig, WorldError};

/// Errors of the report functions.
#[derive(Debug, thiserror::Error)]
pub enum SimReportError {
    /// World set-up, rendering or file writing failed.
    #[error(transparent)]
    World(#[from] WorldError),
    /// Bad world configuration.
    #[error(transparent)]
    Source(#[from] SourceError),
    /// The detector could not produce masks.
    #[error("simulated detector: {0}")]
    Detector(String),
}

/// The paper's six queries as detector profiles.
pub fn paper_queries() -> Vec<QueryProfile> {
    PaperQuery::ALL.iter().map(|q| QueryProfile::paper(*q)).collect()
}

fn slug(text: &str) -> String {
    text.chars().map(|c| if c.is_ascii_alphanumeric() { c } else { '-' }).collect()
}

fn render_ids(world: &World, frame: u64) -> Result<Vec<u16>, SimReportError> {
    let l = world.layout();
    let mut color = vec![0u8; l.color_len()];
    let mut depth = vec![0u8; l.depth_len()];
    let mut ids = vec![0u16; l.width_px as usize * l.height_px as usize];
    world.render(frame, &mut color, &mut depth, &mut ids)?;
    Ok(ids)
}

/// Writes colour, depth, id PNGs of one frame plus one heat-map PNG per paper query of the
/// simulated detector's masks (black = 0, red→yellow above the 0.5 threshold, blue below).
pub fn write_snapshot_with_masks(
    cfg: &WorldConfig,
    frame: u64,
    out_dir: &Path,
    detector: &DetectorConfig,
) -> Result<Vec<PathBuf>, SimReportError> {
    let mut written = write_snapshot(cfg, frame, out_dir)?;
    let world = World::new(cfg)?;
    let ids = render_ids(&world, frame)?;
    let l = world.layout();
    let queries = paper_queries();
    let mut gen_ =
        MaskGenerator::new(detector.clone()).map_err(|e| SimReportError::Detector(e.to_string()))?;
    let image = IdImage { ids: &ids, width_px: l.width_px, height_px: l.height_px };
    let (size, masks) = gen_
        .generate(image, world.objects(), &queries, frame)
        .map_err(|e| SimReportError::Detector(e.to_string()))?;
    let n = size.pixels();
    for (q, mask) in queries.iter().zip(masks.chunks_exact(n.max(1))) {
        let rgb: Vec<u8> = mask.iter().flat_map(|&b| heat(b)).collect();
        let path = out_dir.join(format!("{}-{}-{frame:05}-mask-{}.png", cfg.env, cfg.run, slug(&q.text)));
        write_png(&path, size.width_px, size.height_px, &rgb)?;
        written.push(path);
    }
    Ok(written)
}

/// Heat-map colour of a likelihood byte.
fn heat(b: u8) -> [u8; 3] {
    if b == 0 {
        [0, 0, 0]
    } else if b <= 127 {
        [0, 0, 60 + b]
    } else {
        let t = b - 128;
        [255, t.saturating_mul(2), 0]
    }
}

/// Pixels one query's masks flag (likelihood > 0.5), by what lies underneath.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct QueryPixels {
    /// Query text.
    pub query: String,
    /// On objects added since the baseline (the changes to find).
    pub changed_px: u64,
    /// On static scenery: structure, furniture, unchanged/moved things.
    pub static_px: u64,
    /// On posters (their pictures fool the detector).
    pub poster_px: u64,
    /// On people.
    pub person_px: u64,
    /// Where nothing was hit (noise blobs in the void).
    pub background_px: u64,
}

/// The statistics of one run: the world's counts and the detector's flagged pixels.
#[derive(Debug, Clone, Serialize)]
pub struct RunReport {
    /// Objects, changes, posters and per-class pixels.
    pub world: RunStats,
    /// Per paper query.
    pub queries: Vec<QueryPixels>,
}

fn bucket(table: &ObjectTable, id: u16) -> usize {
    match table.get(id) {
        None => 4,
        Some(o) if o.class == ObjectClass::Poster => 2,
        Some(o) if o.class == ObjectClass::Person || o.change == ChangeKind::Transient => 3,
        Some(o) if o.change == ChangeKind::Added => 0,
        Some(_) => 1,
    }
}

/// Samples every `frame_step`-th frame of one lap of `cfg` and counts what the simulated
/// detector flags per paper query.
pub fn run_report(
    cfg: &WorldConfig,
    frame_step: u64,
    detector: &DetectorConfig,
) -> Result<RunReport, SimReportError> {
    let world_stats = run_stats_with(cfg, frame_step)?;
    let world = World::new(cfg)?;
    let l = world.layout();
    let queries = paper_queries();
    let mut counts: Vec<[u64; 5]> = vec![[0; 5]; queries.len()];
    let mut gen_ =
        MaskGenerator::new(detector.clone()).map_err(|e| SimReportError::Detector(e.to_string()))?;
    let step = frame_step.max(1);
    let mut frame = 0;
    while frame < world.frames() {
        let ids = render_ids(&world, frame)?;
        let image = IdImage { ids: &ids, width_px: l.width_px, height_px: l.height_px };
        let (size, masks) = gen_
            .generate(image, world.objects(), &queries, frame)
            .map_err(|e| SimReportError::Detector(e.to_string()))?;
        let under = gen_.mask_ids();
        for (q, mask) in masks.chunks_exact(size.pixels().max(1)).enumerate() {
            for (b, id) in mask.iter().zip(under) {
                if *b > 127 {
                    counts[q][bucket(world.objects(), *id)] += 1;
                }
            }
        }
        frame += step;
    }
    let queries = queries
        .iter()
        .zip(counts)
        .map(|(q, c)| QueryPixels {
            query: q.text.clone(),
            changed_px: c[0],
            static_px: c[1],
            poster_px: c[2],
            person_px: c[3],
            background_px: c[4],
        })
        .collect();
    Ok(RunReport { world: world_stats, queries })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::{Environment, RunSpec};

    #[test]
    fn presentation_posters_fool_the_detector_and_changes_are_flagged() {
        let cfg = WorldConfig {
            env: Environment::Presentation,
            run: RunSpec::Change(1),
            width_px: 160,
            height_px: 120,
            ..WorldConfig::default()
        };
        let r = run_report(&cfg, 60, &DetectorConfig::default()).unwrap();
        let poster: u64 = r.queries.iter().map(|q| q.poster_px).sum();
        let changed: u64 = r.queries.iter().map(|q| q.changed_px).sum();
        assert!(poster > 0, "{:?}", r.queries);
        assert!(changed > 0, "{:?}", r.queries);
        assert!(r.world.added >= 3);
        let dir = std::env::temp_dir().join(format!("vigil-simreport-{}", std::process::id()));
        let files = write_snapshot_with_masks(&cfg, 30, &dir, &DetectorConfig::default()).unwrap();
        assert_eq!(files.len(), 3 + 6);
        assert!(files.iter().all(|f| f.is_file()));
        let _ = std::fs::remove_dir_all(dir);
    }
}
