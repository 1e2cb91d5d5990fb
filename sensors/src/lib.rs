//! Frame sources and the `vigil-sensor` driver that publishes RGB-D frames over shared memory.
//!
//! Everything upstream of the agent lives here: the [`FrameSource`] trait, the sources (today
//! the ray-cast room of [`simple`], the synthetic world of the paper's three sites in
//! [`world`], TUM RGB-D sequences, read and written by [`tum`], ROS 2 bags, read and written
//! by [`ros2`], and MCAP replay of a recorded run, [`mcap_source`]), the zero-copy
//! [`FramePublisher`], and the [`driver`] loop behind the thin `vigil-sensor` binary. Sources are deterministic where they can be, so tests can recompute
//! any frame a running sensor published.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

pub mod classes;
pub mod clock;
pub mod detector;
pub mod driver;
pub mod mcap_source;
pub mod offset;
pub mod publish;
pub use ipc_types::rng;
pub mod ros2;
pub mod simple;
pub mod simreport;
pub mod source;
pub mod truth_channel;
pub mod tum;
pub mod world;

pub use publish::{FramePublisher, PublishError, Published};
pub use simple::{SimpleConfig, SimpleSource};
pub use source::{FrameMeta, FrameSource, FrameTruth, Intrinsics, SourceError, WorldFromCamera};
pub use tum::{TumError, TumSource};
