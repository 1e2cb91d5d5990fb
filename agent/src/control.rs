//! Control requests: runs (start/stop), the query set, status. Pure state handling; the
//! mission loop moves bytes in and out of the `control` service and calls [`RunRegistry`] and
//! friends from here.
//!
//! Runs are kept in a bounded history (oldest forgotten first) from which a patrol run finds
//! its site's latest baseline; at start the mission fills it with the baselines found in the
//! run archive (`crate::archive`), so baselines survive restarts.

use std::collections::VecDeque;

use ipc_types::{ControlError, QuerySet, RunKind, RunStatus};

/// Runs of this agent process: the active one and a bounded history.
#[derive(Debug)]
pub struct RunRegistry {
    next_id: u64,
    active: Option<RunStatus>,
    history: VecDeque<RunStatus>,
    capacity: usize,
    /// Runs forgotten at the bound.
    pub evicted: u64,
}

impl RunRegistry {
    /// Empty registry remembering at most `capacity` finished runs. Run ids start from the
    /// wall clock in milliseconds so they do not repeat across agent restarts.
    pub fn new(capacity: usize, first_id: u64) -> Self {
        Self {
            next_id: first_id.max(1),
            active: None,
            history: VecDeque::new(),
            capacity: capacity.max(1),
            evicted: 0,
        }
    }

    /// The active run.
    pub fn active(&self) -> Option<&RunStatus> {
        self.active.as_ref()
    }

    /// Mutable active run (to update its keyframe count).
    pub fn active_mut(&mut self) -> Option<&mut RunStatus> {
        self.active.as_mut()
    }

    /// The active run, else the last finished one.
    pub fn current_or_last(&self) -> Option<&RunStatus> {
        self.active.as_ref().or_else(|| self.history.back())
    }

    /// Finished runs remembered.
    pub fn history_len(&self) -> usize {
        self.history.len()
    }

    /// Status: the run history's fill, runs forgotten at its bound as its drops.
    pub fn fill(&self) -> ipc_types::QueueFill {
        ipc_types::QueueFill::new(
            "run_history",
            self.history_len() as u64,
            self.capacity() as u64,
            self.evicted,
        )
    }

    /// Bound on remembered runs.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Starts a run; fails when one is active, or a patrol has no baseline to compare with.
    pub fn start(
        &mut self,
        kind: RunKind,
        site: &str,
        baseline: Option<String>,
    ) -> Result<RunStatus, ControlError> {
        // The same rule as the API's, on the name exactly as sent (no trimming: " lab" is
        // refused on both paths).
        if let Err(e) = ipc_types::validate_name(site) {
            return Err(ControlError::BadRequest(format!("site {site:?}: {e}")));
        }
        if let Some(a) = &self.active {
            return Err(ControlError::Conflict(format!("run {} is active; stop it first", a.name)));
        }
        let baseline = match (kind, baseline) {
            (RunKind::Baseline, Some(_)) => {
                return Err(ControlError::BadRequest("a baseline run does not take a baseline".into()));
            }
            (RunKind::Baseline, None) => None,
            (RunKind::Patrol, Some(name)) => {
                if !self
                    .history
                    .iter()
                    .any(|r| r.kind == RunKind::Baseline && r.site == site && r.name == name)
                {
                    return Err(ControlError::Conflict(format!(
                        "no baseline run {name:?} of site {site:?} is known"
                    )));
                }
                Some(name)
            }
            (RunKind::Patrol, None) => {
                let latest =
                    self.history.iter().rev().find(|r| r.kind == RunKind::Baseline && r.site == site);
                match latest {
                    Some(b) => Some(b.name.clone()),
                    None => {
                        return Err(ControlError::Conflict(format!("site {site:?} has no baseline run yet")));
                    }
                }
            }
        };
        let run_id = self.next_id;
        self.next_id += 1;
        let kind_name = match kind {
            RunKind::Baseline => "baseline",
            RunKind::Patrol => "patrol",
        };
        let run = RunStatus {
            run_id,
            name: format!("{site}-{kind_name}-{run_id}"),
            site: site.to_owned(),
            kind,
            baseline,
            active: true,
            keyframes: 0,
        };
        self.active = Some(run.clone());
        Ok(run)
    }

    /// Forgets the active run without remembering it: its start could not be completed
    /// (archive refused, disk full), so the last finished run stays the last one.
    pub fn abort(&mut self) -> Option<RunStatus> {
        self.active.take()
    }

