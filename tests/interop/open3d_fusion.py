#!/usr/bin/env python3
"""Open3D reference for `vigil-bench fusion` (tests/src/bin/vigil-bench/fusion.rs).

Usage: open3d_fusion.py WORK_DIR/manifest.json

The benchmark writes, in one folder, the raw back-projected cloud of each query (float32 xyz,
little-endian, growing with every keyframe), the final map's clustering positions of each
query (float64 xyz: our voxel cell centres) and manifest.json. This script then:

1. Batch pipeline at each checkpoint: loads the prefix of each query's raw cloud that had
   accumulated when our map reached the checkpoint, and times what a batch pipeline must run
   on every update: `voxel_down_sample(voxel)` followed by `cluster_dbscan(eps, min_points)`.
   Building the PointCloud from numpy is not timed (that favours Open3D). Fastest of
   `repeats` runs, per step.
2. Agreement: clusters exactly our final positions with the same eps and min_points and
   writes the labels (int32, -1 = noise) for the Rust side to compare (adjusted Rand index).

`min_points` semantics: Open3D's ClusterDBSCAN counts the neighbours returned by
KDTreeFlann::SearchRadius, which include the query point itself (distance 0), and marks a
point noise when that count is below min_points — the same definition as Vigil's (the point
itself included). `check_min_points` verifies this on the installed version at run time.
Open3D's radius search is strict (< eps) where ours is inclusive (<= eps); on our lattice of
cell centres (0.025 m) no pair lies at exactly eps = 0.06 m (squared distances are multiples
of 0.025² and 0.06²/0.025² = 5.76), so the two agree there.

Prints one JSON object on stdout; on failure {"error": "..."} and exit status 2.
"""

import json
import math
import os
import sys
import time


def fail(message):
    print(json.dumps({"error": message}))
    sys.exit(2)


def check_min_points(o3d, np):
    """True when a point with exactly min_points - 1 neighbours within eps is core."""
    pts = np.array(
        [[0, 0, 0], [0.01, 0, 0], [-0.01, 0, 0], [0, 0.01, 0], [0, -0.01, 0]], dtype=np.float64
    )
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    with_self = np.asarray(pcd.cluster_dbscan(eps=0.05, min_points=5))
    beyond = np.asarray(pcd.cluster_dbscan(eps=0.05, min_points=6))
    return bool((with_self == 0).all() and (beyond == -1).all())


def load(folder, entry, count):
    np = sys.modules["numpy"]
    path = os.path.join(folder, entry["file"])
    xyz = np.fromfile(path, dtype=entry["dtype"], count=3 * count)
    if xyz.size != 3 * count:
        fail(f"{path} holds {xyz.size // 3} points, the manifest says {count}")
    return xyz.reshape(-1, 3).astype(np.float64)


def main():
    if len(sys.argv) != 2:
        fail("usage: open3d_fusion.py MANIFEST.json")
    try:
        import numpy as np
        import open3d as o3d
    except Exception as e:  # ImportError, or OSError when a shared library is missing
        fail(
            f"cannot import open3d with {sys.executable}: {e} "
            "(pip install -r tests/interop/requirements.txt; it needs libgomp1 and libusb-1.0-0)"
        )
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    manifest_path = sys.argv[1]
    folder = os.path.dirname(os.path.abspath(manifest_path))
    with open(manifest_path) as f:
        m = json.load(f)
    if m.get("version") != 1:
        fail(f"unknown manifest version {m.get('version')}")
    voxel, eps, min_points = m["voxel_m"], m["eps_m"], int(m["min_points"])
    repeats = max(1, int(m.get("repeats", 1)))

    checkpoints = []
    for cp in m["checkpoints"]:
        queries = []
        for raw, n in zip(m["raw"], cp["points"]):
            pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(load(folder, raw, n)))
            best_down, best_db = math.inf, math.inf
            for _ in range(repeats):
                t0 = time.perf_counter()
                down = pcd.voxel_down_sample(voxel)
                t1 = time.perf_counter()
                labels = np.asarray(down.cluster_dbscan(eps=eps, min_points=min_points))
                t2 = time.perf_counter()
                best_down, best_db = min(best_down, t1 - t0), min(best_db, t2 - t1)
            queries.append(
                {
                    "points": n,
                    "downsampled": len(down.points),
                    "voxel_down_sample_ms": best_down * 1e3,
                    "cluster_dbscan_ms": best_db * 1e3,
                    "clusters": int(labels.max()) + 1 if labels.size else 0,
                    "noise": int((labels < 0).sum()),
                }
            )
            del pcd, down
        total = sum(q["voxel_down_sample_ms"] + q["cluster_dbscan_ms"] for q in queries)
        checkpoints.append(
            {"map_voxels_target": cp["map_voxels_target"], "queries": queries, "total_ms": total}
        )
        print(f"open3d_fusion: checkpoint {cp['map_voxels_target']}: {total:.1f} ms", file=sys.stderr)

    agreement = []
    for a in m["agreement"]:
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(load(folder, a, a["count"])))
        t0 = time.perf_counter()
        labels = np.asarray(pcd.cluster_dbscan(eps=eps, min_points=min_points), dtype=np.int32)
        t1 = time.perf_counter()
        labels.astype("<i4").tofile(os.path.join(folder, a["labels_out"]))
        agreement.append(
            {
                "query": a["query"],
                "count": a["count"],
                "cluster_dbscan_ms": (t1 - t0) * 1e3,
                "clusters": int(labels.max()) + 1 if labels.size else 0,
                "noise": int((labels < 0).sum()),
            }
        )

    print(
        json.dumps(
            {
                "open3d_version": o3d.__version__,
                "numpy_version": np.__version__,
                "python_version": sys.version.split()[0],
                "cpus": os.cpu_count() or 0,
                "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
                "min_points_counts_self": check_min_points(o3d, np),
                "checkpoints": checkpoints,
                "agreement": agreement,
                "timing": "time.perf_counter around each call; fastest of the repeats; "
                "PointCloud construction from numpy not timed; Open3D's own threads (OpenMP)",
            }
        )
    )


if __name__ == "__main__":
    main()
