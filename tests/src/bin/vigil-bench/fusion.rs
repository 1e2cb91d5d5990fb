//! `vigil-bench fusion`: the per-keyframe cost of Vigil's fusion (back-projection, voxel maps,
//! incremental DBSCAN) as the maps grow, side by side in the same run with the batch pipeline
//! it replaces — Open3D `voxel_down_sample` + `cluster_dbscan` recomputed on the accumulated
//! cloud — and the agreement of the two clusterings on the final map.
//!
//! Workload ([`scene`], [`masks`]): a 640×480 camera walking down a long warehouse aisle, a
//! keyframe every 5.5 cm, four queries with full-resolution likelihood masks from a simulated
//! detector (misses, partial masks, silhouette bleed, false-positive blobs). "Map size" is the
//! number of voxels summed over the four queries' maps.
//!
//! (a) Ours: per keyframe, `FusionStage::on_keyframe` + `on_detection` (join, back-projection
//! and `VoxelMap::add_keyframe` of all four masks, keyframe store) — the agent's own path —
//! timed with `Instant` (and, beside it, on the thread's CPU clock, which leaves out the
//! slices other processes take on a shared machine). Medians over the whole run and over windows of the 15 keyframes whose
//! map size (before the update) is nearest each checkpoint (10k, 50k, 100k, 200k voxels).
//! (b) Open3D, when the map first reaches each checkpoint: the accumulated raw cloud of each
//! query (the prefix of a file this process appends to) is downsampled and clustered by
//! `tests/interop/open3d_fusion.py`; the sum over the queries is the batch cost of one update.
//! (c) Agreement: Open3D clusters exactly our final clustering positions (voxel cell centres)
//! with our eps / min_points; adjusted Rand index against our labels, per query.
//!
//! Without Python or Open3D the figures of (a) are still printed, with `"open3d": null` and
//! `"open3d_error"`; `--require-reference` makes that an error.

mod ari;
mod feed;
mod masks;
mod reference;
mod report;
mod scene;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use agent::fusion::FusionConfig;
use agent::fusion::{BackprojectConfig, FusionStage};
use anyhow::{Context, Result, anyhow};
use clap::Args;
use ipc_types::{DetectionHeader, QuerySet};

use crate::host::Host;
use reference::{AgreementFile, Manifest, ManifestCheckpoint, RawWriters, WorkDir};
use scene::{HEIGHT_PX, QUERIES, Scene, WIDTH_PX};

/// Arguments of `vigil-bench fusion`.
#[derive(Debug, Clone, Args)]
pub struct FusionArgs {
    /// Output and the Open3D reference.
    #[command(flatten)]
    pub out: crate::pyref::ReferenceArgs,
    /// Aisle length, metres (the map grows with it; the default passes 200k voxels).
    #[arg(long, default_value_t = 20.0)]
    pub aisle_length_m: f64,
    /// Distance between keyframes along the aisle, metres.
    #[arg(long, default_value_t = 0.055)]
    pub keyframe_spacing_m: f64,
    /// Timed repetitions of each Open3D step (the fastest counts).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    pub reference_repeats: u32,
    /// Give up on the Open3D script after this long, seconds.
    #[arg(long, default_value_t = 600)]
    pub reference_timeout_s: u64,
    /// Folder for the work files (raw clouds: a few hundred MB) [default: the temp dir].
    #[arg(long)]
    pub work_dir: Option<PathBuf>,
    /// Keep the work files.
    #[arg(long)]
    pub keep_files: bool,
}

/// Checkpoints: map sizes (voxels summed over the queries).
pub const CHECKPOINTS: [usize; 4] = [10_000, 50_000, 100_000, 200_000];
/// Keyframes per checkpoint window.
pub const WINDOW: usize = 15;
/// The memory budget: large enough that nothing is evicted (the bench measures growth).
const MAX_BYTES: u64 = 4 << 30;
/// Scene seed.
const SEED: u64 = 20_240_601;
const STREAM_ID: u64 = 7;

/// One fused keyframe.
#[derive(Debug, Clone, Copy)]
pub struct Sample {
    /// `on_keyframe` + `on_detection`, wall clock, nanoseconds.
    pub update_ns: u64,
    /// The same on this thread's CPU clock (excludes time the thread was preempted: on a
    /// shared machine the wall figure includes other processes' slices).
    pub update_cpu_ns: u64,
    /// Back-projection alone of the same four masks (a second, untimed-path pass), ns.
    pub backproject_ns: u64,
    /// Map size before the update.
    pub voxels_before: usize,
    /// Map size after it.
    pub voxels_after: usize,
    /// Points back-projected.
    pub points: usize,
}

/// A checkpoint reached.
#[derive(Debug, Clone)]
pub struct Reached {
    /// Target map size.
    pub target: usize,
    /// Keyframe after which the map first held at least `target` voxels.
    pub keyframe: usize,
    /// Map size then.
    pub voxels: usize,
    /// Raw points accumulated then, per query.
    pub points: Vec<u64>,
}

