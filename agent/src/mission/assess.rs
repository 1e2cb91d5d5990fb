//! The change filter's side of the mission: clusters of a stopped (or live) patrol queued for
//! assessment, batches handed to the worker, verdicts and VLM answers turned into events, and the
//! late verdicts of jobs reloaded after a restart.

use super::*;

impl State {
    /// Snapshots the run's hypotheses (all, or those new or grown since their last
    /// assessment) into a batch for the change worker; returns how many clusters it holds.
    pub(super) fn queue_assessment(&mut self, run: &ipc_types::RunStatus, all: bool) -> usize {
        let Some(baseline) = run.baseline.clone() else { return 0 };
        // An unregistered patrol's archive keeps its own poses: the change filter puts them into
        // the baseline's frame with the newest alignment (refinements since fusion included).
        let frame = match &self.registration {
            None => RunFrame::default(),
            Some(r) => match r.transform() {
                Some(t) => RunFrame { baseline_from_run: Some(WorldFromCamera::from_rigid(&t)) },
                None => {
                    debug!(run = %run.name, "unaligned run: nothing to compare with the baseline yet");
                    return 0;
                }
            },
        };
        let jobs: Vec<ClusterJob> = self
            .fusion
            .hypotheses()
            .into_iter()
            .filter(|(q, s, _)| all || self.verdicts.needs_assessment(run.run_id, q, s))
            .map(|(query, summary, _)| ClusterJob {
                voxels: self.fusion.cluster_voxels(&query, summary.cluster_id),
                views: self.fusion.views(&summary),
                query,
                summary,
                want_evidence: true,
            })
            .collect();
        let n = jobs.len();
        if n == 0 {
            return 0;
        }
        let batch = Batch {
            data_dir: self.cfg.archive.data_dir.clone(),
            run_id: run.run_id,
            site: run.site.clone(),
            run: run.name.clone(),
            baseline,
            frame,
            jobs,
        };
        if self.pending_batches.len() >= MAX_PENDING_BATCHES {
            // The oldest waiting batch goes; its clusters are snapshotted again later (they
            // have no verdict yet, so the next assessment round includes them).
            self.pending_batches.pop_front();
            self.batches_dropped += 1;
            warn!(
                dropped = self.batches_dropped,
                "change filter backlog full: oldest batch dropped, re-sent later"
            );
        }
        self.pending_batches.push_back(batch);
        self.submit_pending();
        n
    }

    pub(super) fn submit_pending(&mut self) {
        let Some(worker) = &self.worker else { return };
        while let Some(b) = self.pending_batches.pop_front() {
            if let Err(b) = worker.submit(b) {
                self.pending_batches.push_front(*b);
                break;
            }
        }
    }

    /// Change-filter housekeeping on each tick: queued batches, periodic assessment of a
    /// running patrol, the VLM's end-of-run release. Outcomes come as [`Event::Outcomes`].
    pub(super) fn change_tick(&mut self, now: Instant) {
        self.submit_pending();
        let interval = self.cfg.change.interval_s;
        if interval > 0.0 && now.duration_since(self.last_assessment).as_secs_f64() >= interval {
            self.last_assessment = now;
            if let Some(run) = self.runs.active().cloned()
                && run.kind == ipc_types::RunKind::Patrol
                && self.pending_batches.is_empty()
                && self.worker.as_ref().is_some_and(ChangeWorker::idle)
            {
                self.queue_assessment(&run, false);
            }
        }
        if let Some(vlm) = &self.vlm
            && self.cfg.vlm.mode == crate::vlm::Mode::EndOfRun
            && self.runs.active().is_none()
        {
            vlm.release();
        }
    }

    /// A query's index in the active set, as events carry it.
    fn query_index(&self, q: &str) -> u32 {
        (0..self.queries.len()).position(|i| self.queries.get(i) == Some(q)).unwrap_or(0) as u32
    }

