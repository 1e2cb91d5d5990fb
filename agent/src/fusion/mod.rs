//! Fusion (paper §3.1): keyframe detections back-projected into world points and accumulated
//! per query in a bounded voxel map, clustered incrementally.

pub mod voxel;

pub use voxel::{ClusterSummary, VoxelConfig, VoxelCounters, VoxelMap};
