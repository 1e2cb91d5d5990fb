//! Control requests the mission answers itself: runs (start and stop, with the archive), queries
//! and the baseline a patrol is compared with.

use super::*;

impl State {
    /// Handles one control request. Returns the response and, for a query change, the new set
    /// to publish.
    pub(super) fn on_control(&mut self, request: ControlRequest) -> (ControlResponse, Option<QuerySet>) {
        let fail = |e: ControlError| (ControlResponse::Error(e), None);
        match request {
            ControlRequest::GetStatus => (ControlResponse::Status(Box::new(self.status())), None),
            ControlRequest::StartRun { kind: ipc_types::RunKind::Baseline, unregistered: true, .. } => {
                fail(ControlError::BadRequest(
                    "a baseline defines its site's frame: only a patrol can be unregistered".into(),
                ))
            }
            ControlRequest::StartRun { kind, site, baseline, unregistered } => {
                // A start that fails changes nothing: the last run stays the last one, with its
                // clusters, verdicts, evidence and registration.
                let run = match self.runs.start(kind, &site, baseline) {
                    Ok(run) => run,
                    Err(e) => return fail(e),
                };
                let registration = match self.new_registration(&run, unregistered) {
                    Ok(r) => r,
                    Err(e) => {
                        self.runs.abort();
                        warn!(run = %run.name, "run not started: {e}");
                        return fail(e);
                    }
                };
                if let Err(e) = self.start_archive(&run) {
                    // Without its archive a baseline is useless and a patrol cannot be
                    // compared: refuse the run.
                    self.runs.abort();
                    error!(run = %run.name, "run not started: {e}");
                    return fail(if e.is_storage_full() {
                        ControlError::InsufficientStorage(format!("run archive: {e}"))
                    } else {
                        ControlError::Internal(format!("run archive: {e}"))
                    });
                }
                self.registration = registration;
                self.alignment_recorded = None;
                self.detections_run = [0; 2];
                self.detection_last_refusal = None;
                self.run_started_at = self.clock.now();
                // A patrol's first periodic assessment is one interval after its start, not
                // wherever the agent's own timer (running since boot) happens to be.
                self.last_assessment = self.run_started_at;
                self.baseline_warning = run.baseline.as_ref().and_then(|b| self.baseline_note(&run.site, b));
                if let Some(w) = &self.baseline_warning {
                    warn!(run = %run.name, "{w}");
                }
                // Keyframes and maps are per run: the new run keeps its own views.
                self.selector = KeyframeSelector::new(self.cfg.keyframes.clone());
                self.fusion.reset();
                self.trim_heap("the previous run's maps dropped");
                info!(run = %run.name, run_id = run.run_id, ?kind, baseline = ?run.baseline, unregistered, "run started");
                self.post_run_log_open = false;
                self.recorder.start_run(self.run_info(&run));
                (ControlResponse::Ok { message: format!("started {}", run.name), run: Some(run) }, None)
            }
            ControlRequest::StopRun => match self.runs.stop() {
                Ok(run) => {
                    self.selector = KeyframeSelector::new(self.cfg.keyframes.clone());
                    let late = self.fusion.end_run();
                    if late > 0 {
                        debug!(run = %run.name, keyframes = late, "keyframes without their detection at the stop: dropped");
                    }
                    // The archive writes what is queued (bounded) before the change filter reads it.
                    let archived = self.archive.take().and_then(|w| w.finish(self.clock.wall_ms()));
                    let mut message = format!("stopped {}", run.name);
                    if let Some(m) = &archived {
                        message.push_str(&format!(
                            "; {} keyframes archived, {} lost",
                            m.keyframes, m.keyframes_lost
                        ));
                    }
                    message.push_str(&self.stop_registration(&run, archived.as_ref()));
                    if run.kind == ipc_types::RunKind::Patrol {
                        let n = self.queue_assessment(&run, true);
                        message.push_str(&format!("; {n} clusters queued for the change filter"));
                    }
                    info!(run = %run.name, keyframes = run.keyframes, "run stopped: {message}");
                    self.record_snapshot();
                    self.recorder.stop_run();
                    // A patrol's log stays open until its verdicts are in
                    // (`maybe_finish_post_run_log`); a baseline has nothing more to record.
                    if run.kind == ipc_types::RunKind::Patrol && self.worker.is_some() {
                        self.post_run_log_open = true;
                    } else {
                        self.recorder.finish_run();
                        self.trim_heap("run log finished");
                    }
                    (ControlResponse::Ok { message, run: Some(run) }, None)
                }
                Err(e) => fail(e),
            },
            ControlRequest::ListClusters { query, offset, limit } => {
                let run_id = self.runs.current_or_last().map_or(0, |r| r.run_id);
                let limit = limit.min(ipc_types::control::MAX_CLUSTERS_PER_PAGE) as usize;
                let (mut clusters, total) =
                    self.fusion.cluster_page(run_id, query.as_deref(), offset as usize, limit);
                clusters.iter_mut().for_each(|c| self.verdicts.annotate(c));
                (ControlResponse::Clusters { total, clusters }, None)
            }
            ControlRequest::SetQueries { texts } => match next_query_set(&self.queries, &texts) {
                Ok(set) => {
                    // Kept with the archive: a restarted agent restores and re-publishes it.
                    if let Err(e) = crate::archive::save_queries(&self.cfg.archive.data_dir, &set) {
                        self.queries_save_failed += 1;
                        warn!("query set not saved (a restarted agent would not restore it): {e}");
                    }
                    self.queries = set;
                    self.fusion.set_queries(&set);
                    info!(version = set.version, queries = ?set.to_vec(), "query set changed");
                    (
                        ControlResponse::Ok {
                            message: format!("query set version {}", set.version),
                            run: None,
                        },
                        Some(set),
                    )
                }
                Err(e) => fail(e),
            },
        }
    }