    /// The change filter's assessments: verdicts (recorded with their evidence), VLM jobs for
    /// the clusters the prefilter cannot decide, and an event for each verdict that changed.
    pub(super) fn on_assessed(&mut self, outcomes: Vec<crate::change::worker::Outcome>, stamp: u64) {
        for o in outcomes {
            if let Err(e) = &o.assessment {
                debug!(cluster = o.summary.cluster_id, "cluster not assessed: {e}");
            }
            // Clusters the prefilter could not decide go to the VLM with their evidence. One the
            // VLM will not be asked about (no evidence composed, its queue refused it) is
            // decided by the local scorer, as without a VLM: never left undecided.
            let mut asked = false;
            if let (Some(vlm), Ok(a)) = (&self.vlm, &o.assessment)
                && !(a.prefilter_confident && self.cfg.change.prefilter_skips_vlm)
                && !o.evidence.is_empty()
            {
                let score = a.prefilter.score;
                let uncertainty =
                    if score.is_finite() { 1.0 - (2.0 * f64::from(score) - 1.0).abs() } else { 1.0 };
                let priority = (1.0 + o.summary.voxels as f64).ln()
                    * f64::from(o.summary.mean_likelihood)
                    * (0.5 + uncertainty);
                let finite = |x: f32| x.is_finite().then_some(x);
                let context = crate::vlm::JobContext {
                    run: self
                        .runs
                        .current_or_last()
                        .filter(|r| r.run_id == o.run_id)
                        .map(|r| r.name.clone())
                        .unwrap_or_default(),
                    query_index: self.query_index(&o.query),
                    centroid_m: o.summary.centroid_m,
                    min_m: o.summary.min_m,
                    max_m: o.summary.max_m,
                    voxels: o.summary.voxels as u64,
                    local_likelihood: finite(a.local_likelihood),
                    prefilter_score: finite(a.prefilter.score),
                    prefilter: crate::verdicts::prefilter_name(a.decision).to_owned(),
                };
                let job = crate::vlm::ClusterJob {
                    run_id: o.run_id,
                    cluster_id: o.summary.cluster_id,
                    query: o.query.clone(),
                    priority,
                    prompt: String::new(),
                    views: o.evidence.clone(),
                    context: Some(context),
                };
                match vlm.submit(job) {
                    Ok(_) => asked = true,
                    Err(e) => {
                        self.vlm_refused += 1;
                        debug!(
                            cluster = o.summary.cluster_id,
                            "VLM job not queued, the local scorer decides: {e}"
                        );
                    }
                }
            }
            // Every assessment is recorded with its evidence (the log shows the latest one, as
            // status does); an event goes out when the state changed.
            let (v, changed) = self.verdicts.apply(&o, &self.cfg.change, asked);
            self.recorder.try_record(RecordItem::Verdict(record::Verdict::of(
                o.summary.cluster_id,
                &o.query,
                &v,
                true,
            )));
            for jpeg in &o.evidence {
                self.recorder.try_record(RecordItem::EvidenceImage(Box::new(record::EvidenceImage {
                    cluster_id: o.summary.cluster_id,
                    query: o.query.clone(),
                    jpeg: jpeg.clone(),
                })));
            }
            if changed {
                self.events_out.push(change_event(
                    o.run_id,
                    &o.query,
                    self.query_index(&o.query),
                    &o.summary,
                    &v,
                    stamp,
                ));
                debug!(cluster = o.summary.cluster_id, query = %o.query, state = ?v.state, by = v.decided_by, "verdict");
            }
        }
    }

    /// The VLM's results: each cluster decided by its votes (or by the local scorer when the VLM
    /// answered none of its views or its job was evicted), recorded, and announced when its
    /// verdict changed; a result of a job reloaded after a restart becomes a late verdict.
    pub(super) fn on_answered(&mut self, results: Vec<crate::vlm::ClusterResult>, stamp: u64) {
        for r in results {
            let threshold = self.cfg.change.threshold;
            // Pushed out of the full VLM queue: the local scorer decides, as without a VLM.
            let evicted = r.status == crate::vlm::ClusterStatus::Evicted;
            if !evicted && r.status != crate::vlm::ClusterStatus::Completed {
                debug!(cluster = r.cluster_id, status = ?r.status, "VLM job not completed: cluster stays unverified");
                continue;
            }
            for x in &r.exchanges {
                self.recorder.try_record(RecordItem::VlmExchange(Box::new(record::VlmExchange {
                    cluster_id: Some(r.cluster_id),
                    model: x.model.clone(),
                    url: x.url.clone(),
                    prompt: x.prompt.clone(),
                    answer: x.raw_answer.clone().unwrap_or_default(),
                    latency_s: x.latency_ms as f64 / 1000.0,
                    ok: x.answer.is_some(),
                    error: x.error.clone(),
                })));
            }
            let decided = if evicted {
                let d = self.verdicts.decide_locally(r.run_id, &r.query, r.cluster_id, threshold);
                self.vlm_evicted_local += u64::from(d.is_some());
                d
            } else {
                let d = self.verdicts.apply_vlm(r.run_id, &r.query, r.cluster_id, &r.answers, threshold);
                if let Some((v, _)) = &d
                    && v.vlm_votes[1] == 0
                {
                    self.vlm_unanswered_local += 1;
                    let errors: Vec<&str> = r.exchanges.iter().filter_map(|x| x.error.as_deref()).collect();
                    info!(cluster = r.cluster_id, query = %r.query, state = ?v.state, "the VLM answered none of the cluster's views, the local scorer decides: {errors:?}");
                }
                d
            };
            let Some((v, changed)) = decided else {
                // Assessed by the agent process before a restart (its job came back from
                // disk): decided from the job's context, announced and written down.
                if !evicted && let Some(ctx) = &r.context {
                    self.late_verdict(&r, ctx, threshold, stamp);
                    continue;
                }
                // Its cluster is gone (verdict evicted), or it was decided meanwhile: the
                // exchange is recorded above, the answer counted.
                self.vlm_orphaned += u64::from(!evicted);
                debug!(cluster = r.cluster_id, run = r.run_id, "VLM answer for a cluster no longer held");
                continue;
            };
            self.recorder.try_record(RecordItem::Verdict(record::Verdict::of(
                r.cluster_id,
                &r.query,
                &v,
                false,
            )));
            if changed
                && v.assessment.is_some()
                && let Some(s) = self.fusion.hypothesis(&r.query, r.cluster_id)
            {
                self.events_out.push(change_event(
                    r.run_id,
                    &r.query,
                    self.query_index(&r.query),
                    &s,
                    &v,
                    stamp,
                ));
            }
        }
    }

