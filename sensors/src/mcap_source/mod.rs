//! MCAP replay: a run log the agent recorded (`agent::record`) played back into a fresh agent,
//! frames and detector answers both, so a decision can be reproduced without sensor or
//! detector. [`reader`] streams the log as events; the driver's
//! [`replay`](crate::driver::replay) publishes them in lockstep with the agent.

pub mod reader;

pub use reader::{RecordedDetection, RecordedKeyframe, Recording, ReplayError, ReplayEvent};
