//! Registration in the mission: the relocalisation of an unregistered patrol against its
//! baseline, its tick, and what a stopped run's registration leaves (vocabulary training).

use super::*;

impl State {
    /// The relocalisation of an unregistered patrol against its baseline (`None` for a
    /// registered run). Refused for a patrol without a baseline.
    pub(super) fn new_registration(
        &self,
        run: &ipc_types::RunStatus,
        unregistered: bool,
    ) -> Result<Option<OnlineRegistration>, ControlError> {
        if !unregistered {
            return Ok(None);
        }
        let Some(baseline) = run.baseline.clone() else {
            return Err(ControlError::Conflict(format!(
                "site {} has no baseline to register the run against",
                run.site
            )));
        };
        info!(run = %run.name, %baseline, "unregistered run: keyframes held until it is aligned to its baseline");
        Ok(Some(OnlineRegistration::start(
            self.cfg.archive.data_dir.clone(),
            run.site.clone(),
            baseline,
            self.cfg.registration.clone(),
            self.doorbell.clone(),
        )))
    }

    /// At a run's end: fuses what an aligned run still holds (or drops it, unaligned), and
    /// starts training a stopped baseline's vocabulary. Returns a note for the stop message.
    pub(super) fn stop_registration(
        &mut self,
        run: &ipc_types::RunStatus,
        archived: Option<&RunManifest>,
    ) -> String {
        let mut note = String::new();
        if self.registration.is_some() {
            self.registration_outcomes_now();
            if let Some(r) = &mut self.registration {
                let n = r.discard_held();
                let report = r.report();
                note = format!("; registration {}", report.state);
                // The archive keeps the run's own poses; the alignment goes beside them.
                if let Some(m) = archived.filter(|m| m.keyframes > 0) {
                    match crate::archive::write_registration(
                        &self.cfg.archive.data_dir,
                        &m.site,
                        &m.name,
                        &report,
                    ) {
                        Ok(path) => {
                            self.registrations_archived[0] += 1;
                            info!(path = %path.display(), state = %report.state, "registration saved with the patrol's archive");
                        }
                        Err(e) => {
                            self.registrations_archived[1] += 1;
                            warn!(run = %run.name, "registration not saved with the archive: {e}");
                        }
                    }
                }
                if n > 0 {
                    warn!(run = %run.name, held = n, "run ended unaligned: its held keyframes were not fused");
                    note.push_str(&format!(", {n} held keyframes not fused"));
                }
            }
        }
        if run.kind == ipc_types::RunKind::Baseline && archived.is_some_and(|m| m.keyframes > 0) {
            // A training that has ended is taken first.
            self.registration_outcomes_now();
            if self.vocabulary_job.is_some() {
                self.vocabularies[2] += 1;
                warn!(run = %run.name, "vocabulary of the previous baseline still training: none trained for this one (an unregistered patrol trains its own)");
            } else {
                let (dir, site, name, cfg, budget) = (
                    self.cfg.archive.data_dir.clone(),
                    run.site.clone(),
                    run.name.clone(),
                    self.cfg.registration.clone(),
                    self.cfg.archive.max_bytes,
                );
                let (tx, done) = std::sync::mpsc::sync_channel(1);
                let bell = self.doorbell.clone();
                let job = std::thread::Builder::new().name("vigil-vocabulary".into()).spawn(move || {
                    // Declared first, dropped last: the result (or the closed channel of a
                    // panic) is there when the bell rings.
                    let _ring = bell.ring_on_drop();
                    let tx = tx;
                    let saved = crate::registration::online::train_and_save_vocabulary(
                        &dir, &site, &name, &cfg, budget,
                    )
                    .map_err(|e| e.to_string());
                    let _ = tx.send(saved);
                });
                match job {
                    Ok(thread) => {
                        self.vocabulary_job = Some(VocabularyJob { thread, done });
                        note.push_str("; vocabulary training started");
                    }
                    Err(e) => {
                        self.vocabularies[1] += 1;
                        warn!("vocabulary training thread not started: {e}");
                    }
                }
            }
        }
        note
    }

    /// Takes and handles registration's outcomes now (a stop needs them before it reports):
    /// what [`Event::Outcomes`] carries for registration.
    pub(super) fn registration_outcomes_now(&mut self) {
        let vocabulary = self.take_vocabulary();
        self.on_vocabulary(vocabulary);
        if let Some(results) = self.registration.as_mut().map(OnlineRegistration::take_results) {
            self.on_relocalised(results);
        }
    }

    /// The vocabulary training of the last stopped baseline, if it has ended (its thread joined).
    pub(super) fn take_vocabulary(&mut self) -> Option<VocabularyOutcome> {
        let saved = match self.vocabulary_job.as_ref()?.done.try_recv() {
            Ok(saved) => Some(saved),
            Err(std::sync::mpsc::TryRecvError::Empty) => return None,
            // The thread ended without a result: it panicked.
            Err(std::sync::mpsc::TryRecvError::Disconnected) => None,
        };
        let joined = self.vocabulary_job.take()?.thread.join();
        Some(match (saved, joined) {
            (Some(saved), _) => Ok(saved),
            (None, Err(panic)) => Err(panic),
            (None, Ok(())) => Ok(Err("the training thread ended without a result".into())),
        })
    }

    /// A baseline's vocabulary training ended: counted and logged.
    pub(super) fn on_vocabulary(&mut self, outcome: Option<VocabularyOutcome>) {
        match outcome {
            None => {}
            Some(Ok(Ok((path, keyframes)))) => {
                self.vocabularies[0] += 1;
                info!(path = %path.display(), keyframes, "registration vocabulary saved with the baseline");
            }
            Some(Ok(Err(e))) => {
                self.vocabularies[1] += 1;
                warn!("registration vocabulary not saved: {e}");
            }
            Some(Err(_)) => {
                self.vocabularies[1] += 1;
                error!("registration vocabulary training panicked");
            }
        }
    }

    /// The relocalisation worker's results: the alignment re-estimated (and recorded for the
    /// analyst when it is found or refined), and the held keyframes fused once the run is
    /// aligned.
    pub(super) fn on_relocalised(&mut self, results: WorkerResults) {
        let Some(r) = &mut self.registration else { return };
        r.absorb(results);
        // The analyst's view: `world → odom` whenever the alignment is found or refined.
        let now_t = r.transform().map(|t| WorldFromCamera::from_rigid(&t));
        if now_t.is_some() && now_t != self.alignment_recorded {
            self.alignment_recorded = now_t;
            if let Some(t) = now_t {
                self.recorder.try_record(RecordItem::CameraPose(record::PoseRecord {
                    stamp_ns: self.clock.wall_ns(),
                    parent_frame: "world",
                    child_frame: record::RUN_FRAME,
                    translation_m: t.translation_m(),
                    quat_xyzw: t.quat_xyzw(),
                }));
            }
        }
        let released = r.release_held();
        if !released.is_empty() {
            info!(keyframes = released.len(), "registration: held keyframes fused with the alignment");
        }
        for (joined, header, masks) in released {
            self.fusion.fuse_joined(&joined, &header, &masks);
        }
    }
}
