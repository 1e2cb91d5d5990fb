//! Service names under a configurable prefix, and the one place where every service's
//! quality-of-service knobs are set, so that all processes open them compatibly.
//!
//! iceoryx2 fixes a service's knobs when the first process creates it; later openers must be
//! compatible (overflow behaviour exactly equal). Creating them only through these functions
//! keeps the sensor, the detector, the agent and tools in agreement.
//!
//! Sizing of `frames` (the big one). Shared memory per publisher is about
//! `(max_subscribers * (buffer + borrowed) + history + loaned) * frame bytes`
//! = `(3 * (4 + 2) + 0 + 1) * 1.5 MB` ≈ 29 MB at 640×480. Three subscribers: the agent, the
//! detector and one tool (recorder, viewer or a test). A buffer of 4 absorbs a 130 ms hiccup at
//! 30 fps; safe overflow is on, so a lagging subscriber loses its *oldest* frames and always
//! sees the newest, and the publisher never blocks. Receivers count the lost frames from gaps in
//! `frame_id`.
//!
//! Wake-ups. A subscriber is not waitable in iceoryx2, so every data service that someone waits
//! on has an event service beside it: `frames/ready` (sensor → agent, detector),
//! `keyframes/ready` (agent → detector), `detections/ready` (detector → agent), `events/ready`
//! (agent → patrol runtime), `control/ready` (client → agent) and `control/answered` (agent →
//! clients). Senders notify after sending;
//! receivers wait on the listeners (the agent in its WaitSet) and then drain the data, so
//! nothing spins. Wake-ups carry no data: a lost or coalesced one costs latency (the agent's
//! tick and the waiters' timeouts still drain), never a message.

use core::time::Duration;

use iceoryx2::port::event_id::EventId;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::EventOpenOrCreateError;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError;
use iceoryx2::service::builder::request_response::RequestResponseOpenOrCreateError;
use iceoryx2::service::port_factory::{event, publish_subscribe, request_response};

use crate::{ChangeEvent, DetectionHeader, FrameHeader, KeyframeNotice, QuerySet};

/// Subscribers the `frames` service admits (agent, detector, one tool).
pub const FRAMES_MAX_SUBSCRIBERS: usize = 3;
/// Publishers on `frames` (one sensor, plus one slot while a crashed one is cleaned up).
pub const FRAMES_MAX_PUBLISHERS: usize = 2;
/// Frames queued per subscriber before the oldest is overwritten.
pub const FRAMES_SUBSCRIBER_BUFFER: usize = 4;
/// Frames one subscriber may hold at once.
pub const FRAMES_MAX_BORROWED: usize = 2;
/// Detection messages queued per subscriber.
pub const DETECTIONS_SUBSCRIBER_BUFFER: usize = 16;
/// Keyframe notices queued per subscriber.
pub const KEYFRAMES_SUBSCRIBER_BUFFER: usize = 64;
/// Subscribers of `events` at most (the patrol runtime, tools, tests); also the bound of
/// `events/ready`'s listeners.
pub const EVENTS_MAX_SUBSCRIBERS: usize = 4;
/// Change events queued per subscriber (the patrol runtime may poll slowly).
pub const EVENTS_SUBSCRIBER_BUFFER: usize = 256;
/// Largest encoded control request or response, bytes.
pub const CONTROL_MAX_MESSAGE_BYTES: usize = 64 * 1024;
/// Event id a publisher of `frames` notifies after each frame.
pub const FRAME_READY_EVENT: EventId = EventId::new(1);
/// Notifiers of `frames/ready` at most: the sensor publishers and two spares.
pub const FRAMES_READY_MAX_NOTIFIERS: usize = FRAMES_MAX_PUBLISHERS + 2;
/// Listeners of `frames/ready` at most: the frame subscribers and one spare.
pub const FRAMES_READY_MAX_LISTENERS: usize = FRAMES_MAX_SUBSCRIBERS + 1;
/// Notifiers of `keyframes/ready` at most (the agent, one spare).
pub const KEYFRAMES_READY_MAX_NOTIFIERS: usize = 2;
/// Listeners of `keyframes/ready` at most (as many as `keyframes` has subscribers).
pub const KEYFRAMES_READY_MAX_LISTENERS: usize = 4;
/// Notifiers of `detections/ready` at most (as many as `detections` has publishers).
pub const DETECTIONS_READY_MAX_NOTIFIERS: usize = 2;
/// Listeners of `detections/ready` at most (as many as `detections` has subscribers).
pub const DETECTIONS_READY_MAX_LISTENERS: usize = 3;
/// Control clients at once (CLI, patrol runtime, tests); also the bound of `control/ready`'s
/// notifiers and `control/answered`'s listeners.
pub const CONTROL_MAX_CLIENTS: usize = 8;

