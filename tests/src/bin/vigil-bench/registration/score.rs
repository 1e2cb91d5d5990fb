//! Scoring the queries against the true poses: the translation and rotation error of a pose,
//! and one mode's summary (success rates over localisable and all queries, median errors,
//! wrong accepted poses, failure reasons, time per frame).

use ipc_types::geometry::{WorldFromCamera, angle_between};
use serde_json::{Value, json};

use super::{Outcome, SUCCESS_DEG, SUCCESS_M};

/// Translation (m) and rotation (deg) error of `est` against `truth`.
pub(super) fn pose_error(est: &WorldFromCamera, truth: &WorldFromCamera) -> (f64, f64) {
    let (a, b) = (est.to_rigid(), truth.to_rigid());
    let d = (a.translation.vector - b.translation.vector).norm();
    (d, angle_between(&a, &b).to_degrees())
}

pub(super) fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(v[(v.len() - 1) / 2])
}

pub(super) fn summarise(outcomes: &[Outcome]) -> Value {
    let n = outcomes.len();
    let accepted: Vec<&Outcome> = outcomes.iter().filter(|o| o.est.is_some()).collect();
    let ok = |o: &Outcome| o.err.is_some_and(|(d, r)| d <= SUCCESS_M && r <= SUCCESS_DEG);
    let success = accepted.iter().filter(|o| ok(o)).count();
    let wrong = accepted.len() - success;
    let mut reasons = serde_json::Map::new();
    for o in outcomes {
        if let Some(r) = o.reason {
            let e = reasons.entry(r.to_owned()).or_insert(json!(0));
            *e = json!(e.as_u64().unwrap_or(0) + 1);
        }
    }
    let good: Vec<&&Outcome> = accepted.iter().filter(|o| ok(o)).collect();
    let mut times: Vec<f64> = outcomes.iter().map(|o| o.ms).collect();
    times.sort_by(f64::total_cmp);
    let p90 = times.get(((times.len() as f64 * 0.9).ceil() as usize).saturating_sub(1)).copied();
    let within = |e: &(f64, f64)| e.0 <= SUCCESS_M && e.1 <= SUCCESS_DEG;
    let rejected_right = outcomes.iter().filter(|o| o.rejected_err.as_ref().is_some_and(within)).count();
    let rejected_wrong =
        outcomes.iter().filter(|o| o.rejected_err.as_ref().is_some_and(|e| !within(e))).count();
    let localisable: Vec<&Outcome> = outcomes.iter().filter(|o| o.unlocalisable.is_none()).collect();
    let localisable_ok = localisable.iter().filter(|o| ok(o)).count();
    let mut unloc = serde_json::Map::new();
    for o in outcomes {
        if let Some(r) = o.unlocalisable {
            let e = unloc.entry(r.to_owned()).or_insert(json!(0));
            *e = json!(e.as_u64().unwrap_or(0) + 1);
        }
    }
    let mut loc_reasons = serde_json::Map::new();
    for o in &localisable {
        if let Some(r) = o.reason {
            let e = loc_reasons.entry(r.to_owned()).or_insert(json!(0));
            *e = json!(e.as_u64().unwrap_or(0) + 1);
        }
    }
    json!({
        "queries": n,
        "queries_localisable": localisable.len(),
        "accepted": accepted.len(),
        "success_rate": if localisable.is_empty() { 0.0 } else { localisable_ok as f64 / localisable.len() as f64 },
        "success_rate_all_queries": if n > 0 { success as f64 / n as f64 } else { 0.0 },
        "median_trans_cm": median(good.iter().filter_map(|o| o.err.map(|e| e.0 * 100.0)).collect()),
        "median_rot_deg": median(good.iter().filter_map(|o| o.err.map(|e| e.1)).collect()),
        "accepted_wrong": wrong,
        "ms_per_frame": median(outcomes.iter().map(|o| o.ms).collect()),
        "ms_per_frame_p90": p90,
        "failures": reasons,
        "guided_accepted": good.iter().filter(|o| o.guided).count(),
        "rejected_candidates_right": rejected_right,
        "rejected_candidates_wrong": rejected_wrong,
        "unlocalisable_queries": unloc,
        "failures_localisable": loc_reasons,
    })
}
