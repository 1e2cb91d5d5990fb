//! The mission's one entry point: every input the loop receives is an [`Event`], and
//! [`State::handle`] answers with the [`Effects`] the ports layer must carry out (a keyframe
//! notice to publish, a control reply, a new query set, change events). The ports layer only
//! moves bytes between iceoryx2 and these two types, so the in-process tests drive the mission
//! exactly as the loop does; what time it is comes from the mission's injected [`Clock`].
//!
//! The stage workers (change filter, VLM schedule, registration, vocabulary training) run on
//! their own threads inside the state; what they hand back is collected in one step and comes
//! in as [`Event::Outcomes`] (see `workers`). The recorder and the archive only take work.

use super::*;

/// One input to the mission.
#[derive(Debug)]
pub enum Event<'a> {
    /// A frame from the sensor: its header (copied out of shared memory) and payload.
    Frame {
        /// The header.
        header: FrameHeader,
        /// Colour then depth, as the header's offsets say.
        payload: &'a [u8],
    },
    /// A detection from the detector: its header and masks.
    Detection {
        /// The header.
        header: DetectionHeader,
        /// The masks, one per query.
        payload: &'a [u8],
    },
    /// A decoded control request from the CLI or the patrol runtime.
    Control(ControlRequest),
    /// What the stage workers handed back (collected by `State::collect_outcomes`).
    Outcomes(Outcomes),
    /// The tick: timed work (expiry, retried batches, periodic assessment, the VLM's
    /// end-of-run release, status line, recording), due by the mission's clock.
    Tick,
}

/// What the ports layer must do after an event.
#[derive(Debug, Default)]
pub struct Effects {
    /// A keyframe notice for the detector.
    pub keyframe: Option<KeyframeNotice>,
    /// The answer to a control request.
    pub reply: Option<ControlResponse>,
    /// A new query set for the detector.
    pub queries: Option<QuerySet>,
    /// Change events for the patrol runtime, in order.
    pub events: Vec<ipc_types::ChangeEvent>,
}

impl State {
    /// Handles one event; see the module docs.
    pub fn handle(&mut self, event: Event<'_>) -> Effects {
        let mut fx = Effects::default();
        match event {
            Event::Frame { header, payload } => {
                let started = std::time::Instant::now();
                fx.keyframe = self.on_frame(&header, payload);
                if fx.keyframe.is_some() {
                    self.latency.keyframe_notice.push(started.elapsed());
                }
            }
            Event::Detection { header, payload } => {
                let started = std::time::Instant::now();
                let now = self.clock.now();
                let result = self.fuse_detection(&header, payload, now);
                self.note_detection(&header, &result);
                match result {
                    Ok(points) => debug!(frame_id = header.frame_id, points, "detection fused"),
                    Err(reason) => {
                        debug!(frame_id = header.frame_id, reason = reason.name(), "detection refused")
                    }
                }
                self.record_detection(&header, payload, result.map_err(|r| r.name()));
                self.latency.detection_fused.push(started.elapsed());
            }
            Event::Control(request) => {
                debug!(?request, "control request");
                let (reply, queries) = self.on_control(request);
                (fx.reply, fx.queries) = (Some(reply), queries);
            }
            Event::Outcomes(o) => self.on_outcomes(o),
            Event::Tick => {
                let now = self.clock.now();
                self.fusion.tick(now);
                self.change_tick(now);
                self.maybe_status_line(now);
                self.record_tick(now);
            }
        }
        fx.events = std::mem::take(&mut self.events_out);
        fx
    }
}
