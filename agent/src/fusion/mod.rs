//! Fusion (paper §3.1): keyframe detections joined with their keyframes, back-projected into
//! world points and accumulated per query in a bounded voxel map, clustered incrementally.

pub mod backproject;
pub mod config;
pub mod join;
pub mod stage;
pub mod views;
pub mod voxel;

pub use backproject::{BackprojectConfig, KeyframeGeometry, backproject, threshold_byte};
pub use config::FusionConfig;
pub use join::{Join, JoinConfig, JoinCounters, JoinReject, Joined};
pub use stage::FusionStage;
pub use views::{KeyframeStore, StoredKeyframe, View};
pub use voxel::{ClusterSummary, VoxelConfig, VoxelCounters, VoxelMap};
