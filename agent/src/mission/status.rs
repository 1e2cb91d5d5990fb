//! The mission's status: the snapshot the control service and the API return, the warnings it
//! raises, and the periodic status line.

use super::*;

impl State {
    pub(super) fn status(&self) -> AgentStatus {
        // Each stage reports its own bounds and counters; the mission adds what it owns (the
        // batches waiting for the worker, local VLM decisions, the event and notice ports).
        let mut bounded = vec![self.selector.fill(), self.tracker.fill(), self.runs.fill()];
        bounded.push(self.fusion.join_fill());
        bounded.push(self.fusion.store_fill());
        bounded.extend(self.archive.as_ref().map(ArchiveWriter::fill));
        bounded.extend(self.archive_counters.as_ref().map(|c| c.disk_fill(self.cfg.archive.max_bytes)));
        if let Some(w) = &self.worker {
            let (len, cap) = w.fill();
            bounded.push(QueueFill::new(
                "change_queue_batches",
                len + self.pending_batches.len() as u64,
                (cap + MAX_PENDING_BATCHES) as u64,
                self.batches_dropped,
            ));
            bounded.push(w.counters().cache_fill(self.cfg.archive.cache_bytes));
        }
        let vlm = self.vlm.as_ref().map(crate::vlm::Scheduler::stats);
        if let Some(st) = &vlm {
            let mut fill = st.queue_fill();
            fill.dropped += self.vlm_refused;
            bounded.push(fill);
        }
        bounded.push(self.verdicts.fill());
        let run_id = self.runs.current_or_last().map_or(0, |r| r.run_id);
        let (mut clusters, clusters_total) = self.fusion.cluster_status(run_id);
        clusters.iter_mut().for_each(|c| self.verdicts.annotate(c));
        let mut counters = self.fusion.counters();
        for (name, count) in [
            ("keyframe_notice_publish_failures", self.counters.notice_publish_failures),
            ("frame_receive_errors", self.counters.receive_errors),
            ("frames_outside_run", self.counters.frames_outside_run),
        ] {
            counters.push(CounterEntry { name: name.into(), count });
        }
        counters.extend(self.archive_counters.iter().flat_map(|c| c.entries()));
        counters.extend(self.worker.iter().flat_map(|w| w.counters().entries()));
        if let Some(st) = &vlm {
            counters.extend(st.entries());
            for (name, count) in [
                ("vlm_answers_orphaned", self.vlm_orphaned),
                ("vlm_refused_decided_locally", self.vlm_refused),
                ("vlm_evicted_decided_locally", self.vlm_evicted_local),
                ("vlm_unanswered_decided_locally", self.vlm_unanswered_local),
                ("vlm_verdicts_after_restart", self.vlm_late),
                ("vlm_late_verdicts_not_written", self.vlm_late_not_written),
            ] {
                counters.push(CounterEntry { name: name.into(), count });
            }
        }
        counters.push(CounterEntry { name: "queries_save_failed".into(), count: self.queries_save_failed });
        counters.push(CounterEntry { name: "heap_trims".into(), count: self.heap_trims[0] });
        counters.push(CounterEntry { name: "heap_trim_us_total".into(), count: self.heap_trims[1] });
        counters.extend(crate::memory::entries());
        counters.push(CounterEntry { name: "run_detections_fused".into(), count: self.detections_run[0] });
        counters.push(CounterEntry { name: "run_detections_refused".into(), count: self.detections_run[1] });
        counters.push(CounterEntry { name: "change_events_published".into(), count: self.events_published });
        counters.push(CounterEntry { name: "change_events_failed".into(), count: self.events_failed });
        counters.extend(self.latency.keyframe_notice.entries("keyframe_notice"));
        counters.extend(self.latency.detection_fused.entries("detection_fused"));
        let (record_fill, record_counters) = self.recorder.fill();
        bounded.push(record_fill);
        counters.extend(record_counters);
        self.registration_status(&mut bounded, &mut counters);
        let mut status = snapshot(
            &self.counters,
            Extra {
                service_prefix: self.names.prefix().to_owned(),
                frames_lost: self.tracker.lost,
                streams_seen: self.tracker.streams_seen,
                queries: (self.queries.version, self.queries.to_vec()),
                run: self.runs.current_or_last().cloned(),
                bounded,
                counters,
                fusion: self.fusion.query_fill(),
                clusters,
                clusters_total,
                warnings: self.warnings(),
            },
        );
        status.registration = self.registration.as_ref().map(OnlineRegistration::report);
        status
    }

