//! [`FramePublisher`]: puts RGB-D frames on the `frames` service, zero-copy, and wakes the
//! subscribers through `frames/ready`.
//!
//! A source renders straight into the loaned shared-memory sample, so a frame is written
//! exactly once. Every header field is filled here, in one place, so that the agent's
//! validation has a single producer to agree with. A subscriber is not waitable in iceoryx2,
//! hence the companion event: one [`FRAME_READY_EVENT`] notification after every send.

use iceoryx2::port::LoanError;
use iceoryx2::port::SendError;
use iceoryx2::port::notifier::{Notifier, NotifierCreateError, NotifierNotifyError};
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::prelude::*;
use ipc_types::services::{
    FRAME_READY_EVENT, FramesService, Ipc, ServiceError, frames_ready_service, frames_service,
};
use ipc_types::{FrameHeader, FrameLayout, ServiceNames};

use crate::source::{FrameIds, FrameSource, SourceError};

/// Why a frame could not be published.
#[derive(thiserror::Error, Debug)]
pub enum PublishError {
    /// The `frames` or `frames/ready` service could not be opened or created.
    #[error(transparent)]
    Service(#[from] ServiceError),
    /// The publisher port could not be created (e.g. too many publishers on the service).
    #[error("cannot create the frames publisher: {0}")]
    PublisherCreate(#[source] PublisherCreateError),
    /// The notifier port could not be created.
    #[error("cannot create the frames/ready notifier: {0}")]
    NotifierCreate(#[source] NotifierCreateError),
    /// No shared-memory sample could be loaned.
    #[error("cannot loan a frame sample: {0}")]
    Loan(#[source] LoanError),
    /// The sample could not be delivered.
    #[error("cannot send a frame: {0}")]
    Send(#[source] SendError),
    /// The frame was sent but subscribers could not be woken.
    #[error("frame sent, but notifying frames/ready failed: {0}")]
    Notify(#[source] NotifierNotifyError),
    /// The source failed to produce the frame.
    #[error(transparent)]
    Source(#[from] SourceError),
    /// The source's resolution is not the one the publisher was sized for.
    #[error("source layout {source_layout:?} differs from the publisher's {publisher_layout:?}")]
    LayoutMismatch {
        /// What the source produces.
        source_layout: FrameLayout,
        /// What the publisher was created for.
        publisher_layout: FrameLayout,
    },
    /// A raw payload is larger than the publisher's maximum.
    #[error("payload of {len} bytes exceeds the publisher's maximum of {max} bytes")]
    PayloadTooLarge {
        /// Bytes given.
        len: usize,
        /// Largest payload this publisher sends.
        max: usize,
    },
}

/// What [`FramePublisher::publish_from`] sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Published {
    /// The frame's id on this publisher's stream.
    pub frame_id: u64,
    /// CRC-32 (IEEE) of the whole payload, as stamped into the header.
    pub payload_crc32: u32,
    /// The frame's capture stamp.
    pub stamp_ns: u64,
}

/// Publisher of RGB-D frames of one fixed layout, with its wake-up notifier.
pub struct FramePublisher {
    // Ports before the service: they drop first.
    publisher: Publisher<Ipc, [u8], FrameHeader>,
    notifier: Notifier<Ipc>,
    service: FramesService,
    layout: FrameLayout,
    stream_id: u64,
    run_id: u64,
    next_frame_id: u64,
    /// One payload of zeros to initialise loans with. A copy is a `memcpy` even in unoptimised
    /// builds (an element-wise fill is not), and the allocation stays on the kernel's shared
    /// zero page.
    zeros: Vec<u8>,
}

impl std::fmt::Debug for FramePublisher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FramePublisher")
            .field("layout", &self.layout)
            .field("stream_id", &self.stream_id)
            .field("run_id", &self.run_id)
            .field("next_frame_id", &self.next_frame_id)
            .finish_non_exhaustive()
    }
}

impl FramePublisher {
    /// Opens (or creates) `frames` and `frames/ready` under `names` and creates the ports.
    ///
    /// The publisher's shared memory is sized for exactly one `layout` payload per sample
    /// (static allocation: a larger loan is a typed error, never a silent reallocation), and
    /// it loans one sample at a time, which is all a single producer needs.
    pub fn new(
        node: &Node<Ipc>,
        names: &ServiceNames,
        layout: FrameLayout,
        stream_id: u64,
        run_id: u64,
    ) -> Result<Self, PublishError> {
        let service = frames_service(node, names)?;
        let ready = frames_ready_service(node, names)?;
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(layout.payload_len())
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(1)
            .create()
            .map_err(PublishError::PublisherCreate)?;
        let notifier = ready
            .notifier_builder()
            .default_event_id(FRAME_READY_EVENT)
            .create()
            .map_err(PublishError::NotifierCreate)?;
        let zeros = vec![0u8; layout.payload_len()];
        Ok(Self { publisher, notifier, service, layout, stream_id, run_id, next_frame_id: 0, zeros })
    }

    /// The layout every [`Self::publish_from`] frame has.
    pub fn layout(&self) -> FrameLayout {
        self.layout
    }

    /// This publisher's stream id.
    pub fn stream_id(&self) -> u64 {
        self.stream_id
    }

    /// The id the next frame from [`Self::publish_from`] gets (= frames consumed so far).
    pub fn next_frame_id(&self) -> u64 {
        self.next_frame_id
    }

    /// Subscribers connected to `frames` now (every process, not just this one's).
    pub fn subscriber_count(&self) -> usize {
        self.service.dynamic_config().number_of_subscribers()
    }

    /// Renders the source's next frame into a loaned sample and publishes it.
    ///
    /// Returns `Ok(None)` at the end of the source (nothing is sent). The frame id advances
    /// with every frame taken from the source, even when sending fails, so receivers see a
    /// failed send as a gap (a lost frame) rather than a silently renumbered stream.
    pub fn publish_from(&mut self, src: &mut dyn FrameSource) -> Result<Option<Published>, PublishError> {
        let source_layout = src.layout();
        if source_layout != self.layout {
            return Err(PublishError::LayoutMismatch { source_layout, publisher_layout: self.layout });
        }
        let sample =
            self.publisher.loan_slice_uninit(self.layout.payload_len()).map_err(PublishError::Loan)?;
        // Shared memory may hold an older frame: zero it so a lazy source never leaks stale bytes.
        let mut sample = sample.write_from_slice(&self.zeros);
        let payload = sample.payload_mut();
        let (color, depth) = payload.split_at_mut(self.layout.color_len());
        // Dropping an unsent sample returns the loan.
        let Some(meta) = src.next_into(color, depth)? else {
            return Ok(None);
        };
        let payload_crc32 = crc32fast::hash(sample.payload());

        let frame_id = self.next_frame_id;
        self.next_frame_id += 1;
        let ids = FrameIds { frame_id, stream_id: self.stream_id, run_id: self.run_id, payload_crc32 };
        *sample.user_header_mut() = meta.header(&self.layout, ids);
        sample.send().map_err(PublishError::Send)?;
        self.notify()?;
        Ok(Some(Published { frame_id, payload_crc32, stamp_ns: meta.stamp_ns }))
    }

    /// Sends exactly `header` and `payload`, unchecked: for replay and for tests that publish
    /// deliberately malformed frames. Payloads up to the layout's size are accepted; the frame
    /// id counter of [`Self::publish_from`] is not touched.
    pub fn publish_raw(&mut self, header: FrameHeader, payload: &[u8]) -> Result<(), PublishError> {
        let max = self.layout.payload_len();
        if payload.len() > max {
            return Err(PublishError::PayloadTooLarge { len: payload.len(), max });
        }
        let sample = self.publisher.loan_slice_uninit(payload.len()).map_err(PublishError::Loan)?;
        let mut sample = sample.write_from_slice(payload);
        *sample.user_header_mut() = header;
        sample.send().map_err(PublishError::Send)?;
        self.notify()
    }

    fn notify(&self) -> Result<(), PublishError> {
        self.notifier.notify_with_custom_event_id(FRAME_READY_EVENT).map(|_| ()).map_err(PublishError::Notify)
    }
}

#[cfg(test)]
mod tests {
    use std::sync::atomic::{AtomicU64, Ordering};

    use iceoryx2::port::listener::Listener;
    use iceoryx2::port::subscriber::Subscriber;

    use super::*;
    use crate::simple::{SimpleConfig, SimpleSource};

    fn unique_names() -> ServiceNames {
        static N: AtomicU64 = AtomicU64::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        ServiceNames::new(&format!("vigil/test-sensors-{}-{n}", std::process::id())).unwrap()
    }

    struct Rig {
        // Publisher first so its ports drop before the node.
        publisher: FramePublisher,
        subscriber: Subscriber<Ipc, [u8], FrameHeader>,
        listener: Listener<Ipc>,
        _node: Node<Ipc>,
    }

    fn rig(layout: FrameLayout) -> Rig {
        let node = NodeBuilder::new().create::<Ipc>().unwrap();
        let names = unique_names();
        let subscriber = frames_service(&node, &names).unwrap().subscriber_builder().create().unwrap();
        let listener = frames_ready_service(&node, &names).unwrap().listener_builder().create().unwrap();
        let publisher = FramePublisher::new(&node, &names, layout, 0xfeed, 42).unwrap();
        Rig { publisher, subscriber, listener, _node: node }
    }

    fn ready_events(l: &Listener<Ipc>) -> Vec<EventId> {
        let mut ids = Vec::new();
        l.try_wait(|a| ids.push(a.id)).unwrap();
        ids
    }

    #[test]
    fn publish_from_round_trip() {
        let cfg = SimpleConfig { width_px: 64, height_px: 48, frames: 3, seed: 3, fps: 30.0 };
        let mut src = SimpleSource::new(cfg).unwrap();
        let mut rig = rig(cfg.layout());
        assert_eq!(rig.publisher.subscriber_count(), 1);
        let reference = SimpleSource::new(cfg).unwrap();
        let l = cfg.layout();
        for i in 0..3u64 {
            let sent = rig.publisher.publish_from(&mut src).unwrap().unwrap();
            assert_eq!(sent.frame_id, i);
            assert_eq!(ready_events(&rig.listener), vec![FRAME_READY_EVENT]);
            let sample = rig.subscriber.receive().unwrap().unwrap();
            let h = *sample.user_header();
            let payload = sample.payload();
            assert_eq!(payload.len(), l.payload_len());
            assert_eq!(crc32fast::hash(payload), h.payload_crc32);
            assert_eq!(h.payload_crc32, sent.payload_crc32);
            // An independent render of frame i has the same bytes.
            let (mut c, mut d) = (vec![0u8; l.color_len()], vec![0u8; l.depth_len()]);
            let meta = reference.render(i, &mut c, &mut d).unwrap();
            assert_eq!(crc32fast::hash(&[c, d].concat()), h.payload_crc32);
            let mut expected = FrameHeader {
                frame_id: i,
                stream_id: 0xfeed,
                run_id: 42,
                stamp_ns: sent.stamp_ns,
                payload_crc32: sent.payload_crc32,
                depth_m_per_unit: 0.001,
                fx_px: meta.intrinsics.fx_px,
                fy_px: meta.intrinsics.fy_px,
                cx_px: meta.intrinsics.cx_px,
                cy_px: meta.intrinsics.cy_px,
                world_from_camera_translation_m: meta.world_from_camera.translation_m(),
                world_from_camera_quat_xyzw: meta.world_from_camera.quat_xyzw(),
                ..FrameHeader::default()
            };
            l.apply(&mut expected);
            assert_eq!(h, expected);
        }
        // End of source: nothing sent, counter unchanged.
        assert_eq!(rig.publisher.publish_from(&mut src).unwrap(), None);
        assert!(rig.subscriber.receive().unwrap().is_none());
        assert_eq!(rig.publisher.next_frame_id(), 3);
    }

    #[test]
    fn publish_raw_sends_exactly_what_it_is_given() {
        let layout = FrameLayout { width_px: 16, height_px: 8 };
        let mut rig = rig(layout);
        // A deliberately wrong header with a short payload.
        let header =
            FrameHeader { frame_id: 9, width_px: 9999, layout_version: 77, ..FrameHeader::default() };
        let payload: Vec<u8> = (0..100u8).collect();
        rig.publisher.publish_raw(header, &payload).unwrap();
        let sample = rig.subscriber.receive().unwrap().unwrap();
        assert_eq!(*sample.user_header(), header);
        assert_eq!(sample.payload(), &payload[..]);
        drop(sample);
        assert_eq!(ready_events(&rig.listener), vec![FRAME_READY_EVENT]);
        // Empty and full-size payloads work; larger ones are a typed error.
        rig.publisher.publish_raw(header, &[]).unwrap();
        assert!(rig.subscriber.receive().unwrap().unwrap().payload().is_empty());
        let full = vec![7u8; layout.payload_len()];
        rig.publisher.publish_raw(header, &full).unwrap();
        assert_eq!(rig.subscriber.receive().unwrap().unwrap().payload(), &full[..]);
        let big = vec![0u8; layout.payload_len() + 1];
        assert!(matches!(
            rig.publisher.publish_raw(header, &big),
            Err(PublishError::PayloadTooLarge { len, max }) if len == big.len() && max == layout.payload_len()
        ));
        assert_eq!(rig.publisher.next_frame_id(), 0);
    }

    #[test]
    fn layout_mismatch_is_typed() {
        let mut rig = rig(FrameLayout { width_px: 16, height_px: 8 });
        let mut src =
            SimpleSource::new(SimpleConfig { width_px: 32, height_px: 8, ..SimpleConfig::default() })
                .unwrap();
        assert!(matches!(rig.publisher.publish_from(&mut src), Err(PublishError::LayoutMismatch { .. })));
    }
}
