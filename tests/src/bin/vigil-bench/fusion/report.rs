//! The `fusion` benchmark's output: one JSON object (`--json`) or a table, both from the same
//! figures, with the expectations of issue 4 and whether this run met them.

use anyhow::{Context, Result};
use serde::Serialize;

use super::reference::{CheckpointTiming, ScriptOutput};
use super::scene::{HEIGHT_PX, QUERIES, WIDTH_PX};
use super::{CHECKPOINTS, Measured, Sample, WINDOW};
use crate::host::Host;
use crate::stats::Summary;

/// Median per-keyframe update at most, milliseconds.
const UPDATE_MS_MEDIAN_MAX: f64 = 5.0;
/// Update median at 200k over the one at 10k at most (flat).
const AT_200K_OVER_10K_MAX: f64 = 2.0;
/// Open3D batch recompute at 100k over our update median there, at least.
const OPEN3D_OVER_OURS_AT_100K_MIN: f64 = 20.0;
/// Adjusted Rand index against Open3D on the final map, at least (every query).
const ARI_MIN: f64 = 0.99;

fn ms(ns: u64) -> f64 {
    ns as f64 / 1e6
}

/// Rounds to 4 significant decimals for JSON (figures, not noise).
fn r4(v: f64) -> f64 {
    (v * 1e4).round() / 1e4
}

/// The samples of a checkpoint's window: the [`WINDOW`] keyframes whose map size before the
/// update is nearest `target`; empty when the map never reached it.
fn window(samples: &[Sample], target: usize, reached: bool) -> Vec<Sample> {
    if !reached {
        return Vec::new();
    }
    let mut v = samples.to_vec();
    v.sort_by_key(|s| (s.voxels_before.abs_diff(target), s.voxels_before));
    v.truncate(WINDOW);
    v
}

/// Peak resident set of this process (`VmHWM`), MiB.
fn peak_rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let kb: f64 =
        status.lines().find(|l| l.starts_with("VmHWM:"))?.split_whitespace().nth(1)?.parse().ok()?;
    Some(r4(kb / 1024.0))
}

#[derive(Debug, Serialize)]
struct WindowReport {
    keyframes: usize,
    map_voxels_min: usize,
    map_voxels_max: usize,
    /// What the window's updates did: new voxels and back-projected points per keyframe.
    new_voxels_per_keyframe_mean: f64,
    points_per_keyframe_mean: f64,
}

#[derive(Debug, Serialize)]
struct CheckpointReport {
    map_voxels: usize,
    /// Keyframe at which the map first held that many voxels.
    reached_at_keyframe: Option<usize>,
    /// Our map size then.
    voxels: Option<usize>,
    /// Raw points accumulated then (all queries): what the batch pipeline recomputes from.
    points: Option<u64>,
    ours_ms_median: Option<f64>,
    ours_ms_max: Option<f64>,
    ours_cpu_ms_median: Option<f64>,
    window: Option<WindowReport>,
    open3d_ms: Option<f64>,
    open3d_voxel_down_sample_ms: Option<f64>,
    open3d_cluster_dbscan_ms: Option<f64>,
    open3d_downsampled_points: Option<u64>,
    open3d_over_ours: Option<f64>,
}

#[derive(Debug, Serialize)]
struct QueryReport {
    query: &'static str,
    mask_coverage_pct: f64,
    final_voxels: usize,
    final_clusters: usize,
    adjusted_rand_index_vs_open3d: Option<f64>,
    open3d_clusters: Option<u64>,
    open3d_noise: Option<u64>,
    ours_noise: usize,
    open3d_cluster_dbscan_ms_on_final_voxels: Option<f64>,
}

#[derive(Debug, Serialize)]
struct Open3dReport {
    open3d_version: String,
    numpy_version: String,
    python_version: String,
    python: String,
    cpus: u64,
    omp_num_threads: Option<String>,
    min_points_counts_self: bool,
    timing: String,
    checkpoints: Vec<CheckpointTiming>,
}