/// Why a service name cannot be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ServiceNameError {
    /// The prefix is empty or has an empty segment, or a character outside `[A-Za-z0-9_.-]`.
    #[error("invalid service prefix {0:?}: use '/'-separated segments of [A-Za-z0-9_.-]")]
    InvalidPrefix(String),
    /// iceoryx2 refused the name.
    #[error("iceoryx2 rejected service name {0:?}")]
    Rejected(String),
}

/// Errors creating or opening one of Vigil's services.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// Bad name.
    #[error(transparent)]
    Name(#[from] ServiceNameError),
    /// Publish-subscribe service could not be opened or created (often incompatible settings).
    #[error("publish-subscribe service {name}: {source:?}")]
    PubSub {
        /// Service name.
        name: String,
        /// iceoryx2 error.
        source: PublishSubscribeOpenOrCreateError,
    },
    /// Event service could not be opened or created.
    #[error("event service {name}: {source:?}")]
    Event {
        /// Service name.
        name: String,
        /// iceoryx2 error.
        source: EventOpenOrCreateError,
    },
    /// Request-response service could not be opened or created.
    #[error("request-response service {name}: {source:?}")]
    RequestResponse {
        /// Service name.
        name: String,
        /// iceoryx2 error.
        source: RequestResponseOpenOrCreateError,
    },
}

/// The names of every Vigil service under one prefix, e.g. `vigil/truck7/frames`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    prefix: String,
}

impl ServiceNames {
    /// Validates the prefix (`/`-separated segments of `[A-Za-z0-9_.-]`).
    pub fn new(prefix: &str) -> Result<Self, ServiceNameError> {
        let prefix = prefix.trim_end_matches('/');
        let ok = !prefix.is_empty()
            && prefix.split('/').all(|seg| {
                !seg.is_empty()
                    && seg.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '.' | '-'))
            });
        if !ok {
            return Err(ServiceNameError::InvalidPrefix(prefix.to_owned()));
        }
        Ok(Self { prefix: prefix.to_owned() })
    }

    /// The prefix without a trailing slash.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    fn name(&self, leaf: &str) -> Result<ServiceName, ServiceNameError> {
        let full = format!("{}/{}", self.prefix, leaf);
        ServiceName::new(&full).map_err(|_| ServiceNameError::Rejected(full))
    }

    /// RGB-D frames (publish-subscribe, `[u8]` + [`FrameHeader`]).
    pub fn frames(&self) -> Result<ServiceName, ServiceNameError> {
        self.name("frames")
    }
    /// Wake-up events that accompany `frames` (a subscriber is not waitable by itself).
    pub fn frames_ready(&self) -> Result<ServiceName, ServiceNameError> {
        self.name("frames/ready")
    }
    /// Keyframe notices (publish-subscribe, [`KeyframeNotice`]).
    pub fn keyframes(&self) -> Result<ServiceName, ServiceNameError> {
        self.name("keyframes")
    }
    /// Detector answers (publish-subscribe, `[u8]` + [`DetectionHeader`]).
    pub fn detections(&self) -> Result<ServiceName, ServiceNameError> {
        self.name("detections")
    }
    /// Active query set (publish-subscribe with history, [`QuerySet`]).
    pub fn queries(&self) -> Result<ServiceName, ServiceNameError> {
        self.name("queries")
    }
    /// Change events for the patrol runtime (publish-subscribe, [`ChangeEvent`]).
    pub fn events(&self) -> Result<ServiceName, ServiceNameError> {
        self.name("events")
    }
    /// Agent control (request-response, postcard-encoded [`crate::ControlRequest`]).
    pub fn control(&self) -> Result<ServiceName, ServiceNameError> {
        self.name("control")
    }
    /// Wake-up events that accompany `keyframes`: the agent notifies after each notice, so a
    /// detector waits for work instead of polling.
    pub fn keyframes_ready(&self) -> Result<ServiceName, ServiceNameError> {
        self.name("keyframes/ready")
    }
    /// Wake-up events that accompany `detections`: a detector notifies after each answer, so
    /// the agent fuses it at once instead of at its next tick.
    pub fn detections_ready(&self) -> Result<ServiceName, ServiceNameError> {
        self.name("detections/ready")
    }
    /// Wake-up events that accompany `events`: the agent notifies after publishing change
    /// events, so the patrol runtime waits for them instead of polling.
    pub fn events_ready(&self) -> Result<ServiceName, ServiceNameError> {
        self.name("events/ready")
    }
    /// Wake-up events of `control` requests: a client notifies after sending one, so the agent
    /// answers at once instead of at its next tick.
    pub fn control_ready(&self) -> Result<ServiceName, ServiceNameError> {
        self.name("control/ready")
    }
    /// Wake-up events of `control` responses: the agent notifies after answering, so a client
    /// waits for its answer instead of polling.
    pub fn control_answered(&self) -> Result<ServiceName, ServiceNameError> {
        self.name("control/answered")
    }
}

