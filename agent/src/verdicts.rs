//! Verdicts: what the change filter decided about each cluster of each run, and the change
//! events that announce decisions to the patrol runtime.
//!
//! Decision rule (no VLM configured — the embedded local scorer):
//! - the geometric prefilter is confident and `change.prefilter_skips_vlm` → its verdict
//!   (`decided_by = "prefilter"`);
//! - otherwise the local likelihood (prefilter + photometric) against `change.threshold`
//!   (`"local"`);
//! - nothing comparable (no baseline view, unreadable images) → `Unverified` — never dropped.
//!
//! With a VLM configured, clusters the prefilter is not confident about stay `Unverified`
//! until the VLM answers; then likelihood = true votes ÷ answered views (`"vlm"`). A VLM
//! that answered none of a cluster's views (timeouts, error statuses, garbage after the
//! retries) leaves the decision to the local scorer, as without a VLM (`"local"`): a
//! configured VLM never leaves a cluster undecided. Every `Unverified` verdict says why
//! ([`Verdict::reason`]).
//!
//! Bound: `capacity` verdicts; at the bound the oldest run's verdicts are forgotten first
//! (counted). A cluster is re-assessed when it grew since its last assessment.

use std::collections::{HashMap, VecDeque};

use ipc_types::{ChangeEvent, ChangeState, ClusterStatus};

use crate::change::prefilter::Prefilter;
use crate::change::worker::Outcome;
use crate::change::{Assessment, ChangeConfig};
use crate::fusion::ClusterSummary;

/// The decision about one cluster.
#[derive(Debug, Clone, PartialEq)]
pub struct Verdict {
    /// State.
    pub state: ChangeState,
    /// Likelihood behind the state (NaN when unverified).
    pub likelihood: f32,
    /// Local scorer's likelihood.
    pub local_likelihood: f32,
    /// Prefilter score.
    pub prefilter_score: f32,
    /// Prefilter verdict.
    pub prefilter: Prefilter,
    /// Whether the prefilter was confident.
    pub prefilter_confident: bool,
    /// `prefilter`, `local`, `vlm` or `none`.
    pub decided_by: &'static str,
    /// VLM "new" votes and answered views.
    pub vlm_votes: [u32; 2],
    /// Why the state is `Unverified` (awaiting the VLM, nothing comparable); empty otherwise.
    pub reason: String,
    /// Voxels of the cluster when assessed.
    pub voxels_assessed: usize,
    /// Evidence files written for it.
    pub evidence_files: Vec<std::path::PathBuf>,
    /// The assessment itself (pairs, scores).
    pub assessment: Option<Assessment>,
}

type Key = (u64, String, u64);

/// Verdicts of recent runs, bounded.
#[derive(Debug)]
pub struct VerdictTable {
    map: HashMap<Key, Verdict>,
    order: VecDeque<Key>,
    capacity: usize,
    /// Verdicts forgotten at the bound.
    pub evicted: u64,
}

/// The prefilter decision as status, records and the report name it.
pub fn prefilter_name(p: Prefilter) -> &'static str {
    match p {
        Prefilter::New => "new",
        Prefilter::Present => "present",
        Prefilter::Unknown => "unknown",
    }
}

impl VerdictTable {
    /// An empty table of at most `capacity` verdicts.
    pub fn new(capacity: usize) -> Self {
        Self { map: HashMap::new(), order: VecDeque::new(), capacity: capacity.max(1), evicted: 0 }
    }

    /// Verdicts held.
    pub fn len(&self) -> usize {
        self.map.len()
    }

    /// Whether empty.
    pub fn is_empty(&self) -> bool {
        self.map.is_empty()
    }

    /// Status: the verdicts held, those evicted at the bound as its drops.
    pub fn fill(&self) -> ipc_types::QueueFill {
        ipc_types::QueueFill::new("verdicts", self.len() as u64, self.capacity() as u64, self.evicted)
    }

    /// Bound.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// The verdict of a cluster.
    pub fn get(&self, run_id: u64, query: &str, cluster_id: u64) -> Option<&Verdict> {
        self.map.get(&(run_id, query.to_owned(), cluster_id))
    }

    /// Whether the cluster has no verdict yet or grew by a quarter since it was assessed.
    pub fn needs_assessment(&self, run_id: u64, query: &str, s: &ClusterSummary) -> bool {
        self.get(run_id, query, s.cluster_id).is_none_or(|v| s.voxels * 4 > v.voxels_assessed * 5)
    }

    fn insert(&mut self, key: Key, v: Verdict) {
        if !self.map.contains_key(&key) {
            while self.map.len() >= self.capacity {
                let Some(old) = self.order.pop_front() else { break };
                if self.map.remove(&old).is_some() {
                    self.evicted += 1;
                }
            }
            self.order.push_back(key.clone());
        }
        self.map.insert(key, v);
    }

