//! The stage workers' side of the mission's inputs. The change filter, the VLM schedule, the
//! relocalisation worker and a baseline's vocabulary training run on their own threads; what
//! they hand back is taken from their bounded queues in one step, [`State::collect_outcomes`]
//! (the workers' counterpart of the ports layer draining iceoryx2), and decided on as one
//! [`Event::Outcomes`].
//!
//! Every worker rings the state's [`Doorbell`] when it hands something over: the loop collects
//! on its tick, the in-process tests wait on the bell ([`State::wait_for_outcomes`]) instead of
//! sleeping.

use super::*;

/// What the stage workers handed over since they were last asked.
#[derive(Debug, Default)]
pub struct Outcomes {
    /// The change filter's assessments.
    pub assessed: Vec<crate::change::worker::Outcome>,
    /// The change worker had nothing queued or running before `assessed` was taken: they are
    /// all its outcomes (or it did not start).
    pub change_idle: bool,
    /// The VLM schedule's results.
    pub answered: Vec<crate::vlm::ClusterResult>,
    /// The VLM schedule held no job before `answered` was taken (or there is none).
    pub vlm_idle: bool,
    /// The relocalisation worker's results, while a run is being registered.
    pub relocalised: Option<WorkerResults>,
    /// The vocabulary training that ended.
    pub vocabulary: Option<VocabularyOutcome>,
}

impl State {
    /// Takes what every worker has handed over (never waits).
    pub(super) fn collect_outcomes(&mut self) -> Outcomes {
        // Observed before taking: an idle worker has sent every outcome, so taking drains them.
        let change_idle = self.worker.as_ref().is_none_or(ChangeWorker::idle);
        let vlm_idle = self.vlm.as_ref().is_none_or(|v| {
            let st = v.stats();
            st.queue_depth == 0 && st.in_flight == 0
        });
        Outcomes {
            assessed: self.worker.as_ref().map(ChangeWorker::poll).unwrap_or_default(),
            change_idle,
            answered: self.vlm.as_ref().map(crate::vlm::Scheduler::poll).unwrap_or_default(),
            vlm_idle,
            relocalised: self.registration.as_mut().map(OnlineRegistration::take_results),
            vocabulary: self.take_vocabulary(),
        }
    }

    /// Decides on the workers' outcomes, in the order the stages feed each other: registration
    /// (held keyframes fused once aligned), then the change filter's verdicts, then the VLM's.
    pub(super) fn on_outcomes(&mut self, o: Outcomes) {
        let stamp = self.clock.wall_ns();
        self.on_vocabulary(o.vocabulary);
        if let Some(results) = o.relocalised {
            self.on_relocalised(results);
        }
        self.on_assessed(o.assessed, stamp);
        self.on_answered(o.answered, stamp);
        self.maybe_finish_post_run_log(o.change_idle, o.vlm_idle);
    }

    /// Waits until a worker has handed something over since the bell rang `seen` times (read
    /// [`Doorbell::rings`] before collecting), or until `deadline`; returns the count then.
    #[cfg(test)]
    pub(super) fn wait_for_outcomes(&self, seen: u64, deadline: Instant) -> u64 {
        self.doorbell.wait_past(seen, deadline)
    }
}
