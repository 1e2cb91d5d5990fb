//! ROC of the change likelihood against ground truth (the paper's evaluation): the curve,
//! its area, and the best harmonic mean (HM) of sensitivity and specificity over thresholds.

use serde::Serialize;

/// One threshold's operating point.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Point {
    /// Scores ≥ this are called changed.
    pub threshold: f32,
    /// False-positive rate (1 − specificity).
    pub fpr: f64,
    /// True-positive rate (sensitivity).
    pub tpr: f64,
}

/// The curve and its summaries.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Roc {
    /// From (0, 0) to (1, 1), thresholds descending.
    pub points: Vec<Point>,
    /// Area under the curve (trapezoids; ties count half).
    pub auc: f64,
    /// Best HM of sensitivity and specificity, and the point where it is reached.
    pub best_hm: f64,
    /// The point of `best_hm`.
    pub best: Point,
    /// Positives (changed) and negatives scored.
    pub positives: usize,
    /// Negatives scored.
    pub negatives: usize,
}

fn hm(sens: f64, spec: f64) -> f64 {
    if sens + spec > 0.0 { 2.0 * sens * spec / (sens + spec) } else { 0.0 }
}

/// The ROC of `(score, is_positive)` pairs; None without at least one positive and one
/// negative, or with a non-finite score.
pub fn roc(samples: &[(f32, bool)]) -> Option<Roc> {
    if samples.iter().any(|(s, _)| !s.is_finite()) {
        return None;
    }
    let positives = samples.iter().filter(|s| s.1).count();
    let negatives = samples.len() - positives;
    if positives == 0 || negatives == 0 {
        return None;
    }
    let mut sorted = samples.to_vec();
    sorted.sort_by(|a, b| b.0.total_cmp(&a.0));
    let (p, n) = (positives as f64, negatives as f64);
    let mut points = vec![Point { threshold: f32::INFINITY, fpr: 0.0, tpr: 0.0 }];
    let (mut tp, mut fp) = (0usize, 0usize);
    let mut i = 0;
    while i < sorted.len() {
        let t = sorted[i].0;
        // Every sample with this score flips at once.
        while i < sorted.len() && sorted[i].0 == t {
            if sorted[i].1 {
                tp += 1;
            } else {
                fp += 1;
            }
            i += 1;
        }
        points.push(Point { threshold: t, fpr: fp as f64 / n, tpr: tp as f64 / p });
    }
    let auc = points.windows(2).map(|w| (w[1].fpr - w[0].fpr) * (w[1].tpr + w[0].tpr) / 2.0).sum();
    let best = points
        .iter()
        .copied()
        .max_by(|a, b| hm(a.tpr, 1.0 - a.fpr).total_cmp(&hm(b.tpr, 1.0 - b.fpr)))
        .unwrap_or(points[0]);
    Some(Roc { best_hm: hm(best.tpr, 1.0 - best.fpr), best, auc, points, positives, negatives })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn perfect_random_and_ties() {
        let r = roc(&[(0.9, true), (0.8, true), (0.2, false), (0.1, false)]).unwrap();
        assert_eq!(r.auc, 1.0);
        assert_eq!(r.best_hm, 1.0);
        assert_eq!(r.best.threshold, 0.8);
        assert_eq!(r.points.last().map(|p| (p.fpr, p.tpr)), Some((1.0, 1.0)));
        let r = roc(&[(0.1, true), (0.2, true), (0.8, false), (0.9, false)]).unwrap();
        assert_eq!(r.auc, 0.0);
        // All scores tied: the diagonal, area one half.
        let r = roc(&[(0.5, true), (0.5, false), (0.5, true), (0.5, false)]).unwrap();
        assert_eq!(r.points.len(), 2);
        assert_eq!(r.auc, 0.5);
        // One positive among two negatives, in the middle.
        let r = roc(&[(0.9, false), (0.5, true), (0.1, false)]).unwrap();
        assert!((r.auc - 0.5).abs() < 1e-12);
        assert_eq!((r.positives, r.negatives), (1, 2));
    }

    #[test]
    fn needs_both_classes_and_finite_scores() {
        assert!(roc(&[(0.5, true)]).is_none());
        assert!(roc(&[(0.5, false), (0.2, false)]).is_none());
        assert!(roc(&[(f32::NAN, true), (0.2, false)]).is_none());
        assert!(roc(&[]).is_none());
    }
}