    /// Applies the change worker's outcome; returns the verdict and whether its state changed
    /// (an event is due).
    pub fn apply(&mut self, o: &Outcome, cfg: &ChangeConfig, vlm_asked: bool) -> (Verdict, bool) {
        let key = (o.run_id, o.query.clone(), o.summary.cluster_id);
        let before = self.map.get(&key).map(|v| v.state);
        let v = match &o.assessment {
            Err(e) => Verdict {
                state: ChangeState::Unverified,
                likelihood: f32::NAN,
                local_likelihood: f32::NAN,
                prefilter_score: f32::NAN,
                prefilter: Prefilter::Unknown,
                prefilter_confident: false,
                decided_by: "none",
                vlm_votes: [0, 0],
                reason: format!("not comparable with the baseline: {e}"),
                voxels_assessed: o.summary.voxels,
                evidence_files: Vec::new(),
                assessment: None,
            },
            Ok(a) => {
                let Decision { state, likelihood, decided_by: by, reason } = decide(a, cfg, vlm_asked);
                Verdict {
                    state,
                    likelihood,
                    local_likelihood: a.local_likelihood,
                    prefilter_score: a.prefilter.score,
                    prefilter: a.decision,
                    prefilter_confident: a.prefilter_confident,
                    decided_by: by,
                    vlm_votes: [0, 0],
                    reason,
                    voxels_assessed: o.summary.voxels,
                    evidence_files: o.evidence_files.clone(),
                    assessment: Some(a.clone()),
                }
            }
        };
        let changed = before != Some(v.state);
        self.insert(key, v.clone());
        (v, changed)
    }

    /// Records the VLM's answers for a cluster; returns the updated verdict and whether its
    /// state changed, or `None` for a cluster the table does not hold (evicted, or assessed by
    /// an earlier agent process whose VLM jobs were reloaded after a restart).
    pub fn apply_vlm(
        &mut self,
        run_id: u64,
        query: &str,
        cluster_id: u64,
        answers: &[Option<bool>],
        threshold: f32,
    ) -> Option<(Verdict, bool)> {
        let v = self.map.get_mut(&(run_id, query.to_owned(), cluster_id))?;
        let before = v.state;
        // Asked and not answered (the exchanges say why): the local scorer decides.
        let local = Some(v.local_likelihood).filter(|l| l.is_finite());
        (v.state, v.likelihood, v.decided_by, v.vlm_votes) = decide_from_votes(answers, local, threshold);
        v.reason = if v.state == ChangeState::Unverified {
            format!("the VLM answered none of its views; {NOTHING_COMPARABLE}")
        } else {
            String::new()
        };
        Some((v.clone(), before != v.state))
    }

    /// Decides a cluster with the local scorer after all (the VLM will not answer it: its job
    /// was pushed out of the full queue). Returns the verdict and whether its state changed;
    /// `None` for a cluster not held or already decided by someone else.
    pub fn decide_locally(
        &mut self,
        run_id: u64,
        query: &str,
        cluster_id: u64,
        threshold: f32,
    ) -> Option<(Verdict, bool)> {
        let v = self.map.get_mut(&(run_id, query.to_owned(), cluster_id))?;
        if v.decided_by != "none" || v.assessment.is_none() {
            return None;
        }
        let before = v.state;
        local_decision(v, threshold, "pushed out of the full VLM queue");
        Some((v.clone(), before != v.state))
    }

    /// Fills a status entry's verdict fields.
    pub fn annotate(&self, c: &mut ClusterStatus) {
        if let Some(v) = self.get(c.run_id, &c.query, c.cluster_id) {
            c.state = v.state;
            c.likelihood = v.likelihood;
            c.local_likelihood = v.local_likelihood;
            c.prefilter_score = v.prefilter_score;
            c.prefilter = prefilter_name(v.prefilter).to_owned();
            c.decided_by = v.decided_by.to_owned();
            c.vlm_votes = v.vlm_votes;
            c.reason.clone_from(&v.reason);
        }
    }
}

/// What the agent decides of one assessment before any VLM answer (see [`decide`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    /// The cluster's state.
    pub state: ChangeState,
    /// The likelihood behind it (NaN when undecided).
    pub likelihood: f32,
    /// `prefilter`, `local` or `none`.
    pub decided_by: &'static str,
    /// Why it is unverified (empty otherwise).
    pub reason: String,
}

