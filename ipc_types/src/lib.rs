//! Shared-memory message types, service names and control messages for every Vigil process.
//!
//! The sensor driver, the detector (Rust or Python), the agent and the patrol runtime agree
//! on these types byte for byte. Every shared-memory type is plain old data: `#[repr(C)]`,
//! fixed size, no pointers, an explicit iceoryx2 type name (so Python's ctypes mirror
//! matches), and compile-time size/alignment asserts. Control messages are variable and go
//! through serde + postcard instead.
//!
//! Conventions: units are in field names (`_m`, `_ns`, `_px`, `_rad`); poses are
//! `world_from_camera` (maps camera-frame points into the world frame); the camera frame is the
//! optical frame (x right, y down, z forward); quaternions are unit, ordered `x, y, z, w`.

pub mod control;
pub mod detection;
pub mod events;
pub mod frame;
pub mod geometry;
pub mod keyframe;
pub mod names;
pub mod queries;
pub mod rng;
pub mod services;
pub mod text;

pub use control::{
    AgentStatus, ClusterStatus, ControlError, ControlRequest, ControlResponse, CounterEntry, QueryFill,
    QueueFill, RegistrationStatus, RunKind, RunStatus,
};
pub use detection::{DetectionHeader, MASK_FORMAT_U8_LIKELIHOOD};
pub use events::{ChangeEvent, ChangeState};
pub use frame::{COLOR_FORMAT_RGB8, DEPTH_FORMAT_U16, FrameHeader, FrameLayout};
pub use keyframe::KeyframeNotice;
pub use names::{MAX_NAME_LEN, NAME_PATTERN, NameError, validate_name};
pub use queries::{MAX_QUERIES, MAX_QUERY_BYTES, QuerySet, QuerySetError};
pub use services::{ServiceNameError, ServiceNames};

/// Version of the shared-memory layout of every type in this crate and of the set of services
/// (with their wake-up events) that carry them. Bumped on any change to a field, its meaning
/// or its order, or to who notifies what; every receiver rejects other versions.
///
/// 2: the `keyframes/ready`, `detections/ready`, `control/ready` and `control/answered` wake-up
/// events (a version-1 detector would never wake the agent for its answers).
pub const LAYOUT_VERSION: u32 = 2;