    /// Finishes a stopped patrol's run log once every verdict of it has been handed to the
    /// recorder: both workers were idle before their outcomes were taken, and no VLM job was
    /// queued since.
    pub(super) fn maybe_finish_post_run_log(&mut self, change_idle: bool, vlm_idle: bool) {
        // Jobs queued in this tick keep the log open until they are answered.
        let vlm_still_idle = self.vlm.as_ref().is_none_or(|v| {
            let st = v.stats();
            st.queue_depth == 0 && st.in_flight == 0
        });
        let change_idle = change_idle && self.pending_batches.is_empty();
        if self.post_run_log_open && change_idle && vlm_idle && vlm_still_idle && self.runs.active().is_none()
        {
            // Every verdict of the stopped patrol has been handed to the recorder; a last
            // snapshot shows the clusters with their verdicts.
            self.post_run_log_open = false;
            self.record_snapshot();
            self.recorder.finish_run();
            self.trim_heap("patrol verdicts done");
        }
    }

    /// Hands the allocator's free memory back to the kernel (see [`crate::memory`]): called
    /// when a run's maps were dropped and when its change filter is done, so that what one
    /// run freed does not stay resident through the next.
    pub(super) fn trim_heap(&mut self, why: &str) {
        let t = std::time::Instant::now();
        let released = crate::memory::trim();
        let us = u64::try_from(t.elapsed().as_micros()).unwrap_or(u64::MAX);
        self.heap_trims[0] += 1;
        self.heap_trims[1] = self.heap_trims[1].saturating_add(us);
        debug!(released, us, "heap trimmed: {why}");
    }

    /// A VLM result for a cluster this process does not hold — assessed before a restart, its
    /// job reloaded from disk: decided from the job's context (the votes, else the local
    /// likelihood), published as a change event and appended to
    /// `<record.dir>/<run>.late-verdicts.jsonl` (the run's log is closed), at most
    /// [`crate::verdicts::LATE_VERDICTS_MAX_BYTES`] per run (lines beyond are counted, not written).
    pub(super) fn late_verdict(
        &mut self,
        r: &crate::vlm::ClusterResult,
        ctx: &crate::vlm::JobContext,
        threshold: f32,
        stamp: u64,
    ) {
        let (state, likelihood, by, votes) =
            crate::verdicts::decide_from_votes(&r.answers, ctx.local_likelihood, threshold);
        let mut e = ipc_types::ChangeEvent {
            state: state as u32,
            cluster_id: r.cluster_id,
            run_id: r.run_id,
            stamp_ns: stamp,
            centroid_world_m: ctx.centroid_m,
            extent_m: [ctx.max_m[0] - ctx.min_m[0], ctx.max_m[1] - ctx.min_m[1], ctx.max_m[2] - ctx.min_m[2]],
            likelihood,
            query_index: ctx.query_index,
            ..ipc_types::ChangeEvent::default()
        };
        e.set_query(&r.query);
        self.events_out.push(e);
        self.vlm_late += 1;
        let line = serde_json::json!({
            "run": ctx.run, "run_id": r.run_id, "query": r.query, "cluster_id": r.cluster_id,
            "state": crate::api::model::verdict_name(state), "decided_by": by,
            "likelihood": likelihood.is_finite().then_some(likelihood), "vlm_votes": votes,
            "local_likelihood": ctx.local_likelihood, "prefilter": ctx.prefilter,
            "prefilter_score": ctx.prefilter_score, "voxels": ctx.voxels, "centroid_m": ctx.centroid_m,
            "exchanges": r.exchanges.iter().map(|x| serde_json::json!({
                "answer": x.answer, "error": x.error, "latency_ms": x.latency_ms})).collect::<Vec<_>>(),
        });
        let name = if ctx.run.is_empty() { format!("run-{}", r.run_id) } else { ctx.run.clone() };
        let path = std::path::Path::new(&self.cfg.record.dir).join(format!("{name}.late-verdicts.jsonl"));
        let written = crate::verdicts::append_bounded(
            &path,
            &format!("{line}\n"),
            crate::verdicts::LATE_VERDICTS_MAX_BYTES,
        );
        if let Err(err) = &written {
            self.vlm_late_not_written += 1;
            warn!(file = %path.display(), "late verdict not written: {err}");
        }
        info!(run = %name, cluster = r.cluster_id, query = %r.query, ?state, by, "verdict after a restart (VLM job reloaded from disk)");
    }
}
