//! Clustering of the fused voxel map into object hypotheses (paper §3.1: DBSCAN over the
//! voxel-downsampled cloud), maintained incrementally.

pub mod dbscan;
pub mod hash;

pub use dbscan::{
    ClusterEvent, ClusterPoints, DbscanParams, IncrementalDbscan, PointId, batch_dbscan, floor_to_i64,
};
pub use hash::{CellMap, FastMap, FastSet};