/// Everything measured, handed to the report.
pub struct Measured {
    /// Per keyframe.
    pub samples: Vec<Sample>,
    /// Checkpoints reached, in order.
    pub reached: Vec<Reached>,
    /// Mean share of the image above threshold, per query, percent.
    pub coverage_pct: Vec<f64>,
    /// Final map: voxels, clusters, hypotheses per query.
    pub final_voxels: Vec<usize>,
    /// Live clusters per query.
    pub final_clusters: Vec<usize>,
    /// Clusters passing the hypothesis filter, all queries.
    pub hypotheses: usize,
    /// Voxels evicted or refused at the bound (must be 0).
    pub evicted: u64,
    /// Our labels of the final positions, per query (−1 = noise).
    pub our_labels: Vec<Vec<i64>>,
    /// Rendering + simulated detection, seconds (not timed work).
    pub world_s: f64,
    /// Whole fusion loop, seconds.
    pub loop_s: f64,
    /// The configuration fused with.
    pub config: FusionConfig,
    /// Scene size.
    pub scene_boxes: usize,
    /// Aisle length.
    pub aisle_length_m: f64,
}

/// CPU time of the whole process (every fusion thread), nanoseconds (0 if the clock cannot
/// be read).
fn process_cpu_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes one timespec through the valid, exclusive pointer.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    if rc != 0 {
        return 0;
    }
    (ts.tv_sec as u64) * 1_000_000_000 + ts.tv_nsec as u64
}

fn map_voxels(stage: &FusionStage) -> usize {
    QUERIES.iter().filter_map(|q| stage.map(q)).map(|m| m.len()).sum()
}

/// Runs `vigil-bench fusion`.
pub fn run(args: &FusionArgs) -> Result<()> {
    let host = Host::detect();
    if host.profile == "debug" {
        eprintln!("fusion: warning: a debug build; figures are not meaningful (cargo build --release)");
    }
    let parent = args.work_dir.clone().unwrap_or_else(std::env::temp_dir);
    let work = WorkDir::create(&parent, args.keep_files)?;
    let (measured, agreement) = fuse(args, &work)?;

    let reference = if args.out.no_reference {
        Err(anyhow!("skipped (--no-reference)"))
    } else {
        eprintln!(
            "fusion: running the Open3D reference ({} {})",
            reference::python(),
            reference::script().display()
        );
        let t = Instant::now();
        let r = reference::run_script(&work.path, Duration::from_secs(args.reference_timeout_s)).and_then(
            |out| {
                let aris = agreement
                    .iter()
                    .zip(&measured.our_labels)
                    .map(|(a, ours)| {
                        let theirs = reference::read_labels(&work.path.join(&a.labels_out), a.count)?;
                        ari::adjusted_rand_index(ours, &theirs).context("label counts differ")
                    })
                    .collect::<Result<Vec<f64>>>()?;
                Ok((out, aris))
            },
        );
        eprintln!("fusion: reference done in {:.1} s", t.elapsed().as_secs_f64());
        r
    };
    if let Err(e) = &reference {
        eprintln!("fusion: no Open3D reference: {e:#}");
    }
    let missing = reference.is_err();
    report::print(args.out.json, host, &measured, reference)?;
    if missing && args.out.require_reference {
        anyhow::bail!("the Open3D reference is required (--require-reference) and could not be run");
    }
    Ok(())
}