#[derive(Debug, Serialize)]
struct Config {
    image: String,
    masks: &'static str,
    queries: [&'static str; 4],
    aisle_length_m: f64,
    scene_boxes: usize,
    keyframes: usize,
    voxel_m: f64,
    dbscan_eps_m: f64,
    dbscan_min_points: u32,
    likelihood_threshold: f32,
    depth_range_m: [f64; 2],
    max_bytes: u64,
    map_size: &'static str,
    timed: &'static str,
    window: String,
    reference: &'static str,
    agreement: &'static str,
}

#[derive(Debug, Serialize)]
struct Expected {
    keyframe_update_ms_median_max: f64,
    update_ms_at_200k_over_10k_max: f64,
    open3d_over_ours_at_100k_min: f64,
    adjusted_rand_index_vs_open3d_min: f64,
}

#[derive(Debug, Serialize)]
struct Report {
    bench: &'static str,
    host: Host,
    config: Config,
    keyframe_update_ms_median: Option<f64>,
    update_ms_at_200k_over_10k: Option<f64>,
    open3d_over_ours_at_100k: Option<f64>,
    adjusted_rand_index_vs_open3d: Option<f64>,
    peak_rss_mb: Option<f64>,
    keyframe_update_ms_p99: Option<f64>,
    /// The median on the fusion thread's CPU clock (preemption by other processes excluded).
    keyframe_update_cpu_ms_median: Option<f64>,
    keyframe_update_ms_max: Option<f64>,
    backproject_ms_median: Option<f64>,
    points_per_keyframe_mean: f64,
    checkpoints: Vec<CheckpointReport>,
    queries: Vec<QueryReport>,
    final_map_voxels: usize,
    hypotheses: usize,
    evicted_voxels: u64,
    world_simulation_s: f64,
    fusion_loop_s: f64,
    open3d: Option<Open3dReport>,
    #[serde(skip_serializing_if = "Option::is_none")]
    open3d_error: Option<String>,
    expected: Expected,
    meets_expectations: bool,
}

/// Prints the report on stdout.
pub(super) fn print(
    json: bool,
    host: Host,
    m: &Measured,
    reference: Result<(ScriptOutput, Vec<f64>)>,
) -> Result<()> {
    let all: Vec<u64> = m.samples.iter().map(|s| s.update_ns).collect();
    let overall = Summary::of(&all);
    let bp = Summary::of(&m.samples.iter().map(|s| s.backproject_ns).collect::<Vec<_>>());
    let (script, aris, open3d_error) = match reference {
        Ok((s, a)) => (Some(s), Some(a), None),
        Err(e) => (None, None, Some(format!("{e:#}"))),
    };
    let checkpoints: Vec<CheckpointReport> = CHECKPOINTS
        .iter()
        .map(|&target| {
            let reached = m.reached.iter().find(|r| r.target == target);
            let win = window(&m.samples, target, reached.is_some());
            let ours = Summary::of(&win.iter().map(|s| s.update_ns).collect::<Vec<_>>());
            let ours_cpu = Summary::of(&win.iter().map(|s| s.update_cpu_ns).collect::<Vec<_>>());
            let mean =
                |f: fn(&Sample) -> f64| (win.iter().map(f).sum::<f64>() / win.len().max(1) as f64).round();
            let o3d =
                script.as_ref().and_then(|s| s.checkpoints.iter().find(|c| c.map_voxels_target == target));
            let ours_ms = ours.map(|s| ms(s.median_ns));
            let open3d_ms = o3d.map(|c| c.total_ms);
            CheckpointReport {
                map_voxels: target,
                reached_at_keyframe: reached.map(|r| r.keyframe),
                voxels: reached.map(|r| r.voxels),
                points: reached.map(|r| r.points.iter().sum()),
                ours_ms_median: ours_ms.map(r4),
                ours_ms_max: ours.map(|s| r4(ms(s.max_ns))),
                ours_cpu_ms_median: ours_cpu.map(|s| r4(ms(s.median_ns))),
                window: (!win.is_empty()).then(|| WindowReport {
                    keyframes: win.len(),
                    map_voxels_min: win.iter().map(|s| s.voxels_before).min().unwrap_or(0),
                    map_voxels_max: win.iter().map(|s| s.voxels_before).max().unwrap_or(0),
                    new_voxels_per_keyframe_mean: mean(|s| {
                        s.voxels_after.saturating_sub(s.voxels_before) as f64
                    }),
                    points_per_keyframe_mean: mean(|s| s.points as f64),
                }),
                open3d_ms: open3d_ms.map(r4),
                open3d_voxel_down_sample_ms: o3d
                    .map(|c| r4(c.queries.iter().map(|q| q.voxel_down_sample_ms).sum())),
                open3d_cluster_dbscan_ms: o3d
                    .map(|c| r4(c.queries.iter().map(|q| q.cluster_dbscan_ms).sum())),
                open3d_downsampled_points: o3d.map(|c| c.queries.iter().map(|q| q.downsampled).sum()),
                open3d_over_ours: open3d_ms.zip(ours_ms).map(|(a, b)| r4(a / b)),
            }
        })
        .collect();
    let at = |t: usize| checkpoints.iter().find(|c| c.map_voxels == t);
    let median_ms = overall.map(|s| r4(ms(s.median_ns)));
    let flat = at(200_000)
        .and_then(|c| c.ours_ms_median)
        .zip(at(10_000).and_then(|c| c.ours_ms_median))
        .map(|(a, b)| r4(a / b));
    let over_100k = at(100_000).and_then(|c| c.open3d_over_ours);
    let ari_min =
        aris.as_ref().and_then(|a| a.iter().copied().reduce(f64::min)).map(|v| (v * 1e6).round() / 1e6);
    let meets = median_ms.is_some_and(|v| v <= UPDATE_MS_MEDIAN_MAX)
        && flat.is_some_and(|v| v <= AT_200K_OVER_10K_MAX)
        && over_100k.is_some_and(|v| v >= OPEN3D_OVER_OURS_AT_100K_MIN)
        && ari_min.is_some_and(|v| v >= ARI_MIN);
    let queries: Vec<QueryReport> = QUERIES
        .iter()
        .enumerate()
        .map(|(i, &query)| {
            let agr = script.as_ref().and_then(|s| s.agreement.get(i));
            QueryReport {
                query,
                mask_coverage_pct: r4(m.coverage_pct.get(i).copied().unwrap_or(0.0)),
                final_voxels: m.final_voxels.get(i).copied().unwrap_or(0),
                final_clusters: m.final_clusters.get(i).copied().unwrap_or(0),
                adjusted_rand_index_vs_open3d: aris
                    .as_ref()
                    .and_then(|a| a.get(i))
                    .map(|v| (v * 1e6).round() / 1e6),
                open3d_clusters: agr.map(|a| a.clusters),
                open3d_noise: agr.map(|a| a.noise),
                ours_noise: m.our_labels.get(i).map_or(0, |l| l.iter().filter(|&&x| x < 0).count()),
                open3d_cluster_dbscan_ms_on_final_voxels: agr.map(|a| r4(a.cluster_dbscan_ms)),
            }
        })
        .collect();
    let n = m.samples.len().max(1) as f64;
    let config = Config {
        image: format!("{WIDTH_PX}x{HEIGHT_PX} depth (mm, Kinect-like noise), pinhole fx=fy=525"),
        masks: "full resolution (640x480), u8 likelihood, one per query per keyframe",
        queries: QUERIES,
        aisle_length_m: m.aisle_length_m,
        scene_boxes: m.scene_boxes,
        keyframes: m.samples.len(),
        voxel_m: m.config.voxel_m,
        dbscan_eps_m: m.config.dbscan_eps_m,
        dbscan_min_points: m.config.dbscan_min_points,
        likelihood_threshold: m.config.likelihood_threshold,
        depth_range_m: [m.config.min_depth_m, m.config.max_depth_m],
        max_bytes: m.config.max_bytes,
        map_size: "voxels summed over the 4 queries' maps",
        timed: "FusionStage::on_keyframe + on_detection per keyframe: join, back-projection and VoxelMap::add_keyframe (incremental DBSCAN) of all 4 masks, keyframe store; one thread",
        window: format!("the {WINDOW} keyframes whose map size before the update is nearest the checkpoint"),
        reference: "Open3D voxel_down_sample(voxel_m) + cluster_dbscan(eps, min_points) per query on the raw cloud accumulated when the map first reached the checkpoint, summed over queries; PointCloud construction not timed; fastest of the repeats",
        agreement: "Open3D cluster_dbscan on exactly our final clustering positions (voxel cell centres) per query, same eps/min_points; ARI with noise as label -1 on both sides",
    };
    let report = Report {
        bench: "fusion",
        host,
        config,
        keyframe_update_ms_median: median_ms,
        update_ms_at_200k_over_10k: flat,
        open3d_over_ours_at_100k: over_100k,
        adjusted_rand_index_vs_open3d: ari_min,
        peak_rss_mb: peak_rss_mb(),
        keyframe_update_ms_p99: overall.map(|s| r4(ms(s.p99_ns))),
        keyframe_update_cpu_ms_median: Summary::of(
            &m.samples.iter().map(|s| s.update_cpu_ns).collect::<Vec<_>>(),
        )
        .map(|s| r4(ms(s.median_ns))),
        keyframe_update_ms_max: overall.map(|s| r4(ms(s.max_ns))),
        backproject_ms_median: bp.map(|s| r4(ms(s.median_ns))),
        points_per_keyframe_mean: (m.samples.iter().map(|s| s.points as f64).sum::<f64>() / n).round(),
        checkpoints,
        queries,
        final_map_voxels: m.final_voxels.iter().sum(),
        hypotheses: m.hypotheses,
        evicted_voxels: m.evicted,
        world_simulation_s: r4(m.world_s),
        fusion_loop_s: r4(m.loop_s),
        open3d: script.map(|s| Open3dReport {
            open3d_version: s.open3d_version,
            numpy_version: s.numpy_version,
            python_version: s.python_version,
            python: super::reference::python(),
            cpus: s.cpus,
            omp_num_threads: s.omp_num_threads,
            min_points_counts_self: s.min_points_counts_self,
            timing: s.timing,
            checkpoints: s.checkpoints,
        }),
        open3d_error,
        expected: Expected {
            keyframe_update_ms_median_max: UPDATE_MS_MEDIAN_MAX,
            update_ms_at_200k_over_10k_max: AT_200K_OVER_10K_MAX,
            open3d_over_ours_at_100k_min: OPEN3D_OVER_OURS_AT_100K_MIN,
            adjusted_rand_index_vs_open3d_min: ARI_MIN,
        },
        meets_expectations: meets,
    };
    if json {
        println!("{}", serde_json::to_string(&report).context("encoding the report")?);
        return Ok(());
    }
    print_table(&report);
    Ok(())
}

fn print_table(r: &Report) {
    let opt = |v: Option<f64>, d: usize| v.map_or_else(|| "n/a".to_owned(), |v| format!("{v:.d$}"));
    println!("vigil-bench fusion: per-keyframe fusion update vs Open3D batch recompute, same run");
    println!(
        "host: {} CPUs, {}, load {}, {} build",
        r.host.cpus,
        r.host.cpu_model.as_deref().unwrap_or("unknown CPU"),
        r.host.loadavg_1m.map_or_else(|| "?".to_owned(), |l| format!("{l:.2}")),
        r.host.profile
    );
    println!(
        "workload: {} keyframes {} with {} queries ({}), aisle {:.0} m with {} boxes, {:.0} points/keyframe",
        r.config.keyframes,
        r.config.image,
        r.config.queries.len(),
        r.config.masks,
        r.config.aisle_length_m,
        r.config.scene_boxes,
        r.points_per_keyframe_mean
    );
    println!("map size = {}; window = {}", r.config.map_size, r.config.window);
    println!();
    println!(
        "{:>10} {:>9} {:>12} {:>12} {:>10} {:>12} {:>12} {:>11}",
        "checkpoint",
        "keyframe",
        "raw points",
        "ours med ms",
        "ours max",
        "open3d ms",
        "o3d voxels",
        "open3d/ours"
    );
    for c in &r.checkpoints {
        println!(
            "{:>10} {:>9} {:>12} {:>12} {:>10} {:>12} {:>12} {:>11}",
            c.map_voxels,
            c.reached_at_keyframe.map_or_else(|| "never".to_owned(), |k| k.to_string()),
            c.points.map_or_else(|| "-".to_owned(), |p| p.to_string()),
            opt(c.ours_ms_median, 3),
            opt(c.ours_ms_max, 3),
            opt(c.open3d_ms, 1),
            c.open3d_downsampled_points.map_or_else(|| "-".to_owned(), |p| p.to_string()),
            opt(c.open3d_over_ours, 1),
        );
    }
    println!();
    println!(
        "{:<14} {:>10} {:>8} {:>9} {:>10} {:>10}",
        "query", "coverage%", "voxels", "clusters", "o3d clust", "ARI"
    );
    for q in &r.queries {
        println!(
            "{:<14} {:>10.2} {:>8} {:>9} {:>10} {:>10}",
            q.query,
            q.mask_coverage_pct,
            q.final_voxels,
            q.final_clusters,
            q.open3d_clusters.map_or_else(|| "-".to_owned(), |c| c.to_string()),
            opt(q.adjusted_rand_index_vs_open3d, 6)
        );
    }
    println!();
    if let Some(e) = &r.open3d_error {
        println!("Open3D reference not run: {e}");
    }
    if let Some(o) = &r.open3d {
        println!(
            "Open3D {} (numpy {}), {} CPUs, min_points counts the point itself: {}",
            o.open3d_version, o.numpy_version, o.cpus, o.min_points_counts_self
        );
    }
    println!(
        "keyframe update median {} ms (expected ≤ {UPDATE_MS_MEDIAN_MAX}); on the thread's CPU clock {} ms; back-projection alone {} ms",
        opt(r.keyframe_update_ms_median, 3),
        opt(r.keyframe_update_cpu_ms_median, 3),
        opt(r.backproject_ms_median, 3)
    );
    println!(
        "update at 200k / at 10k:  {} (expected ≤ {AT_200K_OVER_10K_MAX})",
        opt(r.update_ms_at_200k_over_10k, 2)
    );
    println!(
        "Open3D / ours at 100k:    {} (expected ≥ {OPEN3D_OVER_OURS_AT_100K_MIN})",
        opt(r.open3d_over_ours_at_100k, 1)
    );
    println!("ARI vs Open3D (min):      {} (expected ≥ {ARI_MIN})", opt(r.adjusted_rand_index_vs_open3d, 6));
    println!("peak RSS {} MB; evicted voxels {}", opt(r.peak_rss_mb, 1), r.evicted_voxels);
    println!("meets expectations: {}", if r.meets_expectations { "yes" } else { "no" });
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(v: usize) -> Sample {
        Sample {
            update_ns: v as u64,
            update_cpu_ns: 0,
            backproject_ns: 0,
            voxels_before: v,
            voxels_after: v,
            points: 0,
        }
    }

    #[test]
    fn window_takes_the_nearest_keyframes() {
        let samples: Vec<Sample> = (0..100).map(|i| s(i * 1000)).collect();
        let w = window(&samples, 50_500, true);
        assert_eq!(w.len(), WINDOW);
        let mut sizes: Vec<usize> = w.iter().map(|s| s.voxels_before).collect();
        sizes.sort_unstable();
        assert_eq!(sizes.first(), Some(&43_000));
        assert_eq!(sizes.last(), Some(&57_000));
        assert!(window(&samples, 50_500, false).is_empty());
    }
}