/// The iceoryx2 service type Vigil uses between processes.
pub type Ipc = ipc::Service;

/// Port factory of the `frames` service.
pub type FramesService = publish_subscribe::PortFactory<Ipc, [u8], FrameHeader>;
/// Port factory of the `detections` service.
pub type DetectionsService = publish_subscribe::PortFactory<Ipc, [u8], DetectionHeader>;
/// Port factory of the `keyframes` service.
pub type KeyframesService = publish_subscribe::PortFactory<Ipc, KeyframeNotice, ()>;
/// Port factory of the `queries` service.
pub type QueriesService = publish_subscribe::PortFactory<Ipc, QuerySet, ()>;
/// Port factory of the `events` service.
pub type EventsService = publish_subscribe::PortFactory<Ipc, ChangeEvent, ()>;
/// Port factory of the `control` service.
pub type ControlService = request_response::PortFactory<Ipc, [u8], (), [u8], ()>;
/// Port factory of an event (wake-up) service.
pub type ReadyService = event::PortFactory<Ipc>;

fn pubsub_err(name: &ServiceName) -> impl FnOnce(PublishSubscribeOpenOrCreateError) -> ServiceError + '_ {
    move |source| ServiceError::PubSub { name: name.to_string(), source }
}

/// Opens or creates `frames` with the documented sizing.
pub fn frames_service(node: &Node<Ipc>, names: &ServiceNames) -> Result<FramesService, ServiceError> {
    let name = names.frames()?;
    node.service_builder(&name)
        .publish_subscribe::<[u8]>()
        .user_header::<FrameHeader>()
        .max_publishers(FRAMES_MAX_PUBLISHERS)
        .max_subscribers(FRAMES_MAX_SUBSCRIBERS)
        .subscriber_max_buffer_size(FRAMES_SUBSCRIBER_BUFFER)
        .subscriber_max_borrowed_samples(FRAMES_MAX_BORROWED)
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(pubsub_err(&name))
}

fn ready_service(
    node: &Node<Ipc>,
    name: &ServiceName,
    max_notifiers: usize,
    max_listeners: usize,
) -> Result<ReadyService, ServiceError> {
    node.service_builder(name)
        .event()
        .max_notifiers(max_notifiers)
        .max_listeners(max_listeners)
        .open_or_create()
        .map_err(|source| ServiceError::Event { name: name.to_string(), source })
}

/// Opens or creates the wake-up event service of `frames`.
pub fn frames_ready_service(node: &Node<Ipc>, names: &ServiceNames) -> Result<ReadyService, ServiceError> {
    ready_service(node, &names.frames_ready()?, FRAMES_READY_MAX_NOTIFIERS, FRAMES_READY_MAX_LISTENERS)
}

/// Opens or creates `keyframes/ready` (the agent notifies; detectors listen).
pub fn keyframes_ready_service(node: &Node<Ipc>, names: &ServiceNames) -> Result<ReadyService, ServiceError> {
    ready_service(
        node,
        &names.keyframes_ready()?,
        KEYFRAMES_READY_MAX_NOTIFIERS,
        KEYFRAMES_READY_MAX_LISTENERS,
    )
}

/// Opens or creates `detections/ready` (detectors notify; the agent listens).
pub fn detections_ready_service(
    node: &Node<Ipc>,
    names: &ServiceNames,
) -> Result<ReadyService, ServiceError> {
    ready_service(
        node,
        &names.detections_ready()?,
        DETECTIONS_READY_MAX_NOTIFIERS,
        DETECTIONS_READY_MAX_LISTENERS,
    )
}

/// Opens or creates `events/ready` (the agent notifies; the patrol runtime and tools listen).
pub fn events_ready_service(node: &Node<Ipc>, names: &ServiceNames) -> Result<ReadyService, ServiceError> {
    ready_service(node, &names.events_ready()?, 2, EVENTS_MAX_SUBSCRIBERS)
}

/// Opens or creates `control/ready` (clients notify; the agent listens).
pub fn control_ready_service(node: &Node<Ipc>, names: &ServiceNames) -> Result<ReadyService, ServiceError> {
    ready_service(node, &names.control_ready()?, CONTROL_MAX_CLIENTS, 2)
}

/// Opens or creates `control/answered` (the agent notifies; clients listen).
pub fn control_answered_service(
    node: &Node<Ipc>,
    names: &ServiceNames,
) -> Result<ReadyService, ServiceError> {
    ready_service(node, &names.control_answered()?, 2, CONTROL_MAX_CLIENTS)
}

