//! The mission's iceoryx2 ports and the thin layer that moves bytes between them and the
//! mission's state: frames in, detections in, events out, control requests answered, and the
//! wake-up events beside them (the agent waits on `frames/ready`, `detections/ready` and
//! `control/ready`; it notifies `keyframes/ready` after notices and `control/answered` after
//! answers, so neither the detector nor a client polls).

use super::*;

/// The ports of one mission.
pub(super) struct Ports {
    pub(super) frames: Subscriber<Ipc, [u8], FrameHeader>,
    pub(super) frames_ready: Listener<Ipc>,
    pub(super) keyframes: Publisher<Ipc, KeyframeNotice, ()>,
    pub(super) queries: Publisher<Ipc, QuerySet, ()>,
    pub(super) detections: Subscriber<Ipc, [u8], DetectionHeader>,
    pub(super) control: Server<Ipc, [u8], (), [u8], ()>,
    pub(super) events: Publisher<Ipc, ipc_types::ChangeEvent, ()>,
    pub(super) detections_ready: Listener<Ipc>,
    pub(super) control_ready: Listener<Ipc>,
    pub(super) keyframes_ready: Notifier<Ipc>,
    pub(super) control_answered: Notifier<Ipc>,
    pub(super) events_ready: Notifier<Ipc>,
}

pub(super) fn cleanup_dead_nodes(node: &Node<Ipc>) {
    let (cleanups, failed_cleanups) = services::cleanup_dead_nodes(node);
    if cleanups > 0 || failed_cleanups > 0 {
        info!(cleanups, failed_cleanups, "removed stale iceoryx2 resources of dead nodes");
    }
}

pub(super) fn open_ports(node: &Node<Ipc>, names: &ServiceNames) -> Result<Ports, MissionError> {
    let frames = services::frames_service(node, names)?
        .subscriber_builder()
        .buffer_size(FRAMES_SUBSCRIBER_BUFFER)
        .create()
        .map_err(iox("frames subscriber"))?;
    let frames_ready = services::frames_ready_service(node, names)?
        .listener_builder()
        .create()
        .map_err(iox("frames listener"))?;
    let keyframes = services::keyframes_service(node, names)?
        .publisher_builder()
        .create()
        .map_err(iox("keyframes publisher"))?;
    let queries = services::queries_service(node, names)?
        .publisher_builder()
        .create()
        .map_err(iox("queries publisher"))?;
    let detections = services::detections_service(node, names)?
        .subscriber_builder()
        .buffer_size(services::DETECTIONS_SUBSCRIBER_BUFFER)
        .create()
        .map_err(iox("detections subscriber"))?;
    let control = services::control_service(node, names)?
        .server_builder()
        .initial_max_slice_len(4096)
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .create()
        .map_err(iox("control server"))?;
    let events = services::events_service(node, names)?
        .publisher_builder()
        .create()
        .map_err(iox("events publisher"))?;
    let detections_ready = services::detections_ready_service(node, names)?
        .listener_builder()
        .create()
        .map_err(iox("detections listener"))?;
    let control_ready = services::control_ready_service(node, names)?
        .listener_builder()
        .create()
        .map_err(iox("control listener"))?;
    let keyframes_ready = services::keyframes_ready_service(node, names)?
        .notifier_builder()
        .create()
        .map_err(iox("keyframes notifier"))?;
    let control_answered = services::control_answered_service(node, names)?
        .notifier_builder()
        .create()
        .map_err(iox("control answered notifier"))?;
    let events_ready = services::events_ready_service(node, names)?
        .notifier_builder()
        .create()
        .map_err(iox("events notifier"))?;
    Ok(Ports {
        frames,
        frames_ready,
        keyframes,
        queries,
        detections,
        control,
        events,
        detections_ready,
        control_ready,
        keyframes_ready,
        control_answered,
        events_ready,
    })
}

impl Ports {
    /// Takes every waiting frame. Each sample is released before the next is taken.
    pub(super) fn drain_frames(&self, state: &mut State) {
        loop {
            match self.frames.receive() {
                Ok(Some(sample)) => {
                    // Copy the header out of shared memory first: validation then works on
                    // values the producer can no longer change underneath us.
                    let header = *sample.user_header();
                    let fx = state.handle(Event::Frame { header, payload: sample.payload() });
                    self.apply(state, fx);
                }
                Ok(None) => return,
                Err(e) => {
                    state.counters.receive_errors += 1;
                    if state.counters.receive_errors.is_power_of_two() {
                        error!(count = state.counters.receive_errors, "frame receive failed: {e:?}");
                    }
                    return;
                }
            }
        }
    }

