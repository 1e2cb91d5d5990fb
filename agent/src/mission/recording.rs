//! The mission's recording hooks (the `record` module): what each keyframe, detection, snapshot
//! and timer puts in the run log, kept apart so the pipeline code stays readable.

use super::*;

/// Starts the recorder; a recorder that cannot start is logged and the agent runs without.
pub(super) fn start_recorder(cfg: &AgentConfig) -> Recorder {
    let mut rc = cfg.record.clone();
    if !rc.raw_masks {
        // At or below fusion's byte a pixel is not fused.
        rc.mask_floor = crate::fusion::threshold_byte(cfg.fusion.likelihood_threshold);
    }
    let recorder = Recorder::spawn(rc).unwrap_or_else(|e| {
        error!("recording disabled: {e}");
        Recorder::disabled()
    });
    if cfg.record.record_logs
        && let Some(sender) = recorder.sender()
    {
        record::log_layer::install(sender);
    }
    recorder
}

impl State {
    pub(super) fn run_info(&self, run: &ipc_types::RunStatus) -> record::RunInfo {
        record::RunInfo {
            run: run.clone(),
            version: crate::VERSION.to_owned(),
            config: format!("{:#?}", self.cfg),
            service_prefix: self.names.prefix().to_owned(),
        }
    }

    pub(super) fn record_keyframe(&self, header: &FrameHeader, frame: &ValidFrame, keyframe: SharedKeyframe) {
        if self.recorder.recording() {
            let mut kf = KeyframeRecord::new(header, frame, keyframe);
            if self.registration.is_some() {
                // An unregistered run's own poses: below `odom`, which its alignment places.
                kf.parent_frame = record::RUN_FRAME;
            }
            self.recorder.try_record(RecordItem::Keyframe(Box::new(kf)));
        }
    }

    pub(super) fn record_detection(
        &self,
        header: &DetectionHeader,
        payload: &[u8],
        result: Result<usize, &str>,
    ) {
        if !self.recorder.recording() {
            return;
        }
        let outcome = match result {
            Ok(points) => DetectionOutcome::Fused { points: points as u64 },
            Err(reason) => DetectionOutcome::Refused { reason: reason.to_owned() },
        };
        self.recorder.try_record(RecordItem::Detection(Box::new(DetectionRecord {
            header: *header,
            masks: payload.to_vec(),
            queries: self.queries.to_vec(),
            outcome,
        })));
    }

    /// Status and cluster snapshot now.
    pub(super) fn record_snapshot(&self) {
        if !self.recorder.recording() {
            return;
        }
        let status = self.status();
        self.recorder.try_record(RecordItem::Clusters(status.clusters.clone()));
        self.recorder.try_record(RecordItem::Status(Box::new(status)));
    }

    /// Periodic status, clusters and map points.
    pub(super) fn record_tick(&mut self, now: Instant) {
        if !self.recorder.recording() {
            return;
        }
        let rc = &self.cfg.record;
        if rc.status_interval_s > 0.0
            && now.duration_since(self.last_record_status).as_secs_f64() >= rc.status_interval_s
        {
            self.last_record_status = now;
            self.record_snapshot();
        }
        if rc.map_points_interval_s > 0.0
            && now.duration_since(self.last_record_points).as_secs_f64() >= rc.map_points_interval_s
        {
            self.last_record_points = now;
            // One query per interval, in turn: collecting a map's points is not free.
            let texts = self.queries.to_vec();
            self.record_points_turn = self.record_points_turn.wrapping_add(1);
            if let Some(query) = texts.get(self.record_points_turn % texts.len().max(1)).cloned() {
                let Some(map) = self.fusion.map(&query) else { return };
                let all = map.clustered_points();
                let truncated = all.len().saturating_sub(rc.map_points_max) as u64;
                let points = all
                    .into_iter()
                    .take(rc.map_points_max)
                    .map(|(p, c)| ([p[0] as f32, p[1] as f32, p[2] as f32], c))
                    .collect();
                self.recorder.try_record(RecordItem::MapPoints(Box::new(record::MapPointsRecord {
                    query,
                    points,
                    truncated,
                })));
            }
        }
    }
}