    /// What the operator must know now (status, status line, CLI).
    pub(super) fn warnings(&self) -> Vec<String> {
        let mut w = Vec::new();
        let [fused, refused] = self.detections_run;
        if let Some(run) = self.runs.current_or_last()
            && fused == 0
            && refused >= DETECTIONS_REFUSED_ALERT
        {
            let why = match self.detection_last_refusal {
                Some((crate::fusion::JoinReject::QueryVersion, v)) => format!(
                    ": the detector answers query set v{v}, the agent's is v{} (set the queries again)",
                    self.queries.version
                ),
                Some((r, _)) => format!(": {}", r.name()),
                None => String::new(),
            };
            w.push(format!("run {}: every detection refused ({refused} of {refused}){why}", run.name));
        }
        if let Some(note) = &self.baseline_warning {
            w.push(note.clone());
        }
        let silent_after = self.cfg.ingest.sensor_silent_after_s;
        if let Some(run) = self.runs.active()
            && silent_after > 0.0
        {
            // Since the last frame, or since the start when none came in this run.
            let since = match self.last_frame_at {
                Some(t) if t > self.run_started_at => t,
                _ => self.run_started_at,
            };
            let silent = self.clock.now().saturating_duration_since(since).as_secs_f64();
            if silent >= silent_after {
                let last = self.last_frame_at.filter(|t| *t > self.run_started_at).map_or_else(
                    || " since the run started".to_owned(),
                    |_| format!(" (last: frame {:?})", self.counters.last_frame.map_or(0, |f| f.1)),
                );
                w.push(format!(
                    "run {}: no frame from the sensor for {silent:.0} s{last}: is it frozen, dead or unplugged?",
                    run.name
                ));
            }
        }
        if let Some(run) = self.runs.active()
            && let Some(c) = &self.archive_counters
        {
            let failed = c.write_errors.load(Ordering::Relaxed);
            if failed > 0 {
                w.push(format!(
                    "run {}: {failed} keyframes not archived: the disk refused the writes (full?)",
                    run.name
                ));
            }
        }
        let rec = self.recorder.stats();
        if let Some(paused) = rec.paused_s {
            w.push(format!(
                "recording paused for {paused:.0} s: the disk refused a write (full?); {} items held (images dropped first), resumes when there is room",
                rec.queue_len
            ));
        }
        w
    }

    /// Registration's counters and bound fills for status.
    pub(super) fn registration_status(&self, bounded: &mut Vec<QueueFill>, counters: &mut Vec<CounterEntry>) {
        for (name, v) in [
            "registration_vocabularies_saved",
            "registration_vocabularies_failed",
            "registration_vocabularies_skipped",
        ]
        .iter()
        .zip(self.vocabularies)
        .chain(
            ["registration_archive_saved", "registration_archive_failed"]
                .iter()
                .zip(self.registrations_archived),
        ) {
            counters.push(CounterEntry { name: (*name).into(), count: v });
        }
        if let Some(r) = &self.registration {
            bounded.extend(r.fills());
            counters.extend(r.counters());
        }
    }

    pub(super) fn maybe_status_line(&mut self, now: Instant) {
        let interval = self.cfg.status.interval_s;
        if interval > 0.0 && now.duration_since(self.last_status_line).as_secs_f64() >= interval {
            self.counters.update_rates(now, interval.min(1.0));
            self.last_status_line = now;
            info!("status: {}", status_line(&self.status()));
        } else {
            self.counters.update_rates(now, interval.clamp(1.0, 5.0));
        }
    }
}