    /// Takes every waiting detection message and fuses the valid ones.
    pub(super) fn drain_detections(&self, state: &mut State) {
        loop {
            match self.detections.receive() {
                Ok(Some(sample)) => {
                    let header = *sample.user_header();
                    let fx = state.handle(Event::Detection { header, payload: sample.payload() });
                    self.apply(state, fx);
                }
                Ok(None) => return,
                Err(e) => {
                    warn!("detection receive failed: {e:?}");
                    return;
                }
            }
        }
    }

    /// The stage workers' outcomes decided on, then what they produced sent out.
    pub(super) fn outcomes(&self, state: &mut State) {
        let outcomes = state.collect_outcomes();
        let fx = state.handle(Event::Outcomes(outcomes));
        self.apply(state, fx);
    }

    /// The tick's timed work, then what it produced sent out.
    pub(super) fn tick(&self, state: &mut State) {
        let fx = state.handle(Event::Tick);
        self.apply(state, fx);
    }

    /// Carries out what the mission asked for, except a control reply (answered to its
    /// request by [`Self::serve_control`]): the keyframe notice, a new query set, and the change
    /// events (then their subscribers are woken once).
    fn apply(&self, state: &mut State, fx: Effects) {
        if let Some(notice) = fx.keyframe {
            match self.keyframes.send_copy(notice) {
                Ok(_) => {
                    // A wake-up carries no data: a failed one only delays the detector until its
                    // own timeout.
                    if let Err(e) = self.keyframes_ready.notify() {
                        debug!("keyframes/ready not notified: {e:?}");
                    }
                }
                Err(e) => {
                    state.counters.notice_publish_failures += 1;
                    warn!("keyframe notice not published: {e:?}");
                }
            }
        }
        if let Some(set) = fx.queries
            && let Err(e) = self.queries.send_copy(set)
        {
            warn!("query set not published: {e:?}");
        }
        let mut sent = 0;
        for e in fx.events {
            match self.events.send_copy(e) {
                Ok(_) => {
                    state.events_published += 1;
                    sent += 1;
                }
                Err(err) => {
                    state.events_failed += 1;
                    if state.events_failed.is_power_of_two() {
                        warn!(failed = state.events_failed, "change event not published: {err:?}");
                    }
                }
            }
        }
        if sent > 0
            && let Err(e) = self.events_ready.notify()
        {
            debug!("events/ready not notified: {e:?}");
        }
    }

    /// Answers every waiting control request, then wakes the clients once.
    pub(super) fn serve_control(&self, state: &mut State) {
        if self.answer_control(state) > 0
            && let Err(e) = self.control_answered.notify()
        {
            debug!("control/answered not notified: {e:?}");
        }
    }

    /// Answers every waiting control request; returns how many were taken.
    fn answer_control(&self, state: &mut State) -> usize {
        let mut taken = 0;
        loop {
            let request = match self.control.receive() {
                Ok(Some(r)) => r,
                Ok(None) => return taken,
                Err(e) => {
                    warn!("control receive failed: {e:?}");
                    return taken;
                }
            };
            taken += 1;
            let response = match decode::<ControlRequest>(request.payload()) {
                Ok(req) => {
                    let mut fx = state.handle(Event::Control(req));
                    let reply = fx.reply.take();
                    self.apply(state, fx);
                    reply.unwrap_or_else(|| ControlResponse::Error(ControlError::Internal("no reply".into())))
                }
                Err(e) => ControlResponse::Error(ControlError::BadRequest(e.to_string())),
            };
            let bytes = match encode(&response) {
                Ok(b) => b,
                Err(e) => match encode(&ControlResponse::Error(ControlError::Internal(e.to_string()))) {
                    Ok(b) => b,
                    Err(_) => continue,
                },
            };
            match request.loan_slice_uninit(bytes.len()) {
                Ok(slot) => {
                    if let Err(e) = slot.write_from_slice(&bytes).send() {
                        warn!("control response not sent: {e:?}");
                    }
                }
                Err(e) => warn!("control response of {} bytes not loaned: {e:?}", bytes.len()),
            }
        }
    }
}