/// **The agent's operating point**: a confident prefilter decides (with
/// `change.prefilter_skips_vlm`); else a cluster whose views went to the VLM waits for it;
/// else the local likelihood against `change.threshold`; else it is unverified, nothing
/// comparable. The mission's verdicts and `vigil-bench change`'s decision figures both come
/// from here.
pub fn decide(a: &crate::change::Assessment, cfg: &ChangeConfig, vlm_asked: bool) -> Decision {
    let (state, likelihood, decided_by, reason) = if a.prefilter_confident && cfg.prefilter_skips_vlm {
        // A confident prefilter decides ("present" only with the photometric check agreeing
        // that nothing changed).
        let new = a.decision == Prefilter::New;
        let l = if a.prefilter.score.is_finite() { a.prefilter.score } else { a.local_likelihood };
        (if new { ChangeState::Changed } else { ChangeState::Unchanged }, l, "prefilter", String::new())
    } else if vlm_asked {
        (ChangeState::Unverified, f32::NAN, "none", AWAITING_VLM.to_owned())
    } else if a.local_likelihood.is_finite() {
        let changed = a.local_likelihood >= cfg.threshold;
        let state = if changed { ChangeState::Changed } else { ChangeState::Unchanged };
        (state, a.local_likelihood, "local", String::new())
    } else {
        (ChangeState::Unverified, f32::NAN, "none", NOTHING_COMPARABLE.to_owned())
    };
    Decision { state, likelihood, decided_by, reason }
}

/// A decision from a VLM job's answers alone, for a cluster the table does not hold (decided
/// after an agent restart from the job's context): the votes as [`VerdictTable::apply_vlm`]
/// counts them, else the local likelihood, else `Unverified`. Returns the state, the
/// likelihood, who decided and the votes.
pub fn decide_from_votes(
    answers: &[Option<bool>],
    local_likelihood: Option<f32>,
    threshold: f32,
) -> (ChangeState, f32, &'static str, [u32; 2]) {
    let answered = answers.iter().filter(|a| a.is_some()).count() as u32;
    let yes = answers.iter().filter(|a| **a == Some(true)).count() as u32;
    let decide = |l: f32| if l >= threshold { ChangeState::Changed } else { ChangeState::Unchanged };
    if answered > 0 {
        let l = yes as f32 / answered as f32;
        (decide(l), l, "vlm", [yes, answered])
    } else if let Some(l) = local_likelihood.filter(|l| l.is_finite()) {
        (decide(l), l, "local", [0, 0])
    } else {
        (ChangeState::Unverified, f32::NAN, "none", [0, 0])
    }
}

/// [`Verdict::reason`] of a cluster whose VLM job is queued or in flight.
pub const AWAITING_VLM: &str = "awaiting the VLM";

/// [`Verdict::reason`] of a cluster the local scorer could not score either.
pub const NOTHING_COMPARABLE: &str = "nothing comparable with the baseline (no local likelihood)";

/// The local scorer decides a cluster the VLM will not (`why`: what happened to its job);
/// with no local likelihood it stays `Unverified`, saying both.
fn local_decision(v: &mut Verdict, threshold: f32, why: &str) {
    if v.local_likelihood.is_finite() {
        v.likelihood = v.local_likelihood;
        v.state = if v.local_likelihood >= threshold { ChangeState::Changed } else { ChangeState::Unchanged };
        v.decided_by = "local";
        v.reason.clear();
    } else {
        v.state = ChangeState::Unverified;
        v.likelihood = f32::NAN;
        v.decided_by = "none";
        v.reason = format!("{why}; {NOTHING_COMPARABLE}");
    }
}

/// The change event announcing a verdict.
pub fn change_event(
    run_id: u64,
    query: &str,
    query_index: u32,
    s: &ClusterSummary,
    v: &Verdict,
    stamp_ns: u64,
) -> ChangeEvent {
    let mut e = ChangeEvent {
        state: v.state as u32,
        cluster_id: s.cluster_id,
        run_id,
        stamp_ns,
        centroid_world_m: s.centroid_m,
        extent_m: [s.max_m[0] - s.min_m[0], s.max_m[1] - s.min_m[1], s.max_m[2] - s.min_m[2]],
        likelihood: v.likelihood,
        query_index,
        ..ChangeEvent::default()
    };
    e.set_query(query);
    e
}

/// Most bytes of one run's `late-verdicts.jsonl`.
pub const LATE_VERDICTS_MAX_BYTES: u64 = 1 << 20;