/// Opens or creates `detections`.
pub fn detections_service(node: &Node<Ipc>, names: &ServiceNames) -> Result<DetectionsService, ServiceError> {
    let name = names.detections()?;
    node.service_builder(&name)
        .publish_subscribe::<[u8]>()
        .user_header::<DetectionHeader>()
        .max_publishers(2)
        .max_subscribers(3)
        .subscriber_max_buffer_size(DETECTIONS_SUBSCRIBER_BUFFER)
        .subscriber_max_borrowed_samples(2)
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(pubsub_err(&name))
}

/// Opens or creates `keyframes`.
pub fn keyframes_service(node: &Node<Ipc>, names: &ServiceNames) -> Result<KeyframesService, ServiceError> {
    let name = names.keyframes()?;
    node.service_builder(&name)
        .publish_subscribe::<KeyframeNotice>()
        .max_publishers(2)
        .max_subscribers(4)
        .subscriber_max_buffer_size(KEYFRAMES_SUBSCRIBER_BUFFER)
        .subscriber_max_borrowed_samples(4)
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(pubsub_err(&name))
}

/// Opens or creates `queries` (history 1: late joiners get the current set).
pub fn queries_service(node: &Node<Ipc>, names: &ServiceNames) -> Result<QueriesService, ServiceError> {
    let name = names.queries()?;
    node.service_builder(&name)
        .publish_subscribe::<QuerySet>()
        .max_publishers(2)
        .max_subscribers(4)
        .subscriber_max_buffer_size(4)
        .subscriber_max_borrowed_samples(2)
        .history_size(1)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(pubsub_err(&name))
}

/// Opens or creates `events`.
pub fn events_service(node: &Node<Ipc>, names: &ServiceNames) -> Result<EventsService, ServiceError> {
    let name = names.events()?;
    node.service_builder(&name)
        .publish_subscribe::<ChangeEvent>()
        .max_publishers(2)
        .max_subscribers(EVENTS_MAX_SUBSCRIBERS)
        .subscriber_max_buffer_size(EVENTS_SUBSCRIBER_BUFFER)
        .subscriber_max_borrowed_samples(4)
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(pubsub_err(&name))
}

/// Opens or creates `control` (one server: the agent; a few clients: CLI, runtime, tests).
pub fn control_service(node: &Node<Ipc>, names: &ServiceNames) -> Result<ControlService, ServiceError> {
    let name = names.control()?;
    node.service_builder(&name)
        .request_response::<[u8], [u8]>()
        .max_servers(1)
        .max_clients(CONTROL_MAX_CLIENTS)
        .max_active_requests_per_client(2)
        .max_response_buffer_size(2)
        .max_loaned_requests(1)
        .enable_safe_overflow_for_requests(true)
        .enable_safe_overflow_for_responses(true)
        .open_or_create()
        .map_err(|source| ServiceError::RequestResponse { name: name.to_string(), source })
}

/// How often a waiting loop wakes to check for termination when nothing arrives.
pub const IDLE_WAKE: Duration = Duration::from_millis(100);

/// A handle that asks a process's loop to stop from another thread (tests, embedding); signals
/// work without it. Clones share one flag.
#[derive(Debug, Clone, Default)]
pub struct Shutdown(std::sync::Arc<std::sync::atomic::AtomicBool>);

impl Shutdown {
    /// Asks the loop to stop at its next turn.
    pub fn request(&self) {
        self.0.store(true, std::sync::atomic::Ordering::Relaxed);
    }
    /// Whether a stop was requested.
    pub fn requested(&self) -> bool {
        self.0.load(std::sync::atomic::Ordering::Relaxed)
    }
}

/// Removes what dead nodes of this iceoryx2 domain left behind (their ports, their shared
/// memory) and returns `(cleaned, failed)`, for the caller to log: a non-zero count tells the
/// operator that a previous process was killed.
pub fn cleanup_dead_nodes(node: &Node<Ipc>) -> (u64, u64) {
    let state = node.try_cleanup_dead_nodes();
    (state.cleanups, state.failed_cleanups)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prefix_validation() {
        assert!(ServiceNames::new("vigil/truck-7").is_ok());
        assert_eq!(
            ServiceNames::new("vigil/truck-7/").map(|n| n.prefix().to_owned()),
            Ok("vigil/truck-7".into())
        );
        for bad in ["", "/", "a//b", "a b", "vigil/ü"] {
            assert!(ServiceNames::new(bad).is_err(), "{bad:?}");
        }
        let names = ServiceNames::new("vigil/t").unwrap();
        assert_eq!(names.frames().unwrap().to_string(), "vigil/t/frames");
        assert_eq!(names.control().unwrap().to_string(), "vigil/t/control");
    }
}