    /// A warning when the baseline a patrol is compared with was only partly archived
    /// (keyframes lost to the disk budget, a full queue or write errors): the comparison then
    /// has blind spots where the baseline saw the place but kept no keyframe.
    pub(super) fn baseline_note(&self, site: &str, baseline: &str) -> Option<String> {
        let m = list_runs(&self.cfg.archive.data_dir)
            .into_iter()
            .find(|m| m.site == site && m.name == baseline)?;
        let seen = m.keyframes + m.keyframes_lost;
        // A damaged index (a torn or overwritten line): those keyframes cannot be used.
        let bad_lines = crate::archive::ArchivedRun::open(&self.cfg.archive.data_dir, site, baseline)
            .map_or(0, |r| r.bad_lines);
        let mut notes = Vec::new();
        if m.keyframes_lost > 0 {
            notes.push(format!(
                "baseline {baseline} is only partly archived: {} of {seen} keyframes kept ({} lost); places it saw without keeping a keyframe read as unseen",
                m.keyframes, m.keyframes_lost
            ));
        }
        if m.stopped_ms.is_none() {
            notes.push(format!(
                "baseline {baseline} was interrupted (the agent stopped before the run did): it covers only what it saw until then"
            ));
        }
        if bad_lines > 0 {
            notes.push(format!(
                "baseline {baseline}: {bad_lines} unreadable lines in its keyframe index, those keyframes are not used"
            ));
        }
        (!notes.is_empty()).then(|| notes.join("; "))
    }

    /// Opens the run's keyframe archive.
    pub(super) fn start_archive(
        &mut self,
        run: &ipc_types::RunStatus,
    ) -> Result<(), crate::archive::ArchiveError> {
        if let Some(old) = self.archive.take() {
            old.finish(self.clock.wall_ms());
        }
        let w = ArchiveWriter::start(
            &self.cfg.archive,
            RunManifest {
                version: ARCHIVE_VERSION,
                run_id: run.run_id,
                name: run.name.clone(),
                site: run.site.clone(),
                kind: run.kind,
                baseline: run.baseline.clone(),
                started_ms: self.clock.wall_ms(),
                stopped_ms: None,
                keyframes: 0,
                keyframes_lost: 0,
            },
        )?;
        self.archive_counters = Some(w.counters().clone());
        self.archive = Some(w);
        Ok(())
    }
}