/// The fusion loop: simulates each keyframe, fuses it (timed), appends the raw cloud and
/// notes the checkpoints; then writes the final positions and the manifest.
fn fuse(args: &FusionArgs, work: &WorkDir) -> Result<(Measured, Vec<AgreementFile>)> {
    let scene = Scene::aisle(args.aisle_length_m, SEED);
    let poses = scene.camera_path(args.keyframe_spacing_m);
    let config = FusionConfig { max_bytes: MAX_BYTES, ..FusionConfig::default() };
    let queries = QuerySet::new(1, &QUERIES).context("building the query set")?;
    let mut stage = FusionStage::new(config.clone());
    stage.set_queries(&queries);
    let bp = BackprojectConfig {
        likelihood_threshold: config.likelihood_threshold,
        min_depth_m: config.min_depth_m,
        max_depth_m: config.max_depth_m,
    };
    eprintln!(
        "fusion: aisle {:.0} m, {} boxes, {} keyframes at {}×{}, {} queries, masks at full resolution",
        scene.length_m,
        scene.boxes.len(),
        poses.len(),
        WIDTH_PX,
        HEIGHT_PX,
        QUERIES.len()
    );
    let mut feed = feed::Feed::new(&scene, bp, RawWriters::create(&work.path, &QUERIES)?, SEED);
    let mut samples = Vec::with_capacity(poses.len());
    let mut reached: Vec<Reached> = Vec::new();
    let mut coverage = vec![0u64; QUERIES.len()];
    let mut raw_points = vec![0u64; QUERIES.len()];
    let started = Instant::now();
    for (k, pose) in poses.iter().enumerate() {
        let frame = feed.simulate(k, pose);
        for (c, f) in coverage.iter_mut().zip(&frame.coverage_px) {
            *c += f;
        }
        let copy = frame.geometry.clone();
        let header = DetectionHeader {
            frame_id: k as u64 + 1,
            stream_id: STREAM_ID,
            query_set_version: queries.version,
            mask_width_px: WIDTH_PX,
            mask_height_px: HEIGHT_PX,
            mask_count: QUERIES.len() as u32,
            ..DetectionHeader::default()
        };
        let voxels_before = map_voxels(&stage);
        let keyframe = std::sync::Arc::new(frame.geometry);

        let cpu0 = process_cpu_ns();
        let t0 = Instant::now();
        stage.on_keyframe(STREAM_ID, header.frame_id, keyframe, t0);
        let fused = stage.on_detection(&header, &frame.masks, &queries, t0);
        let update_ns = t0.elapsed().as_nanos() as u64;
        let update_cpu_ns = process_cpu_ns().saturating_sub(cpu0);

        let points = fused.map_err(|e| anyhow!("keyframe {k}: detection refused ({})", e.name()))?;
        let voxels = map_voxels(&stage);
        // The raw cloud is needed up to the last checkpoint.
        let (backproject_ns, appended) =
            feed.append_raw(&copy, &frame.masks, reached.len() < CHECKPOINTS.len())?;
        for (r, a) in raw_points.iter_mut().zip(&appended) {
            *r += a;
        }
        samples.push(Sample {
            update_ns,
            update_cpu_ns,
            backproject_ns,
            voxels_before,
            voxels_after: voxels,
            points,
        });
        for &target in &CHECKPOINTS[reached.len()..] {
            if voxels >= target {
                reached.push(Reached { target, keyframe: k, voxels, points: raw_points.clone() });
                eprintln!(
                    "fusion: map reached {target} voxels at keyframe {k} ({voxels} voxels, {} raw points)",
                    raw_points.iter().sum::<u64>()
                );
            }
        }
        if k % 100 == 0 {
            eprintln!(
                "fusion: keyframe {k}/{}: {voxels} voxels, update {:.2} ms",
                poses.len(),
                update_ns as f64 / 1e6
            );
        }
    }
    let loop_s = started.elapsed().as_secs_f64();
    let world_s = feed.world_s;
    let raw_entries = feed.finish()?;

    // Final map: positions and our labels, per query.
    let mut agreement = Vec::new();
    let mut our_labels = Vec::new();
    let (mut final_voxels, mut final_clusters) = (Vec::new(), Vec::new());
    for (i, q) in QUERIES.iter().enumerate() {
        let map = stage.map(q).with_context(|| format!("no map for query {q}"))?;
        let pts = map.clustered_points();
        let positions: Vec<[f64; 3]> = pts.iter().map(|p| p.0).collect();
        our_labels.push(pts.iter().map(|p| p.1.map_or(-1, |l| l as i64)).collect::<Vec<i64>>());
        let file = format!("final_q{i}.f64");
        reference::write_positions(&work.path.join(&file), &positions)?;
        agreement.push(AgreementFile {
            query: (*q).to_owned(),
            file,
            dtype: "<f8",
            count: positions.len(),
            labels_out: format!("open3d_labels_q{i}.i32"),
        });
        final_voxels.push(map.len());
        final_clusters.push(map.summaries().len());
    }
    let evicted = QUERIES
        .iter()
        .filter_map(|q| stage.map(q))
        .map(|m| m.counters.evicted_noise + m.counters.evicted_with_cluster + m.counters.refused)
        .sum::<u64>();
    if evicted > 0 {
        eprintln!(
            "fusion: warning: {evicted} voxels evicted or refused at the memory bound; raise MAX_BYTES"
        );
    }
    let manifest = Manifest {
        version: 1,
        voxel_m: config.voxel_m,
        eps_m: config.dbscan_eps_m,
        min_points: config.dbscan_min_points,
        repeats: args.reference_repeats,
        raw: raw_entries,
        checkpoints: reached
            .iter()
            .map(|r| ManifestCheckpoint { map_voxels_target: r.target, points: r.points.clone() })
            .collect(),
        agreement: agreement.clone(),
    };
    let text = serde_json::to_string_pretty(&manifest).context("encoding the manifest")?;
    std::fs::write(work.path.join("manifest.json"), text).context("writing the manifest")?;
    let frames = poses.len().max(1) as f64;
    let n_px = (WIDTH_PX * HEIGHT_PX) as usize;
    let measured = Measured {
        coverage_pct: coverage.iter().map(|&c| 100.0 * c as f64 / (frames * n_px as f64)).collect(),
        samples,
        reached,
        final_voxels,
        final_clusters,
        hypotheses: stage.hypotheses().len(),
        evicted,
        our_labels,
        world_s,
        loop_s,
        config,
        scene_boxes: scene.boxes.len(),
        aisle_length_m: scene.length_m,
    };
    Ok((measured, agreement))
}