    /// Remembers a finished run found on disk (baselines survive agent restarts). The
    /// history bound applies; ids of new runs stay above every remembered one.
    pub fn remember(&mut self, run: RunStatus) {
        self.next_id = self.next_id.max(run.run_id + 1);
        if self.history.len() >= self.capacity {
            self.history.pop_front();
            self.evicted += 1;
        }
        self.history.push_back(run);
    }

    /// Stops the active run and remembers it.
    pub fn stop(&mut self) -> Result<RunStatus, ControlError> {
        let mut run = self.active.take().ok_or_else(|| ControlError::Conflict("no run is active".into()))?;
        run.active = false;
        if self.history.len() >= self.capacity {
            self.history.pop_front();
            self.evicted += 1;
        }
        self.history.push_back(run.clone());
        Ok(run)
    }
}

/// The run id in a run name (`<site>-baseline-<id>`, `<site>-patrol-<id>`), or in a name that
/// starts with one and goes on after a `-` (a run log's `<run>-<unix s>[.<part>].mcap`).
/// `None` for names of other shapes.
pub fn run_id_in(name: &str) -> Option<u64> {
    let parts: Vec<&str> = name.split('-').collect();
    // The id follows the kind; the site may itself contain dashes, so look for the last kind.
    let at = parts.iter().rposition(|p| *p == "baseline" || *p == "patrol")?;
    if at == 0 {
        return None;
    }
    let id = parts.get(at + 1)?;
    if id.is_empty() || !id.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    id.parse().ok()
}

/// Builds the next query set from request texts.
pub fn next_query_set(current: &QuerySet, texts: &[String]) -> Result<QuerySet, ControlError> {
    QuerySet::new(current.version + 1, texts).map_err(|e| ControlError::BadRequest(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn patrol_needs_a_baseline_of_its_site() {
        let mut r = RunRegistry::new(2, 100);
        assert!(matches!(r.start(RunKind::Patrol, "home", None), Err(ControlError::Conflict(_))));
        let b = r.start(RunKind::Baseline, "home", None).unwrap();
        assert!(matches!(r.start(RunKind::Baseline, "home", None), Err(ControlError::Conflict(_))));
        r.stop().unwrap();
        assert!(matches!(r.stop(), Err(ControlError::Conflict(_))));
        let p = r.start(RunKind::Patrol, "home", None).unwrap();
        assert_eq!(p.baseline.as_deref(), Some(b.name.as_str()));
        assert!(p.run_id > b.run_id);
        r.stop().unwrap();
        assert!(matches!(r.start(RunKind::Patrol, "office", None), Err(ControlError::Conflict(_))));
        assert!(matches!(
            r.start(RunKind::Patrol, "home", Some("nope".into())),
            Err(ControlError::Conflict(_))
        ));
        assert!(matches!(r.start(RunKind::Baseline, "bad site", None), Err(ControlError::BadRequest(_))));
        // A start that could not be completed leaves the last run the last one.
        let last = r.current_or_last().cloned();
        r.start(RunKind::Baseline, "home", None).unwrap();
        assert!(r.abort().is_some());
        assert_eq!(r.current_or_last().cloned(), last);
        assert!(r.active().is_none());
        // Bounded history: a third finished run evicts the first.
        r.start(RunKind::Baseline, "office", None).unwrap();
        r.stop().unwrap();
        assert_eq!(r.history_len(), 2);
        assert_eq!(r.evicted, 1);
    }

    #[test]
    fn run_ids_are_read_from_run_and_log_names() {
        assert_eq!(run_id_in("office-patrol-1765000000123"), Some(1_765_000_000_123));
        assert_eq!(run_id_in("lab-2-baseline-7"), Some(7));
        assert_eq!(run_id_in("office-patrol-42-1765000000.mcap"), Some(42));
        assert_eq!(run_id_in("office-patrol-42-1765000000.3.mcap"), Some(42));
        assert_eq!(run_id_in("office-baseline-x"), None);
        assert_eq!(run_id_in("baseline-5"), None);
        assert_eq!(run_id_in("office-patrol-"), None);
        assert_eq!(run_id_in("filler"), None);
        assert_eq!(run_id_in("office-patrol-99999999999999999999999"), None);
    }

    #[test]
    fn query_sets_are_versioned() {
        let q = next_query_set(&QuerySet::default(), &["trash".into(), "dishes".into()]).unwrap();
        assert_eq!(q.version, 1);
        assert_eq!(q.to_vec(), vec!["trash", "dishes"]);
        assert!(matches!(next_query_set(&q, &["".into()]), Err(ControlError::BadRequest(_))));
    }
}
