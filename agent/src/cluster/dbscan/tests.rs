//! Unit tests of incremental DBSCAN: the clustering must equal batch DBSCAN after any
//! sequence of inserts and removals (property tests), with stable ids through merges and splits.

use super::*;
use proptest::prelude::*;
use std::collections::{BTreeSet, HashMap};

const P: DbscanParams = DbscanParams { eps_m: 0.1, min_points: 4 };

/// Checks `inc` against batch DBSCAN on its live points: same core points, same partition
/// of the core points, border points in a cluster they border, same noise.
fn assert_matches_batch(inc: &IncrementalDbscan) {
    let ids: Vec<PointId> = inc.point_ids().collect();
    let pts: Vec<[f64; 3]> = ids.iter().map(|&i| inc.position(i).unwrap()).collect();
    let (labels, core) = batch_dbscan(&pts, inc.params());
    for (k, &id) in ids.iter().enumerate() {
        assert_eq!(inc.is_core(id), core[k], "core status of point {id}");
    }
    // Partition of core points.
    let mut ours: HashMap<u64, BTreeSet<PointId>> = HashMap::new();
    let mut theirs: HashMap<usize, BTreeSet<PointId>> = HashMap::new();
    for (k, &id) in ids.iter().enumerate() {
        if core[k] {
            ours.entry(inc.label(id).unwrap()).or_default().insert(id);
            theirs.entry(labels[k].unwrap()).or_default().insert(id);
        }
    }
    let a: BTreeSet<BTreeSet<PointId>> = ours.values().cloned().collect();
    let b: BTreeSet<BTreeSet<PointId>> = theirs.values().cloned().collect();
    assert_eq!(a, b, "partition of core points");
    // Border and noise points.
    let cluster_of_core: HashMap<PointId, u64> =
        ours.iter().flat_map(|(l, s)| s.iter().map(move |&i| (i, *l))).collect();
    for (k, &id) in ids.iter().enumerate() {
        if core[k] {
            continue;
        }
        let bordering: BTreeSet<u64> = ids
            .iter()
            .enumerate()
            .filter(|(j, _)| core[*j])
            .filter(|(j, _)| {
                let (p, q) = (pts[k], pts[*j]);
                let d = [p[0] - q[0], p[1] - q[1], p[2] - q[2]];
                d[0] * d[0] + d[1] * d[1] + d[2] * d[2] <= P.eps_m * P.eps_m
            })
            .map(|(_, c)| cluster_of_core[c])
            .collect();
        match inc.label(id) {
            None => assert!(bordering.is_empty() && labels[k].is_none(), "noise point {id}"),
            Some(l) => assert!(bordering.contains(&l), "border point {id} in a cluster it borders"),
        }
    }
    // Extraction agrees with labels, and the one-pass extraction with the per-id one.
    let mut one_by_one = Vec::new();
    for cid in inc.cluster_ids() {
        let c = inc.cluster(cid).unwrap();
        for &i in c.core.iter().chain(&c.border) {
            assert_eq!(inc.label(i), Some(cid));
        }
        one_by_one.push(c);
    }
    assert_eq!(inc.all_clusters(), one_by_one, "all_clusters equals cluster() per id");
}

#[test]
fn floor_to_i64_equals_floor_as_i64() {
    let xs = [
        0.0,
        -0.0,
        0.5,
        -0.5,
        1.0,
        -1.0,
        2.999_999,
        -2.000_001,
        1e15 + 0.5,
        -1e15 - 0.5,
        9.3e18,
        -9.3e18,
        9_223_372_036_854_775_296.0,
        -9_223_372_036_854_775_808.0,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NAN,
        f64::MIN_POSITIVE,
        -f64::MIN_POSITIVE,
        1e300,
        -1e300,
    ];
    for x in xs {
        assert_eq!(floor_to_i64(x), x.floor() as i64, "{x}");
    }
    for i in -2000..2000 {
        let x = f64::from(i) * 0.0137;
        assert_eq!(floor_to_i64(x / 0.025), (x / 0.025).floor() as i64, "{x}");
    }
}

#[test]
fn chain_merges_keep_the_older_id_and_removal_splits() {
    let mut inc = IncrementalDbscan::new(P, 100);
    // Two blobs far apart, then a bridge.
    let blob = |x: f64| (0..6).map(move |i| [x + 0.01 * i as f64, 0.0, 0.0]);
    for p in blob(0.0) {
        inc.insert(p);
    }
    for p in blob(1.0) {
        inc.insert(p);
    }
    assert_eq!(inc.cluster_ids(), vec![1, 2]);
    // Spacing 0.04 m: every bridge point has two neighbours on each side within eps
    // (0.05 spacing would put the second neighbour a rounding error beyond 0.1 m).
    let mut bridge = Vec::new();
    for i in 1..24 {
        bridge.push(inc.insert([0.05 + 0.04 * i as f64, 0.0, 0.0]));
    }
    assert_matches_batch(&inc);
    assert_eq!(inc.cluster_ids(), vec![1], "merged into the oldest id");
    assert!(inc.drain_events().contains(&ClusterEvent::Merged { absorbed: 2, into: 1 }));
    // Cut the bridge in the middle: a split.
    for &b in &bridge[10..14] {
        inc.remove(b);
    }
    assert_matches_batch(&inc);
    assert_eq!(inc.cluster_ids().len(), 2);
    assert!(inc.drain_events().iter().any(|e| matches!(e, ClusterEvent::Split { from: 1, .. })));
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]
    #[test]
    fn equals_batch_after_any_insertions_and_evictions(
        ops in proptest::collection::vec((any::<bool>(), 0.0f64..0.6, 0.0f64..0.6, 0.0f64..0.15, any::<u16>()), 1..220)
    ) {
        let mut inc = IncrementalDbscan::new(P, 1000);
        let mut live: Vec<PointId> = Vec::new();
        for (i, (remove, x, y, z, pick)) in ops.into_iter().enumerate() {
            if remove && !live.is_empty() {
                let k = pick as usize % live.len();
                let id = live.swap_remove(k);
                prop_assert!(inc.remove(id));
            } else {
                // Snap some coordinates to a grid so that exact-eps distances occur.
                let snap = |v: f64| if i % 3 == 0 { (v * 20.0).round() / 20.0 } else { v };
                live.push(inc.insert([snap(x), snap(y), snap(z)]));
            }
        }
        prop_assert_eq!(inc.len(), live.len());
        assert_matches_batch(&inc);
    }
}