/// Appends `line` to `path` unless the file would grow past `max_bytes`.
pub fn append_bounded(path: &std::path::Path, line: &str, max_bytes: u64) -> std::io::Result<()> {
    use std::io::Write as _;
    let len = std::fs::metadata(path).map_or(0, |m| m.len());
    if len + line.len() as u64 > max_bytes {
        return Err(std::io::Error::other(format!(
            "{} is at its bound of {max_bytes} bytes",
            path.display()
        )));
    }
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let mut f = std::fs::OpenOptions::new().create(true).append(true).open(path)?;
    f.write_all(line.as_bytes())?;
    f.sync_data()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::change::prefilter::PrefilterResult;

    fn summary(id: u64, voxels: usize) -> ClusterSummary {
        ClusterSummary {
            cluster_id: id,
            voxels,
            points: 100,
            mean_likelihood: 0.8,
            centroid_m: [1.0, 2.0, 0.5],
            min_m: [0.9, 1.9, 0.4],
            max_m: [1.1, 2.1, 0.6],
            keyframes: vec![1, 2],
            last_update: 1,
        }
    }

    fn outcome(id: u64, voxels: usize, verdict: Prefilter, local: f32) -> Outcome {
        let pre = PrefilterResult {
            present: 10,
            through: 90,
            occluded: 0,
            no_depth: 0,
            keyframes: 3,
            score: 0.9,
            verdict,
        };
        Outcome {
            run_id: 5,
            query: "trash".into(),
            summary: summary(id, voxels),
            assessment: Ok(Assessment {
                pairs: Vec::new(),
                prefilter: pre,
                photometric: 0.5,
                local_likelihood: local,
                local_state: ChangeState::Changed,
                decision: verdict,
                prefilter_confident: verdict != Prefilter::Unknown,
                image_errors: 0,
            }),
            evidence: Vec::new(),
            evidence_files: Vec::new(),
        }
    }

    #[test]
    fn decisions_events_vlm_votes_and_the_bound() {
        let cfg = ChangeConfig::default();
        let mut t = VerdictTable::new(2);
        let (v, changed) = t.apply(&outcome(1, 20, Prefilter::New, 0.7), &cfg, false);
        assert_eq!((v.state, v.decided_by, changed), (ChangeState::Changed, "prefilter", true));
        // Same state again: no new event.
        assert!(!t.apply(&outcome(1, 20, Prefilter::New, 0.7), &cfg, false).1);
        let (v, _) = t.apply(&outcome(2, 20, Prefilter::Unknown, 0.2), &cfg, false);
        assert_eq!((v.state, v.decided_by), (ChangeState::Unchanged, "local"));
        // With a VLM configured an uncertain cluster waits for it, then the votes decide.
        let (v, _) = t.apply(&outcome(2, 20, Prefilter::Unknown, 0.2), &cfg, true);
        assert_eq!((v.state, v.reason.as_str()), (ChangeState::Unverified, AWAITING_VLM));
        let (v, changed) =
            t.apply_vlm(5, "trash", 2, &[Some(true), Some(true), None, Some(false)], 0.5).unwrap();
        assert!(changed);
        assert!(t.apply_vlm(5, "trash", 99, &[Some(true)], 0.5).is_none(), "unknown cluster");
        assert_eq!((v.state, v.vlm_votes, v.decided_by), (ChangeState::Changed, [2, 3], "vlm"));
        assert!((v.likelihood - 2.0 / 3.0).abs() < 1e-6);
        // Asked again and no view answered (timeouts, 500s, garbage): the local scorer decides.
        t.apply(&outcome(2, 20, Prefilter::Unknown, 0.2), &cfg, true);
        let (v, _) = t.apply_vlm(5, "trash", 2, &[None, None], 0.5).unwrap();
        assert_eq!((v.state, v.decided_by, v.vlm_votes), (ChangeState::Unchanged, "local", [0, 0]));
        assert!(v.reason.is_empty());
        t.apply(&outcome(2, 20, Prefilter::Unknown, 0.2), &cfg, true);
        let (v, _) = t.apply_vlm(5, "trash", 2, &[Some(true), Some(true), None, Some(false)], 0.5).unwrap();
        assert_eq!((v.state, v.decided_by), (ChangeState::Changed, "vlm"));
        assert!(t.needs_assessment(5, "trash", &summary(2, 30)));
        assert!(!t.needs_assessment(5, "trash", &summary(2, 22)));
        // A third cluster evicts the oldest verdict.
        t.apply(&outcome(3, 20, Prefilter::Present, 0.1), &cfg, false);
        assert_eq!((t.len(), t.evicted), (2, 1));
        assert!(t.get(5, "trash", 1).is_none());
        let e = change_event(5, "trash", 1, &summary(3, 20), t.get(5, "trash", 3).unwrap(), 7);
        assert_eq!(e.change_state(), Some(ChangeState::Unchanged));
        assert_eq!(e.query_text(), Some("trash"));
    }
}
