//! Unit tests of the voxel map: blobs become clusters with summaries, the bound evicts noise
//! first, then retires old clusters, and is never exceeded, and the clustering matches batch
//! DBSCAN on the held positions.

use super::*;

fn blob(c: [f64; 3], n: usize, spread: f64, seed: u64) -> Vec<([f64; 3], f32)> {
    let mut s = seed;
    let mut r = || {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((s >> 11) as f64 / (1u64 << 53) as f64) - 0.5
    };
    (0..n).map(|_| ([c[0] + r() * spread, c[1] + r() * spread, c[2] + r() * spread], 0.8)).collect()
}

#[test]
fn blobs_become_clusters_with_summaries() {
    let mut m = VoxelMap::new(VoxelConfig::default());
    m.add_keyframe(0, &blob([0.0, 0.0, 0.5], 3000, 0.2, 1));
    m.add_keyframe(1, &blob([2.0, 0.0, 0.5], 3000, 0.2, 2));
    let s = m.summaries();
    assert_eq!(s.len(), 2, "{s:?}");
    for c in &s {
        assert!(c.voxels > 50);
        assert!((c.mean_likelihood - 0.8).abs() < 1e-3);
        assert!(c.max_m[0] - c.min_m[0] < 0.35);
    }
    assert!(s.iter().any(|c| c.keyframes == vec![0]) && s.iter().any(|c| c.keyframes == vec![1]));
}

#[test]
fn bound_evicts_noise_then_retires_old_clusters_never_exceeding_it() {
    let cfg = VoxelConfig { max_voxels: 400, ..VoxelConfig::default() };
    let mut m = VoxelMap::new(cfg);
    // Sparse noise, then several blobs in sequence.
    let noise: Vec<([f64; 3], f32)> = (0..60).map(|i| ([10.0 + i as f64 * 0.5, 5.0, 0.0], 0.6)).collect();
    m.add_keyframe(0, &noise);
    for k in 1..8u32 {
        m.add_keyframe(k, &blob([k as f64 * 3.0, 0.0, 0.5], 2000, 0.15, u64::from(k)));
        assert!(m.len() <= 400);
    }
    assert!(m.counters.evicted_noise >= 60, "{:?}", m.counters);
    assert!(m.counters.clusters_retired > 0);
    assert_eq!(m.retired.len() as u64, m.counters.clusters_retired);
    // Every cluster ever formed is either live or retired.
    let live = m.summaries().len();
    assert!(live + m.retired.len() >= 7, "live {live} retired {}", m.retired.len());
}

#[test]
fn clustering_matches_batch_on_held_positions() {
    let mut m = VoxelMap::new(VoxelConfig::default());
    for k in 0..5u32 {
        m.add_keyframe(k, &blob([k as f64 * 0.15, 0.0, 0.5], 800, 0.2, u64::from(k) + 10));
    }
    let pts = m.clustered_points();
    let pos: Vec<[f64; 3]> = pts.iter().map(|p| p.0).collect();
    let (labels, _) = crate::cluster::batch_dbscan(&pos, VoxelConfig::default().dbscan);
    // Same noise set and same number of clusters.
    assert_eq!(pts.iter().filter(|p| p.1.is_none()).count(), labels.iter().filter(|l| l.is_none()).count());
    let ours: std::collections::BTreeSet<u64> = pts.iter().filter_map(|p| p.1).collect();
    let theirs: std::collections::BTreeSet<usize> = labels.iter().flatten().copied().collect();
    assert_eq!(ours.len(), theirs.len());
}
